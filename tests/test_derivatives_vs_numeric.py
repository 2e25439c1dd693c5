"""CI reference check: the generated functions against the independent NumPy model of eq. 4.1.

For every robot (pendubot, acrobot, full) and integrator (euler, rk4), the RK4 pendubot and
acrobot with the cost periodic in the angles (pendubot_periodic, acrobot_periodic), and the models
whose step treats the Coulomb friction linearly implicitly (pendubot_friction_implicit,
acrobot_friction_implicit; rk4, with friction, a rotor and the slope kf = 100 in half the samples,
half the states with |qd| <= 0.01 rad/s where the law is steep), at N_SAMPLES seeded random
(state, input, parameter vector, dt) samples:
  * x_next (step, knot) against the reference step;
  * F_x, F_u against central differences of the reference step;
  * l, l_x, l_u, l_xx, l_uu, l_ux against central differences of the reference cost;
  * H_xx, H_uu, H_ux (knot_hess) against the FD of the FD Jacobian contracted with lam;
  * the squashed knot_sq / knot_hess_sq (u = S(v), cost on v) likewise;
  * terminal cost derivatives; single forward-sweep steps fwd_step / fwd_step_sq;
and, at random trajectories, the horizon-wide functions against the per-knot ones and the
rollouts against a Python loop over the reference step.

Tolerances are derived in tests/reference_model.py (section "Central finite differences with
error estimates"): truncation measured by Richardson at a coarse step, round-off from the
magnitudes involved, times a safety factor. Every check records its worst error and worst
error/allowed ratio (printed in the terminal summary by tests/conftest.py).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest

import reference_model as ref
from ddp_runtime import load_model
from ddp_runtime.types import Bounds, CostWeights
from ddp_runtime.arm.params import PhysicalParams

ROBOTS = ("pendubot", "acrobot", "full")
INTEGRATORS = ("euler", "rk4")
#: the rigid arms with the cost periodic in the angles (RK4 only): same dynamics, chord errors; and
#: the implicit friction models (RK4 only)
COMBOS = ([(r, i) for r in ROBOTS for i in INTEGRATORS] + [("pendubot_periodic", "rk4"), ("acrobot_periodic", "rk4")]
          + [(r, "rk4") for r in ref.IMPLICIT_MODELS])
N_SAMPLES = 200  # per (robot, integrator): 2000 samples in all
HORIZON = 300  # the compiled horizon (codegen.fingerprint.DEFAULT_HORIZONS)
#: The generated derivatives' own round-off relative to their size (a few ulps, times SAFETY).
ANALYTIC_RTOL = ref.SAFETY * ref.EVAL_ULPS * ref.EPS
#: Horizon-wide vs per-knot generated functions: the same expression graph evaluated by the same
#: C code (map over the knot function), so they agree to round-off of the outputs themselves.
SAME_CODE_RTOL = 1e-12

pytestmark = pytest.mark.parametrize("robot,integrator", COMBOS, ids=[f"{r}-{i}" for r, i in COMBOS])


def _params(p) -> PhysicalParams:
    return PhysicalParams(**dict(zip(ref.PARAM_ORDER, map(float, p))))


#: Richardson's coarse steps H for the implicit models: the atan law varies on the scale 1/kf = 0.01
#: rad/s in the rates (everything else on ~1), and the truncation estimate needs H well inside
#: that scale: H / 10 gives H kf = 0.01 (Jacobians) and 0.03 (Hessians), where the error
#: expansion holds, while the coarse differences' round-off (eps |g| / H^2 <= 3e-9 |g|) stays small.
IMPLICIT_COARSE = dict(jac=ref.COARSE_JAC / 10, hess=ref.COARSE_HESS / 10)


def _jac_fd(robot, F, z):
    if robot in ref.IMPLICIT_MODELS:
        return ref.jacobian_fd(F, z, coarse=IMPLICIT_COARSE["jac"])
    return ref.jacobian_fd(F, z)


def _hess_fd(robot, F, z, lam):
    if robot in ref.IMPLICIT_MODELS:
        return ref.hessian_contracted_fd(F, z, lam, coarse=IMPLICIT_COARSE["hess"])
    return ref.hessian_contracted_fd(F, z, lam)


def _random_params(robot, rng, n):
    """(n, 16) parameter vectors: the rigid arm's, or with friction and a rotor for the implicit models."""
    return ref.random_friction_params(rng, n) if robot in ref.IMPLICIT_MODELS else ref.random_params(rng, n)


def _random_states(robot, rng, n, **kw):
    """ref.random_states; for the implicit models every other state's rates in [-0.01, 0.01] rad/s
    (the atan law's steep part at kf = 100)."""
    x = ref.random_states(rng, n, **kw)
    if robot in ref.IMPLICIT_MODELS:
        x[1::2, 2:] = rng.uniform(-0.01, 0.01, (len(x[1::2]), 2))
    return x


@functools.lru_cache(maxsize=None)
def _model(robot, integrator):
    return load_model(robot, integrator)


@dataclass
class Samples:
    robot: str
    integrator: str
    nu: int
    x: np.ndarray  # (S, 4)
    u: np.ndarray  # (S, nu), also used as v for the squashed functions
    p: np.ndarray  # (S, 11)
    dt: np.ndarray  # (S,)
    P: np.ndarray  # (S, 4, 4) SPD
    R: np.ndarray  # (S, nu, nu) SPD
    P_N: np.ndarray  # (S, 4, 4) SPD
    x_ref: np.ndarray  # (S, 4)
    lam: np.ndarray  # (S, 4)
    u_min: np.ndarray  # (S, nu) < 0
    u_max: np.ndarray  # (S, nu) > 0
    u_ref: np.ndarray  # (S, nu) the cost's control reference, inside (u_min, u_max)

    @property
    def v_ref(self):
        """The squashed cost's reference: S^-1(u_ref) (the cost is on v)."""
        return ref.unsquash(self.u_ref, self.u_min, self.u_max)

    @property
    def z(self):
        return np.concatenate([self.x, self.u], axis=-1)

    def weights(self, i) -> CostWeights:
        return CostWeights(self.P[i], self.R[i], self.P_N[i], self.x_ref[i], self.u_ref[i])

    def bounds(self, i) -> Bounds:
        return Bounds(self.u_min[i], self.u_max[i])

    # reference maps of z = [x; u] (or [x; v]) over the whole batch, stencil axes in front
    def F(self, z):
        return ref.step(z[..., :4], z[..., 4:], self.p, self.dt, self.robot, self.integrator)

    def F_sq(self, z):
        u = ref.squash(z[..., 4:], self.u_min, self.u_max)
        return ref.step(z[..., :4], u, self.p, self.dt, self.robot, self.integrator)

    def cost(self, z):
        return ref.stage_cost(z[..., :4], z[..., 4:], self.x_ref, self.P, self.R, self.periodic, self.u_ref)

    def cost_sq(self, z):
        """The squashed functions' cost, on v: (v - v_ref)'R(v - v_ref)."""
        return ref.stage_cost(z[..., :4], z[..., 4:], self.x_ref, self.P, self.R, self.periodic, self.v_ref)

    @property
    def periodic(self) -> bool:
        return self.robot in ref.PERIODIC


@functools.lru_cache(maxsize=None)
def samples(robot, integrator) -> Samples:
    rng = np.random.default_rng(1000 + COMBOS.index((robot, integrator)))
    S, nu = N_SAMPLES, ref.nu_of(robot)
    s = Samples(
        robot, integrator, nu,
        x=_random_states(robot, rng, S),  # angles in [-4 pi, 4 pi], rates in [-20, 20] rad/s
        u=rng.uniform(-10.0, 10.0, (S, nu)),  # N m
        p=_random_params(robot, rng, S),
        dt=rng.uniform(0.005, 0.02, S),
        P=ref.random_spd(rng, S, 4), R=ref.random_spd(rng, S, nu), P_N=ref.random_spd(rng, S, 4),
        x_ref=np.array([np.pi, 0, 0, 0]) + ref.random_states(rng, S, angle=0.5, rate=1.0),
        lam=rng.normal(size=(S, 4)) * rng.uniform(0.1, 10.0, (S, 1)),
        u_min=-rng.uniform(0.5, 10.0, (S, nu)), u_max=rng.uniform(0.5, 10.0, (S, nu)), u_ref=np.zeros((S, nu)),
    )
    s.u_ref = s.u_min + (s.u_max - s.u_min) * rng.uniform(0.1, 0.9, (S, nu))
    return s


def _stack(outs):
    return [np.array(a) for a in zip(*outs)]


@functools.lru_cache(maxsize=None)
def generated_knots(robot, integrator, squashed: bool):
    """KnotDerivatives fields stacked over the samples (through the public Model API)."""
    s, m = samples(robot, integrator), _model(robot, integrator)
    outs = []
    for i in range(N_SAMPLES):
        d = m.knot(s.x[i], s.u[i], s.weights(i), params=_params(s.p[i]), dt=s.dt[i],
                   squash=s.bounds(i) if squashed else None)
        outs.append((d.x_next, d.F_x, d.F_u, d.l, d.l_x, d.l_u, d.l_xx, d.l_uu, d.l_ux))
    return _stack(outs)


@functools.lru_cache(maxsize=None)
def generated_hess(robot, integrator, squashed: bool):
    s, m = samples(robot, integrator), _model(robot, integrator)
    outs = []
    for i in range(N_SAMPLES):
        h = m.knot_hess(s.x[i], s.u[i], s.lam[i], params=_params(s.p[i]), dt=s.dt[i],
                        squash=s.bounds(i) if squashed else None)
        outs.append((h.H_xx, h.H_uu, h.H_ux))
    return _stack(outs)


def _check(name, analytic, fd: ref.FDResult, rtol=ANALYTIC_RTOL):
    err, ratio = fd.check(analytic, extra_rtol=rtol)
    ref.record(name, err, ratio)
    assert ratio <= 1.0, f"{name}: max |err| {err:.3e}, {ratio:.3g} x the derived tolerance"


def _check_values(name, a, b, tol):
    err = np.abs(np.asarray(a) - np.asarray(b))
    ratio = float((err / (tol + np.finfo(float).tiny)).max())
    ref.record(name, float(err.max()), ratio)
    assert ratio <= 1.0, f"{name}: max |err| {err.max():.3e}, {ratio:.3g} x the derived tolerance"


def _blocks_xu(H, nu):
    """Split an (..., 4+nu, 4+nu) Hessian of z = [x; u] into (H_xx, H_uu, H_ux)."""
    return H[..., :4, :4], H[..., 4:, 4:], H[..., 4:, :4]


# ---------------------------------------------------------------------------------------------
# per-knot functions
# ---------------------------------------------------------------------------------------------

def test_step_matches_reference(robot, integrator):
    s, m = samples(robot, integrator), _model(robot, integrator)
    xn_ref = s.F(s.z)
    J = _jac_fd(robot, s.F, s.z).value
    tol = ref.value_tol(np.abs(xn_ref), J, s.z)
    gen = np.array([m.step(s.x[i], s.u[i], params=_params(s.p[i]), dt=s.dt[i]) for i in range(N_SAMPLES)])
    _check_values("step x_next", gen, xn_ref, tol)
    _check_values("knot x_next", generated_knots(robot, integrator, False)[0], xn_ref, tol)
    # squashed: x_next = F(x, S(v))
    xn_sq = s.F_sq(s.z)
    J_sq = _jac_fd(robot, s.F_sq, s.z).value
    _check_values("knot_sq x_next", generated_knots(robot, integrator, True)[0], xn_sq,
                  ref.value_tol(np.abs(xn_sq), J_sq, s.z))


def test_dynamics_jacobians(robot, integrator):
    s = samples(robot, integrator)
    _, F_x, F_u, *_ = generated_knots(robot, integrator, False)
    fd = _jac_fd(robot, s.F, s.z)
    _check("knot F_x", F_x, ref.FDResult(fd.value[..., :4], fd.tol[..., :4]))
    _check("knot F_u", F_u, ref.FDResult(fd.value[..., 4:], fd.tol[..., 4:]))


def test_step_jacobians_equal_the_knot(robot, integrator):
    """Model.step_jacobians (step_jac: the state filters' step without a cost expansion) returns
    the knot's x_next, F_x, F_u bit for bit (the same expressions, generated twice)."""
    s, m = samples(robot, integrator), _model(robot, integrator)
    xn, F_x, F_u, *_ = generated_knots(robot, integrator, False)
    for i in range(N_SAMPLES):
        d = m.step_jacobians(s.x[i], s.u[i], params=_params(s.p[i]), dt=s.dt[i])
        np.testing.assert_array_equal(d.x_next, xn[i])
        np.testing.assert_array_equal(d.F_x, F_x[i])
        np.testing.assert_array_equal(d.F_u, F_u[i])


def test_step_parameter_jacobian(robot, integrator):
    """step_jac's F_p (nx, np) against central differences of the reference step in every
    parameter the model's expressions use (the manifest's fixed ones are omitted: their columns
    are zero by construction)."""
    s, m = samples(robot, integrator), _model(robot, integrator)
    names = m.param_names
    free = [i for i, p in enumerate(m.info["params"]) if not p.get("fixed")]
    ref_cols = [ref.PARAM_ORDER.index(names[i]) for i in free]
    x, u, dt = s.x, s.u, s.dt
    # the differences are taken in w = p / scale (scale: each parameter's largest sampled
    # magnitude), so that the steps of ref.steps (absolute, sized for variables of order 1) suit
    # a rotor inertia of 1e-4 kg m^2 as well as g; dF/dp = dF/dw / scale
    scale = np.abs(s.p[:, ref_cols]).max(axis=0)
    scale[scale == 0] = 1.0

    def F_of_w(w):
        full = np.broadcast_to(s.p, w.shape[:-1] + (s.p.shape[-1],)).copy()
        full[..., ref_cols] = w * scale
        return ref.step(x, u, full, dt, robot, integrator)

    fd = _jac_fd(robot, F_of_w, s.p[:, ref_cols] / scale)
    fd = ref.FDResult(fd.value / scale, fd.tol / scale)
    gen = np.array([m.step_jacobians(s.x[i], s.u[i], params=_params(s.p[i]), dt=s.dt[i]).F_p[:, free]
                    for i in range(N_SAMPLES)])
    _check("step_jac F_p", gen, fd)


def test_cost_derivatives(robot, integrator):
    s = samples(robot, integrator)
    _, _, _, l, l_x, l_u, l_xx, l_uu, l_ux = generated_knots(robot, integrator, False)
    _check_cost(s, "knot", s.cost, l, l_x, l_u, l_xx, l_uu, l_ux)


def _check_cost(s, tag, cost, l, l_x, l_u, l_xx, l_uu, l_ux):
    z = s.z
    g = ref.gradient_fd(cost, z)
    _check_values(f"{tag} l", l, cost(z), ref.value_tol(np.abs(cost(z))[..., None], g.value[..., None, :], z)[..., 0])
    _check(f"{tag} l_x", l_x, ref.FDResult(g.value[..., :4], g.tol[..., :4]))
    _check(f"{tag} l_u", l_u, ref.FDResult(g.value[..., 4:], g.tol[..., 4:]))
    H = ref.hessian_fd(cost, z)
    for name, a, v, t in zip(("l_xx", "l_uu", "l_ux"), (l_xx, l_uu, l_ux), _blocks_xu(H.value, s.nu),
                             _blocks_xu(H.tol, s.nu)):
        _check(f"{tag} {name}", a, ref.FDResult(v, t))


def test_dynamics_hessians(robot, integrator):
    s = samples(robot, integrator)
    H = _hess_fd(robot, s.F, s.z, s.lam)
    for name, a, v, t in zip(("H_xx", "H_uu", "H_ux"), generated_hess(robot, integrator, False),
                             _blocks_xu(H.value, s.nu), _blocks_xu(H.tol, s.nu)):
        _check(f"knot_hess {name}", a, ref.FDResult(v, t))


def test_squashed_knot(robot, integrator):
    """knot_sq: derivatives wrt v of F(x, S(v)), cost on v (eq. 3.2 and the remark after it)."""
    s = samples(robot, integrator)
    _, F_x, F_v, l, l_x, l_v, l_xx, l_vv, l_vx = generated_knots(robot, integrator, True)
    fd = _jac_fd(robot, s.F_sq, s.z)
    _check("knot_sq F_x", F_x, ref.FDResult(fd.value[..., :4], fd.tol[..., :4]))
    _check("knot_sq F_v", F_v, ref.FDResult(fd.value[..., 4:], fd.tol[..., 4:]))
    _check_cost(s, "knot_sq", s.cost_sq, l, l_x, l_v, l_xx, l_vv, l_vx)
    # chain rule sanity: F_v = F_u(x, S(v)) S'(v), S'(v) = 1 - tanh^2(2 v / (u_max - u_min))
    width = s.u_max - s.u_min
    dS = 1 - np.tanh(2 * s.u / width) ** 2
    z_u = np.concatenate([s.x, ref.squash(s.u, s.u_min, s.u_max)], axis=-1)
    F_u = _jac_fd(robot, s.F, z_u)
    _check("knot_sq F_v = F_u S'", F_v, ref.FDResult(F_u.value[..., 4:] * dS[..., None, :],
                                                   F_u.tol[..., 4:] * dS[..., None, :]))


def test_squashed_hessians(robot, integrator):
    s = samples(robot, integrator)
    H = _hess_fd(robot, s.F_sq, s.z, s.lam)
    for name, a, v, t in zip(("H_xx", "H_vv", "H_vx"), generated_hess(robot, integrator, True),
                             _blocks_xu(H.value, s.nu), _blocks_xu(H.tol, s.nu)):
        _check(f"knot_hess_sq {name}", a, ref.FDResult(v, t))


def test_terminal_cost(robot, integrator):
    s, m = samples(robot, integrator), _model(robot, integrator)
    out = [m.terminal(s.x[i], s.weights(i)) for i in range(N_SAMPLES)]
    lf, lf_x, lf_xx = (np.array(a) for a in zip(*out))
    phi = lambda xx: ref.terminal_cost(xx, s.x_ref, s.P_N, s.periodic)  # noqa: E731
    g = ref.gradient_fd(phi, s.x)
    _check_values("terminal l_f", lf, phi(s.x), ref.value_tol(np.abs(phi(s.x))[..., None], g.value[..., None, :], s.x)[..., 0])
    _check("terminal l_f_x", lf_x, g)
    _check("terminal l_f_xx", lf_xx, ref.hessian_fd(phi, s.x))


def test_forward_steps(robot, integrator):
    """fwd_step (u = NC(ubar + alpha k + K (x - xbar))) and fwd_step_sq (u = S(...), cost on v),
    with every fourth sample unbounded (+-inf = no clamp) for fwd_step."""
    s, m = samples(robot, integrator), _model(robot, integrator)
    rng = np.random.default_rng(7 + COMBOS.index((robot, integrator)))
    S, nu = N_SAMPLES, s.nu
    xbar = s.x + rng.normal(scale=0.1, size=s.x.shape)
    ubar, kff = rng.uniform(-8, 8, (S, nu)), rng.normal(size=(S, nu))
    K = rng.normal(scale=0.5, size=(S, nu, 4))
    alpha = rng.uniform(0, 1, S)
    lo, hi = s.u_min.copy(), s.u_max.copy()
    lo[::4], hi[::4] = -np.inf, np.inf
    ctrl = ubar + alpha[:, None] * kff + np.einsum("sij,sj->si", K, s.x - xbar)
    for name, fn_name in (("fwd_step", "fwd_step"), ("fwd_step_sq", "fwd_step_sq")):
        fn = m.fn(fn_name)
        if name == "fwd_step":
            bl, bh = lo, hi
            u_app, u_cost = ref.clamp(ctrl, bl, bh), ref.clamp(ctrl, bl, bh)
            c_ref = s.u_ref
        else:
            bl, bh = s.u_min, s.u_max
            u_app, u_cost = ref.squash(ctrl, bl, bh), ctrl
            c_ref = s.v_ref
        no_bounds = [np.full(4, -np.inf), np.full(4, np.inf), np.zeros(4), np.zeros(4), 1.0]  # tests/test_constrained.py
        outs = [fn(s.x[i], xbar[i], ubar[i], kff[i], K[i].reshape(-1, order="F"), alpha[i], s.p[i], s.dt[i],
                   s.x_ref[i], s.P[i], s.R[i], c_ref[i], *no_bounds, bl[i], bh[i], np.zeros(0), np.zeros(0))
                for i in range(S)]
        outs = [np.array([o[j] for o in outs])[..., 0] for j in range(len(outs[0]))]
        z = np.concatenate([s.x, u_app], axis=-1)
        xn = s.F(z)
        J = ref.jacobian_fd(s.F, z).value
        # the control itself: ~ a few roundings of ubar + alpha k + K (x - xbar)
        u_tol = 2 * ref.SAFETY * ref.EVAL_ULPS * ref.EPS * (
            np.abs(ubar) + np.abs(alpha[:, None] * kff) + np.einsum("sij,sj->si", np.abs(K), np.abs(s.x) + np.abs(xbar)))
        xn_tol = ref.value_tol(np.abs(xn), J, z) + np.einsum("sij,sj->si", np.abs(J[..., 4:]), u_tol)
        _check_values(f"{name} x_next", outs[0], xn, xn_tol)
        l_ref = ref.stage_cost(s.x, u_cost, s.x_ref, s.P, s.R, s.periodic, c_ref)
        du = np.abs(u_cost - c_ref) + np.abs(u_cost) + np.abs(c_ref)  # the difference's own rounding
        l_tol = 2 * ref.SAFETY * ref.EVAL_ULPS * ref.EPS * (
            ref.quad(np.abs(s.x - s.x_ref), np.abs(s.P)) + ref.quad(du, np.abs(s.R))
            + 2 * np.einsum("si,sij,sj->s", du, np.abs(s.R), u_tol))
        if name == "fwd_step":
            _check_values("fwd_step u", outs[1], u_cost, u_tol)
            _check_values("fwd_step l", outs[2][..., 0], l_ref, l_tol)
        else:
            _check_values("fwd_step_sq v", outs[1], ctrl, u_tol)
            _check_values("fwd_step_sq u", outs[2], u_app, u_tol)
            _check_values("fwd_step_sq l", outs[3][..., 0], l_ref, l_tol)


# ---------------------------------------------------------------------------------------------
# horizon-wide functions
# ---------------------------------------------------------------------------------------------

def _same(name, a, b):
    a, b = np.asarray(a), np.asarray(b)
    err = np.abs(a - b)
    allowed = SAME_CODE_RTOL * np.maximum(1.0, np.abs(b))
    ref.record(name, float(err.max()), float((err / allowed).max()))
    np.testing.assert_array_less(err, allowed + np.finfo(float).tiny, err_msg=name)


def _trajectory(robot, integrator, seed):
    rng = np.random.default_rng(seed + COMBOS.index((robot, integrator)))
    nu, N = ref.nu_of(robot), HORIZON
    return dict(
        rng=rng,
        X=_random_states(robot, rng, N + 1, angle=2 * np.pi, rate=10.0),
        U=rng.uniform(-10, 10, (N, nu)),
        p=_random_params(robot, rng, 1)[0],
        dt=float(rng.uniform(0.005, 0.02)),
        P_seq=ref.random_spd(rng, N, 4),
        w=CostWeights(ref.random_spd(rng, 1, 4)[0], ref.random_spd(rng, 1, nu)[0], ref.random_spd(rng, 1, 4)[0],
                      np.array([np.pi, 0.0, 0.0, 0.0])),
        bounds=Bounds(-rng.uniform(0.5, 10, nu), rng.uniform(0.5, 10, nu)),
        LAM=rng.normal(size=(N, 4)),
    )


FIELDS = ("x_next", "F_x", "F_u", "l", "l_x", "l_u", "l_xx", "l_uu", "l_ux")


def test_horizon_matches_knots(robot, integrator):
    """horizon_300 / horizon_sq_300 (through Model.horizon) equal the per-knot knot / knot_sq."""
    m = _model(robot, integrator)
    t = _trajectory(robot, integrator, 300)
    X, U, params, dt, w, Ps = t["X"], t["U"], _params(t["p"]), t["dt"], t["w"], t["P_seq"]
    assert m.library.has(f"horizon_{HORIZON}") and m.library.has(f"horizon_sq_{HORIZON}")
    for squash, tag in ((None, "horizon_300"), (t["bounds"], "horizon_sq_300")):
        H = m.horizon(X, U, w, params=params, dt=dt, P_seq=Ps, squash=squash)
        knots = [m.knot(X[k], U[k], w, params=params, dt=dt, P=Ps[k], squash=squash) for k in range(HORIZON)]
        for f in FIELDS:
            _same(f"{tag} {f} vs knot", getattr(H, f), np.array([getattr(d, f) for d in knots]))
        # and x_next against the reference directly
        u_app = U if squash is None else ref.squash(U, squash.u_min, squash.u_max)
        z = np.concatenate([X[:-1], u_app], axis=-1)
        F = lambda zz: ref.step(zz[..., :4], zz[..., 4:], t["p"], dt, robot, integrator)  # noqa: E731
        xn = F(z)
        _check_values(f"{tag} x_next vs reference", H.x_next, xn,
                      ref.value_tol(np.abs(xn), ref.jacobian_fd(F, z).value, z))


def test_horizon_hess_matches_knots(robot, integrator):
    m = _model(robot, integrator)
    t = _trajectory(robot, integrator, 600)
    X, U, LAM, nu, N = t["X"][:-1], t["U"], t["LAM"], ref.nu_of(robot), HORIZON
    H_xx, H_uu, H_ux = m.fn(f"horizon_hess_{N}")(X.T, U.T, t["p"], t["dt"], LAM.T)
    assert H_xx.shape == (4, 4 * N) and H_uu.shape == (nu, nu * N) and H_ux.shape == (nu, 4 * N)
    params = _params(t["p"])
    for k in range(N):
        h = m.knot_hess(X[k], U[k], LAM[k], params=params, dt=t["dt"])
        _same("horizon_hess_300 H_xx vs knot_hess", H_xx[:, 4 * k:4 * k + 4], h.H_xx)
        _same("horizon_hess_300 H_uu vs knot_hess", H_uu[:, nu * k:nu * k + nu], h.H_uu)
        _same("horizon_hess_300 H_ux vs knot_hess", H_ux[:, 4 * k:4 * k + 4], h.H_ux)


# ---------------------------------------------------------------------------------------------
# rollouts
# ---------------------------------------------------------------------------------------------

def _reference_rollout(x0, Xbar, Ubar, kff, K, alpha, p, dt, x_ref, Ps, R, P_N, lo, hi, robot, integrator, squash,
                       c_ref=None):
    """The forward sweep of eqs. 2.17-2.18 with 3.1 (clamp) or 3.2 (squash), cost on the applied
    (resp. unsquashed) control about c_ref (None: zero), plus the terminal cost."""
    N = Ubar.shape[0]
    X = np.empty((N + 1, 4))
    X[0] = x0
    V, Uapp, J = np.empty_like(Ubar), np.empty_like(Ubar), 0.0
    for i in range(N):
        ctrl = Ubar[i] + alpha * kff[i] + K[i] @ (X[i] - Xbar[i])
        u = ref.squash(ctrl, lo, hi) if squash else ref.clamp(ctrl, lo, hi)
        V[i], Uapp[i] = ctrl, u
        J += ref.stage_cost(X[i], ctrl if squash else u, x_ref, Ps[i], R, robot in ref.PERIODIC, c_ref)
        X[i + 1] = ref.step(X[i], u, p, dt, robot, integrator)
    J += ref.terminal_cost(X[N], x_ref, P_N, robot in ref.PERIODIC)
    return X, V, Uapp, J


def _propagated(A, delta):
    """Worst-case linearised accumulation of per-step disagreements delta_j (N, 4) through the
    closed-loop step Jacobians A_j (N, 4, 4): b_k = sum_{j<k} |A_{k-1} ... A_{j+1}| delta_j.
    (Two implementations that differ by delta_j in step j differ at knot k by that much
    propagated; |.| of the actual transition matrices, not a product of norms, keeps it tight.)"""
    N = A.shape[0]
    b = np.zeros((N + 1, 4))
    Phi = np.zeros((0, 4, 4))
    for k in range(N):
        Phi = np.concatenate([A[k] @ Phi, np.eye(4)[None]], axis=0)  # Phi[j] = A_k ... A_{j+1}
        b[k + 1] = np.einsum("jab,jb->a", np.abs(Phi), delta[: k + 1])
    return b


@pytest.mark.parametrize("mode", ["clamp", "unbounded", "squash"])
def test_rollout_matches_reference_loop(robot, integrator, mode):
    m = _model(robot, integrator)
    N, nu = HORIZON, ref.nu_of(robot)
    rng = np.random.default_rng(900 + 3 * COMBOS.index((robot, integrator)) + ["clamp", "unbounded", "squash"].index(mode))
    p, dt = _random_params(robot, rng, 1)[0], float(rng.uniform(0.005, 0.02))
    limit = rng.uniform(2.0, 6.0, nu)
    lo, hi = (-limit, limit) if mode != "unbounded" else (np.full(nu, -np.inf), np.full(nu, np.inf))
    t = np.arange(N) * dt
    amp = 1.5 * limit if mode != "unbounded" else np.full(nu, 2.0)
    Ubar = amp * np.sin(rng.uniform(1, 6, nu) * t[:, None] + rng.uniform(0, 2 * np.pi, nu))
    x0 = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-1, 1, 2)])
    # nominal trajectory: open-loop rollout of Ubar from a nearby x0
    Xbar, _, _, _ = _reference_rollout(x0 + rng.normal(scale=0.05, size=4), np.zeros((N + 1, 4)), Ubar,
                                       np.zeros((N, nu)), np.zeros((N, nu, 4)), 0.0, p, dt, np.zeros(4),
                                       np.zeros((N, 4, 4)), np.zeros((nu, nu)), np.zeros((4, 4)),
                                       lo if mode != "squash" else -limit, hi if mode != "squash" else limit,
                                       robot, integrator, mode == "squash")
    kff = rng.normal(scale=0.5, size=(N, nu))
    K = rng.normal(scale=0.3, size=(N, nu, 4))
    alpha = float(rng.uniform(0.2, 1.0))
    Ps, R, P_N = ref.random_spd(rng, N, 4), ref.random_spd(rng, 1, nu)[0], ref.random_spd(rng, 1, 4)[0]
    x_ref = np.array([np.pi, 0.0, 0.0, 0.0])
    squash = mode == "squash"
    c_ref = rng.uniform(-1.0, 1.0, nu)  # the cost's control reference (the u_ref port; v-space when squashed)
    Xr, Vr, Ur, Jr = _reference_rollout(x0, Xbar, Ubar, kff, K, alpha, p, dt, x_ref, Ps, R, P_N, lo, hi,
                                        robot, integrator, squash, c_ref)
    assert np.isfinite(Xr).all() and np.isfinite(Jr)

    name = f"rollout_sq_{N}" if squash else f"rollout_{N}"
    Kflat = np.stack([K[i].reshape(-1, order="F") for i in range(N)], axis=1)  # (nu*4, N)
    no_bounds = [np.full(4, -np.inf), np.full(4, np.inf), np.zeros((4, N + 1)), np.zeros((4, N + 1)), 1.0]
    out = m.fn(name)(x0, Xbar.T, Ubar.T, kff.T, Kflat, alpha, p, dt, x_ref,
                     np.concatenate(list(Ps), axis=1), R, c_ref, *no_bounds, P_N, lo, hi,
                     np.zeros((0, N)), np.zeros(0), np.zeros(0), np.zeros(0))  # no model inequalities
    if squash:
        Xg, Vg, Ug, Jg = out
    else:
        Xg, Ug, Jg = out
        Vg = None
    assert Xg.shape == (4, N + 1) and Ug.shape == (nu, N) and Jg.shape == (1, 1)

    # Derived tolerance: per-step disagreement delta_k = value_tol of the step (plus that of the
    # control through F_u), propagated by the closed-loop Jacobians A_k = F_x + F_u dU/dx.
    fd = ref.jacobian_fd(lambda zz: ref.step(zz[..., :4], zz[..., 4:], p, dt, robot, integrator),
                         np.concatenate([Xr[:-1], Ur], axis=-1)).value
    F_x, F_u = fd[..., :4], fd[..., 4:]
    if squash:
        gain = (1 - np.tanh(2 * Vr / (hi - lo)) ** 2)[..., None] * K  # dS/dv K
    else:
        gain = ((Vr > lo) & (Vr < hi))[..., None] * K  # clamp: zero where saturated
    A = F_x + F_u @ gain
    u_tol = 2 * ref.SAFETY * ref.EVAL_ULPS * ref.EPS * (
        np.abs(Ubar) + np.abs(alpha * kff) + np.einsum("kij,kj->ki", np.abs(K), np.abs(Xr[:-1]) + np.abs(Xbar[:-1])))
    z = np.concatenate([Xr[:-1], Ur], axis=-1)
    delta = ref.value_tol(np.abs(Xr[1:]), fd, z) + np.einsum("kij,kj->ki", np.abs(F_u), u_tol)
    bX = _propagated(A, delta)
    _check_values(f"{name} X", Xg.T, Xr, bX + ref.value_tol(np.abs(Xr), np.zeros((N + 1, 4, 1)), np.zeros((N + 1, 1))))
    bV = u_tol + np.einsum("kij,kj->ki", np.abs(K), bX[:-1])
    if squash:
        _check_values(f"{name} V", Vg.T, Vr, bV)
        _check_values(f"{name} U", Ug.T, Ur, bV)  # |S'| <= 1
        u_cost = Vr
    else:
        _check_values(f"{name} U", Ug.T, Ur, bV)  # clamp is 1-Lipschitz
        u_cost = Ur
    # J: first-order propagation of the state/control disagreements plus the cost's own rounding
    l_x = 2 * np.einsum("kij,kj->ki", Ps, Xr[:-1] - x_ref)
    l_u = 2 * u_cost @ R
    lf_x = 2 * P_N @ (Xr[N] - x_ref)
    own = (sum(ref.quad(np.abs(Xr[k] - x_ref), np.abs(Ps[k])) + ref.quad(np.abs(u_cost[k]), np.abs(R)) for k in range(N))
           + ref.quad(np.abs(Xr[N] - x_ref), np.abs(P_N)))
    J_tol = (np.sum(np.abs(l_x) * bX[:-1]) + np.sum(np.abs(l_u) * bV) + np.abs(lf_x) @ bX[N]
             + 2 * ref.SAFETY * ref.EVAL_ULPS * ref.EPS * N * own)
    _check_values(f"{name} J", Jg[0, 0], Jr, J_tol)
