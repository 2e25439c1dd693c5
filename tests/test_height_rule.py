"""The benchmark's height rule for the project's own arm runs (ddp_runtime.arm.height_rule)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.arm.height_rule import end_effector_height, height_rule
from ddp_runtime.robustness import aggregate


def _states(q1):
    q1 = np.asarray(q1, dtype=float)
    return np.column_stack([q1, np.zeros_like(q1), np.zeros_like(q1), np.zeros_like(q1)])


def test_height_of_the_tip():
    X = np.array([[0.0, 0.0, 0, 0], [math.pi, 0.0, 0, 0], [math.pi / 2, math.pi / 2, 0, 0]])
    # hanging: -(l1 + l2); upright: l1 + l2; shoulder horizontal, elbow folded up: tip at l2 above
    assert np.allclose(end_effector_height(X, 0.2, 0.3), [-0.5, 0.5, 0.3], atol=1e-15)


def test_rule_on_known_runs():
    t = np.arange(6) * 0.5
    up, down = math.pi, 0.0
    r = height_rule(t, _states([down, down, up, up, up, up]), 0.2, 0.3)
    assert r.success and r.t_swingup == 1.0 and r.line_m == pytest.approx(0.45)
    r = height_rule(t, _states([up, down, up, down, up, up]), 0.2, 0.3)
    assert r.success and r.t_swingup == 2.0  # the last dip below counts
    assert height_rule(t, _states([up] * 6), 0.2, 0.3).t_swingup == 0.0
    r = height_rule(t, _states([up, up, up, up, up, down]), 0.2, 0.3)
    assert not r.success and r.t_swingup is None
    # a bent balance with the tip above the line passes (the line is 0.45 m; this tip is at 0.486 m)
    q2 = 0.4
    bent = np.array([[math.pi - 0.1, q2, 0, 0]] * 6)
    assert end_effector_height(bent, 0.2, 0.3)[0] > 0.45
    assert height_rule(t, bent, 0.2, 0.3).success


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="l1, l2 > 0"):
        height_rule(np.zeros(2), np.zeros((2, 4)), 0.0, 0.3)
    with pytest.raises(ValueError, match="fraction"):
        height_rule(np.zeros(2), np.zeros((2, 4)), 0.2, 0.3, fraction=1.5)


def test_campaign_aggregate_counts_the_rule():
    from ddp_runtime.results import CampaignRun
    base = CampaignRun(seed=0, success=False, t_upright=None, final_q_error=0.2, final_qd_error=0.1, max_abs_u=1.0,
                       bound_violations=0, nonfinite_controls=0, fallbacks=0, steps=10, error=None,
                       step_ms={"p50": 1.0, "p99": 2.0}, wall_s=1.0, faults={}, calls=None)
    rows = [replace(base, height_rule={"success": s, "t_swingup": t, "line_m": 0.45})
            for s, t in ((True, 1.0), (True, 2.0), (False, None))]
    agg = aggregate(rows)
    h = agg["height_rule"]
    assert (h["runs"], h["successes"]) == (3, 2) and h["success_rate"] == pytest.approx(2 / 3)
    assert h["t_swingup"]["p50"] == pytest.approx(1.5)
    assert "height_rule" not in aggregate([base])  # models without the rule report none
