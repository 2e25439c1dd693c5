"""Time one backward sweep, Python reference vs compiled, on the swing-up problem (N = 300).

    python -m ddp_runtime.bench_sweep [--repeats 200] [--integrator rk4] [--robots pendubot acrobot]
    measure("pendubot", "boxqp", True, repeats=200) -> dict

The nominal is the swing-up (hanging at rest, defaults.toml weights and torque limit) after a few
DDP iterations in the same input mode (``nominal_iterations``), so that in box-QP mode many knots
are clamped, as in the solver's later iterations. mu is the smallest of a ladder at which both
sweeps succeed. Both backends are timed in the same run, interleaved in rounds, on the same
inputs; the Python sweep gets fewer repeats (it is 100-1000 times slower).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from .argtypes import positive_int
from .backward import BackwardFailure, BackwardSweep
from .compiled import CompiledBackwardSweep
from .ddp import DDPSolver
from .model import load_model
from .problem import Problem
from .types import Backend, Bounds, CostWeights, InputMode, SolverOptions

LIMITS = {"pendubot": 5.0, "acrobot": 3.5, "arm_full": 3.0}
MU_LADDER = (0.0, 1e-6, 1e-4, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6, 1e8)


def swingup_problem(robot: str, integrator: str = "rk4", N: int = 300) -> Problem:
    model = load_model(robot, integrator)
    nu = model.nu
    w = CostWeights(np.diag([0.01, 0.01, 0.0, 0.0]), 1e-3 * np.eye(nu), np.diag([100.0, 100.0, 10.0, 10.0]))
    return Problem(model, model.task.x0, N, w, Bounds.symmetric(LIMITS[robot], nu))


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    scale = max(float(np.abs(b).max()), 1e-300)
    return float(np.abs(a - b).max()) / scale


def _stats(ts: list[float]) -> tuple[float, float]:
    a = np.array(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 95))


def measure(robot: str, mode: str | InputMode, second_order: bool, repeats: int = 200, *,
            integrator: str = "rk4", N: int = 300, nominal_iterations: int = 5,
            python_repeats: int | None = None, qp_route: str = "exact") -> dict:
    """Median / p95 (ms) of one backward call for both backends, and their agreement."""
    mode = InputMode(mode)
    prob = swingup_problem(robot, integrator, N)
    opts = SolverOptions(input_mode=mode, second_order=second_order, max_iterations=nominal_iterations,
                         backend=Backend.COMPILED)
    solver = DDPSolver(prob, opts)
    res = solver.solve()
    X, ctrl = res.X, res.controls
    D = solver.derivatives(X, ctrl)
    lf_x, lf_xx = solver.terminal(X[N])
    py = BackwardSweep(prob, mode, second_order, opts.qp_eps_abs)
    cc = CompiledBackwardSweep(prob, mode, second_order, opts.qp_eps_abs, qp_route=qp_route)
    for mu in MU_LADDER:
        try:
            ref = py(D, lf_x, lf_xx, X, ctrl, mu)
        except BackwardFailure:
            continue
        out = cc(D, lf_x, lf_xx, X, ctrl, mu)
        break
    else:
        raise RuntimeError(f"{robot} {mode.value}: no mu in {MU_LADDER} gives a successful sweep")
    agreement = max(_rel(out.gains.k, ref.gains.k), _rel(out.gains.K, ref.gains.K), _rel(out.Q_u, ref.Q_u),
                    _rel(out.Q_uu_reg, ref.Q_uu_reg), _rel(out.Q_ux, ref.Q_ux),
                    abs(out.d1 - ref.d1) / max(abs(ref.d1), 1e-300), abs(out.d2 - ref.d2) / max(abs(ref.d2), 1e-300))
    py_rep = python_repeats if python_repeats is not None else max(5, repeats // 20)
    t_py, t_c = [], []
    rounds = max(1, min(py_rep, 5))
    per_py = [py_rep // rounds + (r < py_rep % rounds) for r in range(rounds)]
    per_c = [repeats // rounds + (r < repeats % rounds) for r in range(rounds)]
    clock = time.perf_counter
    for r in range(rounds):
        for _ in range(per_c[r]):
            t0 = clock()
            cc(D, lf_x, lf_xx, X, ctrl, mu)
            t_c.append(clock() - t0)
        for _ in range(per_py[r]):
            t0 = clock()
            py(D, lf_x, lf_xx, X, ctrl, mu)
            t_py.append(clock() - t0)
    pm, pp = _stats(t_py)
    cm, cp = _stats(t_c)
    return {
        "robot": robot, "integrator": integrator, "mode": mode.value, "second_order": bool(second_order),
        "N": N, "mu": mu, "n_clamped": ref.n_clamped, "qp_solves": ref.qp_solves,
        "proxsuite_solves": cc.last_proxsuite_solves, "qp_route": qp_route,
        "python_median_ms": pm, "python_p95_ms": pp, "python_repeats": len(t_py),
        "compiled_median_ms": cm, "compiled_p95_ms": cp, "compiled_repeats": len(t_c),
        "speedup": pm / cm, "max_rel_diff": agreement,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime.bench_sweep", description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["pendubot", "acrobot"], choices=sorted(LIMITS))
    ap.add_argument("--modes", nargs="+", default=[m.value for m in InputMode], choices=[m.value for m in InputMode])
    ap.add_argument("--integrator", default="rk4", choices=["rk4", "euler"])
    ap.add_argument("--repeats", type=positive_int, default=200, help="compiled calls per case (Python: repeats/20, >= 5)")
    ap.add_argument("--qp-route", default="exact", choices=["exact", "proxsuite"])
    args = ap.parse_args(argv)
    print(f"backward sweep, N = 300, {args.integrator}; median / p95 in ms; qp route {args.qp_route}")
    print(f"{'robot':9s}{'mode':7s}{'method':7s}{'mu':>8s}{'clamped':>8s}{'prox':>6s}"
          f"{'python med':>12s}{'p95':>8s}{'compiled med':>14s}{'p95':>8s}{'speedup':>9s}{'max rel diff':>14s}")
    for robot in args.robots:
        for mode in args.modes:
            for so in (True, False):
                r = measure(robot, mode, so, args.repeats, integrator=args.integrator, qp_route=args.qp_route)
                print(f"{robot:9s}{mode:7s}{'DDP' if so else 'iLQR':7s}{r['mu']:8.0e}{r['n_clamped']:8d}"
                      f"{r['proxsuite_solves']:6d}{r['python_median_ms']:12.2f}{r['python_p95_ms']:8.2f}"
                      f"{r['compiled_median_ms']:14.3f}{r['compiled_p95_ms']:8.3f}{r['speedup']:9.0f}"
                      f"{r['max_rel_diff']:14.1e}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
