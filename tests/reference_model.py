"""Independent plain-NumPy reference of the 2R arm of the paper (section 4.1, eq. 4.1).

Written from the paper, not from codegen/model.py, so that the tests compare two independent
implementations:

    M(q) qdd + B qd + c(q, qd) + e(q) = tau                      (eq. 4.1)

    M = [[a1 + 2 a2 c2, a3 + a2 c2], [a3 + a2 c2, a3]],   B = diag(b1, b2)
    c = [-a2 s2 qd2 (qd2 + 2 qd1), a2 s2 qd1^2]   (ERRATUM: the paper prints the first row with a
                                                    plus sign, which breaks energy conservation;
                                                    ``paper_sign=True`` reproduces the misprint)
    e = [a4 s1 + a5 s12, a5 s12]
    a1 = I1 + m1 d1^2 + I2 + m2 (l1^2 + d2^2), a2 = m2 l1 d2, a3 = I2 + m2 d2^2,
    a4 = g (m1 d1 + m2 l1), a5 = g m2 d2

State x = [q1, q2, qd1, qd2]; f(x, tau) = [qd; M^-1 (tau - B qd - c - e)] (section 4.3.1).
The potential energy V(q) = -a4 cos q1 - a5 cos(q1 + q2) is the one whose gradient is e(q)
(zero at the pivot height), the kinetic energy is 1/2 qd' M qd.

Every function is *batched*: arrays carry arbitrary leading (batch) dimensions and broadcast
against each other, the last axis being the vector index (x (..., 4), u (..., nu), p (..., 11),
dt (...)). The finite-difference helpers rely on this to evaluate whole stencils in one call.
"""
from __future__ import annotations

import numpy as np

EPS = np.finfo(float).eps

#: Order of the parameter vector p (SI units), as in the paper's Table 4.1 plus damping.
#: cf1, cf2 (Coulomb friction), Ir, gr (rotor), kf (friction slope) are the generated arm's further parameters; this
#: reference covers the rigid, viscously damped arm (cf = Ir = 0), which random_params keeps, and the
#: *_friction_implicit models' step (section "Linearly implicit Coulomb friction" below).
PARAM_ORDER = ("g", "m1", "m2", "l1", "l2", "d1", "d2", "I1", "I2", "b1", "b2", "cf1", "cf2", "Ir", "gr", "kf")
_IDX = {name: i for i, name in enumerate(PARAM_ORDER)}

#: Table 4.1: l = 0.5 m, m = 2 kg, I = m l^2 / 12, d = l / 2; no damping is given (0).
DEFAULT_PARAMS = np.array([9.81, 2.0, 2.0, 0.5, 0.5, 0.25, 0.25, 2.0 * 0.25 / 12, 2.0 * 0.25 / 12, 0.0, 0.0,
                           0.0, 0.0, 0.0, 1.0, 100.0])

#: Joint torques tau = A u for each robot: which joints the inputs drive.
ACTUATION = {
    "pendubot": np.array([[1.0], [0.0]]),  # shoulder only
    "acrobot": np.array([[0.0], [1.0]]),  # elbow only
    "full": np.eye(2),
    "arm_full": np.eye(2),
    "pendubot_periodic": np.array([[1.0], [0.0]]),  # the rigid pendubot with the periodic cost
    "acrobot_periodic": np.array([[0.0], [1.0]]),
    "pendubot_friction_implicit": np.array([[1.0], [0.0]]),
    "acrobot_friction_implicit": np.array([[0.0], [1.0]]),
}
#: models whose cost error of the angles (q1, q2) is the chord 2 sin(e / 2) (codegen CostForm.PERIODIC)
PERIODIC = {"pendubot_periodic", "acrobot_periodic"}
#: the models whose step treats the Coulomb friction linearly implicitly (implicit_step)
IMPLICIT_MODELS = ("pendubot_friction_implicit", "acrobot_friction_implicit")


def nu_of(robot: str) -> int:
    return ACTUATION[robot].shape[1]


def _par(p, name):
    return np.asarray(p)[..., _IDX[name]]


def constants(p):
    """(a1, a2, a3, a4, a5) of section 4.1, each of shape p.shape[:-1]."""
    g, m1, m2, l1, d1, d2, I1, I2 = (_par(p, k) for k in ("g", "m1", "m2", "l1", "d1", "d2", "I1", "I2"))
    a1 = I1 + m1 * d1**2 + I2 + m2 * (l1**2 + d2**2)
    a2 = m2 * l1 * d2
    a3 = I2 + m2 * d2**2
    a4 = g * (m1 * d1 + m2 * l1)
    a5 = g * m2 * d2
    return a1, a2, a3, a4, a5


def inertia(q, p):
    """M(q), shape (..., 2, 2)."""
    q = np.asarray(q, dtype=float)
    a1, a2, a3, _, _ = constants(p)
    c2 = np.cos(q[..., 1])
    m11 = a1 + 2 * a2 * c2
    m12 = a3 + a2 * c2
    m22 = a3 + 0 * c2
    shape = np.broadcast_shapes(m11.shape, m12.shape, m22.shape)
    M = np.empty(shape + (2, 2))
    M[..., 0, 0] = m11
    M[..., 0, 1] = m12
    M[..., 1, 0] = m12
    M[..., 1, 1] = m22
    return M


def coriolis(q, qd, p, paper_sign: bool = False):
    """c(q, qd), shape (..., 2). ``paper_sign`` uses the misprinted + sign of the first row."""
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    _, a2, _, _, _ = constants(p)
    s2 = np.sin(q[..., 1])
    w1, w2 = qd[..., 0], qd[..., 1]
    first = a2 * s2 * w2 * (w2 + 2 * w1)
    c1 = first if paper_sign else -first
    c2 = a2 * s2 * w1**2
    return np.stack(np.broadcast_arrays(c1, c2), axis=-1)


def gravity(q, p):
    """e(q), shape (..., 2)."""
    q = np.asarray(q, dtype=float)
    _, _, _, a4, a5 = constants(p)
    s1 = np.sin(q[..., 0])
    s12 = np.sin(q[..., 0] + q[..., 1])
    return np.stack(np.broadcast_arrays(a4 * s1 + a5 * s12, a5 * s12), axis=-1)


def damping(p):
    """The diagonal (b1, b2) of B, shape (..., 2)."""
    return np.stack([_par(p, "b1"), _par(p, "b2")], axis=-1)


def torques(u, robot: str):
    """tau = A u, shape (..., 2)."""
    return np.asarray(u, dtype=float) @ ACTUATION[robot].T


def f(x, tau, p, paper_sign: bool = False):
    """Continuous dynamics xdot = f(x, tau) with joint torques tau (..., 2)."""
    x = np.asarray(x, dtype=float)
    q, qd = x[..., :2], x[..., 2:]
    rhs = np.asarray(tau, dtype=float) - damping(p) * qd - coriolis(q, qd, p, paper_sign) - gravity(q, p)
    M = inertia(q, p)
    shape = np.broadcast_shapes(M.shape[:-2], rhs.shape[:-1])
    qdd = np.linalg.solve(np.broadcast_to(M, shape + (2, 2)), np.broadcast_to(rhs, shape + (2,))[..., None])[..., 0]
    return np.concatenate(np.broadcast_arrays(qd, qdd), axis=-1)


def step(x, u, p, dt, robot: str, integrator: str, paper_sign: bool = False):
    """x_next = F(x, u): forward Euler (eq. 2.1) or classical RK4 with u held over the step (the
    IMPLICIT_MODELS: implicit_step)."""
    if robot in IMPLICIT_MODELS:
        if integrator != "rk4":
            raise ValueError(integrator)
        return implicit_step(x, u, p, dt, robot)
    tau = torques(u, robot)
    dt = np.asarray(dt, dtype=float)[..., None]
    x = np.asarray(x, dtype=float)
    rhs = lambda xx: f(xx, tau, p, paper_sign)  # noqa: E731
    if integrator == "euler":
        return x + dt * rhs(x)
    if integrator != "rk4":
        raise ValueError(integrator)
    k1 = rhs(x)
    k2 = rhs(x + 0.5 * dt * k1)
    k3 = rhs(x + 0.5 * dt * k2)
    k4 = rhs(x + dt * k3)
    return x + dt * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0


# ---------------------------------------------------------------------------------------------
# Linearly implicit Coulomb friction (the *_friction_implicit models)
# ---------------------------------------------------------------------------------------------
#
# Written from the equations of docs/friction.md, not from codegen/: the rotor inertia Ir with
# gear ratio gr adds [[gr^2 Ir + Ir, -gr Ir], [-gr Ir, gr^2 Ir]] to M(q); the Coulomb torque is
# F(qd) = (cf1 atan(kf qd1), cf2 atan(kf qd2)). One step of length h: x* = RK4 of the dynamics
# without F, then (M(q*) + h D) delta = -h F(qd*) with D = diag(cf kf / (1 + (kf qd*)^2)),
# qd+ = qd* + delta, q+ = q* + h delta.

def inertia_rotor(q, p):
    """M(q) with the reflected rotor inertia, shape (..., 2, 2)."""
    Ir, gr = _par(p, "Ir"), _par(p, "gr")
    R = np.stack([np.stack([gr**2 * Ir + Ir, -gr * Ir], axis=-1), np.stack([-gr * Ir, gr**2 * Ir], axis=-1)], axis=-2)
    return inertia(q, p) + R


def coulomb(qd, p):
    """(cf1 atan(kf qd1), cf2 atan(kf qd2)), shape (..., 2)."""
    cf = np.stack([_par(p, "cf1"), _par(p, "cf2")], axis=-1)
    return cf * np.arctan(_par(p, "kf")[..., None] * qd)


def coulomb_slope(qd, p):
    """dF_i/dqd_i = cf_i kf / (1 + (kf qd_i)^2), shape (..., 2)."""
    cf, kf = np.stack([_par(p, "cf1"), _par(p, "cf2")], axis=-1), _par(p, "kf")[..., None]
    return cf * kf / (1 + (kf * qd) ** 2)


def f_rest(x, tau, p):
    """The dynamics with the rotor and without the Coulomb torque, (..., 4)."""
    x = np.asarray(x, dtype=float)
    q, qd = x[..., :2], x[..., 2:]
    rhs = np.asarray(tau, dtype=float) - damping(p) * qd - coriolis(q, qd, p) - gravity(q, p)
    M = inertia_rotor(q, p)
    shape = np.broadcast_shapes(M.shape[:-2], rhs.shape[:-1])
    qdd = np.linalg.solve(np.broadcast_to(M, shape + (2, 2)), np.broadcast_to(rhs, shape + (2,))[..., None])[..., 0]
    return np.concatenate(np.broadcast_arrays(qd, qdd), axis=-1)


def f_friction(x, tau, p):
    """The continuous dynamics with the rotor and the Coulomb torque, (..., 4)."""
    x = np.asarray(x, dtype=float)
    q, qd = x[..., :2], x[..., 2:]
    return f_rest(x, np.asarray(tau, dtype=float) - coulomb(qd, p), p)


def implicit_step(x, u, p, dt, robot: str):
    """One step of the *_friction_implicit model (above)."""
    tau = torques(u, robot)
    h = np.asarray(dt, dtype=float)[..., None]
    x = np.asarray(x, dtype=float)
    rhs = lambda xx: f_rest(xx, tau, p)  # noqa: E731
    k1 = rhs(x)
    k2 = rhs(x + 0.5 * h * k1)
    k3 = rhs(x + 0.5 * h * k2)
    k4 = rhs(x + h * k3)
    xs = x + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    qs, vs = xs[..., :2], xs[..., 2:]
    A = inertia_rotor(qs, p) + h[..., None] * coulomb_slope(vs, p)[..., None, :] * np.eye(2)
    b = -h * coulomb(vs, p)
    shape = np.broadcast_shapes(A.shape[:-2], b.shape[:-1])
    delta = np.linalg.solve(np.broadcast_to(A, shape + (2, 2)), np.broadcast_to(b, shape + (2,))[..., None])[..., 0]
    return np.concatenate([qs + h * delta, vs + delta], axis=-1)


def random_friction_params(rng, n):
    """(n, 16) parameter vectors of random_params plus Coulomb friction cf1, cf2 U(0, 0.2) N m, a
    rotor Ir U(0, 1e-4) kg m^2 with gear ratio U(1, 8), and the slope kf = 100 s/rad (the
    benchmark's) in the even samples, U(10, 100) in the odd ones."""
    p = random_params(rng, n)
    p[:, _IDX["cf1"]] = rng.uniform(0.0, 0.2, n)
    p[:, _IDX["cf2"]] = rng.uniform(0.0, 0.2, n)
    p[:, _IDX["Ir"]] = rng.uniform(0.0, 1e-4, n)
    p[:, _IDX["gr"]] = rng.uniform(1.0, 8.0, n)
    p[:, _IDX["kf"]] = np.where(np.arange(n) % 2 == 0, 100.0, rng.uniform(10.0, 100.0, n))
    return p


def squash(v, u_min, u_max):
    """S(v) of eq. 3.2 as printed: (u_max-u_min)/2 tanh(2 v/(u_max-u_min)) + (u_max+u_min)/2."""
    v = np.asarray(v, dtype=float)
    width = np.asarray(u_max, dtype=float) - np.asarray(u_min, dtype=float)
    return width / 2 * np.tanh(2 * v / width) + (np.asarray(u_max) + np.asarray(u_min)) / 2


def clamp(u, u_min, u_max):
    """Naive clamping NC(u) of eq. 3.1 (infinite bounds: no clamp)."""
    return np.minimum(np.maximum(u, u_min), u_max)


def potential(q, p):
    q = np.asarray(q, dtype=float)
    _, _, _, a4, a5 = constants(p)
    return -a4 * np.cos(q[..., 0]) - a5 * np.cos(q[..., 0] + q[..., 1])


def energy(x, p):
    """Total mechanical energy 1/2 qd'M qd + V(q) (J), V = 0 at the pivot height."""
    x = np.asarray(x, dtype=float)
    q, qd = x[..., :2], x[..., 2:]
    M = inertia(q, p)
    kin = 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd)
    return kin + potential(q, p)


def quad(dx, W):
    return np.einsum("...i,...ij,...j->...", dx, W, dx)


def state_error(x, x_ref, periodic: bool = False):
    """x - x*; periodic: the angles' (q1, q2) errors as chords 2 sin((q - q*) / 2) of the unit circle."""
    e = np.asarray(x, dtype=float) - x_ref
    if periodic:
        e = np.concatenate([2.0 * np.sin(e[..., :2] / 2.0), e[..., 2:]], axis=-1)
    return e


def stage_cost(x, u, x_ref, P, R, periodic: bool = False, u_ref=None):
    """l(x, u) = e'P e + (u - u_ref)'R (u - u_ref) (section 4.3.2, no 1/2; u_ref None: zero),
    e = state_error(x, x*, periodic)."""
    du = np.asarray(u) if u_ref is None else np.asarray(u) - u_ref
    return quad(state_error(x, x_ref, periodic), P) + quad(du, R)


def unsquash(u, u_min, u_max):
    """v with squash(v) = u: (u_max-u_min)/2 artanh((2 u - u_max - u_min)/(u_max - u_min))."""
    width = np.asarray(u_max, dtype=float) - np.asarray(u_min, dtype=float)
    return width / 2 * np.arctanh((2 * np.asarray(u, dtype=float) - u_max - u_min) / width)


def terminal_cost(x, x_ref, P_N, periodic: bool = False):
    return quad(state_error(x, x_ref, periodic), P_N)


# ---------------------------------------------------------------------------------------------
# Central finite differences with error estimates
# ---------------------------------------------------------------------------------------------
#
# Central difference of a smooth g with step h:
#     D(h) = (g(z + h) - g(z - h)) / (2 h) = g'(z) + h^2 g'''(z) / 6 + O(h^4)      (truncation)
# and, if g is evaluated with absolute error <= eps_g |g|, the two evaluations add
#     |round-off| <= eps_g |g| / h.
# The sum h^2 |g'''| / 6 + eps_g |g| / h is smallest at h = (3 eps_g |g| / |g'''|)^(1/3), i.e.
# h ~ cbrt(eps) times the length scale on which g varies. That scale is ~1 in every variable
# here (angles: g is 2 pi-periodic; rates, torques: O(1-10) in SI units), so h_j = cbrt(eps)
# ~ 6e-6 for first derivatives (not cbrt(eps) |z_j|: scaling by |q| = 12 rad made h 12x too
# large and the truncation 144x larger, for no gain in round-off). Second derivatives obtained
# by differencing twice (step h in each direction) have truncation O(h^2 g'''') and round-off
# eps_g |g| / (h_j h_k), balanced at h ~ eps^(1/4) ~ 1.2e-4.
#
# Rather than guess |g'''| (or |g''''|), the truncation coefficient c of D(h) = g' + c h^2 is
# *measured* per entry by Richardson's argument at a coarse step H (where round-off is
# negligible but the expansion still holds): D(2H) - D(H) = 3 c H^2 + O(H^4), hence
#     truncation(h) ~= |D(2H) - D(H)| / 3 * (h / H)^2.
# ``FDResult.tol`` = SAFETY * (truncation + round-off). The round-off of one evaluation of g is
# modelled as eps_g * (|g| + |g_z| |z|) with eps_g = EVAL_ULPS * eps: the inputs and the
# intermediate sums (e.g. q1 + q2 before the sine) are rounded relative to |z|, which the term
# |g_z| |z| carries through to g, and the ~10^2 roundings along one RK4 step, each <= eps/2 and of
# random sign, accumulate to ~sqrt(100) / 2 = 5 ulps, rounded up to EVAL_ULPS = 8 (the 2x2 solve's
# condition number, <= ~130 over the sampled parameters, is already in |g_z|). SAFETY = 10 covers
# the O(H^4) remainder of the Richardson estimate and the crudeness of the round-off model. The
# analytic (generated) side adds its own round-off, a few ulps of |g'|: ``extra_rtol``.
# Resulting scale (relative to the largest entry): ~5e-8 for first derivatives, ~7e-5 for second
# derivatives of the dynamics; the observed errors stay below ~7 % of these bounds (printed in
# the terminal summary).

CBRT_EPS = EPS ** (1 / 3)  # ~6.1e-6: first derivatives
QRT_EPS = EPS ** (1 / 4)  # ~1.2e-4: second derivatives
COARSE_JAC = 1e-3  # Richardson step H for the truncation estimate of first derivatives
COARSE_HESS = 3e-3  # and of second derivatives (H >> h, yet small enough to be asymptotic)
EVAL_ULPS = 8.0
SAFETY = 10.0


class FDResult:
    """A finite-difference estimate ``value`` with its per-entry error bound ``tol``."""

    def __init__(self, value, tol):
        self.value = value
        self.tol = tol

    def check(self, analytic, extra_rtol: float = 0.0):
        """(max |analytic - value|, max of error / allowed) with allowed = tol + extra_rtol |value|
        (extra_rtol: the analytic side's own round-off)."""
        err = np.abs(np.asarray(analytic) - self.value)
        allowed = self.tol + extra_rtol * np.abs(self.value) + np.finfo(float).tiny
        return float(err.max()), float((err / allowed).max())


def steps(z, rel):
    """Steps h_j = rel in every component (the variables are angles, rates and torques of order
    1-10 in SI units, and the dynamics vary on a scale of ~1 rad in the angles -- they are
    2 pi-periodic -- so no |z_j| scaling), rounded so that z +- h is exactly representable."""
    z = np.asarray(z, dtype=float)
    return (z + rel) - z


def jacobian(F, z, h):
    """Central-difference Jacobian of F: (..., n) -> (..., m); returns ((..., m, n), max |F| over
    the stencil (..., m))."""
    z = np.asarray(z, dtype=float)
    h = np.broadcast_to(h, z.shape)
    n = z.shape[-1]
    dz = np.moveaxis(np.eye(n) * h[..., None, :], -2, 0)  # (n, ..., n): entry j is h_j e_j
    Fp, Fm = F(z + dz), F(z - dz)  # (n, ..., m)
    D = (Fp - Fm) / (2 * np.moveaxis(h, -1, 0)[..., None])
    return np.moveaxis(D, 0, -1), np.maximum(np.abs(Fp), np.abs(Fm)).max(axis=0)


def _evaluation_scale(Fabs, J, z):
    """Magnitude that the round-off of one evaluation of F scales with: |F| + |J| |z| (the
    inputs and the intermediate sums such as q1 + q2 are themselves rounded relative to |z|)."""
    return Fabs + np.einsum("...mn,...n->...m", np.abs(J), np.abs(z))


def jacobian_fd(F, z, rel=CBRT_EPS, coarse=COARSE_JAC) -> FDResult:
    """Jacobian of F at z with the error bound derived above."""
    h, H = steps(z, rel), steps(z, coarse)
    J, Fabs = jacobian(F, z, h)
    J1, _ = jacobian(F, z, H)
    J2, _ = jacobian(F, z, 2 * H)
    trunc = np.abs(J2 - J1) / 3 * ((h / H) ** 2)[..., None, :]
    scale = _evaluation_scale(Fabs, J, z)
    roundoff = EVAL_ULPS * EPS * scale[..., :, None] / h[..., None, :]
    return FDResult(J, SAFETY * (trunc + roundoff))


def gradient_fd(phi, z, **kw) -> FDResult:
    """Gradient of a scalar phi: (..., n) -> (...)."""
    r = jacobian_fd(lambda zz: np.asarray(phi(zz))[..., None], z, **kw)
    return FDResult(r.value[..., 0, :], r.tol[..., 0, :])


def _hessian(phi, z, h):
    """Four-point central second differences of a scalar phi; returns (..., n, n) and
    max |phi| over the stencil."""
    z = np.asarray(z, dtype=float)
    h = np.broadcast_to(h, z.shape)
    n = z.shape[-1]
    dz = np.moveaxis(np.eye(n) * h[..., None, :], -2, 0)  # (n, ..., n)
    a = dz[:, None]  # (n, 1, ..., n): step along j
    b = dz[None, :]  # (1, n, ..., n): step along k
    vals = [phi(z + sa * a + sb * b) for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    hj = np.moveaxis(h, -1, 0)
    Hs = (vals[0] - vals[1] - vals[2] + vals[3]) / (4 * hj[:, None] * hj[None, :])  # (n, n, ...)
    scale = np.max([np.abs(v) for v in vals], axis=0).max(axis=(0, 1))
    return np.moveaxis(Hs, (0, 1), (-2, -1)), scale


def hessian_fd(phi, z, rel=QRT_EPS, coarse=COARSE_HESS) -> FDResult:
    """Hessian of a scalar phi (..., n) -> (...) with its derived error bound. Round-off of the
    four-point formula: 4 evaluations each off by eps_g * scale, over 4 h_j h_k."""
    h, H = steps(z, rel), steps(z, coarse)
    Hh, phiabs = _hessian(phi, z, h)
    H1, _ = _hessian(phi, z, H)
    H2, _ = _hessian(phi, z, 2 * H)
    ratio = h / H
    trunc = np.abs(H2 - H1) / 3 * ratio[..., :, None] * ratio[..., None, :]
    g, _ = jacobian(lambda zz: np.asarray(phi(zz))[..., None], z, h)
    scale = _evaluation_scale(phiabs[..., None], g, z)[..., 0]
    roundoff = EVAL_ULPS * EPS * scale[..., None, None] / (h[..., :, None] * h[..., None, :])
    return FDResult(Hh, SAFETY * (trunc + roundoff))


def _contracted(F, z, lam, h_in, h_out):
    """Central FD (step h_out) of z -> lam' J_F(z), J_F itself a central FD (step h_in)."""
    lam = np.asarray(lam, dtype=float)

    def g(zz):
        J, _ = jacobian(F, zz, h_in)
        return np.einsum("...m,...mn->...n", lam, J)

    Hs, _ = jacobian(g, z, h_out)
    return Hs


def hessian_contracted_fd(F, z, lam, rel=QRT_EPS, coarse=COARSE_HESS) -> FDResult:
    """Hessian of the scalar lam'F(z) as the central FD of the (central FD) Jacobian of F
    contracted with lam.

    Round-off: the inner Jacobian carries eps_g |lam|'scale_F / h_k, differencing it over 2 h_j
    gives eps_g |lam|'scale_F / (h_j h_k). Truncation by Richardson as above (both steps scaled
    together, so D(h) = H + c h^2 + O(h^4))."""
    h, H = steps(z, rel), steps(z, coarse)
    Hh = _contracted(F, z, lam, h, h)
    H1 = _contracted(F, z, lam, H, H)
    H2 = _contracted(F, z, lam, 2 * H, 2 * H)
    ratio = h / H
    trunc = np.abs(H2 - H1) / 3 * ratio[..., :, None] * ratio[..., None, :]
    J, Fabs = jacobian(F, z, steps(z, CBRT_EPS))
    lam_scale = np.einsum("...m,...m->...", np.abs(lam), _evaluation_scale(Fabs, J, z))
    roundoff = EVAL_ULPS * EPS * lam_scale[..., None, None] / (h[..., :, None] * h[..., None, :])
    return FDResult(Hh, SAFETY * (trunc + roundoff))


# ---------------------------------------------------------------------------------------------
# Random samples for the tests
# ---------------------------------------------------------------------------------------------

def random_params(rng, n):
    """(n, 11) physical parameter vectors perturbed around Table 4.1: masses, lengths and
    inertias scaled by U(0.6, 1.4), centres of mass inside the links, g within 10 %, damping in
    [0, 0.5] N m s/rad."""
    p = np.tile(DEFAULT_PARAMS, (n, 1))
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    p[:, _IDX["g"]] *= u(0.9, 1.1)
    for i in ("1", "2"):
        m = p[:, _IDX["m" + i]] * u(0.6, 1.4)
        length = p[:, _IDX["l" + i]] * u(0.6, 1.4)
        p[:, _IDX["m" + i]] = m
        p[:, _IDX["l" + i]] = length
        p[:, _IDX["d" + i]] = length * u(0.3, 0.7)
        p[:, _IDX["I" + i]] = m * length**2 / 12 * u(0.6, 1.4)
        p[:, _IDX["b" + i]] = u(0.0, 0.5)
    return p


def random_spd(rng, n, size, floor=0.1):
    """(n, size, size) symmetric positive definite matrices A A'/size + floor I."""
    A = rng.normal(size=(n, size, size))
    return A @ np.swapaxes(A, -1, -2) / size + floor * np.eye(size)


def random_states(rng, n, angle=4 * np.pi, rate=20.0):
    """(n, 4) states: angles U(-angle, angle) (several turns), rates U(-rate, rate) rad/s."""
    return np.concatenate([rng.uniform(-angle, angle, (n, 2)), rng.uniform(-rate, rate, (n, 2))], axis=1)


def value_tol(F_abs, J, z):
    """Allowed |a - b| between two independent evaluations of the same value F(z): each is off
    by at most eps_g (|F| + |F_z| |z|) (see above), so twice that, times SAFETY.
    F_abs (..., m), J (..., m, n), z (..., n)."""
    return 2 * SAFETY * EVAL_ULPS * EPS * _evaluation_scale(np.asarray(F_abs, dtype=float), J, z)


#: Worst observed (max |error|, max error/allowed) per check, filled by the tests and printed
#: by tests/conftest.py in the terminal summary.
WORST: dict[str, tuple[float, float]] = {}


def record(check: str, err: float, ratio: float) -> None:
    old = WORST.get(check, (0.0, 0.0))
    WORST[check] = (max(old[0], err), max(old[1], ratio))
