"""The project's receding-horizon box-QP DDP controller as a RealAIGym entry: a thin adapter over
the one controller stack, ddp_runtime.controller.Controller (docs/controller.md, "The entry is an
adapter").

DDPController builds, from DDPFactory's fields (the options schema's preset keys, its presets in
presets.toml), only what the benchmark needs: ddp_runtime.model.load_model (RK4 model, dt 0.01 s)
with PhysicalParams of the benchmark's arm (the project takes inertias about the centre of mass
and d = r: I_com = I_joint - m r^2; no damping, as the leaderboard's rigid plant), Problem
(horizon 300 knots, the weights of ddp_runtime/defaults.toml, |u| <= 6 N m), SolverOptions(BOXQP,
COMPILED), MPCOptions (iteration caps and hold mode of defaults.toml; the cold solve's
cold_multistart / keep_failed_cold_plan), a RecedingHorizonController (with the quadratic cost's
seed_problem for the periodic cost) whose estimator is the chain of ddp_runtime/estimators.py and
ddp_runtime/delay.py below, and one Controller(clock="calls", interpolation "linear") with the
factory's replan_every, latency, ff_interp, between, cold_gap, wrap_on_start and rewrap. Every
``control(t, x)`` is that Controller's ``control(x, t)`` (the benchmark's argument order), its
control the torque of the actuated joint (the other 0). Online parameter identification only with
``identify_params`` (below; the presets tuned / realtime have none: the benchmark's nominal model
is exact). The loop itself is the Controller's; what it does, in the entry's terms:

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
With ``identify_params`` (names of the model's PhysicalParams, e.g. b1, d1, I2) an extended Kalman
filter on the state and those parameters (model_estimation.PeriodModelEstimator: the generated
step_jac over each 2 ms call under the torque sent; noise ``identify_meas_std`` /
``identify_process_std``, prior ``identify_rel_std`` / ``identify_abs_std``, each kept within
``identify_bound`` prior stds of its nominal value) sees the
delay-compensated measurement; every ``identify_update_every`` calls from the
``identify_min_calls``-th on, the plans (the MPC's set_params, at the next knot) and the observer /
delay estimate (set_params) adopt its parameters; a new episode starts from the nominal ones.
Its state estimate is passed on only with ``identify_filter`` (then it replaces the observer);
otherwise the observer after it estimates the velocities from the measurement as before.
With a ``latency`` a plan takes effect that many 2 ms calls (rounded up) after its measurement,
the previous plan running until then; the episode's first plan (t = 0) is exempt.
With ``planner = "thread"`` the replans run on a worker thread beside the calls (controller.py,
"Latency and the thread planner"): a replan call hands the prepared state to the worker and
answers at once from the plan in effect; a finished plan takes effect at the next call (with a
fixed latency not before its measurement's time plus it), indexed from its measurement's time; the
estimators get their own model (own function buffers). Such a controller is ``paced``: the
benchmark's simulations (simulate.run_episode, hardware.run_hardware_episode) then run it in real
time, and a call that overruns its 2 ms period makes the periods it overran pass without a call.
After a gap of more than ``cold_gap`` s between calls (the v3 resets: the benchmark's reset PID
took over) the controller starts over with a cold first solve from the state it sees (charged with
a latency).
With ``wrap_on_start`` the first call after a (cold) start fixes an angle offset of whole turns
so that q1 lies in [0, 2 pi) and q2 in [-pi, pi], and subtracts it from every later measurement
until the next start (the dynamics are 2 pi periodic; the cost's target (pi, 0) is not): the plan
then heads for the nearest upright instead of unwinding turns. From the hanging start
(0, 0, 0, 0) the offset is 0 (v2 runs are unchanged).
With ``friction_ff`` a > 0 (the preset ``hardware``: the ICRA 2025 hardware stage's robot is design
C.1 model 1.0 with its friction) every call adds a (b qd + cf atan(k qd)) of model 1.0 (b, cf per
joint, k = ``friction_ff_slope``) at the estimator chain's last velocity estimate (the
measurement without an estimator) to both joints' torques: the passive joint gets that alone
(the benchmark clips it to the rules' 0.5 N m), the plans, the observer and the delay estimate see
the torque they sent. With ``friction_model`` the plans, the observer and the delay estimate use
the ``*_friction_implicit`` variant (ddp_runtime.variants) with model 1.0's b, cf (times 1 - a),
its rotor (Ir, gear 6) and the law's slope ``friction_model_slope``; no periodic cost with it.
The controller is never told which test runs.
"""
from __future__ import annotations

from dataclasses import InitVar, dataclass, fields
from pathlib import Path

import numpy as np

from ddp_runtime.controller import Between  # what the entry does at the 2 ms calls between its replans

from ddp_runtime.options_schema import coerce, preset_options
from ddp_runtime.options_schema import entry_default as E

from .params import PendulumParams, leaderboard_params
from .scoring import above_line

KNOT_DT = E("dt")  # s: the entry's knot spacing (the schema's entry default of dt)
CALL_DT = 0.002  # s: the benchmark asks for a control every 2 ms
_CACHE: dict = {}
#: the parameters identify_params may name: the rigid models' (*_periodic too) not fixed at 0
#: (cf1, cf2, Ir are: the Coulomb friction and the rotor need the *_friction models)
IDENTIFIABLE = ("g", "m1", "m2", "l1", "l2", "d1", "d2", "I1", "I2", "b1", "b2", "gr", "kf")


def project_params(p: PendulumParams):
    """The benchmark's parameters as the project's PhysicalParams (inertia about the COM)."""
    from ddp_runtime.arm.params import PhysicalParams
    return PhysicalParams(g=p.g, m1=p.m1, m2=p.m2, l1=p.l1, l2=p.l2, d1=p.r1, d2=p.r2,
                          I1=p.I1 - p.m1 * p.r1 ** 2, I2=p.I2 - p.m2 * p.r2 ** 2, b1=p.b1, b2=p.b2)


def friction_params(robot: str, slope: float, keep: float = 1.0):
    """The entry's PhysicalParams with the friction of design C.1 model 1.0 (the hardware stage's
    robot): its viscous b and Coulomb cf times ``keep`` (the share not compensated by friction_ff),
    its rotor Ir with gear ratio gr, the law's slope kf = ``slope``; the rest as project_params."""
    from dataclasses import replace as _replace
    from .params import DESIGN_C1_MODEL_1_0 as M
    rigid = project_params(leaderboard_params(robot))
    return _replace(rigid, b1=keep * M.b1, b2=keep * M.b2, cf1=keep * M.cf1, cf2=keep * M.cf2, Ir=M.Ir, gr=M.gr,
                    kf=float(slope))


def friction_torque(qd, fraction: float, slope: float) -> np.ndarray:
    """``fraction`` of design C.1 model 1.0's friction torque b qd + cf atan(slope qd) (2,) at the
    joint velocities qd (2,) (N m): the entry's friction feed-forward."""
    from .params import DESIGN_C1_MODEL_1_0 as M
    qd = np.asarray(qd, dtype=float)
    b, cf = np.array([M.b1, M.b2]), np.array([M.cf1, M.cf2])
    return fraction * (b * qd + cf * np.arctan(slope * qd))


class HeightRule:
    """The benchmark's goal set as a goal_set of the MPC (mpc.RecedingHorizonController): the states
    X (n, 4) whose end effector is above the line (scoring.above_line: the v3 and hardware uptime,
    the v2 swing-up time), with the robot's leaderboard link lengths."""

    def __init__(self, robot: str):
        self.params = leaderboard_params(robot)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return above_line(np.asarray(X, dtype=float), self.params)


def library_path(name: str) -> Path:
    """A plan_library value as a file: the path itself if it exists (relative: to the current
    directory), else relative to this package (its shipped libraries/)."""
    p = Path(name).expanduser()
    if p.exists() or p.is_absolute():
        return p
    return Path(__file__).parent / p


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
    restart_multistart: bool = E("restart_multistart")  # a restart after a gap runs the multistart too
    restart_candidates: int = E("restart_candidates")  # a restart's other starts, one per replan after it
    restart_candidates_beside: bool = E("restart_candidates_beside")  # ... beside the replans (a charged planner)
    ilqr_candidates: bool = E("ilqr_candidates")  # ... solved by iLQR (the cold plans full DDP)
    restart_candidate_rank: str = E("restart_candidate_rank")  # cost | goal_time (here: the benchmark's height rule)
    plan_library: str | None = E("plan_library")  # a plan library file for the restarts (ddp_runtime/plan_library.py)
    wrap_on_start: bool = E("wrap_on_start")  # at a (cold) start, shift the angles by multiples of 2 pi (see below)
    dt: float = E("dt")  # s between the plan's knots (a multiple of the benchmark's 2 ms; SwingupConfig.dt)
    replan_every: int = E("replan_every")  # knots between replans (the policy of the plan in between)
    ff_interp: bool = E("ff_interp")  # "policy": interpolate the feedforward linearly between knots (else held)
    hold_P: tuple | None = E("hold_P")  # hold-mode stage weight (None: the model task's)
    hold_enter: tuple | None = E("hold_enter")
    hold_exit: tuple | None = E("hold_exit")
    # the stage weight's diagonal of the plans after a restart (a gap in the calls: the v3 and hardware
    # resets) to the episode's end, in place of P; None: P (mpc.MPCOptions.restart_P)
    restart_P: tuple | None = E("restart_P")
    rewrap: float | None = E("rewrap")  # h > 0 [rad]: re-choose the whole-turn offset when the arm is more than pi + h from its target (None: only at a start)
    cold_multistart: bool = E("cold_multistart")  # a cold start also tries iLQR (+ DDP polish) and keeps the cheaper finite plan
    periodic_cost: bool = E("periodic_cost")  # plan with the cost periodic in the angles (models *_periodic, codegen/cost.py)
    delay_max_steps: int = E("delay_max_steps")  # > 0: estimate a measurement delay of up to this many 2 ms calls and predict it away (delay.py)
    # the compute time charged to each replan (ddp_runtime.latency): "measured", seconds >= 0, or a
    # Latency; 0: none. A plan takes effect that many 2 ms calls after its measurement, the previous
    # plan's policy (or held control) running until then; the episode's first plan (t = 0) is exempt
    latency: object = E("latency")
    # sync: replan inside the call (reproducible); thread: replan on a worker thread beside the
    # calls, each call answered from the plan in effect (a robot's loop; simulations pace themselves)
    planner: str = E("planner")
    # |qd_i| <= qd_max rad/s on both joints, held by the DDP (the augmented-Lagrangian loop of
    # ddp_runtime/constrained.py, multipliers warm-started by the plan's shift; docs/constraints.md);
    # None: no state bound (the benchmark's hardware rules reset above 20 rad/s and stop at 25)
    qd_max: float | None = E("qd_max")
    margin: float = E("margin")  # rad/s: the plans hold |qd| <= qd_max - margin (violations reported against qd_max)
    # online identification (model_estimation.PeriodModelEstimator, an EKF every 2 ms call on the
    # state and these parameters of the entry's model; the plans and the observer adopt its estimate)
    identify_params: tuple | None = E("identify_params")  # names of PhysicalParams (not cf1, cf2, Ir: fixed at 0 in the rigid models); None: off
    identify_filter: bool = E("identify_filter")  # the EKF's state replaces the velocity observer (else it identifies only)
    identify_meas_std: object = E("identify_meas_std")  # one number or (4,)
    identify_process_std: object = E("identify_process_std")  # per sqrt(s), one number or (4,)
    identify_rel_std: float = E("identify_rel_std")  # prior std / |nominal|
    identify_abs_std: float = E("identify_abs_std")  # prior std where the nominal is 0
    identify_bound: float = E("identify_bound")  # > 0: each parameter within nominal +- this many prior stds
    identify_update_every: int = E("identify_update_every")  # calls
    identify_min_calls: int = E("identify_min_calls")  # calls
    # > 0: the plans take the nominal model while more than this fraction of the last
    # identify_gate_window calls' innovations failed the filter's NIS gate (model_estimation)
    identify_gate: float = E("identify_gate")
    identify_gate_window: int = E("identify_gate_window")  # calls
    # with identify_gate: a gated stretch's end restores the estimate from before its failures
    identify_gate_restore: bool = E("identify_gate_restore")
    # the robot's friction (design C.1 model 1.0: the ICRA 2025 hardware stage's robot, params.py)
    friction_model: bool = E("friction_model")  # plan with the *_friction_implicit variant and model 1.0's friction
    friction_model_slope: float = E("friction_model_slope")  # s/rad: kf of the model's law cf atan(kf qd)
    friction_ff: float = E("friction_ff")  # [0, 1]: feed-forward this fraction of model 1.0's friction torque
    friction_ff_slope: float = E("friction_ff_slope")  # s/rad: the compensated law's slope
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
        from ddp_runtime.latency import Latency, Planner
        object.__setattr__(self, "latency", Latency.parse(self.latency))
        object.__setattr__(self, "planner", Planner.parse(self.planner).value)

    def __call__(self) -> "DDPController":
        return DDPController(self)


def validate_factory(f: DDPFactory) -> None:
    """Raise ValueError (one line) for a configuration the controller cannot run: each field by its
    option of the schema (options_schema.coerce, the one validator of config files, flags and
    presets: type, range, choices, the 4 states' and 1 control's sizes; None where the entry
    defaults to defaults.toml), then what no single option says: the robot, the benchmark's 2 ms
    grid, replans within the horizon, the speed bound's margin, the identifiable parameters.
    Whether its plan library loads: ``check_library``."""
    if f.robot not in ("pendubot", "acrobot"):
        raise ValueError(f"robot must be 'pendubot' or 'acrobot', got {f.robot!r}")
    options = preset_options()
    for fld in fields(f):
        if fld.name == "robot":
            continue
        v = getattr(f, fld.name)
        if v is None and options[fld.name].entry_default is None:
            continue  # the model's task or defaults.toml
        coerce(options[fld.name], v, name=fld.name, sizes={"nx": 4, "nu": 1})
    if isinstance(f.u_max, (list, tuple)) or f.u_max <= 0:
        raise ValueError(f"u_max must be a positive number (N m, the box |u| <= u_max), got {f.u_max!r}")
    steps = f.dt / 0.002
    if abs(steps - round(steps)) > 1e-9 * steps:
        raise ValueError(f"dt must be a multiple of the benchmark's 2 ms, got {f.dt!r}")
    if f.replan_every >= f.horizon:
        raise ValueError(f"replan_every must be below the horizon ({f.horizon} knots), got {f.replan_every!r}")
    if f.qd_max is not None and f.margin >= f.qd_max:
        raise ValueError(f"margin ({f.margin:g}) must be below qd_max ({f.qd_max:g})")
    if f.friction_model and f.periodic_cost:
        raise ValueError("friction_model and periodic_cost: there is no periodic friction variant (use the quadratic "
                         "cost with wrap_on_start / rewrap)")
    if f.friction_model and f.identify_params is not None:
        raise ValueError("friction_model and identify_params: the identification runs on the rigid models only")
    if f.identify_gate_restore and f.identify_gate == 0:
        raise ValueError("identify_gate_restore needs identify_gate > 0 (it acts when a gated stretch ends), "
                         "got identify_gate = 0")
    if f.identify_params is not None:
        names = f.identify_params
        if len(set(names)) != len(names):
            raise ValueError(f"identify_params must be a list of distinct parameter names, got {names!r}")
        bad = [n for n in names if n not in IDENTIFIABLE]
        if bad:
            raise ValueError(f"identify_params: unknown or fixed parameter {', '.join(map(repr, bad))}; "
                             f"identifiable: {', '.join(IDENTIFIABLE)}")


def check_library(f: DDPFactory) -> None:
    """plan_library.LibraryError (one line) unless f's plan library (if any) loads; one of another
    problem is refused when the controller is built."""
    if f.plan_library is not None:
        from ddp_runtime.plan_library import library_file
        library_file(library_path(f.plan_library))


class DDPController:
    """The entry as a thin adapter: the benchmark's ``control(t, x)`` -> the one
    ddp_runtime.controller.Controller's ``control(x, t)`` (clock "calls": the benchmark's float
    times), its control on the actuated joint of the benchmark's two torques. The problem, solver
    and MPC options and the estimators come from the factory's fields (its presets)."""

    def __init__(self, f: DDPFactory):
        validate_factory(f)
        from ddp_runtime.model import load_model
        from ddp_runtime.mpc import MPCOptions
        from ddp_runtime.problem import Problem
        from ddp_runtime.arm.params import X_HANGING
        from ddp_runtime.variants import variant
        from ddp_runtime.types import Backend, Bounds, CostWeights, InputMode, SolverOptions, StateBounds
        self.f = f
        run = _defaults()["run"]
        if f.friction_model:  # model 1.0's friction less the share fed forward (the plant as the plans see it)
            params = friction_params(f.robot, f.friction_model_slope, keep=1.0 - f.friction_ff)
        else:
            params = project_params(leaderboard_params(f.robot))

        def model_of(name):
            key = (name, f.dt, params)
            if key not in _CACHE:  # one loaded model per process, model, knot spacing and parameters
                _CACHE[key] = load_model(name, "rk4", params, f.dt)
            return _CACHE[key]

        if f.friction_model:
            name = variant(f.robot, friction="implicit")
        else:
            name = variant(f.robot, cost="periodic") if f.periodic_cost else f.robot
        model = model_of(name)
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
                               # the globalised start and the energy pump (docs/global_swingup.md) are off
                               # here: the entry's shipped scores stay as they were (its cold starts have
                               # their own seeds)
                               restart_seeds=0, energy_pump=False, ilqr_replans=f.ilqr_replans,
                               warm_start_choice=f.warm_start_choice,
                               restart_multistart=f.restart_multistart, restart_candidates=f.restart_candidates,
                               restart_candidates_beside=f.restart_candidates_beside,
                               ilqr_candidates=f.ilqr_candidates,
                               restart_candidate_rank=f.restart_candidate_rank,
                               plan_library=None if f.plan_library is None else str(library_path(f.plan_library)),
                               restart_P=None if f.restart_P is None else tuple(f.restart_P))
        self.j = 0 if f.robot == "pendubot" else 1
        # the estimators (Estimator protocol, fed every call: ddp_runtime/estimators.py), in the order
        # the measurement meets them: the delay predictor, then the observer or (without it) the filter
        from ddp_runtime.estimators import EstimatorChain, VelocityLowPass, VelocityObserver
        parts = []
        if self.paced:  # the estimators' own function buffers: the worker's solve uses the model's
            model = load_model(name, "rk4", params, f.dt)
        if f.delay_max_steps > 0:
            from ddp_runtime.delay import DelayEstimator
            parts.append(DelayEstimator(model, self.problem.params, CALL_DT, max_steps=f.delay_max_steps))
        if f.identify_params is not None:  # the EKF sees the delay-compensated measurement
            from ddp_runtime.model_estimation import ModelEstimationOptions, PeriodModelEstimator
            opts = ModelEstimationOptions(identify=tuple(f.identify_params), meas_std=f.identify_meas_std,
                                          process_std=f.identify_process_std, param_rel_std=f.identify_rel_std,
                                          param_abs_std=f.identify_abs_std, update_every=f.identify_update_every,
                                          min_knots=f.identify_min_calls, nonnegative=False)
            parts.append(PeriodModelEstimator(model, self.problem.params, CALL_DT, opts,
                                              state="ekf" if f.identify_filter else "pass", bound=f.identify_bound,
                                              gate=f.identify_gate, gate_window=f.identify_gate_window,
                                              restore=f.identify_gate_restore))
        ekf_state = f.identify_params is not None and f.identify_filter  # the EKF's estimate replaces these
        if f.observer_gain > 0.0 and not ekf_state:  # its estimate feeds the plans and the feedback
            parts.append(VelocityObserver(model, self.problem.params, f.observer_gain, f.observer_q_gain))
        elif f.vel_filter_tau > 0.0 and not ekf_state:  # (a filter beside the observer would be unused)
            parts.append(VelocityLowPass(f.vel_filter_tau, 2, filter_plan=f.filter_plan))
        self.estimator = EstimatorChain(*parts) if parts else None
        self.reset()

    def reset(self) -> None:
        """A new episode: a fresh controller (its receding-horizon controller built from ``sopt`` /
        ``mopt`` as they are now) and an empty timing record."""
        from ddp_runtime.controller import Controller
        from ddp_runtime.mpc import RecedingHorizonController
        f = self.f
        rhc = RecedingHorizonController(self.problem, self.sopt, self.mopt, estimator=self.estimator,
                                        seed_problem=self.seed_problem, goal_set=HeightRule(f.robot))
        self.controller = Controller(rhc, CALL_DT, f.replan_every, "linear", record=False, latency=f.latency,
                                     planner=f.planner,
                                     ff_interp=f.ff_interp, between=f.between, cold_gap=f.cold_gap,
                                     wrap_on_start=f.wrap_on_start,
                                     rewrap=f.rewrap if f.wrap_on_start else None, clock="calls")

    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        """The benchmark's call: the torques (2,) for the state x measured at t s, the controller's
        control on the actuated joint, zero on the other."""
        out = np.zeros(2)
        out[self.j] = self.controller.control(np.asarray(x, dtype=float), t)[0]
        if self.f.friction_ff > 0.0:  # model 1.0's friction at the estimated velocities, both joints
            est = self.estimator.last if self.estimator is not None and self.estimator.last is not None else x
            out += friction_torque(np.asarray(est, dtype=float)[2:4], self.f.friction_ff, self.f.friction_ff_slope)
        return out

    @property
    def paced(self) -> bool:
        """True with the thread planner: a simulation runs this controller in real time
        (simulate.run_episode), since its plans take effect when the worker has finished them."""
        from ddp_runtime.latency import Planner
        return Planner(self.f.planner) is Planner.THREAD

    def close(self) -> None:
        """Stop the thread planner's worker (a later call starts it again)."""
        self.controller.close()

    def timing(self) -> dict:
        """The episode's call times by kind (ddp_runtime.latency.CallTimes.report at 2 ms): first
        (the episode's first plan, t = 0: computed before the start, not a replan), cold (a cold
        start after a gap in the calls), replan, policy (the calls between replans); the latency
        charged, in calls (latency_periods), and the latency setting."""
        return self.controller.timing()

    # what the controller did, read from it (tests and reports)
    rhc = property(lambda self: self.controller.mpc, doc="the receding-horizon controller")
    plan = property(lambda self: self.controller.plan, doc="the plan in effect (None: none yet)")
    pending = property(lambda self: self.controller.pending,
                       doc="the plan waiting to take effect (plan, t of its measurement, its first control)")
    t_plan = property(lambda self: self.controller.t_plan, doc="the time of the plan in effect's measurement (s)")
    last_call = property(lambda self: self.controller.last_call,
                         doc="what the last call did: first, cold, replan or policy")
    offset = property(lambda self: self.controller.offset, doc="the whole turns taken off the angles (wrap_on_start)")
    replans = property(lambda self: self.controller.replans, doc="the solves of the episode")
    rewraps = property(lambda self: self.controller.rewraps, doc="the calls at which the turns were re-chosen")
