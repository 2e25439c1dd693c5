"""Fault injection (ddp_runtime.faults) and robustness campaigns (ddp_runtime.robustness).

All closed loops here are short (0.1-0.3 s, few DDP iterations): they check the machinery
(seeding, hooks, fallbacks, determinism across workers, files), not the controller's success.
"""
from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.backward import BackwardFailure
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.experiments import make_config, run_swingup, save_run
from ddp_runtime.arm.faults import MISMATCH_PARAMS, FaultConfig
from ddp_runtime.mpc import RecedingHorizonController
from ddp_runtime.robustness import TIMING_FIELDS, campaign, deterministic_view, run_one, RunSpec, sweep
from ddp_runtime.stats import run_seeds, wilson_interval
from ddp_runtime.arm.params import PhysicalParams, Robot

SHORT = dict(duration=0.3, first_iterations=5, step_iterations=1, horizon=300)
TINY = dict(duration=0.1, first_iterations=3, step_iterations=1, horizon=300)
TARGET = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, impulse=0.5)
BASE = PhysicalParams()


# -- FaultConfig.realize ---------------------------------------------------------------------
def _same(a, b):
    assert a.describe() == b.describe()
    np.testing.assert_array_equal(a.measurement_noise, b.measurement_noise)
    np.testing.assert_array_equal(a.torques, b.torques)
    assert a.plant_params == b.plant_params


def test_realize_is_deterministic_per_seed_and_seeds_differ():
    f = FaultConfig(mismatch=0.1, damping=0.05, q_noise=1e-3, qd_noise=1e-2, torque_noise=0.1, impulse=0.5)
    a = f.realize(11, Robot.PENDUBOT, 0.01, 500, BASE)
    b = f.realize(11, "pendubot", 0.01, 500, BASE)
    _same(a, b)
    # hooks do not depend on call order: ask in reverse, twice
    x = np.array([0.1, -0.2, 0.3, -0.4])
    later = [a.measure(x, s) for s in reversed(range(500))][::-1]
    np.testing.assert_array_equal(np.array(later), x + b.measurement_noise)
    np.testing.assert_array_equal(a.disturbance(7), b.disturbance(7))
    c = f.realize(12, Robot.PENDUBOT, 0.01, 500, BASE)
    da, dc = a.describe(), c.describe()
    assert da["param_factors"] != dc["param_factors"]
    assert da["impulse"]["t_drawn"] != dc["impulse"]["t_drawn"]
    assert not np.array_equal(a.measurement_noise, c.measurement_noise)
    assert not np.array_equal(a.torques, c.torques)
    assert da["seed"] == 11 and dc["seed"] == 12


def test_streams_are_independent_of_the_other_levels():
    """Common random numbers: the parameter draws do not move when the noise level changes, and
    the noise draws scale with the level."""
    a = FaultConfig(mismatch=0.1).realize(5, "acrobot", 0.01, 100, BASE)
    b = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, impulse=0.5).realize(5, "acrobot", 0.01, 100, BASE)
    assert a.plant_params == b.plant_params
    c = FaultConfig(mismatch=0.05, q_noise=2e-3, qd_noise=2e-2).realize(5, "acrobot", 0.01, 100, BASE)
    fa, fc = a.describe()["param_factors"], c.describe()["param_factors"]
    for k in MISMATCH_PARAMS:
        assert fc[k] - 1 == pytest.approx((fa[k] - 1) / 2, rel=1e-12, abs=1e-15)
    np.testing.assert_allclose(c.measurement_noise, 2 * b.measurement_noise, rtol=1e-12)


def test_nominal_realisation_injects_nothing():
    r = FaultConfig().realize(3, "pendubot", 0.01, 50, BASE)
    assert r.measure is None and r.disturbance is None and r.delay_steps == 0
    assert r.plant_params == BASE


def test_measurement_noise_statistics():
    f = FaultConfig(q_noise=1e-3, qd_noise=1e-2)
    n = 20000
    r = f.realize(0, "pendubot", 0.01, n, BASE)
    assert r.disturbance is None
    x = np.array([1.0, 2.0, 3.0, 4.0])
    seen = np.array([r.measure(x, s) for s in range(0, n, 7)])
    np.testing.assert_array_equal(seen, x + r.measurement_noise[::7])
    noise = r.measurement_noise
    std = noise.std(axis=0)
    # std of a sample std ~ sigma / sqrt(2n) = 0.5 %: allow 3 %
    np.testing.assert_allclose(std, [1e-3, 1e-3, 1e-2, 1e-2], rtol=0.03)
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * np.array([1e-3, 1e-3, 1e-2, 1e-2]) / np.sqrt(n))
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 0.05  # independent joints
    # across many seeds, the first measurement's noise has the requested std too
    first = np.array([f.realize(s, "pendubot", 0.01, 1, BASE).measurement_noise[0] for s in range(2000)])
    np.testing.assert_allclose(first.std(axis=0), [1e-3, 1e-3, 1e-2, 1e-2], rtol=0.08)


@pytest.mark.parametrize("robot, joint", [("pendubot", 0), ("acrobot", 1)])
def test_impulse_time_duration_magnitude_and_joint(robot, joint):
    f = FaultConfig(impulse=0.5, impulse_duration=0.05, impulse_window=(0.5, 4.0))
    dt, steps = 0.01, 500
    times, signs = [], []
    for seed in range(40):
        r = f.realize(seed, robot, dt, steps, BASE)
        d = r.describe()["impulse"]
        assert 0.5 <= d["t_drawn"] <= 4.0 and d["in_run"] and d["joint"] == joint
        tau = np.array([r.disturbance(s) for s in range(steps)])
        active = np.flatnonzero(tau.any(axis=1))
        s0 = d["start_step"]
        np.testing.assert_array_equal(active, np.arange(s0, s0 + 5))  # 0.05 s = 5 periods of 0.01 s
        assert d["duration"] == pytest.approx(0.05) and d["periods"] == 5
        assert d["t_drawn"] - 1e-9 <= s0 * dt < d["t_drawn"] + dt  # first period starting at/after the draw
        np.testing.assert_array_equal(tau[active, joint], d["sign"] * 0.5)
        assert np.all(tau[:, 1 - joint] == 0.0)  # never on the passive joint
        times.append(d["t_drawn"])
        signs.append(d["sign"])
    assert set(signs) == {-1.0, 1.0}
    assert min(times) < 1.5 and max(times) > 3.0  # spread over the window


def test_impulse_past_the_end_of_a_short_run_does_not_happen():
    r = FaultConfig(impulse=0.5).realize(1, "pendubot", 0.01, 30, BASE)  # 0.3 s < window start 0.5 s
    assert r.disturbance is None and not r.describe()["impulse"]["in_run"]


def test_torque_noise_on_the_actuated_joint_only():
    r = FaultConfig(torque_noise=0.2).realize(4, "acrobot", 0.01, 20000, BASE)
    assert np.all(r.torques[:, 0] == 0.0)
    assert r.torques[:, 1].std() == pytest.approx(0.2, rel=0.03)


def test_plant_params_scaled_within_mismatch_band():
    m, damping = 0.1, 0.02
    base = replace(BASE, b1=0.01, b2=0.02)
    seen = []
    for seed in range(50):
        r = FaultConfig(mismatch=m, damping=damping).realize(seed, "pendubot", 0.01, 10, base)
        d = r.describe()
        p = r.plant_params
        assert p.g == base.g
        for k in MISMATCH_PARAMS:
            fac = d["param_factors"][k]
            assert 1 - m <= fac <= 1 + m
            if k in ("b1", "b2"):
                extra = d["extra_damping"][int(k[1]) - 1]
                assert 0 <= extra <= damping
                assert getattr(p, k) == pytest.approx(getattr(base, k) * fac + extra, rel=1e-12)
            else:
                assert getattr(p, k) == pytest.approx(getattr(base, k) * fac, rel=1e-12)
        seen.append([d["param_factors"][k] for k in MISMATCH_PARAMS])
    seen = np.array(seen)
    assert seen.min() < 1 - 0.8 * m and seen.max() > 1 + 0.8 * m  # the band is used, not a point
    assert len(np.unique(seen[0])) == len(MISMATCH_PARAMS)  # one factor per parameter


# -- hooks in the closed loop ----------------------------------------------------------------
def test_delay_applies_the_control_computed_one_period_earlier(monkeypatch):
    computed = []
    original = RecedingHorizonController.control

    def spy(self, x):
        out = original(self, x)
        computed.append(out[0].copy())
        return out

    monkeypatch.setattr(RecedingHorizonController, "control", spy)
    config = make_config("pendubot", "boxqp", duration=0.15, first_iterations=5, step_iterations=1)
    for k in (1, 2):
        computed.clear()
        real = FaultConfig(delay_steps=k).realize(0, config.robot, config.dt, config.steps, config.plant.params)
        res = run_swingup(config, faults=real)
        U = res.run.U[:, 0]
        C = np.clip(np.array(computed)[:, 0], -config.u_max, config.u_max)
        assert len(C) == config.steps
        np.testing.assert_array_equal(U[:k], 0.0)  # nothing has arrived yet
        np.testing.assert_array_equal(U[k:], C[:-k])  # the computed sequence shifted by k
        assert np.abs(C[0]) > 0  # so the check is not trivially zero == zero


def test_nonfinite_measurement_ends_the_run_and_the_trajectory_is_saved(tmp_path):
    config = make_config("pendubot", "boxqp", **SHORT)
    real = FaultConfig().realize(0, config.robot, config.dt, config.steps, config.plant.params)

    def measure(x, s):
        return np.full(4, np.nan) if s == 3 else x

    real.measure = measure
    res = run_swingup(config, faults=real)
    assert res.error is not None and "step 3" in res.error
    s = res.summary
    assert s.success is False and "not finite" in s.error and s.steps == 3
    save_run(res, tmp_path, figures=False)
    data = np.load(tmp_path / "trajectory.npz")
    assert data["X"].shape == (4, 4) and data["U"].shape == (4, 2)
    assert np.isfinite(data["U"][:3]).all() and np.isnan(data["U"][3]).all()  # 3 control rows
    csv = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    assert csv.shape == (4, 7)
    assert "not finite" in json.loads((tmp_path / "summary.json").read_text())["error"]


def test_failing_solver_falls_back_to_the_shifted_plan(monkeypatch):
    """Solver raises BackwardFailure at steps 0, 3, 4, 8 and returns a NaN plan at step 6: those
    steps fall back (step 0 to zero torque: no plan yet), every control is finite and in bounds."""
    calls = {"n": 0}
    original = DDPSolver.solve

    def flaky(self, *args, **kwargs):
        i = calls["n"]
        calls["n"] += 1
        if i in (0, 3, 4, 8):
            raise BackwardFailure(7, "injected by the test")
        plan = original(self, *args, **kwargs)
        if i == 6:
            plan = replace(plan, U=np.full_like(plan.U, np.nan))
        return plan

    monkeypatch.setattr(DDPSolver, "solve", flaky)
    config = make_config("acrobot", "boxqp", duration=0.12, first_iterations=5, step_iterations=1)
    res = run_swingup(config)
    s = res.summary
    fell = [r.fallback for r in res.run.steps]
    assert calls["n"] == config.steps  # one solve per control step
    assert [i for i, f in enumerate(fell) if f] == [0, 3, 4, 6, 8]
    assert s.fallbacks == 5 and s.nonfinite_controls == 0 and s.bound_violations == 0
    U = res.run.U
    assert np.isfinite(U).all() and np.all(np.abs(U) <= config.u_max)
    assert U[0, 0] == 0.0  # no plan before the first successful solve
    assert np.abs(U[3:5]).max() > 0  # later fallbacks apply the shifted plan, not zeros
    assert s.first_solve_stop == "failed"


def test_nonfinite_control_is_counted_and_never_applied(monkeypatch):
    original = RecedingHorizonController.control
    count = {"n": 0}

    def bad(self, x):
        u, plan, t, fb = original(self, x)
        count["n"] += 1
        return (np.full_like(u, np.nan) if count["n"] == 3 else u), plan, t, fb

    monkeypatch.setattr(RecedingHorizonController, "control", bad)
    res = run_swingup(make_config("pendubot", "clamp", duration=0.06, first_iterations=3, step_iterations=1))
    assert res.summary.nonfinite_controls == 1 and res.run.steps[2].nonfinite
    assert res.run.U[2, 0] == 0.0 and np.isfinite(res.run.U).all()


# -- statistics ------------------------------------------------------------------------------
def test_wilson_interval_known_values():
    lo, hi = wilson_interval(45, 50)
    assert (lo, hi) == (pytest.approx(0.786398, abs=1e-6), pytest.approx(0.956524, abs=1e-6))
    # Newcombe (1998), Stat. Med. 17:857, example 81/263: 0.2553 to 0.3662
    lo, hi = wilson_interval(81, 263)
    assert round(lo, 4) == 0.2553 and round(hi, 4) == 0.3662
    # the score interval's ends solve (p_hat - p)^2 = z^2 p (1 - p) / n
    z, n, p_hat = 1.959963984540054, 50, 0.9
    for p in wilson_interval(45, 50):
        assert (p_hat - p) ** 2 == pytest.approx(z * z * p * (1 - p) / n, rel=1e-10)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="must not exceed"):
        wilson_interval(3, 2)


def test_run_seeds_are_prefix_stable_and_distinct():
    a, b = run_seeds(7, 5), run_seeds(7, 20)
    assert a == b[:5] and len(set(b)) == 20
    assert run_seeds(8, 5) != a
    with pytest.raises(ValueError, match="non-negative integer"):
        run_seeds(-1, 3)


# -- campaigns -------------------------------------------------------------------------------
CAMPAIGN_FAULTS = replace(TARGET, impulse_window=(0.05, 0.2))  # so that the pulse falls inside 0.3 s


@pytest.mark.slow
def test_campaign_identical_for_one_and_two_workers(tmp_path):
    kw = dict(runs=3, faults=CAMPAIGN_FAULTS, seed=123, overrides=SHORT, progress=False)
    r1 = campaign("pendubot", "boxqp", workers=1, out=tmp_path / "w1", **kw)
    with ProcessPoolExecutor(max_workers=2) as ex:
        r2 = campaign("pendubot", "boxqp", executor=ex, out=tmp_path / "w2", **kw)
    assert deterministic_view(r1) == deterministic_view(r2)
    j1 = json.loads((tmp_path / "w1" / "robustness.json").read_text())
    j2 = json.loads((tmp_path / "w2" / "robustness.json").read_text())
    assert deterministic_view(j1) == deterministic_view(j2)
    assert [r["seed"] for r in j1["per_run"]] == run_seeds(123, 3)
    assert len({json.dumps(r["faults"]["param_factors"]) for r in j1["per_run"]}) == 3
    assert all(r["faults"]["impulse"]["in_run"] for r in j1["per_run"])
    for key in ("runs", "successes", "success_rate", "success_rate_ci95", "bound_violations", "nonfinite_controls",
                "fallbacks", "t_upright", "final_q_error", "faults", "robot", "method", "setting", "seed",
                "per_run", "timing"):
        assert key in j1, key
    assert set(j1["t_upright"]) >= {"min", "p25", "p50", "p75", "max"}
    assert set(j1["final_q_error"]) >= {"min", "p25", "p50", "p75", "max"}
    assert j1["runs"] == 3 and j1["robot"] == "pendubot" and j1["faults"]["mismatch"] == 0.1
    assert j1["success_rate_ci95"] == list(wilson_interval(j1["successes"], 3))
    assert j1["bound_violations"] == 0 and j1["nonfinite_controls"] == 0
    for r in j1["per_run"]:
        assert r["error"] is None and r["max_abs_u"] <= 5.0 and r["step_ms"]["p50"] > 0
    assert (tmp_path / "w1" / "robustness.png").stat().st_size > 0


def test_run_one_takes_a_dict_and_matches_the_campaign():
    spec = dict(robot="acrobot", method="clamp", seed=99, faults=CAMPAIGN_FAULTS, overrides=TINY)
    a = run_one(spec)
    b = run_one(RunSpec(**spec))
    strip = lambda r: {k: v for k, v in r.to_json().items() if k not in TIMING_FIELDS}  # noqa: E731
    assert strip(a) == strip(b) and a.seed == 99
    assert a.calls["replan"]["n"] == b.calls["replan"]["n"] > 0  # each kind of call timed
    assert a.bound_violations == 0 and a.nonfinite_controls == 0 and a.max_abs_u <= 3.5


@pytest.mark.slow
def test_sweep_writes_json_and_curves(tmp_path):
    rep = sweep(("pendubot", "acrobot"), "boxqp", runs=1, seed=1, mismatch_levels=(0.0, 0.1),
                q_noise_levels=(0.0, 1e-3), workers=2, overrides=TINY, progress=False, out=tmp_path)
    assert rep["unique_runs"] == 2 * 3  # the nominal level is shared by both axes
    data = json.loads((tmp_path / "sweep.json").read_text())
    for axis in ("mismatch", "noise"):
        for robot in ("pendubot", "acrobot"):
            rows = data["axes"][axis]["robots"][robot]
            assert [r["level"] for r in rows] == data["axes"][axis]["levels"]
            for r in rows:
                assert r["runs"] == 1 and len(r["success_rate_ci95"]) == 2 and r["bound_violations"] == 0
    assert data["axes"]["noise"]["robots"]["pendubot"][1]["faults"]["qd_noise"] == pytest.approx(1e-2)
    assert (tmp_path / "robustness_curves.png").stat().st_size > 0


@pytest.mark.slow
def test_cli_robustness_small_campaign(tmp_path):
    from ddp_runtime import cli
    import argparse
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    entry = ["-m", "ddp_runtime"] if "robustness" in sub.choices else ["-m", "ddp_runtime.robustness"]
    r = subprocess.run([sys.executable, *entry, "robustness", "--robot", "acrobot", "--runs", "2", "--workers", "1",
                        "--duration", "0.1", "--first-iterations", "3", "--step-iterations", "1", "--no-progress",
                        "--impulse-window", "0.02,0.05", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "acrobot boxqp (realistic): " in r.stdout and "violations=0" in r.stdout
    rep = json.loads((tmp_path / "robustness.json").read_text())
    assert rep["runs"] == 2 and rep["faults"]["q_noise"] == 1e-3 and rep["faults"]["impulse_window"] == [0.02, 0.05]
    assert (tmp_path / "robustness.png").stat().st_size > 0


@pytest.mark.slow
def test_campaign_on_a_dask_cluster_equals_the_process_pool(tmp_path):
    """`robustness --scheduler`: a LocalCluster started here gives the process pool's results."""
    import distributed
    kw = dict(faults=FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2), seed=3, overrides=dict(duration=0.3),
              progress=False, figures=False)
    pool = campaign("pendubot", "boxqp", 3, workers=2, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        das = campaign("pendubot", "boxqp", 3, scheduler=cl.scheduler_address, **kw)
    assert deterministic_view(das) == deterministic_view(pool)
    assert [r.seed for r in das.per_run] == [r.seed for r in pool.per_run]


def test_bad_scheduler_is_a_one_line_error(tmp_path):
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "robustness", "--runs", "1", "--scheduler", "nowhere",
                           "--out", str(tmp_path), "--no-progress", "--no-figures"], capture_output=True, text=True)
    assert proc.returncode == 2 and "scheduler must look like tcp://HOST:PORT" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
