"""Equations of motion of a planar mechanism from its Lagrangian, by CasADi differentiation.

    qdd = M^-1 (Q - (d/dq dT/dqd) qd + dT/dq - dV/dq),   M = d^2 T / dqd^2

T(q, qd) kinetic and V(q) potential energy (SX), Q(q, qd, u) generalised forces (damping, inputs).
Used by the shipped cart models; the arm keeps its closed-form eq. 4.1.
"""
from __future__ import annotations

import casadi as ca


def planar_body_energy(m, I, pos, q, qd, phi_dot):
    """Kinetic energy of a rigid body of mass m and inertia I (about its centre of mass) whose
    centre is at pos (2,) SX of q and whose angular velocity is phi_dot."""
    v = ca.jtimes(pos, q, qd)
    return 0.5 * m * ca.dot(v, v) + 0.5 * I * phi_dot**2


def lagrange_xdot(q, qd, T, V, Q):
    """xdot = [qd; qdd] of the Euler-Lagrange equations for the given T, V and forces Q."""
    M = ca.hessian(T, qd)[0]
    dT_dqd = ca.gradient(T, qd)
    rhs = Q - ca.jacobian(dT_dqd, q) @ qd + ca.gradient(T, q) - ca.gradient(V, q)
    return ca.vertcat(qd, ca.solve(M, rhs))


def lagrange_function(name: str, terms, nx: int, nu: int, np_: int):
    """(dynamics, energy) of a mechanism given ``terms(x, u, p) -> (q, qd, T, V, Q)``: CasADi
    Functions built once on fresh symbols (differentiation needs purely symbolic q, qd) and
    called with any SX arguments (the RK4 stages pass expressions); calling inlines them."""
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", np_)
    q, qd, T, V, Q = terms(x, u, p)
    f = ca.Function(f"{name}_xdot", [x, u, p], [lagrange_xdot(q, qd, T, V, Q)])
    e = ca.Function(f"{name}_energy", [x, p], [T + V])
    return (lambda xx, uu, pp: f(xx, uu, pp)), (lambda xx, pp: e(xx, pp))
