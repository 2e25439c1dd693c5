"""Benchmark: per-iteration times of the three solver backends (python, sweep, compiled), the
per-knot time of a horizon with and without generated horizon-wide functions (N = 300 vs 347),
the MPC step time over the 5 s box-QP swing-up (sweep and compiled), the real-time factor,
`make codegen` time from scratch, peak memory.

    python -m ddp_runtime bench --out DIR              (or `make bench`)
    python -m ddp_runtime bench realtime --out DIR     per-call times at 500 Hz / 1 kHz on one core
                                                       (ddp_runtime/bench_realtime.py)

Times are medians / percentiles over many iterations measured in one run (the machines are
shared and noisy: compare ratios within one run).
"""
from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .argtypes import positive_int
from .ddp import DDPSolver
from .experiments import load_config, make_config, run_swingup
from .io import ensure_dir, write_json
from .machine_info import machine
from .model import load_model
from .problem import Problem
from .types import Backend, InputMode, SolverOptions, StateBounds


def _pct(a) -> dict:
    a = np.asarray(a, dtype=float) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "n": int(a.size)}


def iteration_times(robot: str, backend: Backend, iterations: int = 60, repeats: int = 1,
                    horizon: int | None = None) -> dict:
    """Backward / forward (line search) / whole-iteration times (ms) of box-QP DDP on the RK4
    swing-up problem from zero controls, N = horizon (default the configuration's, 300)."""
    config = make_config(robot, InputMode.BOXQP, load_config())
    model = load_model(robot, "rk4")
    N = config.horizon if horizon is None else horizon
    prob = Problem(model, model.task.x0, N, config.weights, config.bounds)
    solver = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=backend, max_iterations=iterations,
                                           cost_rtol=1e-12, feedforward_tol=1e-12))
    bwd, fwd, tot = [], [], []
    for _ in range(repeats):
        res = solver.solve()
        for r in res.history:
            bwd.append(r.backward_s)
            fwd.append(r.forward_s)
            tot.append(r.backward_s + r.forward_s)
    return {"backward_ms": _pct(bwd), "forward_ms": _pct(fwd), "iteration_ms": _pct(tot)}


#: a horizon without generated horizon-wide functions (the models are generated for 300 and 200)
UNGENERATED_HORIZON = 347


def horizon_times(robot: str, backend: Backend, horizon: int, iterations: int = 60) -> dict:
    """Whole-iteration p50 (ms) and per knot (us) at ``horizon`` knots; whether the model has its
    generated horizon-wide functions for it (the sweep backend's fast path; the compiled solve
    calls the per-knot functions at any N)."""
    t = iteration_times(robot, backend, iterations, horizon=horizon)
    it = t["iteration_ms"]
    has = load_model(robot, "rk4").library.has(f"horizon_{horizon}")
    return {"N": horizon, "backend": backend.value, "generated_horizon_functions": bool(has),
            "iteration_ms": it, "per_knot_us": it["p50"] * 1e3 / horizon}


def mpc_times(robot: str, backend: Backend) -> dict:
    config = make_config(robot, InputMode.BOXQP, backend=backend)
    res = run_swingup(config)
    s = res.summary
    return {"mpc_step_ms": s.step_ms.to_json(),
            "realtime_factor": s.realtime_factor, "success": s.success,
            "t_upright": s.t_upright, "wall_s": s.wall_s, "first_solve_s": s.first_solve_s,
            "iterations_per_step": s.iterations_per_step.to_json()}


#: the joint-speed bound of issue 21's arm targets (rad/s), for the constrained iteration's cost
SPEED_LIMIT = 16.0


def constrained_iteration_times(robot: str, rounds: int = 7, iterations: int = 10) -> dict:
    """Per-iteration time (backward + line search, ms, medians) of the compiled solve with active state
    bounds |qd| <= SPEED_LIMIT and multipliers (one inner solve of the augmented-Lagrangian loop) and
    without bounds, from the same warm start, interleaved in rounds; their ratio."""
    model = load_model(robot, "rk4")
    t = model.task
    lim = np.array([np.inf, np.inf, SPEED_LIMIT, SPEED_LIMIT])
    opts = SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=iterations,
                         cost_rtol=1e-300, feedforward_tol=1e-300)
    free = DDPSolver(Problem(model, t.x0, 300, t.weights(), t.bounds()), opts)
    con = DDPSolver(Problem(model, t.x0, 300, t.weights(), t.bounds(), state_bounds=StateBounds(-lim, lim)), opts)
    Y = np.zeros((301, 4))
    Y[100:200, 2:] = 0.5  # some multipliers nonzero, as in a later outer iteration
    con.set_multipliers(Y, Y, 10.0)
    U0 = free.solve(max_iterations=60).U
    times: dict[str, list] = {"unconstrained": [], "constrained": []}
    for _ in range(rounds):
        for name, s in (("unconstrained", free), ("constrained", con)):
            r = s.solve(U0)
            times[name].append(float(np.median([h.backward_s + h.forward_s for h in r.history])) * 1e3)
    a, b = float(np.median(times["unconstrained"])), float(np.median(times["constrained"]))
    return {"unconstrained_ms": a, "constrained_ms": b, "ratio": b / a, "rounds": rounds}


def codegen_time() -> float:
    """Wall time of `python -m codegen --force` into an empty directory."""
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "codegen", "--out", d, "--force"], capture_output=True,
                              text=True, check=False)
        dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"codegen failed ({proc.returncode}):\n{proc.stderr}")
    return dt


def run_bench(out_dir, robots=("pendubot", "acrobot"), backends=(Backend.PYTHON, Backend.SWEEP, Backend.COMPILED),
              mpc_backends=(Backend.SWEEP, Backend.COMPILED), iterations: int = 60, with_codegen: bool = True,
              horizons=(300, UNGENERATED_HORIZON), horizon_backends=(Backend.SWEEP, Backend.COMPILED),
              slow_iterations: int = 10) -> dict:
    """The whole benchmark into out_dir/bench.json (and the table printed). The horizons' table:
    each backend at each of ``horizons`` (the sweep backend without generated horizon-wide
    functions with ``slow_iterations`` iterations only: it is 100x slower there)."""
    out = ensure_dir(out_dir)
    result = {"machine": machine(), "N": 300, "dt": 0.01, "solver": {}, "horizons": {}, "mpc": {}}
    for robot in robots:
        for b in backends:
            result["solver"][f"{robot}/{b.value}"] = iteration_times(robot, b, iterations)
        for N in horizons:
            for b in horizon_backends:
                generated = load_model(robot, "rk4").library.has(f"horizon_{N}")
                its = iterations if (generated or b is Backend.COMPILED) else min(iterations, slow_iterations)
                result["horizons"][f"{robot}/N{N}/{b.value}"] = horizon_times(robot, b, N, its)
        for b in mpc_backends:
            result["mpc"][f"{robot}/{b.value}"] = mpc_times(robot, b)
        result.setdefault("constrained", {})[robot] = constrained_iteration_times(robot)
    if with_codegen:
        result["codegen_from_scratch_s"] = codegen_time()
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result["peak_rss_children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    write_json(out / "bench.json", result)
    print(format_table(result))
    return result


def format_table(r: dict) -> str:
    m = r["machine"]
    lines = [f"machine: {m['cpu']} ({m['cpus']} cpus), Python {m['python']}, numpy {m['numpy']}, "
             f"casadi {m['casadi']}, proxsuite {m['proxsuite']}, cffi {m['cffi']}",
             f"N = {r['N']}, T = {r['dt']} s, box-QP, RK4 model", "",
             "| robot / backend | backward p50 [ms] | forward p50 [ms] | iteration p50 / p95 [ms] |",
             "|---|---|---|---|"]
    for key, v in r["solver"].items():
        lines.append(f"| {key} | {v['backward_ms']['p50']:.3f} | {v['forward_ms']['p50']:.3f} | "
                     f"{v['iteration_ms']['p50']:.3f} / {v['iteration_ms']['p95']:.3f} |")
    if r.get("constrained"):
        lines += ["", "| robot | iteration p50, no state bounds [ms] | with |qd| <= 16 rad/s active [ms] | ratio |",
                  "|---|---|---|---|"]
        for robot, v in r["constrained"].items():
            lines.append(f"| {robot} | {v['unconstrained_ms']:.3f} | {v['constrained_ms']:.3f} | {v['ratio']:.2f} |")
    if r.get("horizons"):
        lines += ["", "| robot / N / backend | generated horizon functions | iteration p50 [ms] | per knot p50 [us] | "
                      "per knot vs N = 300 |", "|---|---|---|---|---|"]
        for key, v in r["horizons"].items():
            robot = key.split("/")[0]
            base = r["horizons"].get(f"{robot}/N300/{v['backend']}")
            rel = f"{v['per_knot_us'] / base['per_knot_us']:.2f}" if base else "-"
            lines.append(f"| {key} | {'yes' if v['generated_horizon_functions'] else 'no'} | "
                         f"{v['iteration_ms']['p50']:.3f} | {v['per_knot_us']:.2f} | {rel} |")
    lines += ["", "| MPC 5 s swing-up | step mean / p50 / p95 / p99 / max [ms] | real-time factor | success |",
              "|---|---|---|---|"]
    for key, v in r["mpc"].items():
        s = v["mpc_step_ms"]
        lines.append(f"| {key} | {s['mean']:.2f} / {s['p50']:.2f} / {s['p95']:.2f} / {s['p99']:.2f} / "
                     f"{s['max']:.2f} | {v['realtime_factor']:.2f} | {v['success']} |")
    if "codegen_from_scratch_s" in r:
        lines.append(f"\ncodegen from scratch: {r['codegen_from_scratch_s']:.1f} s")
    lines.append(f"peak RSS: {r['peak_rss_mb']:.0f} MB (children {r['peak_rss_children_mb']:.0f} MB)")
    return "\n".join(lines)


def add_bench_parser(sub) -> None:
    bp = sub.add_parser("bench", help="benchmark the solver backends and the MPC loop; writes bench.json "
                                      "(bench realtime: per-call times at the control rate)")
    # not required here: `bench realtime --out DIR` gives it to the subcommand (checked in cmd_bench)
    bp.add_argument("--out", type=Path, default=None, help="output directory for bench.json (required)")
    bp.add_argument("--iterations", type=positive_int, default=60, help="DDP iterations timed per robot and backend (60)")
    bp.add_argument("--no-codegen", action="store_true", help="skip timing `make codegen` from scratch")
    bsub = bp.add_subparsers(dest="bench_command", metavar="{realtime}")
    from .bench_realtime import add_realtime_parser
    add_realtime_parser(bsub)


def cmd_bench(args) -> int:
    if getattr(args, "bench_command", None) == "realtime":
        from .bench_realtime import cmd_realtime
        return cmd_realtime(args)
    if args.out is None:
        raise ValueError("the following arguments are required: --out")
    if args.iterations < 1:
        raise ValueError(f"--iterations must be >= 1, got {args.iterations}")
    run_bench(args.out, iterations=args.iterations, with_codegen=not args.no_codegen)
    return 0
