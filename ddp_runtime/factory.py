"""The controller factory (issue 20, item 1: one factory, in a module of its own).

``build_controller(config)`` makes the parts of a configuration's controller (model, problem,
solver and MPC options, estimator: ``ControllerParts``); ``make_controller(config)`` the rate
controller ddp_runtime.controller.Controller around them, as the swing-up, the robustness
campaign and the benchmark tools run it. ``config`` is a ddp_runtime.experiments.SwingupConfig
(read by attribute; this module does not import the experiments, which import it: the
dependencies go mpc -> controller -> factory -> experiments -> CLI; what a family of models
brings, its variant, rigid part, estimator, comes from its kit: factory -> kits -> arm).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kits import kit_for
from .model_estimation import ModelEstimator
from .constrained import ALOptions
from .controller import Controller
from .delay import DelayEstimator
from .estimators import EstimatorChain, VelocityLowPass, VelocityObserver
from .model import Model, load_model
from .mpc import MPCOptions, RecedingHorizonController
from .problem import Problem
from .types import Bounds, InputMode, SolverOptions

#: the old names of options (issue 20, item 1; declared in ddp_runtime.options_schema, the
#: ``old`` of each Option): old -> the one name, refused with ``renamed_error`` (re-exported here)
from .options_schema import RENAMED, renamed_error  # noqa: E402,F401


@dataclass(frozen=True)
class ControllerParts:
    """What build_controller makes: the receding-horizon controller with its model, problem and
    estimator (None without online estimation)."""

    mpc: RecedingHorizonController
    model: Model
    problem: Problem
    estimator: object | None


def build_controller(config: SwingupConfig, generated_dir=None) -> ControllerParts:
    """The whole controller of a configuration: model, problem, solver and MPC options, estimator."""
    kit = kit_for(config.model)  # the model's family (ddp_runtime.kits)
    name, params = kit.controller_model(config)  # the generated variant planned with, its parameters
    model = load_model(name, config.integrator, params, config.dt, generated_dir)
    # mode "none" ignores the limit entirely (the paper's unconstrained case): unbounded problem;
    # its summary still counts the steps beyond the robot's limit as bound_violations
    bounds = Bounds.unbounded(model.nu) if config.method is InputMode.NONE else config.bounds
    x0 = model.task.x0 if config.x0 is None else config.x0
    problem = Problem(model, x0, config.horizon, config.weights, bounds, state_bounds=config.planned_state_bounds(model.nx),
                      constraints_on=config.constraints_on)
    sopt = SolverOptions(input_mode=config.method, second_order=config.second_order, backend=config.backend,
                         time_budget_s=config.time_budget_s)
    rescue = None
    if config.warm_start_rescue > 0:
        rescue = rescue_gain(model, kit.rigid_params(params), problem, config.hold_P)
    mopt = MPCOptions(first_iterations=config.first_iterations, step_iterations=config.step_iterations,
                      terminal_slide=config.terminal_slide, hold_P=config.hold_P, hold_enter=config.hold_enter,
                      hold_exit=config.hold_exit, compensate_delay=config.compensate_delay,
                      replan_every=config.replan_every, rescue_ratio=config.warm_start_rescue,
                      rescue_gain=rescue, rescue_iterations=config.rescue_iterations,
                      rescue_scales=config.rescue_scales, cold_multistart=config.cold_multistart,
                      keep_failed_cold_plan=config.keep_failed_cold_plan,
                      constraints=ALOptions(tol=config.constraint_tol, unconstrained_start=config.unconstrained_start),
                      restart_seeds=config.restart_seeds, ilqr_replans=config.ilqr_replans,
                      warm_start_choice=config.warm_start_choice,
                      restart_multistart=config.restart_multistart)
    estimator = None
    if config.period_estimation:
        estimator = period_estimator(config, Model(model.library, model.integrator, model.params, model.dt), params)
    elif config.model_estimation is not None:  # any model's filter and identification, its own buffers
        own = Model(model.library, model.integrator, model.params, model.dt)
        estimator = ModelEstimator(own, model.params, config.dt, config.model_estimation)
    else:  # the family's own (the arm's online estimation), on its own Model
        estimator = kit.estimator(config, model, params)
    seed = None
    if config.seed_model is not None:  # the same dynamics with another cost (e.g. the quadratic one)
        seed_model = load_model(config.seed_model, config.integrator, params, config.dt, generated_dir)
        seed = Problem(seed_model, x0, config.horizon, config.weights, bounds)
    mpc = RecedingHorizonController(problem, sopt, mopt, estimator=estimator, generated_dir=generated_dir,
                                    seed_problem=seed)
    return ControllerParts(mpc, model, problem, estimator)


def rescue_gain(model: Model, params, problem: Problem, hold_P=None) -> np.ndarray:
    """(nu, nx) infinite-horizon discrete LQR gain (u = K (x - x*)) of ``model`` linearised at the
    target x* = problem.weights.x_ref with zero control and ``params`` (the model kit's rigid_params:
    for the arm its rigid-body part, a gain that does not lean on the steep friction law's damping
    near rest, docs/friction.md),
    state weight diag(hold_P) (default: the stage weight P) and the control weight R; scipy's DARE."""
    from scipy.linalg import solve_discrete_are
    w = problem.weights
    d = model.knot(w.x_ref, np.zeros(problem.nu), w, params, problem.dt)
    Q = np.diag(hold_P) if hold_P is not None else w.P
    S = solve_discrete_are(d.F_x, d.F_u, Q, w.R)
    return -np.linalg.solve(w.R + d.F_u.T @ S @ d.F_u, d.F_u.T @ S @ d.F_x)


def period_estimator(config, model: Model, params):
    """The estimators of ``config`` fed every control period (config.period s), in the order the
    measurement meets them: the delay estimate and its prediction (config.delay_max_steps), then
    the velocity observer (config.observer_gain, observer_q_gain) or the velocity filter
    (config.vel_filter_tau; config.filter_plan false: the plans start from its input, the
    measurement with the delay predicted away); one EstimatorChain. model: the estimators' own
    Model (own buffers)."""
    parts = []
    if config.delay_max_steps > 0:
        parts.append(DelayEstimator(model, params, config.period, max_steps=config.delay_max_steps))
    if config.observer_gain > 0:
        parts.append(VelocityObserver(model, params, config.observer_gain, config.observer_q_gain))
    elif config.vel_filter_tau > 0:
        parts.append(VelocityLowPass(config.vel_filter_tau, model.nx // 2, filter_plan=config.filter_plan))
    return EstimatorChain(*parts)


def rate_controller(config, parts: ControllerParts, record: bool = False) -> Controller:
    """The rate controller of ``config`` around already built ``parts`` (build_controller):
    control period config.control_dt (None: config.dt, s), config.replan_every (knots),
    config.plan_interpolation, config.latency, config.planner, config.ff_interp, config.between,
    config.cold_gap (s), config.wrap_on_start, config.rewrap (rad); record: keep the log of plans."""
    return Controller(parts.mpc, config.control_dt, config.replan_every, config.plan_interpolation, record=record,
                      latency=config.latency, planner=config.planner, ff_interp=config.ff_interp,
                      between=config.between, cold_gap=config.cold_gap, wrap_on_start=config.wrap_on_start,
                      rewrap=config.rewrap)


def make_controller(config, generated_dir=None, record: bool = False) -> Controller:
    """The rate controller of a SwingupConfig: build_controller(config) wrapped by rate_controller.
    record: keep the log of plans (the closed loop of run_swingup does)."""
    return rate_controller(config, build_controller(config, generated_dir), record)
