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
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .ddp import DDPSolver, SolveResult
from .plant import Plant
from .problem import Problem
from .types import NX, SolverOptions, StopReason


@dataclass(frozen=True)
class MPCOptions:
    first_iterations: int = 200
    step_iterations: int = 5
    carry_regularization: bool = True  # resetting mu every step made a C++ reference fail
    terminal_slide: bool = False  # time-varying stage weights (remark under 4.3.2), see below
    slide_weight: float = 1.0 / 30.0  # stage weight = slide_weight * P_N on knots past the task horizon

    def __post_init__(self):
        for name in ("first_iterations", "step_iterations"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (self.slide_weight >= 0 and np.isfinite(self.slide_weight)):
            raise ValueError("slide_weight must be finite and >= 0")


@dataclass(frozen=True)
class StepRecord:
    t: float
    x: np.ndarray  # plant state at the start of the step (nx,)
    u: np.ndarray  # control applied (nu,)
    iterations: int
    cost: float
    stop_reason: StopReason
    mu: float
    solve_s: float


@dataclass(frozen=True)
class ClosedLoopRun:
    """t (S+1,), X (S+1, nx) plant states, U (S, nu) applied controls, per-step records."""

    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    steps: tuple[StepRecord, ...]
    first_solve: SolveResult
    wall_s: float


def shift_plan(plan: SolveResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shift X, controls and K of ``plan`` by one knot; append x*,N, u*,N-1 and K_N-1."""
    X = np.vstack([plan.X[1:], plan.X[-1:]])
    C = np.vstack([plan.controls[1:], plan.controls[-1:]])
    K = np.concatenate([plan.gains.K[1:], plan.gains.K[-1:]])
    return X, C, K


class RecedingHorizonController:
    """Algorithm 4 around one DDPSolver. ``control(x)`` returns the control (nu,) to apply."""

    def __init__(self, problem: Problem, solver_options: SolverOptions, options: MPCOptions = MPCOptions(),
                 task_steps: int | None = None):
        self.problem = problem
        self.options = options
        self.solver_options = solver_options
        self.task_steps = task_steps
        self._base_P = problem.stage_weights().copy()
        self.solver = DDPSolver(problem, solver_options)
        self.plan: SolveResult | None = None
        self.step_index = 0
        self._mu = solver_options.mu_init
        self._dmu = 1.0

    def _slide_weights(self, s: int):
        """Remark under 4.3.2 (our reading): knots whose absolute time s + i lies at or past the
        end of the first horizon (N knots after the start) weigh the state with slide_weight * P_N,
        so the plan keeps holding the target once the original terminal time has passed."""
        N = self.problem.N
        Ps = self._base_P.copy()
        past = np.arange(N) + s >= N
        Ps[past] = self.options.slide_weight * self.problem.weights.P_N
        return Ps

    def control(self, x: np.ndarray) -> tuple[np.ndarray, SolveResult, float]:
        """One step of Algorithm 4 from the measured state x (nx,). Returns (u, plan, solve_s)."""
        o = self.options
        t0 = time.perf_counter()
        if o.terminal_slide and self.step_index > 0:
            self.solver = DDPSolver(Problem(self.problem.model, self.problem.x0, self.problem.N,
                                            self.problem.weights, self.problem.bounds, self.problem.params,
                                            self.problem.dt, self._slide_weights(self.step_index)),
                                    self.solver_options)
        if self.plan is None:
            plan = self.solver.solve(None, x0=x, max_iterations=o.first_iterations)
        else:
            Xs, Cs, Ks = shift_plan(self.plan)
            warm = self.solver.rollout(x, Xs, Cs, np.zeros_like(Cs), Ks, 0.0)
            mu = self._mu if o.carry_regularization else None
            dmu = self._dmu if o.carry_regularization else 1.0
            plan = self.solver.solve(warm.controls, x0=x, mu=mu, mu_factor=dmu, max_iterations=o.step_iterations)
        self.plan = plan
        self._mu, self._dmu = plan.mu, plan.mu_factor
        self.step_index += 1
        return plan.U[0].copy(), plan, time.perf_counter() - t0


def run_closed_loop(controller: RecedingHorizonController, plant: Plant, x0: np.ndarray, steps: int,
                    dt: float, progress=None) -> ClosedLoopRun:
    """Simulate ``steps`` control periods of length dt from x0. ``progress`` is an optional
    callable(step) (e.g. a tqdm update)."""
    actuation = controller.problem.model.robot.actuation
    X = np.empty((steps + 1, NX))
    U = np.empty((steps, controller.problem.nu))
    X[0] = x0
    records = []
    first = None
    t_wall = time.perf_counter()
    for s in range(steps):
        u, plan, solve_s = controller.control(X[s])
        if first is None:
            first = plan
        if not np.isfinite(u).all():
            raise RuntimeError(f"non-finite control at step {s}")
        U[s] = u
        X[s + 1] = plant.step(X[s], actuation @ u, dt)
        records.append(StepRecord(s * dt, X[s].copy(), u, plan.iterations, plan.cost, plan.stop_reason,
                                  plan.mu, solve_s))
        if progress is not None:
            progress(s)
    return ClosedLoopRun(np.arange(steps + 1) * dt, X, U, tuple(records), first, time.perf_counter() - t_wall)
