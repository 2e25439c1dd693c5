"""The project's receding-horizon box-QP DDP controller as a RealAIGym entry (self-contained).

Built only from the project's public API: ddp_runtime.model.load_model (RK4 model, dt 0.01 s) with
PhysicalParams of the benchmark's arm (the project takes inertias about the centre of mass and
d = r: I_com = I_joint - m r^2; no damping, as the leaderboard's rigid plant), Problem (horizon
300 knots, the weights of ddp_runtime/defaults.toml, |u| <= 6 N m), SolverOptions(BOXQP,
COMPILED), MPCOptions (iteration caps and hold mode of defaults.toml; the cold solve's
cold_multistart / keep_failed_cold_plan) and RecedingHorizonController (with the quadratic cost's
seed_problem for the periodic cost), the estimators of ddp_runtime/estimators.py and
ddp_runtime/delay.py, and controller.Between. No online parameter estimation (the benchmark's
nominal model is exact). The same features for any model, in ddp_runtime.controller.Controller
and its configuration (the same option names): docs/controller.md, which also lists what this
entry still does in its own loop.

Knots are ``dt`` apart (10 ms by default, a multiple of 2 ms). The benchmark calls every 2 ms:
the controller replans on the call at which ``replan_every`` knots have passed since the last plan
(the MPC's warm start shifted by as many knots), and in between applies the current knot's policy
u = clip(u_ff + K (x - x_plan(t))) with x_plan(t) linear between the plan's knots
(``between="policy"``), or holds the last plan's first control (``between="hold"``, the 100 Hz
controller). Optionally the measured velocities are low-pass filtered (first order, time constant
``vel_filter_tau`` s) before the 2 ms feedback; with ``filter_plan`` the plans start from the
filtered state too (else from the raw measurement).
With ``periodic_cost`` the plans use the models ``*_periodic`` (codegen/cost.py: the angle errors
as chords, a whole turn costs nothing; the hold mode wraps the angles); their cost is stationary at
rest hanging, so a cold start also solves the quadratic cost's problem and starts a periodic solve
from its plan. With ``delay_max_steps`` d_max > 0 the measurement's delay (0..d_max calls, not
known) is estimated online from one-step residuals of the model under the torques sent, and the
state is predicted forward by it (ddp_runtime/delay.py) before anything else sees the measurement.
With ``observer_gain`` g > 0 the velocities are estimated instead: predict the state over 2 ms
with the controller's model (the project's generated RK4 at dt 0.002) under the torque it sent,
then v = v_pred + g (v_meas - v_pred) + h (q_meas - q_pred) / 2 ms (h = ``observer_q_gain``);
positions are taken as measured. The estimate feeds the plans and the 2 ms feedback.
After a gap of more than ``cold_gap`` s between calls (the v3 resets: the benchmark's reset PID
took over) the controller starts over with a cold first solve from the state it sees.
With ``wrap_on_start`` the first call after a (cold) start fixes an angle offset of whole turns
so that q1 lies in [0, 2 pi) and q2 in [-pi, pi], and subtracts it from every later measurement
until the next start (the dynamics are 2 pi periodic; the cost's target (pi, 0) is not): the plan
then heads for the nearest upright instead of unwinding turns. From the hanging start
(0, 0, 0, 0) the offset is 0 (v2 runs are unchanged).
The controller is never told which test runs.
"""
from __future__ import annotations

import math
import time
from dataclasses import InitVar, dataclass

import numpy as np

from ddp_runtime.controller import Between  # what the entry does at the 2 ms calls between its replans

from ddp_runtime.options_schema import entry_default as E

from .params import PendulumParams, leaderboard_params

KNOT_DT = E("dt")  # s: the entry's knot spacing (the schema's entry default of dt)
CALL_DT = 0.002  # s: the benchmark asks for a control every 2 ms
_CACHE: dict = {}


def project_params(p: PendulumParams):
    """The benchmark's parameters as the project's PhysicalParams (inertia about the COM)."""
    from ddp_runtime.arm.params import PhysicalParams
    return PhysicalParams(g=p.g, m1=p.m1, m2=p.m2, l1=p.l1, l2=p.l2, d1=p.r1, d2=p.r2,
                          I1=p.I1 - p.m1 * p.r1 ** 2, I2=p.I2 - p.m2 * p.r2 ** 2, b1=p.b1, b2=p.b2)


def _defaults() -> dict:
    from ddp_runtime.experiments import load_config
    return load_config()


@dataclass(frozen=True)
class DDPFactory:
    """Picklable factory of the DDP entry. Its fields are the options schema's preset keys
    (ddp_runtime/options_schema.py, docs/configuration.md), their defaults the entry's
    (``entry_default``); None fields take ddp_runtime/defaults.toml's values."""

    robot: str = "pendubot"
    u_max: float = E("u_max")
    horizon: int = E("horizon")
    between: Between = Between(E("between"))  # a Between or its value ("policy" / "hold")
    vel_filter_tau: float = E("vel_filter_tau")  # s; 0: no filter
    filter_plan: bool = E("filter_plan")  # also plan from the filtered velocities (else only the 2 ms feedback sees them)
    observer_gain: float = E("observer_gain")  # (0, 1]: model-based velocity observer instead (see below); 0: off
    observer_q_gain: float = E("observer_q_gain")  # weight of the position innovation in the observer's velocity correction
    P: tuple | None = E("P")
    R: tuple | None = E("R")
    P_N: tuple | None = E("P_N")
    hold_mode: bool = E("hold_mode")
    first_iterations: int | None = E("first_iterations")
    step_iterations: int | None = E("step_iterations")
    second_order: bool = E("second_order")  # full DDP (False: iLQR, the dynamics' second-order terms dropped)
    ilqr_replans: bool = E("ilqr_replans")  # the warm-started replans by iLQR, the cold plans by second_order's method
    warm_start_choice: bool = E("warm_start_choice")  # the warm start also tries the open-loop shift (one rollout more)
    # s: each replan's solve stops at its first iteration past this and returns its best plan so far
    # (not the episode's first plan); None: the iteration caps only
    time_budget: float | None = E("time_budget")
    cold_gap: float = E("cold_gap")  # s
    wrap_on_start: bool = E("wrap_on_start")  # at a (cold) start, shift the angles by multiples of 2 pi (see below)
    dt: float = E("dt")  # s between the plan's knots (a multiple of the benchmark's 2 ms; SwingupConfig.dt)
    replan_every: int = E("replan_every")  # knots between replans (the policy of the plan in between)
    ff_interp: bool = E("ff_interp")  # "policy": interpolate the feedforward linearly between knots (else held)
    hold_P: tuple | None = E("hold_P")  # hold-mode stage weight (None: the model task's)
    hold_enter: tuple | None = E("hold_enter")
    hold_exit: tuple | None = E("hold_exit")
    rewrap: float | None = E("rewrap")  # h > 0 [rad]: re-choose the whole-turn offset when the arm is more than pi + h from its target (None: only at a start)
    cold_multistart: bool = E("cold_multistart")  # a cold start also tries iLQR (+ DDP polish) and keeps the cheaper finite plan
    periodic_cost: bool = E("periodic_cost")  # plan with the cost periodic in the angles (models *_periodic, codegen/cost.py)
    delay_max_steps: int = E("delay_max_steps")  # > 0: estimate a measurement delay of up to this many 2 ms calls and predict it away (delay.py)
    # the compute time charged to each replan (ddp_runtime.latency): "measured", seconds >= 0, or a
    # Latency; 0: none. A plan takes effect that many 2 ms calls after its measurement, the previous
    # plan's policy (or held control) running until then; the episode's first plan (t = 0) is exempt
    latency: object = E("latency")
    # |qd_i| <= qd_max rad/s on both joints, held by the DDP (the augmented-Lagrangian loop of
    # ddp_runtime/constrained.py, multipliers warm-started by the plan's shift; docs/constraints.md);
    # None: no state bound (the benchmark's hardware rules reset above 20 rad/s and stop at 25)
    qd_max: float | None = E("qd_max")
    margin: float = E("margin")  # rad/s: the plans hold |qd| <= qd_max - margin (violations reported against qd_max)
    # the old names (issue 20, item 1: one name per knob), refused with the new one
    knot_dt: InitVar[object] = None
    replan_knots: InitVar[object] = None

    def __post_init__(self, knot_dt=None, replan_knots=None):
        from ddp_runtime.factory import renamed_error
        for old, value in (("knot_dt", knot_dt), ("replan_knots", replan_knots)):
            if value is not None:
                raise ValueError(renamed_error(old))
        if not isinstance(self.between, Between):
            try:
                object.__setattr__(self, "between", Between(self.between))
            except ValueError:
                raise ValueError(f"between must be 'policy' or 'hold', got {self.between!r}") from None
        from ddp_runtime.latency import Latency
        object.__setattr__(self, "latency", Latency.parse(self.latency))

    def __call__(self) -> "DDPController":
        return DDPController(self)


def _vec(name, v, n, positive=False):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.isfinite(a).all() or (a < 0).any() or (positive and (a <= 0).any()):
        raise ValueError(f"{name} must be {n} finite numbers {'> 0' if positive else '>= 0'}, got {v!r}")


def validate_factory(f: DDPFactory) -> None:
    """Raise ValueError (one line) for a configuration the controller cannot run."""
    def num(name, lo=None, lo_open=False, hi=None):
        v = getattr(f, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
                (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
            rng = (f"> {lo}" if lo_open else f">= {lo}") if lo is not None else ""
            rng += f" and <= {hi}" if hi is not None else ""
            raise ValueError(f"{name} must be a finite number {rng}, got {v!r}")
    if f.robot not in ("pendubot", "acrobot"):
        raise ValueError(f"robot must be 'pendubot' or 'acrobot', got {f.robot!r}")
    if not isinstance(f.between, Between):
        raise ValueError(f"between must be 'policy' or 'hold', got {f.between!r}")
    num("u_max", 0.0, True)
    num("vel_filter_tau", 0.0)
    num("observer_gain", 0.0, hi=1.0)
    num("observer_q_gain", 0.0)
    num("cold_gap", 0.0, True)
    num("dt", 0.0, True)
    steps = f.dt / 0.002
    if abs(steps - round(steps)) > 1e-9 * steps:
        raise ValueError(f"dt must be a multiple of the benchmark's 2 ms, got {f.dt!r}")
    if isinstance(f.delay_max_steps, bool) or not isinstance(f.delay_max_steps, int) or f.delay_max_steps < 0:
        raise ValueError(f"delay_max_steps must be an integer >= 0, got {f.delay_max_steps!r}")
    for name in ("horizon", "first_iterations", "step_iterations", "replan_every"):
        v = getattr(f, name)
        if v is None and name != "horizon":
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < (2 if name == "horizon" else 1):
            raise ValueError(f"{name} must be an integer >= {2 if name == 'horizon' else 1}, got {v!r}")
    if f.replan_every >= f.horizon:
        raise ValueError(f"replan_every must be below the horizon ({f.horizon} knots), got {f.replan_every!r}")
    for name in ("P", "P_N", "hold_P"):
        if getattr(f, name) is not None:
            _vec(name, getattr(f, name), 4)
    if f.R is not None:
        _vec("R", f.R, 1, positive=True)
    for name in ("hold_enter", "hold_exit"):
        if getattr(f, name) is not None:
            _vec(name, getattr(f, name), 4, positive=True)
    if f.rewrap is not None:
        num("rewrap", 0.0, True)
    if f.time_budget is not None:
        num("time_budget", 0.0, True)
    num("margin", 0.0)
    if f.qd_max is not None:
        num("qd_max", 0.0, True)
        if f.margin >= f.qd_max:
            raise ValueError(f"margin ({f.margin:g}) must be below qd_max ({f.qd_max:g})")
    from ddp_runtime.latency import Latency
    if not isinstance(f.latency, Latency):
        raise ValueError(f"latency must be 'measured' or a number of seconds >= 0, got {f.latency!r}")
    for name in ("filter_plan", "hold_mode", "wrap_on_start", "ff_interp", "cold_multistart", "periodic_cost",
                 "second_order", "ilqr_replans", "warm_start_choice"):
        if not isinstance(getattr(f, name), bool):
            raise ValueError(f"{name} must be true or false, got {getattr(f, name)!r}")


class DDPController:
    def __init__(self, f: DDPFactory):
        validate_factory(f)
        from ddp_runtime.model import load_model
        from ddp_runtime.mpc import MPCOptions
        from ddp_runtime.problem import Problem
        from ddp_runtime.arm.params import X_HANGING
        from ddp_runtime.types import Backend, Bounds, CostWeights, InputMode, SolverOptions, StateBounds
        self.f = f
        run = _defaults()["run"]
        def model_of(name):
            key = (name, f.dt)
            if key not in _CACHE:  # one loaded model per process, model and knot spacing
                _CACHE[key] = load_model(name, "rk4", project_params(leaderboard_params(f.robot)), f.dt)
            return _CACHE[key]

        model = model_of(f.robot + ("_periodic" if f.periodic_cost else ""))
        t = model.task  # the paper's weights and hold mode (codegen/models/arm2r.py)
        w = CostWeights.diagonal(f.P or t.P, f.R or t.R, f.P_N or t.P_N)
        bounds = Bounds.symmetric(f.u_max, 1)
        state_bounds = None
        if f.qd_max is not None:
            inf, v = np.inf, float(f.qd_max) - float(f.margin)
            state_bounds = StateBounds(np.array([-inf, -inf, -v, -v]), np.array([inf, inf, v, v]))
        self.problem = Problem(model, X_HANGING, f.horizon, w, bounds, state_bounds=state_bounds)
        # the periodic cost is stationary at rest hanging (its angle gradients 2 P sin(e) vanish at
        # e = pi): a cold start also tries the quadratic cost's plan as the periodic solve's start
        self.seed_problem = Problem(model_of(f.robot), X_HANGING, f.horizon, w, bounds) if f.periodic_cost else None
        self.sopt = SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, second_order=f.second_order,
                                  time_budget_s=f.time_budget)
        hold_P = tuple(f.hold_P or t.hold_P) if (f.hold_mode and (f.hold_P or t.hold_P) is not None) else None
        self.mopt = MPCOptions(first_iterations=f.first_iterations or run["first_iterations"],
                               step_iterations=f.step_iterations or run["step_iterations"],
                               hold_P=hold_P, hold_enter=tuple(f.hold_enter or t.hold_enter),
                               hold_exit=tuple(f.hold_exit or t.hold_exit), replan_every=f.replan_every,
                               # the multistart keeps its cheapest cold plan even when its solve stopped at mu_max
                               cold_multistart=f.cold_multistart,
                               keep_failed_cold_plan=f.cold_multistart or f.periodic_cost,
                               # the globalised start (docs/global_swingup.md) is off here: the entry's
                               # shipped scores stay as they were (its cold starts have their own seeds)
                               restart_seeds=0, ilqr_replans=f.ilqr_replans,
                               warm_start_choice=f.warm_start_choice)
        self.j = 0 if f.robot == "pendubot" else 1
        # the estimators (Estimator protocol, fed every call: ddp_runtime/estimators.py), in the order
        # the measurement meets them: the delay predictor, then the velocity filter or the observer
        from ddp_runtime.estimators import VelocityLowPass, VelocityObserver
        self.delay = None
        if f.delay_max_steps > 0:
            from ddp_runtime.delay import DelayEstimator
            self.delay = DelayEstimator(model, self.problem.params, CALL_DT, max_steps=f.delay_max_steps)
        self.vel_filter = VelocityLowPass(f.vel_filter_tau, 2) if f.vel_filter_tau > 0.0 else None
        self.observer = VelocityObserver(model, self.problem.params, f.observer_gain, f.observer_q_gain) \
            if f.observer_gain > 0.0 else None
        self.reset()

    def reset(self) -> None:
        """A new episode: fresh controller state and an empty timing record."""
        from ddp_runtime.latency import CallTimes
        self.calls = CallTimes()
        self._reset_state()

    def timing(self) -> dict:
        """The episode's call times by kind (ddp_runtime.latency.CallTimes.report at 2 ms): first
        (the episode's first plan, t = 0: computed before the start, not a replan), cold (a cold
        start after a gap in the calls), replan, policy (the calls between replans); the latency
        charged, in calls (latency_periods), and the latency setting."""
        out = self.calls.report(CALL_DT)
        out["latency"] = self.f.latency.describe()
        return out

    def _reset_state(self) -> None:
        from ddp_runtime.mpc import RecedingHorizonController
        self.rhc = RecedingHorizonController(self.problem, self.sopt, self.mopt, seed_problem=self.seed_problem)
        self.plan = None
        self.t_plan = -math.inf
        self.t_last = None
        self.u_hold = 0.0
        self.u_sent = 0.0
        self.offset = None
        self.replans = 0
        self.rewraps = 0
        for est in (self.delay, self.vel_filter, self.observer):
            if est is not None:
                est.reset()
        # latency (ddp_runtime.latency): a plan not yet in effect, (plan, t of its measurement, its
        # first control clipped), and the time it takes effect; the time of the next replan slot
        self.pending = None
        self.t_ready = math.inf
        self.t_next = -math.inf
        self.exempt = True  # the next cold plan is the episode's first (t = 0): computed before the start
        self.last_call = None  # what the last call did: first, cold, replan or policy (for the timing report)

    def _restart(self) -> None:
        """After a gap in the calls: a new start, whose cold plan is charged (not the episode's first)."""
        self._reset_state()
        self.exempt = False

    def _out(self, u: float) -> np.ndarray:
        out = np.zeros(2)
        out[self.j] = u
        return out

    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        c0 = time.perf_counter()
        out = self._control(t, x)
        if self.delay is not None:
            self.delay.period_input(self.u_sent, CALL_DT)
        self.calls.add(self.last_call, time.perf_counter() - c0)
        return out

    def _control(self, t: float, x: np.ndarray) -> np.ndarray:
        f = self.f
        x = np.asarray(x, dtype=float)
        if self.t_last is not None and t - self.t_last > f.cold_gap:
            self._restart()
        dt_call = 0.0 if self.t_last is None else t - self.t_last
        self.t_last = t
        if f.wrap_on_start:
            if self.offset is None:
                two_pi = 2.0 * math.pi
                self.offset = np.array([two_pi * math.floor(x[0] / two_pi), two_pi * round(x[1] / two_pi), 0.0, 0.0])
            x = x - self.offset
            if f.rewrap is not None:
                x = self._rewrap(x)
        if self.delay is not None:
            x = self.delay.observe(x)
        xf = x
        if self.vel_filter is not None:  # the 2 ms feedback's state (and the plans' with filter_plan)
            self.vel_filter.period_input(self.u_sent, dt_call)
            xf = self.vel_filter.observe(x)
        if self.observer is not None:  # instead: the observer's estimate for the plans and the feedback
            self.observer.period_input(self.u_sent, dt_call)
            xf = x = self.observer.observe(x)
        if not f.latency.zero:
            return self._charged(t, x, xf)
        if self.plan is None or t - self.t_plan >= f.replan_every * f.dt - 1e-9:
            self.last_call = "first" if self.exempt else ("cold" if self.plan is None else "replan")
            self.exempt = False
            u, plan, _, _ = self.rhc.control(xf if f.filter_plan else x)
            lo, hi = self.problem.bounds.u_min[0], self.problem.bounds.u_max[0]
            self.u_hold = float(np.clip(u[0], lo, hi)) if np.isfinite(u).all() else 0.0
            self.plan, self.t_plan = plan, t
            self.replans += 1
            self.calls.add_latency(0)
            self.u_sent = self.u_hold
            return self._out(self.u_hold)
        self.last_call = "policy"
        return self._out(self._between(t, xf))

    def _charged(self, t: float, x: np.ndarray, xf: np.ndarray) -> np.ndarray:
        """A call with a latency (ddp_runtime.latency): a plan takes effect ceil(latency / 2 ms)
        calls after its measurement (measured: its wall time), used from then on with its
        measurement's time as its origin; the next replan starts at the first replan slot (every
        replan_every knots) at or after that; the episode's first plan is exempt (at once)."""
        f = self.f
        interval = f.replan_every * f.dt
        eps = 1e-9
        if self.pending is not None and t >= self.t_ready - eps:
            self.plan, self.t_plan, self.u_hold = self.pending
            self.pending = None
            self.calls.add_latency(int(round((t - self.t_plan) / CALL_DT)))
            # the first slot t_plan + i interval at or after max(t_plan + interval, t)
            i = max(1, math.ceil((t - self.t_plan) / interval - eps))
            self.t_next = self.t_plan + i * interval
        if self.pending is None and (self.plan is None or t >= self.t_next - eps):
            first = self.exempt
            self.last_call = "first" if first else ("cold" if self.rhc.plan is None else "replan")
            self.exempt = False
            knots = None
            if self.rhc.plan is not None:
                knots = max(1, int(round((t - self.t_plan) / f.dt)))
            w0 = time.perf_counter()
            u, plan, _ = self.rhc.solve_from(self.rhc.prepare(xf if f.filter_plan else x), knots)
            wall = time.perf_counter() - w0
            lo, hi = self.problem.bounds.u_min[0], self.problem.bounds.u_max[0]
            u_new = float(np.clip(u[0], lo, hi)) if np.isfinite(u).all() else 0.0
            self.replans += 1
            d = 0 if first else f.latency.periods(wall, CALL_DT)
            if d == 0:  # in effect at once: the plan's first control, as without a latency
                self.plan, self.t_plan, self.u_hold = plan, t, u_new
                self.calls.add_latency(0)
                self.t_next = t + interval
                self.u_sent = self.u_hold
                return self._out(self.u_hold)
            self.pending = (plan, t, u_new)
            self.t_ready = t + d * CALL_DT
        else:
            self.last_call = "policy"
        return self._out(self._between(t, xf))

    def _between(self, t: float, xf: np.ndarray) -> float:
        """The control of the plan in effect at t (its policy, or its held first control), sent."""
        f = self.f
        if f.between is Between.HOLD or self.plan is None:
            self.u_sent = self.u_hold
            return self.u_hold
        tau = (t - self.t_plan) / f.dt
        i = min(int(tau), len(self.plan.U) - 1)
        s = min(tau - i, 1.0)  # past the plan's end (a latency): its final state (no extrapolation)
        X = self.plan.X
        x_ref = (1.0 - s) * X[i] + s * X[i + 1]
        u_ff = self.plan.U[i, 0]
        if f.ff_interp and i + 1 < len(self.plan.U):
            u_ff = (1.0 - s) * u_ff + s * self.plan.U[i + 1, 0]
        u = u_ff + self.plan.gains.K[i, 0] @ (xf - x_ref)
        if not np.isfinite(u):
            u = self.u_hold
        self.u_sent = float(np.clip(u, -f.u_max, f.u_max))
        return self.u_sent

    def _rewrap(self, x: np.ndarray) -> np.ndarray:
        """Move the target to the nearest upright (whole turns of q1, q2) once the arm is more than
        pi + h away from it; the plans are shifted by the same turns (the dynamics are 2 pi periodic),
        so the warm start stays consistent."""
        from dataclasses import replace
        h = self.f.rewrap
        two_pi = 2.0 * math.pi
        d = np.zeros(4)
        if abs(x[0] - math.pi) > math.pi + h:
            d[0] = two_pi * math.floor(x[0] / two_pi)
        if abs(x[1]) > math.pi + h:
            d[1] = two_pi * round(x[1] / two_pi)
        if not d.any():
            return x
        self.offset = self.offset + d
        self.rewraps += 1
        same = self.plan is self.rhc.plan
        pending_same = self.pending is not None and self.pending[0] is self.rhc.plan
        if self.rhc.plan is not None:
            self.rhc.plan = replace(self.rhc.plan, X=self.rhc.plan.X - d)
        if self.plan is not None:
            self.plan = self.rhc.plan if same else replace(self.plan, X=self.plan.X - d)
        if self.pending is not None and self.pending[0] is not None:
            plan, t0, u0 = self.pending
            self.pending = (self.rhc.plan if pending_same else replace(plan, X=plan.X - d), t0, u0)
        if self.observer is not None:
            self.observer.shift(d)
        return x - d
