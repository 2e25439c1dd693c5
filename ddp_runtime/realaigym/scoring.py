"""Scores of the RealAIGym leaderboards, re-implemented from their definitions.

Performance v2 (double_pendulum: src/python/double_pendulum/analysis/leaderboard.py,
leaderboard_scores(score_version="v2") with the weights / normalisations of
leaderboard/{robot}/simulation_v2/calculate_leaderboard_score.py): on the trajectory as the
benchmark saves it (rows k = 0..N-1: time t_k, true state x_k, applied torque u_k over
[t_k, t_k+1); the simulation's final state x_N is not in the file),

  swing-up time  t_s: T[i] for the smallest i >= 1 such that rows i..N-2 are all above the line
                 (end-effector height > 0.9 (l1 + l2) = 0.45 m); the loop of get_swingup_time
                 runs i = N-2 down to 1, so the last row and row 0 are never tested; if row N-2 is
                 not above, t_s = T[N-1] and the run fails; success = t_s < T[N-1];
  energy         sum_k |dq1_k u1_k| + |dq2_k u2_k|, dq_k = q_{k+1} - q_k (POSITION increments,
                 get_energy uses np.diff of the positions), k = 0..N-2;
  torque cost    sum_k (u1_k^2 + u2_k^2) dt_k, dt_k = t_{k+1} - t_k, k = 0..N-2;
  smoothness     std(diff u1) + std(diff u2) over all N rows (N-1 differences, numpy std, ddof 0);
  velocity cost  sum_k (qd1_k^2 + qd2_k^2) dt_k, k = 0..N-2;

  S = success * (1 - (1/5) sum_i tanh(pi c_i / n_i)), n = (20, 60, 20, 0.1, 400).

Robustness v2 (analysis/benchmark.py check_goal_success with epsilon = [0.35, 0.35, 1, 1],
check_only_final_state=True, leaderboard/{robot}/robustness_v2/benchmark_controller.py): a run
succeeds when its FINAL simulated state (x_N, after the last step), wrapped by wrap_angles_top
(q1 mod 2 pi, q2 into [-pi, pi)), is within the epsilons of (pi, 0, 0, 0). Test scores:
analysis/benchmark_scores.py (model, response, delay, perturbation: fraction of runs; noise
tests: fraction of levels where more than half of the repetitions succeed); overall: the mean of
the six (robustness_v2/create_leaderboard.py).

Global v3 (simulation_v3/calculate_leaderboard_score.py, leaderboard.py get_uptime): uptime =
sum of DT[k] over rows above the line, DT = diff(T, prepend 0); score = uptime / 60.

ICRA 2025 hardware (experiments/icra_2025/leaderboard_score_run.py: leaderboard_scores with
score_version "v3", weights {uptime: 1}, normalize {uptime: t_final = 60}): the same uptime, but
on the saved hardware trajectory, i.e. its row times and its MEASURED states (X_meas), and over
however many rows the run saved (a safety stop ends it early: the rest counts as down);
score = uptime / 60. The number of swing-ups (get_number_of_swingups, method "height"): rows
entering "above the line" more than 1 s (deadtime) after the last counted one.
"""
from __future__ import annotations

import math

import numpy as np

from ..arm.height_rule import REACH_FRACTION as HEIGHT_FRACTION
from ..arm.height_rule import end_effector_height
from .params import PendulumParams

CRITERIA = ("swingup_time", "energy", "torque_cost", "torque_smoothness", "velocity_cost")
NORMS = {"swingup_time": 20.0, "energy": 60.0, "torque_cost": 20.0, "torque_smoothness": 0.1,
         "velocity_cost": 400.0}
ROBUST_EPS = (0.35, 0.35, 1.0, 1.0)
GOAL = (math.pi, 0.0, 0.0, 0.0)


def height_line(p: PendulumParams) -> float:
    return HEIGHT_FRACTION * (p.l1 + p.l2)


def above_line(X: np.ndarray, p: PendulumParams) -> np.ndarray:
    return end_effector_height(X, p.l1, p.l2) > height_line(p)


def swingup_time(T: np.ndarray, X: np.ndarray, p: PendulumParams, t_final: float = 10.0) -> float:
    T = np.asarray(T, dtype=float)
    if T[-1] < 0.99 * t_final:
        return math.inf
    up = above_line(X, p)
    idx = len(T) - 1
    for i in range(len(up) - 2, 0, -1):
        if up[i]:
            idx = i
        else:
            break
    return float(T[idx])


def performance_criteria(T, X, U, p: PendulumParams, t_final: float = 10.0) -> dict:
    T, X, U = (np.asarray(a, dtype=float) for a in (T, X, U))
    ts = swingup_time(T, X, p, t_final)
    dt = np.diff(T)
    dq = np.diff(X[:, :2], axis=0)
    energy = float(np.sum(np.abs(dq[:, 0] * U[:-1, 0])) + np.sum(np.abs(dq[:, 1] * U[:-1, 1])))
    torque_cost = float(np.einsum("ij,i,ij->", U[:-1], dt, U[:-1]))
    smooth = float(np.std(np.diff(U[:, 0])) + np.std(np.diff(U[:, 1])))
    V = X[:, 2:4]
    vel_cost = float(np.einsum("ij,i,ij->", V[:-1], dt, V[:-1]))
    success = bool(ts < T[-1])
    return {"success": success, "swingup_time": ts, "energy": energy, "torque_cost": torque_cost,
            "torque_smoothness": smooth, "velocity_cost": vel_cost}


def performance_score(criteria: dict) -> float:
    if not criteria["success"]:
        return 0.0
    terms = [math.tanh(math.pi * criteria[c] / NORMS[c]) for c in CRITERIA]
    return 1.0 - sum(terms) / len(terms)


def score_terms(criteria: dict) -> dict:
    """tanh(pi c / n) of each criterion (what each costs the score, times 1/5)."""
    return {c: math.tanh(math.pi * criteria[c] / NORMS[c]) for c in CRITERIA}


def wrap_top(x) -> np.ndarray:
    y = np.array(x, dtype=float)
    y[0] = x[0] % (2 * math.pi)
    y[1] = (x[1] + math.pi) % (2 * math.pi) - math.pi
    return y


def robust_success(x_final) -> bool:
    """Final state within ROBUST_EPS of (pi, 0, 0, 0) after wrapping (check_goal_success)."""
    if not np.isfinite(np.asarray(x_final, dtype=float)).all():
        return False
    w = wrap_top(x_final)
    return all(abs(w[i] - GOAL[i]) < ROBUST_EPS[i] for i in range(4))


def uptime(T, X, p: PendulumParams) -> float:
    T = np.asarray(T, dtype=float)
    DT = np.diff(T, prepend=0.0)
    return float(np.sum(DT[above_line(X, p)]))


def number_of_swingups(T, X, p: PendulumParams, deadtime: float = 1.0) -> int:
    """Rising edges of "above the line", each more than ``deadtime`` s after the last counted one."""
    T = np.asarray(T, dtype=float)
    up = above_line(X, p) if len(T) else np.zeros(0, dtype=bool)
    last_t, last_up, n = -deadtime, False, 0
    for i in range(len(T)):
        if up[i] and not last_up and T[i] - last_t > deadtime:
            n += 1
            last_t = T[i]
        last_up = bool(up[i])
    return n


def hardware_score(T, Y, p: PendulumParams, t_final: float = 60.0) -> dict:
    """The ICRA 2025 hardware score of a saved run (row times T, measured states Y)."""
    up = uptime(T, Y, p) if len(T) else 0.0
    return {"uptime": up, "score": up / t_final, "n_swingups": number_of_swingups(T, Y, p)}
