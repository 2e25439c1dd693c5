"""The DDP entry's friction options for the simulated ICRA 2025 hardware stage (issue 22, item 4):
the friction feed-forward of design C.1 model 1.0 (friction_ff), the friction-model plans
(friction_model: the *_friction_implicit variant with model 1.0's friction), the preset
``hardware`` and one short hardware episode with it."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.estimators import EstimatorChain, VelocityLowPass
from ddp_runtime.realaigym import hardware as H
from ddp_runtime.realaigym import scoring
from ddp_runtime.realaigym.ddp_controller import DDPFactory, friction_params, friction_torque, validate_factory
from ddp_runtime.realaigym.params import DESIGN_C1_MODEL_1_0 as M
from ddp_runtime.realaigym.presets import PresetError, load_preset, with_overrides

ROBOTS = ("pendubot", "acrobot")


@pytest.mark.parametrize("robot", ROBOTS)
def test_hardware_preset_is_tuned_with_the_friction_feed_forward(robot):
    hw, tuned = load_preset("hardware", robot), load_preset("tuned", robot)
    validate_factory(hw)
    assert hw.friction_ff == 1.0 and hw.friction_ff_slope == 20.0 and not hw.friction_model
    assert hw.qd_max == 16.0 and hw.restart_candidates == 14
    # everything else is the tuned preset's (whose v2 scores are unchanged: the new keys default off),
    # but for restart_P: the angles weighed as tuned's, the speeds more (tuned's fell after the hardware
    # stage's fast arrivals; docs/realaigym.md, "The hardware preset's recovery weights")
    assert hw.restart_P == {"pendubot": (30.0, 30.0, 1.0, 1.0), "acrobot": (30.0, 30.0, 0.5, 0.5)}[robot]
    assert hw.restart_P[:2] == tuned.restart_P[:2] and hw.restart_P[2:] > tuned.restart_P[2:]
    assert tuned.restart_candidates == 0
    assert replace(hw, friction_ff=0.0, friction_ff_slope=100.0, qd_max=None, restart_P=tuned.restart_P,
                   restart_candidates=0) == tuned
    assert tuned.friction_ff == 0.0 and not tuned.friction_model


def test_friction_torque_is_model_1_0s_law():
    qd = np.array([0.5, -0.02])
    want = M.b1 * 0.5 + M.cf1 * np.arctan(100 * 0.5), -(M.b2 * 0.02 + M.cf2 * np.arctan(100 * 0.02))
    assert np.allclose(friction_torque(qd, 1.0, 100.0), want, rtol=1e-14, atol=0)
    assert np.allclose(friction_torque(qd, 0.5, 20.0), 0.5 * np.array([M.b1 * 0.5 + M.cf1 * np.arctan(10.0),
                                                                        -(M.b2 * 0.02 + M.cf2 * np.arctan(0.4))]))
    assert np.all(friction_torque(np.zeros(2), 1.0, 100.0) == 0.0)


def test_estimator_chain_keeps_its_last_estimate():
    ch = EstimatorChain(VelocityLowPass(0.01, 2))
    assert ch.last is None
    ch.period_input(np.zeros(1), 0.002)
    out = ch.observe(np.array([0.1, 0.2, 1.0, -1.0]))
    assert np.array_equal(ch.last, out)
    ch.reset()
    assert ch.last is None


@pytest.mark.parametrize("robot", ROBOTS)
def test_feed_forward_adds_the_friction_at_the_estimate_on_both_joints(robot):
    f = DDPFactory(robot=robot, friction_ff=1.0, observer_gain=0.1, first_iterations=5)
    c = f()
    c.reset()
    x = np.array([0.0, 0.0, 0.3, -0.2])
    u = c.control(0.0, x)
    est = c.estimator.last
    assert est is not None and np.array_equal(est, x)  # the observer's first estimate: the measurement
    ff = friction_torque(x[2:], 1.0, 100.0)
    j = 0 if robot == "pendubot" else 1
    assert u[1 - j] == ff[1 - j] != 0.0  # the passive joint: the feed-forward alone
    g = DDPFactory(robot=robot, observer_gain=0.1, first_iterations=5)()
    g.reset()
    assert u[j] == pytest.approx(g.control(0.0, x)[j] + ff[j], abs=1e-12)  # the active joint: the plan's + it


@pytest.mark.parametrize("robot", ROBOTS)
def test_friction_model_plans_with_the_implicit_variant_and_model_1_0s_friction(robot):
    c = DDPFactory(robot=robot, friction_model=True, friction_model_slope=20.0, friction_ff=0.25,
                   second_order=False, first_iterations=3)()
    assert c.problem.model.name == f"{robot}_friction_implicit"
    p = c.problem.params
    assert p == friction_params(robot, 20.0, keep=0.75)
    assert (p.cf1, p.cf2, p.b1, p.b2) == pytest.approx((0.75 * M.cf1, 0.75 * M.cf2, 0.75 * M.b1, 0.75 * M.b2))
    assert (p.Ir, p.gr, p.kf) == (M.Ir, M.gr, 20.0)
    u = c.control(0.0, np.zeros(4))
    assert np.isfinite(u).all()


def test_friction_model_refuses_the_periodic_cost_and_identification():
    with pytest.raises(ValueError, match="no periodic friction variant"):
        validate_factory(DDPFactory(friction_model=True, periodic_cost=True))
    with pytest.raises(ValueError, match="rigid models only"):
        validate_factory(DDPFactory(friction_model=True, identify_params=("b1",)))


@pytest.mark.parametrize("text, needle", [("friction_ff = 1.5", "friction_ff"),
                                          ("friction_ff_slope = 0.0", "friction_ff_slope"),
                                          ("friction_model = 1", "friction_model")])
def test_bad_friction_keys_are_one_line_errors(tmp_path, text, needle):
    p = tmp_path / "p.toml"
    p.write_text(f"[x.pendubot]\n{text}\n")
    with pytest.raises(PresetError, match=needle) as e:
        load_preset("x", "pendubot", p)
    assert "\n" not in str(e.value)


def test_hardware_preset_short_hardware_episode():
    """The hardware preset (a fixed 2 ms latency: reproducible) over 4 s with one reset: the
    passive joint gets the feed-forward, within the rules' 0.5 N m."""
    f = with_overrides(load_preset("hardware", "pendubot"), latency=0.002)
    w0 = time.perf_counter()
    ep = H.run_hardware_episode(f(), "pendubot", 0, H.HardwareOptions(t_final=4.0, n_resets=1))
    wall = time.perf_counter() - w0
    assert ep.error is None and ep.safety_stop is None and len(ep.T) == 2000
    free = ~ep.in_reset
    assert np.all(np.abs(ep.U[free, 1]) <= H.PASSIVE_LIMIT) and np.abs(ep.U[free, 1]).max() > 0.05
    sc = scoring.hardware_score(ep.T, ep.Y, H.hardware_params(), 4.0)
    assert 0.0 <= sc["score"] <= 1.0
    assert wall < 120.0
