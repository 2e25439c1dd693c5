"""The command-line flags the run commands share (swingup, reproduce, robustness), in one place
so that no command module imports another (ddp_runtime.cli imports the commands)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from .options_schema import ConfigError, add_flag, add_old_flags, arg_type, flag_help, flag_values, option
from .types import InputMode

ROBOTS = ("pendubot", "acrobot")
METHODS = tuple(m.value for m in InputMode)


#: the options every run command has a flag of (ddp_runtime.options_schema), in --help's order
RUN_FLAGS = ("setting", "integrator", "horizon", "dt", "control_dt", "replan_every", "plan_interpolation",
             "duration", "first_iterations", "step_iterations", "second_order", "ilqr_replans", "warm_start_choice",
             "friction_step", "terminal_slide",
             "backend", "substeps", "time_budget", "latency", "planner", "ff_interp", "between", "cold_gap", "restart_multistart", "restart_candidates",
             "restart_candidates_beside", "ilqr_candidates", "restart_candidate_rank", "plan_library",
             "vel_filter_tau", "observer_gain", "observer_q_gain", "delay_max_steps", "wrap_on_start", "rewrap",
             "seed_model", "cold_multistart", "keep_failed_cold_plan", "warm_start_rescue", "rescue_iterations",
             "rescue_scales", "compensate_delay", "estimation.enabled", "hold", "restart_seeds", "energy_pump",
             "plant")


def run_flag_options() -> tuple:
    """The Options of RUN_FLAGS."""
    return tuple(option(n) for n in RUN_FLAGS)


def add_run_flags(p: argparse.ArgumentParser, system_flag: bool = True) -> None:
    """The flags every run command shares: the options of RUN_FLAGS (type, help with unit and
    default from ddp_runtime.options_schema; the old flags refused with the new one) and the flags
    of the robot files, MuJoCo and the state bounds. ``system_flag``: also a --model flag whose only
    use is to tell the old --model {euler,rk4} (now --integrator) apart (commands without a --model
    of their own)."""
    p.add_argument("--config", type=Path, help="TOML file merged over ddp_runtime/defaults.toml "
                                               "(every key: docs/configuration.md)")
    if system_flag:
        p.add_argument("--model", default=None, help=argparse.SUPPRESS)
    for o in run_flag_options():
        add_flag(p, o, default="realistic" if o.key == "setting" else None)
    add_old_flags(p, run_flag_options())
    rf, prf = option("robot_file"), option("plant_robot_file")
    p.add_argument("--robot-file", metavar="FILE_OR_PRESET",
                   help=flag_help(rf) + " (precedence: defaults < robot file < --config < flags)")
    p.add_argument("--plant-robot-file", metavar="FILE_OR_PRESET", help=flag_help(prf))
    p.add_argument("--mjcf", type=Path, metavar="FILE", help=flag_help(option("mjcf")))
    p.add_argument("--mjcf-joints", nargs=2, metavar=("SHOULDER", "ELBOW"), default=None,
                   help=flag_help(option("mjcf_joints")))
    p.add_argument("--mjcf-actuators", nargs=2, metavar=("SHOULDER", "ELBOW"), default=None,
                   help=flag_help(option("mjcf_actuators")))
    p.add_argument("--x-min", action="append", type=state_value, metavar="STATE=V", default=None,
                   help="a lower bound on a state, by its name, in its unit (repeatable; e.g. --x-min p=-0.2, "
                        "--x-min z=0): held by the DDP (augmented Lagrangian, docs/constraints.md; config "
                        "[constraints] x_min)")
    p.add_argument("--x-max", action="append", type=state_value, metavar="STATE=V", default=None,
                   help="an upper bound on a state, by its name, in its unit (repeatable; e.g. --x-max p=0.2; "
                        "config [constraints] x_max)")
    qd, tol = option("constraints.qd_max"), option("constraints.tol")
    p.add_argument("--qd-max", dest="qd_max", type=arg_type(qd), metavar="V", help=flag_help(qd))
    p.add_argument("--constraint-tol", dest="constraint_tol", type=arg_type(tol), metavar="V", help=flag_help(tol))
    mg = option("constraints.margin")
    p.add_argument("--constraint-margin", dest="constraint_margin", type=arg_type(mg), metavar="V",
                   help=flag_help(mg))
    p.add_argument("--unconstrained-start", action="store_true", default=None,
                   help=flag_help(option("constraints.unconstrained_start")))
    p.add_argument("--constraint", action="append", dest="constraints_on", metavar="NAME", default=None,
                   help=flag_help(option("constraints.model")))
    p.add_argument("--identify", metavar="NAMES", default=None,
                   help="filter the state and identify these parameters of the model online (comma-separated; "
                        "'' : the state filter only; any model, docs/estimation.md; config [model_estimation])")
    p.add_argument("--meas-std", metavar="STD", default=None,
                   help="with --identify: measurement noise std, one number or one per state (the states' units; "
                        "default 1e-3; config [model_estimation] meas_std)")
    p.add_argument("--no-figures", action="store_true", help="skip figure, frames strip and GIF")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


OLD_MODEL_VALUES = ("euler", "rk4")
OLD_MODEL_MESSAGE = ("--model {0} is the old flag for the controller's discretization: use --integrator {0} "
                     "(--model now names the system, e.g. pendubot or cartpole)")


def resolve_model(model: str | None, robot: str | None, generated_dir=None) -> str:
    """The model name from --model (a name or a model file) and --robot (the arm's actuation);
    ValueError when they disagree or --model is the old integrator flag."""
    if model in OLD_MODEL_VALUES:
        raise ValueError(OLD_MODEL_MESSAGE.format(model))
    if model is not None and (model.endswith(".py") or Path(model).is_file()):
        from .functions import model_name_for_file
        model = model_name_for_file(model, generated_dir)
    if model is not None and robot is not None and model != robot:
        raise ValueError(f"--robot {robot} and --model {model} disagree (--robot names the arm's actuation, "
                         "the same as --model pendubot / acrobot)")
    return model or robot or "pendubot"


def state_value(text: str) -> tuple[str, float]:
    """STATE=V (a state's name and a number, inf allowed)."""
    name, sep, value = text.partition("=")
    try:
        v = float(value)
    except ValueError:
        v = None
    if not sep or not name.strip() or v is None or math.isnan(v):
        raise argparse.ArgumentTypeError(f"expected STATE=NUMBER (a state's name, e.g. p=0.2), got {text!r}")
    return name.strip(), v


def constraint_overrides(args) -> dict | None:
    """The [constraints] table the flags give ({} keys only for flags given), None if none."""
    out = {}
    for key, flag in (("x_min", getattr(args, "x_min", None)), ("x_max", getattr(args, "x_max", None))):
        if flag:
            out[key] = dict(flag)
    if getattr(args, "qd_max", None) is not None:
        out["qd_max"] = args.qd_max
    if getattr(args, "constraint_tol", None) is not None:
        out["tol"] = args.constraint_tol
    if getattr(args, "constraint_margin", None) is not None:
        out["margin"] = args.constraint_margin
    if getattr(args, "unconstrained_start", None):
        out["unconstrained_start"] = True
    if getattr(args, "constraints_on", None):
        out["model"] = list(args.constraints_on)
    return out or None


def model_estimation_overrides(args) -> dict | None:
    """The [model_estimation] table --identify / --meas-std give (enabled by --identify), None if none."""
    if getattr(args, "identify", None) is None:
        if getattr(args, "meas_std", None) is not None:
            raise ConfigError("--meas-std needs --identify (the filter it tunes)")
        return None
    out = {"enabled": True, "identify": [n.strip() for n in args.identify.split(",") if n.strip()] or None}
    if getattr(args, "meas_std", None) is not None:
        try:
            vals = [float(v) for v in args.meas_std.split(",")]
        except ValueError:
            raise ConfigError(f"--meas-std takes numbers (comma-separated), got {args.meas_std!r}") from None
        out["meas_std"] = vals if len(vals) > 1 else vals[0]
    return out


def overrides(args) -> dict:
    """SwingupConfig overrides (make_config keywords) from the shared run flags (None: not given)."""
    model = getattr(args, "model", None)
    if model is not None and getattr(args, "command", "") != "swingup":
        if model in OLD_MODEL_VALUES:
            raise ValueError(OLD_MODEL_MESSAGE.format(model))
        raise ValueError(f"--model is not a flag of {args.command} (it runs the arm: --robot / --robots)")
    out = {o.field: None for o in run_flag_options()}
    out.update(flag_values(args, run_flag_options()))
    out.update(robot_file=args.robot_file, plant_robot_file=args.plant_robot_file,
               mjcf=None if args.mjcf is None else str(args.mjcf),
               mjcf_joints=None if args.mjcf_joints is None else tuple(args.mjcf_joints),
               mjcf_actuators=None if args.mjcf_actuators is None else tuple(args.mjcf_actuators),
               constraints=constraint_overrides(args), model_estimation_flags=model_estimation_overrides(args))
    return out
