"""A paced benchmark controller for the real-time loops' tests (realaigym simulate / hardware)."""
from __future__ import annotations

import time

import numpy as np


class SlowPaced:
    """Paced (as the entry with the thread planner): the loops run it in real time. Every
    ``every``-th call sleeps ``sleep_s`` (4.5 ms: past the 2 ms period, short of three periods);
    ``calls`` records the time of each call; the torque is a sawtooth of the call count."""

    paced = True

    def __init__(self, every: int = 10, sleep_s: float = 0.0045):
        self.every, self.sleep_s = every, sleep_s
        self.calls: list[float] = []

    def reset(self) -> None:
        self.calls.clear()

    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        self.calls.append(t)
        if len(self.calls) % self.every == 0:
            time.sleep(self.sleep_s)
        return np.array([0.01 * (len(self.calls) % 7), 0.0])
