"""The public double-pendulum benchmark's success rule for the arm (RealAIGym): the end effector's
height above the shoulder, y = -l1 cos q1 - l2 cos(q1 + q2) [m], must stay above a line at
``fraction`` (0.9) of the arm's reach l1 + l2 from the swing-up time to the end of the run.

It is looser than the project's own rule (both joints within 0.1 rad of upright over the last
second): an arm balanced bent with its tip above the line passes it. The faithful re-implementation
of the leaderboards' scoring (which rows are tested, the saved CSV) is ddp_runtime.realaigym.scoring;
this is the rule itself, for the project's own runs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the benchmark's line: 0.9 of the reach (0.45 m for its 0.2 m + 0.3 m arm)
REACH_FRACTION = 0.9


@dataclass(frozen=True)
class HeightRuleResult:
    success: bool
    t_swingup: float | None  # s: first time from which every later row is above the line; None: fails
    line_m: float  # m, the height of the line

    def as_dict(self) -> dict:
        return {"success": self.success, "t_swingup": self.t_swingup, "line_m": self.line_m}


def end_effector_height(X: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """(S,) height [m] of the tip above the shoulder for the states X (S, >= 2) [rad]."""
    X = np.asarray(X, dtype=float)
    return -l1 * np.cos(X[:, 0]) - l2 * np.cos(X[:, 0] + X[:, 1])


def height_rule(t: np.ndarray, X: np.ndarray, l1: float, l2: float,
                fraction: float = REACH_FRACTION) -> HeightRuleResult:
    """The rule on a run's rows t (S,) [s], X (S, 4); the last row must be above the line."""
    if not (l1 > 0 and l2 > 0 and 0 < fraction < 1):
        raise ValueError(f"height_rule needs l1, l2 > 0 and 0 < fraction < 1, got {l1}, {l2}, {fraction}")
    line = fraction * (l1 + l2)
    below = np.flatnonzero(~(end_effector_height(X, l1, l2) > line))
    if below.size == 0:
        return HeightRuleResult(True, float(t[0]), line)
    if below[-1] == len(t) - 1:
        return HeightRuleResult(False, None, line)
    return HeightRuleResult(True, float(t[below[-1] + 1]), line)
