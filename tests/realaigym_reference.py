"""Plain-NumPy reference of the double pendulum as the public RealAIGym benchmark models it,
written from its equations (inertias about the JOINTS, rotor inertia with the gear coupling,
atan Coulomb friction), independent of codegen/ and of MuJoCo:

    M(q) qdd + C(q, qd) qd - G(q) + F(qd) = tau
    M11 = I1 + I2 + m2 l1^2 + 2 m2 l1 r2 cos q2 + gr^2 Ir + Ir
    M12 = M21 = I2 + m2 l1 r2 cos q2 - gr Ir,      M22 = I2 + gr^2 Ir
    C qd = [-2 m2 l1 r2 sin q2 qd1 qd2 - m2 l1 r2 sin q2 qd2^2,  m2 l1 r2 sin q2 qd1^2]
    G = [-m1 g r1 sin q1 - m2 g (l1 sin q1 + r2 sin(q1 + q2)),  -m2 g r2 sin(q1 + q2)]
    F = [b1 qd1 + cf1 atan(kf qd1),  b2 qd2 + cf2 atan(kf qd2)]

with I1, I2 about the joints, r the joint-to-centre-of-mass distances (the project's d), and the
friction slope kf = 100 s/rad (the benchmark's; ``from_params`` takes the project's kf).
"""
from __future__ import annotations

import numpy as np


def from_params(p, *, rotor: bool = True, friction: bool = True, rotor_coupling: bool = True) -> dict:
    """The reference's constants from a ddp_runtime.types.PhysicalParams (I_com -> I_joint)."""
    Ir = p.Ir if rotor else 0.0
    return dict(g=p.g, m1=p.m1, m2=p.m2, l1=p.l1, r1=p.d1, r2=p.d2, I1=p.I1 + p.m1 * p.d1 ** 2,
                I2=p.I2 + p.m2 * p.d2 ** 2, b1=p.b1, b2=p.b2, cf1=p.cf1 if friction else 0.0,
                cf2=p.cf2 if friction else 0.0, Ir=Ir, gr=p.gr, coupling=1.0 if rotor_coupling else 0.0,
                kf=p.kf)


def mass_matrix(q, c) -> np.ndarray:
    a = c["m2"] * c["l1"] * c["r2"] * np.cos(q[1])
    rot = c["gr"] ** 2 * c["Ir"]
    m11 = c["I1"] + c["I2"] + c["m2"] * c["l1"] ** 2 + 2 * a + rot + c["Ir"]
    m12 = c["I2"] + a - c["coupling"] * c["gr"] * c["Ir"]
    return np.array([[m11, m12], [m12, c["I2"] + rot]])


def qdd(x, tau, c) -> np.ndarray:
    q1, q2, w1, w2 = x
    s2 = np.sin(q2)
    h = c["m2"] * c["l1"] * c["r2"] * s2
    Cqd = np.array([-2 * h * w1 * w2 - h * w2 ** 2, h * w1 ** 2])
    g = c["g"]
    G = np.array([-c["m1"] * g * c["r1"] * np.sin(q1) - c["m2"] * g * (c["l1"] * np.sin(q1) + c["r2"] * np.sin(q1 + q2)),
                  -c["m2"] * g * c["r2"] * np.sin(q1 + q2)])
    kf = c.get("kf", 100.0)
    F = np.array([c["b1"] * w1 + c["cf1"] * np.arctan(kf * w1), c["b2"] * w2 + c["cf2"] * np.arctan(kf * w2)])
    return np.linalg.solve(mass_matrix(x[:2], c), np.asarray(tau, float) - Cqd + G - F)


def f(x, tau, c) -> np.ndarray:
    return np.concatenate([x[2:], qdd(x, tau, c)])


def rk4(x, tau, c, dt: float, substeps: int) -> np.ndarray:
    """x after dt with tau held, classical RK4 with ``substeps`` steps."""
    h = dt / substeps
    x = np.asarray(x, float).copy()
    for _ in range(substeps):
        k1 = f(x, tau, c)
        k2 = f(x + h / 2 * k1, tau, c)
        k3 = f(x + h / 2 * k2, tau, c)
        k4 = f(x + h * k3, tau, c)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
