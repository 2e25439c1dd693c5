"""Command line: python -m ddp_runtime {swingup, reproduce, robustness, bench} ... (see --help of each)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .argtypes import floats as _floats
from .argtypes import nonnegative_int as _nonnegative_int
from .argtypes import positive_float as _positive_float
from .argtypes import positive_int as _positive_int
from .functions import GeneratedLibraryError
from .io import OutputDirError
from .types import InputMode, Integrator

ROBOTS = ("pendubot", "acrobot")
METHODS = tuple(m.value for m in InputMode)


def _add_run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="TOML file merged over ddp_runtime/defaults.toml")
    p.add_argument("--setting", choices=("realistic", "paper"), default="realistic",
                   help="realistic: RK4 model vs true-physics plant (default); paper: Euler model, plant = that model")
    p.add_argument("--model", choices=tuple(i.value for i in Integrator), default=None,
                   help="override the controller's discretization (e.g. euler against the true physics)")
    p.add_argument("--horizon", type=_positive_int, help="horizon N in knots (default 300)")
    p.add_argument("--dt", type=_positive_float, help="control period and model step T in s (default 0.01)")
    p.add_argument("--duration", type=_positive_float, help="closed-loop duration in s (default 5)")
    p.add_argument("--first-iters", type=_positive_int, help="DDP iteration cap of the first solve (default 200)")
    p.add_argument("--step-iters", type=_positive_int, help="DDP iteration cap per control step (default 5)")
    p.add_argument("--ilqr", action="store_true", help="drop the second-order dynamics terms (iLQR)")
    p.add_argument("--terminal-slide", action="store_true",
                   help="time-varying stage weights: P_N/30 on knots past the first horizon's end")
    p.add_argument("--backend", choices=("compiled", "python"), default=None,
                   help="backward sweep: compiled C++ (default) or the Python reference (same results, ~100x slower)")
    p.add_argument("--substeps", type=_positive_int, help="RK4 substeps per period of the true-physics plant (10)")
    p.add_argument("--time-budget", type=_positive_float, metavar="S",
                   help="time budget of each control step's solve in s (not of the first plan): a solve past "
                        "it returns its best plan so far (default: none, the iteration caps only)")
    p.add_argument("--compensate-delay", type=_nonnegative_int, metavar="K",
                   help="actuation delay of the robot in control periods that the controller compensates "
                        "(plans from the state predicted K periods ahead; default 0)")
    p.add_argument("--no-estimation", action="store_true",
                   help="realistic setting: plan from the raw measurement with the nominal model (no parameter "
                        "identification, no Kalman filter)")
    p.add_argument("--no-hold", action="store_true",
                   help="realistic setting: no hold mode (the stage weight near upright stays P)")
    p.add_argument("--no-figures", action="store_true", help="skip figure, frames strip and GIF")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime",
                                 description="Input-constrained receding-horizon DDP swing-up of a pendubot / acrobot.")
    sub = ap.add_subparsers(dest="command", required=True)
    sw = sub.add_parser("swingup", help="one closed-loop swing-up; writes summary, trajectory and figures",
                        epilog="Negative numbers as option values are written --flag=-1 (argparse convention).")
    sw.add_argument("--robot", choices=ROBOTS, default="pendubot", help="pendubot (u on joint 1) or acrobot (joint 2)")
    sw.add_argument("--method", choices=METHODS, default="boxqp",
                    help="input-constraint handling: none, clamp (3.1), squash (3.2), boxqp (3.3-3.4)")
    sw.add_argument("--out", type=Path, required=True, help="output directory")
    sw.add_argument("--umax", type=_positive_float, help="torque limit |u| <= umax in N m (default 5 / 3.5)")
    sw.add_argument("--P", type=_floats, help="diagonal of the stage weight P (4 numbers)")
    sw.add_argument("--R", type=_floats, help="input weight R (1 number)")
    sw.add_argument("--PN", type=_floats, help="diagonal of the terminal weight P_N (4 numbers)")
    _add_run_flags(sw)
    rp = sub.add_parser("reproduce", help="the eight experiments of section 4.4 in both settings")
    rp.epilog = "Negative numbers as option values are written --flag=-1 (argparse convention)."
    rp.add_argument("--out", type=Path, required=True, help="output directory")
    rp.add_argument("--robots", nargs="+", choices=ROBOTS, default=list(ROBOTS), help="robots to run")
    rp.add_argument("--settings", nargs="+", choices=("realistic", "paper"), default=["realistic", "paper"])
    _add_run_flags(rp)
    from .robustness import add_robustness_parser
    add_robustness_parser(sub)
    from .bench import add_bench_parser
    add_bench_parser(sub)
    from .realaigym.cli import add_realaigym_parser
    add_realaigym_parser(sub)
    return ap


def _overrides(args) -> dict:
    return dict(setting=args.setting, controller_integrator=args.model, horizon=args.horizon, dt=args.dt,
                duration=args.duration, first_iterations=args.first_iters, step_iterations=args.step_iters,
                second_order=False if args.ilqr else None, terminal_slide=True if args.terminal_slide else None,
                substeps=args.substeps, backend=args.backend,
                estimation_enabled=False if args.no_estimation else None, hold=False if args.no_hold else None,
                time_budget_s=args.time_budget, delay_compensation_steps=args.compensate_delay)


def cmd_swingup(args) -> int:
    from .experiments import load_config, make_config, run_swingup, save_run
    cfg = load_config(args.config)
    table = cfg[args.robot]
    for key, flag in (("P", args.P), ("R", args.R), ("P_N", args.PN)):
        if flag is not None:
            table[key] = flag
    if args.umax is not None:
        table["u_max"] = args.umax
    config = make_config(args.robot, args.method, cfg, **_overrides(args))
    from .io import ensure_dir
    ensure_dir(args.out)  # fail before the run, not after
    result = run_swingup(config, progress=not args.no_progress)
    save_run(result, args.out, figures=not args.no_figures and result.error is None)
    if result.error is not None:
        print(f"python -m ddp_runtime swingup: error: {result.error}; trajectory so far saved in {args.out}",
              file=sys.stderr)
        return 1
    s = result.summary
    from .reproduce import _fmt
    print(f"{s['robot']} {s['method']} ({s['setting']}): success={s['success']} t_upright={s['t_upright']} "
          f"max|u|={s['max_abs_u']:.3f} violations={s['bound_violations']} step p50={_fmt(s['step_ms']['p50'])} ms "
          f"p99={_fmt(s['step_ms']['p99'])} ms wall={s['wall_s']:.1f} s -> {args.out}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce
    reproduce(args.out, robots=args.robots, settings=args.settings, config_path=args.config,
              overrides=_overrides(args), figures=not args.no_figures, progress=not args.no_progress)
    return 0


def main(argv=None) -> int:
    from .experiments import ConfigError
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "swingup":
            return cmd_swingup(args)
        if args.command == "reproduce":
            return cmd_reproduce(args)
        if args.command == "robustness":
            from .robustness import cmd_robustness
            return cmd_robustness(args)
        if args.command == "bench":
            from .bench import cmd_bench
            return cmd_bench(args)
        if args.command == "realaigym":
            from .realaigym.cli import cmd_realaigym
            return cmd_realaigym(args)
    except (ConfigError, ValueError, OutputDirError, GeneratedLibraryError) as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command}")
    return 2
