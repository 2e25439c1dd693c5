"""State filter and online parameter identification for any generated model (issue 23, item 5).

    est = ModelEstimator(model, params, dt, ModelEstimationOptions(identify=("mp", "bc")))
    x_hat = est.observe(z)          # a measurement z (nx,) at a knot -> the state to plan from
    est.applied(u)                  # the control (nu,) that acts over the coming knot
    est.params_update()             # a new Params (the identified entries replaced) or None

One extended Kalman filter on the augmented state s = [x; theta] (theta: the parameters named in
``identify``, in the units of the model's Params), from the model's specification alone: the
prediction is the generated step x+ = F(x, u; p(theta)) over the knot dt, its transition
[[F_x, F_p[:, theta]], [0, I]] the generated step_jac (codegen.bundle: exact derivatives,
with respect to the named parameters too), theta a random walk. Every state is measured
(z = x + v): the update is the standard one with H = [I 0], the covariance in Joseph form. Noise
(all in the states' units):
  * measurement: meas_std per state (one number: every state), v ~ N(0, diag(meas_std^2));
  * process: process_std per state per sqrt(s) (the model's error), Q_x = diag(process_std^2) dt;
  * parameters: prior std param_rel_std |theta_0| (param_abs_std where theta_0 = 0), walk
    param_walk_rel |theta_0| (or param_walk_abs) per sqrt(s).
An innovation whose normalised square exceeds chi-square(nx)'s NIS_PROBABILITY quantile (a disturbance the model does not know)
inflates the state's predicted covariance, not the parameters'. The parameters are kept in
[0, inf) when ``nonnegative`` (masses, inertias, friction coefficients). The controller adopts the
estimate every ``update_every`` knots after ``min_knots`` knots (RecedingHorizonController calls
params_update after every observe).

The arm keeps its own estimator (ddp_runtime.arm.estimation: least squares on the base parameters
of eq. 4.1, the friction filter, the torque bias), which measured better on the arm's target
campaigns (docs/estimation.md, "Measured on the arm": 95 / 100 against 40 / 100 pendubot runs,
96 / 100 against 20 / 100 acrobot runs); this one serves every other model and a user's.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .model import Model
from .types import Params
from .options_schema import default

#: the innovation gate's probability: a normalised innovation square above chi-square(nx)'s quantile
#: of it is treated as a disturbance the model does not know (the state's covariance inflated)
NIS_PROBABILITY = 0.999

#: PeriodModelEstimator(restore=True): a snapshot of the identified parameters every this many periods
RESTORE_EVERY = 25
#: PeriodModelEstimator(restore=True): the snapshot restored was taken at least this many periods
#: before the first failed innovation of the window that started the gated stretch (a disturbance
#: moves the estimate a little before its innovations fail the NIS gate)
RESTORE_MARGIN = 50


def _per_state(name: str, value, nx: int) -> np.ndarray:
    v = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, bool) else np.array([])
    if v.ndim != 1 or v.size not in (1, nx) or not np.isfinite(v).all() or (v < 0).any():
        raise ValueError(f"{name} must be a number >= 0 or one per state ({nx}), got {value!r}")
    return np.broadcast_to(v, (nx,)).astype(float)


@dataclass(frozen=True)
class ModelEstimationOptions:
    """identify: names of the model's parameters estimated online (empty: the state filter only);
    meas_std, process_std: (nx,) or one number, states' units (process: per sqrt(s)); the
    parameters' prior and random walk relative to their nominal value (absolute where it is 0);
    update_every, min_knots: when the controller adopts the estimate (knots); nonnegative: keep
    the identified parameters >= 0."""

    identify: tuple = ()
    meas_std: object = default("model_estimation.meas_std")
    process_std: object = default("model_estimation.process_std")
    param_rel_std: float = default("model_estimation.param_rel_std")
    param_abs_std: float = default("model_estimation.param_abs_std")
    param_walk_rel: float = default("model_estimation.param_walk_rel")
    param_walk_abs: float = default("model_estimation.param_walk_abs")
    update_every: int = default("model_estimation.update_every")
    min_knots: int = default("model_estimation.min_knots")
    nonnegative: bool = default("model_estimation.nonnegative")

    def __post_init__(self):
        ident = self.identify
        if isinstance(ident, str):
            ident = tuple(n.strip() for n in ident.split(",") if n.strip())
        if not isinstance(ident, (tuple, list)) or not all(isinstance(n, str) for n in ident) \
                or len(set(ident)) != len(ident):
            raise ValueError(f"identify must be distinct parameter names, got {self.identify!r}")
        object.__setattr__(self, "identify", tuple(ident))
        for name in ("param_rel_std", "param_abs_std", "param_walk_rel", "param_walk_abs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("update_every", "min_knots"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1 (knots), got {v!r}")
        if not isinstance(self.nonnegative, bool):
            raise ValueError(f"nonnegative must be true or false, got {self.nonnegative!r}")


class ModelEstimator:
    """The Estimator (ddp_runtime.mpc.Estimator) of any model: see the module docstring."""

    def __init__(self, model: Model, params, dt: float, options: ModelEstimationOptions = ModelEstimationOptions()):
        if not isinstance(options, ModelEstimationOptions):
            raise TypeError(f"options must be a ModelEstimationOptions, got {type(options).__name__}")
        self._init_args = (model, params, dt, options)
        names = model.param_names
        unknown = [n for n in options.identify if n not in names]
        if unknown:
            raise ValueError(f"identify: model {model.name!r} has no parameter {', '.join(map(repr, unknown))}; "
                             f"it has {', '.join(names)}")
        fixed = [n for n in options.identify if model.info["params"][names.index(n)].get("fixed")]
        if fixed:
            raise ValueError(f"identify: {', '.join(map(repr, fixed))} of model {model.name!r} is fixed (its "
                             f"expressions assume the default value)")
        self.model, self.options, self.dt = model, options, float(dt)
        nx = model.nx
        from scipy.stats import chi2
        self._gate = float(chi2.ppf(NIS_PROBABILITY, nx))
        self._R = np.diag(_per_state("meas_std", options.meas_std, nx) ** 2) + 1e-12 * np.eye(nx)
        self._Qx = np.diag(_per_state("process_std", options.process_std, nx) ** 2) * self.dt
        self._p0 = np.array(model.check_params(params).vector(), dtype=float)
        self._idx = np.array([names.index(n) for n in options.identify], dtype=int)
        theta0 = self._p0[self._idx]
        prior = np.where(theta0 != 0, options.param_rel_std * np.abs(theta0), options.param_abs_std)
        walk = np.where(theta0 != 0, options.param_walk_rel * np.abs(theta0), options.param_walk_abs)
        self._P_theta0 = np.diag(prior ** 2)
        self._Q_theta = np.diag(walk ** 2) * self.dt
        self.theta = theta0.copy()
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self._u: np.ndarray | None = None
        self.knots = 0  # measurements filtered
        self.inflations = 0  # innovations that failed the NIS gate
        self.restarts = 0  # non-finite predictions: the state restarted from the measurement
        self._since_update = 0
        self.updates: list[tuple[int, np.ndarray]] = []  # (knots, theta) of every adopted estimate

    def reset(self) -> None:
        self.__init__(*self._init_args)

    @property
    def nominal_params(self) -> Params:
        """The model's parameters it started from (the identified ones at their prior mean)."""
        return Params(self.model.param_names, self._p0.copy())

    @property
    def params(self) -> Params:
        """The model's parameters with the current estimate of the identified ones."""
        p = self._p0.copy()
        p[self._idx] = self.theta
        return Params(self.model.param_names, p)

    def applied(self, u: np.ndarray) -> None:
        self._u = np.asarray(u, dtype=float).copy()

    def observe(self, z: np.ndarray) -> np.ndarray:
        """The filtered state (nx,) after the measurement z (nx,) taken one knot after the previous."""
        z = np.asarray(z, dtype=float)
        nx, nt = self.model.nx, self.theta.size
        self.knots += 1
        self._since_update += 1
        if self.x is None or self._u is None:
            self.x = z.copy()
            self.P = np.zeros((nx + nt, nx + nt))
            self.P[:nx, :nx], self.P[nx:, nx:] = self._R, self._P_theta0
            return self.x.copy()
        d = self.model.step_jacobians(self.x, self._u, self.params, self.dt)
        Phi = np.eye(nx + nt)
        Phi[:nx, :nx] = d.F_x
        Phi[:nx, nx:] = d.F_p[:, self._idx]
        P_pred = Phi @ self.P @ Phi.T
        P_pred[:nx, :nx] += self._Qx
        P_pred[nx:, nx:] += self._Q_theta
        innovation = z - d.x_next
        S = P_pred[:nx, :nx] + self._R
        nis = float(innovation @ np.linalg.solve(S, innovation))
        if nis > self._gate:
            f = nis / self._gate
            P_pred[:nx, :nx] *= f
            P_pred[:nx, nx:] *= math.sqrt(f)
            P_pred[nx:, :nx] *= math.sqrt(f)
            S = P_pred[:nx, :nx] + self._R
            self.inflations += 1
        K = np.linalg.solve(S, P_pred[:nx, :]).T  # (nx + nt, nx)
        s = np.concatenate([d.x_next, self.theta]) + K @ innovation
        I_KH = np.eye(nx + nt)
        I_KH[:, :nx] -= K
        P = I_KH @ P_pred @ I_KH.T + K @ self._R @ K.T
        if not (np.isfinite(s).all() and np.isfinite(P).all()):
            self.restarts += 1
            self.x = z.copy()
            self.P[:nx, :] = 0.0
            self.P[:, :nx] = 0.0
            self.P[:nx, :nx] = self._R
            return self.x.copy()
        self.x, self.P = s[:nx], P
        theta = s[nx:]
        self.theta = np.maximum(theta, 0.0) if self.options.nonnegative else theta
        return self.x.copy()

    def params_update(self) -> Params | None:
        """The model's parameters with the identified ones every update_every knots from min_knots
        on; None otherwise or without parameters to identify."""
        o = self.options
        if self.theta.size == 0 or self.knots < o.min_knots or self._since_update < o.update_every:
            return None
        self._since_update = 0
        self.updates.append((self.knots, self.theta.copy()))
        return self.params

    def std(self) -> np.ndarray:
        """(n_identified,) the identified parameters' standard deviations (their units)."""
        if self.P is None:
            return np.sqrt(np.diag(self._P_theta0))
        nx = self.model.nx
        return np.sqrt(np.maximum(np.diag(self.P)[nx:], 0.0))

    def summary(self) -> dict:
        """JSON-ready: what was identified, its final estimate and std, the filter's events."""
        return {"identify": list(self.options.identify), "nominal": self._p0[self._idx].tolist(),
                "final": self.theta.tolist(), "std": self.std().tolist(), "knots": self.knots,
                "updates": len(self.updates), "inflations": self.inflations, "restarts": self.restarts}


class PeriodModelEstimator:
    """A ModelEstimator fed every control period (the estimators.py protocol: ``filters_every_period``,
    ``period_input(u, dt)``), so it can be a part of an estimators.EstimatorChain (the RealAIGym
    entry's, issue 22 item 3). Its filter steps over the period ``dt`` it was built with (the
    benchmark's 2 ms); update_every / min_knots count periods.

    state: what ``observe`` returns: "ekf" its filtered state (it replaces a velocity observer), or
    "pass" the measurement it was given (identification only: a velocity observer after it in the
    chain still estimates the state). ``params_update`` is the ModelEstimator's (the chain hands it
    to the MPC, which adopts it, and to the other parts that have ``set_params``). bound > 0: each
    identified parameter clipped to its nominal value +- bound prior standard deviations.
    gate in (0, 1]: while more than that fraction of the last ``gate_window`` periods' innovations
    failed the filter's NIS gate (a consistent filter fails it at 1 - NIS_PROBABILITY of them), the
    model does not explain the measurements (e.g. unmodelled friction) and ``params_update`` hands
    out the nominal parameters instead of the estimate (``gated``: how many times); 0: off.
    restore (with gate > 0): such a gated stretch (the window's failed fraction above gate) means the
    filter has been explaining a disturbance with the parameters, so when it ends the identified
    parameters and their covariance go back to a snapshot from before the failures began (their
    cross-covariance with the state zeroed: the snapshot's information about the state is not kept;
    ``restored``: how many times). A snapshot (theta, P_theta) is taken every RESTORE_EVERY periods
    outside the gated stretches (the last 2 gate_window periods' worth kept); at a stretch's start the
    one restored is the latest taken RESTORE_MARGIN periods or more before the window's first failed
    innovation (the prior when there is none). During the stretch the filter estimates on (the plans
    have the nominal parameters); what it learns there is dropped at the end."""

    filters_every_period = True

    def __init__(self, model: Model, params, dt: float, options: ModelEstimationOptions, state: str = "pass",
                 bound: float = 0.0, gate: float = 0.0, gate_window: int = 250, restore: bool = False):
        if state not in ("ekf", "pass"):
            raise ValueError(f"state must be 'ekf' or 'pass', got {state!r}")
        if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not (math.isfinite(bound) and bound >= 0):
            raise ValueError(f"bound must be a finite number >= 0, got {bound!r}")
        if isinstance(gate, bool) or not isinstance(gate, (int, float)) or not 0 <= gate <= 1:
            raise ValueError(f"gate must be a fraction in [0, 1] (0: off), got {gate!r}")
        if isinstance(gate_window, bool) or not isinstance(gate_window, int) or gate_window < 1:
            raise ValueError(f"gate_window must be an integer >= 1 (periods), got {gate_window!r}")
        if not isinstance(restore, bool) or (restore and gate == 0):
            raise ValueError(f"restore must be true or false, and true only with gate > 0, got {restore!r} "
                             f"(gate {gate!r})")
        self.ekf = ModelEstimator(model, params, dt, options)
        self.restore = restore
        self._snaps = deque(maxlen=2 * gate_window // RESTORE_EVERY + 2)  # (period, theta, P_theta)
        self._back_to = None  # in a gated stretch (restore): the snapshot it ends with
        self.state = state
        self.gate, self._failed = float(gate), deque(maxlen=gate_window)
        self._n_failed = 0  # sum(self._failed), kept as the window slides
        self.gated = 0
        self.restored = 0
        self._calls = 0  # periods observed
        # bound > 0: each parameter kept within nominal +- bound prior stds (noisy measurements
        # otherwise drive the estimate to models the plans cannot swing up with)
        theta0, sd = self.ekf.theta.copy(), self.ekf.std()  # the prior's: no update yet
        self._theta0 = theta0
        self._lo, self._hi = (theta0 - bound * sd, theta0 + bound * sd) if bound > 0 else (None, None)

    def reset(self) -> None:
        self.ekf.reset()
        self._failed.clear()
        self._n_failed = 0
        self.gated = 0
        self.restored = 0
        self._calls = 0
        self._snaps.clear()
        self._back_to = None

    def period_input(self, u, dt: float) -> None:
        self.ekf.applied(np.atleast_1d(np.asarray(u, dtype=float)))

    def applied(self, u) -> None:
        """The knot's mean control: not used (period_input takes every period's control)."""

    def observe(self, x: np.ndarray) -> np.ndarray:
        before = self.ekf.inflations
        x_hat = self.ekf.observe(x)
        failed = self.ekf.inflations > before
        if len(self._failed) == self._failed.maxlen:
            self._n_failed -= self._failed[0]
        self._failed.append(failed)
        self._n_failed += failed
        if self._lo is not None:
            self.ekf.theta = np.clip(self.ekf.theta, self._lo, self._hi)
        self._calls += 1
        if self.restore:
            self._restore_step()
        return x_hat if self.state == "ekf" else np.asarray(x, dtype=float).copy()

    def observe_between(self, x: np.ndarray) -> np.ndarray:
        return self.observe(x)

    @property
    def failed_fraction(self) -> float:
        """The fraction of the last gate_window periods' innovations that failed the NIS gate (0
        before any)."""
        return self._n_failed / len(self._failed) if self._failed else 0.0

    @property
    def inconsistent(self) -> bool:
        """Gated: the window is full and more than gate of its innovations failed the NIS gate."""
        return self.gate > 0 and len(self._failed) == self._failed.maxlen and self.failed_fraction > self.gate

    def _restore_step(self) -> None:
        """After each period's update (restore): a gated stretch starting picks its snapshot, one
        ending puts it back; outside the stretches a snapshot every RESTORE_EVERY periods."""
        if self.inconsistent and self._back_to is None:
            self._back_to = self._snapshot_before(self._first_failed_period() - RESTORE_MARGIN)
        elif not self.inconsistent and self._back_to is not None:
            self._put_back(*self._back_to)
            self._back_to = None
            self.restored += 1
        if self._back_to is None and self._calls % RESTORE_EVERY == 0:
            nx = self.ekf.model.nx
            self._snaps.append((self._calls, self.ekf.theta.copy(), self.ekf.P[nx:, nx:].copy()))

    def _first_failed_period(self) -> int:
        """The period (1-based, as _calls) of the window's first failed innovation."""
        first = next(i for i, failed in enumerate(self._failed) if failed)
        return self._calls - len(self._failed) + 1 + first

    def _snapshot_before(self, period: int) -> tuple[np.ndarray, np.ndarray]:
        """(theta, P_theta) of the latest snapshot taken at or before ``period``; the prior if none."""
        for k, theta, P_theta in reversed(self._snaps):
            if k <= period:
                return theta, P_theta
        return self._theta0.copy(), self.ekf._P_theta0.copy()

    def _put_back(self, theta: np.ndarray, P_theta: np.ndarray) -> None:
        """The identified parameters and their covariance set to a snapshot, uncorrelated with the state."""
        nx = self.ekf.model.nx
        self.ekf.theta = theta.copy()
        self.ekf.P[nx:, nx:] = P_theta
        self.ekf.P[:nx, nx:] = 0.0
        self.ekf.P[nx:, :nx] = 0.0

    def params_update(self):
        p = self.ekf.params_update()
        if p is None or not self.inconsistent:
            return p
        self.gated += 1  # inconsistent: the nominal model
        return self.ekf.nominal_params

    def shift(self, d: np.ndarray) -> None:
        if self.ekf.x is not None:
            self.ekf.x = self.ekf.x - d

    def plan_state(self):
        return None

    def summary(self) -> dict:
        return {**self.ekf.summary(), "gated": self.gated, "restored": self.restored}
