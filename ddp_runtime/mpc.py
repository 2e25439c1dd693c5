"""Receding-horizon DDP (section 3.2, Algorithm 4) against a simulated plant.

Per control step s (period dt):
  1. measure the plant state x (plus optional measurement noise);
  2. warm start: shift the previous plan by one knot and append at the end a copy of its last
     control u*,N-1 with its feedback gain K_N-1 referenced to the predicted terminal state x*,N
     (Algorithm 4 appends "u*,N", which does not exist: indices end at N-1). The shifted
     controls are re-simulated from the measured x through the previous feedback gains,
     u = NC(u_shift + K_shift (x - x_shift)), so the warm start is dynamically consistent;
  3. run DDP with at most ``step_iterations`` iterations, carrying mu over from the last step;
  4. apply the first control of the plan (the controller's solve at s = 0 gets
     ``first_iterations`` from the initial guess, zeros by default).
Every step records state, applied control, iterations, cost, stop reason, mu and solve time.

Here a "control step" is a knot (period dt, the model's step). ddp_runtime.controller.Controller
runs this controller at its own, faster control rate (control_dt = dt / n): it calls ``control``
every ``MPCOptions.replan_every`` knots and follows the plan's local policy in between;
ddp_runtime.closed_loop.run_closed_loop steps the plant one control period at a time (see docs/control_rate.md for the
unit of every delay, window and period).
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import InitVar, dataclass, replace
from enum import Enum
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from .backward import BackwardFailure, Gains
from .boxqp import BoxQPError
from .constrained import ALOptions, solve_constrained
from .ddp import DDPSolver, NonFiniteRolloutError, SolveResult
from .functions import CallError
from .global_start import (StationaryRestart, as_decision, energy_goal, falls_short, in_goal_rows, pump_rollout,
                           named_seed, pump_suits, seed_controls, seed_names, stationary, u_fraction)
from .problem import Problem
from .options_schema import coerce, default, option, to_enum
from .plan_library import PlanLibrary, library_file, lookup_for
from .types import SolverOptions, StopReason, wrap_angles


@runtime_checkable
class Estimator(Protocol):
    """What the controller needs of a state / parameter estimator (the arm's is
    ddp_runtime.arm.estimation.OnlineEstimator):
      observe(x_meas (nx,)) -> x_est (nx,)   the state to plan from, given a measurement;
      applied(u (nu,))                        the control that reached the plant this period;
      params_update() -> params or None       new model parameters (the model's Params type), if any;
      reset() (optional)                      forget everything (RecedingHorizonController.reset).
    It is fed once per knot (dt), also when the control rate is faster (ddp_runtime.controller),
    unless its optional ``filters_every_period`` is true: then the rate controller also calls
    period_input(u, control_dt) after every control and observe_between(x_meas) -> x_est between knots.
    Its optional ``plan_state()`` -> x (nx,) or None, asked after an observe: the state the plan
    starts from when not the estimate (ddp_runtime.estimators.VelocityLowPass(filter_plan=False))."""

    def observe(self, x: np.ndarray) -> np.ndarray: ...

    def applied(self, u: np.ndarray) -> None: ...

    def params_update(self): ...


@dataclass(frozen=True)
class MPCOptions:
    first_iterations: int = default("first_iterations")
    step_iterations: int = default("step_iterations")
    carry_regularization: bool = True  # resetting mu every step made a C++ reference fail
    terminal_slide: bool = default("terminal_slide")  # time-varying stage weights (remark under 4.3.2), see below
    slide_weight: float = 1.0 / 30.0  # stage weight = slide_weight * P_N on knots past the task horizon
    warm_start_choice: bool = default("warm_start_choice")  # also try the open-loop shift, keep the cheaper warm start
    # hold mode (a terminal stabiliser): near the target the stage weight becomes diag(hold_P)
    hold_P: tuple | None = None  # diagonal (nx,) of the holding stage weight; None: no hold mode
    # (nx,) per-state tolerances, or two numbers (configuration, velocity) for a state [q, qd];
    # None: (0.2, 1.0) to enter and (0.4, 2.0) to leave
    hold_enter: tuple | None = None  # enter when every |x - x*| < hold_enter (in the states' units)
    hold_exit: tuple | None = None  # leave when some |x - x*| > hold_exit
    # the stage weight's diagonal (nx,) of the plans after restart() (a gap in the calls: another
    # controller had the robot) until the next reset() (a new run), in place of the problem's P (the
    # hold mode switches between hold_P and it); None: P. A large angle weight makes a recovery's
    # plans arrive early instead of at the horizon's end (the v3 resets)
    restart_P: tuple | None = None
    # actuation delay the controller knows of, in control periods: it plans from the state predicted
    # that many periods ahead under the controls already sent (and tells the estimator what was applied)
    compensate_delay: int = default("compensate_delay")
    # knots between solves (the warm start shifts the previous plan by that many knots); the rate
    # controller (ddp_runtime.controller) follows the plan's local policy in between
    replan_every: int = default("replan_every")
    # warm-start rescue (docs/friction.md): when the re-simulated warm start costs more than
    # rescue_ratio x the previous plan's cost + 1 (its closed loop diverged from the new state), also
    # re-simulate the shifted plan through the time-invariant gain rescue_gain (nu, nx) (u = u_k +
    # rescue_gain (x - x_k)) and through the plan's own gains scaled by each of rescue_scales
    # (u = u_k + s K_k (x - x_k)), keep the cheapest, and give that solve rescue_iterations
    # iterations if it is still above the limit. rescue_ratio 0: off.
    rescue_ratio: float = default("warm_start_rescue")
    rescue_gain: tuple | None = None
    rescue_iterations: int = default("rescue_iterations")
    rescue_scales: tuple = default("rescue_scales")
    # the cold solve (the first plan, and every solve while no plan exists; issue 20, item 1). DDP
    # from zero controls; with cold_multistart also iLQR (Gauss-Newton, convex) from zeros followed
    # by DDP from its plan, and with a seed problem (RecedingHorizonController's seed_problem: the
    # same model with another cost, e.g. the quadratic one for a periodic cost) DDP from the seed
    # problem's plan; the cheapest finite plan is kept and the warm-started solves after it start
    # from fresh regularization (mu_init). keep_failed_cold_plan: a cold plan whose solve stopped at
    # mu_max is kept, with its true stop reason (max_regularization), instead of being discarded (then
    # the neutral control is applied and the next replan solves cold again). Off: as before.
    cold_multistart: bool = default("cold_multistart")
    keep_failed_cold_plan: bool = default("keep_failed_cold_plan")
    # the problem's state bounds (Problem.state_bounds), held by the augmented-Lagrangian loop of
    # constrained.py at every solve (its multipliers warm-started by the plan's shift); no effect
    # without finite bounds. Its inner solves get the iteration caps above.
    constraints: ALOptions = ALOptions()
    # the globalised start (issue 22, item 1; global_start.py, docs/global_swingup.md): a plan whose
    # controls all stay within still_fraction of the box's half-width while it ends outside the goal
    # set stopped at a stationary point of the cost: it is recorded (stationary_log) and DDP restarts
    # from restart_seeds seeded control sequences (energy pumping, bang-bang, random), each with
    # first_iterations; the cheapest finite plan that is not stationary is kept (else the cheapest).
    # A warm-started plan is checked too, restarted at most once per quarter horizon. 0: off.
    restart_seeds: int = default("restart_seeds")
    still_fraction: float = 0.05
    # a swing-up longer than the horizon (global_start.falls_short): once the plans have ended outside
    # the goal set with less mechanical energy than the goal's for a whole horizon (N knots) without a
    # break and the robot's energy did not grow meanwhile, each plan that does is replaced by the
    # model's energy-pumping rollout (global_start.pump_rollout: the box's side along the actuated
    # joints' velocities, then coasting at the goal's energy), applied without feedback; the next
    # replan warm-starts DDP from it and keeps its plan once that plan no longer falls short. Counted
    # in pumped_replans. Needs a finite box, no state bounds and a model the pump suits
    # (global_start.pump_suits: an energy function, its configuration all joint angles); else off.
    energy_pump: bool = default("energy_pump")
    # the warm-started replans by iLQR (no knot_hess: about half a full-DDP iteration), the cold
    # plans by the solver options' method (full DDP by default): a cold plan needs the full model
    # (the benchmark's acrobot scores 0.587 with iLQR cold plans, 0.695 with full-DDP ones), a
    # warm start near the previous optimum converges by either. False: every solve as the options say.
    ilqr_replans: bool = default("ilqr_replans")
    # a cold solve after restart() (a gap in a controller's calls: the benchmark's v3 resets) also
    # runs the multistart's other starts; false: DDP from zero controls only (a tenth of the time:
    # the acrobot's v3 restarts 18-33 ms against 90-370 ms, which a latency charges to the robot)
    restart_multistart: bool = default("restart_multistart")
    # the restart's other starts deferred (issue 20: a latency charges the robot the whole cold solve):
    # after restart() the cold solve is DDP from zero controls alone, and each of the next
    # restart_candidates replans also solves DDP (first_iterations, no budget) from one more start
    # from the state it started from (solve_candidate): the multistart's other starts (with
    # restart_multistart: iLQR then DDP, the seeded start), then global_start.seed_controls (energy
    # pumping, bang-bang, random). The candidate's plan is a second warm start of the next replan,
    # which keeps the cheaper of the two rollouts from its own state (restart_candidate_wins). A
    # latency charges each replan its own solve only; the candidate keeps the planner busy (the plan
    # in effect flies meanwhile). 0: off
    restart_candidates: int = default("restart_candidates")
    # with a charged planner (ddp_runtime.controller.Controller with a latency or the thread planner):
    # the candidates beside the replans, on a second worker thread (thread planner) or charged as if
    # there (sync planner: the candidate's plan offered to the first replan at or after the replan's and
    # its own wall times, rounded up to control periods); no replan waits for one. The MPC itself
    # (control) solves each at once either way
    restart_candidates_beside: bool = default("restart_candidates_beside")
    # the restart candidates' solves by iLQR (no knot_hess): fewer failed backward sweeps, 0.3-0.45 of
    # a full-DDP candidate's time, so a charged candidate arrives sooner (docs/realaigym.md); the cold
    # plans, the multistart and best_start (a plan library's entries) stay the solver options' method
    ilqr_candidates: bool = default("ilqr_candidates")
    # how the next replan weighs a restart candidate's rollout against the shifted plan's (both from
    # its own state): COST the cheaper; GOAL_TIME the one with more knots in the goal set
    # (RecedingHorizonController.goal_set: the task's success tolerances, or a rule of the caller's,
    # e.g. the benchmark entry's height rule), ties by cost. The cost does not rank arrivals (docs/
    # realaigym.md): a plan that gets there sooner may cost more
    restart_candidate_rank: "CandidateRank" = default("restart_candidate_rank")
    # a plan library file (plan_library.py, built for the problem after restart()): the cold solve after
    # a restart takes the best of its nearest entries' plans rolled out from the state, and the
    # restart's first candidates are DDP from each of those rollouts, then from zeros; None: off
    plan_library: str | None = default("plan_library")
    # the old name of compensate_delay (issue 20: one name per knob), refused with the new one
    delay_steps: InitVar[object] = None

    def __post_init__(self, delay_steps=None):
        if delay_steps is not None:
            raise ValueError("delay_steps is the old name of compensate_delay: write compensate_delay instead")
        if not isinstance(self.constraints, ALOptions):
            raise ValueError(f"constraints must be an ALOptions, got {type(self.constraints).__name__}")
        # each field that is an option of the schema: its type and range (options_schema.coerce, the
        # one validator; the message names the field)
        for name, key in _SCHEMA_FIELDS.items():
            object.__setattr__(self, name, coerce(option(key), getattr(self, name), name=name))
        object.__setattr__(self, "restart_candidate_rank",
                           to_enum(option("restart_candidate_rank"), self.restart_candidate_rank,
                                   name="restart_candidate_rank"))
        if isinstance(self.still_fraction, bool) or not isinstance(self.still_fraction, (int, float)) \
                or not 0 < self.still_fraction < 1:
            raise ValueError(f"still_fraction must be a number in (0, 1) (of the box's half-width), "
                             f"got {self.still_fraction!r}")
        if self.hold_P is not None and self.terminal_slide:
            raise ValueError("hold mode and terminal_slide both set the stage weights; choose one")
        if self.hold_P is not None:
            hp = np.asarray(self.hold_P, dtype=float)
            if hp.ndim != 1 or not np.isfinite(hp).all() or (hp < 0).any():
                raise ValueError(f"hold_P must be finite numbers >= 0 (a diagonal, one per state), got {self.hold_P!r}")
            object.__setattr__(self, "hold_P", tuple(float(v) for v in hp))
            for name, fallback in (("hold_enter", (0.2, 1.0)), ("hold_exit", (0.4, 2.0))):
                raw = getattr(self, name)
                raw = fallback if raw is None else raw
                v = np.asarray(raw, dtype=float)
                if v.shape == (2,) and hp.size % 2 == 0 and hp.size != 2:
                    # (configuration, velocity) tolerances of a mechanical state [q, qd]
                    v = np.repeat(v, hp.size // 2)
                if v.shape != hp.shape or np.isnan(v).any() or (v <= 0).any():
                    raise ValueError(f"{name} must be {hp.size} positive numbers (one per state, in its unit), "
                                     f"got {raw!r}")
                object.__setattr__(self, name, tuple(float(a) for a in v))
            if any(x < e for x, e in zip(self.hold_exit, self.hold_enter)):
                raise ValueError(f"hold_exit {self.hold_exit} must not be tighter than hold_enter {self.hold_enter}")
        if self.restart_P is not None:
            rp = np.asarray(self.restart_P, dtype=float)
            if rp.ndim != 1 or not np.isfinite(rp).all() or (rp < 0).any():
                raise ValueError(f"restart_P must be finite numbers >= 0 (a diagonal, one per state), got "
                                 f"{self.restart_P!r}")
            if self.terminal_slide:
                raise ValueError("restart_P and terminal_slide both set the stage weights; choose one")
            object.__setattr__(self, "restart_P", tuple(float(v) for v in rp))
        if not (self.slide_weight >= 0 and np.isfinite(self.slide_weight)):
            raise ValueError("slide_weight must be finite and >= 0")
        if self.rescue_ratio > 0:
            if self.rescue_gain is None:
                raise ValueError("rescue_ratio > 0 needs a rescue_gain (nu, nx)")
            K = np.asarray(self.rescue_gain, dtype=float)
            if K.ndim != 2 or not np.isfinite(K).all():
                raise ValueError(f"rescue_gain must be a finite (nu, nx) matrix, got shape {K.shape}")
            object.__setattr__(self, "rescue_gain", tuple(tuple(float(v) for v in row) for row in K))
        scales = self.rescue_scales
        if not isinstance(scales, (list, tuple, np.ndarray)) or np.ndim(scales) != 1 or not all(
                isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
                for v in scales):
            raise ValueError(f"rescue_scales must be a list of finite numbers >= 0 (gain factors), got {scales!r}")
        object.__setattr__(self, "rescue_scales", tuple(float(v) for v in scales))


#: MPCOptions' fields that are options of the schema -> the option (its key, or table.key)
_SCHEMA_FIELDS = {"first_iterations": "first_iterations", "step_iterations": "step_iterations",
                  "terminal_slide": "terminal_slide", "warm_start_choice": "warm_start_choice",
                  "compensate_delay": "compensate_delay", "replan_every": "replan_every",
                  "rescue_ratio": "warm_start_rescue", "rescue_iterations": "rescue_iterations",
                  "cold_multistart": "cold_multistart", "keep_failed_cold_plan": "keep_failed_cold_plan",
                  "restart_seeds": "restart_seeds", "ilqr_replans": "ilqr_replans",
                  "restart_multistart": "restart_multistart", "energy_pump": "energy_pump",
                  "restart_candidates": "restart_candidates",
                  "restart_candidates_beside": "restart_candidates_beside",
                  "ilqr_candidates": "ilqr_candidates"}


#: Solver failures after which a step falls back to the shifted previous plan.
SOLVE_FAILURES = (BackwardFailure, BoxQPError, CallError, FloatingPointError, np.linalg.LinAlgError,
                  NonFiniteRolloutError)
FAILED_STOPS = (StopReason.MAX_REGULARIZATION,)


def safe_control(u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """What may reach the plant for the controller's u: u clipped to the bounds; if u is not finite,
    the point of the box nearest zero (zero for a box that contains it; Bounds.neutral) (the last
    line of defence; a no-op for every mode's own output)."""
    return np.clip(u, u_min, u_max) if np.isfinite(u).all() else np.clip(np.zeros_like(u), u_min, u_max)


def shift_plan(plan: SolveResult, knots: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shift X, controls and K of ``plan`` by ``knots`` knots; append that many copies of x*,N,
    u*,N-1 and K_N-1."""
    r = knots
    X = np.vstack([plan.X[r:]] + [plan.X[-1:]] * r)
    C = np.vstack([plan.controls[r:]] + [plan.controls[-1:]] * r)
    K = np.concatenate([plan.gains.K[r:]] + [plan.gains.K[-1:]] * r)
    return X, C, K


class CandidateRank(str, Enum):
    """MPCOptions.restart_candidate_rank: how a restart candidate is weighed against the shifted plan."""

    COST = "cost"
    GOAL_TIME = "goal_time"


#: RecedingHorizonController.goal_set: states X (n, nx) -> (n,) booleans, those in the goal set
GoalSet = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class RestartCandidate:
    """A restart's deferred start solved (RecedingHorizonController.compute_candidate): its plan, the
    plan's multipliers and penalty (state bounds; else None) and violation, and ``origin``, the MPC's
    knot counter (step_index) of the state it was solved from."""

    plan: SolveResult
    multipliers: tuple | None
    violation: float
    origin: int


class RecedingHorizonController:
    """Algorithm 4 around one DDPSolver. ``control(x)`` returns the control (nu,) to apply.

    seed_problem: a Problem of the same model, horizon and knot spacing with another cost, whose
    DDP plan from zero controls also starts a cold solve (MPCOptions, "the cold solve"); None: none.
    goal_set: states X (n, nx) -> (n,) booleans, those in the task's goal set (MPCOptions.
    restart_candidate_rank = GOAL_TIME counts them along the rollouts); None: the problem's success
    tolerances about its target (global_start.in_goal_rows).
    library: a plan library (plan_library.PlanLibrary; or a file: MPCOptions.plan_library) built for
    this problem after ``restart()`` (its stage weights restart_P): the cold solve after a restart
    takes the best of its nearest entries' plans rolled out from the state (``library_plans``
    counts them) instead of DDP from zeros, and the restart's first candidates are DDP from each
    of those rollouts ("library j"), then from zeros; made ready here (one backward sweep per
    entry, once per process); plan_library.LibraryError if it was built for another problem."""

    def __init__(self, problem: Problem, solver_options: SolverOptions, options: MPCOptions = MPCOptions(),
                 estimator: Estimator | None = None, generated_dir=None, seed_problem: Problem | None = None,
                 goal_set: GoalSet | None = None, library: PlanLibrary | None = None):
        if goal_set is not None and not callable(goal_set):
            raise TypeError(f"goal_set must be a callable X (n, nx) -> (n,) booleans, got {type(goal_set).__name__}")
        self.goal_set: GoalSet = goal_set if goal_set is not None else (lambda X: in_goal_rows(X, self.problem))
        if estimator is not None and not isinstance(estimator, Estimator):
            raise TypeError(f"estimator must implement observe / applied / params_update, got {type(estimator).__name__}")
        for name in ("hold_P", "restart_P"):
            w = getattr(options, name)
            if w is not None and len(w) != problem.nx:
                raise ValueError(f"{name} has {len(w)} entries but the model has nx = {problem.nx}")
        if options.rescue_ratio > 0 and np.shape(options.rescue_gain) != (problem.nu, problem.nx):
            raise ValueError(f"rescue_gain has shape {np.shape(options.rescue_gain)}, the model needs "
                             f"(nu, nx) = ({problem.nu}, {problem.nx})")
        self.estimator = estimator
        self.problem = problem
        self.options = options
        self.solver_options = solver_options
        self._base_P = problem.stage_weights().copy()
        self._initial_params = problem.params
        self._initial_P_seq = problem.P_seq
        if seed_problem is not None:
            if not isinstance(seed_problem, Problem):
                raise TypeError(f"seed_problem must be a Problem, got {type(seed_problem).__name__}")
            if (seed_problem.nx, seed_problem.nu, seed_problem.N) != (problem.nx, problem.nu, problem.N) \
                    or seed_problem.dt != problem.dt:
                raise ValueError(f"seed_problem must have the problem's nx, nu, N and dt ({problem.nx}, {problem.nu}, "
                                 f"{problem.N}, {problem.dt:g} s), got ({seed_problem.nx}, {seed_problem.nu}, "
                                 f"{seed_problem.N}, {seed_problem.dt:g} s)")
        self._generated_dir = generated_dir
        self.solver = DDPSolver(problem, solver_options, generated_dir)
        self.seed_solver = DDPSolver(seed_problem, solver_options, generated_dir) if seed_problem is not None else None
        self._cand_solver: DDPSolver | None = None  # the restart candidates' own (compute_candidate), made at the first
        self._library = None
        if library is not None:
            if not isinstance(library, PlanLibrary):
                raise TypeError(f"library must be a PlanLibrary, got {type(library).__name__}")
            if options.plan_library is not None:
                raise ValueError("give a plan library either as library= or as MPCOptions.plan_library, not both")
        elif options.plan_library is not None:
            library = library_file(options.plan_library)
        if library is not None:
            self._library = lookup_for(library, self._restart_problem(), self._library_solver)
        self.reset()

    @property
    def multistart(self) -> bool:
        """A cold solve tries more than DDP from zeros (cold_multistart, or a seed problem)."""
        return self.options.cold_multistart or self.seed_solver is not None

    def reset(self) -> None:
        """Start a new run: no plan, knot counter 0, fresh regularization, no hold mode, the
        initial model parameters and stage weights, an empty delay line; the estimator is reset
        too (its ``reset()``)."""
        if self.solver.problem.P_seq is not self._initial_P_seq:
            self.solver.set_stage_weights(self._initial_P_seq)
        if self.problem.params is not self._initial_params:
            self.set_params(self._initial_params)
        self.problem = self.solver.problem
        if self.estimator is not None and hasattr(self.estimator, "reset"):
            self.estimator.reset()
        self.plan: SolveResult | None = None
        self._restarting = False  # the next cold solve follows restart() (MPCOptions.restart_multistart)
        self._seed_names = seed_names()
        self._candidates: list = []  # the restart's deferred starts still to try (MPCOptions.restart_candidates)
        self._candidate_win = False  # the last solve started from a deferred start's plan
        self._candidate_plan: RestartCandidate | None = None  # the candidate offered to the next solve
        self.restart_candidate_wins = 0  # replans that kept a deferred start's plan (this run)
        self.restart_candidates_tried = 0
        self.library_plans = 0  # restarts whose first plan came from the plan library (this run)
        self.estimate: np.ndarray | None = None  # the estimator's estimate at the last prepare
        self.step_index = 0
        self._mu = self.solver_options.mu_init
        self._dmu = 1.0
        self.holding = False
        self._P_seq_out = None  # the stage weights outside the hold mode (None: the problem's P; restart_P)
        self._restart_count = 0  # restart() calls since reset() (seeds the deferred random starts)
        self.rescues = 0  # warm starts above the rescue limit (MPCOptions.rescue_ratio)
        self._rescue = False  # the current solve starts from a rescued warm start
        self._shift = None  # knots since the previous solve when not replan_every (solve_from)
        # state bounds (constrained.py): the last solve's multipliers (N+1, nx) and penalty, its largest
        # violation of the bounds over the plan (states' units), and the solves that ended above tol
        self._Y: tuple | None = None
        self.plan_violation = 0.0
        self.max_plan_violation = 0.0
        self.infeasible_solves = 0
        # stationary plans restarted from seeds (MPCOptions.restart_seeds): one StationaryRestart each
        self.stationary_log: list[StationaryRestart] = []
        self._last_restart = None  # step_index of the last restart
        self.pumped_replans = 0  # plans replaced by the energy pump (MPCOptions.energy_pump)
        self._short = None  # (step_index, the state's energy) at the first of the unbroken plans that fell short
        self._pumping = False  # the pump is on (until a plan does not fall short)
        self._goal = None  # (the problem, its global_start.EnergyGoal), computed once per problem
        # controls sent but not yet applied (a known actuation delay), oldest first
        self._pending = [np.zeros(self.problem.nu) for _ in range(self.options.compensate_delay)]

    def _slide_weights(self, s: int):
        """Remark under 4.3.2 (our reading): knots whose absolute time s + i lies at or past the
        end of the first horizon (N knots after the start) weigh the state with slide_weight * P_N,
        so the plan keeps holding the target once the original terminal time has passed."""
        N = self.problem.N
        Ps = self._base_P.copy()
        past = np.arange(N) + s >= N
        Ps[past] = self.options.slide_weight * self.problem.weights.P_N
        return Ps

    def set_params(self, params) -> None:
        """Plan with the physical parameters ``params`` (the model's parameter type) from the next solve on."""
        self.solver.set_params(params)
        self.problem = self.solver.problem

    def _update_hold(self, x: np.ndarray) -> None:
        """Enter or leave hold mode from the state x the plan starts from (errors as the cost sees
        them: unwrapped, except the angles of a model whose cost is periodic, wrapped into [-pi, pi))."""
        o = self.options
        if o.hold_P is None:
            return
        e = np.abs(wrap_angles(x - self.problem.weights.x_ref, self.problem.model.periodic))
        if not self.holding:
            change = bool((e < np.asarray(o.hold_enter)).all())
        else:
            change = bool((e > np.asarray(o.hold_exit)).any())
        if change:
            self.holding = not self.holding
            nx = self.problem.nx
            P_seq = np.broadcast_to(np.diag(o.hold_P), (self.problem.N, nx, nx)).copy() if self.holding \
                else self._P_seq_out
            self.solver.set_stage_weights(P_seq)
            self.problem = self.solver.problem

    def observe(self, x: np.ndarray) -> np.ndarray:
        """Feed the estimator (if any) the measurement x at a knot without solving (the rate
        controller between replans) and adopt its newest parameters; returns the estimate."""
        est = self.estimator
        if est is None:
            return np.asarray(x, dtype=float)
        x = est.observe(x)
        params = est.params_update()
        if params is not None:
            self.set_params(params)
        return x

    def prepare(self, x: np.ndarray) -> np.ndarray:
        """The state the next solve starts from, for the measured x (nx,): the estimator's
        estimate (and its newest parameters adopted; or, if the estimator has a ``plan_state()``
        that is not None, that state: e.g. estimators.VelocityLowPass(filter_plan=False), the
        measurement), predicted over a known actuation delay, with the hold mode entered or left
        from it. ``estimate`` keeps the estimate (x itself without an estimator). The first part
        of ``control``; the rate controller's thread planner calls it on the control thread, while
        the solver is idle."""
        est = self.estimator
        if est is not None:
            x = est.observe(x)
            params = est.params_update()
            if params is not None:
                self.set_params(params)
            self.estimate = x
            plan_x = est.plan_state() if hasattr(est, "plan_state") else None
            if plan_x is not None:
                x = plan_x
        else:
            self.estimate = np.asarray(x, dtype=float)
        p = self.problem
        for u_sent in self._pending:
            x = p.model.step(x, u_sent, p.params, p.dt)
        self._update_hold(x)
        return x

    def solve_from(self, x: np.ndarray, knots: int | None = None) -> tuple[np.ndarray, SolveResult | None, bool]:
        """The solve of ``control`` from a prepared state x (``prepare``): (u, plan, fallback),
        with the same fallbacks; nothing of the estimator is touched (a worker thread may run it).
        knots: the knots since the previous solve's state (its plan is shifted by as many for the
        warm start; default ``options.replan_every``, more when a latency made replans skip a slot;
        at most the horizon)."""
        if knots is not None:
            if isinstance(knots, bool) or not isinstance(knots, (int, np.integer)) or knots < 1:
                raise ValueError(f"knots must be an integer >= 1, got {knots!r}")
            self._shift = min(int(knots), self.problem.N)
        try:
            return self._control(x)
        finally:
            self._shift = None

    def _knots(self) -> int:
        """Knots between the previous solve and this one (the warm start's shift)."""
        return self.options.replan_every if self._shift is None else self._shift

    def control(self, x: np.ndarray) -> tuple[np.ndarray, SolveResult | None, float, bool]:
        """One step of Algorithm 4 from the measured state x (nx,).

        Returns (u, plan, solve_s, fallback). Safe under failure: if the solve raises one of
        SOLVE_FAILURES, ends at mu_max, or returns a non-finite plan, the shifted previous plan
        (re-simulated from x through its feedback gains) is applied instead and ``fallback`` is
        True; ``plan`` is then that shifted plan's rollout (None before any plan exists).
        With an estimator, x is first filtered (the plan starts from the estimate) and the model
        takes the newest identified parameters. With a known actuation delay of d periods the plan
        starts from the state the model predicts d periods ahead under the d controls already sent
        (its first control is the one the plant will get then). solve_s includes all of this.
        """
        t0 = time.perf_counter()
        est = self.estimator
        x = self.prepare(x)
        p = self.problem
        u, plan, fallback = self._control(x)
        self.solve_candidate(x)
        if self.holding and est is not None and hasattr(est, "input_offset"):
            # a torque bias the estimator knows of, cancelled at the input near the target only
            # (docs/friction.md; the previous attempt measured cancelling it throughout: the swing-ups failed)
            u = u - est.input_offset()
        u_sent = safe_control(u, p.bounds.u_min, p.bounds.u_max)  # what run_closed_loop sends for u
        if self._pending:
            self._pending.append(u_sent)
            u_applied = self._pending.pop(0)
        else:
            u_applied = u_sent
        if est is not None:
            est.applied(u_applied)
        return u, plan, time.perf_counter() - t0, fallback

    def _control(self, x: np.ndarray) -> tuple[np.ndarray, SolveResult | None, bool]:
        cold = self.plan is None
        self._candidate_win = False
        try:
            u, plan = self._solve(x)
            stopped = plan.stop_reason in FAILED_STOPS
            failed = (stopped and not (cold and self.options.keep_failed_cold_plan)) \
                or not (np.isfinite(plan.U).all() and np.isfinite(plan.cost))
        except SOLVE_FAILURES:
            failed = True
        restarted = False
        if not failed and self._restart_due(plan, cold):
            plan = self._restart_stationary(x, plan, cold)
            u, stopped, restarted = plan.U[0].copy(), plan.stop_reason in FAILED_STOPS, True
        if not failed and self._pump_due(x, plan):
            plan = self._pump_plan(x, plan)
            u = plan.U[0].copy()
        if not failed:
            self.plan = plan
            if restarted or self._candidate_win or (cold and (stopped or self.multistart)):
                # a kept plan that stopped at mu_max, or the winner of several starts: the warm-started
                # solves start from fresh regularization (the plan keeps its own mu and stop reason)
                self._mu, self._dmu = self.solver_options.mu_init, 1.0
            else:
                self._mu, self._dmu = plan.mu, plan.mu_factor
            self.step_index += self._knots()
            return u, plan, False
        self.step_index += self._knots()
        # the next step starts from fresh regularization: carrying a mu that ran away (or raising
        # it further) made every later solve stop at mu_max at once, a cascade of fallbacks
        self._mu, self._dmu = self.solver_options.mu_init, 1.0
        if self.plan is None:
            return self.problem.bounds.neutral(), None, True
        Xs, Cs, Ks = shift_plan(self.plan, self._knots())
        warm = self.solver.rollout(x, Xs, Cs, np.zeros_like(Cs), Ks, 0.0)
        if warm.finite:
            self.plan = _as_plan(self.plan, warm, Ks)
            return warm.U[0].copy(), self.plan, True
        return self.problem.bounds.neutral(), self.plan, True

    @property
    def stationary_restarts(self) -> int:
        """Stationary plans restarted from seeds in this run (MPCOptions.restart_seeds)."""
        return len(self.stationary_log)

    def _restart_due(self, plan: SolveResult, cold: bool) -> bool:
        """The plan is stationary (global_start.stationary) and a restart is allowed: always after a
        cold solve, after a warm one once a quarter horizon has passed since the last restart."""
        o = self.options
        if not o.restart_seeds or not self.problem.bounds.finite:
            return False
        if not cold and self._last_restart is not None and \
                self.step_index - self._last_restart < max(self.problem.N // 4, 1):
            return False
        return stationary(plan.U, plan.X, self.problem, o.still_fraction)

    def _pump_due(self, x: np.ndarray, plan: SolveResult) -> bool:
        """The energy pump applies (MPCOptions.energy_pump, a finite box, no state bounds) and the
        robot is stuck below the goal's energy: the plans have fallen short of it (global_start.
        falls_short) for a whole horizon (N knots) without a break while the energy of the state x
        they start from did not grow by more than the goal set's margin. Then every plan that falls
        short is pumped until one does not (a swing-up the plans find, or bring energy into, within
        their horizon, as the paper's, never pumps)."""
        p = self.problem
        if not (self.options.energy_pump and p.bounds.finite and pump_suits(p.model)) or p.state_bounds.active:
            return False
        if self._goal is None or self._goal[0] is not p:  # (a new problem: new parameters or weights)
            self._goal = (p, energy_goal(p))
        goal = self._goal[1]
        if not falls_short(plan.X, p, goal):
            self._short, self._pumping = None, False
            return False
        if self._pumping:
            return True
        E = goal.meter(np.asarray(x, dtype=float))
        if self._short is None:
            self._short = (self.step_index, E)
        since, E0 = self._short
        self._pumping = self.step_index - since >= p.N and E <= E0 + goal.margin
        if self.step_index - since >= p.N and not self._pumping:
            self._short = (self.step_index, E)  # the energy grew: a new horizon from here
        return self._pumping

    def _pump_plan(self, x: np.ndarray, plan: SolveResult) -> SolveResult:
        """The energy-pumping rollout from x (global_start.pump_rollout, pump+) as the plan, without
        feedback (K = 0), the solve's mu and stop reason kept; ``plan`` itself if the model has none."""
        p = self.problem
        U = pump_rollout(p, x, 1.0)
        if U is None:
            return plan
        N, nu, nx = p.N, p.nu, p.nx
        zeros_k, zeros_K = np.zeros((N, nu)), np.zeros((N, nu, nx))
        roll = self.solver.rollout(x, np.zeros((N + 1, nx)), as_decision(U, p, self.solver.squash), zeros_k,
                                   zeros_K, 1.0)
        if not (np.isfinite(roll.X).all() and np.isfinite(roll.J)):
            return plan
        self.pumped_replans += 1
        return replace(plan, X=roll.X, U=roll.U, V=roll.V, cost=roll.J, gains=Gains(zeros_k, zeros_K),
                       iterations=0, history=())

    def _restart_stationary(self, x: np.ndarray, plan: SolveResult, cold: bool) -> SolveResult:
        """DDP from each seed (global_start.seed_controls) from x, with first_iterations and no time
        budget; the cheapest finite plan that is not stationary, else the cheapest (``plan``, the
        stationary one, included); recorded in stationary_log."""
        o, p = self.options, self.problem
        seeds = seed_controls(p, x, len(self.stationary_log), o.restart_seeds)
        cands = [("solve", plan, self._Y)]
        for seed in seeds:
            try:
                r = self._plan(self.solver, as_decision(seed.U, p, self.solver.squash), x, None, 1.0,
                               o.first_iterations, False, warm=False)
            except SOLVE_FAILURES:
                continue
            if np.isfinite(r.U).all() and np.isfinite(r.cost):
                cands.append((seed.name, r, self._Y))
        moving = [c for c in cands if not stationary(c[1].U, c[1].X, p, o.still_fraction)]
        name, best, Y = min(moving or cands, key=lambda c: c[1].cost)
        if p.state_bounds.active:
            self._Y = Y
        self.stationary_log.append(StationaryRestart(
            int(self.step_index), bool(cold), float(plan.cost), u_fraction(plan.U, p), tuple(s.name for s in seeds),
            name, float(best.cost), not moving))
        self._last_restart = self.step_index
        return best

    def warm_start(self, x: np.ndarray):
        """The shifted previous plan re-simulated from x (RolloutResult). With
        ``warm_start_choice`` the open-loop shift (no feedback) is also rolled out and the cheaper
        of the two is kept: far from the plan (model mismatch, disturbances) saturated feedback
        can make the closed-loop re-simulation diverge. With ``rescue_ratio`` a warm start that
        costs more than rescue_ratio x the previous plan's cost + 1 is also re-simulated through
        ``rescue_gain`` and through the plan's gains times each of ``rescue_scales``; the cheapest
        is kept, and if it is still above that limit, the solve gets rescue_iterations."""
        Xs, Cs, Ks = shift_plan(self.plan, self._knots())
        zeros = np.zeros_like(Cs)
        warm = self.solver.rollout(x, Xs, Cs, zeros, Ks, 0.0)
        if self.options.warm_start_choice or not warm.finite:
            plain = self.solver.rollout(x, Xs, Cs, zeros, np.zeros_like(Ks), 0.0)
            if plain.finite and (not warm.finite or plain.J < warm.J):
                warm = plain
        self._rescue = False
        o = self.options
        limit = o.rescue_ratio * self.plan.cost + 1.0
        if o.rescue_ratio > 0 and (not warm.finite or warm.J > limit):
            self.rescues += 1
            gains = [np.broadcast_to(np.asarray(o.rescue_gain), Ks.shape)] + [s * Ks for s in o.rescue_scales]
            for K in gains:
                rescued = self.solver.rollout(x, Xs, Cs, zeros, K, 0.0)
                if rescued.finite and (not warm.finite or rescued.J < warm.J):
                    warm = rescued
            self._rescue = not warm.finite or warm.J > limit  # still far: the solve gets more iterations
        if not warm.finite:
            raise NonFiniteRolloutError(f"the shifted plan is not finite from x = {x}")
        return warm

    def _solve(self, x: np.ndarray) -> tuple[np.ndarray, SolveResult]:
        o = self.options
        if o.terminal_slide and self.step_index > 0:
            self.solver.set_stage_weights(self._slide_weights(self.step_index))
            self.problem = self.solver.problem
        if self.plan is None:
            plan = self._cold_solve(x)
        else:
            warm = self._candidate_warm_start(x, self.warm_start(x))
            mu = self._mu if o.carry_regularization else None
            dmu = self._dmu if o.carry_regularization else 1.0
            iterations = o.rescue_iterations if self._rescue else o.step_iterations
            plan = self._plan(self.solver, warm.controls, x, mu, dmu, iterations, True,
                              second_order=False if o.ilqr_replans else None, initial=warm)
        return plan.U[0].copy(), plan

    def _plan(self, solver: DDPSolver, U, x, mu, mu_factor, max_iterations, budget, warm: bool = True,
              second_order: bool | None = None, initial=None) -> SolveResult:
        """One solve of ``solver`` (``_plan_y``), its plan."""
        return self._plan_y(solver, U, x, mu, mu_factor, max_iterations, budget, warm, second_order, initial)[0]

    def _plan_y(self, solver: DDPSolver, U, x, mu, mu_factor, max_iterations, budget, warm: bool = True,
                second_order: bool | None = None, initial=None) -> tuple[SolveResult, tuple | None, float]:
        """One solve of ``solver``: without state bounds the plain solve; with them the augmented-
        Lagrangian loop (constrained.py) from the previous solve's multipliers shifted like the plan
        (warm), or from zero (a cold solve), and a record of its violation. Returns (plan, its
        multipliers and penalty or None, its violation); the MPC's own solver's are kept as the MPC's.
        initial: the rollout of U from x with ``solver`` (the warm start), which the plain solve starts
        from instead of rolling U out again (DDPSolver.solve); the augmented-Lagrangian loop, whose
        costs change with its multipliers, rolls out itself."""
        if not solver.problem.constrained:
            return solver.solve(U, x0=x, mu=mu, mu_factor=mu_factor, max_iterations=max_iterations, budget=budget,
                                second_order=second_order, initial=initial), None, 0.0
        Y_lo = Y_hi = rho = Y_g = y_h = None
        if warm and self._Y is not None:
            Y_lo, Y_hi, rho, Y_g, y_h = _shift_multipliers(self._Y, self._knots())
        res = solve_constrained(solver, U, x0=x, Y_lo=Y_lo, Y_hi=Y_hi, rho=rho, mu=mu, mu_factor=mu_factor,
                                max_iterations=max_iterations, budget=budget, options=self.options.constraints,
                                Y_g=Y_g, y_h=y_h, second_order=second_order)
        Y = (res.Y_lo, res.Y_hi, res.rho, res.Y_g, res.y_h)
        if solver is self.solver:
            self._Y = Y
            self.plan_violation = res.max_violation
            self.max_plan_violation = max(self.max_plan_violation, res.max_violation)
            self.infeasible_solves += not res.feasible
        return res.plan, Y, res.max_violation

    def restart(self) -> None:
        """reset(), the next cold solve a restart (after a gap in the calls: MPCOptions.restart_multistart);
        with MPCOptions.restart_P the plans weigh the states by it from here to the next reset()."""
        wins, tried, count = self.restart_candidate_wins, self.restart_candidates_tried, self._restart_count
        lib = self.library_plans
        self.reset()
        self.restart_candidate_wins, self.restart_candidates_tried, self.library_plans = wins, tried, lib
        self._restart_count = count + 1
        self._restarting = True
        P_seq = self._restart_P_seq()
        if P_seq is not None:
            self._P_seq_out = P_seq
            self.solver.set_stage_weights(self._P_seq_out)
            self.problem = self.solver.problem

    def _restart_P_seq(self) -> np.ndarray | None:
        """The stage weights (N, nx, nx) after restart() (MPCOptions.restart_P); None: the problem's."""
        rp, p = self.options.restart_P, self.problem
        return None if rp is None else np.broadcast_to(np.diag(rp), (p.N, p.nx, p.nx)).copy()

    def _restart_problem(self) -> Problem:
        """The problem the plans solve after restart() (its stage weights restart_P)."""
        P_seq = self._restart_P_seq()
        return self.problem if P_seq is None else replace(self.problem, P_seq=P_seq)

    def _library_solver(self) -> DDPSolver:
        """A solver of the problem after restart() (plan_library.lookup_for makes the lookup with it)."""
        return DDPSolver(self._restart_problem(), self.solver_options, self._generated_dir)

    @property
    def library(self) -> PlanLibrary | None:
        """The plan library of the restarts (None: none)."""
        return None if self._library is None else self._library.library

    def _library_rollouts(self, x: np.ndarray, solver: DDPSolver) -> list:
        """The library's nearest entries' plans (shifted to x's whole turns) rolled out from x (nx,)
        through their gains on ``solver``, the finite ones best first by the candidate rank
        (``_rank``): each (its RolloutResult, the entry's gains K (N, nu, nx))."""
        rolls = []
        for i, X, C, K in self._library.candidates(x):
            roll = solver.rollout(x, X, C, np.zeros_like(C), K, 0.0)
            if roll.finite:
                rolls.append((roll, K))
        return sorted(rolls, key=lambda r: self._rank(r[0].X, r[0].J), reverse=True)

    def _library_plan(self, x: np.ndarray) -> SolveResult | None:
        """The restart's first plan from x (nx,) out of the library: the best of ``_library_rollouts``, or None.
        Its gains are the entry's, its feedforward zero, its iteration count 0 (no DDP iteration ran)."""
        t0 = time.perf_counter()
        rolls = self._library_rollouts(x, self.solver)
        if not rolls:
            return None
        roll, K = rolls[0]
        self.library_plans += 1
        wall = time.perf_counter() - t0
        return SolveResult(X=roll.X, U=roll.U, V=roll.V, gains=Gains(np.zeros_like(roll.U), K.copy()), cost=roll.J,
                           initial_cost=roll.J, iterations=0, stop_reason=StopReason.MAX_ITERATIONS,
                           mu=self.solver_options.mu_init, mu_factor=1.0, history=(), total_s=wall,
                           backward_s=0.0, forward_s=wall)

    def _start(self, run: str, x: np.ndarray, gn=None, solver: DDPSolver | None = None,
               second_order: bool | None = None) -> list:
        """The plans of one start of the multistart from x: "ddp" (from zeros), "ilqr" (iLQR from
        zeros, and DDP from its plan), "seeded" (DDP from the seed problem's plan), "library j" (DDP
        from the plan library's j-th rollout from x, best first) or "seed" (DDP from the next of
        global_start.seed_controls); each (plan, multipliers, violation); none if
        the solve failed. solver: the DDP solver (default the MPC's; a restart candidate's own);
        second_order: the method of its solves (None: its options'; False: iLQR, ilqr_candidates)."""
        its, out, so = self.options.first_iterations, [], second_order
        s = self.solver if solver is None else solver
        try:
            if run == "ddp":
                res = self._plan_y(s, None, x, None, 1.0, its, False, warm=False, second_order=so)
            elif run == "ilqr":
                if so is False:  # (the solver itself by iLQR: no second solver made per candidate)
                    pre = self._plan_y(s, None, x, None, 1.0, its, False, warm=False, second_order=False)
                else:
                    gn = gn or DDPSolver(s.problem, replace(self.solver_options, second_order=False),
                                         self._generated_dir)
                    pre = self._plan_y(gn, None, x, None, 1.0, its, False, warm=False)
                out.append(pre)
                res = self._plan_y(s, pre[0].controls, x, None, 1.0, its, False, warm=False, second_order=so)
            elif run.startswith("library"):  # "library j": DDP from the library's j-th rollout from x (its
                rolls = self._library_rollouts(x, s)  # controls replay it), best first
                j = int(run.split()[1])
                if j >= len(rolls):
                    return out
                res = self._plan_y(s, rolls[j][0].controls, x, None, 1.0, its, False, warm=False,
                                  second_order=so)
            elif run == "seeded":
                pre = self.seed_solver.solve(None, x0=x, max_iterations=its, budget=False)
                res = self._plan_y(s, pre.controls, x, None, 1.0, its, False, warm=False, second_order=so)
            else:
                p = s.problem
                seed = None
                while seed is None:  # the next seed of the list the model has (seed_controls' order)
                    seed = named_seed(p, x, self._restart_count, next(self._seed_names))
                res = self._plan_y(s, as_decision(seed.U, p, s.squash), x, None, 1.0, its, False, warm=False,
                                  second_order=so)
        except SOLVE_FAILURES:
            return out
        return out + [res]

    @property
    def candidate_plan(self) -> SolveResult | None:
        """The restart candidate's plan waiting for the next solve (``offer_candidate``), or None."""
        return None if self._candidate_plan is None else self._candidate_plan.plan

    @property
    def candidate_due(self) -> bool:
        """A restart's deferred start is waiting to be solved (MPCOptions.restart_candidates): call
        ``solve_candidate`` (or ``compute_candidate``) from the state the last solve started from."""
        return bool(self._candidates) and self.plan is not None

    def solve_candidate(self, x: np.ndarray) -> float:
        """``compute_candidate`` from x (nx,), the state the last solve started from, its plan offered
        to the next solve at once (``offer_candidate``). Returns the wall time (s); 0 if none was due."""
        cand, wall = self.compute_candidate(x)
        if cand is not None:
            self.offer_candidate(cand)
        return wall

    def compute_candidate(self, x: np.ndarray, origin: int | None = None) -> tuple[RestartCandidate | None, float]:
        """The next deferred start of a restart (MPCOptions.restart_candidates) solved from x (nx,),
        the state of the solve at the knot counter ``origin`` (default: the last solve's,
        ``step_index``), on a solver of its own (the MPC's problem, parameters and stage weights as
        now), so it may run on another thread beside the replans (nothing of the plan in effect, its
        multipliers or the estimator is touched). Returns (the candidate or None if no plan was
        finite and short of mu_max, the wall time in s); (None, 0.0) if none was due."""
        if not self.candidate_due:
            return None, 0.0
        t0 = time.perf_counter()
        origin = self.step_index if origin is None else int(origin)
        run = self._candidates.pop(0)
        so = False if self.options.ilqr_candidates else None
        cands = [c for c in self._start(run, np.asarray(x, dtype=float), solver=self._candidate_solver(),
                                        second_order=so)
                 if _usable(c[0])]
        self.restart_candidates_tried += 1
        best = min(cands, key=lambda c: c[0].cost) if cands else None
        wall = time.perf_counter() - t0
        return (None if best is None else RestartCandidate(best[0], best[1], best[2], origin)), wall

    def offer_candidate(self, candidate: RestartCandidate) -> None:
        """``candidate`` (compute_candidate) as the second warm start of the next solve, which rolls its
        plan out from its own state, shifted by the knots since the candidate's origin, and starts
        from it when that is cheaper than the shifted plan (``restart_candidate_wins``)."""
        if not isinstance(candidate, RestartCandidate):
            raise TypeError(f"candidate must be a RestartCandidate, got {type(candidate).__name__}")
        self._candidate_plan = candidate

    def _candidate_solver(self) -> DDPSolver:
        """The restart candidates' own DDPSolver (own buffers), set to the MPC's parameters and stage
        weights as they are now."""
        prob = self.solver.problem
        cs = self._cand_solver
        if cs is None:
            cs = self._cand_solver = DDPSolver(prob, self.solver_options, self._generated_dir)
        if cs.problem.params is not prob.params:
            cs.set_params(prob.params)
        if cs.problem.P_seq is not prob.P_seq:
            cs.set_stage_weights(prob.P_seq)
        return cs

    def _candidate_warm_start(self, x: np.ndarray, warm):
        """The waiting candidate's plan (offer_candidate) shifted by the knots since its origin and
        re-simulated from x through its gains, if cheaper than the warm start ``warm`` (then
        ``restart_candidate_wins`` counts it and its multipliers are taken); else ``warm``."""
        cand, self._candidate_plan = self._candidate_plan, None
        if cand is None:
            return warm
        knots = self.step_index + self._knots() - cand.origin
        if not 1 <= knots <= self.problem.N:  # (past its horizon)
            return warm
        Xs, Cs, Ks = shift_plan(cand.plan, knots)
        roll = self.solver.rollout(x, Xs, Cs, np.zeros_like(Cs), Ks, 0.0)
        if not (roll.finite and self._candidate_better(roll, warm)):
            return warm
        if self.problem.constrained and cand.multipliers is not None:
            # the solve shifts them by this solve's knots (_plan_y): the rest of the knots since its origin now
            self._Y = _shift_multipliers(cand.multipliers, knots - self._knots())
        self._candidate_win = True
        self.restart_candidate_wins += 1
        return roll

    def _candidate_better(self, roll, warm) -> bool:
        """The candidate's rollout ``roll`` beats the warm start ``warm`` (``_rank``)."""
        return self._rank(roll.X, roll.J) > self._rank(warm.X, warm.J)

    def _rank(self, X: np.ndarray, J: float) -> tuple[int, float]:
        """A trajectory's place by MPCOptions.restart_candidate_rank (states (N+1, nx), cost; higher is
        better): its knots in the goal set (GOAL_TIME; 0 by cost), then the lower cost."""
        goal = self.options.restart_candidate_rank is CandidateRank.GOAL_TIME
        return (int(np.count_nonzero(self.goal_set(X))) if goal else 0, -float(J))

    def best_start(self, x: np.ndarray, seeds: int | None = None) -> SolveResult:
        """Every start a restart tries from x (nx,), each solved to first_iterations without a time
        budget: DDP from zeros, the multistart's (MPCOptions.cold_multistart: iLQR; a seed problem:
        its plan), then ``seeds`` (default restart_candidates) of global_start's seeds; the best plan
        that is finite and short of mu_max by the candidate rank (``_rank``): what a plan
        library stores (plan_library; call restart() first for the restart's stage weights).
        Nothing of the plan in effect is touched. FloatingPointError if no plan qualifies."""
        o = self.options
        n = o.restart_candidates if seeds is None else int(seeds)
        others = (["ilqr"] if o.cold_multistart else []) + (["seeded"] if self.seed_solver is not None else [])
        kept, self._seed_names = self._seed_names, seed_names()  # (the restart's own seeds kept)
        s, best = self._candidate_solver(), None
        try:
            for run in ["ddp"] + others + ["seed"] * n:
                for plan, _, _ in self._start(run, np.asarray(x, dtype=float), solver=s):
                    if _usable(plan) and (best is None or self._rank(plan.X, plan.cost) > self._rank(best.X, best.cost)):
                        best = plan
        finally:
            self._seed_names = kept
        if best is None:
            raise FloatingPointError("no start gave a finite plan short of mu_max")
        return best

    def _cold_solve(self, x: np.ndarray) -> SolveResult:
        """The solve without a previous plan (MPCOptions, "the cold solve"): DDP from zeros, and
        with the multistart the other starts; the cheapest finite plan (FloatingPointError: none).
        The first plan is computed before the robot moves: the per-step time budget does not apply."""
        o = self.options
        its = o.first_iterations
        restart, self._restarting = self._restarting, False
        others = (("ilqr",) if o.cold_multistart else ()) + (("seeded",) if self.seed_solver is not None else ())
        plan = self._library_plan(x) if restart and self._library is not None else None
        if plan is not None:  # DDP from each near entry's rollout the first candidates, then DDP from zeros
            near = [f"library {j}" for j in range(self._library.library.neighbours)]
            # (by iLQR, ilqr_candidates, the "ilqr" start would repeat "ddp": iLQR from zeros)
            deferred = [r for r in (others if o.restart_multistart else ()) if not (o.ilqr_candidates and r == "ilqr")]
            self._candidates = (near + ["ddp"] + deferred + ["seed"] * o.restart_candidates)[:o.restart_candidates]
            self._seed_names = seed_names()
            return plan
        if restart and o.restart_candidates > 0:
            self._candidates = list(others if o.restart_multistart else ()) + ["seed"] * o.restart_candidates
            self._candidates = self._candidates[:o.restart_candidates]
            self._seed_names = seed_names()  # the restart's deferred seeds still to take, in order
            return self._plan(self.solver, None, x, None, 1.0, its, False, warm=False)
        if not self.multistart or (restart and not o.restart_multistart):
            return self._plan(self.solver, None, x, None, 1.0, its, False, warm=False)
        runs = ("ddp",) + others
        gn = DDPSolver(self.solver.problem, replace(self.solver_options, second_order=False), self._generated_dir)
        cands = []  # (plan, its multipliers and penalty, its violation): the kept plan keeps its own
        for run in runs:
            cands += self._start(run, x, gn)
        cands = [c for c in cands if np.isfinite(c[0].U).all() and np.isfinite(c[0].cost)]
        if not cands:
            raise FloatingPointError("no finite cold plan")
        plan, Y, violation = min(cands, key=lambda c: c[0].cost)
        if self.problem.constrained:
            self._Y, self.plan_violation = Y, violation
        return plan


def _usable(plan: SolveResult) -> bool:
    """A start's plan that may be offered or stored: finite controls and cost, not stopped at mu_max."""
    return bool(np.isfinite(plan.U).all() and np.isfinite(plan.cost)) and plan.stop_reason not in FAILED_STOPS


def _shift_multipliers(Y: tuple, knots: int) -> tuple:
    """A solve's state-bound multipliers and penalty (Y_lo, Y_hi, rho, Y_g, y_h) shifted by ``knots``
    knots like its plan (shift_plan: the last knot's repeated)."""
    if knots == 0:
        return Y
    Y_lo, Y_hi, Y_g = (np.vstack([a[knots:]] + [a[-1:]] * knots) for a in (Y[0], Y[1], Y[3]))
    return Y_lo, Y_hi, Y[2], Y_g, Y[4]


def _as_plan(prev: SolveResult, roll, K: np.ndarray) -> SolveResult:
    """The shifted previous plan as a SolveResult (used after a failed solve)."""
    return replace(prev, X=roll.X, U=roll.U, V=roll.V, cost=roll.J, gains=Gains(np.zeros_like(prev.gains.k), K),
                   iterations=0, history=())
