"""Control rate apart from the knot spacing (issue 11, items 4 and 5): ddp_runtime.controller."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddp_runtime.boxqp import BoxQPError
from ddp_runtime.controller import PlanInterpolation, control_ratio
from ddp_runtime.factory import make_controller
from ddp_runtime.experiments import (ConfigError, build_controller, build_plant, make_config, run_swingup,
                                     save_run)
from ddp_runtime.mpc import safe_control

ROOT = Path(__file__).resolve().parents[1]


def legacy_loop(controller, plant, x0, steps, dt):
    """The closed loop before issue 11 (one solve per period, RecedingHorizonController.control)."""
    prob = controller.problem
    lo, hi = prob.bounds.u_min, prob.bounds.u_max
    X = np.empty((steps + 1, prob.nx))
    U = np.empty((steps, prob.nu))
    plant.reset(x0)
    X[0] = plant.state()
    iters = []
    for s in range(steps):
        u, plan, solve_s, fallback = controller.control(X[s])
        u = safe_control(u, lo, hi)
        U[s] = u
        X[s + 1] = plant.step(u, dt, None)
        iters.append(plan.iterations if plan else 0)
    return X, U, np.array(iters)


@pytest.mark.slow
@pytest.mark.parametrize("control_dt", [None, 0.01])
def test_default_control_dt_reproduces_the_one_rate_loop_bit_identically(control_dt):
    cfg = make_config("pendubot", "boxqp", duration=2.0, control_dt=control_dt)  # realistic: estimation, hold
    assert cfg.control_ratio == 1 and cfg.control_steps == cfg.steps
    res = run_swingup(cfg)
    parts = build_controller(cfg)
    X, U, iters = legacy_loop(parts.mpc, build_plant(cfg), parts.problem.x0, cfg.steps, cfg.dt)
    assert np.array_equal(res.run.X, X) and np.array_equal(res.run.U, U)
    assert np.array_equal([r.iterations for r in res.run.steps], iters)
    assert all(r.replan for r in res.run.steps)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_500_hz_boxqp_swingup_succeeds(robot):
    cfg = make_config(robot, "boxqp", control_dt=0.002)  # realistic setting, 5 s
    assert cfg.control_ratio == 5 and cfg.control_steps == 2500
    res = run_swingup(cfg)
    s = res.summary
    assert s.success, s
    assert s.bound_violations == 0 and s.nonfinite_controls == 0
    assert s.replans == 500 and len(res.run.U) == 2500
    assert res.run.t[1] == pytest.approx(0.002)
    # the plant tracks the plan's reference closely between replans (no noise here)
    assert s.plan_gap.norm_max < 0.05


def recompute_controls(d, model, squash=False):
    """Every control of a saved run from its saved plans and gains (see Controller.log_arrays)."""
    n = int(round(float(d["dt"]) / float(d["control_dt"])))
    steps, S = d["replan_steps"], len(d["controller_u"])
    interp = PlanInterpolation(str(d["interpolation"]))
    from ddp_runtime.types import Params
    U = np.empty((S, d["plan_U"].shape[2]))
    Xref_err = 0.0
    for s in range(S):
        r = int(np.searchsorted(steps, s, side="right") - 1)
        j = s - steps[r]
        i = j // n
        Xi, Ui = d["plan_X"][r, i], d["plan_U"][r, i]
        tau = (j % n) * float(d["dt"]) / n
        if j % n == 0:
            xref = Xi
        elif interp is PlanInterpolation.MODEL:
            params = Params(model.param_names, d["plan_params"][r])
            xref = model.step(Xi, Ui, params, tau)
        else:
            xref = Xi + (j % n) / n * (d["plan_X"][r, i + 1] - Xi)
        Xref_err = max(Xref_err, float(np.abs(xref - d["plan_xref"][r, j]).max()))
        if squash:  # S(v_ff + K dx) of eq. 3.2, bounds +-5
            v = d["plan_V"][r, i] + d["plan_K"][r, i] @ (d["policy_x"][s] - xref)
            U[s] = 5.0 * np.tanh(v / 5.0)
        else:
            u = d["plan_U"][r, i] + d["plan_K"][r, i] @ (d["policy_x"][s] - xref)
            U[s] = np.clip(u, -5.0, 5.0)
    return U, Xref_err


@pytest.mark.slow
@pytest.mark.parametrize("interpolation, method", [("model", "boxqp"), ("linear", "boxqp"), ("model", "squash")])
def test_saved_500_hz_run_controls_recomputed_from_saved_plans_and_gains(tmp_path, interpolation, method):
    cfg = make_config("pendubot", method, control_dt=0.002, duration=2.0, plan_interpolation=interpolation)
    res = run_swingup(cfg)
    save_run(res, tmp_path, figures=False)
    d = np.load(tmp_path / "trajectory.npz")
    assert d["plan_X"].shape == (200, 2, 4) and d["plan_U"].shape == (200, 1, 1)
    assert d["plan_K"].shape == (200, 1, 1, 4) and d["plan_xref"].shape == (200, 5, 4)
    assert np.array_equal(d["replan_steps"], np.arange(0, 1000, 5))
    assert np.array_equal(d["controller_u"], d["controls"])  # no actuation delay: what the plant got
    # between replans the policy saw the plant state (no noise); at replans the planned-from state
    policy = np.setdiff1d(np.arange(1000), d["replan_steps"])
    assert np.array_equal(d["policy_x"][policy], d["X"][policy])
    assert np.array_equal(d["policy_x"][d["replan_steps"]], d["plan_X"][:, 0])
    U, xref_err = recompute_controls(d, res.model, squash=method == "squash")
    assert xref_err <= 1e-12
    assert np.abs(U - d["controls"]).max() <= 1e-12
    # at the replans the applied control is the plan's first control
    assert np.array_equal(d["controls"][d["replan_steps"]], d["plan_U"][:, 0])


def _noisy_pendubot(control_dt, every: bool, duration=1.0):
    from dataclasses import replace

    from ddp_runtime.arm.faults import FaultConfig
    cfg = make_config("pendubot", "boxqp", control_dt=control_dt, duration=duration)
    cfg = replace(cfg, estimation=replace(cfg.estimation, filter_every_period=every))
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2).realize(5, "pendubot", cfg.period, cfg.control_steps)
    return run_swingup(cfg, faults=faults)


def test_filter_every_period_feeds_the_policy_filtered_states_and_recomputes(tmp_path):
    """[estimation] filter_every_period at 500 Hz: between knots the local policy uses the state
    filter's estimate (it took every period's measurement) instead of the raw measurement, so
    its state error is below the measurement noise in every component, and the saved plans and
    gains still recompute every control. At one period per knot, where it would change nothing,
    the option is refused."""
    runs = {every: _noisy_pendubot(0.002, every) for every in (False, True)}
    err = {}
    for every, res in runs.items():
        save_run(res, tmp_path / str(every), figures=False)
        d = np.load(tmp_path / str(every) / "trajectory.npz")
        between = np.setdiff1d(np.arange(len(d["controls"])), np.arange(0, len(d["controls"]), 5))
        err[every] = np.sqrt(np.mean(np.square(d["policy_x"][between] - d["X"][between]), axis=0))
        U, xref_err = recompute_controls(d, res.model)
        assert xref_err <= 1e-12 and np.abs(U - d["controls"]).max() <= 1e-12
    assert (err[False] > 0.8 * np.array([1e-3, 1e-3, 1e-2, 1e-2])).all(), err[False]  # the noise itself
    # filtered: every component closer to the truth (measured 0.17, 0.26, 0.43, 0.72 of the raw
    # error over this swing-up's first second, where the identification's trust is still low)
    assert (err[True] < 0.9 * err[False]).all(), err
    # at one period per knot the option would change nothing: it is refused in one line
    with pytest.raises(ConfigError, match=r"filter_every_period .* needs control_dt < dt") as exc:
        _noisy_pendubot(None, True, duration=0.5)
    assert "\n" not in str(exc.value)


def test_replan_every_two_knots_logs_two_knots_and_recomputes(tmp_path):
    cfg = make_config("pendubot", "boxqp", control_dt=0.005, duration=1.0, replan_every=2)
    res = run_swingup(cfg)
    save_run(res, tmp_path, figures=False)
    d = np.load(tmp_path / "trajectory.npz")
    assert np.array_equal(d["replan_steps"], np.arange(0, 200, 4)) and d["plan_X"].shape == (50, 3, 4)
    U, xref_err = recompute_controls(d, res.model)
    assert xref_err <= 1e-12 and np.abs(U - d["controls"]).max() <= 1e-12


def in_bounds(u, lim=5.0):
    return u.shape == (1,) and np.isfinite(u).all() and (np.abs(u) <= lim).all()


def test_control_is_always_finite_and_within_bounds(monkeypatch):
    cfg = make_config("pendubot", "boxqp", control_dt=0.002)
    ctrl = make_controller(cfg)
    dt = ctrl.control_dt
    with pytest.raises(ValueError, match="finite"):
        ctrl.control(np.array([np.nan, 0, 0, 0]), 0.0)
    k = 0
    for x in (np.zeros(4), np.array([1e6, -1e6, 1e6, 1e6]), np.array([3.0, 0.2, 40.0, -40.0])):
        for _ in range(6):  # a replan, then policy calls, then the next knot's replan
            assert in_bounds(ctrl.control(x, k * dt))
            k += 1
    # a failing solve: the controller falls back to the shifted previous plan
    def fail(*a, **kw):
        raise BoxQPError("made to fail")
    monkeypatch.setattr(ctrl.mpc.solver, "solve", fail)
    for _ in range(12):
        c = ctrl.step(np.array([0.3, -0.1, 1.0, 0.5]), k)
        assert in_bounds(c.u)
        if c.replan:
            assert c.fallback
        k += 1
    # a policy producing NaN (e.g. non-finite gains): zero, counted as non-finite
    monkeypatch.undo()
    while not ctrl.step(np.zeros(4), k).replan:
        k += 1
    monkeypatch.setattr(ctrl._policy, "K", np.full_like(ctrl._policy.K, np.nan))
    c = ctrl.step(np.array([0.3, -0.1, 1.0, 0.5]), k + 1)
    assert not c.replan
    monkeypatch.setattr(ctrl.mpc.solver, "solve", fail)
    assert in_bounds(c.u) and c.nonfinite and np.array_equal(c.u, [0.0])
    # before any plan exists a failing solve gives zero
    ctrl.reset()
    c = ctrl.step(np.zeros(4), 0)
    assert c.replan and c.fallback and np.array_equal(c.u, [0.0])
    assert in_bounds(ctrl.control(np.zeros(4), dt))


def test_time_must_move_forward_and_reset_restarts():
    ctrl = make_controller(make_config("acrobot", "boxqp", control_dt=0.002))
    ctrl.control(np.zeros(4), 0.0)
    ctrl.control(np.zeros(4), 0.002)
    with pytest.raises(ValueError, match="reset"):
        ctrl.control(np.zeros(4), 0.0)
    ctrl.reset()
    assert in_bounds(ctrl.control(np.zeros(4), 0.0), 3.5)


def drive(ctrl, plant, x0, steps):
    plant.reset(x0)
    X = [plant.state()]
    U = []
    for k in range(steps):
        U.append(ctrl.control(X[-1], k * ctrl.control_dt))
        X.append(plant.step(U[-1], ctrl.control_dt))
    return np.array(X), np.array(U)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_reset_gives_the_same_trajectory_twice(robot):
    cfg = make_config(robot, "boxqp", control_dt=0.002)  # estimation and hold mode on (realistic)
    ctrl = make_controller(cfg)
    plant = build_plant(cfg)
    X1, U1 = drive(ctrl, plant, np.zeros(4), 2000)  # 4 s: through the hold mode's entry, parameter updates
    assert ctrl.holding or robot == "acrobot"
    ctrl.reset()
    X2, U2 = drive(ctrl, plant, np.zeros(4), 2000)
    assert np.array_equal(X1, X2) and np.array_equal(U1, U2)


def test_control_ratio_and_config_errors():
    assert control_ratio(0.01, None) == 1 and control_ratio(0.01, 0.002) == 5 and control_ratio(0.01, 0.001) == 10
    for bad, msg in ((0.0, "positive"), (-0.002, "positive"), (0.003, "integer multiple"), (0.02, "must not exceed"),
                     (float("nan"), "positive")):
        with pytest.raises(ConfigError, match=msg):
            make_config("pendubot", "boxqp", control_dt=bad)
    with pytest.raises(ConfigError, match="compensated"):
        make_config("pendubot", "boxqp", control_dt=0.002, compensate_delay=1)
    with pytest.raises(ConfigError, match="replan_every"):
        make_config("pendubot", "boxqp", replan_every=0)
    with pytest.raises(ConfigError, match="interpolation"):
        make_config("pendubot", "boxqp", plan_interpolation="cubic")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ddp_runtime", *args], capture_output=True, text=True)


@pytest.mark.parametrize("value, msg", [("0", "argument --control-dt: expected a positive finite number, got '0'"),
                                        ("-0.002", "argument --control-dt: expected a positive finite number"),
                                        ("0.003", "must be an integer multiple of control_dt"),
                                        ("abc", "expected a number")])
def test_bad_control_dt_gives_a_one_line_cli_error(tmp_path, value, msg):
    r = run_cli("swingup", "--robot", "pendubot", f"--control-dt={value}", "--out", str(tmp_path / "o"),
                "--no-progress", "--no-figures")
    assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len([ln for ln in lines if "error" in ln]) == 1
    if value == "0.003":  # ours: one line; argparse's own type errors (the schema's flag types) add its usage line
        assert len(lines) == 1, r.stderr


@pytest.mark.slow
def test_cli_500_hz_swingup_writes_plans(tmp_path):
    r = run_cli("swingup", "--robot", "acrobot", "--control-dt", "0.002", "--duration", "1", "--out", str(tmp_path),
                "--no-progress", "--no-figures")
    assert r.returncode == 0, r.stderr
    d = np.load(tmp_path / "trajectory.npz")
    assert len(d["controls"]) == 500 and len(d["replan_steps"]) == 100 and float(d["control_dt"]) == 0.002


@pytest.mark.slow
def test_example_drives_an_external_simulator():
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "drive_controller.py")], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "upright over the last 0.5 s: True" in r.stdout
