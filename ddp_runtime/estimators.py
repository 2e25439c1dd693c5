"""State estimators of a mechanical state x = [q, qd] (nq positions in rad or m, nq velocities in
rad/s or m/s) that run at the control rate, for any model: the Estimator protocol of mpc.py with
``filters_every_period`` true (issue 20, item 1: the benchmark entry's velocity filter and
velocity observer as pluggable parts of the one controller stack).

Each period the caller tells the estimator the control u (nu,) that was held over the period that
ended and its length dt (s), ``period_input(u, dt)``, and then gives it the new measurement,
``observe(x)`` -> the estimate (nx,) (``observe_between`` is the same: they run at every period,
not at the knot rate). ddp_runtime.controller.Controller does this when it runs more than one
control period per knot (control_dt < dt): period_input(u, control_dt) after each control; the
benchmark entry (realaigym/ddp_controller.py) with the measured interval between its calls.
``applied`` (the knot's mean control) is not used; ``params_update`` is None (a chain's: its parts').
``plan_state()`` is the state the plans start from for the last observation (None: the estimate;
mpc.RecedingHorizonController.prepare asks for it when the estimator has it).

  VelocityLowPass(tau, nq, filter_plan=True)
                                      v <- v + a (qd_meas - v), a = dt / (tau + dt); q as measured;
                                      filter_plan false: the plans start from the measurement it
                                      was given (the filtered velocities feed only the policy
                                      between replans: the RealAIGym entry's default)
  VelocityObserver(model, params, gain, q_gain)
                                      predict the previous estimate over dt under u with the model
                                      (model.step), then v = v_pred + gain (qd_meas - v_pred)
                                      + q_gain (q_meas - q_pred) / dt; q as measured
  EstimatorChain(e1, e2, ...)         e1's estimate is e2's measurement, ...; period_input to all;
                                      its plan state the first part's that has one (the parts
                                      after that part do not change it); its params_update the
                                      first part's that has one (model_estimation.PeriodModelEstimator),
                                      handed to every part with set_params (the observer)

The first observation after ``reset()`` (or one with dt <= 0 for the observer) is taken as
measured. ``shift(d)`` moves an estimator's state by d (nx,) (whole-turn rewrapping of the angles).
"""
from __future__ import annotations

import math

import numpy as np


def _positive(name: str, v, allow_zero: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) \
            or (v < 0 if allow_zero else v <= 0):
        raise ValueError(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {v!r}")
    return float(v)


class _PeriodEstimator:
    """What the estimators here share: fed every period (filters_every_period), no parameters."""

    filters_every_period = True

    def applied(self, u: np.ndarray) -> None:
        """The knot's mean control: not used (the estimators take every period's control)."""

    def params_update(self):
        return None

    def observe_between(self, x: np.ndarray) -> np.ndarray:
        return self.observe(x)

    def shift(self, d: np.ndarray) -> None:
        """Move the estimator's state by d (nx,) (default: it keeps none that d changes)."""

    def plan_state(self):
        """The state the plans start from for the last observation; None: the estimate (default)."""
        return None


class VelocityLowPass(_PeriodEstimator):
    """First-order low-pass filter of the velocities (time constant tau s > 0) of a state
    [q (nq,), qd (nq,)]; the positions pass as measured. filter_plan: the plans start from the
    filtered state too (default); false: from the measurement given to ``observe`` (its
    ``plan_state``), the filtered velocities feed only the policy between replans."""

    def __init__(self, tau: float, nq: int, filter_plan: bool = True):
        self.tau = _positive("vel_filter_tau", tau)
        if isinstance(nq, bool) or not isinstance(nq, int) or nq < 1:
            raise ValueError(f"nq must be an integer >= 1, got {nq!r}")
        if not isinstance(filter_plan, (bool, np.bool_)):
            raise ValueError(f"filter_plan must be true or false, got {filter_plan!r}")
        self.nq = nq
        self.filter_plan = bool(filter_plan)
        self.reset()

    def reset(self) -> None:
        self.v: np.ndarray | None = None  # the filtered velocities (nq,)
        self._dt = 0.0
        self._x_in: np.ndarray | None = None  # the last measurement (filter_plan false: the plans' state)

    def plan_state(self):
        return None if self.filter_plan or self._x_in is None else self._x_in.copy()

    def period_input(self, u, dt: float) -> None:
        self._dt = float(dt)

    def observe(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        nq = self.nq
        if not self.filter_plan:
            self._x_in = x.copy()
        if self.v is None:
            self.v = x[nq:].copy()
        else:
            a = self._dt / (self.tau + self._dt)
            self.v = self.v + a * (x[nq:] - self.v)
        return np.concatenate([x[:nq], self.v])


class VelocityObserver(_PeriodEstimator):
    """Model-based velocity observer of a state [q (nq,), qd (nq,)]: the previous estimate
    predicted over the period (model.step under the control held, the model's integrator over dt s),
    its velocities corrected by gain in (0, 1] times the velocity innovation plus q_gain >= 0
    times the position innovation over dt; the positions as measured. A non-finite estimate is
    replaced by the measurement."""

    def __init__(self, model, params, gain: float, q_gain: float = 0.5):
        g = _positive("observer_gain", gain)
        if g > 1:
            raise ValueError(f"observer_gain must be a finite number > 0 and <= 1, got {gain!r}")
        self.gain, self.q_gain = g, _positive("observer_q_gain", q_gain, allow_zero=True)
        self.model, self.params = model, params
        self._params0 = params
        self._stepper = model.stepper(params)
        self.nq = model.nx // 2
        self.reset()

    def reset(self) -> None:
        if self.params is not self._params0:  # parameters identified in the last run (set_params)
            self.set_params(self._params0)
        self.x: np.ndarray | None = None  # the last estimate (nx,)
        self._u = np.zeros(self.model.nu)
        self._dt = 0.0

    def period_input(self, u, dt: float) -> None:
        self._u = np.atleast_1d(np.asarray(u, dtype=float))
        self._dt = float(dt)

    def observe(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        dt = self._dt
        if self.x is None or dt <= 0.0:
            self.x = x.copy()
            return self.x.copy()
        nq = self.nq
        pred = self._stepper.step(self.x, self._u, dt)
        v = pred[nq:] + self.gain * (x[nq:] - pred[nq:]) + self.q_gain * (x[:nq] - pred[:nq]) / dt
        est = np.concatenate([x[:nq], v])
        if not np.isfinite(est).all():
            est = x.copy()
        self.x = est
        return est.copy()

    def shift(self, d: np.ndarray) -> None:
        if self.x is not None:
            self.x = self.x - d

    def set_params(self, params) -> None:
        """Predict with ``params`` from now on (identified parameters: EstimatorChain.params_update)."""
        self.params = params
        self._stepper = self.model.stepper(params)


class EstimatorChain(_PeriodEstimator):
    """Estimators in series: each one's estimate is the next one's measurement; period_input,
    reset and shift reach all of them. The parts must run every period (filters_every_period)."""

    def __init__(self, *parts):
        if not parts:
            raise ValueError("an estimator chain needs at least one estimator")
        for p in parts:
            if not getattr(p, "filters_every_period", False) or not hasattr(p, "period_input"):
                raise ValueError(f"{type(p).__name__} does not run every period (filters_every_period, "
                                 "period_input): it cannot be chained")
        self.parts = tuple(parts)
        self.last: np.ndarray | None = None  # the last estimate (observe's output)

    def reset(self) -> None:
        self.last = None
        for p in self.parts:
            p.reset()

    def period_input(self, u, dt: float) -> None:
        for p in self.parts:
            p.period_input(u, dt)

    def observe(self, x: np.ndarray) -> np.ndarray:
        for p in self.parts:
            x = p.observe(x)
        self.last = np.array(x, dtype=float)
        return x

    def params_update(self):
        """The first part's new parameters (None: no part has any), also handed to the parts that
        take them (``set_params``: the velocity observer, the delay estimate predict with them)."""
        new = None
        for p in self.parts:
            u = p.params_update()
            if u is not None and new is None:
                new = u
        if new is not None:
            for p in self.parts:
                if hasattr(p, "set_params"):
                    p.set_params(new)
        return new

    def plan_state(self):
        for p in self.parts:
            s = p.plan_state() if hasattr(p, "plan_state") else None
            if s is not None:
                return s
        return None

    def shift(self, d: np.ndarray) -> None:
        for p in self.parts:
            if hasattr(p, "shift"):
                p.shift(d)
