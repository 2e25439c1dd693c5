"""``python -m ddp_runtime robustness ...``: the command line of the robustness campaigns
(registered in ddp_runtime.cli; also ``python -m ddp_runtime.robustness_cli robustness ...``)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .io import ensure_dir
from .robustness import TARGET_FAULTS, FaultConfig, campaign, sweep


def add_robustness_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``robustness`` subcommand to an argparse subparsers object; returns its parser."""
    from .argtypes import fraction as _fraction
    from .argtypes import number as _number
    from .argtypes import nonnegative_float as _nonnegative_float
    from .argtypes import nonnegative_int as _nonnegative_int
    from .argtypes import positive_float as _positive_float
    from .argtypes import positive_int as _positive_int
    from .argtypes import window as _window
    from .runflags import METHODS, ROBOTS, add_run_flags
    t = TARGET_FAULTS
    p = subparsers.add_parser(
        "robustness", help="seeded campaign of swing-ups under model mismatch, noise, impulse and delay",
        description="K seeded closed-loop swing-ups under injected faults; writes robustness.json and "
                    "robustness.png (with --sweep: sweep.json and robustness_curves.png). The defaults are the "
                    "target campaign: parameters scaled by factors in [0.9, 1.1], measurement noise 1e-3 rad / "
                    "1e-2 rad/s, one 0.5 N m impulse of 0.05 s at a random time, no torque noise, no delay.")
    p.add_argument("--robot", choices=ROBOTS + ("both",), default="pendubot",
                   help="pendubot, acrobot, or both (one campaign per robot in OUT/ROBOT; default pendubot)")
    p.add_argument("--method", choices=METHODS, default="boxqp", help="input-constraint handling (default boxqp)")
    p.add_argument("--runs", type=_positive_int, default=50, help="number of seeded runs K (per level with --sweep; "
                   "default 50)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="campaign seed S >= 0; run i uses SeedSequence(S).generate_state(K)[i] (default 0)")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes (default: min(K, number of CPUs))")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="run on a Dask distributed cluster (pip install .[dask]) instead of local worker processes; "
                        "the results are the same")
    p.add_argument("--mismatch", type=_fraction, default=t.mismatch,
                   help="plant parameter factors uniform in [1-F, 1+F], 0 <= F < 1 (default 0.1)")
    p.add_argument("--damping", type=_nonnegative_float, default=t.damping,
                   help="extra plant damping per joint uniform in [0, B] N m s/rad (default 0)")
    p.add_argument("--q-noise", type=_nonnegative_float, default=t.q_noise,
                   help="std of the measurement noise on the joint angles in rad (default 1e-3)")
    p.add_argument("--qd-noise", type=_nonnegative_float, default=t.qd_noise,
                   help="std of the measurement noise on the joint speeds in rad/s (default 1e-2)")
    p.add_argument("--torque-noise", type=_nonnegative_float, default=t.torque_noise,
                   help="std of the white torque noise on the actuated joint in N m per control period (default 0)")
    p.add_argument("--impulse", type=_nonnegative_float, default=t.impulse,
                   help="magnitude of one torque impulse on the actuated joint in N m, random sign; 0: none "
                        "(default 0.5)")
    p.add_argument("--impulse-duration", type=_positive_float, default=t.impulse_duration,
                   help="duration of the impulse in s (default 0.05)")
    p.add_argument("--impulse-window", type=_window, default=t.impulse_window, metavar="T_LO,T_HI",
                   help="the impulse starts at a time uniform in [T_LO, T_HI] s (default 0.5,4)")
    p.add_argument("--delay-steps", type=_nonnegative_int, default=t.delay_steps,
                   help="actuation delay in control periods (default 0)")
    p.add_argument("--friction", type=_nonnegative_float, default=t.friction, metavar="LEVEL",
                   help="Coulomb friction in the plant on both joints, the friction torque's limit at speed in N m "
                        "(cf = LEVEL 2/pi in cf atan(100 qd)); the controller is not told (default 0)")
    p.add_argument("--bias", type=_number, default=t.bias,
                   help="constant torque on the actuated joint of the plant in N m, any sign (default 0)")
    p.add_argument("--sweep", action="store_true",
                   help="instead of one campaign: success rate vs mismatch (0, 2.5, 5, 10 %%) and vs noise "
                        "(q 0, 1e-4, 3e-4, 1e-3 rad, qd = 10 x q), K runs per level; the other faults are the "
                        "flags' (the swept ones are replaced)")
    add_run_flags(p)
    return p


def _faults_from(args) -> FaultConfig:
    return FaultConfig(mismatch=args.mismatch, damping=args.damping, q_noise=args.q_noise, qd_noise=args.qd_noise,
                       torque_noise=args.torque_noise, impulse=args.impulse,
                       impulse_duration=args.impulse_duration, impulse_window=tuple(args.impulse_window),
                       delay_steps=args.delay_steps, friction=args.friction, bias=args.bias)


def cmd_robustness(args) -> int:
    """Run the ``robustness`` subcommand; raises ConfigError / ValueError / OutputDirError /
    GeneratedLibraryError for cli.main to report in one line."""
    from .experiments import load_config
    from .latency import format_calls
    from .runflags import overrides as run_overrides
    faults = _faults_from(args)
    cfg = load_config(args.config)
    overrides = {k: v for k, v in run_overrides(args).items() if k != "setting"}
    robots = ["pendubot", "acrobot"] if args.robot == "both" else [args.robot]
    figures, progress = not args.no_figures, not args.no_progress
    ensure_dir(args.out)
    if args.sweep:
        rep = sweep(robots, args.method, args.runs, args.seed, base=faults, workers=args.workers,
                    setting=args.setting, overrides=overrides, progress=progress, out=args.out, cfg=cfg,
                    figures=figures, scheduler=args.scheduler)
        for axis, data in rep["axes"].items():
            for robot, rows in data["robots"].items():
                cells = ", ".join(f"{r['level']:g}: {r['successes']}/{r['runs']}" for r in rows)
                print(f"{robot} {rep['method']} {axis}: {cells}")
        print(f"-> {Path(args.out) / 'sweep.json'}")
        return 0
    for robot in robots:
        out = Path(args.out) / robot if len(robots) > 1 else Path(args.out)
        rep = campaign(robot, args.method, args.runs, faults, seed=args.seed, workers=args.workers,
                       setting=args.setting, overrides=overrides, progress=progress, out=out, cfg=cfg,
                       figures=figures, scheduler=args.scheduler)
        lo, hi = rep.success_rate_ci95
        t = rep.t_upright.p50
        print(f"{rep.robot} {rep.method.value} ({rep.setting.value}): {rep.successes}/{rep.runs} successes = "
              f"{rep.success_rate:.2f} [95% CI {lo:.2f}, {hi:.2f}] violations={rep.bound_violations} "
              f"nonfinite={rep.nonfinite_controls} fallbacks={rep.fallbacks} errors={rep.errors} "
              f"t_upright p50={'-' if t is None else f'{t:.2f} s'}{_height_rule_text(rep)} "
              f"latency={rep.config['latency']} [{format_calls(rep.timing['calls'], merged=True)}] "
              f"-> {out / 'robustness.json'}")
    return 0


def _height_rule_text(rep) -> str:
    h = rep.height_rule
    if h is None:
        return ""
    return f"; benchmark rule (tip above {h.line_m:.2f} m): {h.successes}/{h.runs}"


def main(argv=None) -> int:
    """``python -m ddp_runtime.robustness robustness ...``: the subcommand on its own, with the
    error handling of ddp_runtime.cli.main."""
    from .experiments import ConfigError
    from .functions import GeneratedLibraryError
    from .io import OutputDirError
    parser = argparse.ArgumentParser(prog="python -m ddp_runtime", description="Robustness campaigns.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_robustness_parser(sub)
    args = parser.parse_args(argv)
    try:
        return cmd_robustness(args)
    except (ConfigError, ValueError, OutputDirError, GeneratedLibraryError) as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    from ddp_runtime.robustness_cli import main as _main  # the importable module, so workers unpickle by name
    sys.exit(_main())
