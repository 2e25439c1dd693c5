"""A run's options composed of groups (issue 23, item 1: "composed, not copied").

A ddp_runtime.experiments.SwingupConfig holds the task (model, weights, box, start, horizon,
knots, duration) and one frozen group per part of the controller and the plant:

  solver       SolverGroup       the DDP method, backend and per-solve time budget (-> types.SolverOptions)
  mpc          MPCGroup          iteration caps, warm start, cold solve, hold mode, restarts (-> mpc.MPCOptions)
  rate         RateGroup         control period, replans, the policy between them, latency, planner,
                                 gaps and whole turns (-> controller.Controller's keywords)
  estimators   EstimatorsGroup   the estimators fed every control period (-> factory.period_estimator)
  plant        PlantGroup        the simulated robot (its parameters, builtin or MuJoCo, substeps)
  constraints  ConstraintsGroup  state bounds and the model's own inequalities (-> problem, ALOptions)

Each group field is an option of ddp_runtime.options_schema (its ``field``, the make_config
keyword and the flag's destination), declared there once: its default and its validation (the
schema's ``coerce``, the one validator, one-line ConfigError naming the field) come from the schema.
``FIELD_PATHS`` (the schema's PLACES) maps each keyword to its place, (group, attribute); ``route`` splits flat keywords
(a config file's keys, flags, make_config's overrides) into the groups. The schema's options that
are not in a group are SwingupConfig fields of their own (the task) or make_config switches.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .options_schema import OPTIONS, PLACES, ConfigError, PlantSim, coerce, default, to_enum, where  # noqa: F401  (where: re-exported)
from .types import Backend, SolverOptions, StateBounds


def _validate(group) -> None:
    """Each field of ``group`` that is a schema option: its type, range and choices (coerce; an ENUM
    becomes its Enum), the message naming the field."""
    for f in fields(group):
        o = _OPTION_OF.get((type(group).GROUP, f.name))
        if o is None:
            continue
        v = getattr(group, f.name)
        v = to_enum(o, v, name=o.field) if o.enum and v is not None else coerce(o, v, name=o.field)
        object.__setattr__(group, f.name, v)


@dataclass(frozen=True)
class SolverGroup:
    """The DDP method of every solve (full DDP or iLQR), the backend, and the time budget (s) of
    each replan's solve (None: the iteration caps only)."""

    GROUP = "solver"
    second_order: bool = default("second_order")
    backend: Backend = Backend(default("backend"))
    time_budget_s: float | None = default("time_budget")

    def __post_init__(self):
        _validate(self)

    def options(self, input_mode) -> SolverOptions:
        """The solver's options for ``input_mode`` (the run's method)."""
        return SolverOptions(input_mode=input_mode, second_order=self.second_order, backend=self.backend,
                             time_budget_s=self.time_budget_s)


@dataclass(frozen=True)
class MPCGroup:
    """The receding horizon: iteration caps (first, cold solve; per replan), the replans' method,
    the warm start and its rescue, the cold solve's multistart, the hold mode (stage weight hold_P
    (nx,), tolerances hold_enter / hold_exit (nx,) in the states' units; None: no hold mode), the
    compensated actuation delay (control periods) and the globalised start's restart seeds."""

    GROUP = "mpc"
    first_iterations: int = default("first_iterations")
    step_iterations: int = default("step_iterations")
    ilqr_replans: bool = default("ilqr_replans")
    warm_start_choice: bool = default("warm_start_choice")
    terminal_slide: bool = default("terminal_slide")
    compensate_delay: int = default("compensate_delay")
    hold_P: tuple | None = None
    hold_enter: tuple | None = None
    hold_exit: tuple | None = None
    restart_P: tuple | None = None
    warm_start_rescue: float = default("warm_start_rescue")
    rescue_iterations: int = default("rescue_iterations")
    rescue_scales: tuple = default("rescue_scales")
    cold_multistart: bool = default("cold_multistart")
    keep_failed_cold_plan: bool = default("keep_failed_cold_plan")
    restart_multistart: bool = default("restart_multistart")
    restart_candidates: int = default("restart_candidates")
    restart_candidates_beside: bool = default("restart_candidates_beside")
    ilqr_candidates: bool = default("ilqr_candidates")
    restart_candidate_rank: str = default("restart_candidate_rank")
    plan_library: str | None = default("plan_library")
    restart_seeds: int = default("restart_seeds")
    energy_pump: bool = default("energy_pump")

    def __post_init__(self):
        _validate(self)

    def check(self, nx: int) -> None:
        """The hold mode's sizes (nx states) and MPCOptions' own cross-checks (hold mode against
        terminal_slide, tolerances per state, the rescue's scales); ConfigError (one line)."""
        for name in ("hold_P", "restart_P"):
            w = getattr(self, name)
            if w is not None and len(w) != nx:
                raise ConfigError(f"{name} must have {nx} entries (one per state), got {w!r}")
        try:
            o = self.options(replan_every=1, rescue_gain=((0.0,),) if self.warm_start_rescue else None)
        except (TypeError, ValueError) as exc:
            raise ConfigError(str(exc)) from None
        object.__setattr__(self, "rescue_scales", o.rescue_scales)

    def options(self, replan_every: int, rescue_gain=None, constraints=None):
        """The mpc.MPCOptions of the group; replan_every (knots, the rate's), rescue_gain (nu, nx)
        (the factory's LQR gain at the target; needed with warm_start_rescue > 0), constraints: a
        constrained.ALOptions (None: its defaults)."""
        from .constrained import ALOptions
        from .mpc import MPCOptions
        return MPCOptions(first_iterations=self.first_iterations, step_iterations=self.step_iterations,
                          terminal_slide=self.terminal_slide, hold_P=self.hold_P, hold_enter=self.hold_enter,
                          hold_exit=self.hold_exit, restart_P=self.restart_P, compensate_delay=self.compensate_delay,
                          replan_every=replan_every, rescue_ratio=self.warm_start_rescue, rescue_gain=rescue_gain,
                          rescue_iterations=self.rescue_iterations, rescue_scales=self.rescue_scales,
                          cold_multistart=self.cold_multistart, keep_failed_cold_plan=self.keep_failed_cold_plan,
                          constraints=ALOptions() if constraints is None else constraints,
                          restart_seeds=self.restart_seeds, ilqr_replans=self.ilqr_replans,
                          warm_start_choice=self.warm_start_choice, restart_multistart=self.restart_multistart,
                          restart_candidates=self.restart_candidates,
                          restart_candidates_beside=self.restart_candidates_beside,
                          ilqr_candidates=self.ilqr_candidates,
                          restart_candidate_rank=self.restart_candidate_rank,
                          plan_library=self.plan_library, energy_pump=self.energy_pump)


@dataclass(frozen=True)
class RateGroup:
    """The control rate apart from the knot spacing (ddp_runtime.controller.Controller): control
    period control_dt (s; None: dt), knots between replans, x_plan between knots, the compute time
    charged (latency), the planner, the policy between replans (ff_interp, between), a restart after
    a gap of more than cold_gap s in the calls, whole turns taken off the angles (wrap_on_start,
    rewrap in rad)."""

    GROUP = "rate"
    control_dt: float | None = None
    replan_every: int = default("replan_every")
    plan_interpolation: object = default("plan_interpolation")
    latency: object = default("latency")
    planner: object = default("planner")
    ff_interp: bool = default("ff_interp")
    between: object = default("between")
    cold_gap: float | None = default("cold_gap")
    wrap_on_start: bool = default("wrap_on_start")
    rewrap: float | None = default("rewrap")

    def __post_init__(self):
        _validate(self)

    def controller_kwargs(self) -> dict:
        """The keywords of controller.Controller (after its mpc)."""
        return dict(control_dt=self.control_dt, replan_every=self.replan_every, interpolation=self.plan_interpolation,
                    latency=self.latency, planner=self.planner, ff_interp=self.ff_interp, between=self.between,
                    cold_gap=self.cold_gap, wrap_on_start=self.wrap_on_start, rewrap=self.rewrap)


@dataclass(frozen=True)
class EstimatorsGroup:
    """The estimators fed every control period (ddp_runtime/estimators.py, delay.py), in place of a
    family's online estimation, with control_dt < dt: a first-order velocity filter (time constant
    s; 0: off; filter_plan: the plans start from the filtered velocities too) or the model-based
    velocity observer (gain in (0, 1], 0: off; q_gain weighs the position innovation), after an
    online estimate of a measurement delay of up to delay_max_steps control periods (0: off)."""

    GROUP = "estimators"
    vel_filter_tau: float = default("vel_filter_tau")
    filter_plan: bool = default("filter_plan")
    observer_gain: float = default("observer_gain")
    observer_q_gain: float = default("observer_q_gain")
    delay_max_steps: int = default("delay_max_steps")

    def __post_init__(self):
        _validate(self)
        if self.vel_filter_tau > 0 and self.observer_gain > 0:
            raise ConfigError("vel_filter_tau and observer_gain both estimate the velocities: choose one")

    @property
    def active(self) -> bool:
        """Some estimator is configured (filter, observer, delay estimate)."""
        return self.vel_filter_tau > 0 or self.observer_gain > 0 or self.delay_max_steps > 0


@dataclass(frozen=True)
class PlantGroup:
    """The simulated robot: its parameters (the model's parameter type; None: the model's
    defaults), the builtin RK4 plant (substeps per control period) or MuJoCo (from the parameters,
    or the user's MJCF file with its joint / actuator names)."""

    GROUP = "plant"
    params: object = None
    sim: PlantSim = PlantSim(default("plant"))
    substeps: int = default("substeps")
    mjcf: str | None = None
    mjcf_joints: tuple = default("mjcf_joints")
    mjcf_actuators: tuple = default("mjcf_actuators")

    def __post_init__(self):
        _validate(self)
        if self.mjcf is not None and self.sim is not PlantSim.MUJOCO:
            raise ConfigError("an MJCF file needs the MuJoCo plant (--plant mujoco)")


@dataclass(frozen=True)
class ConstraintsGroup:
    """State bounds held by the DDP (constrained.py; [constraints]): x_min, x_max (nx,) each in the
    states' units (+-inf: none; None: no bounds), the plans' margin inside them, the augmented-
    Lagrangian loop's tolerance and unconstrained start, and the model's own inequalities held
    (names; None: those the model enables by default)."""

    GROUP = "constraints"
    x_min: tuple | None = None
    x_max: tuple | None = None
    tol: float = default("constraints.tol")
    margin: float = default("constraints.margin")
    unconstrained_start: bool = default("constraints.unconstrained_start")
    model: tuple | None = None

    def __post_init__(self):
        _validate(self)

    def check_size(self, nx: int) -> None:
        """x_min / x_max: nx numbers each (ConfigError naming the key otherwise), stored as tuples."""
        for key in ("x_min", "x_max"):
            v = getattr(self, key)
            if v is None:
                continue
            try:
                arr = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                arr = np.array([])
            if arr.shape != (nx,) or np.isnan(arr).any():
                raise ConfigError(f"{key} must be {nx} numbers (one per state, +-inf: none), got {v!r}")
            object.__setattr__(self, key, tuple(float(a) for a in arr))

    def state_bounds(self, nx: int) -> StateBounds | None:
        """The state bounds (None: none)."""
        if self.x_min is None and self.x_max is None:
            return None
        lo = np.full(nx, -np.inf) if self.x_min is None else np.asarray(self.x_min, dtype=float)
        hi = np.full(nx, np.inf) if self.x_max is None else np.asarray(self.x_max, dtype=float)
        try:
            return StateBounds(lo, hi)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def planned_state_bounds(self, nx: int) -> StateBounds | None:
        """The bounds the plans hold: state_bounds tightened by margin (None: none)."""
        sb = self.state_bounds(nx)
        if sb is None or self.margin == 0:
            return sb
        try:
            return StateBounds(sb.x_min + self.margin, sb.x_max - self.margin)
        except ValueError:
            raise ConfigError(f"[constraints] margin {self.margin:g} leaves no room between some state's "
                              f"bounds (x_min = {sb.x_min.tolist()}, x_max = {sb.x_max.tolist()})") from None

    def al_options(self):
        """The augmented-Lagrangian loop's options (constrained.ALOptions)."""
        from .constrained import ALOptions
        return ALOptions(tol=self.tol, unconstrained_start=self.unconstrained_start)


GROUPS = {g.GROUP: g for g in (SolverGroup, MPCGroup, RateGroup, EstimatorsGroup, PlantGroup, ConstraintsGroup)}

#: make_config keyword (the schema's ``field``) -> (group, attribute), declared by the schema
#: (options_schema.PLACES); a keyword not here is a SwingupConfig field of its own (the task) or a
#: make_config switch. tests/test_run_options.py checks it against the groups' fields.
FIELD_PATHS = PLACES

#: (numbers and state tables are checked where their sizes are known: MPCOptions, check_size)
_OPTION_OF = {FIELD_PATHS[o.field]: o for o in OPTIONS
              if o.field in FIELD_PATHS and o.kind.value not in ("numbers", "states")}


def route(flat: dict) -> tuple[dict, dict]:
    """Flat keywords (make_config's: the schema's fields) split into (the keywords that are not in a
    group, {group: {attribute: value}})."""
    rest, groups = {}, {}
    for k, v in flat.items():
        if k in FIELD_PATHS:
            g, a = FIELD_PATHS[k]
            groups.setdefault(g, {})[a] = v
        else:
            rest[k] = v
    return rest, groups


def build_groups(grouped: dict) -> dict:
    """{group: its dataclass} from route's {group: {attribute: value}} (absent: the defaults)."""
    return {name: cls(**grouped.get(name, {})) for name, cls in GROUPS.items()}

