"""The 2R planar arm in the vertical plane (paper eq. 4.1, Table 4.1) as model specifications:
``pendubot`` (torque on joint 1), ``acrobot`` (joint 2), ``arm_full`` (both joints; the plant of
the realistic setting) and ``arm_linear`` (the pendubot linearised about upright: an LQ test),
each rigid with viscous damping; ``pendubot_friction``, ``acrobot_friction``,
``arm_full_friction`` with Coulomb friction and rotor inertia as well; ``pendubot_periodic``,
``acrobot_periodic``: the rigid pendubot and acrobot with the cost periodic in both angles
(codegen.cost, CostForm.PERIODIC; RK4), for recoveries from any state (the RealAIGym v3 board);
and ``pendubot_friction_implicit``, ``acrobot_friction_implicit``: the friction models' dynamics,
whose discrete step treats the Coulomb torque linearly implicitly (codegen.spec.StiffForce; stable
at the benchmark's slope kf = 100 with h = 10 ms, where one explicit RK4 step is not). Each of
these declares its base and features (codegen.spec.Variant, in the manifest): friction =
"explicit" | "implicit", cost = "periodic"; the runtime selects them by those (ddp_runtime.variants).

    M(q) qdd + B qd + F_c(qd) + c(q, qd) + e(q) = S u

State x = [q1, q2, qd1, qd2] (rad, rad/s); q1 is the shoulder angle from hanging down, q2 the
elbow angle relative to link 1. Physical parameters (runtime input vector p, order PARAM_NAMES):
g, masses m1 m2, lengths l1 l2, joint-to-centre-of-mass distances d1 d2, inertias I1 I2 about
the centres of mass, viscous damping b1 b2, Coulomb friction cf1 cf2 in the smooth law
cf atan(kf qd) the RealAIGym benchmark uses (its slope kf = 100 s/rad by default; a controller's
model may take a gentler one, docs/friction.md), and one rotor inertia Ir with gear ratio gr for
both motors, reflected into the mass matrix as M11 += gr^2 Ir + Ir, M12 = M21 -= gr Ir,
M22 += gr^2 Ir (the benchmark's model). The rigid models take the same parameter vector but omit
those terms (and kf) from their expressions (about 40 % fewer operations in the Hessian contractions,
measured): they refuse cf1, cf2, Ir other than 0 (codegen.spec.Param fixed), and the
experiments pick the friction variant when the parameters have friction or a rotor.

Erratum applied: the first row of the Coriolis vector is ``-a2 s2 qd2 (qd2 + 2 qd1)`` (the paper
prints it without the minus sign; with that sign the energy of the unforced, undamped arm is not
conserved).
"""
from __future__ import annotations

import math

import casadi as ca

from ..spec import Control, CostForm, ModelSpec, Param, State, StiffForce, StiffScheme, Task, Variant

#: Order of the physical parameter vector p (SI units).
PARAMS = (
    Param("g", 9.81, "m/s^2"), Param("m1", 2.0, "kg"), Param("m2", 2.0, "kg"), Param("l1", 0.5, "m"),
    Param("l2", 0.5, "m"), Param("d1", 0.25, "m"), Param("d2", 0.25, "m"),
    Param("I1", 2.0 * 0.5**2 / 12, "kg m^2"), Param("I2", 2.0 * 0.5**2 / 12, "kg m^2"),
    Param("b1", 0.0, "N m s/rad"), Param("b2", 0.0, "N m s/rad"),
    Param("cf1", 0.0, "N m"), Param("cf2", 0.0, "N m"), Param("Ir", 0.0, "kg m^2"), Param("gr", 1.0, "1"),
    Param("kf", 100.0, "s/rad"),
)
#: the rigid models' parameters: cf1, cf2, Ir fixed at 0 (their expressions omit them)
RIGID_PARAMS = tuple(Param(p.name, p.default, p.unit, fixed=p.name in ("cf1", "cf2", "Ir")) for p in PARAMS)
PARAM_NAMES = tuple(p.name for p in PARAMS)
#: the variants' names (names only: each declares what it is a variant of, codegen.spec.Variant,
#: and the runtime picks it by those manifest fields, ddp_runtime.variants): with Coulomb friction
#: and rotor inertia, explicit in the step ("friction": "explicit")
FRICTION_SUFFIX = "_friction"
#: the rigid models whose cost is periodic in the angles ("cost": "periodic"; codegen.cost)
PERIODIC_SUFFIX = "_periodic"
#: the friction models whose step treats the Coulomb friction linearly implicitly ("friction": "implicit")
IMPLICIT_SUFFIX = "_friction_implicit"
NP = len(PARAMS)
NQ = 2
#: default steepness kf of the smooth Coulomb law cf atan(kf qd) (s/rad), the benchmark's
FRICTION_SLOPE = 100.0


def _unpack(p):
    return {name: p[i] for i, name in enumerate(PARAM_NAMES)}


def dynamics_terms(q, qd, p, friction: bool = True):
    """M (2x2), c (2,), e (2,), B (2x2), friction torque F_c (2,) of eq. 4.1 as SX expressions
    (friction False: the rigid arm, no Coulomb friction and no rotor terms in the expressions)."""
    P = _unpack(p)
    m1, m2, l1, d1, d2, I1, I2, g = (P[k] for k in ("m1", "m2", "l1", "d1", "d2", "I1", "I2", "g"))
    a1 = I1 + m1 * d1**2 + I2 + m2 * (l1**2 + d2**2)
    a2 = m2 * l1 * d2
    a3 = I2 + m2 * d2**2
    a4 = g * (m1 * d1 + m2 * l1)
    a5 = g * m2 * d2
    gr, Ir = P["gr"], P["Ir"]
    r11, r12, r22 = gr**2 * Ir + Ir, gr * Ir, gr**2 * Ir  # reflected rotor inertia
    s1, s2, c2 = ca.sin(q[0]), ca.sin(q[1]), ca.cos(q[1])
    s12 = ca.sin(q[0] + q[1])
    if friction:
        M = ca.vertcat(ca.horzcat(a1 + 2 * a2 * c2 + r11, a3 + a2 * c2 - r12),
                       ca.horzcat(a3 + a2 * c2 - r12, a3 + r22))
    else:
        M = ca.vertcat(ca.horzcat(a1 + 2 * a2 * c2, a3 + a2 * c2), ca.horzcat(a3 + a2 * c2, a3))
    c = ca.vertcat(-a2 * s2 * qd[1] * (qd[1] + 2 * qd[0]), a2 * s2 * qd[0] ** 2)  # erratum: minus sign
    e = ca.vertcat(a4 * s1 + a5 * s12, a5 * s12)
    B = ca.diag(ca.vertcat(P["b1"], P["b2"]))
    if friction:
        Fc = ca.vertcat(P["cf1"] * ca.atan(P["kf"] * qd[0]), P["cf2"] * ca.atan(P["kf"] * qd[1]))
    else:
        Fc = None
    return M, c, e, B, Fc


def joint_dynamics(x, tau, p, friction: bool = True, coulomb: bool = True):
    """f(x, tau) of section 4.3.1 with joint torques tau (2,) (coulomb False with friction: the
    rotor terms but not the Coulomb torque, the explicit part of the *_friction_implicit models)."""
    q, qd = x[0:2], x[2:4]
    M, c, e, B, Fc = dynamics_terms(q, qd, p, friction)
    if not coulomb:
        Fc = None
    # M is 2x2 SPD: solve explicitly (closed-form inverse keeps the expression graph small).
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    Minv = ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / det
    rhs = tau - B @ qd - c - e if Fc is None else tau - B @ qd - Fc - c - e
    return ca.vertcat(qd, Minv @ rhs)


def rigid_dynamics(x, tau, p):
    return joint_dynamics(x, tau, p, friction=False)


def energy(x, p, friction: bool = True):
    """Total mechanical energy (J): kinetic 1/2 qd'M qd plus potential (zero at the pivot height)."""
    q, qd = x[0:2], x[2:4]
    M = dynamics_terms(q, qd, p, friction)[0]
    P = _unpack(p)
    pot = -P["g"] * (P["m1"] * P["d1"] * ca.cos(q[0]) + P["m2"] * (P["l1"] * ca.cos(q[0]) + P["d2"] * ca.cos(q[0] + q[1])))
    return 0.5 * ca.dot(qd, M @ qd) + pot


def kinematics(x, p):
    """Planar points (2, 3): shoulder, elbow, tip (m; y up, hanging at q = 0)."""
    P = _unpack(p)
    q1, q12 = x[0], x[0] + x[1]
    ex, ey = P["l1"] * ca.sin(q1), -P["l1"] * ca.cos(q1)
    tx, ty = ex + P["l2"] * ca.sin(q12), ey - P["l2"] * ca.cos(q12)
    return ca.vertcat(ca.horzcat(0, ex, tx), ca.horzcat(0, ey, ty))


X_UP = ca.DM([ca.pi, 0.0, 0.0, 0.0])


def _linearised(x, tau, p):
    """A (x - x_up) + B tau: f linearised about the upright equilibrium (exactly affine)."""
    xs = ca.SX.sym("xs", 4)
    ts = ca.SX.sym("ts", NQ)
    ps = ca.SX.sym("ps", NP)
    f = joint_dynamics(xs, ts, ps, friction=False)
    fx = ca.Function("f_lin", [xs, ts, ps], [ca.jacobian(f, xs), ca.jacobian(f, ts)])
    A, B = fx(X_UP, ca.DM.zeros(NQ), p)
    return A @ (x - X_UP) + B @ tau


STATES = (State("q1", "rad", angle=True), State("q2", "rad", angle=True),
          State("qd1", "rad/s"), State("qd2", "rad/s"))
_SUCCESS = (0.1, 0.1, 0.5, 0.5)  # rad, rad, rad/s, rad/s over the last 0.5 s
_HOLD = dict(hold_P=(1.0, 1.0, 0.3, 0.3), hold_enter=(0.2, 0.2, 1.0, 1.0), hold_exit=(0.4, 0.4, 2.0, 2.0))
# P and P_N of a C++ reference MPC on this problem (../shared/MEASURED.md); R from robustness searches
_P, _P_N = (0.01, 0.01, 0.0, 0.0), (100.0, 100.0, 10.0, 10.0)


def _task(u_max, R):
    return Task(x0=(0.0, 0.0, 0.0, 0.0), target=(math.pi, 0.0, 0.0, 0.0), u_max=u_max, P=_P, R=R, P_N=_P_N,
                success_tol=_SUCCESS, **_HOLD)


def coulomb_torque(x, p):
    """The Coulomb friction torques cf atan(kf qd) (2,) (N m): the stiff force of the
    *_friction_implicit models (slope cf kf at rest, 16 N m s/rad for the benchmark's elbow)."""
    return dynamics_terms(x[0:2], x[2:4], p, True)[4]


def mass_matrix(x, p):
    """M(q) (2, 2) with the reflected rotor inertia (kg m^2)."""
    return dynamics_terms(x[0:2], x[2:4], p, True)[0]


def _spec(name, S, task, description, dynamics=rigid_dynamics, friction=False, periodic=False, implicit=False):
    Sm = ca.DM(S)
    features = {**({"friction": "implicit" if implicit else "explicit"} if friction or implicit else {}),
                **({"cost": "periodic"} if periodic else {})}
    variant = Variant(name, features) if features else None
    controls = tuple(Control(f"u{j + 1}" if len(S[0]) > 1 else "u", "N m") for j in range(len(S[0])))
    stiff = None
    if implicit:  # the Coulomb torque in a linearly implicit step (codegen.bundle), the rest RK4
        name, dynamics, description = name + IMPLICIT_SUFFIX, joint_dynamics, description + \
            ", with Coulomb friction cf atan(kf qd) (linearly implicit in the step) and rotor inertia"
        stiff = StiffForce(force=coulomb_torque, mass=mass_matrix,
                           rest=lambda x, u, p: joint_dynamics(x, Sm @ u, p, coulomb=False),
                           scheme=StiffScheme.LINEARLY_IMPLICIT)
    elif friction:  # RK4 only: the paper setting's Euler model is the rigid arm's
        name, dynamics, description = name + FRICTION_SUFFIX, joint_dynamics, description + \
            ", with Coulomb friction cf atan(100 qd) and rotor inertia"
    if periodic:  # RK4 only: the RealAIGym entry's models (global v3: recoveries from any state)
        name, description = name + PERIODIC_SUFFIX, description + ", cost periodic in the angles"
    friction = friction or implicit
    kw = {} if stiff is None else {"stiff": stiff}
    if variant is not None:
        kw["variant"] = variant
    return ModelSpec(name=name, states=STATES, controls=controls, params=PARAMS if friction else RIGID_PARAMS,
                     dynamics=lambda x, u, p: dynamics(x, Sm @ u, p), task=task,
                     energy=lambda x, p: energy(x, p, friction), kinematics=kinematics,
                     actuation=tuple(tuple(r) for r in S), description=description, source=__file__,
                     integrators=("rk4",) if friction or periodic else ("euler", "rk4"),
                     cost_form=CostForm.PERIODIC if periodic else CostForm.QUADRATIC, **kw)


_ARMS = (
    ("pendubot", [[1.0], [0.0]], _task((5.0,), (3e-2,)), "2R arm, torque on the shoulder (|u| <= 5 N m)"),
    ("acrobot", [[0.0], [1.0]], _task((3.5,), (0.1,)), "2R arm, torque on the elbow (|u| <= 3.5 N m)"),
    ("arm_full", [[1.0, 0.0], [0.0, 1.0]], _task((5.0, 5.0), (3e-2, 3e-2)),
     "2R arm, both joints actuated (the plant of the arm; tests the general box QP)"),
)
SPECS = (*(_spec(*a) for a in _ARMS),
         _spec("arm_linear", [[1.0], [0.0]], _task((5.0,), (3e-2,)),
               "the pendubot linearised about upright (an LQ test problem)", dynamics=_linearised),
         *(_spec(*a, friction=True) for a in _ARMS),
         *(_spec(*a, periodic=True) for a in _ARMS[:2]),
         *(_spec(*a, implicit=True) for a in _ARMS[:2]))
