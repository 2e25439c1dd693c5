"""The options schema (issue 23, item 1): every option of a run declared once, with its name,
table, kind, unit, default, help text and valid range.

What is derived from it:
  * the config-file loader's validation (ddp_runtime.experiments.load_config: ``coerce``, one-line
    ConfigError naming the file, the table and the key; old names refused with the new one);
  * the run commands' flags (ddp_runtime.runflags, the realaigym overrides): type, help with unit
    and default, the old flags refused;
  * the benchmark presets' keys and types (ddp_runtime.realaigym.presets);
  * the defaults of SwingupConfig, EstimationOptions and DDPFactory (``default``, ``entry_default``);
  * the commented ddp_runtime/defaults.toml and docs/configuration.md (``defaults_toml``,
    ``configuration_md``; ``python -m ddp_runtime config-reference --write`` writes both, and
    tests/test_options_schema.py fails when the committed files differ from them).

Tables (a config file's tables; the key names users already have): ``run``, ``plant``,
``constraints``, ``estimation``, ``model`` (the table named after a model, ``[pendubot]``,
``[cartpole]``, ...), and two that are not config-file tables: ``cli`` (command-line flags and
Python keywords only) and ``entry`` (keys of a benchmark preset only, the RealAIGym entry's).
A benchmark preset ([NAME.ROBOT] in ddp_runtime/realaigym/presets.toml) is a table of the keys
marked ``preset``, validated by the same ``coerce``.

This module imports nothing of the package at import time (enumerations are named by their
module path and imported when used): every module may import it without a cycle.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from enum import Enum


class ConfigError(ValueError):
    """A configuration file or value is malformed (one line, naming the file and the key)."""


class Kind(str, Enum):
    """The type of an option's value."""

    BOOL = "bool"  # true / false
    INT = "int"  # an integer in [lo, hi]
    FLOAT = "float"  # a finite number in the range
    STR = "str"  # a non-empty string (a name)
    ENUM = "enum"  # one of ``choices`` (the values of ``enum``)
    LATENCY = "latency"  # "measured" or a number of seconds >= 0
    NUMBERS = "numbers"  # a number or a list of numbers (one per state / control: ``size``)
    STATES = "states"  # a table {state name = value}
    NAMES = "names"  # a list of strings


#: the default is the model's task (codegen/models/*.py, the manifest)
TASK = "<the model's task>"


class _Required:
    def __repr__(self):
        return "<required>"


#: the option has no default (a positional choice, e.g. the model)
REQUIRED = _Required()

TABLES = {
    "run": "The closed loop: horizon, knots, iteration caps, the control rate, the cold solve, the "
           "estimators fed every control period.",
    "plant": "The simulated robot.",
    "constraints": "State bounds and the model's own inequalities held by the DDP (augmented Lagrangian, "
                   "docs/constraints.md).",
    "model_estimation": "The state filter and online identification of any model (an extended Kalman filter "
                        "on the state and the named parameters, ddp_runtime/model_estimation.py, "
                        "docs/estimation.md); the arm's own estimation is [estimation].",
    "estimation": "The arm's online estimation (parameter identification and Kalman filter; pendubot and "
                  "acrobot, realistic setting only: the paper setting's model is its plant).",
    "model": "One table per model, named after it (`[pendubot]`, `[cartpole]`, ...): its task's "
             "weights, control box, start and hold mode (defaults: the model's task, codegen/models/*.py).",
    "cli": "Command-line flags and `make_config` keywords that have no config-file key.",
    "entry": "Keys of a benchmark preset only (the RealAIGym entry, ddp_runtime/realaigym/ddp_controller.py).",
}
FILE_TABLES = ("run", "plant", "constraints", "estimation", "model_estimation", "model")


@dataclass(frozen=True)
class Option:
    """One option. key: its name in its table (the config-file key, the preset key, the flag
    ``--key-with-dashes`` unless ``flag`` says otherwise); field: the SwingupConfig field (or
    make_config keyword) it sets ("": none); default: absent means this (TASK: the model's task;
    None: off / none); entry_default: the benchmark entry's (DDPFactory), if it is a preset key and
    differs; lo / hi with lo_open / hi_open: the valid range of a number (of each number for
    NUMBERS); choices: the values of an ENUM (``enum``: 'module:Class', whose values they are);
    size: NUMBERS' length ('nx', 'nu', or None: any); optional: None is allowed (absent);
    flag: the command-line flag ("": none; None: derived from the key); flag_value: the flag
    stores this constant (a switch such as --ilqr); custom_flag: the command defines the flag
    itself (documented here); old: former names, refused with the key; old_flags: former flags,
    refused with the flag; preset: a benchmark preset key."""

    key: str
    table: str
    kind: Kind
    default: object
    unit: str = ""
    help: str = ""
    field: str | None = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    enum: str = ""
    size: str | None = None
    optional: bool = False
    flag: str | None = None
    flag_value: object = None
    custom_flag: bool = False
    old: tuple = ()
    old_flags: tuple = ()
    preset: bool = False
    entry_default: object = REQUIRED
    metavar: str | None = None

    def __post_init__(self):
        if self.table not in TABLES:
            raise ValueError(f"option {self.key}: unknown table {self.table!r}")
        if self.field is None:
            object.__setattr__(self, "field", self.key if self.table in ("run", "plant", "cli") else "")
        if self.flag is None:
            object.__setattr__(self, "flag", "--" + self.key.replace("_", "-"))
        if self.entry_default is REQUIRED and self.preset:
            object.__setattr__(self, "entry_default", self.default)

    @property
    def name(self) -> str:
        """table.key (model.P for the [<model>] tables' P)."""
        return f"{self.table}.{self.key}"

    @property
    def dest(self) -> str:
        """The argparse destination of its flag."""
        return self.flag.lstrip("-").replace("-", "_") if self.flag else self.key

    @property
    def in_file(self) -> bool:
        return self.table in FILE_TABLES

    def enum_class(self):
        """The Enum of an ENUM option (imported now)."""
        module, _, cls = self.enum.partition(":")
        return getattr(importlib.import_module(module), cls)

    def requirement(self) -> str:
        """What a valid value is, as the error messages and the reference say it."""
        k = self.kind
        if k is Kind.BOOL:
            return "true or false"
        if k is Kind.ENUM:
            return "one of " + ", ".join(self.choices)
        if k is Kind.LATENCY:
            return "'measured' or a number of seconds >= 0"
        if k is Kind.STR:
            return "a name"
        if k is Kind.NAMES:
            return "a list of names"
        if k is Kind.STATES:
            return "a table {state = value}"
        if k is Kind.INT:
            out = "an integer" + _range_text(self)
            return out + (f" ({self.unit})" if self.unit else "")
        if k is Kind.NUMBERS:
            n = {"nx": "one per state", "nu": "one per control"}.get(self.size, "a list")
            each = _range_text(self)
            return f"a number or {n}{' (each' + each + ')' if each else ''}" + (f" ({self.unit})" if self.unit else "")
        if self.lo == 0 and self.lo_open and self.hi is None:
            return "a positive number" + (" of seconds" if self.unit == "s" else f" ({self.unit})" if self.unit else "")
        return "a finite number" + _range_text(self) + (f" ({self.unit})" if self.unit else "")


def _g(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def _range_text(o: Option) -> str:
    parts = []
    if o.lo is not None:
        parts.append(f"{'>' if o.lo_open else '>='} {_g(o.lo)}")
    if o.hi is not None:
        parts.append(f"{'<' if o.hi_open else '<='} {_g(o.hi)}")
    return (" " + " and ".join(parts)) if parts else ""


def _in_range(o: Option, v: float) -> bool:
    if o.lo is not None and (v <= o.lo if o.lo_open else v < o.lo):
        return False
    if o.hi is not None and (v >= o.hi if o.hi_open else v > o.hi):
        return False
    return True


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def coerce(option: Option, value, where: str = "", name: str | None = None, sizes: dict | None = None):
    """``value`` as ``option``'s type (ints stay int, numbers float, NUMBERS a tuple of floats or
    one float, ENUM its value's string, LATENCY a ddp_runtime.latency.Latency) or ConfigError (one
    line: ``{where}{name} must be ...``; where e.g. "FILE: [run] ", name default the key).
    sizes: {'nx': n, 'nu': m} checks the length of NUMBERS of that size. None passes if the
    option is optional."""
    name = option.key if name is None else name
    k = option.kind

    def bad(text: str | None = None):
        return ConfigError(f"{where}{text or f'{name} must be {option.requirement()}, got {value!r}'}")

    if value is None and option.optional:
        return None
    if k is Kind.BOOL:
        if not isinstance(value, bool):
            if type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"):  # numpy's bool
                return bool(value)
            raise bad()
        return value
    if k is Kind.INT:
        if isinstance(value, bool) or not isinstance(value, int) or not _in_range(option, value):
            import numbers
            if not (isinstance(value, numbers.Integral) and not isinstance(value, bool) and _in_range(option, int(value))):
                raise bad()
            return int(value)
        return value
    if k is Kind.FLOAT:
        try:
            ok = _is_number(value) or type(value).__module__ == "numpy" and not isinstance(value, bool)
            v = float(value) if ok else None
        except (TypeError, ValueError):
            v = None
        if v is None or not math.isfinite(v) or not _in_range(option, v):
            raise bad()
        return v
    if k is Kind.STR:
        if not isinstance(value, str) or not value:
            raise bad()
        return value
    if k is Kind.ENUM:
        v = getattr(value, "value", value)
        if v not in option.choices:
            raise bad(f"unknown {name} {value!r}; choose from {', '.join(option.choices)}")
        return v
    if k is Kind.LATENCY:
        from .latency import Latency
        if isinstance(value, bool):
            raise bad()
        try:
            return Latency.parse(value)
        except ValueError:
            raise bad() from None
    if k is Kind.NAMES:
        if not isinstance(value, (list, tuple)) or not value or not all(isinstance(s, str) and s for s in value):
            raise bad()
        return tuple(value)
    if k is Kind.STATES:
        if not isinstance(value, dict):
            raise bad()
        for s, v in value.items():
            if not _is_number(v) or math.isnan(v):
                raise bad(f"{name}.{s} must be a number (the state's unit), got {v!r}")
        return {s: float(v) for s, v in value.items()}
    # NUMBERS
    vals = value if isinstance(value, (list, tuple)) else [value]
    n = (sizes or {}).get(option.size) if option.size else None
    each = f" (each{_range_text(option)})" if _range_text(option) else ""
    if not vals or not all(_is_number(v) and math.isfinite(v) and _in_range(option, v) for v in vals):
        if n is not None and isinstance(value, (list, tuple)):
            raise bad(f"{name} must be a list of {n} numbers{each}, got {value!r}")
        raise bad()
    if n is not None and len(vals) != n and not (len(vals) == 1 and not isinstance(value, (list, tuple))):
        raise bad(f"{name} must be a list of {n} numbers{each}, got {value!r}")
    if not isinstance(value, (list, tuple)):
        return float(value)
    return tuple(float(v) for v in vals)


def to_enum(option: Option, value, name: str | None = None):
    """``value`` as the option's Enum member (the one enum coercion); ConfigError otherwise."""
    cls = option.enum_class()
    if isinstance(value, cls):
        return value
    return cls(coerce(option, value, name=name))


# -- the options -----------------------------------------------------------------------------
def _o(key, table, kind, default, unit="", help="", **kw) -> Option:
    return Option(key, table, kind, default, unit, help, **kw)


B, I, F, S, E, L, N = Kind.BOOL, Kind.INT, Kind.FLOAT, Kind.STR, Kind.ENUM, Kind.LATENCY, Kind.NUMBERS

OPTIONS: tuple[Option, ...] = (
    # [run]
    _o("horizon", "run", I, TASK, "knots", "horizon N of the plans", lo=1, preset=True, entry_default=300),
    _o("dt", "run", F, TASK, "s", "knot spacing of the plans = the model's step; also the control period unless "
       "control_dt (the entry: a multiple of the benchmark's 2 ms)", lo=0, lo_open=True, old=("knot_dt",),
       preset=True, entry_default=0.01),
    _o("duration", "run", F, TASK, "s", "closed-loop duration", lo=0, lo_open=True),
    _o("first_iterations", "run", I, 200, "iterations", "DDP iteration cap of the first (cold) solve", lo=1,
       old_flags=("--first-iters",), preset=True, entry_default=None),
    _o("step_iterations", "run", I, 5, "iterations", "DDP iteration cap per replan", lo=1,
       old_flags=("--step-iters",), preset=True, entry_default=None),
    _o("second_order", "run", B, True, "", "full DDP (false: iLQR, the dynamics' second-order terms dropped)",
       flag="--ilqr", flag_value=False, preset=True),
    _o("ilqr_replans", "run", B, False, "", "the warm-started replans by iLQR (about half a full-DDP iteration's "
       "time), the cold plans by second_order's method (full DDP by default)", preset=True),
    _o("warm_start_choice", "run", B, True, "", "the warm start also rolls out the shifted plan open loop (no "
       "feedback) and keeps the cheaper of the two (false: the closed-loop shift only, one rollout less per "
       "replan; a non-finite one still falls back to the open loop)", flag="--no-warm-start-choice", flag_value=False,
       preset=True),
    _o("terminal_slide", "run", B, False, "", "time-varying stage weights: P_N/30 on knots past the first "
       "horizon's end (remark under 4.3.2)"),
    _o("control_dt", "run", F, None, "s", "control period (e.g. 0.002: 500 Hz), dt an integer multiple of it; "
       "between replans the plan's local policy u = sat(u_ff + K (x - x_plan(t))) runs at this rate "
       "(none: dt, one control period per knot)", lo=0, lo_open=True, optional=True),
    _o("replan_every", "run", I, 1, "knots", "knots between replans; the plan's policy in between", lo=1,
       old=("replan_knots",), preset=True),
    _o("plan_interpolation", "run", E, "model", "", "x_plan between knots: the controller's model stepped over "
       "the elapsed part of the knot with u_ff held (model) or linear between the knot states (linear)",
       choices=("model", "linear"), enum="ddp_runtime.controller:PlanInterpolation", old_flags=("--plan-interp",)),
    _o("friction_step", "run", E, "explicit", "", "the arm's friction model's step: one RK4 step per knot "
       "(explicit) or the Coulomb torque linearly implicit (implicit: stable with a steep law; docs/friction.md)",
       choices=("explicit", "implicit"), enum="ddp_runtime.arm.params:FrictionStep"),
    _o("warm_start_rescue", "run", F, 0.0, "", "a warm start costing more than this times the last plan's + 1 "
       "is also re-simulated through the LQR gain at the target and the plan's gains times rescue_scales "
       "(mpc.MPCOptions.rescue_ratio; 0: off)", lo=0),
    _o("rescue_iterations", "run", I, 50, "iterations", "iteration cap of a rescued warm start's solve", lo=1),
    _o("rescue_scales", "run", N, (0.5, 0.25, 0.1), "", "factors of the plan's gains tried by the rescue", lo=0,
       lo_open=True, metavar="F[,F...]"),
    _o("time_budget", "run", F, None, "s", "time budget of each replan's solve (not of the first plan): a solve "
       "past it returns its best plan so far (none: the iteration caps only)", field="time_budget_s", lo=0,
       lo_open=True, optional=True, preset=True),
    _o("latency", "run", L, 0.0, "s", "the compute time charged to each replan: its plan takes effect only that "
       "many control periods after the measurement it was planned from, the previous plan's policy running "
       "until then; measured: the replan's wall time rounded up to control periods (not reproducible); "
       "SECONDS: a fixed time rounded up to control periods (0.002 at 500 Hz = 1 period); 0: none",
       preset=True, metavar="measured|SECONDS"),
    _o("planner", "run", E, "sync", "", "sync: replan inside the control call (reproducible); thread: replan on "
       "a worker thread beside the control calls, the simulation paced in real time (not reproducible)",
       choices=("sync", "thread"), enum="ddp_runtime.latency:Planner", preset=True),
    _o("cold_multistart", "run", B, False, "", "the cold solve also runs iLQR from zero controls followed by "
       "DDP from its plan, and keeps the cheapest finite plan", preset=True),
    _o("keep_failed_cold_plan", "run", B, False, "", "keep a cold plan whose solve stopped at mu_max (stop "
       "reason max_regularization) instead of applying the neutral control and solving cold again"),
    _o("ff_interp", "run", B, False, "", "between the knots, the policy's feedforward linear (else held over "
       "each knot)", preset=True),
    _o("between", "run", E, "policy", "", "between replans: the plan's local policy (policy) or its first "
       "control held (hold)", choices=("policy", "hold"), enum="ddp_runtime.controller:Between", preset=True),
    _o("cold_gap", "run", F, None, "s", "start over with a cold solve after a gap of more than this between "
       "two controller calls (none: never)", lo=0, lo_open=True, optional=True, preset=True, entry_default=0.05),
    _o("restart_multistart", "run", B, True, "", "a cold start after a gap in the calls (cold_gap) runs the "
       "first plan's multistart too (false: DDP from zero controls only, about a tenth of the time)",
       flag="--no-restart-multistart", flag_value=False, preset=True),
    _o("restart_candidates", "run", I, 0, "starts", "after a cold start after a gap in the calls, the cold solve "
       "is DDP from zero controls alone and each of the next this many replans also solves DDP from one more "
       "start (the multistart's other starts, then energy pumping, bang-bang, random), the next replan "
       "starting from it where its rollout is cheaper: the robot waits only for the fast first plan (0: off)", lo=0, preset=True, metavar="N"),
    _o("restart_candidates_beside", "run", B, False, "", "with restart_candidates and a charged planner (a latency "
       "or the thread planner): the candidates run beside the replans, on a second worker thread (thread planner) "
       "or charged as if there (sync planner), each offered to the first replan after it is done; false: the "
       "planner solves each after the replan it follows and the next replan waits for it", preset=True),
    _o("ilqr_candidates", "run", B, False, "", "with restart_candidates: the candidates' solves by iLQR (no "
       "knot_hess, fewer failed backward sweeps: a charged candidate arrives sooner), the cold plans and a plan "
       "library's entries (best_start) full DDP", preset=True),
    _o("restart_candidate_rank", "run", E, "cost", "", "how the next replan weighs a restart candidate against the "
       "shifted plan, both rolled out from its state: cost (the cheaper) or goal_time (more knots in the goal set: "
       "the task's success tolerances, the benchmark entry's height rule; ties by cost)", choices=("cost", "goal_time"),
       enum="ddp_runtime.mpc:CandidateRank", preset=True),
    _o("plan_library", "run", S, None, "", "a plan library file (.npz, ddp_runtime/plan_library.py, built for the "
       "plans after a restart: their restart_P): a cold start after a gap in the calls takes the best of its "
       "nearest entries' plans rolled out from the state (no cold solve), and the restart's first candidates are "
       "DDP from each of those rollouts, then from zero controls (none: off; the entry also looks a relative path "
       "up in ddp_runtime/realaigym/, where its shipped libraries/ are)", optional=True, preset=True,
       metavar="FILE"),
    _o("vel_filter_tau", "run", F, 0.0, "s", "first-order filter of the measured velocities every control "
       "period, its time constant (0: off; needs control_dt < dt and no arm estimation)", lo=0,
       old_flags=("--vel-filter",), preset=True, metavar="TAU"),
    _o("filter_plan", "run", B, True, "", "with vel_filter_tau: the plans start from the filtered velocities too "
       "(false: from the measurement, the filtered velocities feed only the policy between replans; the flag: "
       "realaigym's)", preset=True, entry_default=False),
    _o("observer_gain", "run", F, 0.0, "", "model-based velocity observer every control period with "
       "measurement weight G in (0, 1] (0: off; needs control_dt < dt and no arm estimation)", lo=0, hi=1,
       old_flags=("--observer",), preset=True, metavar="G"),
    _o("observer_q_gain", "run", F, 0.5, "", "the observer's weight of the position innovation, "
       "v = v_pred + G (qd - v_pred) + q_gain (q - q_pred) / period", lo=0, preset=True),
    _o("delay_max_steps", "run", I, 0, "control periods", "estimate an unknown measurement delay of up to "
       "this many control periods online and predict it away (0: off; one control; needs control_dt < dt "
       "and no arm estimation)", lo=0, preset=True, metavar="K"),
    _o("wrap_on_start", "run", B, False, "", "at the start, take whole turns off the measured angles so that "
       "each is within pi of its target (the plan heads for the nearest upright)", preset=True,
       entry_default=True),
    _o("seed_model", "run", S, None, "", "a model of the same dynamics with another cost whose DDP plan from "
       "zeros also starts the cold solve (e.g. pendubot for pendubot_periodic)", optional=True,
       metavar="MODEL"),
    _o("rewrap", "run", F, None, "rad", "re-choose an angle's whole turns once it is more than pi + this from "
       "its target, the plans shifted with it (none: only at the start)", lo=0, lo_open=True, optional=True,
       preset=True, metavar="H"),
    _o("restart_seeds", "run", I, 6, "seeds", "a plan whose controls stay within 5 % of the box while it ends "
       "outside the goal set stopped at a stationary point: DDP is restarted from this many seeded control "
       "sequences (energy pumping, bang-bang, random), the cheapest moving plan kept (docs/global_swingup.md); "
       "0: off", lo=0),
    _o("energy_pump", "run", B, True, "", "a plan that ends outside the goal set with less mechanical energy "
       "than the goal's falls short (a swing-up longer than the horizon): the model's energy-pumping rollout "
       "is applied instead until a plan reaches (docs/global_swingup.md); for a model whose configuration is "
       "joint angles, with a finite box and no state bounds", flag="--no-energy-pump", flag_value=False),
    # [plant]
    _o("substeps", "plant", I, 10, "substeps", "RK4 substeps per control period of the true-physics plant", lo=1),
    # [constraints]
    _o("x_min", "constraints", Kind.STATES, None, "the state's unit", "lower bounds on states by name, "
       "e.g. { z = 0.0 } (flag: repeatable --x-min STATE=V)", field="x_min", optional=True, custom_flag=True),
    _o("x_max", "constraints", Kind.STATES, None, "the state's unit", "upper bounds on states by name, "
       "e.g. { p = 0.2 } (flag: repeatable --x-max STATE=V)", field="x_max", optional=True, custom_flag=True),
    _o("qd_max", "constraints", F, None, "rad/s or m/s", "|rate| <= this on every rate state (the second half of "
       "a state [q; qd]; the benchmark entry: both joints)", field="", lo=0, lo_open=True, optional=True,
       custom_flag=True, preset=True, metavar="RAD_S"),
    _o("model", "constraints", Kind.NAMES, None, "", "the model's own inequalities held, by name (codegen.spec "
       "Constraint; default: those the model enables; flag: repeatable --constraint NAME)", field="constraints_on",
       optional=True, flag="--constraint", custom_flag=True),
    _o("margin", "constraints", F, 0.0, "the states' units", "the plans hold every finite state bound tightened "
       "by this much (x_min + margin <= x <= x_max - margin); violations are reported against the bounds "
       "themselves (the plant leaves a plan by model error between knots)", field="constraint_margin", lo=0,
       flag="--constraint-margin", custom_flag=True, preset=True),
    _o("unconstrained_start", "constraints", B, False, "", "a cold solve first solves with a negligible "
       "penalty and starts the augmented-Lagrangian loop from that plan (measured: the quadrotor's final_speed "
       "needs it, docs/constraints.md)", field="unconstrained_start",
       flag="--unconstrained-start", custom_flag=True),
    _o("tol", "constraints", F, 1e-3, "the states' units", "largest state-bound violation a plan may keep",
       field="constraint_tol", lo=0, lo_open=True, flag="--constraint-tol", custom_flag=True),
    # [estimation]
    _o("enabled", "estimation", B, True, "", "estimate online (realistic setting, the arm only; flag: "
       "--no-estimation turns it off)", field="estimation_enabled", flag="--no-estimation", flag_value=False),
    _o("identify", "estimation", B, True, "", "identify the base parameters, the model takes the estimate"),
    _o("filter", "estimation", B, True, "", "plan from the Kalman-filtered state"),
    _o("q_std", "estimation", F, 1e-3, "rad", "sensor noise the filter assumes (set it to your encoders')", lo=0),
    _o("qd_std", "estimation", F, 1e-2, "rad/s", "velocity sensor noise the filter assumes", lo=0),
    _o("accel_std", "estimation", F, 0.1, "rad/s^2", "unexplained joint acceleration (beyond the parameter "
       "error)", lo=0, lo_open=True),
    _o("torque_std", "estimation", F, 0.1, "N m", "unexplained joint torque (the identification's noise floor)",
       lo=0),
    _o("prior_rel_std", "estimation", F, 0.2, "", "prior std of the base parameters a1..a5, relative to nominal",
       lo=0, lo_open=True),
    _o("damping_prior_std", "estimation", F, 0.1, "N m s/rad", "prior std of b1, b2 about nominal", lo=0,
       lo_open=True),
    _o("window", "estimation", I, 10, "knots", "intervals summed into one identification row (the estimator "
       "runs at the knots, every dt)", lo=1),
    _o("update_every", "estimation", I, 10, "knots", "knots between model updates", lo=1),
    _o("min_intervals", "estimation", I, 10, "knots", "intervals seen before the first update", lo=1),
    _o("friction", "estimation", B, False, "", "also identify Coulomb friction cf1, cf2; the controller then "
       "plans with the *_friction model and the law cf atan(friction_slope qd) (docs/friction.md)"),
    _o("friction_slope", "estimation", F, 10.0, "s/rad", "the slope kf of the controller's friction law", lo=0,
       lo_open=True),
    _o("friction_prior_std", "estimation", F, 0.1, "N m", "prior std of cf1, cf2 about nominal", lo=0,
       lo_open=True),
    _o("identification_slope", "estimation", F, 0.0, "s/rad", "the slope of the identification's friction "
       "columns (the plant's law it assumes; 0: friction_slope)", lo=0),
    _o("filter_friction", "estimation", B, False, "", "estimate cf1, cf2 in the Kalman filter's state instead "
       "of the window regression (needs identify, friction and filter)"),
    _o("filter_friction_walk", "estimation", F, 1e-4, "N m/sqrt(s)", "random walk of cf1, cf2 in that filter",
       lo=0, lo_open=True),
    _o("rotor", "estimation", B, False, "", "also identify the rotor inertia Ir"),
    _o("rotor_prior_std", "estimation", F, 1e-3, "kg m^2", "prior std of Ir about the controller's", lo=0,
       lo_open=True),
    _o("identify_base", "estimation", B, True, "", "false: hold a1..a5, b1, b2 at their nominal values (only "
       "friction / rotor / bias are identified)"),
    _o("identify_damping", "estimation", B, False, "", "with identify_base = false: identify the viscous damping "
       "b1, b2 all the same (prior std damping_prior_std), the rigid-body a1..a5 held; with filter_friction in the "
       "filter's state beside cf"),
    _o("friction_rate", "estimation", F, 0.0, "N m/s", "the most the model's cf1, cf2 may change per second "
       "(0: no limit)", lo=0),
    _o("freeze_after", "estimation", F, 0.0, "s", "the model takes no new parameters after this much of the run "
       "(0: never frozen)", lo=0),
    _o("bias", "estimation", B, False, "", "also estimate a constant torque bias on the actuated joint "
       "(integral action), cancelled at the input while holding the target"),
    _o("bias_walk_std", "estimation", F, 0.02, "N m per window", "the bias's random walk per identification "
       "window", lo=0),
    _o("bias_prior_std", "estimation", F, 0.5, "N m", "prior std of the bias about 0", lo=0, lo_open=True),
    _o("filter_every_period", "estimation", B, False, "", "with control_dt < dt the state filter also takes "
       "the measurements between the knots, and the policy between knots uses its estimate (needs filter)"),
    # [model_estimation]
    _o("enabled", "model_estimation", B, False, "", "filter the state and identify the parameters named in "
       "identify (any model; flag: --identify NAMES turns it on)", field="", flag=""),
    _o("identify", "model_estimation", Kind.NAMES, None, "", "the model's parameters estimated online (none: "
       "the state filter only)", field="", optional=True, flag=""),
    _o("meas_std", "model_estimation", Kind.NUMBERS, 1e-3, "the states' units", "measurement noise std, one "
       "number or one per state", field="", lo=0, size="nx", flag=""),
    _o("process_std", "model_estimation", Kind.NUMBERS, 0.05, "the states' units per sqrt(s)", "the model's "
       "error as process noise, one number or one per state", field="", lo=0, size="nx", flag=""),
    _o("param_rel_std", "model_estimation", F, 0.5, "", "prior std of each identified parameter, relative to "
       "its nominal value", field="", lo=0, flag=""),
    _o("param_abs_std", "model_estimation", F, 0.1, "the parameter's unit", "prior std of a parameter whose "
       "nominal value is 0", field="", lo=0, flag=""),
    _o("param_walk_rel", "model_estimation", F, 0.0, "per sqrt(s)", "random walk of each identified parameter, "
       "relative to its nominal value", field="", lo=0, flag=""),
    _o("param_walk_abs", "model_estimation", F, 0.0, "the parameter's unit per sqrt(s)", "random walk of a "
       "parameter whose nominal value is 0", field="", lo=0, flag=""),
    _o("update_every", "model_estimation", I, 5, "knots", "knots between the controller's adoptions of the "
       "estimate", field="", lo=1, flag=""),
    _o("min_knots", "model_estimation", I, 20, "knots", "knots before the first adoption", field="", lo=1,
       flag=""),
    _o("nonnegative", "model_estimation", B, True, "", "keep the identified parameters >= 0", field="", flag=""),
    # [<model>]
    _o("u_max", "model", N, TASK, "N m or N", "upper control limit(s); without u_min the box is symmetric, "
       "|u| <= u_max (the entry: its torque limit)", field="u_max", size="nu", flag="--umax", custom_flag=True,
       preset=True, entry_default=6.0),
    _o("u_min", "model", N, TASK, "N m or N", "lower control limit(s) (a box need not contain zero, e.g. 0 for "
       "a thrust; absent: -u_max)", field="u_min", size="nu", flag="--umin", custom_flag=True),
    _o("u_ref", "model", N, TASK, "N m or N", "the control reference of the cost (e.g. the hover thrust)",
       field="weights", size="nu", flag=""),
    _o("P", "model", N, TASK, "cost / state unit^2", "diagonal of the stage weight P", field="weights",
       size="nx", lo=0, flag="--P", custom_flag=True, preset=True, entry_default=None),
    _o("R", "model", N, TASK, "cost / control unit^2", "diagonal of the control weight R", field="weights",
       size="nu", lo=0, lo_open=True, flag="--R", custom_flag=True, preset=True, entry_default=None),
    _o("P_N", "model", N, TASK, "cost / state unit^2", "diagonal of the terminal weight P_N", field="weights",
       size="nx", lo=0, flag="--PN", custom_flag=True, preset=True, entry_default=None),
    _o("hold_P", "model", N, TASK, "cost / state unit^2", "hold mode: the stage weight's diagonal near the "
       "target (the realistic setting; --no-hold: none)", field="hold_P", size="nx", lo=0, flag="", preset=True,
       entry_default=None),
    _o("restart_P", "model", N, None, "cost / state unit^2", "the stage weight's diagonal of the plans after a "
       "restart (a cold start after a gap in the calls, cold_gap: e.g. a reset) to the run's end, in place of P "
       "(the hold mode switches between hold_P and it; none: P); a large angle weight makes the plans arrive "
       "early rather than at the horizon's end",
       field="restart_P", size="nx", lo=0, flag="", optional=True, preset=True, entry_default=None),
    _o("hold_enter", "model", N, TASK, "the states' units", "hold mode: entered when every |x - x*| is below "
       "these", field="hold_enter", size="nx", lo=0, lo_open=True, flag="", preset=True, entry_default=None),
    _o("hold_exit", "model", N, TASK, "the states' units", "hold mode: left when any |x - x*| exceeds these (not "
       "tighter than hold_enter)", field="hold_exit", size="nx", lo=0, lo_open=True, flag="", preset=True, entry_default=None),
    _o("x0", "model", N, TASK, "the states' units", "the start state", field="x0", size="nx", flag=""),
    # command line / keywords only
    _o("model", "cli", S, "pendubot", "", "the system: a generated model's name or its Python file (swingup; "
       "--robot pendubot|acrobot is the same for the arm)", custom_flag=True),
    _o("method", "cli", E, "boxqp", "", "input-constraint handling: none, clamp (3.1), squash (3.2), boxqp "
       "(3.3-3.4)", choices=("none", "clamp", "squash", "boxqp"), enum="ddp_runtime.types:InputMode",
       custom_flag=True),
    _o("setting", "cli", E, "realistic", "", "realistic: RK4 model vs true-physics plant; paper: Euler model, "
       "plant = that model (no estimation, no hold mode)", choices=("realistic", "paper"),
       enum="ddp_runtime.options_schema:Setting"),
    _o("integrator", "cli", E, None, "", "override the controller's discretization (e.g. euler against the true "
       "physics; none: from the setting)", field="controller_integrator", choices=("euler", "rk4"),
       enum="ddp_runtime.types:Integrator", optional=True),
    _o("backend", "cli", E, "compiled", "", "the solve: compiled (the whole solve in one C++ call), sweep (the "
       "compiled backward sweep in a Python loop) or python (the reference; same results, ~100x slower)",
       choices=("compiled", "sweep", "python"), enum="ddp_runtime.types:Backend"),
    _o("compensate_delay", "cli", I, 0, "control periods", "actuation delay of the robot that the controller "
       "compensates (plans from the state predicted this many periods ahead; needs control_dt = dt)",
       lo=0, metavar="K", old=("delay_compensation_steps",)),
    _o("hold", "cli", B, True, "", "the hold mode of the model's task (realistic setting; --no-hold: none)",
       flag="--no-hold", flag_value=False),
    _o("plant", "cli", E, "builtin", "", "simulated robot: the generated model with RK4 substeps (builtin) or "
       "MuJoCo (the arm; pip install .[mujoco])", field="plant_sim", choices=("builtin", "mujoco"),
       enum="ddp_runtime.options_schema:PlantSim"),
    _o("mjcf", "cli", S, None, "", "your MJCF file for --plant mujoco (hinges named by --mjcf-joints, motors by "
       "--mjcf-actuators)", optional=True, custom_flag=True),
    _o("mjcf_joints", "cli", Kind.NAMES, ("shoulder", "elbow"), "", "the MJCF's hinge joint names",
       custom_flag=True),
    _o("mjcf_actuators", "cli", Kind.NAMES, ("shoulder_motor", "elbow_motor"), "", "the MJCF's motor names",
       custom_flag=True),
    _o("robot_file", "cli", S, None, "", "the arm's robot file (TOML) or preset (paper_arm, realaigym_c1, "
       "realaigym_c1_rigid) for the controller's model; also the plant's unless --plant-robot-file",
       optional=True, custom_flag=True),
    _o("plant_robot_file", "cli", S, None, "", "the simulated robot's file or preset (default: --robot-file's)",
       optional=True, custom_flag=True),
    # benchmark preset keys only (the entry's)
    _o("hold_mode", "entry", B, True, "", "the hold mode of the model's task (the swing-up's --no-hold)",
       preset=True, field=""),
    _o("periodic_cost", "entry", B, False, "", "plan with the cost periodic in the angles (the models "
       "*_periodic; the swing-up's --model pendubot_periodic --seed-model pendubot)", preset=True, field=""),
    _o("identify_params", "entry", Kind.NAMES, None, "", "identify these parameters of the entry's model online "
       "(an extended Kalman filter every 2 ms call on the state and the parameters, "
       "ddp_runtime.model_estimation.PeriodModelEstimator, after the delay estimate); the plans and the velocity "
       "observer adopt the estimate (none: off; docs/realaigym.md, \"Online identification\")", optional=True,
       preset=True, field=""),
    _o("identify_filter", "entry", B, False, "", "with identify_params: the filter's state estimate replaces the "
       "velocity observer (false: the filter identifies only, the observer still estimates the state)",
       preset=True, field=""),
    _o("identify_meas_std", "entry", N, 1e-3, "rad, rad/s", "with identify_params: the filter's measurement "
       "noise std, one number or one per state", lo=0, size="nx", preset=True, field=""),
    _o("identify_process_std", "entry", N, 0.05, "rad, rad/s per sqrt(s)", "with identify_params: the "
       "filter's process noise (the model's error), one number or one per state", lo=0, size="nx", preset=True,
       field=""),
    _o("identify_rel_std", "entry", F, 0.5, "", "with identify_params: prior std of each parameter, relative "
       "to its nominal value", lo=0, preset=True, field=""),
    _o("identify_abs_std", "entry", F, 0.1, "the parameter's unit", "with identify_params: prior std of a "
       "parameter whose nominal value is 0 (the damping b1, b2)", lo=0, preset=True, field=""),
    _o("identify_bound", "entry", F, 0.0, "prior stds", "with identify_params: keep each parameter within its "
       "nominal value +- this many prior stds (0: unbounded)", lo=0, preset=True, field=""),
    _o("identify_update_every", "entry", I, 5, "calls", "with identify_params: 2 ms calls between the "
       "adoptions of the estimate (taken at the next knot)", lo=1, preset=True, field=""),
    _o("identify_min_calls", "entry", I, 50, "calls", "with identify_params: 2 ms calls before the first "
       "adoption", lo=1, preset=True, field=""),
    _o("identify_gate", "entry", F, 0.0, "", "with identify_params: the plans take the nominal parameters "
       "while more than this fraction of the last identify_gate_window calls' innovations failed the filter's "
       "NIS gate (a model that does not explain the measurements, e.g. unmodelled friction; a consistent filter "
       "fails it at 1e-3 of the calls); 0: off", lo=0, hi=1, preset=True, field=""),
    _o("identify_gate_window", "entry", I, 250, "calls", "with identify_gate: the calls it counts over", lo=1,
       preset=True, field=""),
    _o("identify_gate_restore", "entry", B, False, "", "with identify_gate > 0: when a gated stretch ends, the "
       "identified parameters and their covariance go back to a snapshot from before its innovations began to "
       "fail (a disturbance the filter explained with the parameters is forgotten; "
       "model_estimation.PeriodModelEstimator)", preset=True, field=""),
    # the robot's friction (the ICRA 2025 hardware stage: design C.1 model 1.0, realaigym/params.py)
    _o("friction_model", "entry", B, False, "", "plan (and observe, predict the delay) with the *_friction_implicit "
       "variant and the friction of the benchmark's model 1.0 (viscous b, Coulomb cf, rotor Ir with gear 6), "
       "less what friction_ff compensates (not with periodic_cost: no periodic friction variant; iLQR advised, "
       "docs/friction.md)", preset=True, field=""),
    _o("friction_model_slope", "entry", F, 20.0, "s/rad", "with friction_model: the slope kf of the model's Coulomb law "
       "cf atan(kf qd) (the plant's: 100; examples/friction_benchmark.toml: 20)", lo=0, lo_open=True, preset=True,
       field=""),
    _o("friction_ff", "entry", F, 0.0, "", "feed-forward this fraction of model 1.0's friction torque "
       "b qd + cf atan(friction_ff_slope qd), at the estimated velocities, on both joints (the passive one's "
       "within the rules' 0.5 N m; 0: off)", lo=0, hi=1, preset=True, field=""),
    _o("friction_ff_slope", "entry", F, 100.0, "s/rad", "with friction_ff: the slope of the compensated Coulomb "
       "law (the plant's: 100)", lo=0, lo_open=True, preset=True, field=""),
)


from .types import Setting  # noqa: E402,F401  (one Setting: types.py's; re-exported here)


class PlantSim(str, Enum):
    """The simulated robot: the generated model stepped by RK4 (BUILTIN) or MuJoCo (the arm only)."""

    BUILTIN = "builtin"
    MUJOCO = "mujoco"


def option(name: str) -> Option:
    """The option 'table.key' (or a key unique over the tables)."""
    if name in _BY_NAME:
        return _BY_NAME[name]
    hits = [o for o in OPTIONS if o.key == name]
    if len(hits) != 1:
        raise KeyError(f"no unique option {name!r}")
    return hits[0]


def table_options(table: str) -> tuple[Option, ...]:
    return tuple(o for o in OPTIONS if o.table == table)


def default(name: str):
    """An option's default (for the dataclasses whose fields the schema declares)."""
    return option(name).default


def entry_default(name: str):
    """An option's default in the benchmark entry (DDPFactory)."""
    o = option(name)
    if not o.preset:
        raise KeyError(f"{name} is not a preset key")
    return o.entry_default


def preset_options() -> dict[str, Option]:
    return {o.key: o for o in OPTIONS if o.preset}


#: where each make_config keyword (an option's ``field``) lives in a SwingupConfig: keyword ->
#: (group, attribute) of ddp_runtime/run_options.py's groups (the run's options composed of solver,
#: mpc, rate, estimators, plant and constraints options); the others are SwingupConfig fields of
#: their own (the task) or make_config switches
PLACES = {
    **{k: ("solver", k) for k in ("second_order", "backend", "time_budget_s")},
    **{k: ("mpc", k) for k in ("first_iterations", "step_iterations", "ilqr_replans", "warm_start_choice",
                               "terminal_slide", "compensate_delay", "hold_P", "hold_enter", "hold_exit", "restart_P",
                               "warm_start_rescue", "rescue_iterations", "rescue_scales", "cold_multistart",
                               "keep_failed_cold_plan", "restart_multistart", "restart_candidates",
                               "restart_candidates_beside", "ilqr_candidates", "restart_candidate_rank", "plan_library",
                               "restart_seeds",
                               "energy_pump")},
    **{k: ("rate", k) for k in ("control_dt", "replan_every", "plan_interpolation", "latency", "planner",
                                "ff_interp", "between", "cold_gap", "wrap_on_start", "rewrap")},
    **{k: ("estimators", k) for k in ("vel_filter_tau", "filter_plan", "observer_gain", "observer_q_gain",
                                      "delay_max_steps")},
    "plant_params": ("plant", "params"), "plant_sim": ("plant", "sim"), "substeps": ("plant", "substeps"),
    **{k: ("plant", k) for k in ("mjcf", "mjcf_joints", "mjcf_actuators")},
    "x_min": ("constraints", "x_min"), "x_max": ("constraints", "x_max"), "constraint_tol": ("constraints", "tol"),
    "constraint_margin": ("constraints", "margin"), "unconstrained_start": ("constraints", "unconstrained_start"),
    "constraints_on": ("constraints", "model"),
}
#: what SwingupConfig had before its groups, other than the keywords: old name -> its place now
MOVED = {"period_estimation": "estimators.active", "state_bounds": "constraints.state_bounds",
         "planned_state_bounds": "constraints.planned_state_bounds"}


def where(keyword: str) -> str | None:
    """'group.attribute' of a make_config keyword or a moved name in a SwingupConfig (None: neither)."""
    p = PLACES.get(keyword)
    return MOVED.get(keyword) if p is None else f"{p[0]}.{p[1]}"


_BY_NAME = {o.name: o for o in OPTIONS}
assert len(_BY_NAME) == len(OPTIONS), "options schema: a table.key declared twice"

#: former names of options, refused with the new one: old -> key (config tables, presets, keywords)
RENAMED = {old: o.key for o in OPTIONS for old in o.old}
#: former flags: old -> the option's flag
RENAMED_FLAGS = {old: o.flag for o in OPTIONS for old in o.old_flags}


def renamed_error(old: str, where: str = "") -> str:
    """The one-line message refusing the old option name ``old`` (where: e.g. "[run] ")."""
    return f"{where}{old} is the old name of {RENAMED[old]}: write {RENAMED[old]} instead"


def renamed_flag_error(old: str) -> str:
    return f"{old} is the old name of {RENAMED_FLAGS[old]}: write {RENAMED_FLAGS[old]} instead"


def check_table(values: dict, table: str, where: str, sizes: dict | None = None) -> dict:
    """A config table's values checked against the schema (options_schema: the table's keys, their
    types and ranges; old names refused with the new one), coerced; ConfigError (one line: ``where``,
    e.g. "FILE: ", then [table] and the key) otherwise. ``table``: run, plant, constraints,
    estimation, or a model's name (its keys: the schema's [<model>] table)."""
    kind = table if table in FILE_TABLES else "model"
    opts = {o.key: o for o in table_options(kind)}
    old = {old: o.key for o in opts.values() for old in o.old}
    out = {}
    for key in sorted(values, key=lambda k: (k not in old, k)):
        if key in old:
            raise ConfigError(where + renamed_error(key, f"[{table}] "))
    unknown = set(values) - set(opts)
    if unknown:
        raise ConfigError(f"{where}unknown key(s) {sorted(unknown)} in [{table}]")
    for key, v in values.items():
        out[key] = coerce(opts[key], v, f"{where}[{table}] ", sizes=sizes)
    return out


# -- command-line flags ----------------------------------------------------------------------
def flag_help(o: Option, text: str | None = None, show_default: bool = True) -> str:
    """The flag's help: the option's help, its unit and default, and its config key."""
    parts = [text or o.help]
    tail = []
    if o.unit:
        tail.append(o.unit)
    d = o.default
    if not show_default:
        pass
    elif d is not TASK and d is not REQUIRED and o.flag_value is None:
        tail.append(f"default {format_value(d) if d is not None else 'none'}")
    elif d is TASK:
        tail.append("default: the model's task")
    if o.in_file:
        tail.append(f"config [{'<model>' if o.table == 'model' else o.table}] {o.key}")
    text = f"{parts[0]} ({'; '.join(tail)})" if tail else parts[0]
    return text.replace("%", "%%")  # argparse formats help strings with %


def arg_type(o: Option):
    """argparse type= of the option's flag: the text parsed (the messages of ddp_runtime.argtypes)
    then checked by ``coerce`` (ArgumentTypeError, one line)."""
    import argparse
    from . import argtypes

    def parse(text: str):
        if o.kind is Kind.INT:
            v = argtypes.nonnegative_int(text) if o.lo == 0 else argtypes.positive_int(text) \
                if o.lo == 1 else argtypes._integer(text)
        elif o.kind is Kind.FLOAT:
            v = argtypes.positive_float(text) if (o.lo == 0 and o.lo_open) else \
                argtypes.nonnegative_float(text) if o.lo == 0 else argtypes.number(text)
        elif o.kind is Kind.NUMBERS:
            v = argtypes.floats(text)
        elif o.kind is Kind.LATENCY:
            return argtypes.latency(text)
        else:
            v = text
        try:
            return coerce(o, v)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = o.kind.value
    return parse


def add_flag(p, o: Option, text: str | None = None, boolean_optional: bool = False, default=None) -> None:
    """Add the option's flag to argparse parser ``p`` (dest: the option's ``dest``; default None:
    not given). A BOOL gets --key / --no-key with boolean_optional, else a switch that sets
    flag_value (default True)."""
    import argparse
    h = flag_help(o, text, show_default=not boolean_optional)
    if o.kind is Kind.BOOL:
        if boolean_optional and o.flag_value is None:
            p.add_argument(o.flag, dest=o.dest, action=argparse.BooleanOptionalAction, default=default, help=h)
        else:
            const = True if o.flag_value is None else o.flag_value
            p.add_argument(o.flag, dest=o.dest, action="store_const", const=const, default=default, help=h)
        return
    kw = dict(dest=o.dest, default=default, help=h)
    if o.kind is Kind.ENUM:
        kw["choices"] = o.choices
    else:
        kw["type"] = arg_type(o)
        kw["metavar"] = o.metavar or ("S" if o.unit == "s" else "N" if o.kind is Kind.INT else
                                      "X" if o.kind is Kind.FLOAT else None)
        if kw["metavar"] is None:
            del kw["metavar"]
    p.add_argument(o.flag, **kw)


def add_old_flags(p, options=None) -> None:
    """Former flags of ``options`` (default all with a flag) on parser ``p``: each refused with the
    new flag's name (argparse's one-line error, exit 2); hidden from --help."""
    import argparse

    class Refuse(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            parser.error(renamed_flag_error(option_string))

    for o in options if options is not None else OPTIONS:
        for old in o.old_flags:
            p.add_argument(old, action=Refuse, nargs="?", help=argparse.SUPPRESS)


def flag_values(args, options) -> dict:
    """{field: value} of the flags in ``args`` that were given (not None)."""
    out = {}
    for o in options:
        v = getattr(args, o.dest, None)
        if v is not None:
            out[o.field or o.key] = v
    return out


# -- generated files -------------------------------------------------------------------------
def format_value(v) -> str:
    """A value as TOML writes it."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(format_value(a) for a in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


_EXAMPLES = {"control_dt": 0.002, "time_budget": 0.006, "cold_gap": 0.05, "seed_model": "pendubot",
             "rewrap": 0.5, "x_min": "{ z = 0.0 }", "x_max": "{ p = 0.2 }", "qd_max": 16.0, "horizon": 300,
             "dt": 0.01, "duration": 5.0, "u_max": 5.0, "u_min": -5.0, "u_ref": [0.0],
             "P": [0.01, 0.01, 0.0, 0.0], "R": [0.03], "P_N": [100.0, 100.0, 10.0, 10.0],
             "hold_P": [1.0, 1.0, 0.3, 0.3], "restart_P": [30.0, 30.0, 8e-3, 8e-3], "hold_enter": [0.2, 0.2, 1.0, 1.0], "hold_exit": [0.4, 0.4, 2.0, 2.0],
             "x0": [0.0, 0.0, 0.0, 0.0]}


def _wrap(text: str, prefix: str, width: int = 100) -> list[str]:
    import textwrap
    return textwrap.wrap(text, width=width, initial_indent=prefix, subsequent_indent=prefix) or [prefix.rstrip()]


def defaults_toml() -> str:
    """The text of ddp_runtime/defaults.toml: every config-file key with its unit, default and help;
    keys whose default is the model's task or none are commented out (absent: that default)."""
    lines = [
        "# Default configuration of the swing-up experiments: every key of a config file, with its unit",
        "# and default. GENERATED from ddp_runtime/options_schema.py (python -m ddp_runtime config-reference",
        "# --write); do not edit by hand. A --config FILE is merged over this file, table by table;",
        "# unknown tables and keys are one-line errors. Precedence: the model's task < robot file <",
        "# --config < flags. A commented key is absent: its default is the model's task or none.",
        "# The reference: docs/configuration.md.",
    ]
    for table in FILE_TABLES:
        opts = table_options(table)
        lines.append("")
        head = "[pendubot]" if table == "model" else f"[{table}]"
        lines += _wrap(TABLES[table], "# ")
        if table == "model":
            lines.append("# (shown for the pendubot; the same keys in a table named after any model)")
        lines.append(head if table != "model" else "# " + head)
        for o in opts:
            commented = o.default is TASK or o.default is None or table == "model"
            if commented:
                ex = _EXAMPLES.get(o.key)
                val = ex if isinstance(ex, str) and ex.startswith("{") else format_value(ex)
                entry = f"# {o.key} = {val}"
            else:
                entry = f"{o.key} = {format_value(o.default)}"
            unit = f"[{o.unit}] " if o.unit else ""
            dflt = "" if not commented else ("default: the model's task; " if o.default is TASK else "default: none; ")
            note = f"{unit}{dflt}{o.help}"
            first = (entry.ljust(34) if len(entry) < 34 else entry + "  ") + "# "
            wrapped = _wrap(note, " " * 34 + "# ", 110)
            wrapped[0] = first + wrapped[0].lstrip()[2:]
            lines += wrapped
    return "\n".join(lines) + "\n"


def write_reference(root=None, check: bool = False) -> list:
    """Write (check=True: only compare) ddp_runtime/defaults.toml and docs/configuration.md from the
    schema; returns the paths that differed from the generated text."""
    from pathlib import Path
    root = Path(root) if root is not None else Path(__file__).resolve().parents[1]
    stale = []
    for path, text in ((root / "ddp_runtime" / "defaults.toml", defaults_toml()),
                       (root / "docs" / "configuration.md", configuration_md())):
        if not path.is_file() or path.read_text() != text:
            stale.append(path)
            if not check:
                path.write_text(text)
    return stale


def _md_default(o: Option) -> str:
    if o.default is TASK:
        return "the model's task"
    if o.default is None:
        return "none"
    if o.default is REQUIRED:
        return "required"
    return f"`{format_value(o.default)}`"


def configuration_md() -> str:
    """The text of docs/configuration.md (the configuration reference)."""
    out = ["# Configuration reference", "",
           "Generated from `ddp_runtime/options_schema.py` (`python -m ddp_runtime config-reference --write`; "
           "tests/test_options_schema.py fails when this file differs). Every option of a run is declared "
           "there once: its table and key (the config-file key and the benchmark preset key), the "
           "`SwingupConfig` field or `make_config` keyword it sets, its flag, unit, default and valid "
           "values. `ddp_runtime/defaults.toml` lists every config-file key with its unit and default.", "",
           "A config file (`--config FILE`, TOML) is merged over `ddp_runtime/defaults.toml` table by table; "
           "precedence: the model's task < robot file < `--config` < flags. Unknown tables and keys, values "
           "of the wrong type or out of range are one-line errors naming the file, the table and the key "
           "(`FILE: [run] horizon must be an integer >= 1 (knots), got 0`). A benchmark preset "
           "(`[NAME.ROBOT]` in `ddp_runtime/realaigym/presets.toml` or `--preset-file`) is a table of the "
           "keys marked *preset*, checked by the same validator; its defaults are the entry's where they "
           "differ (column *entry default*).", "",
           "In Python a `SwingupConfig` (ddp_runtime/experiments.py) holds the task (model, method, weights, "
           "box, start, horizon, dt, duration) and one group per part, each a frozen dataclass of "
           "`ddp_runtime/run_options.py` whose defaults and validation come from this schema: `solver`, `mpc`, "
           "`rate`, `estimators`, `plant`, `constraints`. The column *field* gives the `make_config` keyword "
           "and, after the arrow, the place in `SwingupConfig` (`cfg.mpc.first_iterations`). `make_config`, "
           "`SwingupConfig.of` and `cfg.with_options` take the keywords flat (`cfg.with_options(control_dt="
           "0.002)`); reading a moved field flat (`cfg.control_dt`) is an AttributeError naming its place.", ""]
    for table in TABLES:
        opts = table_options(table)
        title = {"model": "`[<model>]`", "cli": "Command line only", "entry": "Benchmark preset only"}.get(
            table, f"`[{table}]`")
        out += [f"## {title}", "", TABLES[table], "",
                "| key | unit | default | valid | flag | field | preset (entry default) | what it does |",
                "|---|---|---|---|---|---|---|---|"]
        for o in opts:
            flag = f"`{o.flag}`" if o.flag else ""
            if o.old_flags:
                flag += " (was " + ", ".join(f"`{f}`" for f in o.old_flags) + ")"
            key = f"`{o.key}`" + (" (was " + ", ".join(f"`{k}`" for k in o.old) + ")" if o.old else "")
            preset = ""
            if o.preset:
                preset = "yes" if o.entry_default == o.default else f"yes ({_md_default_value(o.entry_default)})"
            field = f"`{o.field}`" if o.field else ""
            if o.field and where(o.field):
                field += f" -> `{where(o.field)}`"
            out.append(f"| {key} | {o.unit} | {_md_default(o)} | {o.requirement().replace('|', '/')} | {flag} | "
                       f"{field} | {preset} | {o.help.replace('|', '/')} |")
        out.append("")
    out += ["## Old names, refused", "",
            "| old | new |", "|---|---|"]
    for o in OPTIONS:
        for old in o.old:
            out.append(f"| `{old}` (config key, preset key, keyword) | `{o.key}` |")
        for old in o.old_flags:
            out.append(f"| `{old}` (flag) | `{o.flag}` |")
    out += ["", "The message is one line naming the new name, e.g. `FILE: [run] replan_knots is the old name of "
            "replan_every: write replan_every instead`.", ""]
    return "\n".join(out)


def _md_default_value(v) -> str:
    if v is None:
        return "none"
    return f"`{format_value(v)}`"
