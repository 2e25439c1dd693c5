"""DDP iterations (Algorithm 3): backward sweep, line search over forward sweeps, the
regularization schedule (eq. 2.19) and the stopping rules, for all four input modes.

    solver = DDPSolver(problem, SolverOptions(input_mode=InputMode.BOXQP))
    result = solver.solve(U_init)          # SolveResult (frozen)

The iterations below are the reference (Backend.PYTHON, and Backend.SWEEP with the compiled
backward sweep); Backend.COMPILED runs the same algorithm in one C++ call (compiled_solve.py) and
this class only validates, calls it and wraps the result.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from .backward import BackwardFailure, BackwardResult, BackwardSweep, Gains
from .forward import NonFiniteRolloutError, Rollout, RolloutResult
from .model import HorizonDerivatives, blocks
from .problem import Problem
from .solve_result import IterationRecord, SolveResult
from .types import Backend, InputMode, LineSearchRule, SolverOptions, StopReason, as_array

__all__ = ["DDPSolver", "IterationRecord", "NonFiniteRolloutError", "SolveResult"]


class DDPSolver:
    """Preallocated DDP solver for one problem; ``solve`` may be called repeatedly (MPC), with a
    new initial state, warm start and carried-over regularization."""

    def __init__(self, problem: Problem, options: SolverOptions = SolverOptions(), generated_dir=None):
        """generated_dir: where the compiled sweep is loaded from (default: the model library's own
        directory, so that one solver never mixes two builds)."""
        if not isinstance(problem, Problem):
            raise TypeError("problem must be a Problem")
        if not isinstance(options, SolverOptions):
            raise TypeError("options must be a SolverOptions")
        self.problem = problem
        self.options = options
        mode = options.input_mode
        b = problem.bounds
        if mode in (InputMode.CLAMP, InputMode.BOXQP, InputMode.SQUASH) and not b.finite:
            raise ValueError(f"input mode {mode.value} needs finite bounds, got u_min={b.u_min}, u_max={b.u_max}")
        if mode is InputMode.SQUASH and (b.u_max <= b.u_min).any():
            raise ValueError("squashing needs u_min < u_max")
        self.squash = mode is InputMode.SQUASH
        if mode is InputMode.NONE:
            lo, hi = np.full(problem.nu, -np.inf), np.full(problem.nu, np.inf)
        else:
            lo, hi = b.u_min, b.u_max
        self._compiled = None
        if options.backend in (Backend.SWEEP, Backend.COMPILED):
            from .compiled import CompiledBackwardSweep  # loads generated/libddp_sweep_<hash>.so
            gdir = generated_dir if generated_dir is not None else problem.model.library.directory
            self.backward = CompiledBackwardSweep(problem, mode, options.second_order, options.qp_eps_abs,
                                                  qp_route=options.qp_route.value, generated_dir=gdir)
            if options.backend is Backend.COMPILED:
                from .compiled_solve import CompiledSolve
                self._compiled = CompiledSolve(problem, options, gdir)
        else:
            self.backward = BackwardSweep(problem, mode, options.second_order, options.qp_eps_abs)
        #: the forward sweep rollout(x0, Xbar, Ubar, k, K, alpha) -> RolloutResult (in C for COMPILED)
        self.rollout = self._compiled.rollout if self._compiled is not None else Rollout(problem, lo, hi, self.squash)
        lib = problem.model.library
        N = problem.N
        name = (f"horizon_sq_{N}" if self.squash else f"horizon_{N}")
        if lib.has(name):
            self._hfn = lib.function(name)
            hb = self._hfn.inp
            hb["p"][:] = problem.params.vector()
            hb["dt"][:] = problem.dt
            hb["x_ref"][:] = problem.weights.x_ref
            hb["P"][:] = problem.stage_weights().transpose(0, 2, 1).ravel()
            hb["R"][:] = problem.weights.R.ravel(order="F")
            hb["u_ref"][:] = problem.control_reference(self.squash)
            if self.squash:
                hb["u_min"][:] = b.u_min
                hb["u_max"][:] = b.u_max
        else:
            self._hfn = None
        self._term = lib.function("terminal")
        self._term.inp["x_ref"][:] = problem.weights.x_ref
        self._term.inp["P_N"][:] = problem.weights.P_N.ravel(order="F")
        sb = problem.state_bounds
        for fn in (self._hfn, self._term):
            if fn is not None:
                fn.inp["x_min"][:] = sb.x_min
                fn.inp["x_max"][:] = sb.x_max
        g_on, h_on = problem.switches
        if self._hfn is not None:
            self._hfn.inp["g_on"][:] = g_on
        self._term.inp["h_on"][:] = h_on
        self._term.inp["p"][:] = problem.params.vector()
        zeros = np.zeros((N + 1, problem.nx))
        self.set_multipliers(zeros, zeros, 1.0)
        self._zeros_k = np.zeros((N, problem.nu))
        self._zeros_K = np.zeros((N, problem.nu, problem.nx))

    def set_params(self, params) -> None:
        """Use the physical parameters ``params`` (the model's Params, or the arm's PhysicalParams)
        from now on (e.g. identified online); everything else about the problem stays. No reallocation."""
        self.problem.model.check_params(params)
        self.problem = replace(self.problem, params=params)
        if self._hfn is not None:
            self._hfn.inp["p"][:] = params.vector()
        self._term.inp["p"][:] = params.vector()
        if self._compiled is not None:
            self._compiled.set_params(self.problem)
        else:
            self.rollout.set_params(self.problem)
        self.backward.set_params(self.problem)

    def set_multipliers(self, Y_lo: np.ndarray, Y_hi: np.ndarray, rho: float, Y_g: np.ndarray | None = None,
                        y_h: np.ndarray | None = None) -> None:
        """The augmented-Lagrangian multipliers, >= 0, from the next solve on: the state bounds'
        Y_lo, Y_hi (N+1, nx) (knot N: the terminal cost's), the model's path inequalities' Y_g
        (N, ng) and terminal ones' y_h (nh,) (None: zero), and the penalty rho > 0 (codegen/cost.py).
        Without finite state bounds (switched-off inequalities) their terms are 0 whatever the
        multipliers. No reallocation."""
        p = self.problem
        N, NX, ng, nh = p.N, p.nx, p.model.ng, p.model.nh
        Y_lo, Y_hi = (np.ascontiguousarray(as_array(n, Y, (N + 1, NX))) for n, Y in (("Y_lo", Y_lo), ("Y_hi", Y_hi)))
        Y_g = np.zeros((N, ng)) if Y_g is None else np.ascontiguousarray(as_array("Y_g", Y_g, (N, ng)))
        y_h = np.zeros(nh) if y_h is None else as_array("y_h", y_h, (nh,))
        if (Y_lo < 0).any() or (Y_hi < 0).any() or (Y_g < 0).any() or (y_h < 0).any():
            raise ValueError("the augmented-Lagrangian multipliers must be >= 0")
        if not (isinstance(rho, (int, float, np.floating)) and math.isfinite(rho) and rho > 0):
            raise ValueError(f"the penalty rho must be a finite number > 0, got {rho!r}")
        self._Y = (Y_lo.copy(), Y_hi.copy(), float(rho))
        self._YG = (Y_g.copy(), y_h.copy())
        if self._hfn is not None:
            self._hfn.inp["MULT_LO"][:] = Y_lo.ravel()
            self._hfn.inp["MULT_HI"][:] = Y_hi.ravel()
            self._hfn.inp["rho"][0] = rho
            self._hfn.inp["MULT_G"][:] = Y_g.ravel()
        self._term.inp["mult_lo"][:] = Y_lo[N]
        self._term.inp["mult_hi"][:] = Y_hi[N]
        self._term.inp["rho"][0] = rho
        self._term.inp["mult_h"][:] = y_h
        if self._compiled is not None:
            self._compiled.set_multipliers(Y_lo, Y_hi, rho, Y_g, y_h)
        else:
            self.rollout.set_multipliers(Y_lo, Y_hi, rho, Y_g, y_h)

    @property
    def multipliers(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(Y_lo, Y_hi, rho) in use (copies)."""
        return self._Y[0].copy(), self._Y[1].copy(), self._Y[2]

    @property
    def inequality_multipliers(self) -> tuple[np.ndarray, np.ndarray]:
        """(Y_g (N, ng), y_h (nh,)) in use (copies): the model's inequalities'."""
        return self._YG[0].copy(), self._YG[1].copy()

    def set_stage_weights(self, P_seq: np.ndarray | None) -> None:
        """Use the stage weights P_seq (N, nx, nx) from now on (None: weights.P at every knot);
        everything else about the problem stays. No reallocation."""
        self.problem = replace(self.problem, P_seq=P_seq)  # validates shape and semidefiniteness
        if self._hfn is not None:
            self._hfn.inp["P"][:] = self.problem.stage_weights().transpose(0, 2, 1).ravel()
        if self._compiled is not None:
            self._compiled.set_stage_weights(self.problem)
        else:
            self.rollout.set_stage_weights(self.problem)

    # -- pieces --------------------------------------------------------------------------
    def derivatives(self, X: np.ndarray, U: np.ndarray) -> HorizonDerivatives:
        """Derivatives at knots 0..N-1 of the nominal (X, U) (U = V in squash mode)."""
        N, nu, NX = self.problem.N, self.problem.nu, self.problem.nx
        if self._hfn is None:
            p = self.problem
            return p.model.horizon(X, U, p.weights, p.params, p.dt, p.stage_weights(),
                                   p.bounds if self.squash else None, p.state_bounds, self._Y[0], self._Y[1], self._Y[2],
                                   self._YG[0], p.switches[0])
        hb = self._hfn.inp
        hb["X"][:] = X[:N].ravel()
        hb["V" if self.squash else "U"][:] = U.ravel()
        self._hfn.run()
        o = self._hfn.out
        return HorizonDerivatives(
            o["x_next"].reshape(N, NX).copy(), blocks(o["F_x"].reshape(NX, NX * N, order="F"), NX, NX, N),
            blocks(o["F_u"].reshape(NX, nu * N, order="F"), NX, nu, N), o["l"].copy(),
            o["l_x"].reshape(N, NX).copy(), o["l_u"].reshape(N, nu).copy(),
            blocks(o["l_xx"].reshape(NX, NX * N, order="F"), NX, NX, N),
            blocks(o["l_uu"].reshape(nu, nu * N, order="F"), nu, nu, N),
            blocks(o["l_ux"].reshape(nu, NX * N, order="F"), nu, NX, N))

    def terminal(self, xN: np.ndarray):
        self._term.inp["x"][:] = xN
        self._term.run()
        o = self._term.out
        NX = self.problem.nx
        return o["l_f_x"].copy(), o["l_f_xx"].reshape(NX, NX).copy()

    def initial_rollout(self, U_init: np.ndarray, x0: np.ndarray) -> RolloutResult:
        """Roll U_init (clamped or squashed by the mode) out from x0 (alpha = 0, no feedback)."""
        N = self.problem.N
        return self.rollout(x0, np.zeros((N + 1, self.problem.nx)), U_init, self._zeros_k, self._zeros_K, 0.0)

    # -- regularization schedule (Tassa et al. 2012) -----------------------------------------
    def _increase(self, mu, dmu):
        o = self.options
        dmu = max(dmu * o.mu_factor, o.mu_factor)
        return max(mu * dmu, o.mu_min), dmu

    def _decrease(self, mu, dmu):
        o = self.options
        dmu = min(dmu / o.mu_factor, 1 / o.mu_factor)
        mu = mu * dmu
        return (mu if mu >= o.mu_min else 0.0), dmu

    # -- Algorithm 3, in pieces: regularised backward pass, line search, stopping rules --------
    def backward_pass(self, D, lf_x, lf_xx, cur: RolloutResult, mu: float, dmu: float):
        """Backward sweep at the nominal ``cur``, raising mu (Tassa's schedule) after each failure.
        Returns (BackwardResult or None when mu passed mu_max, mu, dmu, failures)."""
        failures = 0
        while True:
            try:
                return self.backward(D, lf_x, lf_xx, cur.X, cur.controls, mu), mu, dmu, failures
            except BackwardFailure:
                failures += 1
                mu, dmu = self._increase(mu, dmu)
                if mu > self.options.mu_max:
                    return None, mu, dmu, failures

    def line_search(self, x0, cur: RolloutResult, back: BackwardResult):
        """Eq. 2.20: alpha = 1, 1/2, ... down to alpha_min; the first trial accepted by the rule.
        Returns (accepted RolloutResult or None, alpha, expected, actual)."""
        o = self.options
        alpha = 1.0
        expected = actual = 0.0
        while alpha >= o.alpha_min:
            trial = self.rollout(x0, cur.X, cur.controls, back.gains.k, back.gains.K, alpha)
            if trial.finite:
                expected = back.expected_reduction(alpha)
                actual = cur.J - trial.J
                if o.line_search is LineSearchRule.DECREASE:
                    ok = trial.J < cur.J
                elif expected > 0:
                    ok = actual / expected > o.accept_ratio
                else:
                    ok = actual > 0
                if ok:
                    return trial, alpha, expected, actual
            alpha /= 2
        return None, alpha, expected, actual

    def small_feedforward(self, gains: Gains, controls: np.ndarray) -> bool:
        """Stopping rule: the mean over knots of max |k| / (|u| + 1) is below feedforward_tol."""
        ff = float(np.mean(np.max(np.abs(gains.k) / (np.abs(controls) + 1.0), axis=1)))
        return ff < self.options.feedforward_tol

    def converged(self, J_old: float, J_new: float) -> bool:
        """Stopping rule: the accepted step reduced the cost by at most cost_rtol relative."""
        return (J_old - J_new) <= self.options.cost_rtol * max(abs(J_old), 1e-300)

    def final_gains(self, cur: RolloutResult, gains: Gains, mu: float, dmu: float) -> Gains:
        """The gains recomputed at the returned trajectory (options.final_gains): those of the last
        sweep belong to the nominal before the last accepted step. Not counted as an iteration."""
        D = self.derivatives(cur.X, cur.controls)
        lf_x, lf_xx = self.terminal(cur.X[self.problem.N])
        while mu <= self.options.mu_max:
            try:
                return self.backward(D, lf_x, lf_xx, cur.X, cur.controls, mu).gains
            except BackwardFailure:
                mu, dmu = self._increase(mu, dmu)
        return gains

    def solve(self, U_init=None, *, x0=None, mu: float | None = None, mu_factor: float = 1.0,
              max_iterations: int | None = None, budget: bool = True, second_order: bool | None = None,
              initial: RolloutResult | None = None) -> SolveResult:
        """Run DDP from x0 (default: the problem's) and U_init (N, nu) (V in squash mode; default
        zeros). ``mu``/``mu_factor`` carry the regularization over from a previous solve.
        ``budget=False`` ignores options.time_budget_s for this solve (e.g. an MPC's first plan,
        computed before the robot moves). ``second_order`` (None: options.second_order) picks this
        solve's method: full DDP (True) or iLQR (False), e.g. an MPC's iLQR replans after a full-DDP
        cold plan (MPCOptions.ilqr_replans); the same iterates as a solver built with that option.
        ``initial``: the rollout of U_init from x0 with this solver's problem, already computed (an
        MPC's warm start, ``rollout`` through the previous plan's gains, whose controls are U_init):
        the solve starts from it instead of rolling U_init out again, with the same iterates bit for
        bit; its first state must be x0 and its controls U_init (ValueError otherwise)."""
        if second_order is not None and bool(second_order) != self.options.second_order:
            if self._compiled is not None:
                return self._solve(U_init, x0, mu, mu_factor, max_iterations, budget, bool(second_order), initial)
            before = self.backward.second_order
            self.backward.second_order = bool(second_order)
            try:
                return self._solve(U_init, x0, mu, mu_factor, max_iterations, budget, None, initial)
            finally:
                self.backward.second_order = before
        return self._solve(U_init, x0, mu, mu_factor, max_iterations, budget, None, initial)

    def _check_initial(self, initial: RolloutResult, x0: np.ndarray, U_init: np.ndarray) -> None:
        """solve()'s ``initial`` checked against x0 and U_init (ValueError)."""
        p = self.problem
        if not isinstance(initial, RolloutResult):
            raise ValueError(f"initial must be a RolloutResult (DDPSolver.rollout), got {type(initial).__name__}")
        if initial.X.shape != (p.N + 1, p.nx) or initial.U.shape != (p.N, p.nu) or \
                (initial.V is None) == self.squash:
            raise ValueError("initial is not a rollout of this problem (its shapes or its squash mode differ)")
        if not np.array_equal(initial.X[0], x0) or not np.array_equal(initial.controls, U_init):
            raise ValueError("initial must start at x0 with the controls U_init (the rollout of U_init from x0)")

    def _solve(self, U_init, x0, mu, mu_factor, max_iterations, budget, second_order, initial=None) -> SolveResult:
        """solve(); second_order: the compiled solve's method for this call (None: the options')."""
        p, o = self.problem, self.options
        N, nu = p.N, p.nu
        x0 = p.x0 if x0 is None else as_array("x0", x0, (p.nx,))
        U_init = np.zeros((N, nu)) if U_init is None else as_array("U_init", U_init, (N, nu))
        if initial is not None:
            self._check_initial(initial, x0, U_init)
        max_it = o.max_iterations if max_iterations is None else int(max_iterations)
        if max_it < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_it}")
        if mu is not None and not (math.isfinite(mu) and mu >= 0):
            raise ValueError(f"mu must be finite and >= 0, got {mu}")
        mu = o.mu_init if mu is None else float(mu)
        dmu = float(mu_factor)
        if self._compiled is not None:
            return self._compiled(x0, U_init, mu, dmu, max_it, o.time_budget_s if budget else None, second_order,
                                  initial)
        t_start = time.perf_counter()
        t0 = time.perf_counter()
        if initial is None:
            cur = self.initial_rollout(U_init, x0)
        else:  # (a copy: the solve may return its arrays as the plan's)
            cur = replace(initial, X=initial.X.copy(), U=initial.U.copy(), J=float(initial.J),
                          V=None if initial.V is None else initial.V.copy())
        t_fwd = time.perf_counter() - t0
        if not cur.finite:
            raise NonFiniteRolloutError("the initial rollout from x0 with U_init is not finite")
        J0 = cur.J
        t_bwd = 0.0
        history: list[IterationRecord] = []
        gains = Gains(self._zeros_k.copy(), self._zeros_K.copy())
        D = None
        stop = StopReason.MAX_ITERATIONS
        it = 0
        while it < max_it:
            it += 1
            if budget and o.time_budget_s is not None and time.perf_counter() - t_start > o.time_budget_s:
                stop = StopReason.TIME_BUDGET
                break
            tb = time.perf_counter()
            if D is None:
                D = self.derivatives(cur.X, cur.controls)
                lf_x, lf_xx = self.terminal(cur.X[N])
            back, mu, dmu, failures = self.backward_pass(D, lf_x, lf_xx, cur, mu, dmu)
            t_b = time.perf_counter() - tb
            t_bwd += t_b
            if back is None:
                stop = StopReason.MAX_REGULARIZATION
                history.append(IterationRecord(it, cur.J, mu, 0.0, 0.0, 0.0, False, failures, 0, t_b, 0.0))
                break
            gains = back.gains
            if self.small_feedforward(gains, cur.controls):
                stop = StopReason.SMALL_FEEDFORWARD
                history.append(IterationRecord(it, cur.J, mu, 0.0, back.expected_reduction(1.0), 0.0, False,
                                               failures, back.n_clamped, t_b, 0.0))
                break
            tf = time.perf_counter()
            accepted, alpha, expected, actual = self.line_search(x0, cur, back)
            t_f = time.perf_counter() - tf
            t_fwd += t_f
            if accepted is not None:
                J_old, cur, D = cur.J, accepted, None
                history.append(IterationRecord(it, cur.J, mu, alpha, expected, actual, True, failures,
                                               back.n_clamped, t_b, t_f))
                mu, dmu = self._decrease(mu, dmu)
                if o.verbose:
                    print(f"iter {it:3d}  J {cur.J:.6e}  dJ {actual:.3e}  exp {expected:.3e}  alpha {alpha:.4f}  "
                          f"mu {history[-1].mu:.2e}  clamped {back.n_clamped}")
                if self.converged(J_old, cur.J):
                    stop = StopReason.COST_CONVERGED
                    break
                continue
            history.append(IterationRecord(it, cur.J, mu, 0.0, 0.0, 0.0, False, failures,
                                           back.n_clamped, t_b, t_f))
            mu, dmu = self._increase(mu, dmu)
            if o.verbose:
                print(f"iter {it:3d}  line search failed; mu -> {mu:.2e}")
            if o.stop_on_line_search_failure:
                stop = StopReason.ALPHA_MIN
                break
            if mu > o.mu_max:
                stop = StopReason.MAX_REGULARIZATION
                break
        if D is None and o.final_gains:
            tb = time.perf_counter()
            gains = self.final_gains(cur, gains, mu, dmu)
            t_bwd += time.perf_counter() - tb
        return SolveResult(cur.X, cur.U, cur.V, gains, cur.J, J0, it, stop, min(mu, o.mu_max), dmu,
                           tuple(history), time.perf_counter() - t_start, t_bwd, t_fwd)
