"""Charging the controller for its compute time and planning beside the control loop (issue 20,
items 3 and 4): ddp_runtime.latency, Controller(latency=..., planner=...), the benchmark entry's
latency, the per-call timing in the summaries."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from paced_controllers import SlowPaced

from ddp_runtime.controller import Controller
from ddp_runtime.experiments import ConfigError, build_controller, build_plant, make_config, run_swingup
from ddp_runtime.latency import CallTimes, Latency, LatencyKind, Planner, call_stats, merge_reports, next_slot
from ddp_runtime.closed_loop import run_closed_loop

ROOT = Path(__file__).resolve().parents[1]


# -- the latency value and its rounding --------------------------------------------------------
def test_latency_parses_measured_seconds_and_zero():
    assert Latency.parse("measured") == Latency(LatencyKind.MEASURED) and Latency.parse(" Measured ").measured
    assert Latency.parse("0.002") == Latency(LatencyKind.FIXED, 0.002) == Latency.parse(0.002)
    assert Latency.parse(0).zero and Latency.parse(None).zero and Latency.parse("0").zero
    assert not Latency.parse("measured").zero and not Latency.parse(1e-6).zero
    assert str(Latency.parse("measured")) == "measured" and str(Latency.parse(0.002)) == "0.002"
    for bad in (-1, "-1", "soon", "nan", float("inf"), True, [0.1]):
        with pytest.raises(ValueError, match="latency must be 'measured' or a number of seconds >= 0"):
            Latency.parse(bad)


def test_latency_rounds_up_to_whole_control_periods():
    fixed = Latency.parse
    assert fixed(0.002).periods(0.0, 0.002) == 1  # the brief's example: 2 ms at 500 Hz
    assert fixed(0.0021).periods(0.0, 0.002) == 2
    assert fixed(1e-6).periods(0.0, 0.002) == 1
    assert fixed(0.0).periods(5.0, 0.002) == 0  # a fixed value ignores the wall time
    # 0.07 / 0.01 = 7.000000000000001 in floating point: 7 periods, not 8 (PERIOD_TOL)
    assert 0.07 / 0.01 > 7 and fixed(0.07).periods(0.0, 0.01) == 7
    assert fixed(0.006).periods(0.0, 0.002) == 3
    m = Latency.parse("measured")
    assert m.periods(1e-7, 0.002) == 1 and m.periods(0.002, 0.002) == 1 and m.periods(0.00201, 0.002) == 2
    assert m.periods(0.0041, 0.002) == 3


def test_next_slot_is_the_first_slot_at_or_after():
    assert [next_slot(0, 5, e) for e in (0, 1, 5, 6, 11, 15)] == [0, 5, 5, 10, 15, 15]
    assert next_slot(3, 4, 2) == 3 and next_slot(3, 4, 8) == 11


def test_call_stats_count_overruns_of_the_period():
    s = call_stats([0.001, 0.002, 0.0021, 0.01], 0.002)
    assert s["n"] == 4 and s["overruns"] == 2 and s["max_ms"] == pytest.approx(10.0)
    assert s["p50_ms"] == pytest.approx(float(np.percentile([1, 2, 2.1, 10], 50)))
    assert call_stats([], 0.002) == {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None, "overruns": 0}
    c = CallTimes()
    c.add("replan", 0.003)
    c.add("policy", 0.0001)
    c.add_latency(2)
    r = c.report(0.002)
    assert r["replan"]["overruns"] == 1 and r["policy"]["overruns"] == 0 and "first" not in r
    assert r["latency_periods"]["counts"] == {"2": 1}
    m = merge_reports([r, None, r])
    assert m["runs"] == 2 and m["replan"]["n"] == 2 and m["replan"]["overruns"] == 2
    assert m["latency_periods"]["counts"] == {"2": 2}


# -- latency 0: the loop of before --------------------------------------------------------------
def test_latency_zero_given_explicitly_is_bit_identical_to_the_default():
    """--latency 0 / [run] latency = 0 / planner sync are today's loop: the same arrays, to the
    bit, as the default (whose one-rate case equals the loop of before issue 11:
    test_control_rate.py::test_default_control_dt_reproduces_the_one_rate_loop_bit_identically)."""
    base = make_config("acrobot", "boxqp", control_dt=0.002, duration=0.6)
    zero = make_config("acrobot", "boxqp", control_dt=0.002, duration=0.6, latency=0, planner="sync")
    cfg = {"run": {"latency": 0, "planner": "sync"}}
    from ddp_runtime.experiments import load_config
    full = load_config()
    full["run"].update(cfg["run"])
    keyed = make_config("acrobot", "boxqp", full, control_dt=0.002, duration=0.6)
    assert zero.rate.latency.zero and keyed.rate.latency.zero and keyed.rate.planner is Planner.SYNC
    runs = [run_swingup(c) for c in (base, zero, keyed)]
    for r in runs[1:]:
        assert np.array_equal(r.run.X, runs[0].run.X) and np.array_equal(r.run.U, runs[0].run.U)
        assert "swap_steps" not in r.run.plans  # the uncharged path
    s = runs[0].summary
    assert s.latency == "0" and s.planner == "sync"
    assert s.calls["latency_periods"]["counts"] == {"0": s.replans}


def test_latency_zero_at_one_rate_is_the_legacy_loop():
    from test_control_rate import legacy_loop
    cfg = make_config("pendubot", "boxqp", duration=0.5, latency=0)
    res = run_swingup(cfg)
    parts = build_controller(cfg)
    X, U, iters = legacy_loop(parts.mpc, build_plant(cfg), parts.problem.x0, cfg.steps, cfg.dt)
    assert np.array_equal(res.run.X, X) and np.array_equal(res.run.U, U)
    assert np.array_equal([r.iterations for r in res.run.steps], iters)


# -- a fixed latency: recomputed --------------------------------------------------------------
def recompute(d, lo=-5.0, hi=5.0):
    """Every control of a charged run from its log: at period s the plan r that took effect last
    (swap_steps[r] <= s) at index j = s - replan_steps[r] (its measurement's period as origin)."""
    n = int(round(float(d["dt"]) / float(d["control_dt"])))
    swaps, origins = d["swap_steps"], d["replan_steps"]
    S = len(d["controller_u"])
    U, active = np.empty((S, d["plan_U"].shape[2])), np.empty(S, dtype=int)
    for s in range(S):
        r = max(q for q in range(len(swaps)) if 0 <= swaps[q] <= s)
        j = s - origins[r]
        i = j // n
        u = d["plan_U"][r, i] + d["plan_K"][r, i] @ (d["policy_x"][s] - d["plan_xref"][r, j])
        U[s], active[s] = np.clip(u, lo, hi), r
    return U, active


def _charged_run(robot, latency, control_dt=0.002, duration=0.6, **kw):
    cfg = make_config(robot, "boxqp", control_dt=control_dt, duration=duration, latency=latency, **kw)
    parts = build_controller(cfg)
    ctrl = Controller(parts.mpc, cfg.rate.control_dt, cfg.rate.replan_every, cfg.rate.plan_interpolation, record=True,
                      latency=cfg.rate.latency)
    run = run_closed_loop(ctrl, build_plant(cfg), parts.problem.x0, cfg.control_steps, cfg.period)
    return cfg, parts, ctrl, run


def test_fixed_latency_of_one_period_runs_the_previous_policy_then_the_new_one_at_index_1():
    """0.002 s at 500 Hz (knots 10 ms, a replan every knot): the plan measured at a replan period
    s takes effect at s + 1; at s the control is the previous plan's policy (index s - s_prev = 5)
    on the current measurement, from s + 1 the new plan's policy from index 1. Recomputed from the
    log to the bit (the same operations)."""
    cfg, parts, ctrl, run = _charged_run("pendubot", 0.002)
    d = run.plans
    S = cfg.control_steps
    assert np.array_equal(d["replan_steps"], np.arange(0, S, 5))
    assert d["swap_steps"][0] == 0 and np.array_equal(d["swap_steps"][1:], np.arange(5, S, 5) + 1)
    assert np.array_equal(d["controller_u"], run.U)  # no plant-side delay: what the plant got
    U, active = recompute(d)
    assert np.array_equal(U, d["controller_u"])
    for r, s in enumerate(d["replan_steps"][1:], start=1):
        assert active[s] == r - 1 and s - d["replan_steps"][r - 1] == 5  # the previous plan at index 5
        assert active[s + 1] == r  # the new plan from index 1
    # the first plan (computed before the robot moves) is in effect at once: its first control
    assert np.array_equal(run.U[0], d["plan_U"][0, 0])
    # the references recomputed by the model's step (knot i of plan r over j control periods)
    from ddp_runtime.types import Params
    model = parts.model
    r, j = 7, 3
    x = model.step(d["plan_X"][r, 0], d["plan_U"][r, 0], Params(model.param_names, d["plan_params"][r]),
                   j * cfg.rate.control_dt)
    assert np.abs(x - d["plan_xref"][r, j]).max() <= 1e-12
    assert run.calls["latency_periods"]["counts"] == {"0": 1, "1": S // 5 - 1}


def test_the_next_replan_waits_for_the_previous_plan():
    """0.012 s = 6 periods at 500 Hz, more than a knot (5 periods): the plan measured at 5 takes
    effect at 11, the next replan starts at the first slot at or after it (15), and so on; its
    warm start shifts the previous plan by the knots in between (2)."""
    cfg = make_config("pendubot", "boxqp", control_dt=0.002, duration=0.3, latency=0.012)
    parts = build_controller(cfg)
    knots = []
    orig = parts.mpc.solve_from

    def solve_from(x, k=None):
        knots.append(k)
        return orig(x, k)
    parts.mpc.solve_from = solve_from
    ctrl = Controller(parts.mpc, cfg.rate.control_dt, latency=cfg.rate.latency)
    run = run_closed_loop(ctrl, build_plant(cfg), parts.problem.x0, cfg.control_steps, cfg.period)
    d = run.plans
    assert list(d["replan_steps"][:4]) == [0, 5, 15, 25] and list(d["swap_steps"][:4]) == [0, 11, 21, 31]
    assert all(d["swap_steps"][r] < d["replan_steps"][r + 1] for r in range(len(d["replan_steps"]) - 1))
    assert knots[:4] == [None, 1, 2, 2]  # the first solve is cold
    assert [r.replan for r in run.steps[:16]].count(True) == 3
    U, _ = recompute(d)
    assert np.array_equal(U, d["controller_u"])


def test_measured_latency_is_the_wall_time_rounded_up():
    """Each plan takes effect ceil(wall / control_dt) periods after its measurement; a solve made
    slower by 2.5 ms (sleep) is charged at least 2 periods of 2 ms."""
    cfg = make_config("pendubot", "boxqp", control_dt=0.002, duration=0.3, latency="measured")
    parts = build_controller(cfg)
    orig = parts.mpc.solve_from

    def slow(x, k=None):
        if k is not None:
            time.sleep(0.0025)
        return orig(x, k)
    parts.mpc.solve_from = slow
    ctrl = Controller(parts.mpc, cfg.rate.control_dt, latency=cfg.rate.latency)
    run = run_closed_loop(ctrl, build_plant(cfg), parts.problem.x0, cfg.control_steps, cfg.period)
    d = run.plans
    took = d["swap_steps"] - d["replan_steps"]
    charged = np.ceil(d["plan_wall_s"] / cfg.rate.control_dt).astype(int)
    done = d["swap_steps"] >= 0
    assert took[0] == 0 and np.array_equal(took[1:][done[1:]], charged[1:][done[1:]])
    assert (took[1:][done[1:]] >= 2).all() and done.sum() >= 4
    U, _ = recompute(d)
    assert np.array_equal(U, d["controller_u"])


def test_a_latency_is_refused_with_a_compensated_delay_and_bad_planner_names():
    with pytest.raises(ConfigError, match="not combined with a latency or the thread planner"):
        make_config("pendubot", "boxqp", latency=0.01, compensate_delay=1)
    with pytest.raises(ConfigError, match="unknown planner 'fast'; choose from sync, thread"):
        make_config("pendubot", "boxqp", planner="fast")
    parts = build_controller(make_config("pendubot", "boxqp", duration=0.1))
    with pytest.raises(ValueError, match="unknown planner 'fast'"):
        Controller(parts.mpc, planner="fast")
    with pytest.raises(ValueError, match="latency must be 'measured' or a number of seconds >= 0, got 'soon'"):
        Controller(parts.mpc, latency="soon")


def test_swingup_cli_with_a_latency_reports_each_kind_of_call(tmp_path):
    """The README's command with --latency (shortened): summary.json and the printed line carry
    each kind of call's p50 / p99 / max and the overruns of the 2 ms period."""
    r = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", "--robot", "pendubot", "--control-dt", "0.002",
                        "--latency", "measured", "--duration", "0.5", "--out", str(tmp_path), "--no-figures",
                        "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["latency"] == "measured" and s["planner"] == "sync"
    c = s["calls"]
    assert c["control_dt_ms"] == 2.0 and c["first"]["n"] == 1
    assert c["replan"]["n"] + c["policy"]["n"] == 249 and c["replan"]["n"] >= 1
    for kind in ("replan", "policy"):
        assert set(c[kind]) == {"n", "p50_ms", "p99_ms", "max_ms", "overruns"}
        assert 0 < c[kind]["p50_ms"] <= c[kind]["p99_ms"] <= c[kind]["max_ms"]
    assert all(int(d) >= 1 for d in c["latency_periods"]["counts"] if d != "0")
    assert "latency=measured" in r.stdout and "replan p50/p99/max" in r.stdout and "overruns" in r.stdout
    d = np.load(tmp_path / "trajectory.npz")
    assert "swap_steps" in d and str(d["latency"]) == "measured"


# -- the thread planner ---------------------------------------------------------------------------
def test_thread_planner_swaps_plans_in_from_their_origin():
    """Driven as fast as it goes (not in real time): plans are solved on the worker, swapped in at a
    later call and indexed from the period they were measured at; every control recomputes from the
    log; the control thread never waits for a solve (calls between are policy calls)."""
    cfg = make_config("pendubot", "boxqp", control_dt=0.002, duration=0.4, planner="thread")
    parts = build_controller(cfg)
    ctrl = Controller(parts.mpc, cfg.rate.control_dt, record=True, planner="thread")
    assert ctrl.charged and ctrl._worker_step_fn is not ctrl._step_fn
    x = parts.problem.x0.copy()
    plant = build_plant(cfg)
    plant.reset(x)
    with ctrl:
        for k in range(cfg.control_steps):
            u = ctrl.control(plant.state(), k * cfg.rate.control_dt)
            plant.step(u, cfg.rate.control_dt, None)
            time.sleep(0.0005)  # give the worker time to finish some plans
        d = ctrl.log_arrays()
        t = ctrl.timing()
    assert ctrl._executor is None  # closed
    done = d["swap_steps"] >= 0
    assert done.sum() >= 5 and (d["swap_steps"][done][1:] > d["replan_steps"][done][1:]).all()
    U, _ = recompute(d)
    assert np.array_equal(U, d["controller_u"])
    assert t["planner"] == "thread" and t["solve"]["n"] >= 5 and t["solve_iterations"]["max"] >= 1


class _IdentifyWhileSolving:
    """An estimator (the Estimator protocol) passing the measurement through; it identifies
    ``params`` (the model's parameter type) once, at the first observation made while the
    controller's worker runs a solve (``emitted_at``: that observation's number)."""

    filters_every_period = False

    def __init__(self, params, solving):
        self.params, self.solving = params, solving
        self.n, self.emitted_at, self._due = 0, None, False

    def reset(self) -> None:
        self.n = 0

    def observe(self, x):
        self.n += 1
        if self.emitted_at is None and self.solving():
            self.emitted_at, self._due = self.n, True
        return np.asarray(x, dtype=float)

    def observe_between(self, x):
        return np.asarray(x, dtype=float)

    def applied(self, u) -> None:
        pass

    def period_input(self, u, dt: float) -> None:
        pass

    def params_update(self):
        due, self._due = self._due, False
        return self.params if due else None


def _adoptions(mpc, controller) -> list:
    """Wrap mpc.set_params: each call's (params, whether no solve ran, the estimator's count)."""
    adopted, set_params = [], mpc.set_params

    def recorded(params):
        fut = controller._future
        adopted.append((params, fut is None or fut.done(), mpc.estimator.n))
        set_params(params)

    mpc.set_params = recorded
    return adopted


def _solving(controller):
    return lambda: controller._future is not None and not controller._future.done()


def test_thread_planner_adopts_identified_parameters_only_between_solves():
    """Parameters an estimator identifies while the worker solves are kept until the next replan
    (the solver the worker uses is never changed under it), then planned with (periods clock)."""
    import dataclasses
    cfg = make_config("pendubot", "boxqp", control_dt=0.002, duration=0.2, planner="thread")
    parts = build_controller(cfg)
    new = dataclasses.replace(parts.problem.params, m2=2.1)
    ctrl = Controller(parts.mpc, cfg.rate.control_dt, planner="thread")
    est = parts.mpc.estimator = _IdentifyWhileSolving(new, _solving(ctrl))
    adopted = _adoptions(parts.mpc, ctrl)
    x = parts.problem.x0.copy()
    deadline = time.perf_counter() + 30.0  # (wall time: a loaded machine's worker is slow)
    with ctrl:  # called back to back: the worker is still solving at some knots' calls
        k = 0
        while not adopted and time.perf_counter() < deadline:
            ctrl.control(x, k * cfg.rate.control_dt)
            k += 1
    assert est.emitted_at is not None  # identified at a call while a solve ran ...
    assert len(adopted) == 1 and adopted[0][:2] == (new, True)  # ... adopted when none ran,
    assert adopted[0][2] > est.emitted_at and parts.mpc.problem.params == new  # at a later call


def test_thread_planner_in_real_time_swings_up_and_answers_fast():
    """A robot's loop (examples/drive_controller.py --planner thread): 5 s of a pendubot swing-up at
    500 Hz in real time (time.sleep to each 2 ms tick, a hand-written NumPy simulation, 10 % heavier
    second link, sensor noise), the solves on the worker thread. It swings up, and the control calls
    answer within the period: their median below a tenth of it, their p95 below it. Measured on this
    2-core machine (unpinned): quiet (load 0.8) all calls p50 0.07 ms, p95 ~0.5 ms, p99 0.87-1.16
    ms, the policy calls' p99 0.10-0.16 ms; with other work on the machine (load 2.4) p95 0.75-0.93
    ms but p99 2.9-3.9 ms (the control thread waits for a core), so the p99 is not asserted. The
    slowest calls are the replan calls (the state estimate before the solve is handed over); the
    solves themselves (p50 2.7-2.9 ms) mostly outlast the period, which is what the worker is for."""
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import drive_controller as D
    finally:
        sys.path.pop(0)
    stats = {}
    t, X, U, cfg = D.run("pendubot", 0.002, 5.0, planner="thread", stats=stats)
    e = np.abs(D.upright_error(X))
    last = t >= t[-1] - 0.5 - 1e-9
    assert (e[last] < 0.1).all() and (np.abs(X[last, 2:]) < 0.5).all(), e[-1]
    tm = stats["timing"]
    period_ms = 2.0
    calls = stats["call_s"][1:] * 1e3  # after the first call (the first plan, before the robot moves)
    p50, p95 = np.percentile(calls, [50, 95])
    assert p50 < period_ms / 10 and p95 < period_ms, np.percentile(calls, [50, 95, 99, 100])
    # the solves ran beside the loop: as many as the replan calls that started them, most longer than
    # a period, each plan in effect at least one period after its measurement
    assert tm["solve"]["n"] >= 200 and tm["solve"]["n"] <= tm["replan"]["n"] <= tm["solve"]["n"] + 1
    assert tm["first"]["n"] == 1 and tm["latency_periods"]["counts"].get("0") == 1


# -- the benchmark entry ----------------------------------------------------------------------------
def _entry(latency, robot="pendubot"):
    from ddp_runtime.realaigym.presets import load_preset, with_overrides
    return with_overrides(load_preset("tuned", robot), latency=Latency.parse(latency))()


def test_benchmark_entry_latency_zero_unchanged_and_fixed_latency_schedule():
    """The entry (8 ms between replans, 2 ms calls): latency 0 gives the same torques as before
    (every call); 0.002 s delays each plan by one call (every slot used); 0.010 s = 5 calls, more
    than the 4 calls between slots, makes each replan wait for the next slot (16 ms apart)."""
    from ddp_runtime.realaigym.simulate import run_episode
    ep0 = run_episode(_entry(0), t_final=0.3)
    assert ep0.extra["calls"]["latency_periods"]["counts"] == {"0": 38}
    assert ep0.extra["calls"]["first"]["n"] == 1 and ep0.extra["calls"]["replan"]["n"] == 37
    ep1 = run_episode(_entry(0.002), t_final=0.3)
    c1 = ep1.extra["calls"]
    assert c1["latency_periods"]["counts"] == {"0": 1, "1": 37} and c1["replan"]["n"] == 37
    assert not np.array_equal(ep1.U, ep0.U) and np.array_equal(ep1.U[:4], ep0.U[:4])  # the first plan at once
    ep5 = run_episode(_entry(0.010), t_final=0.3)
    c5 = ep5.extra["calls"]
    # replans at 0, 8, 24, 40, ... ms (0 exempt; 8 -> ready 18 -> slot 24 -> ready 34 -> slot 40 ...)
    assert c5["latency_periods"]["counts"] == {"0": 1, "5": 18} and c5["replan"]["n"] == 19
    assert c5["policy"]["n"] == 150 - 1 - 19


def test_benchmark_entry_charges_a_cold_start_after_a_gap_not_the_first_plan():
    c = _entry(0.01)
    c.reset()
    x0 = np.zeros(4)
    c.control(0.0, x0)
    assert c.last_call == "first" and c.plan is not None and c.pending is None
    c.control(0.002, x0)
    assert c.last_call == "policy"
    u = c.control(0.2, x0)  # a gap of more than cold_gap: a cold start, charged 5 calls
    assert c.last_call == "cold" and c.plan is None and c.pending is not None
    assert np.array_equal(u, np.zeros(2))  # no plan in effect yet: the safe output
    for k in range(1, 5):
        assert np.array_equal(c.control(0.2 + 0.002 * k, x0), np.zeros(2)) and c.plan is None
    c.control(0.2 + 0.010, x0)
    assert c.plan is not None and c.pending is None and c.t_plan == 0.2
    rep = c.timing()
    assert rep["cold"]["n"] == 1 and rep["first"]["n"] == 1 and rep["latency"] == "0.01"


@pytest.mark.slow  # a full v2 episode through the CLI (5-8 s)
def test_benchmark_cli_with_a_fixed_latency_holds_its_v2_performance(tmp_path):
    """The README's command: realaigym performance of the acrobot with every plan one 2 ms call late
    (measured: 0.6953, against 0.6954 without); scores.json has each kind of call's timing."""
    r = subprocess.run([sys.executable, "-m", "ddp_runtime", "realaigym", "performance", "--robot", "acrobot",
                        "--latency", "0.002", "--out", str(tmp_path), "--no-progress"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "scores.json").read_text())
    assert s["success"] and s["score"] >= 0.69, s["score"]
    c = s["calls"]
    assert c["latency"] == "0.002" and c["latency_periods"]["counts"] == {"0": 1, "1": 1249}
    assert c["first"]["n"] == 1 and c["replan"]["n"] == 1249 and c["policy"]["n"] == 3750
    assert "overruns" in r.stdout and s["controller_config"]["latency"] == {"kind": "fixed", "seconds": 0.002}


def test_benchmark_preset_latency_key(tmp_path):
    from ddp_runtime.realaigym.presets import PresetError, load_preset
    f = tmp_path / "p.toml"
    f.write_text('[m.pendubot]\nlatency = "measured"\n[z.pendubot]\nlatency = 0.004\n[b.pendubot]\nlatency = "soon"\n'
                 '[n.pendubot]\nlatency = -1\n')
    assert load_preset("m", "pendubot", f).latency.measured
    assert load_preset("z", "pendubot", f).latency == Latency(LatencyKind.FIXED, 0.004)
    for name in ("b", "n"):
        with pytest.raises(PresetError, match=f"preset {name}.pendubot: latency must be 'measured' or a number"):
            load_preset(name, "pendubot", f)


# -- the benchmark entry with its planner beside the loop (issue 20, item 3) -----------------------
def _thread_entry(latency=0, robot="pendubot"):
    from ddp_runtime.realaigym.presets import load_preset, with_overrides
    return with_overrides(load_preset("realtime", robot), latency=Latency.parse(latency), planner="thread")()


def _wait_for_worker(c, timeout=5.0):
    fut = c.controller._future
    if fut is not None:
        fut.result(timeout=timeout)


def test_benchmark_entry_thread_planner_answers_from_the_plan_in_effect():
    """The entry's calls with the thread planner: the first plan in effect at once; a replan call
    hands the solve to the worker and answers from the plan in effect (which stays); the finished
    plan takes effect at the next call, indexed from the time of the call that measured it."""
    from ddp_runtime.realaigym.simulate import Plant, leaderboard_params
    c = _thread_entry()
    assert c.paced
    c.reset()
    plant = Plant(leaderboard_params("pendubot"))
    x = (0.0, 0.0, 0.0, 0.0)
    t, dt = 0.0, 0.002
    origins = []
    try:
        for i in range(40):
            before = c.plan
            u = c.control(t, np.array(x))
            assert np.isfinite(u).all() and abs(u[0]) <= 6.0 and u[1] == 0.0
            if i == 0:
                assert c.last_call == "first" and c.plan is not None and c.t_plan == 0.0
            elif c.last_call == "replan":
                assert c.plan is before and c.pending is not None  # the worker has it; the call did not wait
                origins.append(t)
                _wait_for_worker(c)
            elif before is not None and c.plan is not before:
                assert c.t_plan == origins[-1] and c.pending is None  # swapped in, from its measurement's time
            x = plant.step(x, (float(u[0]), 0.0), dt)
            t += dt
        rep = c.timing()
    finally:
        c.close()
    assert len(origins) >= 9 and rep["planner"] == "thread"
    assert rep["solve"]["n"] == len(origins) and rep["replan"]["n"] == len(origins)
    # every plan waited for finished before the next call: each took effect one call after its measurement
    assert rep["latency_periods"]["counts"] == {"0": 1, "1": len(origins) - (c.pending is not None)}


def test_benchmark_entry_thread_planner_adopts_identified_parameters_at_the_next_replan():
    """The entry's calls clock with the thread planner: parameters identified while the worker
    solves wait for the next replan call, when no solve runs."""
    import dataclasses
    c = _thread_entry()
    c.reset()
    mpc = c.controller.mpc
    new = dataclasses.replace(mpc.problem.params, m2=mpc.problem.params.m2 * 1.05)
    est = mpc.estimator = _IdentifyWhileSolving(new, _solving(c.controller))
    adopted = _adoptions(mpc, c.controller)
    x0 = np.zeros(4)
    deadline = time.perf_counter() + 30.0  # (wall time: a loaded machine's worker is slow)
    try:
        t = 0.0
        while not adopted and time.perf_counter() < deadline:  # called back to back
            c.control(t, x0)
            t += 0.002
    finally:
        c.close()
    assert est.emitted_at is not None and len(adopted) == 1 and adopted[0][:2] == (new, True)
    assert adopted[0][2] > est.emitted_at and mpc.problem.params == new


def test_benchmark_entry_thread_planner_with_a_fixed_latency_waits_for_it():
    """A fixed latency with the thread planner: a finished plan still takes effect only at its
    measurement's time plus the latency (10 ms: 5 calls)."""
    c = _thread_entry(0.010)
    c.reset()
    x0 = np.zeros(4)
    try:
        c.control(0.0, x0)
        first = c.plan
        t, n_replan = 0.002, None
        while n_replan is None:
            c.control(t, x0)
            if c.last_call == "replan":
                n_replan = t
                _wait_for_worker(c)
            t += 0.002
        while t < n_replan + 0.010 - 1e-9:
            c.control(t, x0)
            assert c.plan is first, t  # finished, not yet in effect
            t += 0.002
        c.control(t, x0)
        assert c.plan is not first and abs(c.t_plan - n_replan) < 1e-12
    finally:
        c.close()


def test_periods_overrun_counts_whole_periods_past_the_call_time():
    """The whole periods between call k's due time (clock0 + k dt) and now; bounds from the clock
    read before and after the call (a stalled machine moves the count, never outside them)."""
    from ddp_runtime.closed_loop import periods_overrun
    dt = 0.002
    for ago, k in ((-1.0, 0), (0.0101, 0), (0.0101, 3), (0.5, 100), (0.5, 300)):
        before = time.perf_counter()
        clock0 = before - ago
        n = periods_overrun(clock0, k, dt)
        after = time.perf_counter()
        lo = max(0, int((before - clock0 - k * dt) / dt))
        hi = max(0, int((after - clock0 - k * dt) / dt))
        assert lo <= n <= hi, (ago, k, n, lo, hi)
    assert periods_overrun(time.perf_counter() + 1.0, 0, dt) == 0  # early: none


def test_a_paced_episode_runs_in_real_time_and_a_slow_call_makes_the_robot_run_late():
    """run_episode with a paced controller: wall time at least the simulated time; each period a call
    overran gets no call, the torque sent last held (the hardware loop's rule), every row recorded."""
    from ddp_runtime.realaigym.simulate import run_episode
    ctrl = SlowPaced()
    w0 = time.perf_counter()
    ep = run_episode(ctrl, t_final=0.2)
    wall = time.perf_counter() - w0
    assert wall >= 0.2 - 0.002
    assert len(ep.U) == 100 and ep.error is None
    missed = ep.extra["missed_periods"]
    assert missed >= 9 and len(ctrl.calls) + missed == 100  # each slow call (9 of them at least) overran a period
    called = np.isin(np.round(ep.T[:-1], 9), np.round(ctrl.calls, 9))
    assert called.sum() == len(ctrl.calls)
    for i in np.flatnonzero(~called):  # a period without a call: the previous period's torque and command
        assert np.array_equal(ep.U[i], ep.U[i - 1]) and np.array_equal(ep.U_cmd[i], ep.U_cmd[i - 1])
