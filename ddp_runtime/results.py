"""What a run, a campaign and a benchmark score report (issue 23, item 2): frozen dataclasses with a
schema version, ``to_json()`` (a JSON-ready dict, the keys of the files) and ``from_json(d)``.

  RunSummary        one closed-loop swing-up (experiments.run_swingup; summary.json, results.json)
  CampaignRun       one seeded run of a robustness campaign (robustness.run_one; robustness.json "per_run")
  CampaignResult    a robustness campaign: header, aggregate and per-run records (robustness.json)
  PerformanceScore  RealAIGym performance v2: per-criterion values, their terms and the score (scores.json)
  GlobalScore       RealAIGym global v3: uptime and score (scores.json)
  RobustnessScore   RealAIGym robustness v2: per-test scores and the overall one (scores.json)
  HardwareScore     the simulated ICRA 2025 hardware stage: best / mean uptime score over seeds (scores.json)
  load_score(d)     the benchmark score type of a scores.json dict (by its "benchmark")

Every top-level type has ``SCHEMA_VERSION`` (an int); ``to_json()`` gives {"schema_version": N, ...the
fields in the order of the files}; ``from_json(d)`` validates and rebuilds, so that
``T.from_json(x.to_json()) == x``. A dict without "schema_version" (a file written before the version
was recorded) is read as version 0, whose keys are those of version 1; any other version, a missing
key, an unknown key or a value of the wrong type is a one-line ValueError naming it. Keys that a
file has only in some runs (e.g. "height_rule" for the arm, "error" after a non-finite state) are
the fields listed in a type's ``OPTIONAL``: None there means "not in the file". Parts whose content
is open (the latency report "calls", the fault realization "faults", the estimation's record) stay
plain dicts. This module sits low in the import graph: it imports enums only.
"""
from __future__ import annotations

import math
import types as _pytypes
from dataclasses import dataclass, field, fields, is_dataclass
from enum import Enum
from typing import Any, ClassVar, Union, get_args, get_origin, get_type_hints

from .arm.params import FrictionStep
from .latency import Planner
from .types import Backend, InputMode, Integrator, PlanInterpolation, Setting, StopReason

#: the version the types of this module write; from_json also reads version 0 (files without it)
READABLE_VERSIONS = (0, 1)


class PlantName(str, Enum):
    """The simulated robot a run reports ("plant"): the true physics (RK4 substeps), the paper's
    Euler model, or MuJoCo (the arm)."""

    TRUE = "true"
    EULER = "euler"
    MUJOCO = "mujoco"


class Benchmark(str, Enum):
    """The RealAIGym leaderboard a score belongs to."""

    PERFORMANCE = "performance"
    ROBUSTNESS = "robustness"
    GLOBAL = "global"
    HARDWARE = "hardware"


# -- the codec ---------------------------------------------------------------------------------
def _plain(v):
    """A deep copy of v in JSON's own types (dict with str keys, list, str, int, float, bool, None);
    enums as their values, numpy scalars and arrays as Python numbers and lists. Floats are kept
    as they are (non-finite too: io.write_json writes those as null)."""
    if isinstance(v, _Record):
        return v._to_dict()
    if isinstance(v, Enum):
        return v.value
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "tolist") and callable(v.tolist):  # numpy arrays and scalars
        return _plain(v.tolist())
    return v


def _inf_to_str(v):
    """(nx,) state bounds -> JSON: finite entries as numbers, +-inf as the strings "inf" / "-inf"."""
    if v is None:
        return None
    return [x if isinstance(x, str) else float(x) if math.isfinite(x) else str(float(x)) for x in v]


def _inf_from_str(v, key):
    if v is None:
        return None
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"{key}: expected a list of numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, str) and x in ("inf", "-inf"):
            out.append(float(x))
        elif isinstance(x, (int, float)) and not isinstance(x, bool):
            out.append(x)
        else:
            raise ValueError(f"{key}[{i}]: expected a number or 'inf' / '-inf', got {x!r}")
    return tuple(out)


#: field metadata for the state bounds' encoding (JSON has no infinity)
INF_AS_STR = {"encode": _inf_to_str, "decode": _inf_from_str}


def _decode(tp, v, key: str):
    """v (JSON data) as the annotation tp; ValueError naming ``key`` otherwise."""
    if tp is Any:
        return _plain(v)
    origin, args = get_origin(tp), get_args(tp)
    if origin is Union or origin is _pytypes.UnionType:
        if v is None:
            if type(None) in args:
                return None
            raise ValueError(f"{key}: null is not allowed")
        opts = [a for a in args if a is not type(None)]
        if isinstance(v, (list, tuple)):
            opts = [a for a in opts if get_origin(a) in (tuple, list)]
        elif isinstance(v, dict) or is_dataclass(v):
            opts = [a for a in opts if a is dict or get_origin(a) is dict or is_dataclass(a)]
        else:
            opts = [a for a in opts if get_origin(a) not in (tuple, list, dict) and a is not dict
                    and not is_dataclass(a)]
        err = ValueError(f"{key}: unexpected value {v!r}")
        for a in opts:
            try:
                return _decode(a, v, key)
            except ValueError as exc:
                err = exc
        raise err
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return tp(v)
        except ValueError:
            raise ValueError(f"{key}: unknown value {v!r}; expected one of "
                             f"{', '.join(m.value for m in tp)}") from None
    if isinstance(tp, type) and issubclass(tp, _Record):
        if isinstance(v, tp):
            v = v._to_dict()
        return tp._from_dict(v, key)
    if origin in (tuple, list):
        if not isinstance(v, (list, tuple)):
            raise ValueError(f"{key}: expected a list, got {v!r}")
        elem = args[0] if args else Any
        return tuple(_decode(elem, x, f"{key}[{i}]") for i, x in enumerate(v))
    if tp is dict or origin is dict:
        if not isinstance(v, dict):
            raise ValueError(f"{key}: expected an object, got {v!r}")
        return _plain(v)
    if tp is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{key}: expected true or false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{key}: expected an integer, got {v!r}")
        return v
    if tp is float:  # an integral JSON number stays an int: the same value, the same text
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{key}: expected a number, got {v!r}")
        return v
    if tp is str:
        if not isinstance(v, str):
            raise ValueError(f"{key}: expected a string, got {v!r}")
        return v
    return v


class _Record:
    """Field-wise JSON codec of a frozen, keyword-only dataclass: fields in the files' key order;
    the names in OPTIONAL are left out of the JSON when None (and read as None when absent). On
    construction every field is normalised to its type (lists to tuples, strings to enums, dicts to
    the nested types), so a value built by a producer equals its own round trip."""

    OPTIONAL: ClassVar[frozenset] = frozenset()

    def __post_init__(self):
        hints = get_type_hints(type(self))
        for f in fields(self):
            v = getattr(self, f.name)
            codec = f.metadata.get("codec")
            if codec is not None:
                v = codec["decode"](codec["encode"](v), f.name)
            else:
                v = _decode(hints[f.name], _plain(v), f"{type(self).__name__}.{f.name}")
            object.__setattr__(self, f.name, v)

    def to_json(self) -> dict:
        """The JSON-ready dict (keys in the files' order)."""
        return self._to_dict()

    @classmethod
    def from_json(cls, d):
        """The value of a dict written by to_json; a one-line ValueError naming a bad key."""
        return cls._from_dict(d, cls.__name__)

    def _to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in self.OPTIONAL:
                continue
            codec = f.metadata.get("codec")
            out[f.name] = codec["encode"](v) if codec is not None else _plain(v)
        return out

    @classmethod
    def _from_dict(cls, d, where: str):
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        hints = get_type_hints(cls)
        names = [f.name for f in fields(cls)]
        unknown = [k for k in d if k not in names]
        if unknown:
            raise ValueError(f"{where}: unknown key {unknown[0]!r}")
        kw = {}
        for f in fields(cls):
            key = f"{where}.{f.name}"
            if f.name not in d:
                if f.name in cls.OPTIONAL:
                    kw[f.name] = None
                    continue
                raise ValueError(f"{where}: missing key {f.name!r}")
            codec = f.metadata.get("codec")
            v = d[f.name]
            kw[f.name] = codec["decode"](v, key) if codec is not None else _decode(hints[f.name], v, key)
        return cls(**kw)


class _Versioned(_Record):
    """A top-level result: to_json() / from_json() with the schema version."""

    SCHEMA_VERSION: ClassVar[int] = 1

    def to_json(self) -> dict:
        """The JSON-ready dict of the files: {"schema_version": SCHEMA_VERSION, ...fields}."""
        return {"schema_version": self.SCHEMA_VERSION, **self._to_dict()}

    @classmethod
    def from_json(cls, d):
        """The result of a dict written by to_json (or an older file without "schema_version":
        version 0, the same keys); a one-line ValueError naming the bad key or version."""
        name = cls.__name__
        if not isinstance(d, dict):
            raise ValueError(f"{name}: expected a JSON object, got {type(d).__name__}")
        d = dict(d)
        version = d.pop("schema_version", 0)
        if isinstance(version, bool) or version not in READABLE_VERSIONS:
            raise ValueError(f"{name}: unknown schema_version {version!r} (this version reads "
                             f"{', '.join(map(str, READABLE_VERSIONS))})")
        return cls._from_dict(d, name)


# -- parts -------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Percentiles(_Record):
    """Mean, p50, p95, p99 and max of a set of times (the unit is the field's: step_ms in ms,
    policy_us in us); all None when there were none."""

    mean: float | None
    p50: float | None
    p95: float | None
    p99: float | None
    max: float | None


@dataclass(frozen=True, kw_only=True)
class IterationStats(_Record):
    """DDP iterations per replan (the first solve excluded): mean and max."""

    mean: float
    max: int


@dataclass(frozen=True, kw_only=True)
class Weights(_Record):
    """The cost weights' diagonals: stage P (nx,), control R (nu,), terminal P_N (nx,)."""

    P: tuple[float, ...]
    R: tuple[float, ...]
    P_N: tuple[float, ...]


@dataclass(frozen=True, kw_only=True)
class HeightRule(_Record):
    """The public benchmark's success rule on the arm (ddp_runtime.arm.height_rule): success, the
    swing-up time t_swingup (s; None: fails) and the height of the line line_m (m)."""

    success: bool
    t_swingup: float | None
    line_m: float


@dataclass(frozen=True, kw_only=True)
class PlanGap(_Record):
    """|x - x_plan| over the control periods between replans: per state mean, p95, max (the states'
    units) and the same of the state norm; every field None (the JSON {}) when no period was finite."""

    OPTIONAL: ClassVar[frozenset] = frozenset({"mean", "p95", "max", "norm_mean", "norm_p95", "norm_max"})
    mean: tuple[float, ...] | None = None
    p95: tuple[float, ...] | None = None
    max: tuple[float, ...] | None = None
    norm_mean: float | None = None
    norm_p95: float | None = None
    norm_max: float | None = None


@dataclass(frozen=True, kw_only=True)
class Distribution(_Record):
    """n, min, p25, p50, p75, max, mean of a campaign's finite values (ddp_runtime.stats.distribution;
    None entries when there are none)."""

    n: int
    min: float | None
    p25: float | None
    p50: float | None
    p75: float | None
    max: float | None
    mean: float | None


@dataclass(frozen=True, kw_only=True)
class RunStepTimes(_Record):
    """A campaign run's replan times p50, p99 (ms; None without replans or for a crashed run)."""

    p50: float | None
    p99: float | None


@dataclass(frozen=True, kw_only=True)
class HeightRuleAggregate(_Record):
    """The benchmark's rule over a campaign's runs that report it (the arm's)."""

    runs: int
    successes: int
    success_rate: float
    success_rate_ci95: tuple[float, float]
    line_m: float  # m
    t_swingup: Distribution  # s, over the runs that pass


# -- a run -------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class RunSummary(_Versioned):
    """One closed-loop swing-up (experiments.run_swingup; summary.json). Units: s, rad, rad/s, N m
    (or N), the states' units for state figures; step_ms in ms, policy_us in us."""

    SCHEMA_VERSION: ClassVar[int] = 1
    OPTIONAL: ClassVar[frozenset] = frozenset({
        "final_q_error", "final_qd_error", "state_violation", "calls", "late_periods", "plan_gap", "error",
        "faults", "height_rule", "model_estimation", "model_constraints", "stationary_restarts", "stationary",
        "family"})

    model: str  # the generated model's name
    robot: str  # the same (kept for the arm's --robot)
    method: InputMode  # input-constraint handling
    setting: Setting
    controller_integrator: Integrator  # the controller model's discretization
    plant: PlantName  # the simulated robot
    success: bool  # the model's task rule (False when the run stopped early)
    t_upright: float | None  # s: from then on the state stays in the goal set; None: it does not
    final_error: tuple[float, ...]  # |x - x*| at the end, angles wrapped (states' units)
    final_q_error: tuple[float, ...] | None = None  # its configuration half (mechanical states [q, qd])
    final_qd_error: tuple[float, ...] | None = None  # its velocity half
    max_abs_u: float  # N m / N, largest |u| applied
    bound_violations: int  # control periods with u outside [u_min, u_max]
    constrained: bool  # method is not "none"
    x_min: tuple[float, ...] | None = field(default=None, metadata={"codec": INF_AS_STR})  # state bounds; -inf: none
    x_max: tuple[float, ...] | None = field(default=None, metadata={"codec": INF_AS_STR})  # +inf: none
    max_state_violation: float | None  # largest violation of the state bounds by the plant (None: no bounds)
    state_violation: dict[str, float] | None = None  # the same per bounded state (by name)
    steps: int  # control periods run
    sim_s: float  # s of simulated time
    wall_s: float  # s of wall time
    realtime_factor: float | None  # sim_s / wall_s
    first_solve_s: float | None  # s, the first (cold) solve
    first_solve_iterations: int
    first_solve_stop: StopReason | str  # its stop reason, or "failed"
    fallbacks: int  # control periods whose plan was not usable (safe control applied)
    nonfinite_controls: int
    step_ms: Percentiles  # ms, the replans' solve times (the first excluded)
    iterations_per_step: IterationStats
    weights: Weights
    u_max: float | tuple[float, ...]  # N m / N (one per control or one for all)
    u_min: float | tuple[float, ...] | None  # None: -u_max
    horizon: int  # knots
    dt: float  # s, knot spacing
    duration: float  # s
    first_iterations: int
    step_iterations: int
    second_order: bool
    backend: Backend
    control_dt: float  # s, the control period
    replan_every: int  # knots between replans
    plan_interpolation: PlanInterpolation
    replans: int
    friction_step: FrictionStep
    policy_us: Percentiles  # us, the policy calls between replans
    latency: str  # the compute time charged to a replan: "measured" or seconds ("0", "0.002")
    planner: Planner
    calls: dict | None = None  # each kind of call's wall time (ddp_runtime.latency.CallTimes.report)
    late_periods: int | None = None  # the thread planner's late plans
    plan_gap: PlanGap | None = None  # with control_dt < dt
    max_plan_violation: float  # largest violation of the state bounds by the plans
    infeasible_solves: int  # solves that ended above the constraint tolerance
    error: str | None = None  # why the run stopped early (a non-finite measured state)
    faults: dict | None = None  # the fault realization (ddp_runtime.arm.faults ... describe())
    hold_steps: int  # control periods in hold mode
    warm_start_rescues: int
    estimation: dict  # what the online estimation did ({"enabled": False} without)
    height_rule: HeightRule | None = None  # the arm: the benchmark's rule too
    # any model's filter and identification (ddp_runtime.model_estimation.ModelEstimator.summary())
    model_estimation: dict | None = None
    # the model's own inequalities held: {"on": names, "max_violation": {name: value (its unit)}}
    model_constraints: dict | None = None
    # the globalised start (mpc.MPCOptions.restart_seeds): plans found at a stationary point and
    # restarted from seeds, and one record of each (mpc.StationaryRestart.as_dict())
    stationary_restarts: int | None = None
    stationary: tuple[dict, ...] | None = None
    # plans that fell short of the goal's energy, replaced by the energy pump (MPCOptions.energy_pump)
    pumped_replans: int | None = None
    # a user family's own results (its model kit's extra_summary, ddp_runtime.kits; the arm's height
    # rule has its field above): {rule: value}; None: the family adds none
    family: dict | None = None


# -- a campaign --------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class CampaignRun(_Record):
    """One seeded run of a robustness campaign (ddp_runtime.robustness.run_one). Errors: rad
    (final_q_error, the largest |wrapped joint error| at the end) and rad/s (final_qd_error)."""

    OPTIONAL: ClassVar[frozenset] = frozenset({"height_rule"})

    seed: int
    success: bool
    t_upright: float | None  # s
    final_q_error: float | None  # rad; None: the run crashed
    final_qd_error: float | None  # rad/s
    max_abs_u: float | None  # N m
    bound_violations: int
    nonfinite_controls: int
    fallbacks: int
    steps: int
    error: str | None  # why the run stopped or crashed
    step_ms: RunStepTimes  # ms
    wall_s: float | None  # s
    faults: dict  # the fault realization (FaultRealization.describe())
    calls: dict | None  # the controller's call times by kind (None for a crashed run)
    height_rule: HeightRule | None = None  # the arm's

    @classmethod
    def from_summary(cls, seed: int, s: RunSummary, faults: dict) -> "CampaignRun":
        """The campaign's record of a run's summary."""
        return cls(seed=int(seed), success=bool(s.success), t_upright=s.t_upright,
                   final_q_error=float(max(s.final_q_error)), final_qd_error=float(max(s.final_qd_error)),
                   max_abs_u=s.max_abs_u, bound_violations=int(s.bound_violations),
                   nonfinite_controls=int(s.nonfinite_controls), fallbacks=int(s.fallbacks), steps=int(s.steps),
                   error=s.error, step_ms=RunStepTimes(p50=s.step_ms.p50, p99=s.step_ms.p99), wall_s=s.wall_s,
                   faults=faults, calls=s.calls, height_rule=s.height_rule)


@dataclass(frozen=True, kw_only=True)
class CampaignResult(_Versioned):
    """A robustness campaign (ddp_runtime.robustness.campaign; robustness.json): what was run, the
    aggregate over the runs (success rate with its 95 % Wilson interval, totals, distributions) and
    every run's record (per_run, in seed order). timing holds the machine's figures (s, ms)."""

    SCHEMA_VERSION: ClassVar[int] = 1
    OPTIONAL: ClassVar[frozenset] = frozenset({"height_rule"})

    robot: str
    method: InputMode
    setting: Setting
    seed: int  # the campaign seed S
    seed_derivation: str
    faults: dict  # FaultConfig.as_dict()
    config: dict  # the controller's configuration (robustness._config_dict)
    runs: int
    successes: int
    success_rate: float | None
    success_rate_ci95: tuple[float, float]
    errors: int
    bound_violations: int
    nonfinite_controls: int
    fallbacks: int
    runs_with_fallbacks: int
    max_abs_u: float | None  # N m
    t_upright: Distribution  # s, over the successful runs
    height_rule: HeightRuleAggregate | None = None  # the arm's
    final_q_error: Distribution  # rad
    final_qd_error: Distribution  # rad/s
    timing: dict  # wall_s_total, wall_s, step_ms_p50, step_ms_p99_max, calls (machine timing)
    per_run: tuple[CampaignRun, ...]


# -- benchmark scores (RealAIGym) --------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class PerformanceCriteria(_Record):
    """The performance v2 criteria (ddp_runtime.realaigym.scoring.performance_criteria): success,
    swing-up time (s; inf / null: never), energy (J), torque cost (N^2 m^2 s), torque smoothness
    (N m), velocity cost (rad^2/s)."""

    success: bool
    swingup_time: float | None
    energy: float
    torque_cost: float
    torque_smoothness: float
    velocity_cost: float


@dataclass(frozen=True, kw_only=True)
class _BenchmarkScore(_Versioned):
    """What every scores.json carries first: the campaign that made it."""

    SCHEMA_VERSION: ClassVar[int] = 1

    robot: str  # the leaderboard's robot (pendubot, acrobot)
    benchmark: Benchmark
    seed: int
    controller: str  # ddp or zero
    preset: str | None
    preset_file: str | None
    controller_config: dict | None
    workers: int
    scheduler: str | None
    tests_run: tuple[str, ...] | None
    runs: int
    campaign_wall_s: float  # s
    run_wall_s_sum: float  # s
    reference_source: str


@dataclass(frozen=True, kw_only=True)
class PerformanceScore(_BenchmarkScore):
    """RealAIGym performance v2 (scores.json): the score S in [0, 1] (the total), the criteria and
    each one's term tanh(pi c / n) (absent when the run did not finish)."""

    OPTIONAL: ClassVar[frozenset] = frozenset({"terms", "max_abs_qd"})

    score: float
    success: bool
    error: str | None
    calls: dict | None
    criteria: PerformanceCriteria | None
    terms: dict[str, float] | None = None
    max_abs_qd: float | None = None  # rad/s: the plant's largest joint speed over the run


@dataclass(frozen=True, kw_only=True)
class GlobalScore(_BenchmarkScore):
    """RealAIGym global v3 (scores.json): score = uptime_s / 60 s, and the resets done."""

    OPTIONAL: ClassVar[frozenset] = frozenset({"max_abs_qd"})

    score: float
    success: bool
    error: str | None
    calls: dict | None
    uptime_s: float  # s above the line
    resets: tuple[dict, ...]  # {t_start, goal, t_end} per reset
    max_abs_qd: float | None = None  # rad/s: the plant's largest joint speed over the run


@dataclass(frozen=True, kw_only=True)
class RobustnessScore(_BenchmarkScore):
    """RealAIGym robustness v2 (scores.json): each test's score (fraction), their mean ``overall``
    (None until all six tests ran: ``complete``), each level's result, the merged call times."""

    overall: float | None
    tests: dict[str, float]
    levels: dict
    complete: bool
    calls: dict


@dataclass(frozen=True, kw_only=True)
class HardwareScore(_BenchmarkScore):
    """The simulated ICRA 2025 hardware stage (realaigym/hardware.py; scores.json): per seed the
    score uptime / 60 s on the measured states, the uptime, swing-ups, forced resets and the safety
    stop (None: none); ``score`` the best over the seeds (the board's "Best RealAI Score"),
    ``mean_score`` their mean ("Average"); ``seed`` is the first seed, ``seeds`` all of them;
    ``options`` the simulated sensing (hardware.HardwareOptions); ``calls`` the merged call times."""

    score: float
    mean_score: float
    seeds: tuple[int, ...]
    per_seed: tuple[dict, ...]
    options: dict
    calls: dict | None


SCORE_TYPES = {Benchmark.PERFORMANCE: PerformanceScore, Benchmark.GLOBAL: GlobalScore,
               Benchmark.ROBUSTNESS: RobustnessScore, Benchmark.HARDWARE: HardwareScore}


def load_score(d) -> PerformanceScore | GlobalScore | RobustnessScore | HardwareScore:
    """The score type of a scores.json dict, chosen by its "benchmark"; one-line ValueError otherwise."""
    if not isinstance(d, dict) or "benchmark" not in d:
        raise ValueError("scores: missing key 'benchmark'")
    try:
        kind = Benchmark(d["benchmark"])
    except ValueError:
        raise ValueError(f"scores: unknown benchmark {d['benchmark']!r}; expected one of "
                         f"{', '.join(b.value for b in Benchmark)}") from None
    return SCORE_TYPES[kind].from_json(d)
