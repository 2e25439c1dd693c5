"""What the benchmark entry did alone, as options and parts of the one controller stack (issue 20,
item 1): feedforward interpolation (ff_interp), the held control between replans (between =
hold), the cold start after a gap in the calls (cold_gap), and the estimators of
ddp_runtime/estimators.py (velocity filter, velocity observer, chains) driving Controller; their
config keys and flags. The defaults stay the loop of before (tests/test_control_rate.py,
tests/test_latency.py); the entry through the one Controller, bit for bit against its old loop:
tests/test_entry_adapter.py."""
from __future__ import annotations

import time

import numpy as np
import pytest

from ddp_runtime.controller import Between, Controller
from ddp_runtime.estimators import EstimatorChain, VelocityLowPass, VelocityObserver
from ddp_runtime.experiments import ConfigError, build_controller, load_config, make_config
from ddp_runtime.factory import make_controller
from ddp_runtime.mpc import RecedingHorizonController

X0 = np.zeros(4)


def _parts(**kw):
    cfg = make_config("pendubot", "boxqp", duration=0.1, estimation_enabled=False, hold=False,
                      first_iterations=20, step_iterations=2, **kw)
    return cfg, build_controller(cfg)


@pytest.mark.parametrize("latency", [0, 0.002])
def test_ff_interp_blends_the_knot_feedforwards(latency):
    cfg, parts = _parts(u_max=100.0)  # a box the plan does not touch: the blend is not clipped away
    c = Controller(parts.mpc, 0.002, replan_every=2, interpolation="linear", latency=latency, ff_interp=True)
    c.control(X0, 0.0)  # the first plan (in effect at once, also with a latency)
    plan = parts.mpc.plan
    assert np.abs(plan.U[:3]).max() < 100.0 and abs(plan.U[1, 0] - plan.U[0, 0]) > 1e-3
    for j in (1, 2, 3, 6, 8):  # inside knot 0 and knot 1
        i, s = divmod(j, 5)
        s /= 5
        x = plan.X[i] + s * (plan.X[i + 1] - plan.X[i])  # on the plan's reference: no feedback
        u = c.control(x, 0.002 * j)[0]
        expect = (1 - s) * plan.U[i, 0] + s * plan.U[i + 1, 0]
        assert abs(u - expect) <= 1e-12 * max(1.0, abs(expect)), (j, u, expect)
    held = Controller(build_controller(cfg).mpc, 0.002, replan_every=2, interpolation="linear")
    held.control(X0, 0.0)
    plan = held.mpc.plan
    x = plan.X[0] + 0.4 * (plan.X[1] - plan.X[0])
    assert held.control(x, 0.004)[0] == pytest.approx(plan.U[0, 0], abs=1e-12)  # held over the knot


@pytest.mark.parametrize("latency", [0, 0.002])
def test_hold_applies_the_plan_s_first_control_between_replans(latency):
    _, parts = _parts()
    c = Controller(parts.mpc, 0.002, replan_every=1, between="hold", latency=latency)
    assert c.between is Between.HOLD
    u0 = c.control(X0, 0.0).copy()
    rng = np.random.default_rng(0)
    for k in (1, 2, 3, 4):  # the rest of the knot: whatever the state, the same control
        assert np.array_equal(c.control(X0 + 0.3 * rng.standard_normal(4), 0.002 * k), u0)
    u5 = c.control(X0, 0.010)  # the next replan
    if latency == 0:
        assert np.array_equal(u5, np.clip(parts.mpc.plan.U[0], -5, 5))


def test_cold_gap_starts_over_from_the_state_after_the_gap():
    _, parts = _parts()
    c = Controller(parts.mpc, 0.002, replan_every=1, cold_gap=0.05)
    c.control(X0, 0.0)
    c.control(X0, 0.002)
    assert c.restarts == 0
    x_new = np.array([0.5, -0.2, 1.0, 0.0])
    c.control(x_new, 0.002 + 0.04)  # a gap within cold_gap: the same run
    assert c.restarts == 0
    c.control(x_new, 0.2)  # 0.158 s without a call: a new start
    assert c.restarts == 1 and np.array_equal(parts.mpc.plan.X[0], x_new)
    assert parts.mpc.step_index == parts.mpc.options.replan_every  # the MPC was reset: one solve since
    t = c.timing()
    assert t["cold"]["n"] == 1 and t["first"]["n"] == 1, t


def test_a_cold_start_with_a_latency_is_charged():
    _, parts = _parts()
    c = Controller(parts.mpc, 0.002, replan_every=1, cold_gap=0.05, latency=0.004)  # 2 periods
    c.control(X0, 0.0)
    x_new = np.array([0.5, -0.2, 1.0, 0.0])
    u = c.control(x_new, 0.5)
    assert c.restarts == 1 and np.all(u == 0.0)  # the neutral control until the cold plan takes effect
    assert np.all(c.control(x_new, 0.502) == 0.0)
    c.step(x_new, 252)  # 0.504 s: two periods after its measurement
    assert c.timing()["latency_periods"]["max"] == 2


def test_bad_options_are_one_line_errors():
    _, parts = _parts()
    for kw, msg in [(dict(between="sometimes"), "unknown between 'sometimes'; choose from policy, hold"),
                    (dict(cold_gap=0.0), "cold_gap must be a positive number of seconds"),
                    (dict(cold_gap=True), "cold_gap must be a positive number of seconds"),
                    (dict(ff_interp="yes"), "ff_interp must be true or false"),
                    (dict(clock="wall"), "unknown clock 'wall'; choose from periods, calls"),
                    (dict(clock="calls"), "clock 'calls' interpolates the plan linearly: interpolation 'linear'"),
                    (dict(clock="calls", interpolation="linear", latency=0.002), "keeps no log of plans"),
                    (dict(clock="calls", interpolation="linear", planner="thread"), "keeps no log of plans")]:
        with pytest.raises(ValueError, match=msg):
            Controller(parts.mpc, 0.002, **kw)


def test_the_options_from_a_config_file_and_flags(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[run]\nff_interp = true\nbetween = "hold"\ncold_gap = 0.05\ncontrol_dt = 0.002\n')
    cfg = make_config("pendubot", "boxqp", load_config(f), duration=0.02)
    c = make_controller(cfg)
    assert c.ff_interp and c.between is Between.HOLD and c.cold_gap == 0.05
    d = make_controller(make_config("pendubot", "boxqp", duration=0.02))
    assert not d.ff_interp and d.between is Between.POLICY and d.cold_gap is None
    for text, msg in [('between = "never"', "unknown between 'never'"), ("cold_gap = -1", "cold_gap must be a positive"),
                      ('ff_interp = "on"', "ff_interp must be true or false")]:
        f.write_text(f"[run]\n{text}\n")
        with pytest.raises(ConfigError, match=msg):
            make_config("pendubot", "boxqp", load_config(f))
    from ddp_runtime.cli import build_parser
    from ddp_runtime.runflags import overrides
    o = overrides(build_parser().parse_args(["swingup", "--out", str(tmp_path), "--ff-interp", "--between", "hold",
                                              "--cold-gap", "0.05"]))
    assert (o["ff_interp"], o["between"], o["cold_gap"]) == (True, "hold", 0.05)


def test_the_velocity_observer_drives_the_controller_every_period():
    """An estimators.VelocityObserver as the MPC's estimator: the controller (5 periods per knot)
    feeds it every period (observe / observe_between, period_input), and plans and policy use its
    estimate; the same observer fed by hand gives the same estimates."""
    cfg, parts = _parts()
    obs = VelocityObserver(parts.model, parts.problem.params, 0.1)
    mpc = RecedingHorizonController(parts.problem, parts.mpc.solver_options, parts.mpc.options, estimator=obs)
    c = Controller(mpc, 0.002, replan_every=1)
    ref = VelocityObserver(parts.model, parts.problem.params, 0.1)
    rng = np.random.default_rng(1)
    u_prev = None
    for k in range(8):
        x = 0.05 * rng.standard_normal(4)
        u = c.control(x, 0.002 * k)
        if u_prev is not None:
            ref.period_input(u_prev, 0.002)
        est = ref.observe(x)
        assert np.array_equal(obs.x, est), k
        assert np.array_equal(c.log_arrays()["policy_x"][-1], est), k
        u_prev = u.copy()


def test_the_estimators_by_hand():
    lp = VelocityLowPass(0.01, 2)
    x1, x2 = np.array([0.1, 0.2, 1.0, -1.0]), np.array([0.2, 0.1, 3.0, 1.0])
    assert np.array_equal(lp.observe(x1), x1)  # the first measurement as it is
    lp.period_input(None, 0.002)
    a = 0.002 / 0.012
    assert np.allclose(lp.observe(x2), [0.2, 0.1, 1.0 + a * 2.0, -1.0 + a * 2.0], rtol=0, atol=1e-15)
    chain = EstimatorChain(VelocityLowPass(0.01, 2), VelocityLowPass(0.02, 2))
    chain.observe(x1)
    chain.period_input(None, 0.002)
    v1 = x1[2:] + a * (x2[2:] - x1[2:])
    b = 0.002 / 0.022
    assert np.allclose(chain.observe(x2)[2:], x1[2:] + b * (v1 - x1[2:]), rtol=0, atol=1e-15)
    _, parts = _parts()
    obs = VelocityObserver(parts.model, parts.problem.params, 0.5, q_gain=0.0)
    obs.observe(x1)
    obs.shift(np.array([2 * np.pi, 0, 0, 0]))
    assert obs.x[0] == pytest.approx(0.1 - 2 * np.pi)
    for make, msg in [(lambda: VelocityLowPass(0.0, 2), "vel_filter_tau must be a finite number > 0"),
                      (lambda: VelocityObserver(parts.model, parts.problem.params, 1.5), "observer_gain must be"),
                      (lambda: VelocityObserver(parts.model, parts.problem.params, 0.1, -1.0),
                       "observer_q_gain must be a finite number >= 0"),
                      (lambda: EstimatorChain(), "needs at least one estimator"),
                      (lambda: EstimatorChain(object()), "does not run every period")]:
        with pytest.raises(ValueError, match=msg):
            make()


def test_one_class_named_controller_and_no_controller_stack_in_the_entry():
    """One class named Controller in the code base (the benchmark's interface is
    realaigym.simulate.BenchmarkController); the entry subclasses no part of the controller stack
    (its cold solve is the MPC's options) and shares the stack's Between."""
    import ast
    from pathlib import Path

    from ddp_runtime.realaigym import ddp_controller
    root = Path(__file__).resolve().parents[1]
    named = [f"{p.relative_to(root)}" for pkg in ("ddp_runtime", "codegen", "examples")
             for p in sorted((root / pkg).rglob("*.py"))
             for node in ast.walk(ast.parse(p.read_text())) if isinstance(node, ast.ClassDef) and node.name == "Controller"]
    assert named == ["ddp_runtime/controller.py"], named
    tree = ast.parse(Path(ddp_controller.__file__).read_text())
    bases = {ast.unparse(b) for node in ast.walk(tree) if isinstance(node, ast.ClassDef) for b in node.bases}
    assert not bases & {"RecedingHorizonController", "Controller"}, bases
    assert ddp_controller.Between is Between


def test_period_estimators_from_the_configuration(tmp_path):
    """[run] vel_filter_tau / observer_gain / observer_q_gain / delay_max_steps (the entry's names)
    build one EstimatorChain fed every control period: the delay estimate first, then the observer
    or the filter; they replace the arm's online estimation and need control_dt < dt."""
    from ddp_runtime.delay import DelayEstimator
    f = tmp_path / "c.toml"
    f.write_text("[run]\ncontrol_dt = 0.002\nobserver_gain = 0.1\nobserver_q_gain = 0.25\ndelay_max_steps = 5\n"
                 "[estimation]\nenabled = false\n")
    cfg = make_config("pendubot", "boxqp", load_config(f), duration=0.02)
    est = build_controller(cfg).estimator
    assert isinstance(est, EstimatorChain) and [type(p) for p in est.parts] == [DelayEstimator, VelocityObserver]
    assert est.parts[0].max_steps == 5 and est.parts[0].dt == 0.002 and est.parts[1].q_gain == 0.25
    lp = build_controller(make_config("pendubot", "boxqp", duration=0.02, control_dt=0.002, estimation_enabled=False,
                                      vel_filter_tau=0.01)).estimator
    assert [type(p) for p in lp.parts] == [VelocityLowPass] and lp.parts[0].tau == 0.01
    for kw, msg in [(dict(control_dt=0.002, observer_gain=0.1), "replace the arm's online estimation"),
                    (dict(observer_gain=0.1, estimation_enabled=False), "need control_dt < dt"),
                    (dict(control_dt=0.002, estimation_enabled=False, observer_gain=0.1, vel_filter_tau=0.01),
                     "both estimate the velocities: choose one"),
                    (dict(observer_gain=1.5), "observer_gain must be a finite number >= 0 and <= 1"),
                    (dict(delay_max_steps=-1), "delay_max_steps must be an integer >= 0")]:
        with pytest.raises(ConfigError, match=msg):
            make_config("pendubot", "boxqp", **kw)


def test_a_swingup_run_feeds_the_period_estimators():
    from ddp_runtime.experiments import run_swingup
    cfg = make_config("pendubot", "boxqp", duration=0.1, control_dt=0.002, estimation_enabled=False,
                      observer_gain=0.1, delay_max_steps=5)
    r = run_swingup(cfg)
    e = r.summary.estimation
    assert e["period_estimators"] == ["DelayEstimator", "VelocityObserver"] and e["delay_estimate"] == 0
    # the policy between the knots used the observer's estimates, not the measurements
    plans = r.run.plans
    assert not np.array_equal(plans["policy_x"][1:], r.run.X[1:-1])


@pytest.mark.slow
def test_the_observer_swingup_succeeds():
    from ddp_runtime.experiments import run_swingup
    cfg = make_config("pendubot", "boxqp", control_dt=0.002, estimation_enabled=False, observer_gain=0.1)
    assert run_swingup(cfg).summary.success


def test_wrap_on_start_takes_whole_turns_off_as_the_entry_does():
    """Controller(wrap_on_start): the offset 2 pi floor((x - x* + pi) / 2 pi) on the angles, fixed
    at the start, the plan made from the shifted state; the entry's rule (q1 in [0, 2 pi), q2 in
    [-pi, pi] for the target (pi, 0)) gives the same turns."""
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    _, parts = _parts()
    c = Controller(parts.mpc, 0.002, wrap_on_start=True, cold_gap=0.05)
    x = np.array([2 * np.pi + 0.1, -2 * np.pi + 0.2, 0.3, -0.1])
    c.control(x, 0.0)
    assert np.allclose(c.offset, [2 * np.pi, -2 * np.pi, 0, 0], atol=0) and np.array_equal(parts.mpc.plan.X[0], x - c.offset)
    c.control(x + 0.01, 0.002)
    assert np.allclose(c.offset, [2 * np.pi, -2 * np.pi, 0, 0], atol=0)  # fixed for the run
    c.control(np.array([-3.0, 7.0, 0, 0]), 1.0)  # after a gap: a new start, a new offset
    assert c.restarts == 1 and np.allclose(c.offset, [-2 * np.pi, 2 * np.pi, 0, 0], atol=0)
    entry = DDPFactory(robot="pendubot", horizon=20, first_iterations=1, step_iterations=1)()
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = np.concatenate([rng.uniform(-15, 15, 2), rng.normal(0, 1, 2)])
        entry.reset()
        entry.control(0.0, x)
        c.reset()
        c.control(x, 0.0)
        assert np.array_equal(entry.offset, c.offset), (x, entry.offset, c.offset)
    plain = Controller(build_controller(make_config("pendubot", "boxqp", duration=0.1)).mpc, 0.002)
    plain.control(np.array([2 * np.pi + 0.1, 0, 0, 0]), 0.0)
    assert plain.offset is None


def test_a_seed_model_starts_the_cold_solve_of_a_periodic_cost():
    """seed_model (config [run], --seed-model): the periodic-cost pendubot's cold solve also starts
    from the quadratic model's plan, as the entry's periodic cost does (its cost is stationary at rest
    hanging: DDP from zeros does not move)."""
    cfg = make_config("pendubot_periodic", "boxqp", duration=0.02, seed_model="pendubot")
    parts = build_controller(cfg)
    assert parts.mpc.seed_solver is not None and parts.mpc.multistart
    _, plan, _, _ = parts.mpc.control(parts.problem.x0)
    # without the globalised start's restarts (restart_seeds 0; docs/global_swingup.md) DDP from zeros stays put
    alone = build_controller(make_config("pendubot_periodic", "boxqp", duration=0.02, restart_seeds=0)).mpc
    _, flat, _, _ = alone.control(parts.problem.x0)
    assert plan.cost < flat.cost and np.abs(plan.U).max() > np.abs(flat.U).max()
    assert alone.stationary_restarts == 0 and parts.mpc.stationary_restarts == 0  # the seed's plan moves
    with pytest.raises(ConfigError, match="seed_model must be a name"):
        make_config("pendubot", "boxqp", seed_model="")
    with pytest.raises(ValueError, match="but model 'cartpole' takes"):  # another family: one line
        build_controller(make_config("pendubot", "boxqp", duration=0.02, seed_model="cartpole"))


@pytest.mark.slow  # CLI episodes (5-8 s)
def test_the_benchmark_flags_override_the_preset(tmp_path):
    """realaigym's flags for the entry's knobs, with the names of the swing-up's (--dt,
    --replan-every, --ff-interp, --cold-multistart, --wrap-on-start, --cold-gap,
    --delay-max-steps): recorded in scores.json's controller_config; bad values one line."""
    import json
    import subprocess
    import sys
    out = tmp_path / "perf"
    base = [sys.executable, "-m", "ddp_runtime", "realaigym", "performance", "--robot", "pendubot", "--no-progress"]
    r = subprocess.run(base + ["--out", str(out), "--dt", "0.01", "--replan-every", "1", "--no-ff-interp",
                               "--no-cold-multistart", "--no-wrap-on-start", "--cold-gap", "0.1",
                               "--delay-max-steps", "0", "--rewrap", "0.5"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    cc = json.loads((out / "scores.json").read_text())["controller_config"]
    assert (cc["dt"], cc["replan_every"], cc["ff_interp"], cc["cold_multistart"], cc["wrap_on_start"],
            cc["cold_gap"], cc["delay_max_steps"], cc["rewrap"]) == (0.01, 1, False, False, False, 0.1, 0, 0.5)
    r = subprocess.run(base + ["--out", str(tmp_path / "bad"), "--dt", "0.005"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == \
        "python -m ddp_runtime realaigym: error: dt must be a multiple of the benchmark's 2 ms, got 0.005"


@pytest.mark.parametrize("latency", [0, 0.002])
def test_rewrap_shifts_the_plans_with_the_turns(latency):
    """rewrap h: an angle more than pi + h from its target gets its turns re-chosen at once; the
    plans in effect move with it, so that call's control is the one without the shift, and the
    MPC's plan (the next warm start) is the same plan one turn lower."""
    _, pa = _parts(u_max=100.0)  # a box the controls do not reach: the feedback shows
    _, pb = _parts(u_max=100.0)
    a = Controller(pa.mpc, 0.002, replan_every=2, rewrap=0.5, latency=latency)
    b = Controller(pb.mpc, 0.002, replan_every=2, latency=latency)
    x = np.array([0.1, 0.0, 0.0, 0.0])
    for k in range(3):
        assert np.array_equal(a.control(x, 0.002 * k), b.control(x, 0.002 * k))
    far = np.array([2 * np.pi + 0.7, 0.0, 0.5, 0.0])  # q1 - pi = pi + 0.7 > pi + 0.5 from the target
    ua, ub = a.control(far, 0.006), b.control(far, 0.006)  # a policy period (a replan every 2 knots, 20 ms)
    assert a.rewraps == 1 and np.allclose(a.offset, [2 * np.pi, 0, 0, 0], atol=0)
    assert np.allclose(ua, ub, rtol=0, atol=1e-9), (ua, ub)
    assert np.abs(ua).max() < 100.0 and abs(b.control(far - [2 * np.pi, 0, 0, 0], 0.008)[0] - ub[0]) > 1e-3
    assert np.allclose(pa.mpc.plan.X, pb.mpc.plan.X - np.array([2 * np.pi, 0, 0, 0]), rtol=0, atol=1e-12)
    assert b.rewraps == 0 and b.offset is None
    with pytest.raises(ValueError, match="rewrap must be a positive number \\(rad\\)"):
        Controller(pa.mpc, 0.002, rewrap=0.0)
    with pytest.raises(ValueError, match="not with the thread planner"):
        Controller(pa.mpc, 0.002, rewrap=0.5, planner="thread")
    cfg = make_config("pendubot", "boxqp", duration=0.02, rewrap=0.3)
    assert make_controller(cfg).rewrap == 0.3
    with pytest.raises(ConfigError, match=r"rewrap must be a positive number \(rad\)"):
        make_config("pendubot", "boxqp", rewrap=-1.0)


def _counting_mpc(monkeypatch, **options):
    """A cold-multistart MPC with ``options`` replaced, a state x, DDP's plain plan from zeros at x
    (first_iterations, no budget) and the list every DDPSolver.solve from here on appends to."""
    from dataclasses import replace
    from ddp_runtime.ddp import DDPSolver
    _, parts = _parts(cold_multistart=True)
    m = parts.mpc
    m.options = replace(m.options, **options)
    x = np.array([0.5, -0.2, 1.0, 0.0])
    plain = DDPSolver(m.problem, m.solver_options).solve(None, x0=x, max_iterations=m.options.first_iterations,
                                                         budget=False)
    solves = []
    real = DDPSolver.solve
    monkeypatch.setattr(DDPSolver, "solve", lambda self, *a, **k: solves.append(1) or real(self, *a, **k))
    return m, x, plain, solves


def test_restart_multistart_off_restarts_by_ddp_from_zero_controls(monkeypatch):
    """MPCOptions.restart_multistart = False: a cold solve after restart() is DDP from zeros alone
    (its plan, one solve); reset() (a new run) keeps the multistart (its three solves)."""
    from dataclasses import replace
    m, x, plain, solves = _counting_mpc(monkeypatch, restart_multistart=False)
    m.reset()
    m.control(x)
    assert len(solves) == 3  # DDP, iLQR, DDP from iLQR's plan
    solves.clear()
    m.restart()
    single = m.control(x)[1]
    assert len(solves) == 1
    np.testing.assert_array_equal(single.U, plain.U)
    solves.clear()
    m.restart()
    m.options = replace(m.options, restart_multistart=True)
    m.control(x)
    assert len(solves) == 3


def test_restart_P_weighs_the_plans_after_a_restart_until_the_hold_or_the_next_run(tmp_path):
    """MPCOptions.restart_P: after restart() the solver's stage weights are diag(restart_P) at every
    knot and the plan is the solve of that problem; reset() (a new run) restores the problem's P;
    with a hold mode, entering the hold switches to hold_P and leaving it back to restart_P. From a config file's
    model table (`[pendubot] restart_P`) to the MPC; bad values are one-line errors."""
    from dataclasses import replace
    from ddp_runtime.ddp import DDPSolver
    from ddp_runtime.mpc import MPCOptions
    rp = (30.0, 30.0, 8e-3, 8e-3)
    f = tmp_path / "c.toml"
    f.write_text(f"[pendubot]\nrestart_P = {list(rp)}\n")
    cfg = make_config("pendubot", "boxqp", load_config(f), duration=0.1, estimation_enabled=False, hold=False,
                      first_iterations=20, step_iterations=2)
    assert cfg.mpc.restart_P == rp
    m = build_controller(cfg).mpc
    assert m.options.restart_P == rp
    base = m.problem.stage_weights().copy()
    x = np.array([0.5, -0.2, 1.0, 0.0])
    m.control(x)
    np.testing.assert_array_equal(m.problem.stage_weights(), base)  # the first run: P
    m.restart()
    np.testing.assert_array_equal(m.problem.stage_weights(), np.broadcast_to(np.diag(rp), base.shape))
    plan = m.control(x)[1]
    weighted = replace(m.problem, P_seq=np.broadcast_to(np.diag(rp), base.shape).copy())
    ref = DDPSolver(weighted, m.solver_options).solve(None, x0=x, max_iterations=m.options.first_iterations,
                                                      budget=False)
    np.testing.assert_array_equal(plan.U, ref.U)  # the cold plan of the re-weighted problem
    unweighted = DDPSolver(replace(m.problem, P_seq=None), m.solver_options).solve(
        None, x0=x, max_iterations=m.options.first_iterations, budget=False)
    assert np.abs(plan.U - unweighted.U).max() > 0.1  # and not the plan of P
    m.reset()
    np.testing.assert_array_equal(m.problem.stage_weights(), base)
    # with a hold mode: restart_P until the hold is entered, hold_P in it, restart_P after leaving it
    hold = (1.0, 1.0, 0.3, 0.3)
    m.options = replace(m.options, hold_P=hold, hold_enter=(0.2, 0.2, 1.0, 1.0), hold_exit=(0.4, 0.4, 2.0, 2.0))
    m.restart()
    m._update_hold(np.array([np.pi, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(m.problem.stage_weights(), np.broadcast_to(np.diag(hold), base.shape))
    m._update_hold(np.array([0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(m.problem.stage_weights(), np.broadcast_to(np.diag(rp), base.shape))
    m.reset()
    m._update_hold(np.array([np.pi, 0.0, 0.0, 0.0]))
    m._update_hold(np.array([0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(m.problem.stage_weights(), base)  # a new run: P outside the hold
    with pytest.raises(ValueError, match="restart_P must be finite numbers >= 0"):
        MPCOptions(restart_P=(1.0, -1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="restart_P and terminal_slide"):
        MPCOptions(restart_P=rp, terminal_slide=True)
    f.write_text("[pendubot]\nrestart_P = [1.0, 2.0]\n")
    with pytest.raises(ConfigError, match="restart_P"):
        make_config("pendubot", "boxqp", load_config(f))


def test_restart_candidates_defer_the_restart_multistart_one_start_per_replan(monkeypatch):
    """MPCOptions.restart_candidates = 2: after restart() the cold solve is DDP from zeros alone (the
    plain solve's plan), and the next two replans each solve one more start from the state they
    start from (the multistart's iLQR start, then the first of global_start.seed_controls); the
    candidate's plan waits as a second warm start: the next replan starts from the candidate's
    rollout exactly when that rollout from its state is cheaper than the shifted plan's
    (restart_candidate_wins). reset() (a new run) keeps the multistart at once."""
    from ddp_runtime.mpc import shift_plan
    m, x, plain, solves = _counting_mpc(monkeypatch, restart_candidates=2)
    m.reset()
    m.control(x)
    assert len(solves) == 3 and not m.candidate_due  # a new run: the multistart at once, no candidates
    m.restart()
    solves.clear()
    m.solve_from(m.prepare(x))
    assert len(solves) == 1 and m.candidate_due
    np.testing.assert_array_equal(m.plan.U, plain.U)
    assert m.solve_candidate(x) > 0 and len(solves) == 3  # iLQR from zeros, DDP from its plan
    assert m.candidate_plan is not None and m.restart_candidates_tried == 1
    wins = []
    for step in range(2):
        cand = m.candidate_plan
        x_next = m.plan.X[m.options.replan_every] + np.array([0.02, -0.01, 0.0, 0.05])
        shifted = m.warm_start(x_next).J
        Xs, Cs, Ks = shift_plan(cand, m.options.replan_every)
        cand_J = m.solver.rollout(x_next, Xs, Cs, np.zeros_like(Cs), Ks, 0.0).J
        before = m.restart_candidate_wins
        m.control(x_next)  # the synchronous step: the replan, then the next candidate if one is due
        wins.append(m.restart_candidate_wins - before)
        assert wins[-1] == int(cand_J < shifted), (step, cand_J, shifted)
        if step == 0:
            assert m.restart_candidates_tried == 2 and m.candidate_plan is not None and not m.candidate_due
    assert m.candidate_plan is None and m.restart_candidates_tried == 2
    with pytest.raises(ConfigError, match="restart_candidates"):
        make_config("pendubot", "boxqp", restart_candidates=-1)


@pytest.mark.parametrize("planner", ["sync", "thread"])
def test_a_restart_candidate_keeps_the_planner_busy_not_the_plan(planner, monkeypatch):
    """With a measured latency a replan takes effect after its own solve, and a restart's candidate
    (compute_candidate, claimed here to take 50 ms) keeps the planner busy: no replan starts until it
    is done (sync: its time charged; thread: its job on the worker), then the replans go on."""
    from dataclasses import replace
    _, parts = _parts(cold_multistart=True)
    m = parts.mpc
    m.options = replace(m.options, restart_candidates=1)
    real = m.compute_candidate
    monkeypatch.setattr(m, "compute_candidate",
                        lambda x, origin=None: (real(x, origin)[0], 0.05) if m.candidate_due else (None, 0.0))
    with Controller(m, 0.002, replan_every=2, latency="measured", cold_gap=0.05, planner=planner) as c:
        x = np.array([0.3, 0.0, 0.0, 0.0])
        for k in range(5):
            c.control(x, 0.002 * k)
        k0 = 100  # a gap of 190 ms: a restart
        kinds = []
        for k in range(k0, k0 + 120):
            c.control(x, 0.002 * k)
            kinds.append(c.last_call)
            if planner == "thread":
                time.sleep(0.001)  # (the worker's 50 ms are not claimed there: it gets real time)
        assert kinds[0] == "cold" and m.restart_candidates_tried == 1
        replans = [i for i, kd in enumerate(kinds) if kd == "replan"]
        assert replans, kinds
        if planner == "sync":
            assert replans[0] >= 0.05 / 0.002, replans[:3]  # the cold plan's candidate: 25 periods at least
        assert len(replans) >= 2
        rc = c.timing()["restart_candidates"]
        assert rc["tried"] == 1 and rc["wins"] == m.restart_candidate_wins


def test_a_candidate_computed_knots_ago_is_shifted_by_the_knots_since_its_state(monkeypatch):
    """compute_candidate solves the next deferred start on the candidates' own solver without
    touching the plan in effect; offered two replans later (offer_candidate), the replan rolls it
    out shifted by the knots since the candidate's state (its origin), and starts from it exactly
    when that rollout is cheaper than the shifted plan's."""
    from ddp_runtime.mpc import RestartCandidate, shift_plan
    m, x, plain, solves = _counting_mpc(monkeypatch, restart_candidates=1)
    m.restart()
    m.solve_from(m.prepare(x))
    plan_before, origin = m.plan, m.step_index
    cand, wall = m.compute_candidate(x)
    assert isinstance(cand, RestartCandidate) and wall > 0 and cand.origin == origin
    assert m.plan is plan_before and m.candidate_plan is None and not m.candidate_due
    assert m.compute_candidate(x) == (None, 0.0)  # none due any more
    r = m.options.replan_every
    x1 = m.plan.X[r] + np.array([0.01, 0.0, 0.0, 0.02])
    m.solve_from(x1)  # a replan without the candidate
    x2 = m.plan.X[r] + np.array([0.02, -0.01, 0.0, 0.05])
    shifted = m.warm_start(x2).J
    Xs, Cs, Ks = shift_plan(cand.plan, 2 * r)  # its state was two replans (2 r knots) before x2's
    cand_J = m.solver.rollout(x2, Xs, Cs, np.zeros_like(Cs), Ks, 0.0).J
    m.offer_candidate(cand)
    assert m.candidate_plan is cand.plan
    before = m.restart_candidate_wins
    m.solve_from(x2)
    assert m.restart_candidate_wins - before == int(cand_J < shifted) and m.candidate_plan is None
    with pytest.raises(TypeError, match="RestartCandidate"):
        m.offer_candidate(cand.plan)


def test_ilqr_candidates_solve_the_restart_candidates_by_ilqr(monkeypatch):
    """MPCOptions.ilqr_candidates: a restart's candidate (here the multistart's "ilqr" start: iLQR from
    zeros, then from its plan) is solved by iLQR throughout, equal to a solver built for iLQR (1e-9);
    the cold plan stays full DDP; without the option the second solve is full DDP (another plan)."""
    from dataclasses import replace
    from ddp_runtime.ddp import DDPSolver
    m, x, plain, _ = _counting_mpc(monkeypatch, restart_candidates=1, ilqr_candidates=True)
    its = m.options.first_iterations
    m.restart()
    m.solve_from(m.prepare(x))
    np.testing.assert_array_equal(m.plan.U, plain.U)  # the cold plan: DDP from zeros, full DDP
    cand, _ = m.compute_candidate(x)
    gn = DDPSolver(m.problem, replace(m.solver_options, second_order=False))
    pre = gn.solve(None, x0=x, max_iterations=its, budget=False)
    post = gn.solve(pre.U, x0=x, max_iterations=its, budget=False)
    best = min((pre, post), key=lambda r: r.cost)
    scale = max(1.0, float(np.abs(best.U).max()))
    assert np.abs(cand.plan.U - best.U).max() <= 1e-9 * scale
    assert abs(cand.plan.cost - best.cost) <= 1e-9 * max(1.0, abs(best.cost))
    m.options = replace(m.options, ilqr_candidates=False)
    m.restart()
    m.solve_from(m.prepare(x))
    full, _ = m.compute_candidate(x)
    ddp = DDPSolver(m.problem, m.solver_options).solve(pre.U, x0=x, max_iterations=its, budget=False)
    assert np.abs(full.plan.U - min((pre, ddp), key=lambda r: r.cost).U).max() <= 1e-9 * scale
    assert np.abs(full.plan.U - cand.plan.U).max() > 1e-6  # the two methods are told apart


def test_restart_candidates_beside_delay_no_replan_sync_charged(monkeypatch):
    """restart_candidates_beside with the sync planner and a measured latency: a candidate claimed to
    take 50 ms keeps no replan waiting (they go on at their slots), and its plan is offered to the
    first replan at or after the replan's and its own time (rounded up to periods), not before."""
    from dataclasses import replace
    _, parts = _parts(cold_multistart=True)
    m = parts.mpc
    m.options = replace(m.options, restart_candidates=1, restart_candidates_beside=True)
    real = m.compute_candidate
    computed, offered = [], []
    monkeypatch.setattr(m, "compute_candidate",
                        lambda x, origin=None: (real(x, origin)[0], 0.05) if m.candidate_due else (None, 0.0))
    real_offer = m.offer_candidate
    monkeypatch.setattr(m, "offer_candidate", lambda c: offered.append(k) or real_offer(c))
    with Controller(m, 0.002, replan_every=2, latency="measured", cold_gap=0.05) as c:
        x = np.array([0.3, 0.0, 0.0, 0.0])
        for k in range(5):
            c.control(x, 0.002 * k)
        k0 = 100  # a gap of 190 ms: a restart
        kinds, in_effect = [], []
        for k in range(k0, k0 + 80):
            c.control(x, 0.002 * k)
            kinds.append(c.last_call)
            if m.restart_candidates_tried and not computed:
                computed.append(k)
            if c.plan is not None and not in_effect:
                in_effect.append(k)  # the cold plan takes effect (its own wall time charged)
        assert kinds[0] == "cold" and m.restart_candidates_tried == 1
        replans = [k0 + i for i, kd in enumerate(kinds) if kd == "replan"]
        # no replan waited 50 ms for the candidate: the first comes within 25 periods of the cold plan
        # taking effect (that plan's own measured time, which a loaded machine stretches, not counted)
        assert replans and replans[0] < in_effect[0] + 25, (replans[:3], in_effect, computed)
        assert computed[0] == k0  # the candidate follows the cold plan, solved in the cold call
        ready = in_effect[0] + 25  # the cold plan's own charged periods, then the candidate's 25
        assert len(offered) == 1 and offered[0] in replans and offered[0] >= ready
        assert all(k < ready for k in replans if k < offered[0])  # the first replan after it
        assert c.timing()["candidate"]["n"] == 1


def test_restart_candidates_beside_run_on_a_second_worker_thread(monkeypatch):
    """restart_candidates_beside with the thread planner: the candidate runs on a thread of its own
    ("ddp-candidates") while the replans go on on the planner's worker; once it is done its plan is
    offered to the next replan; close() stops both workers."""
    import threading
    from dataclasses import replace
    _, parts = _parts(cold_multistart=True)
    m = parts.mpc
    m.options = replace(m.options, restart_candidates=1, restart_candidates_beside=True)
    real = m.compute_candidate
    ran = {}

    def slow(x, origin=None):
        ran["thread"] = threading.current_thread().name
        ran["t0"] = time.perf_counter()
        out = real(x, origin)
        time.sleep(0.08)  # a long candidate
        ran["t1"] = time.perf_counter()
        return out

    monkeypatch.setattr(m, "compute_candidate", slow)
    offered = []
    real_offer = m.offer_candidate
    monkeypatch.setattr(m, "offer_candidate", lambda cand: offered.append(time.perf_counter()) or real_offer(cand))
    replan_times = []
    c = Controller(m, 0.002, replan_every=2, latency="measured", cold_gap=0.05, planner="thread")
    try:
        x = np.array([0.3, 0.0, 0.0, 0.0])
        for k in range(5):
            c.control(x, 0.002 * k)
        for k in range(100, 100 + 150):
            c.control(x, 0.002 * k)
            if c.last_call == "replan":
                replan_times.append(time.perf_counter())
            time.sleep(0.002)
        assert ran["thread"].startswith("ddp-candidates")
        during = [t for t in replan_times if ran["t0"] < t < ran["t1"]]
        assert len(during) >= 2, (len(replan_times), ran)  # the replans went on beside it
        assert len(offered) == 1 and offered[0] >= ran["t1"]
        assert c.timing()["candidate"]["n"] == 1 and m.restart_candidates_tried == 1
    finally:
        c.close()
    assert c._executor is None and c._cand_executor is None


def test_a_late_candidate_brings_its_multipliers_shifted_like_its_plan(tmp_path, monkeypatch):
    """With state bounds a winning candidate's multipliers (its augmented-Lagrangian Y) replace the
    plan's, shifted by the knots since the candidate's state, as its plan is: the solve that
    starts from a candidate computed two replans (2 r knots) before gets its Y shifted by 2 r."""
    from dataclasses import replace
    import ddp_runtime.mpc as mpc_module
    f = tmp_path / "c.toml"
    f.write_text("[constraints]\nqd_max = 6\n")
    cfg = make_config("pendubot", "boxqp", load_config(f), duration=0.1, estimation_enabled=False, hold=False,
                      first_iterations=20, step_iterations=2, cold_multistart=True)
    m = build_controller(cfg).mpc
    assert m.problem.constrained
    m.options = replace(m.options, restart_candidates=1)
    x = np.array([0.5, -0.2, 1.0, 0.0])
    m.restart()
    m.solve_from(m.prepare(x))
    cand, _ = m.compute_candidate(x)
    assert cand is not None and cand.multipliers is not None
    r = m.options.replan_every
    m.solve_from(m.plan.X[r])
    m.offer_candidate(cand)
    seen = []
    real = mpc_module.solve_constrained
    monkeypatch.setattr(mpc_module, "solve_constrained", lambda *a, **k: seen.append(k) or real(*a, **k))
    monkeypatch.setattr(m, "warm_start", lambda x: replace(m.solver.rollout(x, *mpc_module.shift_plan(m.plan, r)[:2],
                                                                            np.zeros_like(m.plan.controls),
                                                                            np.zeros_like(m.plan.gains.K), 0.0),
                                                           J=np.inf))  # the shifted plan loses: the candidate wins
    before = m.restart_candidate_wins
    m.solve_from(m.plan.X[r])
    assert m.restart_candidate_wins == before + 1
    Y_lo = cand.multipliers[0]
    expect = np.vstack([Y_lo[2 * r:]] + [Y_lo[-1:]] * (2 * r))
    np.testing.assert_array_equal(seen[0]["Y_lo"], expect)


@pytest.mark.parametrize("favoured", ["candidate", "shifted plan"])
def test_goal_time_rank_takes_the_rollout_with_more_knots_in_the_goal_set(favoured, monkeypatch):
    """restart_candidate_rank = goal_time: the next replan starts from the candidate exactly when its
    rollout has more knots in the goal set (goal_set) than the shifted plan's, whatever the costs
    (here a goal set made of one rollout's states, either way: one of the two goes against the
    cost's order); with the goal set silent (a tie) the cost decides, as with rank cost."""
    from ddp_runtime.mpc import CandidateRank, shift_plan
    m, x, plain, solves = _counting_mpc(monkeypatch, restart_candidates=1, restart_candidate_rank="goal_time")
    assert m.options.restart_candidate_rank is CandidateRank.GOAL_TIME
    m.restart()
    m.solve_from(m.prepare(x))
    cand, _ = m.compute_candidate(x)
    r = m.options.replan_every
    x1 = m.plan.X[r] + np.array([0.02, -0.01, 0.0, 0.05])
    warm = m.warm_start(x1)
    Xs, Cs, Ks = shift_plan(cand.plan, r)
    roll = m.solver.rollout(x1, Xs, Cs, np.zeros_like(Cs), Ks, 0.0)
    chosen = roll.X.copy() if favoured == "candidate" else warm.X.copy()
    m.goal_set = lambda X: (np.asarray(X) == chosen).all(axis=1)  # the favoured rollout's states
    m.offer_candidate(cand)
    m.solve_from(x1)
    assert m.restart_candidate_wins == int(favoured == "candidate"), (roll.J, warm.J)
    # a silent goal set: the cost decides
    m.restart()
    m.solve_from(m.prepare(x))
    cand, _ = m.compute_candidate(x)
    warm = m.warm_start(x1)
    Xs, Cs, Ks = shift_plan(cand.plan, r)
    roll_J = m.solver.rollout(x1, Xs, Cs, np.zeros_like(Cs), Ks, 0.0).J
    m.goal_set = lambda X: np.zeros(len(X), dtype=bool)
    before = m.restart_candidate_wins
    m.offer_candidate(cand)
    m.solve_from(x1)
    assert m.restart_candidate_wins - before == int(roll_J < warm.J)
    with pytest.raises(ConfigError, match="restart_candidate_rank"):
        make_config("pendubot", "boxqp", restart_candidate_rank="soonest")


def test_the_default_goal_set_is_the_tasks_success_tolerances():
    from ddp_runtime.global_start import in_goal, in_goal_rows
    _, parts = _parts()
    m = parts.mpc
    x_ref = np.asarray(m.problem.weights.x_ref, dtype=float)
    tol = np.asarray(m.problem.model.task.success_tol, dtype=float)
    X = np.array([x_ref, x_ref + 0.5 * tol, x_ref + 1.5 * tol, x_ref - np.r_[0, 0, 0, 2 * tol[3]]])
    np.testing.assert_array_equal(m.goal_set(X), [True, True, False, False])
    assert [in_goal(x, m.problem) for x in X] == list(in_goal_rows(X, m.problem))
    with pytest.raises(TypeError, match="goal_set must be a callable"):
        RecedingHorizonController(m.problem, m.solver_options, m.options, goal_set=3)
