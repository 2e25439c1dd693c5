"""Receding-horizon loop (issue 4): warm start, closed-loop swing-ups, saved outputs, reproduce, CLI."""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime import Bounds, CostWeights, load_model
from ddp_runtime.experiments import (ConfigError, Setting, in_goal_set, judge, load_config, make_config,
                                     run_swingup, save_run)
from ddp_runtime.mpc import MPCOptions, RecedingHorizonController, shift_plan
from ddp_runtime.plant import PlantConfig, arm_plant as Plant
from ddp_runtime.problem import Problem
from ddp_runtime.types import InputMode, SolverOptions
from ddp_runtime.arm.params import X_HANGING, X_UPRIGHT

W = CostWeights.diagonal([0.01, 0.01, 0, 0], [1e-3], [100, 100, 10, 10])


def test_warm_start_is_shifted_and_dynamically_consistent():
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 300, W, Bounds.symmetric(3.5))
    ctl = RecedingHorizonController(prob, SolverOptions(), MPCOptions(first_iterations=10, step_iterations=1))
    u0, plan, _, fallback = ctl.control(X_HANGING)
    assert not fallback
    Xs, Cs, Ks = shift_plan(plan)
    assert Xs.shape == plan.X.shape and Cs.shape == plan.U.shape and Ks.shape == plan.gains.K.shape
    np.testing.assert_array_equal(Cs[:-1], plan.U[1:])
    np.testing.assert_array_equal(Cs[-1], plan.U[-1])  # the appended knot repeats u*,N-1
    np.testing.assert_array_equal(Ks[-1], plan.gains.K[-1])
    # a measured state off the plan: the warm start starts there and obeys the model exactly
    x_meas = plan.X[1] + np.array([1e-3, -1e-3, 1e-2, 0.0])
    warm = ctl.solver.rollout(x_meas, Xs, Cs, np.zeros_like(Cs), Ks, 0.0)
    np.testing.assert_array_equal(warm.X[0], x_meas)
    for i in (0, 1, 150, 299):
        np.testing.assert_allclose(warm.X[i + 1], model.step(warm.X[i], warm.U[i]), rtol=0, atol=1e-13)
    # the feedback gains act: the controls differ from the plain shift where K is non-zero
    assert np.abs(warm.U - np.clip(Cs, -3.5, 3.5)).max() > 0
    assert np.all(np.abs(warm.U) <= 3.5)


def test_a_warm_started_replan_solves_from_its_warm_start_without_rolling_it_out_again():
    """The replan hands the solve its warm start (DDPSolver.solve's initial): one rollout fewer per
    replan, the same plan bit for bit as the solve that rolls the warm start's controls out itself."""
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 300, W, Bounds.symmetric(3.5))
    ctl = RecedingHorizonController(prob, SolverOptions(), MPCOptions(first_iterations=10, step_iterations=2))
    ctl.control(X_HANGING)
    seen = []
    solve = ctl.solver.solve

    def spy(U, **kw):
        seen.append((U, kw))
        return solve(U, **kw)

    ctl.solver.solve = spy
    x_meas = ctl.plan.X[1] + np.array([1e-3, -1e-3, 1e-2, 0.0])
    warm = ctl.warm_start(x_meas)
    _, plan, _, fallback = ctl.control(x_meas)
    assert not fallback and len(seen) == 1
    U, kw = seen[0]
    assert kw["initial"] is not None and np.array_equal(kw["initial"].X, warm.X) and kw["initial"].J == warm.J
    ref = solve(U, **{**kw, "initial": None})  # the same solve, its warm start rolled out again
    assert ref.iterations >= 1 and np.array_equal(ref.X, plan.X) and np.array_equal(ref.gains.K, plan.gains.K)
    assert ref.cost == plan.cost and ref.initial_cost == plan.initial_cost


def test_judge_success_definition():
    t = np.arange(501) * 0.01
    X = np.tile(X_UPRIGHT, (501, 1))
    X[:300, 0] = 0.0
    model = load_model("pendubot", "rk4")
    r = judge(t, X, model.task, model.angles)
    assert r["success"] and r["t_upright"] == pytest.approx(3.0)
    X[470, 2] = 0.6  # a speed excursion inside the last 0.5 s
    assert not judge(t, X, model.task, model.angles)["success"]
    X[470, 2] = 0.0
    X[480, 0] = np.pi + 2 * np.pi + 0.05  # wrapped: one turn more is still upright
    assert judge(t, X, model.task, model.angles)["success"]
    assert not in_goal_set(np.array([[np.pi + 0.11, 0, 0, 0]]), model.task, model.angles)[0]


@pytest.mark.slow
@pytest.mark.parametrize("setting", [Setting.REALISTIC, Setting.PAPER])
@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_boxqp_swingup_succeeds_from_defaults(robot, setting, tmp_path):
    config = make_config(robot, InputMode.BOXQP, setting=setting)
    res = run_swingup(config)
    s = res.summary
    print(f"{robot} {setting.value}: success {s.success} t_upright {s.t_upright} "
          f"step p50 {s.step_ms.p50:.2f} ms p99 {s.step_ms.p99:.2f} ms wall {s.wall_s:.1f} s")
    assert s.success, s
    assert s.bound_violations == 0
    U = res.U_full[:-1]
    lim = config.u_max
    actuated = 0 if robot == "pendubot" else 1
    assert np.all(np.abs(U[:, actuated]) <= lim)
    assert np.all(U[:, 1 - actuated] == 0.0)  # the passive joint gets exactly zero torque
    # saved trajectory re-simulates exactly through the plant
    save_run(res, tmp_path, figures=False)
    data = np.load(tmp_path / "trajectory.npz")
    plant = Plant(PlantConfig(kind=config.plant_kind, substeps=config.plant.substeps))
    x = data["X"][0]
    np.testing.assert_array_equal(x, X_HANGING)
    for i in range(len(data["t"]) - 1):
        x = plant.step_from(x, data["U"][i], config.dt)
        np.testing.assert_array_equal(x, data["X"][i + 1])
    assert np.isnan(data["U"][-1]).all()
    csv = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(csv[:, 1:5], data["X"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("robot", "method", "success", "t_upright", "final_q_error", "final_qd_error", "max_abs_u",
                "bound_violations", "steps", "sim_s", "wall_s", "step_ms", "weights"):
        assert key in summary
    assert set(summary["step_ms"]) == {"mean", "p50", "p95", "p99", "max"}


@pytest.mark.parametrize("method", ["clamp", "squash"])
def test_constrained_modes_respect_bounds_short_run(method):
    config = make_config("pendubot", method, duration=0.5, first_iterations=20, step_iterations=2)
    res = run_swingup(config)
    U = res.U_full[:-1]
    assert np.all(np.abs(U[:, 0]) <= config.u_max) and np.all(U[:, 1] == 0.0)
    assert res.summary.bound_violations == 0


@pytest.mark.slow
def test_reproduce_short_run_writes_everything(tmp_path):
    from ddp_runtime.reproduce import reproduce
    summaries = reproduce(tmp_path, overrides=dict(duration=0.05, first_iterations=3, step_iterations=1),
                          progress=False)
    assert len(summaries) == 2 * 2 * 4 + 2  # 8 experiments x 2 settings + Euler model vs true physics
    for setting in ("realistic", "paper"):
        for robot in ("pendubot", "acrobot"):
            assert (tmp_path / f"{robot}_{setting}_modes.png").stat().st_size > 0
            assert (tmp_path / f"{robot}_{setting}_boxqp_frames.png").stat().st_size > 0
            for m in ("none", "clamp", "squash", "boxqp"):
                d = tmp_path / setting / f"{robot}_{m}"
                assert json.loads((d / "summary.json").read_text())["method"] == m
                assert (d / "arm.gif").stat().st_size > 0
    table = (tmp_path / "results.md").read_text()
    assert len([line for line in table.splitlines() if line.startswith("| ")]) == 1 + 18  # header + runs


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ddp_runtime", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_cli_help_and_bad_arguments(tmp_path):
    r = run_cli("swingup", "--help")
    assert r.returncode == 0 and "--umax" in r.stdout and "N m" in r.stdout
    cases = [
        (["swingup", "--robot", "crane", "--out", str(tmp_path)], "invalid choice"),
        (["swingup", "--method", "magic", "--out", str(tmp_path)], "invalid choice"),
        (["swingup", "--umax", "-1", "--out", str(tmp_path)], "positive"),
        (["swingup", "--umax", "abc", "--out", str(tmp_path)], "expected comma-separated numbers"),
        (["swingup", "--dt", "0", "--out", str(tmp_path)], "positive"),
        (["swingup", "--horizon", "0", "--out", str(tmp_path)], "positive integer"),
        (["swingup", "--R", "-1", "--out", str(tmp_path), "--no-progress"], "--R: [pendubot] R must be a number or one per control (each > 0)"),
        (["swingup", "--out", "/proc/forbidden/x", "--no-progress"], "cannot create output directory"),
    ]
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[pendubot\nu_max = 5")
    cases.append((["swingup", "--config", str(bad_toml), "--out", str(tmp_path)], "malformed TOML"))
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[pendubot]\nweight = 5\n")
    cases.append((["swingup", "--config", str(unknown), "--out", str(tmp_path)], "unknown key"))
    for args, msg in cases:
        r = run_cli(*args)
        assert r.returncode != 0, args
        assert msg in r.stderr, (args, r.stderr)
        assert "Traceback" not in r.stderr


def test_config_merging_and_errors(tmp_path):
    assert make_config("pendubot", "boxqp").u_max == 5.0 and make_config("acrobot", "boxqp").u_max == 3.5
    f = tmp_path / "c.toml"
    f.write_text("[acrobot]\nu_max = 2.0\n[run]\nstep_iterations = 3\n")
    cfg = load_config(f)
    assert cfg["acrobot"]["u_max"] == 2.0 and cfg["run"]["step_iterations"] == 3 and "pendubot" not in cfg
    assert make_config("acrobot", "boxqp", cfg).u_max == 2.0 and make_config("pendubot", "boxqp", cfg).u_max == 5.0
    with pytest.raises(ConfigError, match="unknown table"):
        f.write_text("[crane]\nx = 1\n")
        load_config(f)
    with pytest.raises(ConfigError, match="u_max must be a positive"):
        make_config("pendubot", "boxqp", u_max=-1.0)
    with pytest.raises(ConfigError, match="unknown method"):
        make_config("pendubot", "magic")


def _rescue_controller(**options):
    from ddp_runtime.experiments import build_controller, make_config, rescue_gain
    cfg = make_config("acrobot", "boxqp", estimation_enabled=False)
    ctrl = build_controller(cfg)
    K = rescue_gain(ctrl.model, cfg.controller_params, ctrl.problem, cfg.mpc.hold_P)
    opts = replace(ctrl.mpc.options, rescue_gain=K, **options)
    return RecedingHorizonController(ctrl.problem, ctrl.mpc.solver_options, opts), K


def test_rescue_gain_stabilises_the_linearisation_at_the_target():
    """experiments.rescue_gain: the DARE gain of the acrobot linearised at upright puts every
    closed-loop eigenvalue of F_x + F_u K inside the unit circle (the open loop has one outside)."""
    mpc, K = _rescue_controller()
    p = mpc.problem
    d = p.model.knot(p.weights.x_ref, np.zeros(p.nu), p.weights, p.params, p.dt)
    assert np.abs(np.linalg.eigvals(d.F_x)).max() > 1.0
    assert np.abs(np.linalg.eigvals(d.F_x + d.F_u @ K)).max() < 1.0
    assert K.shape == (p.nu, p.nx)


def test_warm_start_rescue_keeps_the_cheaper_rollout_and_counts_it():
    """rescue_ratio: a warm start above rescue_ratio x the previous plan's cost + 1 (here forced by
    a plan whose recorded cost is 0) is also re-simulated through rescue_gain and through the plan's
    gains times each of rescue_scales; the cheapest is kept (checked against every rollout), the
    rescue is counted, and the solve gets rescue_iterations when the kept one is still above the
    limit. Off (ratio 0): nothing changes."""
    from ddp_runtime.mpc import shift_plan
    mpc, K = _rescue_controller(rescue_ratio=20.0, rescue_iterations=7, rescue_scales=(0.5, 0.1))
    x0 = mpc.problem.x0
    mpc.control(x0)
    mpc.plan = replace(mpc.plan, cost=0.0)  # limit = 1: any real warm start exceeds it
    x = x0 + np.array([-0.3, 0.3, -2.0, 2.0])  # a deviation where the plan's gains x 0.5 do best
    warm = mpc.warm_start(x)
    Xs, Cs, Ks = shift_plan(mpc.plan, 1)
    zeros = np.zeros_like(Cs)
    plain_fb = mpc.solver.rollout(x, Xs, Cs, zeros, Ks, 0.0)
    plain_ol = mpc.solver.rollout(x, Xs, Cs, zeros, np.zeros_like(Ks), 0.0)
    rescued = mpc.solver.rollout(x, Xs, Cs, zeros, np.broadcast_to(K, Ks.shape), 0.0)
    scaled = [mpc.solver.rollout(x, Xs, Cs, zeros, s * Ks, 0.0).J for s in (0.5, 0.1)]
    assert warm.J == min(plain_fb.J, plain_ol.J, rescued.J, *scaled) and warm.J > 1.0
    assert warm.J == scaled[0] < min(plain_fb.J, plain_ol.J, rescued.J, scaled[1])  # a scaled one is kept
    assert mpc.rescues == 1
    off, _ = _rescue_controller()
    off.control(x0)
    off.plan = replace(off.plan, cost=0.0)
    assert off.warm_start(x).J == min(plain_fb.J, plain_ol.J) and off.rescues == 0
    # the solve from the still-far warm start runs rescue_iterations (7) instead of step_iterations (5)
    mpc.plan = replace(mpc.plan, cost=0.0)
    off.plan = replace(off.plan, cost=0.0)
    rescued_plan, plain_plan = mpc.control(x)[1], off.control(x)[1]
    assert (rescued_plan.iterations, plain_plan.iterations) == (7, 5) and mpc.rescues == 2


def test_rescue_options_are_validated():
    """Bad rescue settings are one-line errors: a negative ratio, a ratio without a gain, a
    non-finite gain, a gain of the wrong shape for the problem, a [run] key of the wrong type."""
    from ddp_runtime.experiments import ConfigError, make_config
    with pytest.raises(ValueError, match="rescue_ratio must be a finite number >= 0"):
        MPCOptions(rescue_ratio=-1.0)
    with pytest.raises(ValueError, match="needs a rescue_gain"):
        MPCOptions(rescue_ratio=5.0)
    with pytest.raises(ValueError, match="rescue_gain must be a finite"):
        MPCOptions(rescue_ratio=5.0, rescue_gain=((np.nan, 0.0, 0.0, 0.0),))
    with pytest.raises(ValueError, match="rescue_iterations must be an integer >= 1"):
        MPCOptions(rescue_iterations=0)
    mpc, _ = _rescue_controller()
    with pytest.raises(ValueError, match=r"rescue_gain has shape \(1, 3\)"):
        RecedingHorizonController(mpc.problem, mpc.solver_options,
                                  MPCOptions(rescue_ratio=5.0, rescue_gain=((0.0, 0.0, 0.0),)))
    with pytest.raises(ConfigError, match="warm_start_rescue must be a finite number >= 0, got 'yes'"):
        make_config("acrobot", "boxqp", warm_start_rescue="yes")
    for bad in ((-0.5,), (float("nan"),), "05", 0.5, (True,), ("0.5",)):
        with pytest.raises(ValueError, match="rescue_scales must be a list of finite numbers >= 0"):
            MPCOptions(rescue_scales=bad)
    with pytest.raises(ConfigError, match="rescue_scales must be a list"):
        make_config("acrobot", "boxqp", rescue_scales=[0.5, -1.0])
    assert make_config("acrobot", "boxqp", rescue_scales=[0.5, 0]).mpc.rescue_scales == (0.5, 0.0)


def test_ilqr_replans_plan_cold_by_full_ddp_and_replan_by_ilqr():
    """MPCOptions.ilqr_replans: the cold plan is the full-DDP one, each warm-started replan is
    iLQR's solve from the warm start; without the option every solve is full DDP."""
    from ddp_runtime.ddp import DDPSolver
    from ddp_runtime.types import Backend
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 80, W, Bounds.symmetric(3.5))
    full = SolverOptions(backend=Backend.COMPILED)
    gn = replace(full, second_order=False)
    mo = MPCOptions(first_iterations=15, step_iterations=3, carry_regularization=False, restart_seeds=0)
    a = RecedingHorizonController(prob, full, replace(mo, ilqr_replans=True))
    b = RecedingHorizonController(prob, full, mo)
    c = RecedingHorizonController(prob, gn, mo)
    _, pa, _, _ = a.control(X_HANGING)
    _, pb, _, _ = b.control(X_HANGING)
    _, pc, _, _ = c.control(X_HANGING)
    np.testing.assert_array_equal(pa.U, pb.U)  # the cold plan: full DDP
    assert np.abs(pa.U - pc.U).max() > 1e-6  # (and iLQR's differs: the check can tell them apart)
    x1 = pa.X[1] + np.array([2e-3, -1e-3, 1e-2, -2e-2])
    warm = a.warm_start(x1)
    ilqr = DDPSolver(prob, gn).solve(warm.controls, x0=x1, max_iterations=3)
    ddp = DDPSolver(prob, full).solve(warm.controls, x0=x1, max_iterations=3)
    _, pa1, _, _ = a.control(x1)
    _, pb1, _, _ = b.control(x1)
    np.testing.assert_array_equal(pa1.U, ilqr.U)
    np.testing.assert_array_equal(pb1.U, ddp.U)
    assert np.abs(ilqr.U - ddp.U).max() > 1e-9
    with pytest.raises(ValueError, match="ilqr_replans must be true or false"):
        MPCOptions(ilqr_replans="yes")
