"""Forward sweep (Algorithm 2): roll the policy u = ubar + alpha k + K (x - xbar) out over the
horizon, with naive clamping (eq. 3.1; +-inf bounds for no constraint) or squashing (eq. 3.2).

One generated call (``rollout_N`` / ``rollout_sq_N``, CasADi mapaccum) when N was compiled,
otherwise a per-knot loop over ``fwd_step`` / ``fwd_step_sq`` (same C, same result).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .problem import Problem
from .types import NX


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
            b = self._fn.in_buffers
            # inputs: x0, Xbar, Ubar, k, K, alpha, p, dt, x_ref, P, R, P_N, u_min, u_max
            b[6][:] = problem.params.vector()
            b[7][:] = problem.dt
            b[8][:] = w.x_ref
            b[9][:] = Ps.transpose(0, 2, 1).ravel()
            b[10][:] = w.R.ravel(order="F")
            b[11][:] = w.P_N.ravel(order="F")
            b[12][:] = u_min
            b[13][:] = u_max
            self._step = None
        else:
            self._fn = None
            self._step = model.library.function("fwd_step_sq" if squash else "fwd_step")
            b = self._step.in_buffers
            b[6][:] = problem.params.vector()
            b[7][:] = problem.dt
            b[8][:] = w.x_ref
            b[10][:] = w.R.ravel(order="F")
            b[11][:] = u_min
            b[12][:] = u_max
            self._Ps = Ps
            self._term = model.library.function("terminal")
            self._term.in_buffers[1][:] = w.x_ref
            self._term.in_buffers[2][:] = w.P_N.ravel(order="F")

    def set_params(self, problem: Problem) -> None:
        """Adopt ``problem.params`` (same problem otherwise): the model's physical parameters."""
        fn = self._fn if self._fn is not None else self._step
        fn.in_buffers[6][:] = problem.params.vector()
        self.problem = problem

    def set_stage_weights(self, problem: Problem) -> None:
        """Adopt ``problem.stage_weights()`` (same problem otherwise)."""
        Ps = problem.stage_weights()
        if self._fn is not None:
            self._fn.in_buffers[9][:] = Ps.transpose(0, 2, 1).ravel()
        else:
            self._Ps = Ps
        self.problem = problem

    def __call__(self, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, k: np.ndarray,
                 K: np.ndarray, alpha: float) -> RolloutResult:
        """x0 (nx,), Xbar (N+1, nx), Ubar (N, nu) (V in squash mode), k (N, nu), K (N, nu, nx)."""
        N, nu = self.N, self.nu
        if self._fn is not None:
            b = self._fn.in_buffers
            b[0][:] = x0
            b[1][:] = Xbar.ravel()
            b[2][:] = Ubar.ravel()
            b[3][:] = k.ravel()
            b[4][:] = K.transpose(0, 2, 1).ravel()
            b[5][0] = alpha
            self._fn.run()
            o = self._fn.out_buffers
            X = o[0].reshape(N + 1, NX).copy()
            if self.squash:
                return RolloutResult(X, o[2].reshape(N, nu).copy(), o[1].reshape(N, nu).copy(), float(o[3][0]))
            return RolloutResult(X, o[1].reshape(N, nu).copy(), None, float(o[2][0]))
        return self._loop(x0, Xbar, Ubar, k, K, alpha)

    def _loop(self, x0, Xbar, Ubar, k, K, alpha) -> RolloutResult:
        N, nu = self.N, self.nu
        X = np.empty((N + 1, NX))
        U = np.empty((N, nu))
        V = np.empty((N, nu)) if self.squash else None
        X[0] = x0
        J = 0.0
        b, o = self._step.in_buffers, self._step.out_buffers
        b[5][0] = alpha
        for i in range(N):
            b[0][:] = X[i]
            b[1][:] = Xbar[i]
            b[2][:] = Ubar[i]
            b[3][:] = k[i]
            b[4][:] = K[i].ravel(order="F")
            b[9][:] = self._Ps[i].ravel(order="F")
            self._step.run()
            X[i + 1] = o[0]
            if self.squash:
                V[i], U[i] = o[1], o[2]
                J += o[3][0]
            else:
                U[i] = o[1]
                J += o[2][0]
        self._term.in_buffers[0][:] = X[N]
        self._term.run()
        return RolloutResult(X, U, V, float(J + self._term.out_buffers[0][0]))
