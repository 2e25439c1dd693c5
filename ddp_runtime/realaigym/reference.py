"""Published leaderboard entries to compare against (reference data).

Source: the RealAIGym leaderboard pages and the repository dfki-ric-underactuated-lab/
real_ai_gym_leaderboard (leaderboards/{robot}_simulation_performance_leaderboard_v2.csv,
{robot}_simulation_robustness_leaderboard_v2.csv, icra2025/ICRA_2025_{robot}_simulation_results.csv
for the v3 "global" scores). Performance scores to 4 digits as recomputed from the published
trajectories / shown on the pages (the CSVs round to 3).
"""
from __future__ import annotations

SOURCE = ("RealAIGym leaderboard, github.com/dfki-ric-underactuated-lab/real_ai_gym_leaderboard "
          "(leaderboards/*_v2.csv, leaderboards/icra2025/*_simulation_results.csv)")

PERFORMANCE_V2 = {
    "pendubot": {"History SAC": 0.6824, "AR-EAPO": 0.6588, "TVLQR": 0.5264, "iLQR MPC stabilization": 0.3525},
    "acrobot": {"History SAC": 0.6553, "AR-EAPO": 0.6326, "TVLQR": 0.5042, "iLQR MPC stabilization": 0.3448},
}

#: best published robustness v2 entry per robot, with its six test scores (fractions)
ROBUSTNESS_V2 = {
    "pendubot": {"AR-EAPO": {"overall": 0.913, "model": 0.876, "vel_noise": 0.810, "torque_noise": 1.0,
                             "response": 1.0, "delay": 0.810, "perturbation": 0.98}},
    "acrobot": {"History SAC": {"overall": 0.751, "model": 0.581, "vel_noise": 0.238, "torque_noise": 1.0,
                                "response": 1.0, "delay": 0.905, "perturbation": 0.78}},
}

GLOBAL_V3 = {
    "pendubot": {"VIMPPI": 0.7988},
    "acrobot": {"AR-EAPO": 0.6581},
}

#: the ICRA 2025 real-system results (leaderboards/icra2025/ICRA_2025_{robot}_real_system_results.csv:
#: best and average RealAI score over three hardware runs; data/{robot}/real_system_icra2025/*/
#: experiment0*/scores_v3.csv hold each run's)
HARDWARE_ICRA2025 = {
    "pendubot": {"AcadosMPC": (0.721, 0.716), "AR-EAPO": (0.714, 0.696), "MC-PILCO": (0.559, 0.542),
                 "VIMPPI": (0.401, 0.363)},
    "acrobot": {"AcadosMPC": (0.775, 0.755), "AR-EAPO": (0.655, 0.616), "MC-PILCO": (0.585, 0.566),
                "VIMPPI": (0.408, 0.364)},
}
HARDWARE_SOURCE = ("github.com/dfki-ric-underactuated-lab/real_ai_gym_leaderboard "
                   "leaderboards/icra2025/ICRA_2025_*_real_system_results.csv (real robots, three runs each)")
