"""A user's own model: a torque-limited pendulum swung up from hanging (nx = 2, nu = 1).

    python -m codegen --model examples/pendulum.py
    python -m ddp_runtime swingup --model examples/pendulum.py --out out/pendulum
"""
import math

import casadi as ca

from codegen.spec import Control, ModelSpec, Param, State, Task


def dynamics(x, u, p):
    g, m, l, b = p[0], p[1], p[2], p[3]
    th, thd = x[0], x[1]
    thdd = (u[0] - b * thd - m * g * l * ca.sin(th)) / (m * l**2)
    return ca.vertcat(thd, thdd)


SPEC = ModelSpec(
    name="pendulum",
    states=(State("th", "rad", angle=True), State("thd", "rad/s")),
    controls=(Control("tau", "N m"),),
    params=(Param("g", 9.81, "m/s^2"), Param("m", 1.0, "kg"), Param("l", 0.5, "m"), Param("b", 0.05, "N m s/rad")),
    dynamics=dynamics,
    energy=lambda x, p: 0.5 * p[1] * p[2]**2 * x[1]**2 - p[1] * p[0] * p[2] * ca.cos(x[0]),
    kinematics=lambda x, p: ca.vertcat(ca.horzcat(0, p[2] * ca.sin(x[0])), ca.horzcat(0, -p[2] * ca.cos(x[0]))),
    task=Task(x0=(0.0, 0.0), target=(math.pi, 0.0), u_max=(2.0,), P=(0.01, 0.0), R=(1e-2,), P_N=(100.0, 10.0),
              success_tol=(0.1, 0.5), horizon=200, duration=4.0),
)
