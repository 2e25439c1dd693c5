"""A controller anyone can drive: ``Controller.control(x, t) -> u`` at the control rate.

Two rates (issue 11). The plan's knots are ``dt`` apart (the model's step, e.g. 0.01 s); the
controller is called every ``control_dt`` s (e.g. 0.002 s, 500 Hz), with dt = n control_dt for an
integer n >= 1 (n = 1: one call per knot, today's loop, bit-identical). Every ``replan_every``
knots (default 1) it replans (one receding-horizon step of Algorithm 4, mpc.py); in between it
follows the plan's local policy

    u(t) = sat(u_ff,i + K_i (x - x_plan(t))),   knot i = floor((t - t_replan) / dt),

with u_ff,i held over its knot, as the model assumes (sat: clipping to the bounds; in squash mode
S(v_ff,i + K_i (x - x_plan)) of eq. 3.2; mode none: no limit). The reference x_plan(t) between
knots is, by ``interpolation``:
  "model"  (default) the controller's own model stepped from the plan's knot state X_i over the
           elapsed part of the knot, tau = t - t_i, with u_ff,i held: x_plan = F(X_i, U_i; tau)
           (one RK4 / Euler step of length tau, the generated ``step``);
  "linear" X_i + (tau / dt) (X_{i+1} - X_i).
(For a forward-Euler model both are the same.) The references of the knots the policy may use
are computed at the replan, so a policy call is an index, a mat-vec and a clip.

At a replan period the control is the plan's first control (the plan starts from the state the
controller planned from: the estimate, if it estimates), exactly as with one rate; in between the
policy sees the measurement x given to ``control`` (or, see below, the filter's estimate).

Estimation (the arm's OnlineEstimator assumes its dt): it stays at the knot rate. It observes the
measurement at every knot (also at knots without a replan) and is told, as the control held over
the previous knot, the mean of the controls applied during it (the zero-order-hold control the
knot-rate identification and filter model; exact for the identification's integrated equation,
an O(dt^2) approximation in the filter's prediction). Between knots it is not fed, unless it has
``filters_every_period`` true (the arm's with ``[estimation] filter_every_period``): then its
state filter takes every control period's measurement (``period_input(u, control_dt)`` after each
control, ``observe_between(x)`` between knots, its knot update over the last period), and the
policy uses the filtered state, at knots without a replan too; the identification stays at the knots.

Units once the rates differ:
  t, control_dt, dt                                  seconds;
  the closed loop's steps, StepRecord t / index,
  the plant's actuation delay (faults delay_steps),
  measurement noise and disturbance rows             control periods (control_dt);
  replan_every                                       knots (dt);
  the horizon N, the plan's X / U / K                knots (dt);
  the estimator's window / update_every /
  min_intervals                                      knots (it runs at the knot rate);
  a known, compensated delay (delay_compensation_steps) control periods = knots: only with n = 1;
  success_window, duration, impulse windows          seconds.

Safety: ``control`` always returns a finite u within the bounds (a non-finite raw control, from a
failed solve or a non-finite plan, becomes zero; clipping to the bounds happens here, and
mpc.run_closed_loop keeps a last line of defence). A non-finite state raises ValueError (nothing
sensible can be computed from it); a failing solve falls back to the shifted previous plan (mpc).

Example: examples/drive_controller.py drives it against a hand-written NumPy simulation.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from .mpc import RecedingHorizonController, safe_control
from .types import InputMode


class PlanInterpolation(str, Enum):
    MODEL = "model"
    LINEAR = "linear"


def control_ratio(dt: float, control_dt: float | None) -> int:
    """n = dt / control_dt, an integer >= 1 (control_dt None: n = 1); ValueError (one line) otherwise."""
    if control_dt is None:
        return 1
    if isinstance(control_dt, bool) or not isinstance(control_dt, (int, float, np.floating)) \
            or not math.isfinite(control_dt) or control_dt <= 0:
        raise ValueError(f"control_dt must be a positive number of seconds, got {control_dt!r}")
    if control_dt > dt * (1 + 1e-9):
        raise ValueError(f"control_dt ({control_dt:g} s) must not exceed the knot spacing dt ({dt:g} s)")
    n = int(round(dt / control_dt))
    if n < 1 or abs(n * control_dt - dt) > 1e-9 * dt:
        raise ValueError(f"dt ({dt:g} s) must be an integer multiple of control_dt ({control_dt:g} s)")
    return n


def plan_reference(model, params, X: np.ndarray, U: np.ndarray, n: int, dt: float,
                   interpolation: PlanInterpolation) -> np.ndarray:
    """x_plan at every control period of the knots 0..m-1 of a plan, (m n, nx): row i n + j is
    the reference j control periods into knot i (tau = j dt / n s). X (m+1, nx) the plan's knot
    states, U (m, nu) its controls applied to the model (held over each knot)."""
    m = U.shape[0]
    R = np.empty((m * n, X.shape[1]))
    model_ref = interpolation is PlanInterpolation.MODEL and n > 1
    if model_ref:  # the generated step through its buffers (what Model.step calls, without its checks)
        fn = model.fn("step")
        b, o = fn.inp, fn.out
        b["p"][:] = params.vector()
    for i in range(m):
        R[i * n] = X[i]
        if model_ref:
            b["x"][:] = X[i]
            b["u"][:] = U[i]
        for j in range(1, n):
            if model_ref:
                b["dt"][0] = j * dt / n
                fn.run()
                R[i * n + j] = o["x_next"]
            else:
                R[i * n + j] = X[i] + (j / n) * (X[i + 1] - X[i])
    return R


class LocalPolicy:
    """The local policy of one plan over its first m knots at the control rate:
    ``policy(x, j)`` -> u (nu,) for the j-th control period after the replan (0 <= j < m n).
    ff (m, nu): U in the clip modes, V in squash mode; K (m, nu, nx); Xref (m n, nx)."""

    __slots__ = ("ff", "K", "Xref", "n", "lo", "hi", "squash", "_half", "_mid")

    def __init__(self, ff, K, Xref, n, lo, hi, squash: bool):
        self.ff, self.K, self.Xref, self.n = ff, K, Xref, n
        self.lo, self.hi, self.squash = lo, hi, squash
        self._half = (hi - lo) / 2 if squash else None
        self._mid = (hi + lo) / 2 if squash else None

    def __call__(self, x: np.ndarray, j: int) -> np.ndarray:
        i = j // self.n
        v = self.ff[i] + self.K[i] @ (x - self.Xref[j])
        if self.squash:
            return self._half * np.tanh(v / self._half) + self._mid
        return np.minimum(np.maximum(v, self.lo), self.hi)


@dataclass(frozen=True)
class ControlStep:
    """What one control period did: u the (safe) control; replan: a solve happened (plan, solve_s
    = the solve and policy build, fallback); else solve_s is the policy call; nonfinite: the raw
    control was not finite (replaced by zero)."""

    u: np.ndarray
    replan: bool
    plan: object
    solve_s: float
    fallback: bool
    nonfinite: bool


class Controller:
    """The receding-horizon controller at the control rate (see the module docstring).

    mpc: the RecedingHorizonController (knot spacing dt = its problem's dt); control_dt: the
    control period in s (None: dt); replan_every: knots between solves; interpolation: "model" or
    "linear" (x_plan between knots); record: keep the log of plans and controls (``log_arrays``).

    ``control(x, t) -> u`` for the state x (nx,) measured at time t (s, from the start of the run,
    on the control grid t = k control_dt; call it once per control period, t non-decreasing);
    ``reset()`` starts a new run (fresh plan, estimator, hold state, log)."""

    def __init__(self, mpc: RecedingHorizonController, control_dt: float | None = None, replan_every: int = 1,
                 interpolation: PlanInterpolation | str = PlanInterpolation.MODEL, record: bool = True):
        if not isinstance(mpc, RecedingHorizonController):
            raise TypeError(f"mpc must be a RecedingHorizonController, got {type(mpc).__name__}")
        p = mpc.problem
        self.dt = float(p.dt)
        self.n = control_ratio(self.dt, control_dt)
        self.control_dt = self.dt if control_dt is None else float(control_dt)
        if isinstance(replan_every, bool) or not isinstance(replan_every, (int, np.integer)) or replan_every < 1:
            raise ValueError(f"replan_every must be an integer >= 1 (knots), got {replan_every!r}")
        if replan_every > p.N:
            raise ValueError(f"replan_every ({replan_every} knots) must not exceed the horizon ({p.N} knots)")
        self.replan_every = int(replan_every)
        try:
            self.interpolation = PlanInterpolation(interpolation)
        except ValueError:
            raise ValueError(f"unknown plan interpolation {interpolation!r}; choose from model, linear") from None
        if self.n > 1 and mpc.options.delay_steps:
            raise ValueError("a compensated actuation delay needs control_dt = dt (one control period per knot)")
        if mpc.options.replan_every != self.replan_every:
            mpc.options = replace(mpc.options, replan_every=self.replan_every)
        self.mpc = mpc
        self._every = self._filters_every_period()  # fixed for this controller: its estimator and n
        self.record = record
        self.squash = mpc.solver_options.input_mode is InputMode.SQUASH
        self.reset(_fresh=True)

    # -- public -----------------------------------------------------------------------------
    @property
    def problem(self):
        return self.mpc.problem

    @property
    def holding(self) -> bool:
        return self.mpc.holding

    @property
    def estimator(self):
        return self.mpc.estimator

    def reset(self, _fresh: bool = False) -> None:
        """A new run from the next call on: no plan, fresh estimator, no hold mode, empty log."""
        if not _fresh:
            self.mpc.reset()
        self._policy: LocalPolicy | None = None
        self._anchor = 0  # control period of the last replan
        self._next_replan = 0
        self._started = False
        self._k_last = -1
        self._u_sum = np.zeros(self.problem.nu)
        self._n_sum = 0
        self._log = {"replan_steps": [], "plan_X": [], "plan_U": [], "plan_V": [], "plan_K": [], "plan_xref": [],
                     "plan_params": [], "policy_x": [], "controller_u": []}

    def control(self, x: np.ndarray, t: float) -> np.ndarray:
        """The control u (nu,) to hold over [t, t + control_dt): finite and within the bounds."""
        k = int(round(float(t) / self.control_dt))
        return self.step(x, k).u

    def step(self, x: np.ndarray, k: int) -> ControlStep:
        """control() for the k-th control period, with what it did (for the closed loop's records)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.problem.nx,) or not np.isfinite(x).all():
            raise ValueError(f"the state must be finite with shape ({self.problem.nx},), got {x}")
        if k <= self._k_last:
            raise ValueError(f"control period {k} is not after the previous one ({self._k_last}); "
                             "call reset() to start a new run")
        self._k_last = k
        every = self._every
        if not self._started or k >= self._next_replan:
            out = self._replan(x, k)
        else:
            t0 = time.perf_counter()
            j = k - self._anchor
            est = self.mpc.estimator
            if j % self.n == 0 and est is not None:
                self._feed_estimator()
                x_est = self.mpc.observe(x)  # the estimator runs at the knot rate (see the module docstring)
                x = x_est if every else x
            elif every:
                x = est.observe_between(x)  # the filter takes every period's measurement
            u_raw = self._policy(x, j) if self._policy is not None else np.zeros(self.problem.nu)
            finite = bool(np.isfinite(u_raw).all())
            # the policy saturates itself (clip, or squash into the bounds): only finiteness is left
            u = u_raw if finite else np.zeros(self.problem.nu)
            out = ControlStep(u, False, None, time.perf_counter() - t0, False, not finite)
            if self.record:
                self._log["policy_x"].append(x.copy())
        if every:
            self.mpc.estimator.period_input(out.u, self.control_dt)
        self._u_sum += out.u
        self._n_sum += 1
        if self.record:
            self._log["controller_u"].append(out.u)
        return out

    def log_arrays(self) -> dict:
        """The run's log as arrays: replan_steps (R,) control periods of the replans; plan_X
        (R, m+1, nx), plan_U (R, m, nu) (controls applied to the model), plan_K (R, m, nu, nx), and
        plan_V (R, m, nu) in squash mode: the first m = replan_every knots of each plan (NaN where
        there was none); plan_xref (R, m n, nx) the references x_plan; plan_params (R, n_params);
        policy_x (S, nx) the state the policy used each period (the planned-from state at replans),
        controller_u (S, nu) what control() returned; control_dt, dt (s), replan_every (knots)."""
        L = self._log
        out = {k: np.array(v) for k, v in L.items() if k != "plan_V" or self.squash}
        out["replan_steps"] = np.array(L["replan_steps"], dtype=int)
        out.update(control_dt=np.array(self.control_dt), dt=np.array(self.dt), replan_every=np.array(self.replan_every),
                   interpolation=np.array(self.interpolation.value))
        return out

    # -- inside -----------------------------------------------------------------------------
    def _filters_every_period(self) -> bool:
        """The estimator's filter takes the measurements between knots too (its optional
        ``filters_every_period``; only with more than one control period per knot)."""
        est = self.mpc.estimator
        return self.n > 1 and est is not None and bool(getattr(est, "filters_every_period", False))

    def _feed_estimator(self) -> None:
        """Tell the estimator the mean control held over the knot that just ended (n > 1)."""
        if self.n > 1 and self._n_sum:
            self.mpc.estimator.applied(self._u_sum / self._n_sum)
        self._u_sum[:] = 0.0
        self._n_sum = 0

    def _replan(self, x: np.ndarray, k: int) -> ControlStep:
        mpc = self.mpc
        if mpc.estimator is not None:
            self._feed_estimator()
        else:
            self._u_sum[:] = 0.0
            self._n_sum = 0
        self._started = True
        u_raw, plan, solve_s, fallback = mpc.control(x)
        t0 = time.perf_counter()
        p = mpc.problem
        b = p.bounds
        u = safe_control(u_raw, b.u_min, b.u_max)
        m, n = self.replan_every, self.n
        self._anchor, self._next_replan = k, k + m * n
        if plan is None:
            self._policy = None
            X = np.full((m + 1, p.nx), np.nan)
            U = np.full((m, p.nu), np.nan)
            V = U
            K = np.full((m, p.nu, p.nx), np.nan)
            Xref = np.full((m * n, p.nx), np.nan)
            x_used = x
        else:
            X, U, K = plan.X[:m + 1], plan.U[:m], plan.gains.K[:m]
            V = plan.V[:m] if plan.V is not None else U
            Xref = plan_reference(p.model, p.params, X, U, n, self.dt, self.interpolation)
            lo, hi = b.u_min, b.u_max
            self._policy = LocalPolicy(V if self.squash else U, K, Xref, n, lo, hi, self.squash)
            x_used = X[0]
        if self.record:
            L = self._log
            L["replan_steps"].append(k)
            L["plan_X"].append(np.array(X))
            L["plan_U"].append(np.array(U))
            L["plan_V"].append(np.array(V))
            L["plan_K"].append(np.array(K))
            L["plan_xref"].append(np.array(Xref))
            L["plan_params"].append(np.asarray(p.params.vector(), dtype=float).copy())
            L["policy_x"].append(np.array(x_used))
        return ControlStep(u, True, plan, solve_s + (time.perf_counter() - t0), fallback,
                           not np.isfinite(u_raw).all())


def make_controller(config, generated_dir=None, record: bool = False) -> Controller:
    """The rate controller of a SwingupConfig (experiments.build_controller around it): control
    period config.control_dt (None: config.dt), config.replan_every, config.plan_interpolation.
    record: keep the log of plans (the closed loop of run_swingup does)."""
    from .experiments import build_controller
    parts = build_controller(config, generated_dir)
    return Controller(parts.mpc, config.control_dt, config.replan_every, config.plan_interpolation, record=record)
