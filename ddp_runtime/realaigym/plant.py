"""The RealAIGym double-pendulum plant, written out in plain Python floats (fast per step).

Equations (double_pendulum: src/python/double_pendulum/model/plant.py, formulas
"UnderactuatedLecture"; the v2 performance leaderboard simulates with symbolic_plant.py, the same
equations): q'' = M^-1 (B u - C q' + G - F) with

  M11 = I1 + I2 + m2 l1^2 + 2 m2 l1 r2 cos q2 + gr^2 Ir + Ir,  M12 = M21 = I2 + m2 l1 r2 cos q2 - gr Ir,
  M22 = I2 + gr^2 Ir,
  C = [[-2 m2 l1 r2 s2 qd2, -m2 l1 r2 s2 qd2], [m2 l1 r2 s2 qd1, 0]],
  G = [-m1 g r1 s1 - m2 g (l1 s1 + r2 s12), -m2 g r2 s12],
  F = b qd + cf atan(100 qd),

B = diag(1, 0) when tl2 = 0 (pendubot), diag(0, 1) when tl1 = 0 (acrobot), else the identity:
a torque on the passive joint (a perturbation pulse) has no effect. One step is the benchmark's
RK4 (simulation.py, Simulator.runge_integrator / step), written in the same arithmetic order:
x + dt (k1 + 2 (k2 + k3) + k4) / 6. The benchmark inverts M with numpy.linalg.inv; here the 2x2
inverse is written out (differences at round-off, about 1e-16 relative).
"""
from __future__ import annotations

import math

import numpy as np

from .params import PendulumParams


class Plant:
    """rhs(x, u) and RK4 step(x, u, dt) of one parameter set; x, u as sequences of floats."""

    def __init__(self, p: PendulumParams):
        self.params = p
        self._I1, self._I2 = float(p.I1), float(p.I2)
        self._h = float(p.m2 * p.l1 * p.r2)
        self._m11c = float(p.I1 + p.I2 + p.m2 * p.l1 ** 2.0 + p.gr ** 2.0 * p.Ir + p.Ir)
        self._m12c = float(p.I2 - p.gr * p.Ir)
        self._m22 = float(p.I2 + p.gr ** 2.0 * p.Ir)
        self._g1 = float(p.m1 * p.g * p.r1)
        self._g2 = float(p.m2 * p.g)
        self._l1, self._r2 = float(p.l1), float(p.r2)
        self._b1, self._b2, self._cf1, self._cf2 = float(p.b1), float(p.b2), float(p.cf1), float(p.cf2)
        if p.tl1 == 0.0 and p.tl2 != 0.0:
            self._B = (0.0, 1.0)
        elif p.tl2 == 0.0 and p.tl1 != 0.0:
            self._B = (1.0, 0.0)
        else:
            self._B = (1.0, 1.0)
        self.tl = (float(p.tl1), float(p.tl2))

    def rhs(self, x, u) -> tuple[float, float, float, float]:
        q1, q2, qd1, qd2 = x
        s1, s2, c2 = math.sin(q1), math.sin(q2), math.cos(q2)
        s12 = math.sin(q1 + q2)
        h = self._h
        hc = h * c2
        M11 = self._m11c + 2.0 * hc
        M12 = self._m12c + hc
        M22 = self._m22
        hs = h * s2
        # force = G + B u - C qd, then minus friction
        f1 = (-self._g1 * s1 - self._g2 * (self._l1 * s1 + self._r2 * s12)) + self._B[0] * u[0] \
            - (-2.0 * hs * qd2 * qd1 - hs * qd2 * qd2)
        f2 = (-self._g2 * self._r2 * s12) + self._B[1] * u[1] - (hs * qd1 * qd1)
        f1 -= self._b1 * qd1 + self._cf1 * math.atan(100.0 * qd1)
        f2 -= self._b2 * qd2 + self._cf2 * math.atan(100.0 * qd2)
        det = M11 * M22 - M12 * M12
        a1 = (M22 * f1 - M12 * f2) / det
        a2 = (M11 * f2 - M12 * f1) / det
        return qd1, qd2, a1, a2

    def step(self, x, u, dt: float) -> tuple[float, float, float, float]:
        x0, x1, x2, x3 = x
        hd = 0.5 * dt
        k1 = self.rhs(x, u)
        k2 = self.rhs((x0 + hd * k1[0], x1 + hd * k1[1], x2 + hd * k1[2], x3 + hd * k1[3]), u)
        k3 = self.rhs((x0 + hd * k2[0], x1 + hd * k2[1], x2 + hd * k2[2], x3 + hd * k2[3]), u)
        k4 = self.rhs((x0 + dt * k3[0], x1 + dt * k3[1], x2 + dt * k3[2], x3 + dt * k3[3]), u)
        return tuple(xi + dt * ((a + 2.0 * (b + c) + d) / 6.0)
                     for xi, a, b, c, d in zip(x, k1, k2, k3, k4))

    # --- vectorised helpers (NumPy arrays), for checks and scoring -----------------------------
    def mass_matrix(self, q2: float) -> np.ndarray:
        hc = self._h * math.cos(q2)
        return np.array([[self._m11c + 2.0 * hc, self._m12c + hc], [self._m12c + hc, self._m22]])

    def gravity(self, q1: float, q2: float) -> np.ndarray:
        s1, s12 = math.sin(q1), math.sin(q1 + q2)
        return np.array([-self._g1 * s1 - self._g2 * (self._l1 * s1 + self._r2 * s12), -self._g2 * self._r2 * s12])

    @property
    def B(self) -> tuple[float, float]:
        return self._B


def end_effector_height(X: np.ndarray, p: PendulumParams) -> np.ndarray:
    """y of the end effector, -l1 cos q1 - l2 cos(q1 + q2), for states X (..., >= 2)."""
    X = np.asarray(X)
    return -p.l1 * np.cos(X[..., 0]) - p.l2 * np.cos(X[..., 0] + X[..., 1])
