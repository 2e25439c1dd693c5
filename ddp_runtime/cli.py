"""Command line: python -m ddp_runtime {swingup, reproduce, robustness, bench} ... (see --help of each)."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .argtypes import floats as _floats
from .functions import GeneratedLibraryError
from .io import OutputDirError
from .runflags import METHODS, ROBOTS, add_run_flags, overrides, resolve_model

def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime",
                                 description="Input-constrained receding-horizon DDP swing-up of a pendubot / acrobot.")
    sub = ap.add_subparsers(dest="command", required=True)
    sw = sub.add_parser("swingup", help="one closed-loop swing-up; writes summary, trajectory and figures",
                        epilog="Negative numbers as option values are written --flag=-1 (argparse convention).")
    sw.add_argument("--robot", choices=ROBOTS, default=None,
                    help="the arm's actuation: pendubot (u on joint 1) or acrobot (joint 2); the same as --model "
                         "pendubot / acrobot (default pendubot)")
    sw.add_argument("--model", metavar="NAME_OR_FILE", default=None,
                    help="the system: a generated model's name (pendubot, acrobot, cartpole, cart_double_pendulum, "
                         "or your own) or the Python file defining it (built with python -m codegen --model FILE)")
    sw.add_argument("--method", choices=METHODS, default="boxqp",
                    help="input-constraint handling: none, clamp (3.1), squash (3.2), boxqp (3.3-3.4)")
    sw.add_argument("--out", type=Path, required=True, help="output directory")
    sw.add_argument("--umax", type=_floats, metavar="V[,V...]",
                    help="upper control limit(s) in the control's unit (N m / N): one number or one per control, "
                         "comma-separated; without --umin the box is symmetric, |u| <= umax (default: the model's task)")
    sw.add_argument("--umin", type=_floats, metavar="V[,V...]",
                    help="lower control limit(s), one number or one per control (a box need not contain zero, "
                         "e.g. --umin 0 for a thrust; default: the model's task, else -umax). Negative: --umin=-2")
    sw.add_argument("--P", type=_floats, help="diagonal of the stage weight P (nx numbers)")
    sw.add_argument("--R", type=_floats, help="input weight R (nu numbers)")
    sw.add_argument("--PN", type=_floats, help="diagonal of the terminal weight P_N (nx numbers)")
    add_run_flags(sw, system_flag=False)
    rp = sub.add_parser("reproduce", help="the eight experiments of section 4.4 in both settings")
    rp.epilog = "Negative numbers as option values are written --flag=-1 (argparse convention)."
    rp.add_argument("--out", type=Path, required=True, help="output directory")
    rp.add_argument("--robots", nargs="+", choices=ROBOTS, default=list(ROBOTS), help="robots to run")
    rp.add_argument("--settings", nargs="+", choices=("realistic", "paper"), default=["realistic", "paper"])
    add_run_flags(rp)
    from .robustness_cli import add_robustness_parser
    add_robustness_parser(sub)
    from .bench import add_bench_parser
    add_bench_parser(sub)
    from .realaigym.cli import add_realaigym_parser
    add_realaigym_parser(sub)
    cr = sub.add_parser("config-reference", help="print (or --write / --check) ddp_runtime/defaults.toml and "
                                                 "docs/configuration.md, generated from the options schema")
    cr.add_argument("--write", action="store_true", help="write both files (in the source tree)")
    cr.add_argument("--check", action="store_true", help="exit 1 if either file differs from the schema's text")
    return ap


def cmd_config_reference(args) -> int:
    from .options_schema import configuration_md, defaults_toml, write_reference
    if args.write or args.check:
        stale = write_reference(check=args.check)
        for path in stale:
            print(f"{'differs' if args.check else 'wrote'}: {path}")
        return 1 if (args.check and stale) else 0
    print(defaults_toml())
    print(configuration_md())
    return 0


def cmd_swingup(args) -> int:
    from .experiments import check_table, load_config, make_config, run_swingup, save_run
    name = resolve_model(args.model, args.robot)
    cfg = load_config(args.config)
    table = cfg.setdefault(name, {})
    for key, flag, value in (("P", "--P", args.P), ("R", "--R", args.R), ("P_N", "--PN", args.PN)):
        if value is not None:  # checked as the config file's key is (options_schema, the one validator)
            table.update(check_table({key: list(value)}, name, f"{flag}: "))
    if args.umax is not None:
        if args.umin is None and not all(v > 0 and math.isfinite(v) for v in args.umax):
            raise ValueError(f"--umax: expected a positive finite number (or one per control) without --umin, "
                             f"got {','.join(f'{v:g}' for v in args.umax)}")
        table["u_max"] = args.umax[0] if len(args.umax) == 1 else args.umax
        if args.umin is None:
            table.pop("u_min", None)  # --umax alone: the symmetric box |u| <= umax
    if args.umin is not None:
        table["u_min"] = args.umin[0] if len(args.umin) == 1 else args.umin
    config = make_config(name, args.method, cfg, **overrides(args))
    from .io import ensure_dir
    ensure_dir(args.out)  # fail before the run, not after
    result = run_swingup(config, progress=not args.no_progress)
    save_run(result, args.out, figures=not args.no_figures and result.error is None)
    if result.error is not None:
        print(f"python -m ddp_runtime swingup: error: {result.error}; trajectory so far saved in {args.out}",
              file=sys.stderr)
        return 1
    s = result.summary
    from .latency import format_calls
    from .reproduce import _fmt
    t_up = "-" if s.t_upright is None else f"{s.t_upright:.2f} s"
    print(f"{s.model} {s.method.value} ({s.setting.value}, {s.backend.value}): success={s.success} t_upright={t_up} "
          f"max|u|={s.max_abs_u:.3f} violations={s.bound_violations} step p50={_fmt(s.step_ms.p50)} ms "
          f"p99={_fmt(s.step_ms.p99)} ms wall={s.wall_s:.1f} s latency={s.latency} "
          f"planner={s.planner.value} [{format_calls(s.calls)}]"
          + (f" energy pump: {s.pumped_replans} replans" if s.pumped_replans else "")
          + ("" if s.max_state_violation is None else
             f" state bounds: max violation {s.max_state_violation:.2e} (plans {s.max_plan_violation:.2e}, "
             f"{s.infeasible_solves} solves above tol)") + f" -> {args.out}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce
    reproduce(args.out, robots=args.robots, settings=args.settings, config_path=args.config,
              overrides=overrides(args), figures=not args.no_figures, progress=not args.no_progress)
    return 0


def main(argv=None) -> int:
    from .campaign import CampaignError
    from .experiments import ConfigError
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "swingup":
            return cmd_swingup(args)
        if args.command == "reproduce":
            return cmd_reproduce(args)
        if args.command == "robustness":
            from .robustness_cli import cmd_robustness
            return cmd_robustness(args)
        if args.command == "bench":
            from .bench import cmd_bench
            return cmd_bench(args)
        if args.command == "config-reference":
            return cmd_config_reference(args)
        if args.command == "realaigym":
            from .realaigym.cli import cmd_realaigym
            return cmd_realaigym(args)
    except (ConfigError, ValueError, OutputDirError, GeneratedLibraryError, CampaignError) as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command}")
    return 2
