"""The 2R planar arm in the vertical plane (paper eq. 4.1, Table 4.1) in CasADi SX.

    M(q) qdd + B qd + c(q, qd) + e(q) = S u

State x = [q1, q2, qd1, qd2] (rad, rad/s); q1 is the shoulder angle from hanging down, q2 the
elbow angle relative to link 1. The physical parameters are a runtime input vector ``p`` (order
``PARAM_NAMES``) so that a model-mismatch study needs no rebuild.

Erratum applied: the first row of the Coriolis vector is ``-a2 s2 qd2 (qd2 + 2 qd1)`` (the paper
prints it without the minus sign; with that sign the energy of the unforced, undamped arm is not
conserved).
"""
from __future__ import annotations

from enum import Enum

import casadi as ca

NX = 4
#: Order of the physical parameter vector p (SI units).
PARAM_NAMES = ("g", "m1", "m2", "l1", "l2", "d1", "d2", "I1", "I2", "b1", "b2")
NP = len(PARAM_NAMES)


class Robot(str, Enum):
    """Actuation variant: which joints receive the input u (nu entries)."""

    PENDUBOT = "pendubot"  # torque on joint 1 (shoulder), nu = 1
    ACROBOT = "acrobot"  # torque on joint 2 (elbow), nu = 1
    FULL = "full"  # both joints, nu = 2 (exercises the general box-QP)
    LINEAR = "linear"  # the pendubot linearised about upright (an LQ test problem), nu = 1


class Integrator(str, Enum):
    EULER = "euler"  # x+ = x + T f(x, u)  (eq. 2.1, the paper's)
    RK4 = "rk4"  # classical Runge-Kutta 4, control held over the step


def nu_of(robot: Robot) -> int:
    return 2 if robot is Robot.FULL else 1


def actuation_matrix(robot: Robot) -> ca.DM:
    """(2, nu) matrix mapping the input u to the joint torques."""
    if robot in (Robot.PENDUBOT, Robot.LINEAR):
        return ca.DM([[1.0], [0.0]])
    if robot is Robot.ACROBOT:
        return ca.DM([[0.0], [1.0]])
    return ca.DM.eye(2)


def _unpack(p):
    return {name: p[i] for i, name in enumerate(PARAM_NAMES)}


def dynamics_terms(q, qd, p):
    """M (2x2), c (2,), e (2,), B (2x2) of eq. 4.1 as SX expressions."""
    P = _unpack(p)
    m1, m2, l1, d1, d2, I1, I2, g = (P[k] for k in ("m1", "m2", "l1", "d1", "d2", "I1", "I2", "g"))
    a1 = I1 + m1 * d1**2 + I2 + m2 * (l1**2 + d2**2)
    a2 = m2 * l1 * d2
    a3 = I2 + m2 * d2**2
    a4 = g * (m1 * d1 + m2 * l1)
    a5 = g * m2 * d2
    s1, s2, c2 = ca.sin(q[0]), ca.sin(q[1]), ca.cos(q[1])
    s12 = ca.sin(q[0] + q[1])
    M = ca.vertcat(ca.horzcat(a1 + 2 * a2 * c2, a3 + a2 * c2), ca.horzcat(a3 + a2 * c2, a3))
    c = ca.vertcat(-a2 * s2 * qd[1] * (qd[1] + 2 * qd[0]), a2 * s2 * qd[0] ** 2)  # erratum: minus sign
    e = ca.vertcat(a4 * s1 + a5 * s12, a5 * s12)
    B = ca.diag(ca.vertcat(P["b1"], P["b2"]))
    return M, c, e, B


def continuous_dynamics(x, tau, p):
    """f(x, tau) of section 4.3.1 with joint torques tau (2,)."""
    q, qd = x[0:2], x[2:4]
    M, c, e, B = dynamics_terms(q, qd, p)
    # M is 2x2 SPD: solve explicitly (closed-form inverse keeps the expression graph small).
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    Minv = ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / det
    qdd = Minv @ (tau - B @ qd - c - e)
    return ca.vertcat(qd, qdd)


def energy(x, p):
    """Total mechanical energy (J): kinetic 1/2 qd'M qd plus potential (zero at the pivot height)."""
    q, qd = x[0:2], x[2:4]
    M, _, _, _ = dynamics_terms(q, qd, p)
    P = _unpack(p)
    pot = -P["g"] * (P["m1"] * P["d1"] * ca.cos(q[0]) + P["m2"] * (P["l1"] * ca.cos(q[0]) + P["d2"] * ca.cos(q[0] + q[1])))
    return 0.5 * ca.dot(qd, M @ qd) + pot


X_UP = ca.DM([ca.pi, 0.0, 0.0, 0.0])


def linearised_dynamics(x, tau, p):
    """A (x - x_up) + B tau: f linearised about the upright equilibrium (exactly affine)."""
    xs = ca.SX.sym("xs", NX)
    ts = ca.SX.sym("ts", 2)
    fx = ca.Function("f_lin", [xs, ts, p_sym := ca.SX.sym("ps", NP)],
                     [ca.jacobian(continuous_dynamics(xs, ts, p_sym), xs),
                      ca.jacobian(continuous_dynamics(xs, ts, p_sym), ts)])
    A, B = fx(X_UP, ca.DM.zeros(2), p)
    return A @ (x - X_UP) + B @ tau


def discrete_step(x, u, p, dt, robot: Robot, integrator: Integrator):
    """x+ = F(x, u): one step of length dt (s) with u held constant."""
    tau = actuation_matrix(robot) @ u
    f = lambda xx: continuous_dynamics(xx, tau, p)  # noqa: E731
    if robot is Robot.LINEAR:
        f = lambda xx: linearised_dynamics(xx, tau, p)  # noqa: E731
    if integrator is Integrator.EULER:
        return x + dt * f(x)
    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def squash(v, u_min, u_max):
    """S(v) of eq. 3.2, componentwise, mapping R onto (u_min, u_max)."""
    half = (u_max - u_min) / 2
    return half * ca.tanh(v / half) + (u_max + u_min) / 2
