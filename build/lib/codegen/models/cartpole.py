"""Cart-pole: a pole on a pivot on a cart driven by a horizontal force (nx = 4, nu = 1).

State x = [p, th, pd, thd] (m, rad, m/s, rad/s): cart position (+ right) and pole angle from
hanging down (counter-clockwise), pole centre of mass at (p + lc sin th, -lc cos th). Input: the
force on the cart (N). Swing-up from hanging at rest to upright (th = pi) at the start position;
the cart's travel is penalised in the stage cost.
"""
from __future__ import annotations

import math

import casadi as ca

from ..spec import Control, ModelSpec, Param, State, Task
from .lagrange import lagrange_function, planar_body_energy

PARAMS = (Param("g", 9.81, "m/s^2"), Param("mc", 1.0, "kg"), Param("mp", 0.3, "kg"), Param("lc", 0.25, "m"),
          Param("Ip", 0.3 * 0.5**2 / 12, "kg m^2"), Param("bc", 0.0, "N s/m"), Param("bp", 0.0, "N m s/rad"))


def _terms(x, u, p):
    g, mc, mp, lc, Ip, bc, bp = (p[i] for i in range(7))
    q, qd = x[0:2], x[2:4]
    com = ca.vertcat(q[0] + lc * ca.sin(q[1]), -lc * ca.cos(q[1]))
    T = 0.5 * mc * qd[0] ** 2 + planar_body_energy(mp, Ip, com, q, qd, qd[1])
    V = mp * g * com[1]
    Q = ca.vertcat(u[0] - bc * qd[0], -bp * qd[1])
    return q, qd, T, V, Q


dynamics, energy = lagrange_function("cartpole", _terms, 4, 1, 7)


def kinematics(x, p):
    """Cart and pole tip (2, 2), the pole drawn 2 lc long."""
    tip = (x[0] + 2 * p[3] * ca.sin(x[1]), -2 * p[3] * ca.cos(x[1]))
    return ca.vertcat(ca.horzcat(x[0], tip[0]), ca.horzcat(0, tip[1]))


SPEC = ModelSpec(
    name="cartpole",
    states=(State("p", "m"), State("th", "rad", angle=True), State("pd", "m/s"), State("thd", "rad/s")),
    controls=(Control("F", "N"),),
    params=PARAMS,
    dynamics=dynamics,
    energy=energy,
    kinematics=kinematics,
    actuation=((1.0,), (0.0,)),
    description="cart-pole, force on the cart, swing-up of the pole from hanging",
    task=Task(x0=(0.0, 0.0, 0.0, 0.0), target=(0.0, math.pi, 0.0, 0.0), u_max=(10.0,),
              P=(1.0, 0.01, 0.0, 0.0), R=(1e-2,), P_N=(100.0, 100.0, 10.0, 10.0),
              success_tol=(0.3, 0.1, 0.5, 0.5), horizon=200, duration=5.0,
              hold_P=(1.0, 1.0, 0.3, 0.3), hold_enter=(0.3, 0.2, 1.0, 1.0), hold_exit=(0.6, 0.4, 2.0, 2.0)),
    source=__file__,
)
