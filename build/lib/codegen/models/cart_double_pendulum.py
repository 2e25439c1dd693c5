"""Double inverted pendulum on a cart driven by a horizontal force (nx = 6, nu = 1).

State x = [p, th1, th2, pd, th1d, th2d]: cart position (m, + right), link 1's angle from hanging
down (absolute, counter-clockwise), link 2's angle relative to link 1 (rad), and their rates.
Link 1's centre of mass at (p + lc1 sin th1, -lc1 cos th1), joint 2 at (p + l1 sin th1,
-l1 cos th1), link 2's centre of mass lc2 further along th1 + th2. Input: the force on the cart
(N). Swing-up of both links from hanging at rest to upright (th1 = pi, th2 = 0).
"""
from __future__ import annotations

import math

import casadi as ca

from ..spec import Control, ModelSpec, Param, State, Task
from .lagrange import lagrange_function, planar_body_energy

PARAMS = (Param("g", 9.81, "m/s^2"), Param("mc", 1.0, "kg"), Param("m1", 0.2, "kg"), Param("m2", 0.2, "kg"),
          Param("l1", 0.4, "m"), Param("l2", 0.4, "m"), Param("lc1", 0.2, "m"), Param("lc2", 0.2, "m"),
          Param("I1", 0.2 * 0.4**2 / 12, "kg m^2"), Param("I2", 0.2 * 0.4**2 / 12, "kg m^2"),
          Param("bc", 0.0, "N s/m"), Param("b1", 0.0, "N m s/rad"), Param("b2", 0.0, "N m s/rad"))


def _terms(x, u, p):
    g, mc, m1, m2, l1, l2, lc1, lc2, I1, I2, bc, b1, b2 = (p[i] for i in range(13))
    q, qd = x[0:3], x[3:6]
    a1, a12 = q[1], q[1] + q[2]
    c1 = ca.vertcat(q[0] + lc1 * ca.sin(a1), -lc1 * ca.cos(a1))
    j2 = ca.vertcat(q[0] + l1 * ca.sin(a1), -l1 * ca.cos(a1))
    c2 = j2 + lc2 * ca.vertcat(ca.sin(a12), -ca.cos(a12))
    T = (0.5 * mc * qd[0] ** 2 + planar_body_energy(m1, I1, c1, q, qd, qd[1])
         + planar_body_energy(m2, I2, c2, q, qd, qd[1] + qd[2]))
    V = g * (m1 * c1[1] + m2 * c2[1])
    Q = ca.vertcat(u[0] - bc * qd[0], -b1 * qd[1], -b2 * qd[2])
    return q, qd, T, V, Q


dynamics, energy = lagrange_function("cart_double_pendulum", _terms, 6, 1, 13)


def kinematics(x, p):
    """Cart, joint 2 and tip (2, 3)."""
    l1, l2 = p[4], p[5]
    a1, a12 = x[1], x[1] + x[2]
    jx, jy = x[0] + l1 * ca.sin(a1), -l1 * ca.cos(a1)
    return ca.vertcat(ca.horzcat(x[0], jx, jx + l2 * ca.sin(a12)), ca.horzcat(0, jy, jy - l2 * ca.cos(a12)))


SPEC = ModelSpec(
    name="cart_double_pendulum",
    states=(State("p", "m"), State("th1", "rad", angle=True), State("th2", "rad", angle=True),
            State("pd", "m/s"), State("th1d", "rad/s"), State("th2d", "rad/s")),
    controls=(Control("F", "N"),),
    params=PARAMS,
    dynamics=dynamics,
    energy=energy,
    kinematics=kinematics,
    actuation=((1.0,), (0.0,), (0.0,)),
    description="double inverted pendulum on a cart, force on the cart, swing-up of both links",
    task=Task(x0=(0.0,) * 6, target=(0.0, math.pi, 0.0, 0.0, 0.0, 0.0), u_max=(20.0,),
              P=(1.0, 0.01, 0.01, 0.0, 0.0, 0.0), R=(1e-2,), P_N=(100.0, 100.0, 100.0, 10.0, 10.0, 10.0),
              success_tol=(0.3, 0.1, 0.1, 0.5, 0.5, 0.5), horizon=200, duration=6.0,
              hold_P=(1.0, 1.0, 1.0, 0.3, 0.3, 0.3), hold_enter=(0.3, 0.2, 0.2, 1.0, 1.0, 1.0),
              hold_exit=(0.6, 0.4, 0.4, 2.0, 2.0, 2.0)),
    source=__file__,
)
