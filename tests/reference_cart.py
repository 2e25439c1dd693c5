"""Independent, hand-derived closed-form NumPy references of the cart-pole and of the double
inverted pendulum on a cart.

Everything below was derived by hand (Lagrange's equations worked out on paper, then typed in as
closed-form expressions); no symbolic or automatic differentiation is used anywhere, so the tests
compare two independent implementations of the CasADi (Lagrangian + AD) models.

Common form (q generalized coordinates, x = [q, qd], u (1,) horizontal force on the cart):

    M(q) qdd = B u - bias(q, qd),    bias = c(q, qd) + e(q) + D qd,    B = [1, 0, ...]'

with c the Coriolis/centrifugal vector (c = Mdot qd - dT/dq), e = dV/dq the gravity vector and
D = diag(damping coefficients). Kinetic energy T = 1/2 qd' M qd, potential V zero at the height
of the cart (pivot), y axis up, angles counter-clockwise positive and measured from hanging
straight down (pi = upright).

Cart-pole (``cartpole``)
------------------------
x = [p, th, pd, thd]; pole COM at (p + lc sin th, -lc cos th).
Parameters (order of PARAM_NAMES): g, mc, mp, lc, Ip (about the pole COM), bc (cart: -bc pd),
bp (pivot: -bp thd). With J = Ip + mp lc^2, s = sin th, c = cos th:

    T = 1/2 (mc + mp) pd^2 + mp lc c pd thd + 1/2 J thd^2,    V = -mp g lc c
    M = [[mc + mp, mp lc c], [mp lc c, J]]
    bias = [-mp lc s thd^2 + bc pd,  mp g lc s + bp thd]

Double inverted pendulum on a cart (``cart_double_pendulum``)
-------------------------------------------------------------
x = [p, th1, th2, pd, th1d, th2d]; th1 absolute (link 1 from hanging down), th2 RELATIVE to
link 1. Link 1 COM at (p + lc1 s1, -lc1 c1), joint 2 at (p + l1 s1, -l1 c1), link 2 COM at
joint 2 + lc2 (s12, -c12), s12 = sin(th1 + th2). Parameters: g, mc, m1, m2, l1, l2, lc1, lc2,
I1, I2 (about the COMs), bc (cart: -bc pd), b1 (joint 1: -b1 th1d), b2 (joint 2, relative:
-b2 th2d). With

    mt = mc + m1 + m2,  h1 = m1 lc1 + m2 l1,  h2 = m2 lc2,  k = m2 l1 lc2,
    J1 = I1 + m1 lc1^2 + m2 l1^2,  J2 = I2 + m2 lc2^2:

    T = 1/2 qd' M qd,    V = -g (h1 c1 + h2 c12)
    M = [[mt,             h1 c1 + h2 c12,    h2 c12    ],
         [h1 c1 + h2 c12, J1 + J2 + 2 k c2,  J2 + k c2 ],
         [h2 c12,         J2 + k c2,         J2        ]]
    c = [-h1 s1 th1d^2 - h2 s12 (th1d + th2d)^2,
         -k s2 (2 th1d th2d + th2d^2),
          k s2 th1d^2]
    e = [0, g (h1 s1 + h2 s12), g h2 s12],    D qd = [bc pd, b1 th1d, b2 th2d]

(M follows from the absolute-angle matrix [[mt, h1 c1, h2 c12], [h1 c1, J1, k c2],
[h2 c12, k c2, J2]] (using c1 c12 + s1 s12 = c2) by the velocity map phid = th1d + th2d.)

Conventions of the functions (one object per model, ``cartpole`` and ``cart_double_pendulum``,
also in ``MODELS``): every function is batched -- arrays carry arbitrary leading dimensions that
broadcast, the last axis is the vector index. ``p`` is a dict (missing keys take DEFAULTS,
unknown keys are an error) or an array (..., len(PARAM_NAMES)) in PARAM_NAMES order (None: the
defaults).

    PARAM_NAMES, DEFAULTS, NQ, NX, NU; param_vector(p) -> (..., n_params); default_vector()
    hanging(p_cart=0.0), upright(p_cart=0.0) -> (nx,) rest states; energy_min(p) (hanging, rest)
    mass_matrix(q, p) -> (..., nq, nq)     bias(q, qd, p) -> (..., nq)
    coriolis(q, qd, p), gravity(q, p), damping_coefficients(p) -> (..., nq)   (bias = their
                    sum with damping_coefficients * qd);  DIP only: constants(p) -> (mt, h1, h2, k, J1, J2)
    input_matrix() -> (nq, 1)              xdot(x, u, p) -> (..., nx)
    kinetic_energy(x, p), potential_energy(q, p), energy(x, p) -> (...)
    damping_power(x, p) -> (...)  (power dissipated, >= 0),  input_power(x, u, p) = u pd
    points(x, p) -> (..., k, 2): cart/pivot, [joint 2,] tip (the cart-pole's tip at 2 lc:
                    a uniform pole, the parameters give no length)
    com_points(x, p) -> (..., k, 2): cart, link COMs
    rk4_step(f, x, u, p, h) -> x_next      (f(x, u, p) -> xdot; u held over the step)
    simulate(x0, U, dt, p, substeps=1) -> X (N + 1, ..., nx), U (N, ..., nu), zero-order hold:
                    each control interval dt is integrated by `substeps` RK4 steps of dt/substeps
"""
from __future__ import annotations

from typing import Callable

import numpy as np

EPS = np.finfo(float).eps


def rk4_step(f: Callable, x, u, p, h):
    """One classical RK4 step of xdot = f(x, u, p) with u held constant over the step h."""
    x = np.asarray(x, dtype=float)
    k1 = f(x, u, p)
    k2 = f(x + 0.5 * h * k1, u, p)
    k3 = f(x + 0.5 * h * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0


class _CartModel:
    NAME = ""
    PARAM_NAMES: tuple[str, ...] = ()
    DEFAULTS: dict[str, float] = {}
    NQ = 0
    NU = 1

    @property
    def NX(self) -> int:  # noqa: N802
        return 2 * self.NQ

    # --- parameters -------------------------------------------------------------------------
    def param_vector(self, p=None) -> np.ndarray:
        """p as an array (..., len(PARAM_NAMES)) in PARAM_NAMES order."""
        if p is None:
            p = {}
        if isinstance(p, dict):
            unknown = set(p) - set(self.PARAM_NAMES)
            if unknown:
                raise KeyError(f"unknown {self.NAME} parameters {sorted(unknown)}")
            vals = [np.asarray(p.get(k, self.DEFAULTS[k]), dtype=float) for k in self.PARAM_NAMES]
            return np.stack(np.broadcast_arrays(*vals), axis=-1)
        v = np.asarray(p, dtype=float)
        if v.shape[-1:] != (len(self.PARAM_NAMES),):
            raise ValueError(f"{self.NAME}: parameter vector of length {len(self.PARAM_NAMES)} expected, got {v.shape}")
        return v

    def _par(self, p) -> dict[str, np.ndarray]:
        v = self.param_vector(p)
        return {k: v[..., i] for i, k in enumerate(self.PARAM_NAMES)}

    def default_vector(self) -> np.ndarray:
        return self.param_vector(None)

    # --- states -----------------------------------------------------------------------------
    def hanging(self, p_cart: float = 0.0) -> np.ndarray:
        x = np.zeros(self.NX)
        x[0] = p_cart
        return x

    def upright(self, p_cart: float = 0.0) -> np.ndarray:
        x = self.hanging(p_cart)
        x[1] = np.pi
        return x

    # --- dynamics ---------------------------------------------------------------------------
    def input_matrix(self) -> np.ndarray:
        B = np.zeros((self.NQ, 1))
        B[0, 0] = 1.0
        return B

    def mass_matrix(self, q, p=None):
        raise NotImplementedError

    def bias(self, q, qd, p=None):
        raise NotImplementedError

    def damping_coefficients(self, p=None):
        raise NotImplementedError

    def xdot(self, x, u, p=None):
        """[qd, M^-1 (B u - bias)]."""
        x = np.asarray(x, dtype=float)
        q, qd = x[..., : self.NQ], x[..., self.NQ:]
        force = np.asarray(u, dtype=float)[..., 0]
        rhs = force[..., None] * self.input_matrix()[:, 0] - self.bias(q, qd, p)
        M = self.mass_matrix(q, p)
        shape = np.broadcast_shapes(M.shape[:-2], rhs.shape[:-1])
        qdd = np.linalg.solve(np.broadcast_to(M, shape + M.shape[-2:]),
                              np.broadcast_to(rhs, shape + rhs.shape[-1:])[..., None])[..., 0]
        return np.concatenate(np.broadcast_arrays(qd, qdd), axis=-1)

    # --- energy -----------------------------------------------------------------------------
    def kinetic_energy(self, x, p=None):
        x = np.asarray(x, dtype=float)
        q, qd = x[..., : self.NQ], x[..., self.NQ:]
        return 0.5 * np.einsum("...i,...ij,...j->...", qd, self.mass_matrix(q, p), qd)

    def potential_energy(self, q, p=None):
        raise NotImplementedError

    def energy(self, x, p=None):
        """T + V (J), V = 0 at the cart (pivot) height."""
        x = np.asarray(x, dtype=float)
        return self.kinetic_energy(x, p) + self.potential_energy(x[..., : self.NQ], p)

    def energy_min(self, p=None):
        """The energy of the hanging state at rest (the minimum of E)."""
        return self.potential_energy(self.hanging()[: self.NQ], p)

    def damping_power(self, x, p=None):
        """Power dissipated by the viscous friction, sum_i b_i qd_i^2 >= 0 (W)."""
        x = np.asarray(x, dtype=float)
        qd = x[..., self.NQ:]
        return np.sum(self.damping_coefficients(p) * qd**2, axis=-1)

    def input_power(self, x, u, p=None):
        """Power of the cart force, u pd (W)."""
        return np.asarray(u, dtype=float)[..., 0] * np.asarray(x, dtype=float)[..., self.NQ]

    # --- integration ------------------------------------------------------------------------
    @staticmethod
    def rk4_step(f: Callable, x, u, p, h):
        return rk4_step(f, x, u, p, h)

    def simulate(self, x0, U, dt, p=None, substeps: int = 1):
        """Zero-order-hold simulation: X[k+1] = (RK4 with h = dt/substeps, `substeps` times)
        from X[k] with U[k] held. U (N, ..., nu) -> X (N + 1, ..., nx)."""
        U = np.asarray(U, dtype=float)
        x = np.asarray(x0, dtype=float)
        if U.ndim == 1:
            U = U[:, None]
        h = float(dt) / int(substeps)
        X = [x]
        for k in range(U.shape[0]):
            for _ in range(int(substeps)):
                x = rk4_step(self.xdot, x, U[k], p, h)
            X.append(x)
        return np.stack(np.broadcast_arrays(*X), axis=0)


class CartPole(_CartModel):
    NAME = "cartpole"
    PARAM_NAMES = ("g", "mc", "mp", "lc", "Ip", "bc", "bp")
    DEFAULTS = {"g": 9.81, "mc": 1.0, "mp": 0.3, "lc": 0.25, "Ip": 0.3 * 0.5**2 / 12, "bc": 0.0, "bp": 0.0}
    NQ = 2

    def mass_matrix(self, q, p=None):
        q = np.asarray(q, dtype=float)
        P = self._par(p)
        c = np.cos(q[..., 1])
        m11 = P["mc"] + P["mp"] + 0 * c
        m12 = P["mp"] * P["lc"] * c
        m22 = P["Ip"] + P["mp"] * P["lc"] ** 2 + 0 * c
        m11, m12, m22 = np.broadcast_arrays(m11, m12, m22)
        M = np.empty(m11.shape + (2, 2))
        M[..., 0, 0] = m11
        M[..., 0, 1] = M[..., 1, 0] = m12
        M[..., 1, 1] = m22
        return M

    def coriolis(self, q, qd, p=None):
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        P = self._par(p)
        s = np.sin(q[..., 1])
        c1 = -P["mp"] * P["lc"] * s * qd[..., 1] ** 2
        return np.stack(np.broadcast_arrays(c1, 0 * c1), axis=-1)

    def gravity(self, q, p=None):
        q = np.asarray(q, dtype=float)
        P = self._par(p)
        e2 = P["mp"] * P["g"] * P["lc"] * np.sin(q[..., 1])
        return np.stack(np.broadcast_arrays(0 * e2, e2), axis=-1)

    def damping_coefficients(self, p=None):
        P = self._par(p)
        return np.stack([P["bc"], P["bp"]], axis=-1)

    def bias(self, q, qd, p=None):
        qd = np.asarray(qd, dtype=float)
        return self.coriolis(q, qd, p) + self.gravity(q, p) + self.damping_coefficients(p) * qd

    def potential_energy(self, q, p=None):
        q = np.asarray(q, dtype=float)
        P = self._par(p)
        return -P["mp"] * P["g"] * P["lc"] * np.cos(q[..., 1])

    def com_points(self, x, p=None):
        """(..., 2, 2): cart (= pivot), pole COM."""
        x = np.asarray(x, dtype=float)
        P = self._par(p)
        cart_x, th = x[..., 0], x[..., 1]
        lc = P["lc"]
        pts = [(cart_x, 0 * cart_x), (cart_x + lc * np.sin(th), -lc * np.cos(th))]
        return np.stack([np.stack(np.broadcast_arrays(*xy), axis=-1) for xy in pts], axis=-2)

    def points(self, x, p=None):
        """(..., 2, 2): cart (= pivot), pole tip at 2 lc (uniform pole)."""
        x = np.asarray(x, dtype=float)
        P = self._par(p)
        cart_x, th = x[..., 0], x[..., 1]
        length = 2 * P["lc"]
        pts = [(cart_x, 0 * cart_x), (cart_x + length * np.sin(th), -length * np.cos(th))]
        return np.stack([np.stack(np.broadcast_arrays(*xy), axis=-1) for xy in pts], axis=-2)


class CartDoublePendulum(_CartModel):
    NAME = "cart_double_pendulum"
    PARAM_NAMES = ("g", "mc", "m1", "m2", "l1", "l2", "lc1", "lc2", "I1", "I2", "bc", "b1", "b2")
    DEFAULTS = {"g": 9.81, "mc": 1.0, "m1": 0.2, "m2": 0.2, "l1": 0.4, "l2": 0.4, "lc1": 0.2, "lc2": 0.2,
                "I1": 0.2 * 0.4**2 / 12, "I2": 0.2 * 0.4**2 / 12, "bc": 0.0, "b1": 0.0, "b2": 0.0}
    NQ = 3

    def constants(self, p=None):
        """(mt, h1, h2, k, J1, J2) of the module docstring."""
        P = self._par(p)
        mt = P["mc"] + P["m1"] + P["m2"]
        h1 = P["m1"] * P["lc1"] + P["m2"] * P["l1"]
        h2 = P["m2"] * P["lc2"]
        k = P["m2"] * P["l1"] * P["lc2"]
        J1 = P["I1"] + P["m1"] * P["lc1"] ** 2 + P["m2"] * P["l1"] ** 2
        J2 = P["I2"] + P["m2"] * P["lc2"] ** 2
        return mt, h1, h2, k, J1, J2

    def mass_matrix(self, q, p=None):
        q = np.asarray(q, dtype=float)
        mt, h1, h2, k, J1, J2 = self.constants(p)
        th1, th2 = q[..., 1], q[..., 2]
        c1, c2, c12 = np.cos(th1), np.cos(th2), np.cos(th1 + th2)
        entries = np.broadcast_arrays(mt + 0 * c1, h1 * c1 + h2 * c12, h2 * c12,
                                      J1 + J2 + 2 * k * c2, J2 + k * c2, J2 + 0 * c2)
        m11, m12, m13, m22, m23, m33 = entries
        M = np.empty(m11.shape + (3, 3))
        M[..., 0, 0] = m11
        M[..., 0, 1] = M[..., 1, 0] = m12
        M[..., 0, 2] = M[..., 2, 0] = m13
        M[..., 1, 1] = m22
        M[..., 1, 2] = M[..., 2, 1] = m23
        M[..., 2, 2] = m33
        return M

    def coriolis(self, q, qd, p=None):
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        _, h1, h2, k, _, _ = self.constants(p)
        th1, th2 = q[..., 1], q[..., 2]
        w1, w2 = qd[..., 1], qd[..., 2]
        s1, s2, s12 = np.sin(th1), np.sin(th2), np.sin(th1 + th2)
        c_cart = -h1 * s1 * w1**2 - h2 * s12 * (w1 + w2) ** 2
        c_1 = -k * s2 * (2 * w1 * w2 + w2**2)
        c_2 = k * s2 * w1**2
        return np.stack(np.broadcast_arrays(c_cart, c_1, c_2), axis=-1)

    def gravity(self, q, p=None):
        q = np.asarray(q, dtype=float)
        P = self._par(p)
        _, h1, h2, _, _, _ = self.constants(p)
        th1, th2 = q[..., 1], q[..., 2]
        s1, s12 = np.sin(th1), np.sin(th1 + th2)
        e2 = P["g"] * h2 * s12
        e1 = P["g"] * h1 * s1 + e2
        return np.stack(np.broadcast_arrays(0 * e1, e1, e2), axis=-1)

    def damping_coefficients(self, p=None):
        P = self._par(p)
        return np.stack([P["bc"], P["b1"], P["b2"]], axis=-1)

    def bias(self, q, qd, p=None):
        qd = np.asarray(qd, dtype=float)
        return self.coriolis(q, qd, p) + self.gravity(q, p) + self.damping_coefficients(p) * qd

    def potential_energy(self, q, p=None):
        q = np.asarray(q, dtype=float)
        P = self._par(p)
        _, h1, h2, _, _, _ = self.constants(p)
        return -P["g"] * (h1 * np.cos(q[..., 1]) + h2 * np.cos(q[..., 1] + q[..., 2]))

    def _chain(self, x, p, r1, r2):
        x = np.asarray(x, dtype=float)
        P = self._par(p)
        cart_x, th1, th12 = x[..., 0], x[..., 1], x[..., 1] + x[..., 2]
        jx, jy = cart_x + P["l1"] * np.sin(th1), -P["l1"] * np.cos(th1)
        pts = [(cart_x, 0 * cart_x),
               (cart_x + r1 * np.sin(th1), -r1 * np.cos(th1)),
               (jx + r2 * np.sin(th12), jy - r2 * np.cos(th12))]
        return np.stack([np.stack(np.broadcast_arrays(*xy), axis=-1) for xy in pts], axis=-2)

    def points(self, x, p=None):
        """(..., 3, 2): cart (= joint 1), joint 2, tip of link 2."""
        P = self._par(p)
        return self._chain(x, p, P["l1"], P["l2"])

    def com_points(self, x, p=None):
        """(..., 3, 2): cart, link 1 COM, link 2 COM."""
        P = self._par(p)
        return self._chain(x, p, P["lc1"], P["lc2"])


cartpole = CartPole()
cart_double_pendulum = CartDoublePendulum()
MODELS = {m.NAME: m for m in (cartpole, cart_double_pendulum)}
