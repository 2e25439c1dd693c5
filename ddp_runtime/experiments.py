"""Swing-up experiments (section 4.4 for the arm; any generated model): configuration, the
controller factory, one closed-loop run, success judgement, and the files each run writes.

Settings:
  realistic (default)  controller model RK4 at dt, plant = true physics (RK4 substeps)
  paper                controller model forward Euler at dt (eq. 2.1), plant = that Euler model
  ``controller_integrator`` may override the discretization (e.g. Euler against the true physics).
Success (the model's task): over the last success_window s every |x - x*| (angles wrapped) below
success_tol; for the arm, both wrapped joint errors to upright < 0.1 rad and both joint speeds
< 0.5 rad/s over the last 0.5 s.
Defaults come from the model's task (manifest) < ddp_runtime/defaults.toml < --config < flags.
"""
from __future__ import annotations

import functools
import tomllib
from dataclasses import InitVar, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .arm.estimation import EstimationOptions
from .model_estimation import ModelEstimationOptions, ModelEstimator
from .arm.params import FrictionStep
from .io import ensure_dir, write_csv, write_json, write_npz
from .latency import Planner
from .model import Model, check_dt, load_model
from .closed_loop import ClosedLoopRun, NonFiniteStateError, run_closed_loop
from .factory import (RENAMED, ControllerParts, build_controller, make_controller, rate_controller,  # noqa: F401
                      renamed_error, rescue_gain)  # (re-exported: the factory's names where users had them)
from .run_options import (GROUPS, ConstraintsGroup, EstimatorsGroup, MPCGroup, PlantGroup,  # noqa: F401
                          RateGroup, SolverGroup, build_groups, route, where)
from .options_schema import (FILE_TABLES, OPTIONS, TASK, ConfigError, PlantSim, Setting,  # noqa: F401
                             check_table, coerce, default, option, table_options, to_enum)
from .arm.kit import robot_description  # noqa: F401  (re-exported: where users had it)
from .kits import check_experiment, kit_for, registered_models
from .plant import PlantKind
from .results import RunSummary
from .types import Backend, Bounds, CostWeights, InputMode, Integrator, StateBounds, wrap_angles  # noqa: F401

DEFAULTS_FILE = Path(__file__).resolve().parent / "defaults.toml"
METHOD_LABELS = {InputMode.NONE: "no constraints", InputMode.CLAMP: "naive clamping",
                 InputMode.SQUASH: "squashing", InputMode.BOXQP: "box-QP"}


def _per_control(name: str, value, nu: int) -> np.ndarray:
    """value as (nu,) finite floats (a number or one per control); ConfigError (one line) otherwise."""
    try:
        v = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, bool) else np.array([])
    except (TypeError, ValueError):
        v = np.array([])
    if v.ndim != 1 or v.size not in (1, nu) or not np.isfinite(v).all():
        raise ConfigError(f"{name} must be a number (N m / N) or one per control ({nu}), got {value!r}")
    return np.broadcast_to(v, (nu,)).copy()


@dataclass(frozen=True)
class SwingupConfig:
    """One closed-loop run: the task (the model, a generated model's name; the input mode; weights
    with the task's control reference, if any; the control box [u_min, u_max] in N m or N, each a
    number or one per control, u_min None: -u_max; the start x0 (nx,), None: the task's; horizon
    (knots), knot spacing dt (s), duration (s)) and the groups of ddp_runtime.run_options: solver,
    mpc, rate, estimators, plant, constraints (each from the options schema; ``SwingupConfig.of``
    takes their fields as flat keywords, as make_config does). controller_params: the model's
    parameter type (the arm's PhysicalParams, otherwise Params; None: the model's defaults);
    estimation: the arm's online estimation (an EstimationOptions; None: none); model_estimation:
    the state filter and identification of any model (a ModelEstimationOptions; None: none);
    seed_model: a model of the same dynamics with another cost whose DDP plan from zeros also starts
    the cold solve (mpc seed_problem; e.g. pendubot for pendubot_periodic); friction_step: the arm's
    friction model's step (arm.params.FrictionStep)."""

    model: str
    method: InputMode
    weights: CostWeights
    u_max: object
    setting: Setting = Setting(default("setting"))
    u_min: object = None  # None: -u_max
    x0: tuple | None = None  # start state (nx,); None: the task's
    # horizon, dt, duration: the model's task by default (make_config); these for a SwingupConfig made by hand
    horizon: int = 300
    dt: float = 0.01
    duration: float = 5.0
    controller_integrator: Integrator | None = None  # None: from the setting
    controller_params: object = None
    friction_step: FrictionStep = FrictionStep(default("friction_step"))
    seed_model: str | None = default("seed_model")
    estimation: EstimationOptions | None = None  # None: plan from the raw measurement, nominal model
    model_estimation: ModelEstimationOptions | None = None
    solver: SolverGroup = field(default_factory=SolverGroup)
    mpc: MPCGroup = field(default_factory=MPCGroup)
    rate: RateGroup = field(default_factory=RateGroup)
    estimators: EstimatorsGroup = field(default_factory=EstimatorsGroup)
    plant: PlantGroup = field(default_factory=PlantGroup)
    constraints: ConstraintsGroup = field(default_factory=ConstraintsGroup)
    # the old name of compensate_delay (issue 20: one name per knob), refused with the new one
    delay_compensation_steps: InitVar[object] = None

    @classmethod
    def of(cls, model, method, weights, u_max, **flat) -> "SwingupConfig":
        """A SwingupConfig from flat keywords: the task's fields and every group field by its
        keyword (the options schema's ``field``: control_dt, first_iterations, plant_params, ...;
        run_options.FIELD_PATHS); an old name is refused with the new one."""
        rest, grouped = cls._route(flat)
        try:
            groups = build_groups(grouped)
        except TypeError as exc:  # a group's constructor given a value it does not take
            raise ConfigError(str(exc)) from None
        return cls(model, method, weights, u_max, **{**groups, **rest})

    @classmethod
    def _route(cls, flat: dict) -> tuple[dict, dict]:
        """route(flat), an old name or an unknown keyword refused (one line)."""
        old = sorted(k for k in flat if k in RENAMED)
        if old:
            raise ConfigError(renamed_error(old[0]))
        rest, grouped = route(flat)
        unknown = sorted(set(rest) - {f.name for f in fields(cls)} - set(GROUPS))
        if unknown:
            raise ConfigError(f"unknown option {unknown[0]!r} (the options: docs/configuration.md)")
        return rest, grouped

    def with_options(self, **flat) -> "SwingupConfig":
        """This configuration with some fields replaced, given flat as in ``of``."""
        rest, grouped = self._route(flat)
        changes = {g: replace(getattr(self, g), **kv) for g, kv in grouped.items()}
        return replace(self, **changes, **rest)

    def __getattr__(self, name):
        # a field that moved into a group (issue 23: the run's options composed): say where it is
        path = where(name)
        if path is not None:
            raise AttributeError(f"SwingupConfig.{name} is config.{path} (ddp_runtime.run_options)")
        raise AttributeError(f"SwingupConfig has no field {name!r}")

    def __post_init__(self, delay_compensation_steps=None):
        if delay_compensation_steps is not None:
            raise ValueError(renamed_error("delay_compensation_steps"))
        for name, cls in GROUPS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name} must be a run_options.{cls.__name__}, got {type(getattr(self, name)).__name__}")
        for o in _FIELD_OPTIONS:
            v = getattr(self, o.field)
            v = to_enum(o, v) if o.enum and v is not None else coerce(o, v, name=o.field)
            object.__setattr__(self, o.field, v)
        self.constraints.check_size(self.weights.nx)
        if not isinstance(self.model, str):
            object.__setattr__(self, "model", getattr(self.model, "value", self.model))
        if not isinstance(self.model, str) or not self.model:
            raise ConfigError(f"model must be a generated model's name, got {self.model!r}")
        self._check_box()
        try:
            check_dt(self.dt)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.kit.check_config(self)  # what the model's family lacks (e.g. a MuJoCo plant)
        self.mpc.check(self.weights.nx)
        self._check_estimation()
        self._check_rate()

    def _check_box(self) -> None:
        try:
            um = np.atleast_1d(np.asarray(self.u_max, dtype=float)) if not isinstance(self.u_max, bool) else np.array([])
        except (TypeError, ValueError):
            um = np.array([])
        if self.u_min is None:
            if um.ndim != 1 or um.size != self.weights.nu or not (np.isfinite(um).all() and (um > 0).all()):
                raise ConfigError(f"u_max must be a positive number (N m / N) or one per control "
                                  f"({self.weights.nu}), got {self.u_max!r}")
        else:
            lo, hi = _per_control("u_min", self.u_min, self.weights.nu), _per_control("u_max", self.u_max, self.weights.nu)
            if not (lo < hi).all():
                raise ConfigError(f"the control box is empty: u_min {self.u_min!r} must be below u_max {self.u_max!r} "
                                  f"for every control")
            object.__setattr__(self, "u_min", float(lo[0]) if lo.size == 1 else tuple(float(v) for v in lo))
        object.__setattr__(self, "u_max", float(um[0]) if um.size == 1 else tuple(float(v) for v in um))

    def _check_estimation(self) -> None:
        if self.estimation is not None and not isinstance(self.estimation, EstimationOptions):
            raise ConfigError(f"estimation must be an EstimationOptions or None, got {type(self.estimation).__name__}")
        arm_active = self.estimation is not None and self.estimation.active
        if self.model_estimation is not None:
            if not isinstance(self.model_estimation, ModelEstimationOptions):
                raise ConfigError(f"model_estimation must be a ModelEstimationOptions or None, got "
                                  f"{type(self.model_estimation).__name__}")
            if arm_active:
                raise ConfigError("model_estimation and the arm's estimation both estimate the state; choose one")
        one_per_knot = self.rate.control_dt is None or self.rate.control_dt >= self.dt * (1 - 1e-9)
        if arm_active and self.estimation.filter_every_period and one_per_knot:
            # an option that needs another rate does nothing at one control period per knot: refused
            raise ConfigError("[estimation] filter_every_period filters the measurements between the knots: it "
                              "needs control_dt < dt ([run] control_dt, --control-dt; examples/friction_exact_500hz.toml)")
        if self.estimators.active:
            if arm_active:
                raise ConfigError("the velocity filter / observer / delay estimate replace the arm's online "
                                  "estimation: disable it ([estimation] enabled = false, --no-estimation)")
            if one_per_knot:
                raise ConfigError("the velocity filter / observer / delay estimate run every control period: "
                                  "they need control_dt < dt (--control-dt)")

    def _check_rate(self) -> None:
        from .controller import control_ratio
        try:
            n = control_ratio(self.dt, self.rate.control_dt)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if self.rate.replan_every > self.horizon:
            raise ConfigError(f"replan_every ({self.rate.replan_every} knots) must not exceed the horizon ({self.horizon})")
        if n > 1 and self.mpc.compensate_delay:
            raise ConfigError("a compensated actuation delay (--compensate-delay) needs control_dt = dt")
        if self.mpc.compensate_delay and (not self.rate.latency.zero or self.rate.planner is Planner.THREAD):
            raise ConfigError("a compensated actuation delay (--compensate-delay) is not combined with a latency "
                              "or the thread planner")

    @property
    def robot(self) -> str:
        """The model's name (kept for the arm's --robot)."""
        return self.model

    @property
    def kit(self):
        """The model kit of the model's family (ddp_runtime.kits; the generic kit if none)."""
        return kit_for(self.model)

    @property
    def integrator(self) -> Integrator:
        if self.controller_integrator is not None:
            return self.controller_integrator
        return Integrator.RK4 if self.setting is Setting.REALISTIC else Integrator.EULER

    @property
    def plant_kind(self) -> PlantKind:
        return PlantKind.TRUE if self.setting is Setting.REALISTIC else PlantKind.EULER

    @property
    def steps(self) -> int:
        """Knots in the run (duration / dt)."""
        return int(round(self.duration / self.dt))

    @property
    def period(self) -> float:
        """The control period in s (rate.control_dt, or dt when it is None)."""
        return self.dt if self.rate.control_dt is None else self.rate.control_dt

    @property
    def control_ratio(self) -> int:
        """Control periods per knot (dt / control_dt)."""
        from .controller import control_ratio
        return control_ratio(self.dt, self.rate.control_dt)

    @property
    def control_steps(self) -> int:
        """Control periods in the run (the closed loop's steps)."""
        return self.steps * self.control_ratio

    @property
    def bounds(self) -> Bounds:
        if self.u_min is None:
            return Bounds.symmetric(self.u_max, self.weights.nu)
        nu = self.weights.nu
        return Bounds(np.broadcast_to(np.asarray(self.u_min, float), (nu,)).copy(),
                      np.broadcast_to(np.asarray(self.u_max, float), (nu,)).copy())


#: the schema's options that are a SwingupConfig field of its own (the task's; checked by __post_init__)
_FIELD_OPTIONS = tuple(o for o in OPTIONS if o.field in {f.name for f in fields(SwingupConfig)}
                       and o.kind.value not in ("numbers", "states") and o.field not in ("model",))


# -- configuration files ---------------------------------------------------------------------
def _read_toml(path) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed TOML in {path}: {exc}") from None


class LoadedConfig(dict):
    """A loaded configuration {table: {key: value}} (load_config) that knows which keys the user's
    file set (``user_keys``: {(table, key)}): what a robot file's [controller] tables may fill in
    below them (``under_user``)."""

    def __init__(self, tables: dict, user_keys=frozenset()):
        super().__init__(tables)
        self.user_keys = frozenset(user_keys)


def load_config(path: Path | None = None, models=None) -> LoadedConfig:
    """ddp_runtime/defaults.toml merged with ``path`` (TOML), table by table. Tables: [run],
    [plant], [constraints], [estimation] and one per model name (``models``: the names allowed;
    default the generated models); their keys and values: ddp_runtime.options_schema
    (docs/configuration.md). Raises ConfigError naming the file, the table and the key."""
    cfg = {t: dict(v) for t, v in _defaults_tables().items()}
    user_keys = set()
    if path is not None:
        user = _read_toml(path)
        if models is None:
            from .functions import GeneratedLibraryError, available_models
            try:
                models = set(available_models())
            except GeneratedLibraryError:
                models = set(registered_models())
        for table, values in user.items():
            if table not in FILE_TABLES[:-1] and table not in models:
                raise ConfigError(f"{path}: unknown table [{table}]; expected run, plant, estimation, model_estimation, "
                                  f"constraints or a model "
                                  f"name ({', '.join(sorted(models))})")
            if not isinstance(values, dict):
                raise ConfigError(f"{path}: {table} must be a table ([{table}]), got the value {values!r}")
            cfg.setdefault(table, {}).update(check_table(values, table, f"{path}: "))
            user_keys.update((table, key) for key in values)
    return LoadedConfig(cfg, user_keys)


@functools.lru_cache(maxsize=1)
def _defaults_tables() -> dict:
    """defaults.toml's tables, checked (read once per process; callers must not modify them)."""
    return {t: check_table(v, t, f"{DEFAULTS_FILE.name}: ") for t, v in _read_toml(DEFAULTS_FILE).items()}


def under_user(cfg: dict, tables: dict, where: str = "") -> LoadedConfig:
    """``cfg`` with the keys of ``tables`` ({table: {key: value}}, e.g. a robot file's [controller]
    tables, checked by the schema) set where the user did not set them. Set by the user: for a
    LoadedConfig the keys of the user's file and every key added or value changed from
    defaults.toml's since (in code); for a plain dict every key present (the caller's own)."""
    if isinstance(cfg, LoadedConfig):
        defaults = _defaults_tables()
        changed = {(t, k) for t, kv in cfg.items() for k, v in kv.items()
                   if k not in defaults.get(t, {}) or defaults[t][k] != v}
        user = cfg.user_keys | changed
    else:
        user = {(t, k) for t, kv in cfg.items() for k in kv}
    out = LoadedConfig({t: dict(kv) for t, kv in cfg.items()}, user)
    for table, values in tables.items():
        for key, v in check_table(values, table, where).items():
            if (table, key) not in user:
                out.setdefault(table, {})[key] = v
    return out


def weights_from(table: dict, model: str, nx: int | None = None) -> CostWeights:
    if nx is not None:
        for key in ("P", "P_N"):
            n = len(np.atleast_1d(table[key]))
            if n != nx:
                raise ConfigError(f"[{model}] weights: {key} must have shape ({nx}, {nx}) (nx numbers), got {n}")
    try:
        return CostWeights.diagonal(table["P"], table["R"], table["P_N"], u_ref=table.get("u_ref"))
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"[{model}] weights: {exc}") from None


def model_table(model: Model, cfg: dict) -> dict:
    """The model's task (manifest) with the config's [<model>] table over it."""
    t = model.task
    table = {"u_max": t.u_max.tolist(), "P": t.P.tolist(), "R": t.R.tolist(), "P_N": t.P_N.tolist(),
             "hold_P": None if t.hold_P is None else t.hold_P.tolist(),
             "hold_enter": None if t.hold_enter is None else t.hold_enter.tolist(),
             "hold_exit": None if t.hold_exit is None else t.hold_exit.tolist(), "x0": t.x0.tolist()}
    if (t.u_min != -t.u_max).any():  # a box that is not symmetric (e.g. 0 <= T <= T_max)
        table["u_min"] = t.u_min.tolist()
    if t.u_ref.any():  # a control reference (e.g. the hover thrust)
        table["u_ref"] = t.u_ref.tolist()
    table.update(cfg.get(model.name, {}))
    return table


def make_config(robot, method, cfg: dict | None = None, *, generated_dir=None, **overrides) -> SwingupConfig:
    """A SwingupConfig for the model ``robot`` (a model name: 'pendubot', 'acrobot', 'cartpole',
    ...) from the model's task, a loaded config dict (defaults if None) and keyword overrides
    (SwingupConfig fields; None values are ignored). Two switches are not fields:
    ``estimation_enabled`` (default: [estimation] enabled; the arm's models only) and ``hold``
    (default True: the model's hold_P, if any). The paper setting reproduces the paper's
    controller: no estimation and no hold mode unless ``estimation`` / ``hold_P`` are given."""
    cfg = cfg or load_config()
    overrides = dict(overrides)
    old = sorted(k for k in overrides if k in RENAMED)
    if old:
        raise ConfigError(renamed_error(old[0]))
    estimation_enabled = overrides.pop("estimation_enabled", None)
    hold = overrides.pop("hold", None)
    robot_file = overrides.pop("robot_file", None)
    plant_robot_file = overrides.pop("plant_robot_file", None)
    constraint_flags = overrides.pop("constraints", None)
    model_estimation_flags = overrides.pop("model_estimation_flags", None)
    name = getattr(robot, "value", robot)
    from .model import ALIASES
    name = ALIASES.get(name, name)
    check_experiment(name)  # a family's model without a closed-loop experiment
    kit = kit_for(name)
    # the controller configuration the robot file asks for, under the user's file (and the flags)
    cfg = under_user(cfg, kit.controller_tables(robot_file), f"{robot_file}: [controller] ")
    from .functions import GeneratedLibraryError
    try:
        model = load_model(name, Integrator.RK4, generated_dir=generated_dir)
    except GeneratedLibraryError as exc:
        raise ConfigError(str(exc)) from None
    rt = model_table(model, cfg)
    run, t = cfg["run"], model.task
    kw = dict(model=name, method=method, weights=weights_from(rt, name, model.nx), u_max=rt["u_max"],
              u_min=rt.get("u_min"), x0=tuple(rt["x0"]))
    # [run] and [plant]: each key to its field (the schema's); absent: the task's (horizon, dt, duration)
    # or the field's default
    for table in ("run", "plant"):
        for o in table_options(table):
            if o.key in cfg.get(table, {}):
                kw[o.field] = cfg[table][o.key]
            elif o.default is TASK:
                kw[o.field] = getattr(t, o.key)
    try:
        realistic = Setting(overrides.get("setting") or Setting.REALISTIC) is Setting.REALISTIC
    except ValueError:
        raise ConfigError(f"unknown setting {overrides.get('setting')!r}; choose from realistic, paper") from None
    # the family's fields (the arm: its parameters and robot files, its online estimation)
    family = kit.configure(name, cfg, realistic=realistic, estimation_enabled=estimation_enabled,
                           robot_file=robot_file, plant_robot_file=plant_robot_file)
    me = {**cfg.get("model_estimation", {}), **(model_estimation_flags or {})}
    if me.pop("enabled", False):
        kw["model_estimation"] = model_estimation_options(model, me)
    if (hold is None or hold) and realistic and rt.get("hold_P"):
        kw.update(hold_P=tuple(rt["hold_P"]), hold_enter=tuple(rt["hold_enter"]), hold_exit=tuple(rt["hold_exit"]))
    if rt.get("restart_P") is not None:
        kw["restart_P"] = tuple(rt["restart_P"])
    kw.update(family)
    kw.update(state_bound_fields(model, {**cfg.get("constraints", {}), **(constraint_flags or {})}))
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return SwingupConfig.of(**kw)


def state_bound_fields(model: Model, table: dict) -> dict:
    """SwingupConfig's x_min, x_max, constraint_tol from a [constraints] table (x_min / x_max: tables
    {state name: value}; qd_max: |rate| <= V on the second half of a state [q; qd]; tol). One-line
    ConfigError naming the key for an unknown state or a bad value."""
    nx, names = model.nx, model.state_names
    lo, hi = np.full(nx, -np.inf), np.full(nx, np.inf)
    out = {}
    for key, arr in (("x_min", lo), ("x_max", hi)):
        vals = coerce(option(f"constraints.{key}"), table.get(key), "[constraints] ")
        for name, v in (vals or {}).items():
            if name not in names:
                raise ConfigError(f"[constraints] {key}: unknown state {name!r} of {model.name} (states: {', '.join(names)})")
            arr[names.index(name)] = v
    if table.get("qd_max") is not None:
        v = coerce(option("constraints.qd_max"), table["qd_max"], "[constraints] ")
        if nx % 2:
            raise ConfigError(f"[constraints] qd_max needs a state [q; qd] (even nx), {model.name} has nx = {nx}")
        lo[nx // 2:] = np.maximum(lo[nx // 2:], -v)
        hi[nx // 2:] = np.minimum(hi[nx // 2:], v)
    if np.isfinite(lo).any() or np.isfinite(hi).any():
        out.update(x_min=tuple(lo), x_max=tuple(hi))
    if table.get("tol") is not None:
        out["constraint_tol"] = coerce(option("constraints.tol"), table["tol"], "[constraints] ")
    if table.get("margin") is not None:
        out["constraint_margin"] = coerce(option("constraints.margin"), table["margin"], "[constraints] ")
    if table.get("unconstrained_start") is not None:
        out["unconstrained_start"] = coerce(option("constraints.unconstrained_start"), table["unconstrained_start"],
                                            "[constraints] ")
    if table.get("model") is not None:
        on = coerce(option("constraints.model"), table["model"], "[constraints] ")
        unknown = [n for n in on if n not in model.constraint_names]
        if unknown:
            raise ConfigError(f"[constraints] model: {model.name} has no constraint {', '.join(map(repr, unknown))} "
                              f"(it has {', '.join(model.constraint_names) or 'none'})")
        out["constraints_on"] = on
    return out


def model_estimation_options(model: Model, table: dict) -> ModelEstimationOptions:
    """ModelEstimationOptions from a [model_estimation] table (without ``enabled``): every key the
    schema's, the noise vectors of the model's nx; one-line ConfigError naming the key otherwise."""
    kw = {}
    for key, v in table.items():
        o = option(f"model_estimation.{key}")
        kw[key] = coerce(o, v, "[model_estimation] ", sizes={"nx": model.nx, "nu": model.nu})
    try:
        est = ModelEstimationOptions(**{k: v for k, v in kw.items() if v is not None})
        unknown = [n for n in est.identify if n not in model.param_names]
        if unknown:
            raise ValueError(f"identify: {model.name} has no parameter {', '.join(map(repr, unknown))} "
                             f"(it has {', '.join(model.param_names)})")
    except ValueError as exc:
        raise ConfigError(f"[model_estimation] {exc}") from None
    return est


# -- judging a run ---------------------------------------------------------------------------
def wrapped_error(X: np.ndarray, target: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(S, nx) errors X - target with the angle states wrapped into [-pi, pi)."""
    return wrap_angles(np.asarray(X, dtype=float) - target, angles)


def in_goal_set(X: np.ndarray, task, angles: np.ndarray) -> np.ndarray:
    return (np.abs(wrapped_error(X, task.target, angles)) < task.success_tol).all(axis=1)


def judge(t: np.ndarray, X: np.ndarray, task, angles: np.ndarray) -> dict:
    """Success, time after which the state stays in the goal set, final errors (the model's task:
    success_tol over the last success_window s)."""
    inside = in_goal_set(X, task, angles)
    window = t >= t[-1] - task.success_window - 1e-9
    success = bool(inside[window].all())
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        t_up = float(t[0])
    elif outside[-1] == len(t) - 1:
        t_up = None
    else:
        t_up = float(t[outside[-1] + 1])
    e = np.abs(wrapped_error(X[-1:], task.target, angles)[0])
    out = {"success": success, "t_upright": t_up, "final_error": e.tolist()}
    if e.size % 2 == 0:  # a mechanical state [q, qd]: configuration and velocity errors
        out.update(final_q_error=e[: e.size // 2].tolist(), final_qd_error=e[e.size // 2:].tolist())
    return out


def percentiles_ms(times_s) -> dict:
    a = np.asarray(times_s) * 1e3
    if a.size == 0:
        return {k: None for k in ("mean", "p50", "p95", "p99", "max")}
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


@dataclass(frozen=True)
class SwingupResult:
    config: SwingupConfig
    run: ClosedLoopRun
    summary: RunSummary  # what the run reports (summary.json)
    U_full: np.ndarray  # (S+1, nq) generalised forces (the arm: joint torques) per row, last row NaN
    error: str | None = None  # set when the run stopped early (non-finite measured state)
    model: Model | None = None  # the controller's model (names, task, kinematics for drawing)


def build_plant(config: SwingupConfig, plant_params=None, generated_dir=None):
    """The simulated robot of a configuration (its model kit's: the model itself by default; the
    arm's fully actuated model, where torque disturbances reach the passive joint, or MuJoCo)."""
    params = config.plant.params if plant_params is None else plant_params
    return config.kit.plant(config, params, generated_dir)


def run_swingup(config: SwingupConfig, progress: bool = False, generated_dir=None, faults=None) -> SwingupResult:
    """One closed-loop swing-up. ``faults`` (the arm's ddp_runtime.arm.faults realization:
    plant_params, measure, disturbance, delay_steps, describe()) injects mismatch, noise,
    disturbances, delay. A non-finite measured state ends the run early: the result then carries
    ``error`` and the trajectory so far (the summary says success = False)."""
    ctrl = build_controller(config, generated_dir)
    model = ctrl.model
    controller = rate_controller(config, ctrl, record=True)
    plant_params = config.plant.params if faults is None else faults.plant_params
    plant = build_plant(config, plant_params, generated_dir)
    hooks = {} if faults is None else dict(measure=faults.measure, disturbance=faults.disturbance,
                                           delay_steps=faults.delay_steps)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=config.control_steps, desc=f"{config.model} {config.method.value} {config.setting.value}",
                   unit="step", leave=False)
    error = None
    try:
        run = run_closed_loop(controller, plant, ctrl.problem.x0, config.control_steps, config.period,
                              (lambda s: bar.update(1)) if bar is not None else None, **hooks)
    except NonFiniteStateError as exc:
        run, error = exc.run, str(exc)
    finally:
        if bar is not None:
            bar.close()
        controller.close()
    S = generalized_actuation(model)
    U_full = np.full((len(run.t), S.shape[0]), np.nan)
    U_full[:-1] = run.U @ S.T
    summary = _summary_fields(config, run, model)
    summary["model_constraints"] = model_constraint_summary(ctrl.problem, run)
    summary["max_plan_violation"] = float(ctrl.mpc.max_plan_violation)  # of the state bounds, over the plans
    summary["infeasible_solves"] = int(ctrl.mpc.infeasible_solves)
    if error is not None:
        summary["success"] = False
        summary["error"] = error
    if faults is not None:
        summary["faults"] = faults.describe()
    summary["hold_steps"] = int(sum(r.holding for r in run.steps))
    summary["warm_start_rescues"] = int(ctrl.mpc.rescues)
    # the globalised start (mpc.MPCOptions.restart_seeds): stationary plans restarted from seeds
    summary["stationary_restarts"] = int(ctrl.mpc.stationary_restarts)
    summary["stationary"] = [r.as_dict() for r in ctrl.mpc.stationary_log]
    summary["pumped_replans"] = int(ctrl.mpc.pumped_replans)
    summary["estimation"] = _estimation_summary(config, ctrl.estimator)
    if isinstance(ctrl.estimator, ModelEstimator):
        summary["model_estimation"] = ctrl.estimator.summary()
    # the family's success rules (the arm: the benchmark's height rule on the simulated robot's links)
    summary.update(config.kit.extra_summary(config, run, plant_params, error))
    summary = RunSummary(**summary)
    return SwingupResult(config, run, summary, U_full, error, model)


def generalized_actuation(model: Model) -> np.ndarray:
    """(nq, nu) actuation matrix of the model's specification (identity if it states none)."""
    A = model.info.get("actuation")
    return np.eye(model.nu) if A is None else np.array(A, dtype=float)


def _estimation_summary(config: SwingupConfig, estimator) -> dict:
    """What the estimators did in one run (for summary.json): those fed every control period, or
    the family's own (its kit's estimation_summary: the arm's online estimation); any model's
    ModelEstimator reports under "model_estimation"."""
    if estimator is None or isinstance(estimator, ModelEstimator):
        return {"enabled": False}
    if config.estimators.active:  # the estimators fed every control period (factory.period_estimator)
        return {"enabled": False, "period_estimators": [type(p).__name__ for p in estimator.parts],
                "vel_filter_tau": config.estimators.vel_filter_tau, "filter_plan": config.estimators.filter_plan,
                "observer_gain": config.estimators.observer_gain,
                "observer_q_gain": config.estimators.observer_q_gain, "delay_max_steps": config.estimators.delay_max_steps,
                "delay_estimate": int(estimator.parts[0].d) if config.estimators.delay_max_steps > 0 else None}
    return config.kit.estimation_summary(config, estimator)


def model_constraint_summary(problem, run: ClosedLoopRun) -> dict | None:
    """The model's own inequalities held in the run (None: none): their names and the largest
    violation of each by the plant's trajectory (g at every period's state and applied control,
    h at the last state; each in its unit, 0 inside)."""
    m = problem.model
    g_on, h_on = problem.switches
    if not (g_on.any() or h_on.any()):
        return None
    out = {"on": [], "max_violation": {}}
    G = m.path_g_along(run.X, run.U, problem.params)  # (S, ng)
    for j, c in enumerate(m.path_constraints):
        if g_on[j]:
            out["on"].append(c["name"])
            out["max_violation"][c["name"]] = float(max(G[:, j].max(initial=0.0), 0.0))
    for j, c in enumerate(m.terminal_constraints):
        if h_on[j]:
            out["on"].append(c["name"])
            out["max_violation"][c["name"]] = float(max(m.terminal_h(run.X[-1], problem.params)[j], 0.0))
    return out


def state_bound_summary(config: SwingupConfig, run: ClosedLoopRun, model: Model) -> dict:
    """x_min, x_max (None without bounds) and the largest violation of them by the plant's state over
    the run, max_state_violation (states' units; 0 inside), per bounded state as well."""
    sb = config.constraints.state_bounds(model.nx)
    if sb is None:
        return {"x_min": None, "x_max": None, "max_state_violation": None}
    excess = np.maximum(np.maximum(sb.x_min - run.X, run.X - sb.x_max), 0.0)
    named = {n: float(excess[:, i].max()) for i, n in enumerate(model.state_names)
             if np.isfinite(sb.x_min[i]) or np.isfinite(sb.x_max[i])}
    as_list = lambda a: [float(v) if np.isfinite(v) else str(v) for v in a]  # noqa: E731  (JSON has no inf)
    return {"x_min": as_list(sb.x_min), "x_max": as_list(sb.x_max), "max_state_violation": float(excess.max()),
            "state_violation": named}


def summarize(config: SwingupConfig, run: ClosedLoopRun, model: Model, **extra) -> RunSummary:
    """The RunSummary of a run (ddp_runtime.results), ``extra`` giving the fields that only
    run_swingup knows (max_plan_violation, infeasible_solves, hold_steps, warm_start_rescues,
    estimation; defaults 0 / {"enabled": False})."""
    fields_ = _summary_fields(config, run, model)
    fields_.update(dict(max_plan_violation=0.0, infeasible_solves=0, hold_steps=0, warm_start_rescues=0,
                        estimation={"enabled": False}), **extra)
    return RunSummary(**fields_)


def _summary_fields(config: SwingupConfig, run: ClosedLoopRun, model: Model) -> dict:
    """The RunSummary fields that the run, its configuration and the model give."""
    b = config.bounds
    constrained = config.method is not InputMode.NONE
    violations = int(((run.U < b.u_min) | (run.U > b.u_max)).any(axis=1).sum()) if len(run.U) else 0
    replans = [r for r in run.steps if r.replan]
    step_times = [r.solve_s for r in replans[1:]]
    policy_times = [r.solve_s for r in run.steps if not r.replan]
    iters = np.array([r.iterations for r in replans[1:]]) if len(replans) > 1 else np.zeros(1)
    out = {"model": config.model, "robot": config.model, "method": config.method.value,
           "setting": config.setting.value, "controller_integrator": config.integrator.value,
           "plant": "mujoco" if config.plant.sim is PlantSim.MUJOCO else config.plant_kind.value}
    out.update(judge(run.t, run.X, model.task, model.angles))
    out.update({
        "max_abs_u": float(np.abs(run.U).max()) if len(run.U) else 0.0,
        "bound_violations": violations,
        "constrained": constrained,
        **state_bound_summary(config, run, model),
        "steps": len(run.steps),
        "sim_s": float(run.t[-1]),
        "wall_s": float(run.wall_s),
        "realtime_factor": float(run.t[-1] / run.wall_s) if run.wall_s > 0 else None,
        "first_solve_s": float(run.steps[0].solve_s) if run.steps else None,
        "first_solve_iterations": int(run.first_solve.iterations) if run.first_solve else 0,
        "first_solve_stop": run.first_solve.stop_reason.value if run.first_solve and not run.steps[0].fallback
        else "failed",
        "fallbacks": int(sum(r.fallback for r in run.steps)),
        "nonfinite_controls": int(sum(r.nonfinite for r in run.steps)),
        "step_ms": percentiles_ms(step_times),
        "iterations_per_step": {"mean": float(iters.mean()), "max": int(iters.max())},
        "weights": {"P": np.diag(config.weights.P).tolist(), "R": np.diag(config.weights.R).tolist(),
                    "P_N": np.diag(config.weights.P_N).tolist()},
        "u_max": config.u_max, "u_min": config.u_min, "horizon": config.horizon, "dt": config.dt, "duration": config.duration,
        "first_iterations": config.mpc.first_iterations, "step_iterations": config.mpc.step_iterations,
        "second_order": config.solver.second_order, "backend": config.solver.backend.value,
        "control_dt": config.period, "replan_every": config.rate.replan_every,
        "plan_interpolation": config.rate.plan_interpolation.value, "replans": len(replans),
        "friction_step": config.friction_step.value,
        "policy_us": {k: (None if v is None else v * 1e3) for k, v in percentiles_ms(policy_times).items()},
        "latency": config.rate.latency.describe(), "planner": config.rate.planner.value,
    })
    if run.calls is not None:
        # each kind of call's wall time (p50, p99, max in ms) and its overruns of the control period;
        # the first plan ("first") is computed before the robot moves and is not among the replans
        out["calls"] = run.calls
        if config.rate.planner is Planner.THREAD:
            # the replan records are the calls that started a solve: its iterations, fallbacks and
            # times are the worker's (calls.solve)
            out["iterations_per_step"] = run.calls.get("solve_iterations", out["iterations_per_step"])
            out["fallbacks"] += int(run.calls.get("solve_fallbacks", 0))
            out["late_periods"] = int(run.late_periods)
    if run.plans is not None and len(run.plans.get("replan_steps", ())) and config.control_ratio > 1:
        out["plan_gap"] = plan_gap(run)
    return out


def plan_gap(run: ClosedLoopRun) -> dict:
    """|x - x_plan| over the control periods between replans (the policy's periods): per state
    mean, p95 and max (in the states' units), and over the state norm."""
    P = run.plans
    steps = P["replan_steps"]
    n_ref = P["plan_xref"].shape[1]
    E = []
    if "swap_steps" in P:  # a latency or the thread planner: plan r is followed from its swap, indexed from its origin
        swaps = P["swap_steps"]
        order = [r for r in np.argsort(swaps, kind="stable") if swaps[r] >= 0]
        S = len(P["policy_x"])
        for a, r in enumerate(order):
            k1 = swaps[order[a + 1]] if a + 1 < len(order) else S
            for k in range(max(swaps[r], steps[r] + 1), min(k1, steps[r] + n_ref, S)):
                E.append(P["policy_x"][k] - P["plan_xref"][r, k - steps[r]])
    for r, k0 in enumerate(steps if "swap_steps" not in P else ()):
        k1 = steps[r + 1] if r + 1 < len(steps) else len(P["policy_x"])
        for k in range(k0 + 1, min(k1, k0 + n_ref, len(P["policy_x"]))):
            E.append(P["policy_x"][k] - P["plan_xref"][r, k - k0])
    E = np.abs(np.array(E)) if E else np.zeros((0, run.X.shape[1]))
    if not len(E) or not np.isfinite(E).all():
        E = E[np.isfinite(E).all(axis=1)] if len(E) else E
    if not len(E):
        return {}
    norm = np.linalg.norm(E, axis=1)
    return {"mean": E.mean(axis=0).tolist(), "p95": np.percentile(E, 95, axis=0).tolist(),
            "max": E.max(axis=0).tolist(), "norm_mean": float(norm.mean()), "norm_p95": float(np.percentile(norm, 95)),
            "norm_max": float(norm.max())}


def run_curves(result: SwingupResult, plotting):
    """The plotting.RunCurves (e.g. the arm's, arm.plotting) of a result, the bounds drawn on the
    actuated coordinates (the model's actuation; none for mode none)."""
    cfg = result.config
    S = generalized_actuation(result.model)
    lo, hi = np.full(S.shape[0], -np.inf), np.full(S.shape[0], np.inf)
    if cfg.method is not InputMode.NONE:
        act = np.flatnonzero(S.any(axis=1))
        lo[act], hi[act] = cfg.bounds.u_min, cfg.bounds.u_max
    return plotting.RunCurves(METHOD_LABELS[cfg.method], result.run.t, result.run.X, result.U_full, lo, hi,
                              result.summary.success)


def trajectory_columns(model: Model, n_forces: int) -> list[str]:
    """CSV columns: t, the state names, then u1..u_nq (generalised forces: the arm's joint torques)."""
    return ["t", *model.state_names, *[f"u{j + 1}" for j in range(n_forces)]]


def save_run(result: SwingupResult, out_dir, figures: bool = True) -> Path:
    """summary.json, trajectory.npz (t, X, U = generalised forces (S+1, nq), controls (S, nu)) and
    trajectory.csv (t, states, u1..u_nq; one row per control step, the last row's forces NaN),
    and (figures=True) figure.png (states and controls against time), and where the model has
    kinematics frames.png and an animation (the arm: arm.gif, others: animation.gif)."""
    out = ensure_dir(out_dir)
    run, model, cfg = result.run, result.model, result.config
    rows = np.column_stack([run.t, run.X, result.U_full])
    write_npz(out / "trajectory.npz", t=run.t, X=run.X, U=result.U_full, controls=run.U,
              solve_s=np.array([r.solve_s for r in run.steps]),
              iterations=np.array([r.iterations for r in run.steps]), **(run.plans or {}))
    write_csv(out / "trajectory.csv", trajectory_columns(model, result.U_full.shape[1]), rows)
    if figures:
        from . import plots  # plotting stays out of the solver's import graph
        title = f"{cfg.model}, {METHOD_LABELS[cfg.method]}, {cfg.setting.value} setting"
        info = model.info
        b = None if cfg.method is InputMode.NONE else cfg.bounds
        plots.plot_run(run.t, run.X, run.U, out / "figure.png", state_names=model.state_names,
                       control_names=[c["name"] for c in info["controls"]],
                       state_units=[st["unit"] for st in info["states"]],
                       control_units=[c["unit"] for c in info["controls"]],
                       u_min=None if b is None else b.u_min, u_max=None if b is None else b.u_max,
                       title=title, success=result.summary.success)
        cfg.kit.draw(result, out, title)  # the family's drawings (the arm's; else the linkage's, if any)
    write_json(out / "summary.json", result.summary)
    return out
