"""The RealAIGym entry as a thin adapter over the one Controller (issue 20, item 1): its outputs
pinned to those of its own loop before (commit d912ffa), bit for bit, with and without a latency;
Controller(clock="calls") with a latency; VelocityLowPass(filter_plan=False).

tests/data/entry_loop_d912ffa.npz holds the old loop's torques of short episodes (CASES), recorded
with this tree's generated libraries by

    PYTHONPATH=<a checkout of d912ffa> python tests/test_entry_adapter.py --record [--v3]

(the cases use only what both trees have: DDPFactory, its presets and run_episode). Rebuilt
libraries (another compiler) change the last bits of the solves: record again from d912ffa then."""
from __future__ import annotations

import hashlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "entry_loop_d912ffa.npz"

#: name -> (preset, robot, overrides, how): "episode" a 1 s closed-loop v2 episode (run_episode),
#: "scripted" the calls of _scripted (a gap of 0.2 s: a cold start; whole turns: rewraps)
CASES = {
    "pendubot_latency_0.002": ("tuned", "pendubot", dict(latency=0.002), "episode"),
    "acrobot_latency_0.010": ("tuned", "acrobot", dict(latency=0.010), "episode"),  # waits for the next slot
    "acrobot_latency_0.004": ("tuned", "acrobot", dict(latency=0.004), "episode"),
    "acrobot_filter_raw_plan_latency_0.002": ("tuned", "acrobot", dict(observer_gain=0.0, vel_filter_tau=0.01,
                                                                        filter_plan=False, latency=0.002), "episode"),
    "pendubot_filter_raw_plan": ("tuned", "pendubot", dict(observer_gain=0.0, vel_filter_tau=0.01,
                                                           filter_plan=False), "episode"),
    "pendubot_filter_plan_latency_0.004": ("tuned", "pendubot", dict(observer_gain=0.0, vel_filter_tau=0.01,
                                                                     filter_plan=True, latency=0.004), "episode"),
    "acrobot_baseline_hold_latency_0.004": ("baseline", "acrobot", dict(between="hold", latency=0.004), "episode"),
    "pendubot_gap_rewrap_latency_0.006": ("tuned", "pendubot", dict(rewrap=0.5, latency=0.006), "scripted"),
    "acrobot_gap_rewrap": ("tuned", "acrobot", dict(rewrap=0.5), "scripted"),
}

#: sha256 of the old loop's U and X (float64 bytes) over the full 10 s v2 performance episode, preset tuned
FULL_V2 = {
    ("pendubot", 0): "6d1a75c119b6e9ac09235964618f592457966566b9be84142b024c56a29af74e",
    ("pendubot", 0.002): "633272a8c2597500d59b251be78f258ad969d8a9922574eb97f8175fbbe461c5",
    ("acrobot", 0): "8c8518119a5748e4bb18dc8832b670b7bb75b7de6ab809c78a48d18a3e532d9b",
    ("acrobot", 0.002): "c95545bfcb5377f739cee7fb0abf554ec36a697e2c8e552f2d1521f68d9df6a0",
}

#: the same of the v3 global episode (seed 0: 60 s, 15 resets by the benchmark's PID), preset tuned
FULL_V3 = {"pendubot": "a94436a54be0aba20a943d2182637a030666409841d072fae53e49f56f7333bf",
           "acrobot": "4536718c8f8631eb03d6685b376706ca6a856d8531c6c7510991872953e3823e"}


def _factory(preset, robot, overrides):
    from ddp_runtime.latency import Latency
    from ddp_runtime.realaigym.presets import load_preset, with_overrides
    from dataclasses import replace
    kw = dict(overrides)
    if "latency" in kw:
        kw["latency"] = Latency.parse(kw["latency"])
    # the old loop's configuration: restart_P (the recoveries' weights after a gap) came after it
    return with_overrides(replace(load_preset(preset, robot), restart_P=None), **kw)


def _scripted(c) -> np.ndarray:
    """The benchmark's calls by hand (t += 0.002 as it accumulates them): 0.3 s, a gap of 0.2 s,
    0.3 s; q1 = 0.2 + 25 t runs through whole turns (a rewrap before the gap and after it)."""
    c.reset()
    out, t = [], 0.0
    for k in range(300):
        if k == 150:
            t += 0.2
        x = np.array([0.2 + 25.0 * t, 0.3 * math.sin(5.0 * t), 25.0, 1.5 * math.cos(5.0 * t)])
        out.append(c.control(t, x))
        t += 0.002
    return np.array(out)


def _run(name) -> np.ndarray:
    from ddp_runtime.realaigym.simulate import run_episode
    preset, robot, overrides, how = CASES[name]
    c = _factory(preset, robot, overrides)()
    if how == "scripted":
        return _scripted(c)
    ep = run_episode(c, t_final=1.0, robot=robot)
    assert ep.error is None
    return np.asarray(ep.U)


def _digest(ep) -> str:
    return hashlib.sha256(np.ascontiguousarray(ep.U, dtype=float).tobytes()
                          + np.ascontiguousarray(ep.X, dtype=float).tobytes()).hexdigest()


@pytest.mark.parametrize("name", list(CASES))
def test_the_adapter_gives_the_old_loop_s_torques(name):
    """Each case's torques equal the entry's own loop's (recorded from d912ffa), bit for bit."""
    old = np.load(DATA)[name]
    new = _run(name)
    assert new.shape == old.shape and np.array_equal(new, old), \
        (name, int(np.argmax(np.any(new != old, axis=1))) if new.shape == old.shape else new.shape)


@pytest.mark.parametrize("robot, latency", [  # one robot and latency each in the fast subset
    pytest.param(r, lat, marks=() if (r, lat) in {("pendubot", 0), ("acrobot", 0.002)} else pytest.mark.slow)
    for r, lat in FULL_V2])
def test_the_full_v2_episode_is_the_old_loop_s(robot, latency):
    """The tuned preset's 10 s v2 performance episode: U and X hash to the old loop's."""
    from ddp_runtime.realaigym.simulate import run_episode
    ep = run_episode(_factory("tuned", robot, dict(latency=latency))(), robot=robot)
    assert ep.error is None and _digest(ep) == FULL_V2[(robot, latency)]


def _v3_episode(robot):
    from ddp_runtime.realaigym import campaigns as C
    from ddp_runtime.realaigym.global_v3 import GlobalResets
    from ddp_runtime.realaigym.simulate import run_episode
    spec = C.global_specs(robot, 0)[0]
    return run_episode(_factory("tuned", robot, {})(), spec.params, spec.faults, spec.t_final, robot=robot,
                       wrapper=GlobalResets.draw(spec.global_seed, spec.params, spec.t_final))


@pytest.mark.slow
@pytest.mark.parametrize("robot", list(FULL_V3))
def test_the_v3_global_episode_is_the_old_loop_s(robot):
    """The v3 global episode (cold restarts after the gaps, whole-turn wrapping at each start, the
    multistart from fast states): U and X hash to the old loop's."""
    ep = _v3_episode(robot)
    assert ep.error is None and _digest(ep) == FULL_V3[robot]


class _FakeTime:
    """perf_counter advancing by ``tick`` s at each call: every solve's wall time is one tick."""

    def __init__(self, tick):
        self.now, self.tick = 0.0, tick

    def perf_counter(self):
        self.now += self.tick
        return self.now


def test_measured_latency_is_the_fixed_one_given_the_same_wall_times(monkeypatch):
    """latency "measured" with every solve taking 3.5 ms of (fake) wall time: each plan charged
    2 calls, the schedule and the torques those of the fixed 0.004 s (recorded from the old loop)."""
    import ddp_runtime.controller as C
    from ddp_runtime.realaigym.simulate import run_episode
    monkeypatch.setattr(C, "time", _FakeTime(0.0035))
    c = _factory("tuned", "acrobot", dict(latency="measured"))()
    ep = run_episode(c, t_final=1.0, robot="acrobot")
    assert ep.error is None and c.timing()["latency"] == "measured"
    assert c.timing()["latency_periods"]["counts"] == {"0": 1, "2": 124}
    assert np.array_equal(np.asarray(ep.U), np.load(DATA)["acrobot_latency_0.004"])


def test_the_adapter_reads_the_controller():
    """The entry keeps no loop of its own: what it reports is the Controller's."""
    from ddp_runtime.controller import Clock, Controller
    from ddp_runtime.realaigym import ddp_controller as D
    c = _factory("tuned", "pendubot", dict(latency=0.004))()
    assert isinstance(c.controller, Controller) and c.controller.clock is Clock.CALLS
    assert c.rhc is c.controller.mpc and c.controller.latency == c.f.latency
    for gone in ("_control", "_charged", "_between", "_rewrap"):
        assert not hasattr(D.DDPController, gone), gone
    x = np.zeros(4)
    c.control(0.0, x)
    assert c.last_call == "first" and c.plan is c.rhc.plan and c.t_plan == 0.0 and c.pending is None
    c.control(0.002, x)
    c.control(0.004, x)
    c.control(0.006, x)
    c.control(0.008, x)  # the replan slot (8 ms): charged 2 calls
    assert c.last_call == "replan" and c.pending is not None and c.pending[1] == 0.008 and c.t_plan == 0.0
    c.control(0.010, x)
    c.control(0.012, x)
    assert c.pending is None and c.t_plan == 0.008 and c.replans == 2
    t = c.timing()
    assert t["planner"] == "sync" and t["latency_periods"]["counts"] == {"0": 1, "2": 1} and t["latency"] == "0.004"


def _parts(**kw):
    from ddp_runtime.experiments import build_controller, make_config
    cfg = make_config("pendubot", "boxqp", duration=0.1, control_dt=0.002, estimation_enabled=False, hold=False,
                      first_iterations=20, step_iterations=2, **kw)
    return build_controller(cfg)


def test_calls_clock_with_a_latency_is_refused_with_a_log_or_a_knot_rate_estimator():
    from ddp_runtime.controller import Controller
    from ddp_runtime.experiments import build_controller, make_config
    parts = _parts()
    with pytest.raises(ValueError, match="clock 'calls' with a latency keeps no log of plans: pass record=False"):
        Controller(parts.mpc, 0.002, interpolation="linear", clock="calls", latency=0.002)
    arm = build_controller(make_config("pendubot", "boxqp", duration=0.1, control_dt=0.002))  # the arm's estimation
    assert arm.mpc.estimator is not None
    with pytest.raises(ValueError, match="needs an estimator fed every control period"):
        Controller(arm.mpc, 0.002, interpolation="linear", clock="calls", latency=0.002, record=False)
    c = Controller(parts.mpc, 0.002, interpolation="linear", clock="calls", latency=0.002, record=False)
    assert c.charged and c.timing()["latency"] == "0.002"


def test_a_filter_that_does_not_filter_the_plans():
    """VelocityLowPass(filter_plan=False) (alone or after a delay estimate in a chain): the plans
    start from its input, the policy between replans gets the filtered state; with filter_plan
    (the default) the plans start from the filtered state."""
    from ddp_runtime.controller import Controller
    from ddp_runtime.estimators import EstimatorChain, VelocityLowPass
    from ddp_runtime.mpc import RecedingHorizonController
    parts = _parts()
    x1, x2 = np.array([0.1, 0.0, 1.0, -1.0]), np.array([0.12, 0.01, 3.0, 1.0])
    for filter_plan in (False, True):
        for chained in (False, True):
            lp = VelocityLowPass(0.01, 2, filter_plan=filter_plan)
            est = EstimatorChain(lp) if chained else lp
            mpc = RecedingHorizonController(parts.problem, parts.mpc.solver_options, parts.mpc.options, estimator=est)
            c = Controller(mpc, 0.002, replan_every=1, interpolation="linear")
            c.control(x1, 0.0)
            c.control(x2, 0.002)  # a policy period: the filtered velocities
            a = 0.002 / 0.012
            filtered = np.concatenate([x2[:2], x1[2:] + a * (x2[2:] - x1[2:])])
            assert np.allclose(c.log_arrays()["policy_x"][-1], filtered, rtol=0, atol=1e-15)
            for k in range(2, 6):
                c.control(x2, 0.002 * k)  # the next knot (10 ms): a replan
            assert np.array_equal(mpc.plan.X[0], x2 if not filter_plan else mpc.estimate)
            assert not np.array_equal(mpc.estimate, x2)  # the filter still filtered
    with pytest.raises(ValueError, match="filter_plan must be true or false, got 'no'"):
        VelocityLowPass(0.01, 2, filter_plan="no")


def test_filter_plan_from_a_config_file(tmp_path):
    """[run] filter_plan (the preset key's name; default true, the entry's false) reaches the filter."""
    from ddp_runtime.experiments import ConfigError, build_controller, load_config, make_config
    f = tmp_path / "c.toml"
    f.write_text("[run]\ncontrol_dt = 0.002\nvel_filter_tau = 0.01\nfilter_plan = false\n[estimation]\nenabled = false\n")
    cfg = make_config("pendubot", "boxqp", load_config(f), duration=0.02)
    assert cfg.estimators.filter_plan is False and build_controller(cfg).estimator.parts[0].filter_plan is False
    on = make_config("pendubot", "boxqp", duration=0.02, control_dt=0.002, estimation_enabled=False, vel_filter_tau=0.01)
    assert on.estimators.filter_plan is True and build_controller(on).estimator.parts[0].filter_plan is True
    f.write_text('[run]\nfilter_plan = "no"\n')
    with pytest.raises(ConfigError, match=r"\[run\] filter_plan must be true or false"):
        make_config("pendubot", "boxqp", load_config(f))


def _record() -> None:
    """Write DATA from the tree on PYTHONPATH (the old loop: d912ffa) and print FULL_V2's digests
    (with --v3 also FULL_V3's)."""
    from ddp_runtime.realaigym.simulate import run_episode
    np.savez_compressed(DATA, **{name: _run(name) for name in CASES})
    for robot, latency in FULL_V2:
        ep = run_episode(_factory("tuned", robot, dict(latency=latency))(), robot=robot)
        print(f"    ({robot!r}, {latency!r}): {_digest(ep)!r},")
    if "--v3" in sys.argv:
        print({robot: _digest(_v3_episode(robot)) for robot in FULL_V3})


if __name__ == "__main__" and "--record" in sys.argv:
    _record()
