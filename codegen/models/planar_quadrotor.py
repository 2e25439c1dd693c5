"""Planar quadrotor: a rigid body in the vertical plane lifted by two rotors (nx = 6, nu = 2).

State x = [y, z, th, yd, zd, thd] (m, m, rad, m/s, m/s, rad/s): horizontal and vertical position of
the centre of mass (z up) and the roll angle (counter-clockwise, 0 level). Inputs: the thrusts
T1 (left rotor, at -r along the body axis) and T2 (right rotor, at +r) in N, each pushing along the
body's up axis:

    m ydd = -(T1 + T2) sin th,   m zdd = (T1 + T2) cos th - m g,   I thdd = r (T2 - T1).

A rotor only pushes: the control box is 0 <= T_i <= T_max (a box that does not contain zero in its
interior), and the cost pulls toward the hover thrust m g / 2 per rotor (the task's u_ref), not
toward zero. The task: fly 2 m sideways at 1 m height and stop, level. Its own inequalities (off by
default): a disc obstacle on the way (path) and a slow arrival (terminal).
"""
from __future__ import annotations

import casadi as ca

from ..spec import Constraint, Control, ModelSpec, Param, State, Task

PARAMS = (Param("g", 9.81, "m/s^2"), Param("m", 0.5, "kg"), Param("I", 2.5e-3, "kg m^2"), Param("r", 0.15, "m"),
          # the model's own inequalities' coefficients (changed at run time without a rebuild):
          # a disc obstacle of radius r_obs at (y_obs, z_obs), the largest speed at the end v_final
          Param("y_obs", 0.0, "m"), Param("z_obs", 1.0, "m"), Param("r_obs", 0.3, "m"), Param("v_final", 0.1, "m/s"))
HOVER = 9.81 * 0.5 / 2  # N per rotor at the default parameters
T_MAX = 5.0  # N per rotor (thrust-to-weight about 2)


def dynamics(x, u, p):
    g, m, I, r = (p[i] for i in range(4))
    th = x[2]
    thrust = u[0] + u[1]
    return ca.vertcat(x[3], x[4], x[5], -thrust * ca.sin(th) / m, thrust * ca.cos(th) / m - g, r * (u[1] - u[0]) / I)


def energy(x, p):
    g, m, I = p[0], p[1], p[2]
    return 0.5 * m * (x[3] ** 2 + x[4] ** 2) + 0.5 * I * x[5] ** 2 + m * g * x[1]


def path_g(x, u, p):
    """The disc obstacle, <= 0 outside it (m^2): r_obs^2 - (y - y_obs)^2 - (z - z_obs)^2."""
    return ca.vertcat(p[6] ** 2 - (x[0] - p[4]) ** 2 - (x[1] - p[5]) ** 2)


def terminal_h(x, p):
    """Arrive slowly (m^2/s^2): yd^2 + zd^2 - v_final^2 <= 0 at the horizon's end."""
    return ca.vertcat(x[3] ** 2 + x[4] ** 2 - p[7] ** 2)


def kinematics(x, p):
    """The two rotors (2, 2): left and right end of the body axis."""
    r, th = p[3], x[2]
    return ca.vertcat(ca.horzcat(x[0] - r * ca.cos(th), x[0] + r * ca.cos(th)),
                      ca.horzcat(x[1] - r * ca.sin(th), x[1] + r * ca.sin(th)))


SPEC = ModelSpec(
    name="planar_quadrotor",
    states=(State("y", "m"), State("z", "m"), State("th", "rad", angle=True), State("yd", "m/s"),
            State("zd", "m/s"), State("thd", "rad/s")),
    controls=(Control("T1", "N"), Control("T2", "N")),
    params=PARAMS,
    dynamics=dynamics,
    energy=energy,
    kinematics=kinematics,
    # both off unless asked for (Problem.constraints_on, [constraints] model, --constraint NAME)
    path_constraints=(Constraint("obstacle", "m^2", enabled=False),),
    path_g=path_g,
    terminal_constraints=(Constraint("final_speed", "m^2/s^2", enabled=False),),
    terminal_h=terminal_h,
    description="planar quadrotor, two thrusts 0 <= T <= T_max, hover as the control reference",
    task=Task(x0=(-1.0, 1.0, 0.0, 0.0, 0.0, 0.0), target=(1.0, 1.0, 0.0, 0.0, 0.0, 0.0), u_max=(T_MAX, T_MAX),
              u_min=(0.0, 0.0), u_ref=(HOVER, HOVER), P=(1.0, 1.0, 0.1, 0.01, 0.01, 0.01), R=(0.1, 0.1),
              P_N=(100.0, 100.0, 10.0, 10.0, 10.0, 10.0), success_tol=(0.05, 0.05, 0.1, 0.2, 0.2, 0.5),
              horizon=200, duration=4.0),
    source=__file__,
)
