"""Benchmark of the control rate apart from the knot spacing (issue 11): prints figures, it asserts
nothing.

    .venv/bin/python -m ddp_runtime.bench_rate                     # both robots, 500 Hz, 5 s
    .venv/bin/python -m ddp_runtime.bench_rate --control-dt 0.001 --faults

1. The cost of one policy call, u = sat(u_ff + K (x - x_plan(t))), estimator excluded: the bare
   LocalPolicy call and Controller.control at a period that is not a knot (median, p99 over
   20 000 calls, in us).
2. Closed-loop box-QP swing-ups (realistic setting) with x_plan from the model and from linear
   interpolation: success, t_upright, the replan step times (p50 / p99 in ms, against the knot
   spacing) and the gap |x - x_plan| over the policy's periods. --faults adds the campaign's
   default faults of the arm (10 % mismatch, noise, an impulse; seed 7) on the control grid.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from .controller import LocalPolicy, PlanInterpolation, plan_reference
from .factory import make_controller
from .experiments import make_config, run_swingup


def policy_cost(robot: str, control_dt: float, calls: int = 20000) -> dict:
    """Median / p99 (us) of the bare policy call and of Controller.control between knots.

    One plan serves every call (replan_every = the horizon): the calls of a run's control periods
    that are not replans, timed through the public API (``Controller.step``)."""
    cfg = make_config(robot, "boxqp", control_dt=control_dt, estimation_enabled=False)
    cfg = cfg.with_options(replan_every=cfg.horizon)
    ctrl = make_controller(cfg)
    x0 = np.zeros(4)
    first = ctrl.step(x0, 0)  # the first plan
    plan, n, p = first.plan, ctrl.n, ctrl.problem
    m = cfg.horizon
    xref = plan_reference(p.model, p.params, plan.X[:m + 1], plan.U[:m], n, ctrl.dt, PlanInterpolation.MODEL)
    pol = LocalPolicy(plan.U[:m], plan.gains.K[:m], xref, n, p.bounds.u_min, p.bounds.u_max, False)
    rng = np.random.default_rng(0)
    xs = x0 + 1e-3 * rng.standard_normal((calls, 4))
    bare = np.empty(calls)
    for i in range(calls):
        j = 1 + i % (m * n - 1)
        t0 = time.perf_counter()
        pol(xs[i], j)
        bare[i] = time.perf_counter() - t0
    full = []
    k = 0
    while len(full) < calls:
        k += 1
        if k % (m * n) == 0:  # the next plan: a replan, not timed here
            ctrl.step(xs[len(full)], k)
            continue
        t0 = time.perf_counter()
        ctrl.control(xs[len(full)], k * ctrl.control_dt)
        full.append(time.perf_counter() - t0)
    us = lambda a: {"p50": float(np.median(a) * 1e6), "p99": float(np.percentile(a, 99) * 1e6)}
    return {"policy": us(bare), "control": us(np.array(full))}


def swingup(robot: str, control_dt: float, interpolation: str, faults: bool, duration: float,
            time_budget: float | None = None, seed: int = 7) -> dict:
    cfg = make_config(robot, "boxqp", control_dt=control_dt, plan_interpolation=interpolation, duration=duration,
                      time_budget_s=time_budget)
    real = None
    if faults:
        from .arm.faults import FaultConfig
        real = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, impulse=0.5).realize(
            seed, robot, cfg.period, cfg.control_steps, cfg.plant.params)
    res = run_swingup(cfg, faults=real)
    s = res.summary.to_json()  # the summary's JSON dict, with two figures of this benchmark added
    U = res.run.U[:, 0]
    s["du_mean"] = float(np.abs(np.diff(U)).mean())  # mean |u_k - u_k-1| over the control periods
    s["final_err"] = float(np.linalg.norm(s["final_error"]))
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime.bench_rate", description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["pendubot", "acrobot"])
    ap.add_argument("--control-dt", type=float, default=0.002, help="control period in s (default 0.002)")
    ap.add_argument("--duration", type=float, default=5.0, help="s")
    ap.add_argument("--faults", action="store_true", help="also with mismatch, noise and an impulse (seed 7)")
    ap.add_argument("--time-budget", type=float, default=None, help="per-replan solve budget in s (default none)")
    args = ap.parse_args(argv)
    print(f"control_dt = {args.control_dt * 1e3:g} ms, knots dt = 10 ms, time budget {args.time_budget}")
    for robot in args.robots:
        c = policy_cost(robot, args.control_dt)
        print(f"{robot}: policy call p50 {c['policy']['p50']:.1f} us p99 {c['policy']['p99']:.1f} us; "
              f"Controller.control between knots p50 {c['control']['p50']:.1f} us p99 {c['control']['p99']:.1f} us")
    print(f"{'robot':9} {'Hz':>4} {'faults':6} {'x_plan':7} {'success':7} {'t_up s':>7} {'replan p50':>10} {'p99 ms':>7} "
          f"{'max':>6} {'gap|q| p95 rad':>15} {'gap|qd| p95 rad/s':>18} {'gap norm max':>12} {'mean|du| Nm':>11} "
          f"{'|e_final|':>9}")
    for robot in args.robots:
        cases = [(0.01, False, "model")]  # the one-rate loop (100 Hz) for the replan times' comparison
        cases += [(args.control_dt, f, i) for f in ([False, True] if args.faults else [False]) for i in ("model", "linear")]
        for cdt, faults, interp in cases:
                s = swingup(robot, cdt, interp, faults, args.duration, args.time_budget)
                g = s.get("plan_gap") or {"p95": [float("nan")] * 4}
                p95 = g.get("p95", [float("nan")] * 4)
                t_up = "-" if s["t_upright"] is None else f"{s['t_upright']:.2f}"
                print(f"{robot:9} {1 / cdt:4.0f} {str(faults):6} {interp:7} {str(s['success']):7} {t_up:>7} "
                      f"{s['step_ms']['p50']:10.2f} {s['step_ms']['p99']:7.2f} {s['step_ms']['max']:6.1f} "
                      f"{max(p95[:2]):15.2e} {max(p95[2:]):18.2e} {g.get('norm_max', float('nan')):12.2e} "
                      f"{s['du_mean']:11.4f} {s['final_err']:9.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
