"""Forward sweep (Algorithm 2): roll the policy u = ubar + alpha k + K (x - xbar) out over the
horizon, with naive clamping (eq. 3.1; +-inf bounds for no constraint) or squashing (eq. 3.2).

One generated call (``rollout_N`` / ``rollout_sq_N``, CasADi mapaccum) when N was compiled,
otherwise a per-knot loop over ``fwd_step`` / ``fwd_step_sq`` (same C, same result).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .problem import Problem


class NonFiniteRolloutError(ValueError):
    """The initial rollout (x0 with U_init) is not finite."""


@dataclass(frozen=True)
class RolloutResult:
    """X (N+1, nx) states; U (N, nu) controls applied to the model; V (N, nu) the unsquashed
    controls (squash mode, else None); J total cost (eq. 2.2; on V in squash mode)."""

    X: np.ndarray
    U: np.ndarray
    V: np.ndarray | None
    J: float

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.J) and np.isfinite(self.X).all() and np.isfinite(self.U).all())

    @property
    def controls(self) -> np.ndarray:
        """The decision variable of the solver: V in squash mode, else U."""
        return self.U if self.V is None else self.V


class Rollout:
    """Preallocated forward sweep for one problem. ``u_min``/``u_max`` are what the forward
    sweep clamps to (or squashes into): +-inf for the unconstrained mode."""

    def __init__(self, problem: Problem, u_min: np.ndarray, u_max: np.ndarray, squash: bool):
        self.problem = problem
        self.squash = squash
        self.N, self.nu = problem.N, problem.nu
        model = problem.model
        name = f"rollout_sq_{self.N}" if squash else f"rollout_{self.N}"
        Ps = problem.stage_weights()
        w = problem.weights
        if model.library.has(name):
            self._fn = model.library.function(name)
            b = self._fn.inp
            b["P"][:] = Ps.transpose(0, 2, 1).ravel()
            b["P_N"][:] = w.P_N.ravel(order="F")
            self._step = None
        else:
            self._fn = None
            self._step = model.library.function("fwd_step_sq" if squash else "fwd_step")
            b = self._step.inp
            self._Ps = Ps
            self._term = model.library.function("terminal")
            self._term.inp["x_ref"][:] = w.x_ref
            self._term.inp["P_N"][:] = w.P_N.ravel(order="F")
        b["p"][:] = problem.params.vector()
        b["dt"][:] = problem.dt
        b["x_ref"][:] = w.x_ref
        b["R"][:] = w.R.ravel(order="F")
        b["u_ref"][:] = problem.control_reference(squash)
        b["u_min"][:] = u_min
        b["u_max"][:] = u_max
        self.nx = problem.nx
        sb = problem.state_bounds
        for fn in (self._fn, self._step, None if self._fn is not None else self._term):
            if fn is not None:
                fn.inp["x_min"][:] = sb.x_min
                fn.inp["x_max"][:] = sb.x_max
        g_on, h_on = problem.switches
        if self._fn is not None:
            self._fn.inp["g_on"][:] = g_on
            self._fn.inp["h_on"][:] = h_on
        else:
            self._step.inp["g_on"][:] = g_on
            self._term.inp["h_on"][:] = h_on
            self._term.inp["p"][:] = problem.params.vector()
        zeros = np.zeros((self.N + 1, self.nx))
        self.set_multipliers(zeros, zeros, 1.0, np.zeros((self.N, problem.model.ng)), np.zeros(problem.model.nh))

    def set_multipliers(self, Y_lo: np.ndarray, Y_hi: np.ndarray, rho: float, Y_g: np.ndarray,
                        y_h: np.ndarray) -> None:
        """The state bounds' multipliers (N+1, nx) (knot N: the terminal cost's), the model's
        inequalities' Y_g (N, ng), y_h (nh,), and the penalty rho > 0 (validated by the caller)."""
        if self._fn is not None:
            b = self._fn.inp
            b["MULT_LO"][:] = Y_lo.ravel()
            b["MULT_HI"][:] = Y_hi.ravel()
            b["rho"][0] = rho
            b["MULT_G"][:] = Y_g.ravel()
            b["mult_h"][:] = y_h
        else:
            self._Y = (np.array(Y_lo, dtype=float), np.array(Y_hi, dtype=float), np.array(Y_g, dtype=float))
            self._step.inp["rho"][0] = rho
            self._term.inp["mult_lo"][:] = Y_lo[self.N]
            self._term.inp["mult_hi"][:] = Y_hi[self.N]
            self._term.inp["rho"][0] = rho
            self._term.inp["mult_h"][:] = y_h

    def set_params(self, problem: Problem) -> None:
        """Adopt ``problem.params`` (same problem otherwise): the model's physical parameters."""
        fn = self._fn if self._fn is not None else self._step
        fn.inp["p"][:] = problem.params.vector()
        if self._fn is None:
            self._term.inp["p"][:] = problem.params.vector()
        self.problem = problem

    def set_stage_weights(self, problem: Problem) -> None:
        """Adopt ``problem.stage_weights()`` (same problem otherwise)."""
        Ps = problem.stage_weights()
        if self._fn is not None:
            self._fn.inp["P"][:] = Ps.transpose(0, 2, 1).ravel()
        else:
            self._Ps = Ps
        self.problem = problem

    def __call__(self, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, k: np.ndarray,
                 K: np.ndarray, alpha: float) -> RolloutResult:
        """x0 (nx,), Xbar (N+1, nx), Ubar (N, nu) (V in squash mode), k (N, nu), K (N, nu, nx)."""
        N, nu = self.N, self.nu
        if self._fn is not None:
            b = self._fn.inp
            b["x0"][:] = x0
            b["Xbar"][:] = Xbar.ravel()
            b["Ubar"][:] = Ubar.ravel()
            b["k"][:] = k.ravel()
            b["K"][:] = K.transpose(0, 2, 1).ravel()
            b["alpha"][0] = alpha
            self._fn.run()
            o = self._fn.out
            X = o["X"].reshape(N + 1, self.nx).copy()
            V = o["V"].reshape(N, nu).copy() if self.squash else None
            return RolloutResult(X, o["U"].reshape(N, nu).copy(), V, float(o["J"][0]))
        return self._loop(x0, Xbar, Ubar, k, K, alpha)

    def _loop(self, x0, Xbar, Ubar, k, K, alpha) -> RolloutResult:
        N, nu = self.N, self.nu
        X = np.empty((N + 1, self.nx))
        U = np.empty((N, nu))
        V = np.empty((N, nu)) if self.squash else None
        X[0] = x0
        J = 0.0
        b, o = self._step.inp, self._step.out
        b["alpha"][0] = alpha
        for i in range(N):
            b["x"][:] = X[i]
            b["xbar"][:] = Xbar[i]
            b["ubar"][:] = Ubar[i]
            b["k"][:] = k[i]
            b["K"][:] = K[i].ravel(order="F")
            b["P"][:] = self._Ps[i].ravel(order="F")
            b["mult_lo"][:] = self._Y[0][i]
            b["mult_hi"][:] = self._Y[1][i]
            b["mult_g"][:] = self._Y[2][i]
            self._step.run()
            X[i + 1] = o["x_next"]
            U[i] = o["u"]
            if self.squash:
                V[i] = o["v"]
            J += o["l"][0]
        self._term.inp["x"][:] = X[N]
        self._term.run()
        return RolloutResult(X, U, V, float(J + self._term.out["l_f"][0]))
