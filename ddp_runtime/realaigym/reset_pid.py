"""The benchmark's resets (double_pendulum's GlobalPolicyTestingController): their schedule
(``reset_times``) and the PID that drives the arm to each reset's goal, joint by joint:
P = kp e clipped to +-p_limit, I = ki dt sum(e), D = kd (e_k - e_{k-1}) / dt from the third call
on, the sum clipped to the joint's torque limit (N m); e = goal - q (rad), unwrapped, and the
errors are never cleared. The v3 board (global_v3.py) and the ICRA 2025 hardware stage
(hardware.py) run it with their own gains and limits and add their own gravity compensation."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .plant import Plant


def reset_times(rng: np.random.Generator, t_max: float, n: int) -> list[float]:
    """The n scheduled reset starts (s): evenly spaced t_max / (n + 1) apart, each moved by
    U(-1, 1) s (n draws of ``rng``), then inf (no further reset)."""
    avg = t_max / float(n + 1)
    times = np.linspace(avg, t_max - avg, n) + 2.0 * (rng.random(n) - 0.5)
    return [float(t) for t in times] + [math.inf]


@dataclass(frozen=True)
class PIDGains:
    kp: float
    ki: float
    kd: float
    dt: float  # s: the PID's own dt (not the call period)
    p_limit: float = math.inf  # N m: the position term's limit


@dataclass
class ResetPID:
    """``torques(goal, q)`` -> [u1, u2] (N m) before gravity compensation; it keeps the errors."""

    gains: PIDGains
    tau_limits: tuple  # (2,) N m
    errors: tuple = field(default_factory=lambda: ([], []))

    def torques(self, goal, q) -> list[float]:
        g = self.gains
        u = []
        for j, (es, tl) in enumerate(zip(self.errors, self.tau_limits)):
            es.append(goal[j] - q[j])
            P = min(max(g.kp * es[-1], -g.p_limit), g.p_limit)
            I = g.ki * sum(es) * g.dt if g.ki else 0.0
            D = g.kd * (es[-1] - es[-2]) / g.dt if len(es) > 2 else 0.0
            u.append(min(max(P + I + D, -tl), tl))
        return u


class ResetState:
    """What the benchmark's reset wrappers (global_v3.GlobalResets, hardware.HardwareResets: each a
    dataclass with ``params``) keep between calls: the plant for the gravity compensation, the
    index of the next scheduled reset, whether a reset runs and since when (s), the last call's
    time (s) and the PID with its errors. ``_start(gains, tau_limits)`` sets them up (their
    ``__post_init__``)."""

    def _start(self, gains: PIDGains, tau_limits: tuple) -> None:
        self._plant = Plant(self.params)
        self.counter = 0
        self.reset_mode = False
        self.reset_timer = 0.0
        self.last_t = 0.0
        self._reset_pid = ResetPID(gains, tau_limits)
