"""Backward sweep (Algorithm 1): the Q expansion (eqs. 2.7-2.11), Levenberg-Marquardt
regularization (2.19), gains (2.13-2.14, or 3.3-3.4 for the box-QP mode) and the value update.

Value update in the general form, valid for any k (also a clamped one; eqs. 2.15-2.16 hold only
for the unconstrained minimiser):
    V_x  = Q_x + K'Q_uu k + K'Q_u + Q_ux'k
    V_xx = Q_xx + K'Q_uu K + K'Q_ux + Q_ux'K      (symmetrised)
with the unregularised Q_uu. The expected cost change of a step alpha is
    dJ(alpha) = alpha d1 + alpha^2 d2,  d1 = sum k'(l_u + F_u'lam'),  d2 = sum 1/2 k'Q_uu k,
where lam is the first-order adjoint of the closed-loop policy, lam = l_x + F_x'lam' + K'(l_u + F_u'lam'),
lam_N = l_f,x. This makes d1 the exact derivative dJ/dalpha at alpha = 0 of the (unclamped) forward
sweep. Tassa's d1 = sum k'Q_u uses V_x instead of lam; the two agree when mu = 0 and nothing is
clamped, but with mu > 0 the V_x of the general update is not the closed-loop gradient, and that
d1 was measured 6 % off the true slope on a regularised acrobot sweep.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .boxqp import BoxQPError, BoxQPSolver
from .model import HorizonDerivatives
from .problem import Problem
from .types import InputMode


class BackwardFailure(Exception):
    """Q_uu + mu I (or its free block) is not positive definite, or the box QP failed, at a knot:
    the caller increases mu and redoes the sweep."""

    def __init__(self, knot: int, why: str):
        super().__init__(f"backward sweep failed at knot {knot}: {why}")
        self.knot = knot
        self.why = why


@dataclass(frozen=True)
class Gains:
    """Feedforward k (N, nu) and feedback K (N, nu, nx) of the policy delta_u = k + K delta_x (2.12)."""

    k: np.ndarray
    K: np.ndarray


@dataclass(frozen=True)
class BackwardResult:
    gains: Gains
    d1: float  # dJ/dalpha at 0: sum_i k'(l_u + F_u'lam')
    d2: float  # sum_i 1/2 k'Q_uu k
    n_clamped: int  # knots with at least one clamped input (box-QP mode)
    qp_solves: int  # ProxSuite solves actually run (box-QP mode; interior knots skip the QP)
    Q_u: np.ndarray  # (N, nu) per knot, for diagnostics and tests
    Q_uu_reg: np.ndarray  # (N, nu, nu) Q_uu + mu I as used for the gains
    Q_ux: np.ndarray  # (N, nu, nx)

    def expected_reduction(self, alpha: float) -> float:
        """Predicted decrease of J for step alpha: -(alpha d1 + alpha^2 d2)."""
        return -(alpha * self.d1 + alpha**2 * self.d2)


class BackwardSweep:
    """Preallocated backward sweep for one problem and input mode."""

    def __init__(self, problem: Problem, mode: InputMode, second_order: bool, qp_eps_abs: float = 1e-10):
        self.problem = problem
        self.mode = mode
        self.second_order = second_order
        self.N, self.nu, self.nx = problem.N, problem.nu, problem.nx
        lib = problem.model.library
        self._hess = lib.function("knot_hess_sq" if mode is InputMode.SQUASH else "knot_hess")
        b = self._hess.inp
        b["p"][:] = problem.params.vector()
        b["dt"][:] = problem.dt
        if mode is InputMode.SQUASH:
            b["u_min"][:] = problem.bounds.u_min
            b["u_max"][:] = problem.bounds.u_max
        self._qp = BoxQPSolver(self.nu, eps_abs=qp_eps_abs) if mode is InputMode.BOXQP else None
        self._eye = np.eye(self.nu)

    def set_params(self, problem: Problem) -> None:
        """Adopt ``problem.params`` (same problem otherwise): the model's physical parameters."""
        self._hess.inp["p"][:] = problem.params.vector()
        self.problem = problem

    def second_order_terms(self, x, u, lam):
        """Hessians of lam'F at (x, u): H_xx (nx, nx), H_uu (nu, nu), H_ux (nu, nx)."""
        b = self._hess.inp
        b["x"][:] = x
        b["v" if "v" in b else "u"][:] = u
        b["lam"][:] = lam
        self._hess.run()
        o = self._hess.out
        nu, NX = self.nu, self.nx
        return (o["H_xx"].reshape(NX, NX).T, o["H_uu"].reshape(nu, nu).T, o["H_ux"].reshape(NX, nu).T)

    def __call__(self, D: HorizonDerivatives, lf_x: np.ndarray, lf_xx: np.ndarray, X: np.ndarray,
                 U: np.ndarray, mu: float) -> BackwardResult:
        """D: derivatives at the nominal (X (N+1, nx), U (N, nu)); lf_x, lf_xx of the terminal cost
        at X[N]; mu >= 0 the regularization of eq. 2.19. Raises BackwardFailure."""
        N, nu = self.N, self.nu
        k_all = np.zeros((N, nu))
        K_all = np.zeros((N, nu, self.nx))
        Qu_all = np.zeros((N, nu))
        Quu_all = np.zeros((N, nu, nu))
        Qux_all = np.zeros((N, nu, self.nx))
        Vx = lf_x.copy()  # eq. 2.3
        lam = lf_x.copy()
        Vxx = lf_xx.copy()
        d1 = d2 = 0.0
        n_clamped = qp_solves = 0
        boxqp = self.mode is InputMode.BOXQP
        if boxqp:
            lo_all = self.problem.bounds.u_min - U
            hi_all = self.problem.bounds.u_max - U
        k_prev = None
        for i in range(N - 1, -1, -1):
            Fx, Fu = D.F_x[i], D.F_u[i]
            Qx = D.l_x[i] + Fx.T @ Vx  # (2.7)
            Qu = D.l_u[i] + Fu.T @ Vx  # (2.8)
            VxxFx = Vxx @ Fx
            Qxx = D.l_xx[i] + Fx.T @ VxxFx  # (2.9)
            Quu = D.l_uu[i] + Fu.T @ Vxx @ Fu  # (2.10)
            Qux = D.l_ux[i] + Fu.T @ VxxFx  # (2.11), transposed
            if self.second_order:
                H_xx, H_uu, H_ux = self.second_order_terms(X[i], U[i], Vx)
                Qxx = Qxx + H_xx
                Quu = Quu + H_uu
                Qux = Qux + H_ux
            Quu_reg = Quu + mu * self._eye  # (2.19)
            # unconstrained gains (2.13, 2.14) by Cholesky; a failure means "increase mu"
            if nu == 1:
                q = Quu_reg[0, 0]
                if not q > 0:  # also catches NaN
                    raise BackwardFailure(i, f"Q_uu + mu I = {q:.3g} is not positive")
                kk = -Qu / q
                KK = -Qux / q
            else:
                try:
                    L = np.linalg.cholesky(Quu_reg)
                except np.linalg.LinAlgError as exc:
                    raise BackwardFailure(i, "Q_uu + mu I is not positive definite") from exc
                sol = np.linalg.solve(L.T, np.linalg.solve(L, np.column_stack([Qu, Qux])))
                kk = -sol[:, 0]
                KK = -sol[:, 1:]
            if boxqp and not ((kk > lo_all[i]).all() and (kk < hi_all[i]).all()):
                # the unconstrained minimiser leaves the box: solve the QP (3.3) with ProxSuite,
                # warm-started from the neighbouring knot; gains on the free subspace (3.4).
                # (Inside the box it is the QP's exact solution and nothing is clamped.)
                try:
                    res = self._qp.solve(Quu_reg, Qu, lo_all[i], hi_all[i], warm_start=k_prev)
                    kk = res.delta
                    KK = self._qp.free_block_gain(Quu_reg, Qux, res.free)
                except BoxQPError as exc:  # includes NotPositiveDefiniteError
                    raise BackwardFailure(i, str(exc)) from exc
                qp_solves += res.used_qp
                n_clamped += not res.free.all()
            k_prev = kk
            QuuK = Quu @ KK
            Vx = Qx + KK.T @ (Quu @ kk) + KK.T @ Qu + Qux.T @ kk
            Vxx = Qxx + KK.T @ QuuK + KK.T @ Qux + Qux.T @ KK
            Vxx = 0.5 * (Vxx + Vxx.T)
            Qu_lin = D.l_u[i] + Fu.T @ lam
            lam = D.l_x[i] + Fx.T @ lam + KK.T @ Qu_lin
            d1 += float(kk @ Qu_lin)
            d2 += 0.5 * float(kk @ Quu @ kk)
            k_all[i] = kk
            K_all[i] = KK
            Qu_all[i] = Qu
            Quu_all[i] = Quu_reg
            Qux_all[i] = Qux
        if not (np.isfinite(k_all).all() and np.isfinite(K_all).all()):
            raise BackwardFailure(0, "non-finite gains")
        return BackwardResult(Gains(k_all, K_all), d1, d2, n_clamped, qp_solves, Qu_all, Quu_all, Qux_all)
