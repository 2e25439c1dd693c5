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
from .controller import Controller
from .delay import DelayEstimator
from .estimators import EstimatorChain, VelocityLowPass, VelocityObserver
from .model import Model, load_model
from .mpc import RecedingHorizonController
from .problem import Problem
from .types import Bounds, InputMode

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
    name, params = kit.controller_model(config, generated_dir)  # the generated variant planned with, its parameters
    model = load_model(name, config.integrator, params, config.dt, generated_dir)
    # mode "none" ignores the limit entirely (the paper's unconstrained case): unbounded problem;
    # its summary still counts the steps beyond the robot's limit as bound_violations
    bounds = Bounds.unbounded(model.nu) if config.method is InputMode.NONE else config.bounds
    x0 = model.task.x0 if config.x0 is None else config.x0
    problem = Problem(model, x0, config.horizon, config.weights, bounds,
                      state_bounds=config.constraints.planned_state_bounds(model.nx), constraints_on=config.constraints.model)
    sopt = config.solver.options(config.method)
    rescue = None
    if config.mpc.warm_start_rescue > 0:
        rescue = rescue_gain(model, kit.rigid_params(params), problem, config.mpc.hold_P)
    mopt = config.mpc.options(config.rate.replan_every, rescue, config.constraints.al_options())
    estimator = None
    if config.estimators.active:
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
    measurement meets them (config.estimators, run_options.EstimatorsGroup): the delay estimate and
    its prediction (delay_max_steps), then the velocity observer (observer_gain, observer_q_gain)
    or the velocity filter (vel_filter_tau; filter_plan false: the plans start from its input, the
    measurement with the delay predicted away); one EstimatorChain. model: the estimators' own
    Model (own buffers)."""
    e, parts = config.estimators, []
    if e.delay_max_steps > 0:
        parts.append(DelayEstimator(model, params, config.period, max_steps=e.delay_max_steps))
    if e.observer_gain > 0:
        parts.append(VelocityObserver(model, params, e.observer_gain, e.observer_q_gain))
    elif e.vel_filter_tau > 0:
        parts.append(VelocityLowPass(e.vel_filter_tau, model.nx // 2, filter_plan=e.filter_plan))
    return EstimatorChain(*parts)


def rate_controller(config, parts: ControllerParts, record: bool = False) -> Controller:
    """The rate controller of ``config`` around already built ``parts`` (build_controller), by its
    rate group (run_options.RateGroup: control period, replans, latency, planner, ...); record:
    keep the log of plans."""
    return Controller(parts.mpc, record=record, **config.rate.controller_kwargs())


def make_controller(config, generated_dir=None, record: bool = False) -> Controller:
    """The rate controller of a SwingupConfig: build_controller(config) wrapped by rate_controller.
    record: keep the log of plans (the closed loop of run_swingup does)."""
    return rate_controller(config, build_controller(config, generated_dir), record)
