"""The v3 ("global") resets, after double_pendulum's GlobalPolicyTestingControllerV2
(src/python/double_pendulum/controller/global_policy_testing_controller.py) with the settings of
leaderboard/{robot}/simulation_v3/calculate_leaderboard_score.py: 60 s, 15 resets at
linspace(60/16, 60 - 60/16, 15) + U(-1, 1) s; at each, a PID (kp 10, ki 0.1, kd 1; the PID's dt
is the class default 0.001 s although the simulation steps 2 ms; errors accumulate over all resets,
never cleared; D needs more than two recorded errors; no angle wrapping) plus gravity compensation
-G(q) on both joints drives the arm towards (q1, q2) ~ U(-pi, pi)^2 at rest for 0.2 s (the reset
ends at the first call with accumulated reset time > 0.2 s), then the controller resumes (it is
not told, and not reset). The plant of v3 has torque limits [6, 6] (mpar_nolim), so the PID moves
both joints; the controller's output is used as it is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .params import PendulumParams
from .reset_pid import PIDGains, ResetState, reset_times

KP, KI, KD = 10.0, 0.1, 1.0
PID_DT = 0.001
RESET_LENGTH = 0.2
N_RESETS = 15


@dataclass
class GlobalResets(ResetState):
    reset_times: list
    goals: list
    params: PendulumParams
    log: list = field(default_factory=list)

    @classmethod
    def draw(cls, seed, params: PendulumParams, t_max: float = 60.0, n: int = N_RESETS) -> "GlobalResets":
        rng = np.random.default_rng(np.random.SeedSequence(list(seed) if seed is not None else None))
        times = reset_times(rng, t_max, n)  # (before the goals: the benchmark's order of draws)
        goals = rng.uniform(-math.pi, math.pi, (n, 2))
        return cls(times, [(float(a), float(b)) for a, b in goals], params)

    def __post_init__(self):
        self._start(PIDGains(KP, KI, KD, PID_DT), (self.params.tl1, self.params.tl2))

    def _pid(self, x) -> np.ndarray:
        u = self._reset_pid.torques(self.goal, x)
        G = self._plant.gravity(float(x[0]), float(x[1]))
        B = self._plant.B
        return np.array([u[0] - B[0] * G[0], u[1] - B[1] * G[1]])

    def control(self, t: float, x: np.ndarray, inner) -> np.ndarray:
        if t >= self.reset_times[self.counter] and not self.reset_mode:
            self.reset_mode = True
            self.goal = self.goals[self.counter]
            self.reset_timer = 0.0
            self.log.append({"t_start": t, "goal": list(self.goal)})
            self.counter += 1
        if self.reset_timer > RESET_LENGTH and self.reset_mode:
            self.reset_mode = False
            self.log[-1]["t_end"] = t
        if self.reset_mode:
            u = self._pid(x)
            self.reset_timer += t - self.last_t
        else:
            u = inner.control(t, x)
        self.last_t = t
        return u
