"""The command-line flags the run commands share (swingup, reproduce, robustness), in one place
so that no command module imports another (ddp_runtime.cli imports the commands)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from .argtypes import latency, nonnegative_float, nonnegative_int, number, positive_float, positive_int
from .types import InputMode, Integrator

ROBOTS = ("pendubot", "acrobot")
METHODS = tuple(m.value for m in InputMode)


def add_run_flags(p: argparse.ArgumentParser, system_flag: bool = True) -> None:
    """The flags every run command shares. ``system_flag``: also a --model flag whose only use is
    to tell the old --model {euler,rk4} (now --integrator) apart (commands without a --model of their own)."""
    p.add_argument("--config", type=Path, help="TOML file merged over ddp_runtime/defaults.toml")
    p.add_argument("--setting", choices=("realistic", "paper"), default="realistic",
                   help="realistic: RK4 model vs true-physics plant (default); paper: Euler model, plant = that model")
    p.add_argument("--integrator", choices=tuple(i.value for i in Integrator), default=None,
                   help="override the controller's discretization (e.g. euler against the true physics)")
    if system_flag:
        p.add_argument("--model", default=None, help=argparse.SUPPRESS)
    p.add_argument("--robot-file", metavar="FILE_OR_PRESET",
                   help="the arm's robot file (TOML) or preset (paper_arm, realaigym_c1, realaigym_c1_rigid) for the "
                        "controller's model; also the plant's unless --plant-robot-file (precedence: defaults < robot "
                        "file < --config < flags)")
    p.add_argument("--plant-robot-file", metavar="FILE_OR_PRESET",
                   help="the simulated robot's file or preset (model mismatch by file; default: --robot-file's)")
    p.add_argument("--plant", choices=("builtin", "mujoco"), default=None,
                   help="simulated robot: the generated model with RK4 substeps (builtin, default) or MuJoCo (the arm; "
                        "pip install .[mujoco])")
    p.add_argument("--mjcf", type=Path, metavar="FILE",
                   help="your MJCF file for --plant mujoco (hinges named by --mjcf-joints, motors by --mjcf-actuators)")
    p.add_argument("--mjcf-joints", nargs=2, metavar=("SHOULDER", "ELBOW"), default=None,
                   help="the MJCF's hinge joint names (default shoulder elbow)")
    p.add_argument("--mjcf-actuators", nargs=2, metavar=("SHOULDER", "ELBOW"), default=None,
                   help="the MJCF's motor names (default shoulder_motor elbow_motor)")
    p.add_argument("--horizon", type=positive_int, help="horizon N in knots (default 300)")
    p.add_argument("--dt", type=positive_float,
                   help="knot spacing of the plan = model step T in s (default 0.01); also the control period "
                        "unless --control-dt")
    p.add_argument("--control-dt", type=number, metavar="S",
                   help="control period in s (e.g. 0.002: 500 Hz), dt must be an integer multiple of it; between "
                        "replans the plan's local policy u = sat(u_ff + K (x - x_plan(t))) runs at this rate "
                        "(default: --dt, one control period per knot)")
    p.add_argument("--replan-every", type=positive_int, metavar="KNOTS",
                   help="knots between solves (default 1: replan every knot)")
    p.add_argument("--plan-interp", choices=("model", "linear"), default=None,
                   help="x_plan between knots: the controller's model stepped over the elapsed part of the knot "
                        "with u_ff held (model, default) or linear interpolation of the knot states (linear)")
    p.add_argument("--duration", type=positive_float, help="closed-loop duration in s (default 5)")
    p.add_argument("--first-iters", type=positive_int, help="DDP iteration cap of the first solve (default 200)")
    p.add_argument("--step-iters", type=positive_int, help="DDP iteration cap per control step (default 5)")
    p.add_argument("--ilqr", action="store_true", help="drop the second-order dynamics terms (iLQR)")
    p.add_argument("--friction-step", choices=("explicit", "implicit"), default=None,
                   help="the arm's friction model's step: one RK4 step per knot (explicit, default) or the Coulomb "
                        "torque linearly implicit (implicit: stable with a steep law; docs/friction.md)")
    p.add_argument("--terminal-slide", action="store_true",
                   help="time-varying stage weights: P_N/30 on knots past the first horizon's end")
    p.add_argument("--backend", choices=("compiled", "sweep", "python"), default=None,
                   help="the solve: compiled (default: the whole solve in one C++ call), sweep (the compiled backward sweep in a Python loop) or python (the reference; same results, ~100x slower)")
    p.add_argument("--substeps", type=positive_int, help="RK4 substeps per period of the true-physics plant (10)")
    p.add_argument("--x-min", action="append", type=state_value, metavar="STATE=V", default=None,
                   help="a lower bound on a state, by its name, in its unit (repeatable; e.g. --x-min p=-0.2, "
                        "--x-min z=0): held by the DDP (augmented Lagrangian, docs/constraints.md)")
    p.add_argument("--x-max", action="append", type=state_value, metavar="STATE=V", default=None,
                   help="an upper bound on a state, by its name, in its unit (repeatable; e.g. --x-max p=0.2)")
    p.add_argument("--qd-max", type=positive_float, metavar="V",
                   help="|rate| <= V on every rate state (the second half of a state [q; qd]; rad/s or m/s)")
    p.add_argument("--constraint-tol", type=positive_float, metavar="V",
                   help="largest state-bound violation a plan may keep, in the states' units (default 1e-3)")
    p.add_argument("--time-budget", type=positive_float, metavar="S",
                   help="time budget of each control step's solve in s (not of the first plan): a solve past "
                        "it returns its best plan so far (default: none, the iteration caps only)")
    p.add_argument("--latency", type=latency, metavar="measured|SECONDS",
                   help="charge each replan its compute time: its plan takes effect only that many control periods "
                        "after the measurement it was planned from, the previous plan's policy running until then; "
                        "measured: the replan's wall time rounded up to control periods (not reproducible), SECONDS: "
                        "a fixed time in s rounded up to control periods (reproducible; 0.002 at 500 Hz = 1 period); "
                        "default 0: none (config [run] latency)")
    p.add_argument("--planner", choices=("sync", "thread"), default=None,
                   help="sync: replan inside the control call (default, reproducible); thread: replan on a worker "
                        "thread beside the control calls, the simulation then paced in real time (not reproducible; "
                        "for a robot; simulate with sync and --latency measured) (config [run] planner)")
    p.add_argument("--ff-interp", action="store_true", default=None,
                   help="between the knots, interpolate the policy's feedforward linearly (default: held over each "
                        "knot) (config [run] ff_interp)")
    p.add_argument("--between", choices=("policy", "hold"), default=None,
                   help="between replans: the plan's local policy (policy, default) or its first control held (hold) "
                        "(config [run] between)")
    p.add_argument("--cold-gap", type=positive_float, metavar="S",
                   help="start over with a cold solve after a gap of more than S s between two controller calls "
                        "(default: never) (config [run] cold_gap)")
    p.add_argument("--vel-filter", type=nonnegative_float, metavar="TAU",
                   help="first-order filter of the measured velocities every control period, time constant in s "
                        "(needs --control-dt < --dt and --no-estimation; config [run] vel_filter_tau)")
    p.add_argument("--observer", type=nonnegative_float, metavar="G",
                   help="model-based velocity observer every control period with measurement weight G in (0, 1] "
                        "(needs --control-dt < --dt and --no-estimation; config [run] observer_gain)")
    p.add_argument("--delay-max-steps", type=nonnegative_int, metavar="K",
                   help="estimate an unknown measurement delay of up to K control periods online and predict it "
                        "away (one control; needs --control-dt < --dt and --no-estimation; config [run] "
                        "delay_max_steps)")
    p.add_argument("--wrap-on-start", action="store_true", default=None,
                   help="at the start, take whole turns off the measured angles so that each is within pi of its "
                        "target (the plan heads for the nearest upright) (config [run] wrap_on_start)")
    p.add_argument("--rewrap", type=positive_float, metavar="H",
                   help="re-choose an angle's whole turns once it is more than pi + H rad from its target, the plans "
                        "shifted with it (config [run] rewrap)")
    p.add_argument("--seed-model", metavar="MODEL",
                   help="a model of the same dynamics with another cost whose plan also starts the cold solve (e.g. "
                        "pendubot for --model pendubot_periodic) (config [run] seed_model)")
    p.add_argument("--cold-multistart", action="store_true", default=None,
                   help="the cold solve (the first plan) also runs iLQR from zero controls followed by DDP from "
                        "its plan, and keeps the cheapest finite plan (config [run] cold_multistart)")
    p.add_argument("--keep-failed-cold-plan", action="store_true", default=None,
                   help="keep a cold plan whose solve stopped at mu_max (stop reason max_regularization) instead "
                        "of applying the neutral control and solving cold again (config [run] keep_failed_cold_plan)")
    p.add_argument("--compensate-delay", type=nonnegative_int, metavar="K",
                   help="actuation delay of the robot in control periods that the controller compensates "
                        "(plans from the state predicted K periods ahead; default 0)")
    p.add_argument("--no-estimation", action="store_true",
                   help="realistic setting: plan from the raw measurement with the nominal model (no parameter "
                        "identification, no Kalman filter)")
    p.add_argument("--no-hold", action="store_true",
                   help="realistic setting: no hold mode (the stage weight near upright stays P)")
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
    return out or None


def overrides(args) -> dict:
    """SwingupConfig overrides from the shared run flags (None: not given)."""
    model = getattr(args, "model", None)
    if model is not None and getattr(args, "command", "") != "swingup":
        if model in OLD_MODEL_VALUES:
            raise ValueError(OLD_MODEL_MESSAGE.format(model))
        raise ValueError(f"--model is not a flag of {args.command} (it runs the arm: --robot / --robots)")
    return dict(setting=args.setting, controller_integrator=args.integrator, horizon=args.horizon, dt=args.dt,
                duration=args.duration, first_iterations=args.first_iters, step_iterations=args.step_iters,
                second_order=False if args.ilqr else None, terminal_slide=True if args.terminal_slide else None,
                substeps=args.substeps, backend=args.backend,
                estimation_enabled=False if args.no_estimation else None, hold=False if args.no_hold else None,
                time_budget_s=args.time_budget, delay_compensation_steps=args.compensate_delay,
                latency=args.latency, planner=args.planner, cold_multistart=args.cold_multistart,
                keep_failed_cold_plan=args.keep_failed_cold_plan, ff_interp=True if args.ff_interp else None,
                between=args.between, cold_gap=args.cold_gap, vel_filter_tau=args.vel_filter,
                observer_gain=args.observer, delay_max_steps=args.delay_max_steps,
                wrap_on_start=True if args.wrap_on_start else None, seed_model=args.seed_model, rewrap=args.rewrap,
                control_dt=args.control_dt, replan_every=args.replan_every, plan_interpolation=args.plan_interp,
                friction_step=args.friction_step,
                robot_file=args.robot_file, plant_robot_file=args.plant_robot_file, plant_sim=args.plant,
                mjcf=None if args.mjcf is None else str(args.mjcf),
                mjcf_joints=None if args.mjcf_joints is None else tuple(args.mjcf_joints),
                mjcf_actuators=None if args.mjcf_actuators is None else tuple(args.mjcf_actuators),
                constraints=constraint_overrides(args))


