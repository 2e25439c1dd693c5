"""An unknown measurement delay, estimated online and compensated (a Smith predictor).

For any model with one control (nu = 1) and a mechanical state [q, qd] (nq = nx / 2 positions,
nq velocities); the benchmark entry (realaigym/ddp_controller.py) and ddp_runtime.controller.Controller
(``delay_max_steps``, fed every control period) use it.

The controller is asked every ``dt`` (the benchmark's 2 ms) with a measurement y_k that may be
x_{k-d}, the state d calls old (d unknown, 0 <= d <= max_steps; before d calls have passed it is
the initial state). It knows the torques it sent, u_0 .. u_{k-1}. Under the hypothesis d, the
newest measurement follows from the previous one by one model step under the torque sent d
calls before that:

    y_k = F(y_{k-1}, u_{k-1-d})          (u_j = 0 for j < 0)

so each hypothesis has a one-step velocity residual r_d = qd(y_k) - qd(F(y_{k-1}, u_{k-1-d})). The
model step is affine in u to O(dt^2) (``F(y, u) ~ F(y, 0) + u (F(y, 1) - F(y, 0))``: two model
steps per call for all hypotheses). The squared residuals are summed with exponential
forgetting (time constant ``memory_s``), S_d <- lam S_d + |r_d|^2, and the estimate moves to
argmin_d S_d only when that is below ``switch_ratio`` times the current hypothesis' sum
(hysteresis: measurement noise, which adds to every S_d alike, does not move it). The current
state is then predicted from y_k by d model steps under the torques sent since (u_{k-d} ..
u_{k-1}): x_k ~ F^d(y_k). With d = 0 the measurement is returned unchanged.

Identifiability: the hypotheses differ by b (u_{k-1-d} - u_{k-1-d*}) with b = dt M^-1 S (about
0.04 rad/s per N m on the benchmark's arm), so a delay shows while the torque varies (the
swing-up); at rest with constant torque every hypothesis fits and the estimate stays where it is.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np


class DelayEstimator:
    """Online estimate of a measurement delay in whole calls and the predictor that removes it;
    an Estimator (mpc.py) that runs every call (``observe`` = ``update`` + ``predict``,
    ``period_input`` = ``sent_torque``), so it can lead an estimators.EstimatorChain.

    model: the controller's model (ddp_runtime.model.Model, nu = 1, state [q, qd], nx = 2 nq);
    params: its physical parameters; dt [s]: the call period; max_steps: the largest delay
    considered (calls); memory_s [s]: forgetting time constant of the residual sums;
    switch_ratio in (0, 1): a new hypothesis must explain the data this much better."""

    def __init__(self, model, params, dt: float, max_steps: int = 25, memory_s: float = 0.5,
                 switch_ratio: float = 0.5):
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        if not (dt > 0 and memory_s > 0 and 0 < switch_ratio < 1):
            raise ValueError("dt, memory_s must be > 0 and switch_ratio in (0, 1)")
        if model.nu != 1 or model.nx % 2:
            raise ValueError(f"the delay estimate needs one control and a state [q, qd] (nu = 1, nx even), "
                             f"got nu = {model.nu}, nx = {model.nx}")
        self.model, self.params, self.dt = model, params, float(dt)
        self._params0 = params
        self._stepper = model.stepper(params, self.dt)
        self.nq = model.nx // 2
        self.max_steps = max_steps
        self.lam = math.exp(-self.dt / memory_s)
        self.switch_ratio = switch_ratio
        self.reset()

    def reset(self) -> None:
        if self.params is not self._params0:  # parameters identified in the last run (set_params)
            self.set_params(self._params0)
        self.sent: deque = deque([0.0] * (self.max_steps + 1), maxlen=self.max_steps + 1)  # newest last
        self.y_prev: np.ndarray | None = None
        self.S = np.zeros(self.max_steps + 1)
        self.d = 0
        self.calls = 0

    def _step(self, x, u: float) -> np.ndarray:
        return self._stepper.step(x, u)

    def update(self, y: np.ndarray) -> int:
        """Take the newest measurement y (nx,) (before the torque of this call is sent); returns the
        delay estimate (calls)."""
        y = np.asarray(y, dtype=float)
        if self.y_prev is not None:
            s0 = self._step(self.y_prev, 0.0)
            b = self._step(self.y_prev, 1.0) - s0
            # u_{k-1-d} for d = 0..max_steps: sent[-1] is u_{k-1}
            u = np.array(self.sent)[::-1]
            nq = self.nq
            r = y[nq:][None, :] - (s0[nq:][None, :] + u[:, None] * b[nq:][None, :])
            if np.isfinite(r).all():
                self.S = self.lam * self.S + (r * r).sum(axis=1)
                best = int(np.argmin(self.S))
                if self.S[best] < self.switch_ratio * self.S[self.d]:
                    self.d = best
        self.y_prev = y
        self.calls += 1
        return self.d

    def predict(self, y: np.ndarray) -> np.ndarray:
        """The current state from the measurement y under the estimated delay: d model steps under
        the torques sent at the last d calls (y itself when d = 0 or the prediction is not finite)."""
        x = np.asarray(y, dtype=float)
        if self.d == 0:
            return x
        sent = list(self.sent)[-self.d:]
        for u in sent:
            x = self._step(x, u)
        return x if np.isfinite(x).all() else np.asarray(y, dtype=float)

    def sent_torque(self, u: float) -> None:
        """Record the torque (actuated joint, N m) sent at this call."""
        self.sent.append(float(u))

    # -- the Estimator protocol (mpc.Estimator, fed every period: ddp_runtime/estimators.py) -----
    filters_every_period = True

    def observe(self, y: np.ndarray) -> np.ndarray:
        """update(y), then the state predicted from y over the estimated delay (nx,)."""
        self.update(y)
        return self.predict(y)

    def observe_between(self, y: np.ndarray) -> np.ndarray:
        return self.observe(y)

    def period_input(self, u, dt: float) -> None:
        """The control (1,) (or the torque, N m) sent at this call; dt must be the call period."""
        self.sent_torque(float(np.asarray(u, dtype=float).reshape(-1)[0]))

    def applied(self, u) -> None:
        """The knot's mean control: not used (period_input takes every call's torque)."""

    def params_update(self):
        return None

    def set_params(self, params) -> None:
        """Predict with ``params`` from now on (identified parameters: estimators.EstimatorChain)."""
        self.params = params
        self._stepper = self.model.stepper(params, self.dt)
