"""State bounds held by the DDP: an augmented-Lagrangian outer loop around the box-QP DDP.

    result = solve_constrained(solver, U_init, x0=x, options=ALOptions())   # ConstrainedResult
    result.plan, result.max_violation, result.feasible, result.Y_lo, result.Y_hi, result.rho

The problem's state bounds x_min <= x^i <= x_max (Problem.state_bounds, per state, +-inf: none)
enter every stage and the terminal cost as the Powell-Hestenes-Rockafellar term of the
inequalities g = (x_min - x, x - x_max) <= 0 (codegen/cost.py, generated with the rest of the
cost, so its derivatives are exact and in the compiled solve too). Between inner solves the
multipliers are updated, y <- max(0, y + rho g), and the penalty rho is multiplied by rho_factor
when the largest violation did not fall below ``decrease`` times the previous one, up to rho_max
(a cold solve) or warm_rho_max (a warm-started one: the receding horizon's replans). The control box
stays exact: it is the inner solve's box QP (eq. 3.3). Why this method: it reuses the unconstrained
solver unchanged (iterates, regularization, line search, box QP, compiled backend), its multipliers
warm-start a receding horizon by the same shift as the plan (ALTRO's argument), and a penalty that
stays finite keeps the inner problems well conditioned; an interior-point or proximal DDP would need
a new backward sweep with slack variables.

The outer loop is this module's Python around either backend's inner solve, so the compiled and the
Python oracle's constrained solves agree as their inner solves do (to 1e-9 per iterate).
The violation is measured at knots 1..N (x^0 is the measurement, not a decision); ``feasible`` says
whether it ended within ``tol``: a caller that cannot meet a bound gets the best plan found and a
clear record of it (a finite plan, never NaN).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .ddp import DDPSolver, SolveResult
from .options_schema import default


#: the penalty of the unconstrained start (ALOptions.unconstrained_start): the constraints' terms
#: rho c^2 / 2 are then below 1e-7 of the cost for violations c up to 10 in their units
START_RHO = 1e-9


@dataclass(frozen=True)
class ALOptions:
    """Augmented-Lagrangian settings: tol (states' units) the largest violation accepted; rho_init,
    rho_factor, rho_max the penalty's start, growth and cap; max_outer outer iterations;
    decrease the violation reduction that keeps rho (else it grows); inner_iterations per inner
    solve (None: the caller's max_iterations); time_budget_s of the whole loop (None: none);
    unconstrained_start (see the field)."""

    tol: float = default("constraints.tol")
    rho_init: float = 10.0
    rho_factor: float = 10.0
    rho_max: float = 1e8
    max_outer: int = 8
    decrease: float = 0.25
    inner_iterations: int | None = None
    time_budget_s: float | None = None
    # a solve from no multipliers (a cold one) first solves the problem with a negligible penalty
    # (rho = START_RHO: the constraints' terms ~ 0) and starts the loop from that plan: a start far
    # outside a constraint (the quadrotor's free fall against its arrival speed: 6 m^2/s^2) otherwise
    # makes the first penalty dominate and the loop converge to a poor plan (the vehicle flipped)
    unconstrained_start: bool = default("constraints.unconstrained_start")
    # the penalty's cap in a warm-started solve (multipliers given: the receding horizon's replans,
    # a few inner iterations each): such a solve starts from min(rho, warm_rho_max) and grows it at
    # most to there. Within a truncated replan the violation seldom falls fourfold per outer
    # iteration, so the growth rule alone took the acrobot's penalty from 1e3 to rho_max = 1e8 in
    # its first 32 replans, never to come down: the 5-iteration inner solves then stalled (no
    # swing-up in 10 s; docs/constraints.md: 1e3 too low, 1e4 holds the arm at 5-20 iterations).
    # A cold solve (the first plan, computed to tol) keeps rho_max.
    warm_rho_max: float = 1e4

    def __post_init__(self):
        for name in ("tol", "rho_init", "rho_max", "warm_rho_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.rho_factor, (int, float)) and self.rho_factor > 1):
            raise ValueError(f"rho_factor must be > 1, got {self.rho_factor!r}")
        if not (isinstance(self.decrease, (int, float)) and 0 < self.decrease < 1):
            raise ValueError(f"decrease must be in (0, 1), got {self.decrease!r}")
        if isinstance(self.max_outer, bool) or not isinstance(self.max_outer, int) or self.max_outer < 1:
            raise ValueError(f"max_outer must be an integer >= 1, got {self.max_outer!r}")
        if self.inner_iterations is not None and (not isinstance(self.inner_iterations, int)
                                                  or self.inner_iterations < 1):
            raise ValueError(f"inner_iterations must be an integer >= 1 or None, got {self.inner_iterations!r}")
        if not isinstance(self.unconstrained_start, bool):
            raise ValueError(f"unconstrained_start must be true or false, got {self.unconstrained_start!r}")
        if self.time_budget_s is not None and not (isinstance(self.time_budget_s, (int, float))
                                                   and math.isfinite(self.time_budget_s) and self.time_budget_s > 0):
            raise ValueError(f"time_budget_s must be a positive number of seconds or None, got {self.time_budget_s!r}")


@dataclass(frozen=True)
class ConstrainedResult:
    """plan: the last inner solve's result (its cost includes the constraint terms); Y_lo, Y_hi
    (N+1, nx) the state bounds' updated multipliers, Y_g (N, ng) and y_h (nh,) the model's
    inequalities', rho the penalty (to warm-start the next solve); max_violation the largest
    violation over the state bounds at knots 1..N, the path inequalities held at knots 0..N-1 and
    the terminal ones at N (each in its own unit); path_violation (ng,) and terminal_violation
    (nh,) per inequality (0 when switched off); feasible: max_violation <= tol; outer_iterations;
    inner_iterations (sum over the inner solves)."""

    plan: SolveResult
    Y_lo: np.ndarray
    Y_hi: np.ndarray
    rho: float
    max_violation: float
    feasible: bool
    outer_iterations: int
    inner_iterations: int
    Y_g: np.ndarray | None = None
    y_h: np.ndarray | None = None
    path_violation: np.ndarray | None = None
    terminal_violation: np.ndarray | None = None


def bound_residuals(solver: DDPSolver, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """g_lo = x_min - X, g_hi = X - x_max (N+1, nx); -inf where a bound is infinite."""
    sb = solver.problem.state_bounds
    return sb.x_min - X, X - sb.x_max


def max_violation(solver: DDPSolver, X: np.ndarray) -> float:
    """The largest violation of the state bounds over knots 1..N of X (N+1, nx), 0 if none."""
    return float(solver.problem.state_bounds.violation(X[1:]).max(initial=0.0))


def inequality_residuals(solver: DDPSolver, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's inequalities along a trajectory: G (N, ng) = g(x^i, u^i) at knots 0..N-1 (U:
    the controls applied) and h (nh,) = h(x^N), with the problem's parameters."""
    p = solver.problem
    m = p.model
    h = m.terminal_h(X[p.N], p.params) if m.nh else np.zeros(0)
    return m.path_g_along(X, U, p.params), h


def solve_constrained(solver: DDPSolver, U_init=None, *, x0=None, Y_lo=None, Y_hi=None, rho: float | None = None,
                      mu: float | None = None, mu_factor: float = 1.0, max_iterations: int | None = None,
                      budget: bool = True, options: ALOptions = ALOptions(), Y_g=None,
                      y_h=None, second_order: bool | None = None) -> ConstrainedResult:
    """The augmented-Lagrangian loop (module docstring) from U_init (N, nu) and multipliers Y_lo,
    Y_hi (N+1, nx), Y_g (N, ng), y_h (nh,) (None: zero) with penalty rho (None: options.rho_init).
    Without finite state bounds or held inequalities it is one ordinary solve. second_order: the
    inner solves' method (DDPSolver.solve; None: the solver's options)."""
    if not isinstance(options, ALOptions):
        raise TypeError("options must be an ALOptions")
    p = solver.problem
    N, NX, ng, nh = p.N, p.nx, p.model.ng, p.model.nh
    Ylo = np.zeros((N + 1, NX)) if Y_lo is None else np.array(Y_lo, dtype=float)
    Yhi = np.zeros((N + 1, NX)) if Y_hi is None else np.array(Y_hi, dtype=float)
    g_on, h_on = p.switches
    YG = np.zeros((N, ng)) if Y_g is None else np.array(Y_g, dtype=float) * g_on
    yH = np.zeros(nh) if y_h is None else np.array(y_h, dtype=float) * h_on
    r = options.rho_init if rho is None else float(rho)
    iters = options.inner_iterations if options.inner_iterations is not None else max_iterations
    if not p.constrained:
        solver.set_multipliers(Ylo, Yhi, r, YG, yH)
        plan = solver.solve(U_init, x0=x0, mu=mu, mu_factor=mu_factor, max_iterations=max_iterations, budget=budget, second_order=second_order)
        return ConstrainedResult(plan, Ylo, Yhi, r, 0.0, True, 1, plan.iterations, YG, yH, np.zeros(ng), np.zeros(nh))
    t0 = time.perf_counter()
    U, prev, total, outer = U_init, math.inf, 0, 0
    cold = Y_lo is None and Y_hi is None and Y_g is None and y_h is None
    rho_cap = options.rho_max if cold else min(options.rho_max, options.warm_rho_max)
    r = min(r, rho_cap)
    if options.unconstrained_start and cold:
        solver.set_multipliers(Ylo, Yhi, START_RHO, YG, yH)
        start = solver.solve(U, x0=x0, mu=mu, mu_factor=mu_factor, max_iterations=iters, budget=budget, second_order=second_order)
        total += start.iterations
        U, mu, mu_factor = start.controls, start.mu, start.mu_factor
    while True:
        outer += 1
        solver.set_multipliers(Ylo, Yhi, r, YG, yH)
        plan = solver.solve(U, x0=x0, mu=mu, mu_factor=mu_factor, max_iterations=iters, budget=budget, second_order=second_order)
        total += plan.iterations
        g_lo, g_hi = bound_residuals(solver, plan.X)
        Ylo, Yhi = np.maximum(0.0, Ylo + r * g_lo), np.maximum(0.0, Yhi + r * g_hi)
        Ylo[0] = Yhi[0] = 0.0  # x^0 is the measurement: its bound term is a constant
        G, h = inequality_residuals(solver, plan.X, plan.U)
        YG, yH = np.maximum(0.0, YG + r * G) * g_on, np.maximum(0.0, yH + r * h) * h_on
        path_v = np.maximum(G, 0.0).max(axis=0, initial=0.0) * g_on
        term_v = np.maximum(h, 0.0) * h_on
        v = max(max_violation(solver, plan.X), float(path_v.max(initial=0.0)), float(term_v.max(initial=0.0)))
        out_of_time = (budget and options.time_budget_s is not None
                       and time.perf_counter() - t0 > options.time_budget_s)
        if v <= options.tol or outer >= options.max_outer or out_of_time:
            return ConstrainedResult(plan, Ylo, Yhi, r, v, v <= options.tol, outer, total, YG, yH, path_v, term_v)
        if v > options.decrease * prev:
            r = min(r * options.rho_factor, rho_cap)
        prev = v
        U, mu, mu_factor = plan.controls, plan.mu, plan.mu_factor
