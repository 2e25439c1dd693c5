"""The model specification: everything the toolchain needs to know of a system, as data.

    spec = ModelSpec(
        name="cartpole",
        states=(State("p", "m"), State("th", "rad", angle=True), State("pd", "m/s"), State("thd", "rad/s")),
        controls=(Control("F", "N"),),
        params=(Param("g", 9.81, "m/s^2"), Param("mc", 1.0, "kg"), ...),
        dynamics=lambda x, u, p: ...,          # CasADi SX: xdot (nx,) of x (nx,), u (nu,), p (np,)
        task=Task(x0=..., target=..., u_max=..., P=..., R=..., P_N=..., success_tol=...),
    )

Everything else (discrete steps, derivatives, Hessian contractions, squashed variants,
horizon-wide maps, rollouts, the compiled sweep) is generated from it (codegen.bundle).

A user's model is a Python file that defines ``SPEC`` (one ModelSpec) or ``SPECS`` (several);
``load_spec_file`` imports it. ``validate`` checks a specification before any C is emitted and
raises SpecError with a one-line message naming the model and the problem.
"""
from __future__ import annotations

import importlib.util
import math
import random
import re
import sys
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable

import casadi as ca

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


class SpecError(ValueError):
    """A model specification (or the file defining it) is malformed."""


@dataclass(frozen=True)
class State:
    """One state: name, unit; ``angle`` states are wrapped into [-pi, pi) about the target in the
    success rule, the hold mode and the plots (the cost keeps x - x* unwrapped)."""

    name: str
    unit: str
    angle: bool = False


@dataclass(frozen=True)
class Control:
    name: str
    unit: str


@dataclass(frozen=True)
class Constraint:
    """One inequality of a model, c <= 0, in ``unit`` (ModelSpec.path_g / terminal_h): name, unit
    and whether the controller holds it unless told otherwise (``enabled``; switched at run time:
    Problem.constraints_on, [constraints] model in a config file)."""

    name: str
    unit: str
    enabled: bool = True


@dataclass(frozen=True)
class Param:
    """A named physical parameter: an entry of the runtime parameter vector p (no rebuild to change
    it). ``fixed``: the model's expressions assume the default (the runtime refuses another value)."""

    name: str
    default: float
    unit: str = ""
    fixed: bool = False


@dataclass(frozen=True)
class Task:
    """The default swing-up task of a model (diagonal weights, the paper's cost form 4.3.2).

    x0, target (nx,); u_max (nu,) the upper control limits, u_min (nu,) the lower ones (None:
    -u_max, a symmetric box; a box need not contain zero, e.g. a thrust 0 <= T <= T_max); u_ref
    (nu,) the control the cost pulls toward (None: zero; e.g. the hover thrust); horizon (knots) and dt (s) of
    the controller's model; duration (s) of a closed-loop run; P, P_N (nx,), R (nu,) diagonals;
    success_tol (nx,): a run succeeds when every |x - target| (angles wrapped) stays below these
    over the last ``success_window`` s (inf: not judged); hold_P (nx,) or None: the stage weight
    of the hold mode near the target (mpc.MPCOptions), entered within hold_enter of the target and
    left beyond hold_exit (both (nx,) per-state tolerances)."""

    x0: tuple
    target: tuple
    u_max: tuple
    P: tuple
    R: tuple
    P_N: tuple
    success_tol: tuple
    horizon: int = 300
    dt: float = 0.01
    duration: float = 5.0
    success_window: float = 0.5
    hold_P: tuple | None = None
    hold_enter: tuple | None = None
    hold_exit: tuple | None = None
    u_min: tuple | None = None
    u_ref: tuple | None = None

    def as_dict(self) -> dict:
        """The manifest's task: u_min and u_ref resolved (-u_max and zeros when not given)."""
        d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}
        d["u_min"] = [-float(v) for v in self.u_max] if self.u_min is None else [float(v) for v in self.u_min]
        d["u_ref"] = [0.0] * len(self.u_max) if self.u_ref is None else [float(v) for v in self.u_ref]
        return d


class CostForm(str, Enum):
    """How the state error enters the cost (codegen.cost): QUADRATIC e = x - x* (the paper's 4.3.2);
    PERIODIC: the angle states' errors as chords 2 sin((x_i - x*_i) / 2) (2 pi periodic)."""

    QUADRATIC = "quadratic"
    PERIODIC = "periodic"


class StiffScheme(str, Enum):
    """How a declared stiff generalised force enters the discrete step (codegen.bundle)."""

    #: explicit step of the rest of the dynamics, then the force's velocity impulse by one
    #: linearised backward-Euler step: (M + h dF/dqd) delta = -h F (docs/friction.md)
    LINEARLY_IMPLICIT = "linearly_implicit"


@dataclass(frozen=True)
class StiffForce:
    """A stiff velocity-dependent generalised force F of a mechanical model x = [q; qd] (nq = nx/2
    each), M(q) qdd = (everything else) - F(x, p), treated implicitly in the discrete step.

    force(x, p) -> F (nq,) SX, generalised force (N m for a joint) opposing the motion (e.g. Coulomb
        friction cf atan(kf qd), whose slope at rest cf kf makes an explicit step unstable);
    mass(x, p) -> M (nq, nq) SX, the symmetric positive definite mass matrix (kg m^2);
    rest(x, u, p) -> xdot (nx,) SX: the model without F. ``ModelSpec.dynamics`` (the continuous f,
        still generated as ``dynamics``) must equal rest - [0; M^-1 F]; validate() checks it.
    The step of length h (codegen.bundle.linearly_implicit_step): x* = the integrator's step of
    ``rest``; then with D = dF/dqd at x*, (M + h D) delta = -h F(x*), qd+ = qd* + delta,
    q+ = q* + h delta. For a linear F = D qd the velocity factor is (M + h D)^-1 M: eigenvalues
    1 / (1 + h lambda) in (0, 1] for lambda >= 0, stable without overshoot for every h (L-stable);
    first order in h (a Lie splitting with one linearised backward-Euler step)."""

    force: Callable
    mass: Callable
    rest: Callable
    scheme: StiffScheme = StiffScheme.LINEARLY_IMPLICIT

    def manifest(self) -> dict:
        return {"scheme": StiffScheme(self.scheme).value}


#: a variant's feature names and values: identifiers of letters, digits and _ (values may start with a digit)
_FEATURE = re.compile(r"^[A-Za-z0-9_]+$")
#: names a Variant feature cannot take (the runtime lookup's own keyword, ddp_runtime.variants.variant)
RESERVED_FEATURES = ("generated_dir",)


@dataclass(frozen=True)
class Variant:
    """What a model is a variant of, as data for the manifest: ``of`` names the base model (the root
    of its family, itself no variant: same states and controls) and ``features`` the (name, value)
    strings that tell this model from the base and from the base's other variants, e.g.
    ``Variant("pendubot", {"friction": "implicit"})``. The runtime picks a variant by them from the
    manifest (ddp_runtime.variants: ``variant("pendubot", friction="implicit")``, ``base_of``),
    never by its name. Names and values are labels of the family (the arm's: friction = explicit |
    implicit, cost = periodic); a dict is stored as its items sorted by name."""

    of: str
    features: tuple = ()

    def __post_init__(self):
        f = self.features
        if isinstance(f, dict) and all(isinstance(k, str) for k in f):
            object.__setattr__(self, "features", tuple(sorted(f.items())))

    def manifest(self) -> dict:
        return {"of": self.of, "features": dict(self.features)}


@dataclass(frozen=True)
class ModelSpec:
    """A system for the toolchain. ``dynamics(x, u, p)`` returns xdot as CasADi SX; optional
    ``energy(x, p)`` (J) and ``kinematics(x, p)`` (an SX (2, k): planar points of a linkage, for
    drawing); ``actuation`` (nq, nu) documents which generalised coordinates the controls drive
    (None: not a mechanical system or not stated)."""

    name: str
    states: tuple
    controls: tuple
    params: tuple
    dynamics: Callable
    task: Task
    energy: Callable | None = None
    kinematics: Callable | None = None
    actuation: tuple | None = None
    description: str = ""
    integrators: tuple = ("euler", "rk4")  # discretizations generated (codegen.bundle.Integrator values)
    substeps: int = 1  # integrator steps of dt / substeps per model step (for stiff dynamics)
    cost_form: CostForm = CostForm.QUADRATIC  # PERIODIC: angle errors as chords (codegen.cost)
    stiff: StiffForce | None = None  # a stiff generalised force treated linearly implicitly (StiffForce)
    variant: Variant | None = None  # the base model this one is a variant of, and its features (Variant)
    # inequalities held by the DDP (ddp_runtime/constrained.py, augmented Lagrangian): path_g(x, u, p)
    # -> SX (ng,) <= 0 at every knot 0..N-1 (u: the control applied), one Constraint (name, unit) per
    # entry in path_constraints; terminal_h(x, p) -> SX (nh,) <= 0 at knot N, terminal_constraints.
    # Their coefficients may be Params (changed at run time without a rebuild).
    path_constraints: tuple = ()
    path_g: Callable | None = None
    terminal_constraints: tuple = ()
    terminal_h: Callable | None = None
    source: str | None = None  # file that defines the spec (hashed into the library)
    extra_sources: tuple = field(default=())  # further files the spec's expressions come from

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.controls)

    @property
    def np(self) -> int:
        return len(self.params)

    @property
    def param_names(self) -> tuple:
        return tuple(p.name for p in self.params)

    @property
    def periodic_states(self) -> tuple | None:
        """(nx,) booleans: the states whose cost error is a chord (PERIODIC: the angle states); None
        for the quadratic cost."""
        if self.cost_form is not CostForm.PERIODIC:
            return None
        return tuple(s.angle for s in self.states)

    def defaults(self) -> ca.DM:
        return ca.DM([p.default for p in self.params])

    def manifest(self) -> dict:
        """What the runtime needs of the model, as JSON-ready data (no CasADi)."""
        return {
            "name": self.name,
            "description": self.description,
            "nx": self.nx, "nu": self.nu, "np": self.np,
            "states": [{"name": s.name, "unit": s.unit, "angle": s.angle} for s in self.states],
            "controls": [{"name": c.name, "unit": c.unit} for c in self.controls],
            "params": [{"name": p.name, "default": p.default, "unit": p.unit, "fixed": p.fixed} for p in self.params],
            "actuation": [list(r) for r in self.actuation] if self.actuation is not None else None,
            "task": self.task.as_dict(),
            "has_energy": self.energy is not None,
            "has_kinematics": self.kinematics is not None,
            "substeps": self.substeps,
            "cost_form": self.cost_form.value,
            "stiff": self.stiff.manifest() if self.stiff is not None else None,
            "variant": self.variant.manifest() if self.variant is not None else None,
            "path_constraints": [{"name": c.name, "unit": c.unit, "enabled": bool(c.enabled)}
                                 for c in self.path_constraints],
            "terminal_constraints": [{"name": c.name, "unit": c.unit, "enabled": bool(c.enabled)}
                                     for c in self.terminal_constraints],
        }

    @property
    def ng(self) -> int:
        return len(self.path_constraints)

    @property
    def nh(self) -> int:
        return len(self.terminal_constraints)


#: most integrator substeps per model step (each is unrolled in the generated code)
MAX_SUBSTEPS = 32


def _fail(spec_name: str, msg: str) -> None:
    raise SpecError(f"model {spec_name!r}: {msg}")


#: the task vectors that have one entry per control (the others: one per state)
PER_CONTROL = ("u_max", "u_min", "u_ref", "R")


def _check_vector(name: str, what: str, value, n: int, *, positive=False, allow_inf=False, optional=False,
                  signed=False):
    if value is None and optional:
        return
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError):
        _fail(name, f"task.{what} must be a sequence of {n} numbers, got {value!r}")
    if len(vals) != n:
        per = "control" if what in PER_CONTROL else "state"
        _fail(name, f"task.{what} must have {n} entries (one per {per}), got {len(vals)}")
    for v in vals:
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            _fail(name, f"task.{what} must be finite, got {value!r}")
        if positive and not v > 0:
            _fail(name, f"task.{what} entries must be > 0, got {value!r}")
        if not positive and not signed and v < 0 and what not in ("x0", "target"):
            _fail(name, f"task.{what} entries must be >= 0, got {value!r}")


def validate(spec: ModelSpec) -> ModelSpec:
    """Check names, shapes, defaults and that the dynamics are a finite function of x, u, p alone.
    Returns spec; raises SpecError (one line) otherwise. Runs before any C is emitted."""
    if not isinstance(spec, ModelSpec):
        raise SpecError(f"expected a codegen.spec.ModelSpec, got {type(spec).__name__}")
    name = spec.name
    if not isinstance(name, str) or not _NAME.match(name):
        raise SpecError(f"model name must be an identifier (letters, digits, _), got {name!r}")
    for kind, items, cls in (("states", spec.states, State), ("controls", spec.controls, Control),
                             ("params", spec.params, Param)):
        if not isinstance(items, tuple) or (kind != "params" and not items):
            _fail(name, f"{kind} must be a non-empty tuple of {cls.__name__}")
        seen = set()
        for it in items:
            if not isinstance(it, cls):
                _fail(name, f"{kind} must contain {cls.__name__} entries, got {it!r}")
            if not _NAME.match(it.name) or it.name in seen:
                _fail(name, f"{kind}: name {it.name!r} is not an identifier or is repeated")
            seen.add(it.name)
    for p in spec.params:
        if p.default is None:
            _fail(name, f"parameter {p.name!r} has no default")
        if isinstance(p.default, bool) or not isinstance(p.default, (int, float)) or not math.isfinite(p.default):
            _fail(name, f"parameter {p.name!r} default must be a finite number, got {p.default!r}")
    nx, nu = spec.nx, spec.nu
    t = spec.task
    if not isinstance(t, Task):
        _fail(name, f"task must be a codegen.spec.Task, got {type(t).__name__}")
    _check_vector(name, "x0", t.x0, nx)
    _check_vector(name, "target", t.target, nx)
    if t.u_min is None:
        _check_vector(name, "u_max", t.u_max, nu, positive=True)
    else:
        _check_vector(name, "u_max", t.u_max, nu, signed=True)
        _check_vector(name, "u_min", t.u_min, nu, signed=True)
        if not all(lo < hi for lo, hi in zip(t.u_min, t.u_max)):
            _fail(name, f"task.u_min must be below task.u_max for every control (an empty box), got u_min = "
                        f"{t.u_min!r}, u_max = {t.u_max!r}")
    if t.u_ref is not None:
        _check_vector(name, "u_ref", t.u_ref, nu, signed=True)
        lo = [-v for v in t.u_max] if t.u_min is None else t.u_min
        if not all(a <= r <= b for a, r, b in zip(lo, t.u_ref, t.u_max)):
            _fail(name, f"task.u_ref {t.u_ref!r} must lie in the control box [u_min, u_max]")
    _check_vector(name, "P", t.P, nx)
    _check_vector(name, "R", t.R, nu, positive=True)
    _check_vector(name, "P_N", t.P_N, nx, positive=True)
    _check_vector(name, "success_tol", t.success_tol, nx, positive=True, allow_inf=True)
    _check_vector(name, "hold_P", t.hold_P, nx, optional=True)
    _check_vector(name, "hold_enter", t.hold_enter, nx, positive=True, allow_inf=True, optional=True)
    _check_vector(name, "hold_exit", t.hold_exit, nx, positive=True, allow_inf=True, optional=True)
    if (t.hold_P is None) != (t.hold_enter is None) or (t.hold_P is None) != (t.hold_exit is None):
        _fail(name, "task.hold_P, hold_enter and hold_exit go together (all or none)")
    if isinstance(t.horizon, bool) or not isinstance(t.horizon, int) or t.horizon < 1:
        _fail(name, f"task.horizon must be a positive integer (knots), got {t.horizon!r}")
    for key in ("dt", "duration", "success_window"):
        v = getattr(t, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            _fail(name, f"task.{key} must be a positive number of seconds, got {v!r}")
    if not spec.integrators or not set(spec.integrators) <= {"euler", "rk4"}:
        _fail(name, f"integrators must be a non-empty subset of ('euler', 'rk4'), got {spec.integrators!r}")
    if isinstance(spec.substeps, bool) or not isinstance(spec.substeps, int) or not 1 <= spec.substeps <= MAX_SUBSTEPS:
        _fail(name, f"substeps must be an integer in [1, {MAX_SUBSTEPS}], got {spec.substeps!r}")
    if not isinstance(spec.cost_form, CostForm):
        _fail(name, f"cost_form must be a codegen.spec.CostForm, got {spec.cost_form!r}")
    if spec.cost_form is CostForm.PERIODIC and not any(s.angle for s in spec.states):
        _fail(name, "cost_form PERIODIC needs at least one angle state (State(..., angle=True))")
    if spec.actuation is not None:
        rows = [list(r) for r in spec.actuation]
        if not rows or any(len(r) != nu for r in rows):
            _fail(name, f"actuation must be (nq, nu = {nu}) nested sequences, got {spec.actuation!r}")
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", spec.np)
    f = _expression(name, "dynamics", lambda: spec.dynamics(x, u, p), (nx, 1), [x, u, p])
    if spec.energy is not None:
        _expression(name, "energy", lambda: spec.energy(x, p), (1, 1), [x, p])
    if spec.kinematics is not None:
        k = _expression(name, "kinematics", lambda: spec.kinematics(x, p), None, [x, p])
        if k.size1() != 2:
            _fail(name, f"kinematics must return a (2, k) SX of planar points, got {k.shape}")
    fn = ca.Function("f", [x, u, p], [f])
    for label, xs in (("start", t.x0), ("target", t.target)):
        val = fn(ca.DM(list(xs)), ca.DM.zeros(nu), spec.defaults())
        if not all(math.isfinite(float(v)) for v in ca.vertsplit(val)):
            _fail(name, f"dynamics are not finite at the {label} state with default parameters and u = 0")
    if spec.stiff is not None:
        _validate_stiff(spec, fn, x, u, p)
    _validate_variant(spec)
    _validate_constraints(spec, x, u, p)
    return spec


def _validate_constraints(spec: ModelSpec, x, u, p) -> None:
    """path_g / terminal_h: declared with their Constraint entries, the declared shape, depending
    on x or u (path) or x (terminal), finite, and satisfied at the task's target (with u_ref, or
    the box's point nearest zero); path_g also at the start state with that control."""
    name, t = spec.name, spec.task
    for kind, items, fn_, args, what in (("path", spec.path_constraints, spec.path_g, [x, u, p], "path_g"),
                                         ("terminal", spec.terminal_constraints, spec.terminal_h, [x, p], "terminal_h")):
        if not isinstance(items, tuple) or not all(isinstance(c, Constraint) for c in items):
            _fail(name, f"{kind}_constraints must be a tuple of codegen.spec.Constraint")
        names = [c.name for c in items]
        if not all(isinstance(c.enabled, bool) for c in items):
            _fail(name, f"{kind}_constraints: enabled must be true or false")
        if any(not _NAME.match(n) for n in names) or len(set(names)) != len(names):
            _fail(name, f"{kind}_constraints: names must be distinct identifiers, got {names}")
        if (fn_ is None) != (not items):
            _fail(name, f"{what} and {kind}_constraints go together (a function and one Constraint per entry)")
        if fn_ is None:
            continue
        n = len(items)
        e = _expression(name, what, lambda: fn_(*args), (n, 1), args)
        J = ca.jacobian(e, ca.vertcat(x, u) if kind == "path" else x)
        for i in range(n):
            if J[i, :].nnz() == 0 or all(J[i, j].is_zero() for j in range(J.shape[1])):
                on = "x or u" if kind == "path" else "x"
                _fail(name, f"{what} entry {i} ({names[i]}) does not depend on {on}: it cannot be held by the controls")
        lo = [-v for v in t.u_max] if t.u_min is None else list(t.u_min)
        u0 = list(t.u_ref) if t.u_ref is not None else [min(max(0.0, a), b) for a, b in zip(lo, t.u_max)]
        f = ca.Function(what, args, [e])
        points = [("target", t.target)] + ([("start", t.x0)] if kind == "path" else [])
        for label, xs in points:
            val = (f(ca.DM(list(xs)), ca.DM(u0), spec.defaults()) if kind == "path"
                   else f(ca.DM(list(xs)), spec.defaults())).full().ravel()
            if not all(math.isfinite(v) for v in val):
                _fail(name, f"{what} is not finite at the {label} state")
            bad = [names[i] for i, v in enumerate(val) if v > 0]
            if bad:
                _fail(name, f"the {label} state violates {what}: {', '.join(bad)} > 0 there (with u = {u0})")


def _validate_variant(spec: ModelSpec) -> None:
    """ModelSpec.variant: a Variant of another model's name with at least one feature, each a
    distinct identifier with an identifier string value (the manifest's lookup compares them)."""
    v, name = spec.variant, spec.name
    if v is None:
        return
    if not isinstance(v, Variant):
        _fail(name, f"variant must be a codegen.spec.Variant or None, got {type(v).__name__}")
    if not isinstance(v.of, str) or not _NAME.match(v.of) or v.of == name:
        _fail(name, f"variant.of must name another model (an identifier), got {v.of!r}")
    f = v.features
    if not isinstance(f, tuple) or not f or not all(isinstance(kv, tuple) and len(kv) == 2 for kv in f):
        _fail(name, f"variant.features must be a non-empty dict of name -> value strings, got {f!r}")
    keys = [k for k, _ in f]
    for k, val in f:
        if not isinstance(k, str) or not _FEATURE.match(k) or k in RESERVED_FEATURES:
            _fail(name, f"variant feature name {k!r} must be an identifier other than {', '.join(RESERVED_FEATURES)}")
        if not isinstance(val, str) or not _FEATURE.match(val):
            _fail(name, f"variant feature {k!r} must have a string value of letters, digits and _, got {val!r}")
    if len(set(keys)) != len(keys):
        _fail(name, f"variant features repeat a name: {keys}")


#: relative agreement of ModelSpec.dynamics with rest - [0; M^-1 F] that validate() demands: the
#: two forms evaluate the same terms in another order, so they differ by a few hundred ulps at most
#: (1e-9 is ~1e7 ulps: far above round-off, far below any modelling difference)
STIFF_CONSISTENCY_RTOL = 1e-9


def _validate_stiff(spec: ModelSpec, fn, x, u, p) -> None:
    name, st = spec.name, spec.stiff
    if not isinstance(st, StiffForce):
        _fail(name, f"stiff must be a codegen.spec.StiffForce or None, got {type(st).__name__}")
    try:
        StiffScheme(st.scheme)
    except ValueError:
        _fail(name, f"stiff.scheme must be one of {[s.value for s in StiffScheme]}, got {st.scheme!r}")
    if spec.nx % 2:
        _fail(name, f"stiff needs a mechanical state [q; qd] (even nx), got nx = {spec.nx}")
    nq = spec.nx // 2
    F = _expression(name, "stiff.force", lambda: st.force(x, p), (nq, 1), [x, p])
    M = _expression(name, "stiff.mass", lambda: st.mass(x, p), (nq, nq), [x, p])
    r = _expression(name, "stiff.rest", lambda: st.rest(x, u, p), (spec.nx, 1), [x, u, p])
    combined = ca.Function("f_split", [x, u, p], [r - ca.vertcat(ca.DM.zeros(nq), ca.solve(M, F))])
    # seeded states about the start and the target: speeds at rest, in the stiff region and beyond;
    # the default parameters, and the defaults with every zero set to 0.1 (a force whose coefficient
    # defaults to 0 is then compared too; skipped where that makes the dynamics non-finite)
    rng = random.Random(0)
    defaults = [p_.default for p_ in spec.params]
    bumped = ca.DM([v if v != 0 else 0.1 for v in defaults])
    for base in (spec.task.x0, spec.task.target):
        for speed in (0.0, 3e-3, 0.8, 4.0):
            xs = [float(v) + (rng.uniform(-1.0, 1.0) if i < nq else rng.choice((-1, 1)) * speed)
                  for i, v in enumerate(base)]
            us = [rng.uniform(-1.0, 1.0) for _ in range(spec.nu)]
            for pv in (ca.DM(defaults), bumped):
                want = fn(ca.DM(xs), ca.DM(us), pv).full().ravel()
                if pv is bumped and not all(math.isfinite(v) for v in want):
                    continue
                got = combined(ca.DM(xs), ca.DM(us), pv).full().ravel()
                scale = 1.0 + max(abs(v) for v in want)
                if not all(math.isfinite(v) for v in got) or \
                        max(abs(a - b) for a, b in zip(got, want)) > STIFF_CONSISTENCY_RTOL * scale:
                    _fail(name, f"dynamics differ from stiff.rest - [0; M^-1 stiff.force] at x = "
                                f"{[round(v, 4) for v in xs]}")


def _expression(name, what, build, shape, inputs):
    try:
        e = build()
    except Exception as exc:  # noqa: BLE001 - a user's function may raise anything; report it in one line
        _fail(name, f"{what}(...) raised {type(exc).__name__}: {exc}")
    if isinstance(e, (list, tuple)):
        try:
            e = ca.vertcat(*e)
        except (TypeError, NotImplementedError, RuntimeError):
            _fail(name, f"{what} must return a CasADi SX expression, got a {type(e).__name__}")
    if isinstance(e, (int, float)):
        e = ca.SX(e)
    if not isinstance(e, ca.SX):
        _fail(name, f"{what} must return a CasADi SX expression (use casadi.SX operations), got {type(e).__name__}")
    if shape is not None and e.shape != shape and not (shape[1] == 1 and e.shape == (1, shape[0])):
        _fail(name, f"{what} must have shape {shape}, got {e.shape}")
    free = set(str(s) for s in ca.symvar(e)) - set(str(s) for i in inputs for s in ca.symvar(i))
    if free:
        _fail(name, f"{what} depends on symbols other than x, u, p: {sorted(free)}")
    nan = [i for i in range(e.numel()) if e.nz[i].is_constant() and math.isnan(float(e.nz[i]))]
    if nan:
        _fail(name, f"{what} entry {nan[0]} is a constant NaN: a function of the math module applied to a CasADi "
                    f"symbol gives NaN; use casadi.sin, casadi.cos, casadi.sqrt, ... (or numpy's, which dispatch)")
    return ca.reshape(e, -1, 1) if shape is not None and shape[1] == 1 else e


def load_spec_file(path) -> list[ModelSpec]:
    """Import a user's model file and return its specifications (``SPEC`` or ``SPECS``), each
    with ``source`` set to the file. SpecError names the file when it cannot be used."""
    path = Path(path).resolve()
    if not path.is_file():
        raise SpecError(f"model file {path} not found")
    mod_name = f"_ddp_user_model_{abs(hash(str(path)))}"
    loader = importlib.util.spec_from_file_location(mod_name, path)
    if loader is None or loader.loader is None:
        raise SpecError(f"{path}: not an importable Python file")
    module = importlib.util.module_from_spec(loader)
    sys.modules[mod_name] = module
    try:
        loader.loader.exec_module(module)
    except Exception as exc:  # noqa: BLE001 - a user file may raise anything; one line naming it
        raise SpecError(f"{path}: importing it raised {type(exc).__name__}: {exc}") from None
    finally:
        sys.modules.pop(mod_name, None)
    specs = getattr(module, "SPECS", None)
    if specs is None:
        one = getattr(module, "SPEC", None)
        if one is None:
            raise SpecError(f"{path}: defines neither SPEC (a ModelSpec) nor SPECS (a sequence of them)")
        specs = [one]
    out = []
    for s in specs:
        if not isinstance(s, ModelSpec):
            raise SpecError(f"{path}: SPEC/SPECS must hold codegen.spec.ModelSpec objects, got {type(s).__name__}")
        out.append(validate(_with_source(s, path)))
    return out


def _with_source(spec: ModelSpec, path: Path) -> ModelSpec:
    from dataclasses import replace
    return replace(spec, source=str(path))
