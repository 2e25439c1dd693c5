"""Public API to the generated 2R model: step, derivatives, costs, horizon-wide calls.

    model = load_model("pendubot", "rk4")          # Robot / Integrator or their names
    x1 = model.step(x, u)                            # x (4,) [rad, rad, rad/s, rad/s], u (nu,) [N m]
    d = model.knot(x, u, weights)                    # KnotDerivatives (F_x (4,4), F_u (4,nu), l_*)
    h = model.knot_hess(x, u, lam)                   # Hessians of lam'F (eqs. 2.9-2.11 terms)

Every public method validates its arguments (shape, finiteness) and raises ValueError naming
the problem. The solver uses ``model.fn(name)`` (raw CompiledFunctions) in its hot loops.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .functions import CompiledFunction, Library, StaleLibraryError, load_library
from .types import NX, PARAM_NAMES, Bounds, CostWeights, Integrator, PhysicalParams, Robot, as_array, check_psd


def _knot(out) -> "KnotDerivatives":
    xn, Fx, Fu, l, lx, lu, lxx, luu, lux = out
    return KnotDerivatives(xn.ravel(), Fx, Fu, float(l[0, 0]), lx.ravel(), lu.ravel(), lxx, luu, lux)


@dataclass(frozen=True)
class KnotDerivatives:
    """First-order dynamics and second-order cost expansion at one knot.

    x_next (nx,), F_x (nx, nx), F_u (nx, nu), l float, l_x (nx,), l_u (nu,), l_xx (nx, nx),
    l_uu (nu, nu), l_ux (nu, nx). For the squashed variant u means v (u = S(v)).
    """

    x_next: np.ndarray
    F_x: np.ndarray
    F_u: np.ndarray
    l: float
    l_x: np.ndarray
    l_u: np.ndarray
    l_xx: np.ndarray
    l_uu: np.ndarray
    l_ux: np.ndarray


@dataclass(frozen=True)
class SecondOrder:
    """Hessians of the scalar lam'F(x, u): H_xx (nx, nx), H_uu (nu, nu), H_ux (nu, nx)."""

    H_xx: np.ndarray
    H_uu: np.ndarray
    H_ux: np.ndarray


@dataclass(frozen=True)
class HorizonDerivatives:
    """KnotDerivatives for all N knots: leading axis is the knot (F_x (N, nx, nx), l (N,), ...)."""

    x_next: np.ndarray
    F_x: np.ndarray
    F_u: np.ndarray
    l: np.ndarray
    l_x: np.ndarray
    l_u: np.ndarray
    l_xx: np.ndarray
    l_uu: np.ndarray
    l_ux: np.ndarray


def blocks(A: np.ndarray, rows: int, cols: int, N: int) -> np.ndarray:
    """(rows, cols*N) horizontally stacked blocks -> (N, rows, cols)."""
    return np.ascontiguousarray(A.reshape(rows, N, cols).transpose(1, 0, 2))


def stack_blocks(B: np.ndarray) -> np.ndarray:
    """(N, rows, cols) -> (rows, cols*N), inverse of ``blocks``."""
    N, rows, cols = B.shape
    return B.transpose(1, 0, 2).reshape(rows, N * cols)


class Model:
    """A loaded (robot, integrator) model with default physical parameters and time step."""

    def __init__(self, library: Library, robot: Robot, integrator: Integrator,
                 params: PhysicalParams | None = None, dt: float = 0.01):
        if tuple(library.entry["param_names"]) != PARAM_NAMES:
            raise StaleLibraryError(
                f"library parameter order {library.entry['param_names']} differs from {PARAM_NAMES}; run `make codegen`")
        self.library = library
        self.robot = robot
        self.integrator = integrator
        self.nx = NX
        self.nu = library.nu
        self.params = params if params is not None else PhysicalParams()
        if not isinstance(self.params, PhysicalParams):
            raise TypeError("params must be a PhysicalParams")
        self.dt = check_dt(dt)
        self._fns: dict[str, CompiledFunction] = {}

    # -- raw access -----------------------------------------------------------------------
    def fn(self, name: str) -> CompiledFunction:
        """The CompiledFunction ``name`` (cached; buffers owned by this Model, not thread-safe)."""
        if name not in self._fns:
            self._fns[name] = self.library.function(name)
        return self._fns[name]

    def has_horizon(self, N: int) -> bool:
        return N in self.library.horizons

    # -- validation helpers ----------------------------------------------------------------
    def _x(self, x, name="x"):
        return as_array(name, x, (NX,))

    def _u(self, u, name="u"):
        return as_array(name, u, (self.nu,))

    def _p(self, params):
        params = self.params if params is None else params
        if not isinstance(params, PhysicalParams):
            raise TypeError(f"params must be a PhysicalParams, got {type(params).__name__}")
        return params.vector()

    def _dt(self, dt):
        return self.dt if dt is None else check_dt(dt)

    def _w(self, weights):
        if not isinstance(weights, CostWeights):
            raise TypeError(f"weights must be a CostWeights, got {type(weights).__name__}")
        if weights.nu != self.nu:
            raise ValueError(f"weights.R is {weights.nu}x{weights.nu} but the {self.robot.value} has nu = {self.nu}")
        return weights

    def _squash_bounds(self, bounds):
        if not isinstance(bounds, Bounds) or bounds.nu != self.nu:
            raise ValueError(f"squashing needs Bounds with nu = {self.nu}")
        if not bounds.finite:
            raise ValueError("squashing (eq. 3.2) needs finite bounds")
        if (bounds.u_max <= bounds.u_min).any():
            raise ValueError("squashing needs u_min < u_max")
        return bounds

    # -- per-step evaluation ---------------------------------------------------------------
    def step(self, x, u, params: PhysicalParams | None = None, dt: float | None = None) -> np.ndarray:
        """x_next (nx,) = F(x, u) over dt seconds (Euler eq. 2.1 or RK4)."""
        return self.fn("step")(self._x(x), self._u(u), self._p(params), self._dt(dt))[0].ravel()

    def continuous(self, x, u, params: PhysicalParams | None = None) -> np.ndarray:
        """xdot (nx,) = f(x, u) of section 4.3.1."""
        return self.fn("dynamics")(self._x(x), self._u(u), self._p(params))[0].ravel()

    def energy(self, x, params: PhysicalParams | None = None) -> float:
        """Total mechanical energy (J), potential zero at the pivot height."""
        return float(self.fn("energy")(self._x(x), self._p(params))[0][0, 0])

    def knot(self, x, u, weights: CostWeights, params=None, dt=None, P=None,
             squash: Bounds | None = None) -> KnotDerivatives:
        """Derivatives at one knot. P (nx, nx) overrides weights.P (time-varying stage weight).

        With ``squash`` bounds, ``u`` is the unsquashed v and the dynamics see S(v) (eq. 3.2).
        """
        w = self._w(weights)
        Pk = w.P if P is None else check_psd("P", as_array("P", P, (NX, NX)))
        args = [self._x(x), self._u(u), self._p(params), self._dt(dt), w.x_ref, Pk, w.R]
        if squash is not None:
            b = self._squash_bounds(squash)
            return _knot(self.fn("knot_sq")(*args, b.u_min, b.u_max))
        return _knot(self.fn("knot")(*args))

    def knot_hess(self, x, u, lam, params=None, dt=None, squash: Bounds | None = None) -> SecondOrder:
        """Hessians of lam'F(x, u) (the V_x' F_xx, V_x' F_uu, V_x' F_ux terms of eqs. 2.9-2.11)."""
        args = [self._x(x), self._u(u), self._p(params), self._dt(dt), self._x(lam, "lam")]
        if squash is not None:
            b = self._squash_bounds(squash)
            return SecondOrder(*self.fn("knot_hess_sq")(*args, b.u_min, b.u_max))
        return SecondOrder(*self.fn("knot_hess")(*args))

    def terminal(self, x, weights: CostWeights) -> tuple[float, np.ndarray, np.ndarray]:
        """(l_f, l_f_x (nx,), l_f_xx (nx, nx)) of the terminal cost."""
        w = self._w(weights)
        lf, lf_x, lf_xx = self.fn("terminal")(self._x(x), w.x_ref, w.P_N)
        return float(lf[0, 0]), lf_x.ravel(), lf_xx

    # -- horizon-wide ----------------------------------------------------------------------
    def horizon(self, X, U, weights: CostWeights, params=None, dt=None, P_seq=None,
                squash: Bounds | None = None) -> HorizonDerivatives:
        """KnotDerivatives at knots 0..N-1 in one generated call (or a per-knot loop if N was
        not compiled). X (N+1, nx) or (N, nx), U (N, nu), P_seq optional (N, nx, nx)."""
        U = np.asarray(U, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.nu:
            raise ValueError(f"U must be 2-D with shape (N, {self.nu}), got {U.shape}")
        N = U.shape[0]
        U = as_array("U", U, (N, self.nu))
        X = np.asarray(X, dtype=float)
        X = as_array("X", X[:N] if X.ndim == 2 and X.shape[0] == N + 1 else X, (N, NX))
        w = self._w(weights)
        if P_seq is None:
            Ps = np.broadcast_to(w.P, (N, NX, NX))
        else:
            Ps = as_array("P_seq", P_seq, (N, NX, NX))
            for i in range(N):
                check_psd(f"P_seq[{i}]", Ps[i])
        p, dtv = self._p(params), self._dt(dt)
        if squash is not None:
            b = self._squash_bounds(squash)
        nu = self.nu
        name = f"horizon_sq_{N}" if squash is not None else f"horizon_{N}"
        if self.library.has(name):
            extra = (b.u_min, b.u_max) if squash is not None else ()
            out = self.fn(name)(X.T, U.T, p, dtv, w.x_ref, stack_blocks(Ps), w.R, *extra)
            xn, Fx, Fu, l, lx, lu, lxx, luu, lux = out
            return HorizonDerivatives(xn.T.copy(), blocks(Fx, NX, NX, N), blocks(Fu, NX, nu, N), l.ravel(),
                                      lx.T.copy(), lu.T.copy(), blocks(lxx, NX, NX, N),
                                      blocks(luu, nu, nu, N), blocks(lux, nu, NX, N))
        knots = [self.knot(X[k], U[k], w, params, dt, Ps[k], squash) for k in range(N)]
        return HorizonDerivatives(*(np.array([getattr(d, f) for d in knots]) for f in
                                    ("x_next", "F_x", "F_u", "l", "l_x", "l_u", "l_xx", "l_uu", "l_ux")))


def check_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"time step dt must be a number, got {dt!r}") from exc
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"time step dt must be positive and finite, got {dt}")
    return dt


def load_model(robot: Robot | str, integrator: Integrator | str = Integrator.RK4,
               params: PhysicalParams | None = None, dt: float = 0.01,
               generated_dir: Path | None = None) -> Model:
    """Load the generated model of ``robot`` ('pendubot', 'acrobot', 'full') discretised by
    ``integrator`` ('euler', 'rk4'). Raises GeneratedLibraryError / StaleLibraryError with the
    advice to run `make codegen` when the library is missing or stale."""
    try:
        robot = Robot(robot)
    except ValueError:
        raise ValueError(f"unknown robot {robot!r}; choose from {[r.value for r in Robot]}") from None
    try:
        integrator = Integrator(integrator)
    except ValueError:
        raise ValueError(f"unknown integrator {integrator!r}; choose from {[i.value for i in Integrator]}") from None
    lib = load_library(robot.value, integrator.value, generated_dir)
    return Model(lib, robot, integrator, params, dt)
