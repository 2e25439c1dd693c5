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
  a known, compensated delay (compensate_delay) control periods = knots: only with n = 1;
  success_window, duration, impulse windows          seconds.

Safety: ``control`` always returns a finite u within the bounds (a non-finite raw control, from a
failed solve or a non-finite plan, becomes the point of the box nearest zero (zero itself for the usual boxes); clipping to the bounds happens here, and
closed_loop.run_closed_loop keeps a last line of defence). A non-finite state raises ValueError (nothing
sensible can be computed from it); a failing solve falls back to the shifted previous plan (mpc).

Latency and the thread planner (issue 20, items 3 and 4; ddp_runtime.latency). With ``latency``
("measured", or a fixed number of seconds) a plan computed from the measurement at control period
s takes effect at s + d, d the replan's measured wall time (or the fixed time) rounded up to whole
control periods; until then the previous plan's policy keeps running on the current measurements
(at s too), and from s + d the new plan's policy is indexed from s (period s + j: index j). The
policies therefore cover their whole plan (PlanPolicy: references of knots past the first
replan_every computed on first use; past the plan's end its last knot held about X_N). One
planner: the next replan starts at the first replan slot (first + i replan_every n) at or after the
period the previous plan took effect, and its warm start shifts that plan by the knots in between
(RecedingHorizonController.solve_from's ``knots``). The first plan of a run is computed before
the robot moves (the benchmark's init allows that; a robot would plan before it starts): it takes
effect at once and is reported apart ("first"), not charged. With ``planner="thread"`` the
replans run on a worker thread (one at a time): at a replan slot the control call prepares the
state (the estimator's update, on the control thread: the estimator is never used by the worker)
and hands the solve over; the call returns at once with the active policy's control; a finished
plan is swapped in at the first call after it finished (and not before s + d if a latency is also
set), indexed from s. The solver is used by the worker only while it runs: parameters the
estimator identifies meanwhile are adopted at the next replan (the solver is idle then), the
policy side has its own generated ``step`` function (own buffers; the worker fills references with
another), and factory.build_controller gives the estimator its own Model (own function buffers). Thread
runs are not reproducible (the solves' wall times decide when plans take effect): simulate with
the synchronous planner and ``latency="measured"`` (the same swap, charged by the measured wall
time); the thread planner is for a robot's loop (closed_loop.run_closed_loop paces itself in real time
with it). With a latency or the thread planner the estimator is told, at each knot, the mean of
the controls actually applied over the knot that ended (the policies', also at n = 1); a known,
compensated actuation delay is refused with them. Latency 0 with the synchronous planner is the
loop described above, bit-identical to before (tests/test_latency.py).

Built from a configuration by ddp_runtime.factory.make_controller (one factory; this module
imports none of the experiments). Example: examples/drive_controller.py drives it against a hand-written NumPy simulation
(``--planner thread``: in real time).
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from .latency import CallTimes, PendingPlan, Planner, next_slot
from .mpc import RecedingHorizonController, safe_control
from .options_schema import coerce, default, option, to_enum
from .types import InputMode, PlanInterpolation  # noqa: F401  (PlanInterpolation: re-exported)


class Clock(str, Enum):
    """What the times of the calls are (Controller's ``clock``)."""

    PERIODS = "periods"  # the control periods: t = k control_dt (the policy indexed by k; default)
    CALLS = "calls"  # the times given to control(x, t) as they come (a benchmark's accumulated t)


class Between(str, Enum):
    """What the controller applies at the control periods between its replans."""

    POLICY = "policy"  # the plan's local feedback policy u = sat(u_ff + K (x - x_plan(t)))
    HOLD = "hold"  # the last plan's first control, held (a controller at the replan rate)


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


def _knot_rows(fn, X: np.ndarray, U: np.ndarray, i: int, n: int, dt: float, model_ref: bool,
               R: np.ndarray, row: int) -> None:
    """The references of knot i of a plan into R[row : row + n]: X_i, then (model_ref) the step
    function ``fn`` (its p already set) from (X_i, U_i) over j dt / n, or the linear interpolation."""
    R[row] = X[i]
    if model_ref:
        b, o = fn.inp, fn.out
        b["x"][:] = X[i]
        b["u"][:] = U[i]
    for j in range(1, n):
        if model_ref:
            b["dt"][0] = j * dt / n
            fn.run()
            R[row + j] = o["x_next"]
        else:
            R[row + j] = X[i] + (j / n) * (X[i + 1] - X[i])


def plan_reference(model, params, X: np.ndarray, U: np.ndarray, n: int, dt: float,
                   interpolation: PlanInterpolation, fn=None) -> np.ndarray:
    """x_plan at every control period of the knots 0..m-1 of a plan, (m n, nx): row i n + j is
    the reference j control periods into knot i (tau = j dt / n s). X (m+1, nx) the plan's knot
    states, U (m, nu) its controls applied to the model (held over each knot). fn: the generated
    ``step`` CompiledFunction to use (default model.fn("step"), the model's own buffers; a caller
    on another thread than the solver's passes its own, library.function("step"))."""
    m = U.shape[0]
    R = np.empty((m * n, X.shape[1]))
    model_ref = interpolation is PlanInterpolation.MODEL and n > 1
    if model_ref:  # the generated step through its buffers (what Model.step calls, without its checks)
        fn = model.fn("step") if fn is None else fn
        fn.inp["p"][:] = params.vector()
    for i in range(m):
        _knot_rows(fn, X, U, i, n, dt, model_ref, R, i * n)
    return R


class LocalPolicy:
    """The local policy of one plan over its first m knots at the control rate:
    ``policy(x, j)`` -> u (nu,) for the j-th control period after the replan (0 <= j < m n).
    ff (m, nu): U in the clip modes, V in squash mode; K (m, nu, nx); Xref (m n, nx).
    ff_next (m, nu) or None: with it the feedforward is interpolated linearly between the knots,
    (1 - s) ff_i + s ff_next_i at s = (j mod n) / n (``ff_interp``; ff_next_i = ff_{i+1}, the last
    knot of a plan its own); None: held over the knot (the model's zero-order hold)."""

    __slots__ = ("ff", "K", "Xref", "n", "lo", "hi", "squash", "_half", "_mid", "ff_next")

    def __init__(self, ff, K, Xref, n, lo, hi, squash: bool, ff_next=None):
        self.ff, self.K, self.Xref, self.n = ff, K, Xref, n
        self.lo, self.hi, self.squash = lo, hi, squash
        self._half = (hi - lo) / 2 if squash else None
        self._mid = (hi + lo) / 2 if squash else None
        self.ff_next = ff_next

    def _ff(self, i: int, j: int) -> np.ndarray:
        if self.ff_next is None:
            return self.ff[i]
        s = (j - i * self.n) / self.n
        return (1.0 - s) * self.ff[i] + s * self.ff_next[i]

    def __call__(self, x: np.ndarray, j: int) -> np.ndarray:
        i = j // self.n
        v = self._ff(i, j) + self.K[i] @ (x - self.Xref[j])
        if self.squash:
            return self._half * np.tanh(v / self._half) + self._mid
        return np.minimum(np.maximum(v, self.lo), self.hi)


class PlanPolicy(LocalPolicy):
    """The local policy of a whole plan (all its N knots), for a plan that may be followed past its
    first replan_every knots (a latency, the thread planner): ``policy(x, j)`` for any j >= 0.
    The references of the first ``eager`` knots are computed at construction, the others on first
    use (n - 1 generated ``step`` calls per knot, through ``fn``: the caller's own CompiledFunction
    with its own buffers, since the policy runs on the control thread). Past the plan's end (j >= N n)
    it holds the last knot's control and gain about the plan's final state X_N (as the warm start's
    shifted plan does). ``used``: the largest j evaluated (-1: none)."""

    __slots__ = ("_X", "_U", "_p", "_dt", "_fn", "_model_ref", "_filled", "_m", "used")

    def __init__(self, ff, K, X, U, n, lo, hi, squash: bool, params_vector, dt: float,
                 interpolation: PlanInterpolation, fn, eager: int, ff_interp: bool = False):
        m = U.shape[0]
        Xref = np.full(((m + 1) * n, X.shape[1]), np.nan)
        Xref[m * n:] = X[m]
        super().__init__(ff, K, Xref, n, lo, hi, squash, _next_ff(ff) if ff_interp else None)
        self._X, self._U, self._m = X, U, m
        self._p = np.array(params_vector, dtype=float)
        self._dt, self._fn = dt, fn
        self._model_ref = interpolation is PlanInterpolation.MODEL and n > 1
        self._filled = 0  # knots whose references are in Xref
        self.used = -1
        self._fill(min(eager, m))

    def _fill(self, knots: int) -> None:
        if knots <= self._filled:
            return
        if self._model_ref:
            self._fn.inp["p"][:] = self._p
        for i in range(self._filled, knots):
            _knot_rows(self._fn, self._X, self._U, i, self.n, self._dt, self._model_ref, self.Xref, i * self.n)
        self._filled = knots

    def __call__(self, x: np.ndarray, j: int) -> np.ndarray:
        if j > self.used:
            self.used = j
        i = j // self.n
        if i >= self._filled:
            if i >= self._m:
                i = self._m - 1
                j = min(j, self.Xref.shape[0] - 1)
            else:
                self._fill(i + 1)
        v = (self.ff[i] if j >= self._m * self.n else self._ff(i, j)) + self.K[i] @ (x - self.Xref[j])
        if self.squash:
            return self._half * np.tanh(v / self._half) + self._mid
        return np.minimum(np.maximum(v, self.lo), self.hi)


def _next_ff(ff: np.ndarray) -> np.ndarray:
    """ff_{i+1} for every knot i of a plan's feedforward (m, nu); the last knot its own."""
    return np.concatenate([ff[1:], ff[-1:]])


@dataclass(frozen=True)
class ControlStep:
    """What one control period did: u the (safe) control; replan: a solve happened (plan, solve_s
    = the solve and policy build, fallback) or, with the thread planner, was started (plan None,
    solve_s the call); else solve_s is the policy call; nonfinite: the raw control was not finite
    (replaced by zero); call_s: the whole call's wall time (s); swapped: a plan computed earlier
    took effect at this period (a latency or the thread planner)."""

    u: np.ndarray
    replan: bool
    plan: object
    solve_s: float
    fallback: bool
    nonfinite: bool
    call_s: float = float("nan")
    swapped: bool = False


class _Plan:
    """One computed plan of the charged path (latency or thread planner): its policy, the control
    period ``origin`` of its measurement, ``swap`` (the period it took effect, -1: not yet / never),
    the solve's result, the planned-from state, the parameters, wall time and fallback flag."""

    __slots__ = ("policy", "origin", "swap", "plan", "x0", "params", "wall_s", "fallback", "X", "U", "V", "K", "u0")

    def __init__(self, policy, origin, plan, x0, params, fallback, X, U, V, K, u0=None):
        self.policy, self.origin, self.swap, self.plan = policy, origin, -1, plan
        self.x0, self.params, self.wall_s, self.fallback = x0, params, float("nan"), fallback
        self.X, self.U, self.V, self.K = X, U, V, K
        self.u0 = u0  # the plan's first control within the bounds (between = hold); None: no plan


#: Controller's arguments named otherwise than their option of the schema
_SCHEMA_ARGS = {"interpolation": "plan_interpolation"}


class Controller:
    """The receding-horizon controller at the control rate (see the module docstring).

    mpc: the RecedingHorizonController (knot spacing dt = its problem's dt); control_dt: the
    control period in s (None: dt); replan_every: knots between solves; interpolation: "model" or
    "linear" (x_plan between knots); record: keep the log of plans and controls (``log_arrays``);
    latency: the compute time charged to each replan ("measured", seconds >= 0, or a
    ddp_runtime.latency.Latency; 0: none, today's loop); planner: "sync" (replans in the call,
    reproducible; default) or "thread" (replans on a worker thread beside the control calls);
    ff_interp: the policy's feedforward interpolated linearly between the knots (else held over
    each knot, as the model assumes); between: "policy" (the plan's local policy between replans,
    default) or "hold" (the plan's first control held until the next plan takes effect);
    cold_gap: seconds (> 0) or None: a gap of more than cold_gap s between two calls (another
    controller had the robot, e.g. a reset) starts over: a fresh plan from the state then seen
    (the MPC and its estimator reset; with a latency the cold plan is charged, the neutral control
    applied until it takes effect), the log and call times kept (kind "cold"); wrap_on_start:
    at the first call of a run (and after a cold start) fix, for each angle of the state
    (Model.angles), the whole turns o = 2 pi floor((x - x* + pi) / 2 pi) that bring the measured
    angle within pi of its target x* (problem.weights.x_ref), and subtract them from every
    measurement of the run (the dynamics are 2 pi periodic, the cost's target is not: the plan
    heads for the nearest upright instead of unwinding turns; ``offset`` (nx,) rad; the logged
    states are the shifted ones); rewrap: h > 0 rad or None: once an angle is more than pi + h from
    its target, re-choose its whole turns (the same rule) and shift the plans in effect (and the
    MPC's plan, the estimator's state) by them, so the control of that call is the one without
    the shift and the next plans head for the nearer target (``rewraps``; not with the thread
    planner; the logged plans stay in the turns they were made in); clock: "periods" (default:
    the policy between replans indexed by the control period k = round(t / control_dt), the
    estimators told control_dt) or "calls" (the times t given to ``control`` as they come, e.g. the
    benchmark's accumulated t += 0.002: the policy at tau = (t - t_replan) / dt, knot
    i = min(floor(tau), N - 1), s = min(tau - i, 1), reference (1 - s) X_i + s X_{i+1} over the whole
    plan, feedforward held or, with ff_interp, (1 - s) ff_i + s ff_{i+1}, a non-finite result
    replaced by the plan's first control; an estimator fed every period is told the control and
    the measured interval since the previous call at the start of the next one; a replan at every
    call while no plan is in effect; needs interpolation "linear" and the synchronous planner; with
    a latency, plans are charged on the call times (``_step_calls_charged``: a plan measured at t
    takes effect at the first call at or after t + d control_dt, d the latency rounded up to whole
    control periods (measured: the solve's wall time), indexed from t, the
    previous plan (past its end its final state) or, with none, the neutral control running until
    then; the next replan at the first slot t + i replan_every dt, i >= 1, at or after the call it
    took effect at, its warm start shifted by round((t' - t) / dt) knots; the first plan exempt, a
    cold start after a gap charged; needs record=False and an estimator fed every period, or none):
    the RealAIGym entry's own loop as it was (commit d912ffa), bit for bit, tests/test_entry_adapter.py;
    the entry is now an adapter over this class).

    ``control(x, t) -> u`` for the state x (nx,) measured at time t (s, from the start of the run,
    on the control grid t = k control_dt; call it once per control period, t non-decreasing);
    ``reset()`` starts a new run (fresh plan, estimator, hold state, log); ``timing()`` the calls'
    wall times by kind (ddp_runtime.latency.CallTimes.report); ``close()`` stops the thread planner.
    ``plan``, ``pending`` and ``t_plan`` tell the plan in effect, the plan waiting to take effect
    and the time of the former's measurement; ``replans`` the solves of the run (started, with the
    thread planner), ``last_call`` what the last call did (first, cold, replan or policy)."""

    def __init__(self, mpc: RecedingHorizonController, control_dt: float | None = None,
                 replan_every: int = default("replan_every"),
                 interpolation: PlanInterpolation | str = default("plan_interpolation"), record: bool = True,
                 latency=default("latency"), planner: Planner | str = default("planner"),
                 ff_interp: bool = default("ff_interp"), between: Between | str = default("between"),
                 cold_gap: float | None = default("cold_gap"), wrap_on_start: bool = default("wrap_on_start"),
                 rewrap: float | None = default("rewrap"), clock: Clock | str = Clock.PERIODS):
        if not isinstance(mpc, RecedingHorizonController):
            raise TypeError(f"mpc must be a RecedingHorizonController, got {type(mpc).__name__}")
        p = mpc.problem
        self.dt = float(p.dt)
        self.n = control_ratio(self.dt, control_dt)
        self.control_dt = self.dt if control_dt is None else float(control_dt)
        # each argument that is an option of the schema: its type, range and choices (options_schema,
        # the one validator; ENUM arguments become their Enum), the message naming the argument
        given = dict(replan_every=replan_every, interpolation=interpolation, latency=latency, planner=planner,
                     ff_interp=ff_interp, between=between, cold_gap=cold_gap, wrap_on_start=wrap_on_start,
                     rewrap=rewrap)
        for name, value in given.items():
            o = option(_SCHEMA_ARGS.get(name, name))
            v = to_enum(o, value, name=name) if o.enum else coerce(o, value, name=name)
            setattr(self, name, v)
        if self.replan_every > p.N:
            raise ValueError(f"replan_every ({replan_every} knots) must not exceed the horizon ({p.N} knots)")
        if rewrap is not None and self.planner is Planner.THREAD:
            raise ValueError("rewrap shifts the plans in effect: not with the thread planner (a running solve "
                             "would return a plan in the old turns)")
        try:
            self.clock = Clock(clock)
        except ValueError:
            raise ValueError(f"unknown clock {clock!r}; choose from periods, calls") from None
        self._angles = np.asarray(p.model.angles, dtype=bool)
        if self.n > 1 and mpc.options.compensate_delay:
            raise ValueError("a compensated actuation delay needs control_dt = dt (one control period per knot)")
        #: the charged path: plans may take effect after the period they were planned from
        self.charged = not self.latency.zero or self.planner is Planner.THREAD
        if self.clock is Clock.CALLS and self.interpolation is not PlanInterpolation.LINEAR:
            raise ValueError("clock 'calls' interpolates the plan linearly: interpolation 'linear'")
        if self.clock is Clock.CALLS and self.charged and record:
            raise ValueError("clock 'calls' with a latency keeps no log of plans: pass record=False")
        if self.charged and mpc.options.compensate_delay:
            raise ValueError("a compensated actuation delay is not combined with a latency or the thread planner")
        if mpc.options.replan_every != self.replan_every:
            mpc.options = replace(mpc.options, replan_every=self.replan_every)
        self.mpc = mpc
        self._every = self._filters_every_period()  # fixed for this controller: its estimator and n
        if self.clock is Clock.CALLS and self.charged and mpc.estimator is not None and not self._every:
            raise ValueError("clock 'calls' with a latency needs an estimator fed every control period "
                             "(filters_every_period, control_dt < dt) or none")
        self.record = record
        self.squash = mpc.solver_options.input_mode is InputMode.SQUASH
        lib = p.model.library
        # the policy side's own step function (own buffers: never the solver's, nor the model's cache)
        self._step_fn = lib.function("step")
        self._worker_step_fn = lib.function("step") if self.planner is Planner.THREAD else self._step_fn
        self._executor = None
        self._cand_executor = None
        self._future = None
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
        """A new run from the next call on: no plan, fresh estimator, no hold mode, empty log (a
        replan still running on the thread planner is waited for and dropped)."""
        self._drop_running()
        if not _fresh:
            self.mpc.reset()
        self._policy: LocalPolicy | None = None
        self._anchor = 0  # control period of the last replan (charged path: the active plan's origin)
        self._next_replan = 0
        self._started = False
        self._cold = False  # the next plan is a cold start after a gap in the calls (cold_gap)
        self.restarts = 0  # cold starts after a gap in the calls in this run
        self._u_hold = None  # between = hold: the first control of the plan in effect
        self.offset = None  # wrap_on_start: the whole turns (nx,) subtracted from the run's measurements
        self.rewraps = 0  # rewrap: the calls at which the turns were re-chosen in this run
        self._t = None  # clock calls: the time given to this call (s); None: k control_dt
        self._t_last = None  # the previous call's time and control (clock calls)
        self._u_prev = None
        self._plan_full = None  # clock calls: the plan in effect and the time of its replan call
        self._t_plan = 0.0
        # clock calls with a latency: the plan waiting, (plan, t of its measurement, its first control),
        # the time it may take effect, and the time of the next replan slot
        self._pending_calls = None
        self._t_ready = math.inf
        self._t_next = -math.inf
        self.replans = 0  # solves in this run (the thread planner: started)
        self.last_call = None  # what the last call did: first, cold, replan or policy
        self._k_last = -1
        self._first = 0  # control period of the first plan (the replan slots are first + i m n)
        self._pending: PendingPlan | None = None
        self._active: _Plan | None = None
        self._plans: list[_Plan] = []
        self._busy_until = -math.inf  # sync planner: a restart's candidate charged to the planner until then (s)
        self._cand_future = None  # thread planner: the restart's candidate being solved
        self._held_cand = None  # sync planner, candidates beside: (candidate, the time it is offered from)
        self._x0_running = None  # thread planner: the state the running replan started from
        self._deferred_params = None
        self._u_sum = np.zeros(self.problem.nu)
        self._n_sum = 0
        self.calls = CallTimes()
        self._solve_iterations: list[int] = []
        self._solve_fallbacks = 0
        self._log = {"replan_steps": [], "plan_X": [], "plan_U": [], "plan_V": [], "plan_K": [], "plan_xref": [],
                     "plan_params": [], "policy_x": [], "controller_u": []}

    def _time_policy(self, x: np.ndarray, t: float) -> np.ndarray:
        """The policy of the plan in effect at the time t (clock "calls", see the class docstring)."""
        plan = self._plan_full
        ff = plan.V if self.squash and plan.V is not None else plan.U
        N = ff.shape[0]
        tau = (t - self._t_plan) / self.dt
        i = min(int(tau), N - 1)
        s = min(tau - i, 1.0)  # past the plan's end: its final state (no extrapolation)
        X = plan.X
        x_ref = (1.0 - s) * X[i] + s * X[i + 1]
        u_ff = ff[i]
        if self.ff_interp and i + 1 < N:
            u_ff = (1.0 - s) * u_ff + s * ff[i + 1]
        K, e = plan.gains.K[i], x - x_ref
        v = u_ff + np.array([K[r] @ e for r in range(K.shape[0])])
        b = self.problem.bounds
        if self.squash:
            half, mid = (b.u_max - b.u_min) / 2, (b.u_max + b.u_min) / 2
            return half * np.tanh(v / half) + mid
        return np.minimum(np.maximum(v, b.u_min), b.u_max)

    def _rewrap(self, x: np.ndarray) -> np.ndarray:
        """x with the whole turns of the angles farther than pi + rewrap from their target re-chosen;
        the plans in effect, the MPC's plan and the estimator's state shifted by the same turns."""
        e = x - self.problem.weights.x_ref
        far = self._angles & (np.abs(e) > math.pi + self.rewrap)
        if not far.any():
            return x
        d = np.where(far, 2.0 * math.pi * np.floor((e + math.pi) / (2.0 * math.pi)), 0.0)
        self.offset = d if self.offset is None else self.offset + d
        self.rewraps += 1
        mpc = self.mpc
        same = self._plan_full is not None and self._plan_full is mpc.plan
        pend = self._pending_calls
        pending_same = pend is not None and pend[0] is not None and pend[0] is mpc.plan
        if mpc.plan is not None:
            mpc.plan = replace(mpc.plan, X=mpc.plan.X - d)
        if self._plan_full is not None:
            self._plan_full = mpc.plan if same else replace(self._plan_full, X=self._plan_full.X - d)
        if pend is not None and pend[0] is not None:
            self._pending_calls = (mpc.plan if pending_same else replace(pend[0], X=pend[0].X - d),) + pend[1:]
        if self._policy is not None:
            self._policy.Xref = self._policy.Xref - d
        entries = [self._active] + ([self._pending.payload] if self._pending is not None else [])
        for entry in entries:
            if isinstance(entry, _Plan):
                entry.x0 = entry.x0 - d
                if entry.policy is not None:
                    entry.policy.Xref = entry.policy.Xref - d
                    entry.policy._X = entry.policy._X - d
                    entry.X = entry.X - d
        est = mpc.estimator
        if est is not None and hasattr(est, "shift"):
            est.shift(d)
        return x - d

    def _restart(self) -> None:
        """After a gap in the calls (cold_gap): start over from the next state seen (the MPC and its
        estimator reset, no plan in effect); the log, the call times, ``restarts`` and the MPC's
        record of stationary restarts are kept."""
        self._drop_running()
        stationary_log = self.mpc.stationary_log
        self.mpc.restart()
        self.mpc.stationary_log = stationary_log
        self._policy = None
        self._u_hold = None
        self.offset = None
        self._t_last = None
        self._u_prev = None
        self._plan_full = None
        self._pending_calls = None
        self._t_ready = math.inf
        self._t_next = -math.inf
        self._started = False
        self._cold = True
        self._pending = None
        self._active = None
        self._deferred_params = None
        self._busy_until = -math.inf
        self._held_cand = None
        self._u_sum[:] = 0.0
        self._n_sum = 0
        self.restarts += 1

    def close(self) -> None:
        """Stop the thread planner's worker (waits for a running replan); a later call starts it again."""
        self._drop_running()
        for name in ("_executor", "_cand_executor"):
            ex = getattr(self, name)
            if ex is not None:
                ex.shutdown(wait=True)
                setattr(self, name, None)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def control(self, x: np.ndarray, t: float) -> np.ndarray:
        """The control u (nu,) to hold over [t, t + control_dt): finite and within the bounds."""
        k = int(round(float(t) / self.control_dt))
        self._t = float(t)
        try:
            return self.step(x, k).u
        finally:
            self._t = None

    def step(self, x: np.ndarray, k: int) -> ControlStep:
        """control() for the k-th control period, with what it did (for the closed loop's records)."""
        t_call = time.perf_counter()
        x = np.asarray(x, dtype=float)
        if x.shape != (self.problem.nx,) or not np.isfinite(x).all():
            raise ValueError(f"the state must be finite with shape ({self.problem.nx},), got {x}")
        if k <= self._k_last:
            raise ValueError(f"control period {k} is not after the previous one ({self._k_last}); "
                             "call reset() to start a new run")
        if self._started and self.cold_gap is not None and (k - self._k_last) * self.control_dt > self.cold_gap + 1e-9:
            self._restart()
        self._k_last = k
        if self.wrap_on_start:
            if self.offset is None:
                e = x - self.problem.weights.x_ref
                self.offset = np.where(self._angles, 2.0 * math.pi * np.floor((e + math.pi) / (2.0 * math.pi)), 0.0)
            x = x - self.offset
        if self.rewrap is not None and self._started:
            x = self._rewrap(x)
        every = self._every
        calls = self.clock is Clock.CALLS
        t_now = (k * self.control_dt if self._t is None else self._t) if calls else None
        if calls and every and self._u_prev is not None:  # the control held since the previous call, its length
            self.mpc.estimator.period_input(self._u_prev, t_now - self._t_last)
        if self.charged:
            out, kind = self._step_calls_charged(x, t_now) if calls else self._step_charged(x, k)
        elif not self._started or k >= self._next_replan or (calls and self._plan_full is None):
            if calls:  # (the entry's kinds: a replan while no plan is in effect is a cold one)
                kind = "first" if not (self._started or self._cold) else ("cold" if self.mpc.plan is None else "replan")
            else:
                kind = "replan" if self._started else ("cold" if self._cold else "first")
            out = self._replan(x, k)
            self._plan_full = out[2]
            if calls:
                self._t_plan = t_now
        else:
            kind = "policy"
            t0 = time.perf_counter()
            j = k - self._anchor
            est = self.mpc.estimator
            if j % self.n == 0 and est is not None:
                self._feed_estimator()
                x_est = self.mpc.observe(x)  # the estimator runs at the knot rate (see the module docstring)
                x = x_est if every else x
            elif every:
                x = est.observe_between(x)  # the filter takes every period's measurement
            if self.between is Between.HOLD or (calls and self._plan_full is None):
                u_raw = self._u_hold if self._u_hold is not None else self.problem.bounds.neutral()
            elif calls:
                u_raw = self._time_policy(x, t_now)
            else:
                u_raw = self._policy(x, j) if self._policy is not None else self.problem.bounds.neutral()
            finite = bool(np.isfinite(u_raw).all())
            # the policy saturates itself (clip, or squash into the bounds): only finiteness is left
            u = u_raw if finite else (self._u_hold if calls else self.problem.bounds.neutral())
            out = (u, False, None, time.perf_counter() - t0, False, not finite, False)
            if self.record:
                self._log["policy_x"].append(x.copy())
        u = out[0]
        if calls:
            self._t_last, self._u_prev = t_now, u
        elif every:
            self.mpc.estimator.period_input(u, self.control_dt)
        self._u_sum += u
        self._n_sum += 1
        if self.record:
            self._log["controller_u"].append(u)
        call_s = time.perf_counter() - t_call
        self.calls.add(kind, call_s)
        self.last_call = kind
        if kind != "policy":
            self.replans += 1
        return ControlStep(*out[:6], call_s, out[6])

    @property
    def plan(self):
        """The plan in effect (its SolveResult; None: none yet, or only a failed solve's)."""
        if self.clock is Clock.CALLS:
            return self._plan_full
        if self.charged:
            return None if self._active is None else self._active.plan
        return self._plan_full

    @property
    def pending(self):
        """A plan computed but not yet in effect (a latency, the thread planner), else None: with
        clock "calls" (plan, t of its measurement, its first control), else a latency.PendingPlan."""
        return self._pending_calls if self.clock is Clock.CALLS else self._pending

    @property
    def t_plan(self) -> float | None:
        """The time (s) of the measurement the plan in effect was made from (None: no plan in effect)."""
        if self.plan is None:
            return None
        if self.clock is Clock.CALLS:
            return self._t_plan
        return self._anchor * self.control_dt

    def timing(self) -> dict:
        """The run's call times by kind (ddp_runtime.latency.CallTimes.report at control_dt):
        first (the first plan, computed before the robot moves: not a replan), replan, policy and,
        with the thread planner, solve (the worker's solves) with solve_iterations and
        solve_fallbacks; latency_periods: the periods between each plan's measurement and the
        period it took effect; latency and planner as set; with restart_candidates
        (mpc.MPCOptions) restart_candidates: the deferred starts solved and the replans that started
        from one (tried, wins)."""
        out = self.calls.report(self.control_dt)
        out["latency"] = self.latency.describe()
        out["planner"] = self.planner.value
        if self.mpc.options.restart_candidates:
            out["restart_candidates"] = {"tried": int(self.mpc.restart_candidates_tried),
                                         "wins": int(self.mpc.restart_candidate_wins)}
        if self.planner is Planner.THREAD:
            it = np.asarray(self._solve_iterations, dtype=float)
            out["solve_iterations"] = {"mean": float(it.mean()) if it.size else None,
                                       "max": int(it.max()) if it.size else None}
            out["solve_fallbacks"] = int(self._solve_fallbacks)
        return out

    def log_arrays(self) -> dict:
        """The run's log as arrays: replan_steps (R,) control periods of the replans (the periods
        their measurements were taken); plan_X (R, m+1, nx), plan_U (R, m, nu) (controls applied
        to the model), plan_K (R, m, nu, nx), and plan_V (R, m, nu) in squash mode: the first m
        knots of each plan (m = replan_every; with a latency or the thread planner the most knots
        any plan was followed over, NaN past a plan's own); plan_xref (R, m n, nx) the references
        x_plan; plan_params (R, n_params); policy_x (S, nx) the state the policy used each period
        (the planned-from state at replans without latency), controller_u (S, nu) what control()
        returned; control_dt, dt (s), replan_every (knots); with a latency or the thread planner
        also swap_steps (R,) the period each plan took effect (-1: never), plan_wall_s (R,) the
        wall time charged to it (s: the replan in the call, or the worker's solve), latency and
        planner."""
        if self.charged:
            self._charged_log()
        L = self._log
        out = {k: np.array(v) for k, v in L.items() if k != "plan_V" or self.squash}
        out["replan_steps"] = np.array(L["replan_steps"], dtype=int)
        if self.charged:
            out["swap_steps"] = np.array(L["swap_steps"], dtype=int)
            out["plan_wall_s"] = np.array(L["plan_wall_s"], dtype=float)
            out["latency"] = np.array(self.latency.describe())
            out["planner"] = np.array(self.planner.value)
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

    def _replan(self, x: np.ndarray, k: int) -> tuple:
        """A replan without latency: the solve's first control now (ControlStep's fields but call_s)."""
        mpc = self.mpc
        if mpc.estimator is not None:
            self._feed_estimator()
        else:
            self._u_sum[:] = 0.0
            self._n_sum = 0
        self._started = True
        self._cold = False
        u_raw, plan, solve_s, fallback = mpc.control(x)
        t0 = time.perf_counter()
        p = mpc.problem
        b = p.bounds
        u = safe_control(u_raw, b.u_min, b.u_max)
        self._u_hold = u
        m, n = self.replan_every, self.n
        self._anchor, self._next_replan = k, k + m * n
        self.calls.add_latency(0)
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
            Xref = plan_reference(p.model, p.params, X, U, n, self.dt, self.interpolation, self._step_fn)
            lo, hi = b.u_min, b.u_max
            ff = V if self.squash else U
            ff_next = None
            if self.ff_interp:
                full = plan.V if self.squash else plan.U
                ff_next = full[1:m + 1] if full.shape[0] > m else _next_ff(full)[:m]
            self._policy = LocalPolicy(ff, K, Xref, n, lo, hi, self.squash, ff_next)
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
        return (u, True, plan, solve_s + (time.perf_counter() - t0), fallback, not np.isfinite(u_raw).all(), False)

    # -- the charged path: a latency or the thread planner ---------------------------------------
    def _step_charged(self, x: np.ndarray, k: int) -> tuple[tuple, str]:
        """One control period when plans may take effect after the period they were planned from
        (see the module docstring, "Latency and the thread planner"): ControlStep's fields but
        call_s, and the kind of call."""
        t0 = time.perf_counter()
        swapped = self._try_swap(k)
        mpc, est, every = self.mpc, self.mpc.estimator, self._every
        m, n = self.replan_every, self.n
        knot = (k - self._first) % n == 0 if self._started else True
        if knot:
            self._feed_estimator_charged()
        if not self._started:  # the first plan: computed before the robot moves, in effect at once
            self._started = True
            self._first = k
            x0 = mpc.prepare(x)
            u_raw, plan, fallback = mpc.solve_from(x0)
            entry = self._build(plan, fallback, k, x0, self._step_fn)
            entry.wall_s = time.perf_counter() - t0
            self._log_plan(entry)
            x_pol = mpc.estimate
            kind, replan, plan_out, fb = "first", True, plan, fallback
            if self._cold and self.planner is Planner.SYNC:
                # a cold start after a gap in the calls: charged as a replan (the neutral control until then)
                self._charge_candidate(x0, k * self.control_dt, entry.wall_s)
                kind = "cold"
                self._next_replan = math.inf
                d = self.latency.periods(entry.wall_s, self.control_dt)
                self._pending = PendingPlan(entry, k, k + d)
                if d == 0:
                    swapped = self._try_swap(k) or swapped
            else:
                if self._cold:
                    kind = "cold"
                self._activate(entry, k)
                self.calls.add_latency(0)
            self._cold = False
        elif k >= self._next_replan and self._pending is None and not self._candidate_running(k * self.control_dt):
            kind, replan = "replan", True
            self._adopt_deferred()
            self._offer_ready_candidate(k * self.control_dt)
            x0 = mpc.prepare(x)
            x_pol = mpc.estimate if every else x
            self._next_replan = math.inf  # set when this plan takes effect
            # the previous solve's plan is the active one: the warm start shifts it by the knots since
            knots = (k - self._active.origin) // n
            if self.planner is Planner.THREAD:
                self._submit(x0, k, knots)
                plan_out, fb = None, False
            else:
                u_raw, plan, fallback = mpc.solve_from(x0, knots)
                entry = self._build(plan, fallback, k, x0, self._step_fn)
                entry.wall_s = time.perf_counter() - t0
                self._log_plan(entry)
                self._charge_candidate(x0, k * self.control_dt, entry.wall_s)
                d = self.latency.periods(entry.wall_s, self.control_dt)
                self._pending = PendingPlan(entry, k, k + d)
                plan_out, fb = plan, fallback
                if d == 0:
                    swapped = self._try_swap(k) or swapped
        else:
            kind, replan, plan_out, fb = "policy", False, None, False
            if knot and est is not None:
                if self.planner is Planner.THREAD:
                    x_est = self._observe_deferring(x)
                else:
                    x_est = mpc.observe(x)
                x_pol = x_est if every else x
            elif every:
                x_pol = est.observe_between(x)
            else:
                x_pol = x
        a = self._active
        if a is None or a.policy is None:
            u_raw = self.problem.bounds.neutral()
        elif self.between is Between.HOLD:
            u_raw = a.u0
        else:
            u_raw = a.policy(x_pol, k - a.origin)
        finite = bool(np.isfinite(u_raw).all())
        u = u_raw if finite else self.problem.bounds.neutral()
        if self.record:
            self._log["policy_x"].append(np.array(x_pol))
        return (u, replan, plan_out, time.perf_counter() - t0, fb, not finite, swapped), kind

    def _step_calls_charged(self, x: np.ndarray, t: float) -> tuple[tuple, str]:
        """One call with a latency on the call times (clock "calls", see the class docstring; the
        RealAIGym entry's rules, bit for bit): ControlStep's fields but call_s, and the kind."""
        t0 = time.perf_counter()
        mpc, eps = self.mpc, 1e-9
        interval = self.replan_every * self.dt
        thread = self.planner is Planner.THREAD
        swapped = False
        pend = self._pending_calls
        if pend is not None and isinstance(pend[0], Future):  # the thread planner's running replan
            pend = self._collect_calls(pend)
        if pend is not None and not isinstance(pend[0], Future) and t >= self._t_ready - eps:  # takes effect
            plan, t_origin, u0 = pend
            self._plan_full, self._t_plan, self._u_hold = plan, t_origin, u0
            self._pending_calls = None
            self.calls.add_latency(int(round((t - t_origin) / self.control_dt)))
            # the first slot t_origin + i interval (i >= 1) at or after t
            i = max(1, math.ceil((t - t_origin) / interval - eps))
            self._t_next = t_origin + i * interval
            swapped = True
        fallback, plan_out, replan = False, None, False
        if not self._candidate_running(t) and self._pending_calls is None \
                and (self._plan_full is None or t >= self._t_next - eps):
            first = not (self._started or self._cold)  # the run's first plan: computed before the start
            kind = "first" if first else ("cold" if mpc.plan is None else "replan")
            knots = None if mpc.plan is None else max(1, int(round((t - self._t_plan) / self.dt)))
            self._adopt_deferred()
            self._offer_ready_candidate(t)
            x0 = mpc.prepare(x)
            if thread and not first:  # on the worker; this call returns the plan in effect's control
                self._submit_calls(x0, t, knots)
                self._started, self._cold = True, False
                return self._between_calls(mpc.estimate, t, True, None, t0, False, swapped), kind
            w0 = time.perf_counter()
            u_raw, plan_out, fallback = mpc.solve_from(x0, knots)
            wall = time.perf_counter() - w0
            self._charge_candidate(x0, t, wall)
            x_pol = mpc.estimate
            b = self.problem.bounds
            u0 = safe_control(u_raw, b.u_min, b.u_max)
            self._started, self._cold, replan = True, False, True
            d = 0 if first else self.latency.periods(wall, self.control_dt)
            if d == 0:  # in effect at once: its first control, as without a latency
                self._plan_full, self._t_plan, self._u_hold = plan_out, t, u0
                self.calls.add_latency(0)
                self._t_next = t + interval
                return (u0, True, plan_out, time.perf_counter() - t0, fallback, not np.isfinite(u_raw).all(),
                        swapped), kind
            self._pending_calls = (plan_out, t, u0)
            self._t_ready = t + d * self.control_dt
        else:
            kind = "policy"
            if thread and mpc.estimator is not None:
                x_pol = self._observe_deferring(x)
            else:
                x_pol = mpc.observe(x)
        return self._between_calls(x_pol, t, replan, plan_out, t0, fallback, swapped), kind

    def _observe_deferring(self, x: np.ndarray) -> np.ndarray:
        """The thread planner's estimate of x (nx,): the solver may be busy, so parameters the
        estimator identifies now are kept for the next replan (``_adopt_deferred``)."""
        x_est = self.mpc.estimator.observe(x)
        params = self.mpc.estimator.params_update()
        if params is not None:
            self._deferred_params = params
        return x_est

    def _adopt_deferred(self) -> None:
        """Before a replan: the parameters identified while the planner ran (thread planner)."""
        if self._deferred_params is not None:
            self.mpc.set_params(self._deferred_params)
            self._deferred_params = None

    @property
    def _beside(self) -> bool:
        """The restart's candidates run beside the replans (mpc.MPCOptions.restart_candidates_beside)."""
        return self.mpc.options.restart_candidates_beside

    def _candidate_running(self, t: float) -> bool:
        """The planner still solves a restart's candidate (mpc.MPCOptions.restart_candidates) at the
        time t (s): no replan starts before it is done. Sync planner: charged until its wall time
        (rounded up to control periods) after the replan it followed; thread planner: its job.
        Never with the candidates beside the replans (restart_candidates_beside)."""
        if self._beside:
            return False
        if self.planner is Planner.THREAD:
            fut = self._cand_future
            if fut is None:
                return False
            if not fut.done():
                return True
            self._cand_future = None
            fut.result()  # a worker exception propagates here
            return False
        return t < self._busy_until - 1e-9

    def _charge_candidate(self, x0: np.ndarray, t: float, wall: float) -> None:
        """Sync planner, after a replan measured at t (s) that took wall s: a restart's candidate due
        is solved now from its state x0 and keeps the planner busy after the replan's own latency for
        its own (both rounded up to control periods: a fixed latency charges each of them that).
        Beside the replans (restart_candidates_beside): it keeps no replan waiting; its plan waits
        for that time instead (``_offer_ready_candidate``), and the next candidate starts after it."""
        if self._beside and self._held_cand is not None:
            return
        cand, extra = self.mpc.compute_candidate(x0)
        if extra == 0:
            return
        self.calls.add("candidate", extra)
        d = self.latency.periods(wall, self.control_dt) + self.latency.periods(extra, self.control_dt)
        if self._beside:
            self._held_cand = (cand, t + d * self.control_dt)
            return
        if cand is not None:
            self.mpc.offer_candidate(cand)
        self._busy_until = t + d * self.control_dt

    def _offer_ready_candidate(self, t: float) -> None:
        """Beside the replans (restart_candidates_beside), before a warm replan measured at t (s) starts:
        a candidate that is done (thread planner: its job finished; sync: its charged time come)
        offered to that replan (mpc.offer_candidate, shifted there by the knots since its state)."""
        if not self._beside or self.mpc.plan is None:
            return
        if self.planner is Planner.THREAD:
            fut = self._cand_future
            if fut is None or not fut.done():
                return
            self._cand_future = None
            cand, wall = fut.result()  # a worker exception propagates here
            self.calls.add("candidate", wall)
        else:
            if self._held_cand is None or t < self._held_cand[1] - 1e-9:
                return
            cand, self._held_cand = self._held_cand[0], None
        if cand is not None:
            self.mpc.offer_candidate(cand)

    def _submit_candidate(self) -> None:
        """Thread planner, a replan just collected: the restart's next candidate from the state that
        replan started from, on the worker (the next replan waits for it) or, beside the replans
        (restart_candidates_beside), on a second worker of its own when none is running there."""
        if not self.mpc.candidate_due:
            return
        if not self._beside:
            self._cand_future = self._worker().submit(self._timed_candidate, self._x0_running)
        elif self._cand_future is None:
            self._cand_future = self._candidate_worker().submit(self.mpc.compute_candidate, self._x0_running,
                                                                self.mpc.step_index)

    def _timed_candidate(self, x0: np.ndarray) -> None:
        """On the worker: a restart's candidate solved and offered (its wall time recorded)."""
        wall = self.mpc.solve_candidate(x0)
        if wall > 0:
            self.calls.add("candidate", wall)

    def _submit_calls(self, x0: np.ndarray, t: float, knots: int | None) -> None:
        """Clock "calls", thread planner: start the replan from the prepared state x0 (measured at
        t s) on the worker; it may take effect once finished and (a fixed latency) not before t + d."""
        self._x0_running = np.array(x0)
        self._future = self._worker().submit(self._job_calls, self._x0_running, knots)
        self._pending_calls = (self._future, t, None)
        d = 0 if self.latency.measured else self.latency.periods(0.0, self.control_dt)
        self._t_ready = t + d * self.control_dt

    def _job_calls(self, x0: np.ndarray, knots: int | None):
        """On the worker: the solve, its first control within the bounds, and its wall time."""
        w0 = time.perf_counter()
        u_raw, plan, fallback = self.mpc.solve_from(x0, knots)
        b = self.problem.bounds
        return plan, safe_control(u_raw, b.u_min, b.u_max), fallback, time.perf_counter() - w0

    def _collect_calls(self, pend: tuple) -> tuple | None:
        """The running replan of ``pend`` (future, t of its measurement, None): once finished, the
        pending plan (plan, t, its first control), ready at the later of its fixed latency and (a
        measured latency) its wall time rounded up to control periods; before that ``pend``."""
        fut, t_origin, _ = pend
        if not fut.done():
            return pend
        plan, u0, fallback, wall = fut.result()  # a worker exception propagates here, as in the sync planner
        self._future = None
        self._count_solve(wall, plan, fallback)
        self._submit_candidate()
        if self.latency.measured:
            self._t_ready = max(self._t_ready, t_origin + self.latency.periods(wall, self.control_dt) * self.control_dt)
        self._pending_calls = (plan, t_origin, u0)
        return self._pending_calls

    def _between_calls(self, x_pol, t, replan, plan_out, t0, fallback, swapped) -> tuple:
        """The control of the plan in effect at t (its policy, or its held first control; the
        neutral control without one): ControlStep's fields but call_s."""
        neutral = self._u_hold if self._u_hold is not None else self.problem.bounds.neutral()
        if self.between is Between.HOLD or self._plan_full is None:
            u_raw = neutral
        else:
            u_raw = self._time_policy(x_pol, t)
        finite = bool(np.isfinite(u_raw).all())
        u = u_raw if finite else neutral
        return (u, replan, plan_out, time.perf_counter() - t0, fallback, not finite, swapped)

    def _feed_estimator_charged(self) -> None:
        """At a knot: tell the estimator the mean control held over the knot that ended (any n;
        the outputs are the policies', so the replan does not tell it)."""
        if self._n_sum and self.mpc.estimator is not None:
            self.mpc.estimator.applied(self._u_sum / self._n_sum)
        self._u_sum[:] = 0.0
        self._n_sum = 0

    def _build(self, plan, fallback: bool, k: int, x0: np.ndarray, fn) -> _Plan:
        """The _Plan of a solve's result (its policy over the whole plan, the first replan_every
        knots' references computed now, through ``fn``)."""
        p = self.mpc.problem
        b = p.bounds
        params = np.asarray(p.params.vector(), dtype=float).copy()
        if plan is None:
            return _Plan(None, k, None, np.array(x0), params, fallback, None, None, None, None)
        X, U, K = plan.X, plan.U, plan.gains.K
        V = plan.V if plan.V is not None else U
        pol = PlanPolicy(V if self.squash else U, K, X, U, self.n, b.u_min, b.u_max, self.squash, params, self.dt,
                         self.interpolation, fn, self.replan_every, self.ff_interp)
        return _Plan(pol, k, plan, np.array(x0), params, fallback, X, U, V, K, safe_control(U[0], b.u_min, b.u_max))

    def _activate(self, entry: _Plan, k: int) -> None:
        """entry takes effect at period k: its policy from now on, indexed from its origin."""
        entry.swap = k
        if entry.policy is not None and entry.policy._fn is not self._step_fn:
            entry.policy._fn = self._step_fn  # from now on the control thread fills its references
        self._active = entry
        self._anchor = entry.origin
        m, n = self.replan_every, self.n
        self._next_replan = next_slot(self._first, m * n, max(entry.origin + m * n, k))

    def _try_swap(self, k: int) -> bool:
        """Swap in the pending plan if it is finished and its time (origin + latency) has come."""
        pend = self._pending
        if pend is None:
            return False
        if self.planner is Planner.THREAD:
            fut = self._future
            if fut is None or not fut.done():
                return False
            if isinstance(pend.payload, Future):  # finished: its latency from its wall time
                entry, wall = fut.result()  # a worker exception propagates here, as in the sync planner
                entry.wall_s = wall
                self._count_solve(wall, entry.plan, entry.fallback)
                self._log_plan(entry)
                self._submit_candidate()
                ready = max(pend.ready, pend.origin + self.latency.periods(wall, self.control_dt))
                pend = self._pending = PendingPlan(entry, pend.origin, ready)
            if k < pend.ready:
                return False
            self._future = None
        elif k < pend.ready:
            return False
        self._pending = None
        self._activate(pend.payload, k)
        self.calls.add_latency(k - pend.origin)
        return True

    def _submit(self, x0: np.ndarray, k: int, knots: int) -> None:
        """Start a replan from the prepared state x0 (measured at period k) on the worker thread."""
        self._x0_running = np.array(x0)
        fut = self._worker().submit(self._job, self._x0_running, k, knots)
        self._future = fut
        d = self.latency.periods(0.0, self.control_dt) if not self.latency.measured else 0
        self._pending = PendingPlan(fut, k, k + d)

    def _candidate_worker(self) -> ThreadPoolExecutor:
        """The thread planner's second worker (one thread) for the restart candidates beside the
        replans (restart_candidates_beside), started at its first candidate."""
        if self._cand_executor is None:
            self._cand_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ddp-candidates")
        return self._cand_executor

    def _worker(self) -> ThreadPoolExecutor:
        """The thread planner's worker (one thread), started at its first solve."""
        if self._executor is None:
            # (the interpreter's switch interval stays at its default: shortened to control_dt / 20 it
            # did not make the control calls faster, measured; the worker releases the lock in its C calls)
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ddp-planner")
        return self._executor

    def _count_solve(self, wall: float, plan, fallback: bool) -> None:
        """A finished worker solve in the call timing: its wall time (s), iterations, fallback."""
        self.calls.add("solve", wall)
        self._solve_iterations.append(int(plan.iterations) if plan is not None else 0)
        self._solve_fallbacks += int(fallback)

    def _job(self, x0: np.ndarray, k: int, knots: int):
        """On the worker: the solve and the plan's policy (its own step function's buffers)."""
        t0 = time.perf_counter()
        u_raw, plan, fallback = self.mpc.solve_from(x0, knots)
        entry = self._build(plan, fallback, k, x0, self._worker_step_fn)
        return entry, time.perf_counter() - t0

    def _drop_running(self) -> None:
        for name in ("_future", "_cand_future"):
            fut = getattr(self, name, None)
            if fut is not None:
                fut.exception()  # waits for it; its result (or exception) is dropped with the run
                setattr(self, name, None)

    def _log_plan(self, entry: _Plan) -> None:
        if self.record:  # (the plan's arrays, sliced when the log is read)
            self._plans.append(entry)

    def _charged_log(self) -> None:
        """The plan log of the charged path, each plan over the most knots any plan was followed."""
        p = self.mpc.problem
        m, n = self.replan_every, self.n
        used = [e.policy.used for e in self._plans if e.policy is not None]
        w = max([m] + [u // n + 1 for u in used])
        L = self._log
        for key in ("replan_steps", "swap_steps", "plan_wall_s", "plan_X", "plan_U", "plan_V", "plan_K", "plan_xref",
                    "plan_params"):
            L[key] = []
        for e in self._plans:
            L["replan_steps"].append(e.origin)
            L["swap_steps"].append(e.swap)
            L["plan_wall_s"].append(e.wall_s)
            L["plan_params"].append(e.params)
            X = np.full((w + 1, p.nx), np.nan)
            U = np.full((w, p.nu), np.nan)
            V = np.full((w, p.nu), np.nan)
            K = np.full((w, p.nu, p.nx), np.nan)
            R = np.full((w * n, p.nx), np.nan)
            if e.policy is not None:
                N = e.U.shape[0]
                c = min(w, N)
                X[:c + 1], U[:c], V[:c], K[:c] = e.X[:c + 1], e.U[:c], e.V[:c], e.K[:c]
                f = min(w, e.policy._filled)  # every knot a policy was evaluated at is filled
                R[:f * n] = e.policy.Xref[:f * n]
            L["plan_X"].append(X)
            L["plan_U"].append(U)
            L["plan_V"].append(V)
            L["plan_K"].append(K)
            L["plan_xref"].append(R)
