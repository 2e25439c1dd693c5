"""Frozen dataclasses and enums that flow between the parts of the runtime.

Shapes: one step x (nx,), u (nu,); trajectories X (N+1, nx), U (N, nu); gains k (N, nu),
K (N, nu, nx). Units SI: rad, rad/s, N m, s, kg, m, kg m^2, N m s/rad.
Everything is validated on construction; bad input raises ValueError naming the problem.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np


class Integrator(str, Enum):
    EULER = "euler"
    RK4 = "rk4"


class Setting(str, Enum):
    """A swing-up experiment's setting (ddp_runtime.experiments): the controller's model RK4 against the
    true physics (REALISTIC) or the paper's forward-Euler model as both controller and plant (PAPER)."""

    REALISTIC = "realistic"
    PAPER = "paper"


class PlanInterpolation(str, Enum):
    """x_plan between the knots (ddp_runtime.controller): the model's step (MODEL) or a straight line (LINEAR)."""

    MODEL = "model"
    LINEAR = "linear"


class InputMode(str, Enum):
    """How the input bounds are handled (section 3.1)."""

    NONE = "none"  # unconstrained
    CLAMP = "clamp"  # naive clamping in the forward sweep (3.1)
    SQUASH = "squash"  # u = S(v), tanh squashing (3.2), cost on v
    BOXQP = "boxqp"  # box-constrained QP feedforward + free-subspace gains (3.3, 3.4)


def wrap_angles(E: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """A copy of the errors E (..., nx) with the entries of the angle states (``angles``, (nx,)
    booleans) wrapped into [-pi, pi)."""
    E = np.array(E, dtype=float)
    E[..., angles] = (E[..., angles] + math.pi) % (2 * math.pi) - math.pi
    return E


def as_array(name: str, value, shape: tuple[int, ...], *, allow_inf: bool = False) -> np.ndarray:
    """Float copy of ``value`` with the given shape; ValueError naming ``name`` otherwise."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if arr.shape != shape:
        if arr.size == math.prod(shape) and arr.ndim <= 1 and len(shape) <= 1:
            arr = arr.reshape(shape)
        else:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    bad = np.isnan(arr) | (np.isinf(arr) if not allow_inf else False)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} contains NaN or inf ({int(bad.sum())} entries, first at index {first})")
    arr.setflags(write=False)
    return arr


def check_psd(name: str, M: np.ndarray) -> np.ndarray:
    """M if it is symmetric positive semidefinite, else ValueError naming it."""
    _check_psd(name, M, strict=False)
    return M


def _check_psd(name: str, M: np.ndarray, strict: bool) -> None:
    if not np.allclose(M, M.T, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    ev = np.linalg.eigvalsh(M)
    if strict and ev.min() <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {ev.min():.3g})")
    if not strict and ev.min() < -1e-12 * max(1.0, abs(ev).max()):
        raise ValueError(f"{name} must be positive semidefinite (smallest eigenvalue {ev.min():.3g})")


@dataclass(frozen=True)
class Params:
    """Named physical parameters of a generated model (the runtime input vector p).

    ``names`` in the manifest's order, ``values`` (np,) finite. Build from a model
    (``model.default_params()``) and change with ``replace(name=value)`` or ``scaled(name=factor)``.
    """

    names: tuple
    values: np.ndarray

    def __post_init__(self):
        names = tuple(self.names)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "values", as_array("params", self.values, (len(names),)))

    def vector(self) -> np.ndarray:
        return self.values

    def as_dict(self) -> dict:
        return dict(zip(self.names, (float(v) for v in self.values)))

    def __getitem__(self, name: str) -> float:
        return self.as_dict()[name]

    def replace(self, **values: float) -> "Params":
        d = self.as_dict()
        for k, v in values.items():
            if k not in d:
                raise ValueError(f"unknown parameter {k!r}; the model has {', '.join(self.names)}")
            d[k] = v
        return Params(self.names, [d[n] for n in self.names])

    def scaled(self, **factors: float) -> "Params":
        d = self.as_dict()
        return self.replace(**{k: d[k] * f if k in d else f for k, f in factors.items()})


@dataclass(frozen=True)
class CostWeights:
    """Quadratic cost of section 4.3.2 (the paper's form, no 1/2 factor), with a control reference.

    l(x, u) = (x - x*)'P(x - x*) + (u - u_ref)'R(u - u_ref),  l_f(x) = (x - x*)'P_N(x - x*).
    P: (nx, nx) positive semidefinite, R: (nu, nu) and P_N: (nx, nx) positive definite; x_ref
    (nx,) the target x* (None: the model's task target, filled in by the Problem / Model); u_ref
    (nu,) the control the cost pulls toward, in the control's unit (e.g. a quadrotor's hover
    thrust); None: no reference, the paper's u'Ru (and v'Rv in squash mode, eq. 3.2). With a
    reference, squash mode's cost on the unsquashed v uses v_ref = S^-1(u_ref) (model.unsquash).
    """

    P: np.ndarray
    R: np.ndarray
    P_N: np.ndarray
    x_ref: np.ndarray | None = None
    u_ref: np.ndarray | None = None

    def __post_init__(self):
        R = np.atleast_2d(np.array(self.R, dtype=float))
        nu = R.shape[0]
        P = np.atleast_2d(np.array(self.P, dtype=float))
        nx = P.shape[0]
        object.__setattr__(self, "R", as_array("R", R, (nu, nu)))
        object.__setattr__(self, "P", as_array("P", P, (nx, nx)))
        object.__setattr__(self, "P_N", as_array("P_N", self.P_N, (nx, nx)))
        if self.x_ref is not None:
            object.__setattr__(self, "x_ref", as_array("x_ref", self.x_ref, (nx,)))
        if self.u_ref is not None:
            object.__setattr__(self, "u_ref", as_array("u_ref", np.atleast_1d(np.array(self.u_ref, dtype=float)), (nu,)))
        _check_psd("P", self.P, strict=False)
        _check_psd("R", self.R, strict=True)
        _check_psd("P_N", self.P_N, strict=True)

    @property
    def nu(self) -> int:
        return self.R.shape[0]

    @property
    def nx(self) -> int:
        return self.P.shape[0]

    def with_target(self, x_ref) -> "CostWeights":
        """These weights with x_ref set (kept if already set)."""
        return self if self.x_ref is not None else CostWeights(self.P, self.R, self.P_N, x_ref, self.u_ref)

    @classmethod
    def diagonal(cls, P, R, P_N, x_ref=None, u_ref=None) -> "CostWeights":
        return cls(np.diag(np.atleast_1d(np.asarray(P, float))), np.diag(np.atleast_1d(np.asarray(R, float))),
                   np.diag(np.atleast_1d(np.asarray(P_N, float))), x_ref, u_ref)


@dataclass(frozen=True)
class Bounds:
    """Box on the input, u_min <= u <= u_max (eq. 4.2), per control. The box need not contain zero
    (a rotor's thrust 0 <= T <= T_max; a brake's torque); the paper's section 4.2 boxes do."""

    u_min: np.ndarray
    u_max: np.ndarray

    def __post_init__(self):
        lo = np.atleast_1d(np.array(self.u_min, dtype=float))
        hi = np.atleast_1d(np.array(self.u_max, dtype=float))
        lo = as_array("u_min", lo, lo.shape, allow_inf=True)
        hi = as_array("u_max", hi, lo.shape, allow_inf=True)
        if (lo > hi).any():
            raise ValueError(f"u_min must not exceed u_max (u_min={lo}, u_max={hi})")
        if (lo == np.inf).any() or (hi == -np.inf).any():
            raise ValueError(f"the box [u_min, u_max] is empty (u_min={lo}, u_max={hi})")
        object.__setattr__(self, "u_min", lo)
        object.__setattr__(self, "u_max", hi)

    @classmethod
    def symmetric(cls, limit, nu: int = 1) -> "Bounds":
        lim = np.broadcast_to(np.asarray(limit, dtype=float), (nu,))
        if (lim < 0).any():
            raise ValueError(f"torque limit must be non-negative, got {limit}")
        return cls(-lim, lim.copy())

    @classmethod
    def unbounded(cls, nu: int) -> "Bounds":
        return cls(np.full(nu, -np.inf), np.full(nu, np.inf))

    @property
    def nu(self) -> int:
        return self.u_min.shape[0]

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.u_min).all() and np.isfinite(self.u_max).all())

    def neutral(self) -> np.ndarray:
        """The control sent when nothing better is known (no plan yet, a non-finite control): the
        point of the box nearest zero (zero itself for a box that contains it)."""
        return np.clip(np.zeros(self.nu), self.u_min, self.u_max)


@dataclass(frozen=True)
class StateBounds:
    """Bounds on the state, x_min <= x <= x_max per state (+-inf: none), in the states' units (rad,
    rad/s, m, m/s): held by the constrained solve (ddp_runtime/constrained.py) as augmented-
    Lagrangian terms of every stage and of the terminal cost (codegen/cost.py)."""

    x_min: np.ndarray
    x_max: np.ndarray

    def __post_init__(self):
        lo = np.atleast_1d(np.array(self.x_min, dtype=float))
        hi = np.atleast_1d(np.array(self.x_max, dtype=float))
        lo = as_array("x_min", lo, lo.shape, allow_inf=True)
        hi = as_array("x_max", hi, lo.shape, allow_inf=True)
        if not (lo < hi).all():
            raise ValueError(f"state bounds: x_min must be below x_max for every state (an empty set), got "
                             f"x_min={lo}, x_max={hi}")
        if (lo == np.inf).any() or (hi == -np.inf).any():
            raise ValueError(f"state bounds are empty (x_min={lo}, x_max={hi})")
        object.__setattr__(self, "x_min", lo)
        object.__setattr__(self, "x_max", hi)

    @classmethod
    def none(cls, nx: int) -> "StateBounds":
        return cls(np.full(nx, -np.inf), np.full(nx, np.inf))

    @property
    def nx(self) -> int:
        return self.x_min.shape[0]

    @property
    def active(self) -> bool:
        """Some bound is finite."""
        return bool(np.isfinite(self.x_min).any() or np.isfinite(self.x_max).any())

    def violation(self, X: np.ndarray) -> np.ndarray:
        """Per row of X (..., nx): the largest amount by which a bound is exceeded (0 inside), units of the state."""
        X = np.asarray(X, dtype=float)
        return np.maximum(np.maximum(self.x_min - X, X - self.x_max).max(axis=-1), 0.0)


class Backend(str, Enum):
    """Implementation of the solve. PYTHON: ddp.py's iterations with backward.BackwardSweep (the
    reference); SWEEP: ddp.py's iterations with the compiled backward sweep (compiled.py);
    COMPILED: the whole solve in one C++ call (compiled_solve.py: rollouts, derivatives, sweep, line
    search, regularization, stopping rules and time budget; the GIL released). Same results to 1e-9;
    the compiled ones need `make codegen`."""

    PYTHON = "python"
    SWEEP = "sweep"
    COMPILED = "compiled"


class QPRoute(str, Enum):
    """How the compiled backend solves a clamped knot's box QP (3.3). EXACT: first the exact
    active-set candidate from the bounds the unconstrained step violates, verified by the KKT
    conditions (unique answer when it verifies), ProxSuite only when it does not; PROXSUITE:
    ProxSuite at every knot whose unconstrained minimiser leaves the box (as the Python backend)."""

    EXACT = "exact"
    PROXSUITE = "proxsuite"


class StopReason(str, Enum):
    """Why the DDP iterations stopped (Algorithm 3)."""

    ALPHA_MIN = "alpha_min"  # line search reached alpha_min without acceptance (the paper's rule)
    COST_CONVERGED = "cost_converged"  # relative cost change below cost_rtol
    SMALL_FEEDFORWARD = "small_feedforward"  # feedforward k below feedforward_tol
    MAX_ITERATIONS = "max_iterations"
    MAX_REGULARIZATION = "max_regularization"  # mu rose above mu_max
    TIME_BUDGET = "time_budget"  # wall-clock budget exhausted; best plan so far returned


class LineSearchRule(str, Enum):
    EXPECTED_REDUCTION = "expected_reduction"  # actual / expected decrease > accept_ratio (default)
    DECREASE = "decrease"  # the paper's plain J' < J


def _positive(name, v):
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {v!r}")


@dataclass(frozen=True)
class SolverOptions:
    """Options of the DDP solver, validated on construction.

    Regularization (eq. 2.19) follows Tassa's schedule: mu starts at mu_init, multiplies by a
    growing factor (>= mu_factor) on a failed Cholesky / QP / line search, shrinks by it after an
    accepted step, and snaps to 0 below mu_min; above mu_max the solve stops.
    """

    input_mode: InputMode = InputMode.BOXQP
    second_order: bool = True  # full DDP (True) or iLQR / Gauss-Newton (False)
    max_iterations: int = 100
    mu_init: float = 1.0
    mu_factor: float = 1.6
    mu_min: float = 1e-6
    mu_max: float = 1e10
    alpha_min: float = 2.0**-10  # the line search halves alpha from 1 down to this
    line_search: LineSearchRule = LineSearchRule.EXPECTED_REDUCTION
    accept_ratio: float = 1e-4
    cost_rtol: float = 1e-9
    feedforward_tol: float = 1e-7
    stop_on_line_search_failure: bool = False  # True: the paper's rule; False: raise mu and retry (Tassa)
    qp_eps_abs: float = 1e-10
    time_budget_s: float | None = None
    final_gains: bool = False  # recompute the gains at the returned trajectory (one extra backward sweep)
    verbose: bool = False
    backend: Backend = Backend.PYTHON  # see Backend: Python reference, compiled sweep, or the whole solve compiled
    qp_route: QPRoute = QPRoute.EXACT  # compiled backend only, see QPRoute

    def __post_init__(self):
        if not isinstance(self.backend, Backend):
            try:
                object.__setattr__(self, "backend", Backend(self.backend))
            except ValueError:
                raise ValueError(f"unknown backend {self.backend!r}; choose from "
                                 f"{[b.value for b in Backend]}") from None
        if not isinstance(self.qp_route, QPRoute):
            try:
                object.__setattr__(self, "qp_route", QPRoute(self.qp_route))
            except ValueError:
                raise ValueError(f"unknown qp_route {self.qp_route!r}; choose from "
                                 f"{[r.value for r in QPRoute]}") from None
        if not isinstance(self.input_mode, InputMode):
            try:
                object.__setattr__(self, "input_mode", InputMode(self.input_mode))
            except ValueError:
                raise ValueError(f"unknown input mode {self.input_mode!r}; choose from "
                                 f"{[m.value for m in InputMode]}") from None
        if not isinstance(self.line_search, LineSearchRule):
            try:
                object.__setattr__(self, "line_search", LineSearchRule(self.line_search))
            except ValueError:
                raise ValueError(f"unknown line search rule {self.line_search!r}; choose from "
                                 f"{[r.value for r in LineSearchRule]}") from None
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        for name in ("mu_init", "mu_max", "mu_min", "alpha_min", "cost_rtol", "feedforward_tol", "qp_eps_abs"):
            _positive(name, getattr(self, name))
        if not (self.mu_init <= self.mu_max and self.mu_min < self.mu_max):
            raise ValueError("need mu_min < mu_max and mu_init <= mu_max")
        if not (isinstance(self.mu_factor, (int, float)) and self.mu_factor > 1):
            raise ValueError(f"mu_factor must be > 1, got {self.mu_factor!r}")
        if not 0 < self.alpha_min <= 1:
            raise ValueError(f"alpha_min must be in (0, 1], got {self.alpha_min}")
        if not (isinstance(self.accept_ratio, (int, float)) and 0 <= self.accept_ratio < 1):
            raise ValueError(f"accept_ratio must be in [0, 1), got {self.accept_ratio!r}")
        if self.time_budget_s is not None:
            _positive("time_budget_s", self.time_budget_s)
