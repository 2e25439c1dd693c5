"""Public API to a generated model: step, derivatives, costs, horizon-wide calls.

    model = load_model("pendubot", "rk4")          # a model name (or the arm's Robot) and an Integrator
    x1 = model.step(x, u)                            # x (nx,), u (nu,) in the units of model.info
    d = model.knot(x, u, weights)                    # KnotDerivatives (F_x (nx,nx), F_u (nx,nu), l_*)
    h = model.knot_hess(x, u, lam)                   # Hessians of lam'F (eqs. 2.9-2.11 terms)

Sizes, state / control / parameter names and the default task come from the manifest
(``model.info``, ``model.task``); no CasADi is needed at run time.

Every public method validates its arguments (shape, finiteness) and raises ValueError naming
the problem. The solver uses ``model.fn(name)`` (raw CompiledFunctions) in its hot loops.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .functions import CompiledFunction, GeneratedLibraryError, Library, load_library
from .types import Bounds, CostWeights, Integrator, Params, StateBounds, as_array, check_psd


def _knot(out) -> "KnotDerivatives":
    xn, Fx, Fu, l, lx, lu, lxx, luu, lux = out
    return KnotDerivatives(xn.ravel(), Fx, Fu, float(l[0, 0]), lx.ravel(), lu.ravel(), lxx, luu, lux)


@dataclass(frozen=True)
class StepJacobians:
    """One step x_next = F(x, u; p) (nx,) and its Jacobians F_x (nx, nx), F_u (nx, nu) and F_p
    (nx, np) (columns in the model's parameter order), of the generated step_jac."""

    x_next: np.ndarray
    F_x: np.ndarray
    F_u: np.ndarray
    F_p: np.ndarray


class Stepper:
    """x_next (nx,) = F(x, u) over dt seconds (the generated ``step``) with the parameters fixed at
    construction (Model.stepper). ``step(x, u, dt=None)``: x (nx,), u (nu,) or a number when nu = 1,
    dt [s] (None: the stepper's). Shapes are checked; values are not (a NaN state gives a NaN step,
    which the caller tests for): the same numbers as Model.step on valid inputs."""

    def __init__(self, fn, p: np.ndarray, dt: float, nx: int, nu: int):
        self._fn, self.nx, self.nu, self.dt = fn, nx, nu, float(dt)
        self._x, self._u, self._dtb = fn.inp["x"], fn.inp["u"], fn.inp["dt"]
        fn.inp["p"][:] = p
        self._out = fn.out["x_next"]

    def step(self, x, u, dt: float | None = None) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape != (self.nx,) or u.size != self.nu:
            raise ValueError(f"step: x must have shape ({self.nx},) and u {self.nu} entries, got {x.shape} and "
                             f"{u.shape}")
        self._x[:] = x
        self._u[:] = u.reshape(-1)
        self._dtb[0] = self.dt if dt is None else dt
        self._fn.run()
        return self._out.copy()


class EnergyMeter:
    """E(x) (J) of the generated ``energy`` with the parameters fixed at construction
    (Model.energy_meter), on buffers of its own: for loops over a plan's knots, where
    Model.energy's per-call validation costs more than the function. x (nx,), checked by shape."""

    def __init__(self, fn, p: np.ndarray, nx: int):
        self._fn, self.nx = fn, nx
        self._x = fn.inp["x"]
        fn.inp["p"][:] = p
        self._out = fn.out["E"]

    def __call__(self, x) -> float:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"energy: x must have shape ({self.nx},), got {x.shape}")
        self._x[:] = x
        self._fn.run()
        return float(self._out[0])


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


@dataclass(frozen=True)
class Task:
    """A model's default task (codegen.spec.Task, read from the manifest): x0, target (nx,),
    the control box u_min, u_max (nu,) and the control reference u_ref (nu,), weights P, R, P_N
    (diagonals), success_tol (nx,), horizon, dt, duration, success_window and the hold mode's
    hold_P / hold_enter / hold_exit (nx,) or None."""

    x0: np.ndarray
    target: np.ndarray
    u_max: np.ndarray
    P: np.ndarray
    R: np.ndarray
    P_N: np.ndarray
    success_tol: np.ndarray
    horizon: int
    dt: float
    duration: float
    success_window: float
    hold_P: np.ndarray | None
    hold_enter: np.ndarray | None
    hold_exit: np.ndarray | None
    u_min: np.ndarray
    u_ref: np.ndarray

    @classmethod
    def from_manifest(cls, t: dict) -> "Task":
        arr = lambda v: None if v is None else np.array(v, dtype=float)  # noqa: E731
        return cls(arr(t["x0"]), arr(t["target"]), arr(t["u_max"]), arr(t["P"]), arr(t["R"]), arr(t["P_N"]),
                   arr(t["success_tol"]), int(t["horizon"]), float(t["dt"]), float(t["duration"]),
                   float(t["success_window"]), arr(t.get("hold_P")), arr(t.get("hold_enter")),
                   arr(t.get("hold_exit")), arr(t["u_min"]), arr(t["u_ref"]))

    def weights(self) -> CostWeights:
        """The task's cost; its control reference only when the task has one (not all zero)."""
        return CostWeights.diagonal(self.P, self.R, self.P_N, self.target, self.u_ref if self.u_ref.any() else None)

    def bounds(self) -> Bounds:
        return Bounds(self.u_min.copy(), self.u_max.copy())


class Model:
    """A loaded (model, integrator) library with physical parameters and a time step.

    ``info`` is the manifest's description (names, units, angles, actuation); ``task`` the
    default task; ``param_names`` the order of the parameter vector."""

    def __init__(self, library: Library, integrator: Integrator, params=None, dt: float = 0.01):
        self.library = library
        self.info = library.info
        self.name = self.info["name"]
        self.integrator = integrator
        self.nx = library.nx
        self.nu = library.nu
        self.param_names = tuple(p["name"] for p in self.info["params"])
        self.state_names = tuple(s["name"] for s in self.info["states"])
        self.angles = np.array([bool(s["angle"]) for s in self.info["states"]])
        #: the states whose cost error is 2 pi periodic (the angles of a cost_form "periodic" model;
        #: libraries built before the field existed are quadratic): (nx,) booleans
        self.periodic = self.angles & (self.info.get("cost_form", "quadratic") == "periodic")
        self.task = Task.from_manifest(self.info["task"])
        self.params = self.default_params() if params is None else self.check_params(params)
        self.dt = check_dt(dt)
        self._fns: dict[str, CompiledFunction] = {}
        #: the model's own inequalities (codegen.spec.Constraint as dicts: name, unit, enabled): path
        #: g(x, u) <= 0 at knots 0..N-1, terminal h(x_N) <= 0 (libraries built before: none)
        self.path_constraints = tuple(self.info.get("path_constraints", ()))
        self.terminal_constraints = tuple(self.info.get("terminal_constraints", ()))
        self.ng, self.nh = len(self.path_constraints), len(self.terminal_constraints)
        self._default_switches = self._switches(None)  # (g_on, h_on) of the inequalities enabled by default
        self._jac_fn: CompiledFunction | None = None  # step_jacobians' own step_jac buffers

    def default_params(self) -> Params:
        return Params(self.param_names, [p["default"] for p in self.info["params"]])

    def check_params(self, params):
        """params (any object with ``names`` and ``vector()``, e.g. Params or the arm's
        PhysicalParams) if its names are this model's, else TypeError / ValueError."""
        if not (hasattr(params, "vector") and hasattr(params, "names")):
            raise TypeError(f"params must be a Params (or the arm's PhysicalParams), got {type(params).__name__}")
        if tuple(params.names) != self.param_names:
            raise ValueError(f"params are named {tuple(params.names)} but model {self.name!r} takes {self.param_names}")
        check_fixed(self.info, params.vector())
        return params

    # -- raw access -----------------------------------------------------------------------
    def fn(self, name: str) -> CompiledFunction:
        """The CompiledFunction ``name`` (cached; buffers owned by this Model, not thread-safe)."""
        if name not in self._fns:
            self._fns[name] = self.library.function(name)
        return self._fns[name]

    # -- validation helpers ----------------------------------------------------------------
    def _x(self, x, name="x"):
        return as_array(name, x, (self.nx,))

    def _u(self, u, name="u"):
        return as_array(name, u, (self.nu,))

    def _p(self, params):
        return (self.params if params is None else self.check_params(params)).vector()

    def _dt(self, dt):
        return self.dt if dt is None else check_dt(dt)

    def _w(self, weights):
        if not isinstance(weights, CostWeights):
            raise TypeError(f"weights must be a CostWeights, got {type(weights).__name__}")
        if weights.nu != self.nu or weights.nx != self.nx:
            raise ValueError(f"weights are for nx = {weights.nx}, nu = {weights.nu} but model {self.name!r} has "
                             f"nx = {self.nx}, nu = {self.nu}")
        return weights.with_target(self.task.target)

    def _squash_bounds(self, bounds):
        if not isinstance(bounds, Bounds) or bounds.nu != self.nu:
            raise ValueError(f"squashing needs Bounds with nu = {self.nu}")
        if not bounds.finite:
            raise ValueError("squashing (eq. 3.2) needs finite bounds")
        if (bounds.u_max <= bounds.u_min).any():
            raise ValueError("squashing needs u_min < u_max")
        return bounds

    # -- per-step evaluation ---------------------------------------------------------------
    def step(self, x, u, params=None, dt: float | None = None) -> np.ndarray:
        """x_next (nx,) = F(x, u) over dt seconds (Euler eq. 2.1 or RK4)."""
        return self.fn("step")(self._x(x), self._u(u), self._p(params), self._dt(dt))[0].ravel()

    def stepper(self, params=None, dt: float | None = None) -> "Stepper":
        """The step bound to ``params`` and a default ``dt`` (validated once), on buffers of its own:
        for estimators that step every control period (the observer, the delay predictor), where
        Model.step's per-call validation costs more than the step."""
        return Stepper(self.library.function("step"), self._p(params), self._dt(dt), self.nx, self.nu)

    def step_jacobians(self, x, u, params=None, dt: float | None = None) -> "StepJacobians":
        """The step over dt seconds and its Jacobians, without a cost expansion (state filters,
        online identification): the generated step_jac (codegen.bundle), on its own buffers."""
        f = self._jac_fn
        if f is None:
            if not self.library.has("step_jac"):
                raise GeneratedLibraryError(f"model {self.name!r}: its library has no step_jac (built by an older "
                                            f"version); rebuild it (python -m codegen --model {self.name})")
            f = self._jac_fn = self.library.function("step_jac")
        f.inp["x"][:] = self._x(x)
        f.inp["u"][:] = self._u(u)
        f.inp["p"][:] = self._p(params)
        f.inp["dt"][:] = self._dt(dt)
        f.run()
        o = f.out
        return StepJacobians(o["x_next"].copy(), o["F_x"].reshape(self.nx, self.nx, order="F").copy(),
                             o["F_u"].reshape(self.nx, self.nu, order="F").copy(),
                             o["F_p"].reshape(self.nx, len(self.param_names), order="F").copy())

    def continuous(self, x, u, params=None) -> np.ndarray:
        """xdot (nx,) = f(x, u) of section 4.3.1."""
        return self.fn("dynamics")(self._x(x), self._u(u), self._p(params))[0].ravel()

    def energy(self, x, params=None) -> float:
        """Total mechanical energy (J) of the specification's energy function."""
        if not self.library.has("energy"):
            raise ValueError(f"model {self.name!r} has no energy function")
        return float(self.fn("energy")(self._x(x), self._p(params))[0][0, 0])

    def energy_meter(self, params=None) -> EnergyMeter:
        """Model.energy bound to ``params`` (validated once), on buffers of its own."""
        if not self.library.has("energy"):
            raise ValueError(f"model {self.name!r} has no energy function")
        return EnergyMeter(self.library.function("energy"), self._p(params), self.nx)

    def points(self, x, params=None) -> np.ndarray:
        """(k, 2) planar points of the specification's kinematics (for drawing)."""
        if not self.library.has("kinematics"):
            raise ValueError(f"model {self.name!r} has no kinematics")
        return self.fn("kinematics")(self._x(x), self._p(params))[0].T.copy()

    def knot(self, x, u, weights: CostWeights, params=None, dt=None, P=None,
             squash: Bounds | None = None, state_bounds: StateBounds | None = None, y_lo=None, y_hi=None,
             rho: float = 1.0, y_g=None, g_on=None) -> KnotDerivatives:
        """Derivatives at one knot. P (nx, nx) overrides weights.P (time-varying stage weight).

        With ``squash`` bounds, ``u`` is the unsquashed v and the dynamics see S(v) (eq. 3.2). With
        ``state_bounds`` the cost has their augmented-Lagrangian term (codegen/cost.py) with
        multipliers y_lo, y_hi (nx,) >= 0 (None: zero) and penalty rho > 0; the model's path
        inequalities' term has multipliers y_g (ng,) (None: zero) and switches g_on (ng,) (None:
        the model's defaults, constraint_switches()).
        """
        w = self._w(weights)
        Pk = w.P if P is None else check_psd("P", as_array("P", P, (self.nx, self.nx)))
        args = [self._x(x), self._u(u), self._p(params), self._dt(dt), w.x_ref, Pk, w.R]
        al = self._al(state_bounds, y_lo, y_hi, rho)
        ga = self._ineq(self.ng, y_g, g_on, self._default_switches[0], "y_g")
        if squash is not None:
            b = self._squash_bounds(squash)
            return _knot(self.fn("knot_sq")(*args, cost_reference(w, b), *al, b.u_min, b.u_max, *ga))
        return _knot(self.fn("knot")(*args, cost_reference(w, None), *al, *ga))

    @property
    def constraint_names(self) -> tuple[str, ...]:
        """The model's own inequalities' names: the path ones, then the terminal ones."""
        return tuple(c["name"] for c in self.path_constraints + self.terminal_constraints)

    def constraint_switches(self, on=None) -> tuple[np.ndarray, np.ndarray]:
        """(g_on (ng,), h_on (nh,)) in {0, 1}: the inequalities named in ``on`` (None: those the
        model enables by default); ValueError naming an unknown one."""
        if on is None:
            return self._default_switches[0].copy(), self._default_switches[1].copy()
        return self._switches(on)

    def _switches(self, on) -> tuple[np.ndarray, np.ndarray]:
        if on is None:
            names = [c["name"] for c in self.path_constraints + self.terminal_constraints if c.get("enabled", True)]
        else:
            names = [on] if isinstance(on, str) else list(on)
            unknown = [n for n in names if n not in self.constraint_names]
            if unknown:
                has = ", ".join(self.constraint_names) or "none"
                raise ValueError(f"model {self.name!r} has no constraint {', '.join(map(repr, unknown))} (it has {has})")
        g_on = np.array([float(c["name"] in names) for c in self.path_constraints])
        h_on = np.array([float(c["name"] in names) for c in self.terminal_constraints])
        return g_on, h_on

    def path_g(self, x, u, params=None) -> np.ndarray:
        """g(x, u) (ng,) of the model's path inequalities g <= 0 (u: the control applied)."""
        return self.fn("path_g")(self._x(x), self._u(u), self._p(params))[0].ravel()

    def path_g_along(self, X, U, params=None) -> np.ndarray:
        """G (N, ng): g(x^i, u^i) at knots 0..N-1 of a trajectory X (N+1 or N, nx), U (N, nu) (the
        controls applied), in one validation and one loop over the generated function's buffers
        (the augmented-Lagrangian loop's multiplier update, every outer iteration)."""
        U = np.asarray(U, dtype=float)
        N = U.shape[0]
        X = as_array("X", np.asarray(X, dtype=float)[:N], (N, self.nx))
        U = as_array("U", U, (N, self.nu))
        G = np.empty((N, self.ng))
        if self.ng == 0:
            return G
        fn = self.fn("path_g")
        fn.inp["p"][:] = self._p(params)
        x_in, u_in, g_out = fn.inp["x"], fn.inp["u"], fn.out["g"]
        for i in range(N):
            x_in[:] = X[i]
            u_in[:] = U[i]
            fn.run()
            G[i] = g_out
        return G

    def terminal_h(self, x, params=None) -> np.ndarray:
        """h(x) (nh,) of the model's terminal inequalities h <= 0."""
        return self.fn("terminal_h")(self._x(x), self._p(params))[0].ravel()

    def _ineq(self, n, y, on, default_on, name):
        """The inequality inputs of one knot: multipliers y (n,) >= 0 (None: 0), switches (n,) (None: default_on)."""
        yv = np.zeros(n) if y is None else as_array(name, y, (n,))
        if (yv < 0).any():
            raise ValueError(f"the multipliers {name} must be >= 0")
        onv = default_on if on is None else as_array(f"{name} switches", on, (n,))
        return [yv, onv]

    def _al(self, state_bounds, y_lo, y_hi, rho) -> list:
        """The state-bound inputs of one knot: x_min, x_max, y_lo, y_hi, rho (validated)."""
        sb = StateBounds.none(self.nx) if state_bounds is None else state_bounds
        if not isinstance(sb, StateBounds) or sb.nx != self.nx:
            raise ValueError(f"state_bounds must be a StateBounds with {self.nx} entries")
        ys = [np.zeros(self.nx) if y is None else as_array(n, y, (self.nx,)) for n, y in (("y_lo", y_lo), ("y_hi", y_hi))]
        if any((y < 0).any() for y in ys):
            raise ValueError("the state bounds' multipliers y_lo, y_hi must be >= 0")
        if not (isinstance(rho, (int, float, np.floating)) and np.isfinite(rho) and rho > 0):
            raise ValueError(f"the penalty rho must be a finite number > 0, got {rho!r}")
        return [sb.x_min, sb.x_max, ys[0], ys[1], float(rho)]

    def knot_hess(self, x, u, lam, params=None, dt=None, squash: Bounds | None = None) -> SecondOrder:
        """Hessians of lam'F(x, u) (the V_x' F_xx, V_x' F_uu, V_x' F_ux terms of eqs. 2.9-2.11)."""
        args = [self._x(x), self._u(u), self._p(params), self._dt(dt), self._x(lam, "lam")]
        if squash is not None:
            b = self._squash_bounds(squash)
            return SecondOrder(*self.fn("knot_hess_sq")(*args, b.u_min, b.u_max))
        return SecondOrder(*self.fn("knot_hess")(*args))

    def terminal(self, x, weights: CostWeights, state_bounds: StateBounds | None = None, y_lo=None, y_hi=None,
                 rho: float = 1.0, y_h=None, h_on=None, params=None) -> tuple[float, np.ndarray, np.ndarray]:
        """(l_f, l_f_x (nx,), l_f_xx (nx, nx)) of the terminal cost (with the state-bound term as in
        knot, and the terminal inequalities' with multipliers y_h (nh,), switches h_on (nh,))."""
        w = self._w(weights)
        ha = self._ineq(self.nh, y_h, h_on, self._default_switches[1], "y_h")
        lf, lf_x, lf_xx = self.fn("terminal")(self._x(x), w.x_ref, w.P_N, *self._al(state_bounds, y_lo, y_hi, rho),
                                              *ha, self._p(params))
        return float(lf[0, 0]), lf_x.ravel(), lf_xx

    # -- horizon-wide ----------------------------------------------------------------------
    def horizon(self, X, U, weights: CostWeights, params=None, dt=None, P_seq=None,
                squash: Bounds | None = None, state_bounds: StateBounds | None = None, Y_lo=None, Y_hi=None,
                rho: float = 1.0, Y_g=None, g_on=None) -> HorizonDerivatives:
        """KnotDerivatives at knots 0..N-1 in one generated call (or a per-knot loop if N was
        not compiled). X (N+1, nx) or (N, nx), U (N, nu), P_seq optional (N, nx, nx); the state
        bounds' multipliers Y_lo, Y_hi (N or N+1, nx) (None: zero), as in knot."""
        U = np.asarray(U, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.nu:
            raise ValueError(f"U must be 2-D with shape (N, {self.nu}), got {U.shape}")
        N = U.shape[0]
        NX = self.nx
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
        Ys = [np.zeros((N + 1, NX)) if Y is None else np.asarray(Y, dtype=float) for Y in (Y_lo, Y_hi)]
        Ys = [np.vstack([Y, np.zeros((1, NX))]) if Y.shape == (N, NX) else Y for Y in Ys]
        for name_, Y in zip(("Y_lo", "Y_hi"), Ys):
            as_array(name_, Y, (N + 1, NX))
        al = [self._al(state_bounds, Ys[0][k], Ys[1][k], rho) for k in range(N)]
        YG = np.zeros((N, self.ng)) if Y_g is None else as_array("Y_g", Y_g, (N, self.ng))
        if (YG < 0).any():
            raise ValueError("the multipliers Y_g must be >= 0")
        gon = self._ineq(self.ng, None, g_on, self._default_switches[0], "y_g")[1]
        name = f"horizon_sq_{N}" if squash is not None else f"horizon_{N}"
        if self.library.has(name):
            hal = [al[0][0], al[0][1], Ys[0].T, Ys[1].T, al[0][4]]
            extra = ((cost_reference(w, b), *hal, b.u_min, b.u_max, YG.T, gon) if squash is not None
                     else (cost_reference(w, None), *hal, YG.T, gon))
            out = self.fn(name)(X.T, U.T, p, dtv, w.x_ref, stack_blocks(Ps), w.R, *extra)
            xn, Fx, Fu, l, lx, lu, lxx, luu, lux = out
            return HorizonDerivatives(xn.T.copy(), blocks(Fx, NX, NX, N), blocks(Fu, NX, nu, N), l.ravel(),
                                      lx.T.copy(), lu.T.copy(), blocks(lxx, NX, NX, N),
                                      blocks(luu, nu, nu, N), blocks(lux, nu, NX, N))
        knots = [self.knot(X[k], U[k], w, params, dt, Ps[k], squash, state_bounds, Ys[0][k], Ys[1][k], rho,
                           YG[k], gon) for k in range(N)]
        return HorizonDerivatives(*(np.array([getattr(d, f) for d in knots]) for f in
                                    ("x_next", "F_x", "F_u", "l", "l_x", "l_u", "l_xx", "l_uu", "l_ux")))


def cost_reference(weights: CostWeights, squash: Bounds | None) -> np.ndarray:
    """(nu,) the generated cost's u_ref input: weights.u_ref (zero without one); in squash mode
    (squash = the bounds) v_ref = S^-1(u_ref), and zero without a reference (the paper's v'Rv)."""
    if weights.u_ref is None:
        return np.zeros(weights.nu)
    return unsquash(weights.u_ref, squash) if squash is not None else weights.u_ref


def unsquash(u: np.ndarray, bounds: Bounds) -> np.ndarray:
    """v with S(v) = u (the inverse of eq. 3.2's S(v) = h tanh(v / h) + m, h = (u_max - u_min) / 2,
    m = (u_max + u_min) / 2): the squash mode's cost reference for the control reference u. u must
    lie strictly inside the box (ValueError otherwise); u = 0 in a symmetric box gives v = 0."""
    h = (bounds.u_max - bounds.u_min) / 2
    m = (bounds.u_max + bounds.u_min) / 2
    s = (np.asarray(u, dtype=float) - m) / h
    if not (np.abs(s) < 1).all():
        raise ValueError(f"squashing needs the control reference u_ref = {u} strictly inside the box "
                         f"[{bounds.u_min}, {bounds.u_max}]")
    return h * np.arctanh(s)


def check_fixed(info: dict, vector) -> None:
    """ValueError when a parameter the model's expressions assume (manifest "fixed") has another value."""
    for i, p in enumerate(info["params"]):
        if p.get("fixed") and vector[i] != p["default"]:
            raise ValueError(f"model {info['name']!r} is built for {p['name']} = {p['default']:g} (its expressions "
                             f"omit it), got {vector[i]:g}; the arm's *_friction models take it")


def check_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"time step dt must be a number, got {dt!r}") from exc
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"time step dt must be positive and finite, got {dt}")
    return dt


#: earlier names of the arm's two test models
ALIASES = {"full": "arm_full", "linear": "arm_linear"}


def load_model(model, integrator: Integrator | str = Integrator.RK4, params=None, dt: float = 0.01,
               generated_dir: Path | None = None) -> Model:
    """Load the generated ``model`` (a name such as 'pendubot', 'acrobot', 'cartpole', a user
    model's name, or the arm's Robot) discretised by ``integrator`` ('euler', 'rk4'). Raises
    GeneratedLibraryError / StaleLibraryError with the advice to run `make codegen` when the
    library is missing or stale."""
    name = getattr(model, "value", model)
    if not isinstance(name, str):
        raise ValueError(f"model must be a model name, got {model!r}")
    name = ALIASES.get(name, name)
    try:
        integrator = Integrator(integrator)
    except ValueError:
        raise ValueError(f"unknown integrator {integrator!r}; choose from {[i.value for i in Integrator]}") from None
    lib = load_library(name, integrator.value, generated_dir)
    return Model(lib, integrator, params, dt)
