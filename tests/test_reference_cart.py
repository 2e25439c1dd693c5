"""Self-checks of the hand-derived cart-pole / cart double-pendulum references (reference_cart.py).

Each check tests the hand derivation against something it was not derived from:

* M(q) symmetric positive definite at random states and parameters.
* Undamped, unforced RK4 conserves T + V over 2 s: the drift is the integrator's O(h^4) error
  (measured to fall ~16x per halving of h, the bound at h is derived from the drift at 2h), and
  < 1e-8 of the energy scale; a model with a mis-signed Coriolis term fails by orders of
  magnitude (negative control).
* Damping > 0, no force: E never increases from one step to the next (allowance: RK4's local
  energy error, estimated per step by step doubling, plus round-off).
* Work-energy theorem with a force and damping: E(t) - E(0) = int_0^t (u pd - sum b qd^2) dt,
  the integral carried along by the same RK4 (augmented state); the residual is RK4's O(h^4)
  error, bounded from the residual at 2h.
* Equilibria: hanging / upright (and the DIP's two mixed ones) at rest have xdot = 0.
* 1/2 qd' M qd equals the kinetic energy summed over the bodies, from (a) link velocities written
  out separately and (b) central differences of com_points()/points() along q + s qd -- a check
  of M from the geometry alone. The potential energy equals g sum m_i y_i of com_points().
* xdot of both models equals an independent Newton-Euler solution (cart and links as free
  bodies, joint forces as unknowns) at random states, forces and damping. (This is what catches a
  gyroscopic (skew, power-free) error in the Coriolis vector, which energy checks cannot see.)
* The damping convention (generalized forces -b qd) and the power terms as in the brief.
* The DIP with a massless second link reduces to the cart-pole.

Tolerances are derived in the docstrings; the worst errors (and error/allowed) are recorded in
reference_model.WORST, which conftest prints at the end of the run.
"""
from __future__ import annotations

import numpy as np
import pytest

import reference_cart as rc
from reference_model import record

EPS = np.finfo(float).eps
MODELS = (rc.cartpole, rc.cart_double_pendulum)
IDS = [m.NAME for m in MODELS]
T_END = 2.0  # s
H = 1e-3  # s, the RK4 step of the conservation / damping / work checks
CONSERVATION_RTOL = 1e-8
#: RK4's energy error is C h^4 (+ O(h^5)): halving h divides it by 16. Measured ratios of the
#: max-over-time drift are 13.6 .. 16.1 here; a model error would give a ratio ~1 instead.
ORDER_RATIO = 16.0
RATIO_BAND = (10.0, 25.6)  # 16 / 1.6 .. 16 * 1.6
SAFETY = 1.6  # on the extrapolated C h^4, covering the O(h^5) part (ratios >= 10 measured)


def _random_params(model, rng, n, damping=False):
    """Physically plausible random parameters (n, len(PARAM_NAMES)): masses 0.1..2 kg, lengths
    0.1..1 m, COMs inside the links, inertias m L^2 (0.02..0.12) (a uniform rod: 1/12)."""
    d = {"g": np.full(n, 9.81), "mc": rng.uniform(0.2, 3.0, n)}
    if model is rc.cartpole:
        mp, L = rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 1.0, n)
        d.update(mp=mp, lc=L * rng.uniform(0.2, 0.8, n), Ip=mp * L**2 * rng.uniform(0.02, 0.12, n))
    else:
        for i in ("1", "2"):
            m, L = rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 1.0, n)
            d.update({f"m{i}": m, f"l{i}": L, f"lc{i}": L * rng.uniform(0.2, 0.8, n),
                      f"I{i}": m * L**2 * rng.uniform(0.02, 0.12, n)})
    for k in model.PARAM_NAMES:
        if k.startswith("b"):
            d[k] = (rng.uniform(0.05, 0.5, n) if k == "bc" else rng.uniform(0.002, 0.05, n)) if damping else np.zeros(n)
    return model.param_vector(d)


def _random_states(model, rng, n, rate=3.0, cart_rate=1.0):
    """Cart in [-1, 1] m, angles anywhere, cart speed <= cart_rate, joint rates <= rate."""
    nq = model.NQ
    return np.concatenate([rng.uniform(-1, 1, (n, 1)), rng.uniform(-np.pi, np.pi, (n, nq - 1)),
                           rng.uniform(-cart_rate, cart_rate, (n, 1)), rng.uniform(-rate, rate, (n, nq - 1))], axis=1)


def _conservation_states(model, rng):
    """(states, fast). Cart-pole: random states, angles anywhere, joint rates up to 3 rad/s. DIP:
    four low-energy states (|th1|, |th2| <= pi/3, rates <= 1 rad/s), four with the angles anywhere
    and two releases near the upright (the swing-up's energy level). The last six are `fast`:
    falling through the hanging position the links reach 20..50 rad/s, and RK4 at h = 1e-3 drifts
    by up to ~2e-7 there (so they are held to 1e-8 at h = 2.5e-4, see test_energy_conserved)."""
    if model is rc.cartpole:
        return _random_states(model, rng, 6, rate=3.0), np.zeros(6, bool)
    low = _random_states(model, rng, 4, rate=1.0, cart_rate=0.5)
    low[:, 1:3] /= 3
    anywhere = _random_states(model, rng, 4, rate=1.0, cart_rate=0.5)
    upright = np.array([[0.0, np.pi - 0.05, 0.05, 0.0, 0.0, 0.0], [0.3, np.pi + 0.1, 0.0, 0.2, 0.0, 0.0]])
    return np.concatenate([low, anywhere, upright]), np.array([False] * 4 + [True] * 6)


def _energy_scale(model, E0, p=None):
    """The energy above the hanging state at rest (E itself can be ~0: V = 0 at the pivot)."""
    return E0 - model.energy_min(p)


def _abs_energy(model, X, p=None):
    """|T| + |V| along a trajectory: the magnitude against which E is rounded."""
    return np.abs(model.kinetic_energy(X, p)).max(axis=0) + np.abs(model.potential_energy(X[..., : model.NQ], p)).max(axis=0)


# ---------------------------------------------------------------------------------------------
# parameters and shapes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_params_dict_vector_and_batching(model):
    vec = model.default_vector()
    assert vec.shape == (len(model.PARAM_NAMES),)
    assert tuple(model.DEFAULTS) == model.PARAM_NAMES
    np.testing.assert_array_equal(vec, [model.DEFAULTS[k] for k in model.PARAM_NAMES])
    np.testing.assert_array_equal(model.param_vector({"g": 3.0}), np.where(np.array(model.PARAM_NAMES) == "g", 3.0, vec))
    with pytest.raises(KeyError):
        model.param_vector({"nonsense": 1.0})
    with pytest.raises(ValueError):
        model.param_vector(np.ones(len(model.PARAM_NAMES) + 1))
    rng = np.random.default_rng(0)
    X, U, P = _random_states(model, rng, 5), rng.uniform(-5, 5, (5, 1)), _random_params(model, rng, 5, damping=True)
    batched = model.xdot(X, U, P)
    single = np.array([model.xdot(X[i], U[i], dict(zip(model.PARAM_NAMES, P[i]))) for i in range(5)])
    np.testing.assert_allclose(batched, single, rtol=1e-14, atol=1e-14)
    assert model.points(X, P).shape == (5, model.NQ, 2)
    assert model.com_points(X, P).shape == (5, model.NQ, 2)
    assert model.energy(X, P).shape == (5,)


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_simulate_is_zero_order_hold_rk4(model):
    """X[k+1] = `substeps` RK4 steps of dt/substeps from X[k] with U[k] held."""
    rng = np.random.default_rng(1)
    x0, U, dt, m = _random_states(model, rng, 1)[0], rng.uniform(-3, 3, (7, 1)), 0.02, 4
    X = model.simulate(x0, U, dt, None, substeps=m)
    assert X.shape == (8, model.NX)
    x = x0
    for k in range(7):
        for _ in range(m):
            x = rc.rk4_step(model.xdot, x, U[k], None, dt / m)
        np.testing.assert_array_equal(X[k + 1], x)


# ---------------------------------------------------------------------------------------------
# mass matrix
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_mass_matrix_symmetric_positive_definite(model):
    rng = np.random.default_rng(10)
    n = 500
    X = _random_states(model, rng, n)
    X[:, 1:model.NQ] *= 4  # angles over several turns
    P = np.concatenate([_random_params(model, rng, n - 1), model.default_vector()[None]])
    M = model.mass_matrix(X[:, : model.NQ], P)
    assert np.array_equal(M, np.swapaxes(M, -1, -2))
    lam = np.linalg.eigvalsh(M)
    np.linalg.cholesky(M)  # raises unless positive definite
    cond = lam[:, -1] / lam[:, 0]
    record(f"cart ref: {model.NAME} M min eigenvalue (kg, kg m^2) [ratio: max cond]", float(lam[:, 0].min()), float(cond.max()))
    # the eigenvalue computation is accurate to ~n eps lam_max: positivity must be far above it
    assert (lam[:, 0] > 100 * model.NQ * EPS * lam[:, -1]).all()


# ---------------------------------------------------------------------------------------------
# energy
# ---------------------------------------------------------------------------------------------


def _drifts(model, x0, hs, p=None):
    """Max over the 2 s run of |E(t) - E(0)| / energy scale, per state, for each h in hs; and the
    round-off floor N 4 eps (|T| + |V|) / scale (each RK4 step rounds x at ~eps relative)."""
    E0 = model.energy(x0, p)
    scale = _energy_scale(model, E0, p)
    drift, floor = [], []
    for h in hs:
        n = int(round(T_END / h))
        X = model.simulate(x0, np.zeros((n, 1)), h, p)
        drift.append(np.abs(model.energy(X, p) - E0).max(axis=0) / scale)
        floor.append(n * 4 * EPS * _abs_energy(model, X, p) / scale)
    return np.array(drift), np.array(floor)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_energy_conserved(model):
    """Undamped, unforced: the relative drift at h is the RK4 error C h^4. Checked:
    (1) drift(h) / drift(h/2) in RATIO_BAND around 16 wherever the drift is above 10x the
        round-off floor (order 4 => the model conserves energy: a wrong model gives ~1);
    (2) drift(h) <= SAFETY drift(2h) / 16 + floor (the bound derived from the order);
    (3) drift < 1e-8 at h = 1e-3 -- for the DIP's high-energy states (links at 20..50 rad/s,
        drift up to ~1.7e-7 at 1e-3, 1.1e-8 at 5e-4) at h = 2.5e-4 instead, where the h^4 law
        predicts (and the run gives) < 1e-9."""
    rng = np.random.default_rng(20 + IDS.index(model.NAME))
    x0, fast = _conservation_states(model, rng)
    hs = (4 * H, 2 * H, H) if model is rc.cartpole else (2 * H, H, H / 2)
    drift, floor = _drifts(model, x0, hs)
    for j in range(len(hs) - 1):
        ok = drift[j + 1] > 10 * floor[j + 1]
        ratio = drift[j][ok] / drift[j + 1][ok]
        if ok.any():
            record(f"cart ref: {model.NAME} drift ratio h={hs[j]:g}/h={hs[j + 1]:g} (min) [max]", float(ratio.min()), float(ratio.max()))
        assert ((ratio >= RATIO_BAND[0]) & (ratio <= RATIO_BAND[1])).all(), (hs[j], ratio)
        bound = SAFETY * drift[j] / ORDER_RATIO + floor[j + 1]
        assert (drift[j + 1] <= bound).all(), (hs[j + 1], drift[j + 1], bound)
        record(f"cart ref: {model.NAME} drift(h) vs SAFETY drift(2h)/16 + floor", float(drift[j + 1].max()), float((drift[j + 1] / bound).max()))
    assert any(ok.any() for ok in (drift[1:] > 10 * floor[1:])), "no drift above round-off: order not tested"
    at_h = drift[hs.index(H)]
    slow = ~fast
    record(f"cart ref: {model.NAME} relative energy drift, 2 s, h=1e-3", float(at_h[slow].max()), float(at_h[slow].max() / CONSERVATION_RTOL))
    assert (at_h[slow] < CONSERVATION_RTOL).all(), at_h
    if fast.any():
        # h^4 law from the measured drift at h/2 = 5e-4 (up to 1.1e-8): ~7e-10 predicted at 2.5e-4
        quarter, quarter_floor = _drifts(model, x0[fast], (H / 4,))
        predicted = SAFETY * drift[hs.index(H / 2)][fast] / ORDER_RATIO + quarter_floor[0]
        record(f"cart ref: {model.NAME} high-energy drift, h=1e-3", float(at_h[fast].max()), float(at_h[fast].max() / CONSERVATION_RTOL))
        record(f"cart ref: {model.NAME} high-energy drift, h=5e-4", float(drift[hs.index(H / 2)][fast].max()), float(drift[hs.index(H / 2)][fast].max() / CONSERVATION_RTOL))
        record(f"cart ref: {model.NAME} high-energy drift, h=2.5e-4 [/1e-8]", float(quarter.max()), float(quarter.max() / CONSERVATION_RTOL))
        assert (quarter[0] <= predicted).all(), (quarter, predicted)
        assert (quarter < CONSERVATION_RTOL).all(), quarter


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_energy_drift_detects_wrong_coriolis_sign(model, monkeypatch):
    """Negative control: with the Coriolis vector negated the same run drifts by > 1e3 x the bound."""
    rng = np.random.default_rng(20 + IDS.index(model.NAME))
    x0, fast = _conservation_states(model, rng)
    x0 = x0[~fast][:3]
    good, _ = _drifts(model, x0, (2 * H,))
    original = type(model).coriolis
    monkeypatch.setattr(type(model), "coriolis", lambda self, q, qd, p=None: -original(self, q, qd, p))
    bad, _ = _drifts(model, x0, (2 * H,))
    record(f"cart ref: {model.NAME} negated-Coriolis drift (min) [min bad/good]", float(bad.min()), float((bad / good).min()))
    assert (bad > 1e-3).all() and (bad > 1e3 * good).all(), (bad, good)


def _one_step_allowance(model, X, P, h):
    """RK4's local energy error at each step, estimated by step doubling: one step of h vs two of
    h/2 differ by (1 - 2^-4) C h^5, the error of the h step is ~ C h^5, so 2 x the difference
    bounds it; plus the round-off of E at the two ends (2 x 4 eps (|T| + |V|))."""
    E1 = model.energy(rc.rk4_step(model.xdot, X, np.zeros(X.shape[:-1] + (1,)), P, h), P)
    half = rc.rk4_step(model.xdot, X, np.zeros(X.shape[:-1] + (1,)), P, h / 2)
    E2 = model.energy(rc.rk4_step(model.xdot, half, np.zeros(X.shape[:-1] + (1,)), P, h / 2), P)
    absE = np.abs(model.kinetic_energy(X, P)) + np.abs(model.potential_energy(X[..., : model.NQ], P))
    return 2 * np.abs(E1 - E2) + 8 * EPS * absE


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_energy_never_increases_with_damping(model):
    """All damping coefficients > 0 (random), u = 0: E_{k+1} <= E_k + allowance at every step, and
    the energy lost over the run equals the dissipated work (below, test_work_energy)."""
    rng = np.random.default_rng(30 + IDS.index(model.NAME))
    n = 6
    x0 = _random_states(model, rng, n, rate=3.0)
    P = np.concatenate([_random_params(model, rng, n - 1, damping=True),
                        model.param_vector({k: 0.1 if k.startswith("b") else model.DEFAULTS[k] for k in model.PARAM_NAMES})[None]])
    P[0, model.PARAM_NAMES.index("bc")] = 0.0  # joint friction only: the cart coasts freely
    N = int(round(T_END / H))
    X = model.simulate(x0, np.zeros((N, 1)), H, P)
    E = model.energy(X, P)
    increase = np.diff(E, axis=0)
    allowance = _one_step_allowance(model, X[:-1], P, H)
    record(f"cart ref: {model.NAME} damped: smallest one-step energy decrease (J) [max(dE/allowance, 0)]",
           float(-increase.max()), float(max((increase / allowance).max(), 0.0)))
    assert (increase <= allowance).all(), increase.max()
    assert (E[-1] < E[0] - 1e-2 * _energy_scale(model, E[0], P)).all(), "damping dissipated (almost) nothing"


def _friction_power(model, x, P):
    """Dissipated power written out from the brief: bc pd^2 + bp thd^2 (cart-pole),
    bc pd^2 + b1 th1d^2 + b2 th2d^2 (DIP, th2d relative)."""
    d = {k: P[..., i] for i, k in enumerate(model.PARAM_NAMES)}
    if model is rc.cartpole:
        return d["bc"] * x[..., 2] ** 2 + d["bp"] * x[..., 3] ** 2
    return d["bc"] * x[..., 3] ** 2 + d["b1"] * x[..., 4] ** 2 + d["b2"] * x[..., 5] ** 2


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_damping_and_power_conventions(model):
    """bias(b) - bias(b = 0) = [bc pd, bp thd] / [bc pd, b1 th1d, b2 th2d] (viscous generalized
    forces -b qd), damping_power / input_power as written in the brief (round-off: 4 eps)."""
    rng = np.random.default_rng(35)
    n = 100
    X = _random_states(model, rng, n, rate=5.0, cart_rate=2.0)
    U = rng.uniform(-5, 5, (n, 1))
    P = _random_params(model, rng, n, damping=True)
    P0 = P.copy()
    for i, k in enumerate(model.PARAM_NAMES):
        if k.startswith("b"):
            P0[:, i] = 0.0
    q, qd = X[:, : model.NQ], X[:, model.NQ:]
    names = ("bc", "bp") if model is rc.cartpole else ("bc", "b1", "b2")
    expected = np.stack([P[:, model.PARAM_NAMES.index(k)] for k in names], -1) * qd
    got = model.bias(q, qd, P) - model.bias(q, qd, P0)
    scale = np.abs(model.bias(q, qd, P)) + np.abs(model.bias(q, qd, P0))
    assert (np.abs(got - expected) <= 4 * EPS * scale).all()
    np.testing.assert_allclose(model.damping_power(X, P), _friction_power(model, X, P), rtol=4 * EPS, atol=0)
    np.testing.assert_array_equal(model.input_power(X, U, P), U[:, 0] * X[:, model.NQ])


def _augmented_run(model, x0, U, dt, P, substeps):
    """RK4 (ZOH, as simulate) of [x, W] with Wdot = u pd - sum b qd^2: W(t) = work done on the
    system by the force and the friction. Returns X (N+1, ..., nx), W (N+1, ...)."""
    nx = model.NX

    def f(z, u, p):
        x = z[..., :nx]
        w = x[..., model.NQ] * u[..., 0] - _friction_power(model, x, p)
        return np.concatenate([model.xdot(x, u, p), w[..., None]], axis=-1)

    z = np.concatenate([x0, np.zeros(x0.shape[:-1] + (1,))], axis=-1)
    Z = [z]
    for k in range(U.shape[0]):
        for _ in range(substeps):
            z = rc.rk4_step(f, z, U[k], P, dt / substeps)
        Z.append(z)
    Z = np.stack(Z)
    return Z[..., :nx], Z[..., nx]


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_work_energy(model):
    """Random piecewise-constant force (|u| <= 5 N, 20 ms intervals), random damping:
    r(t) = E(t) - E(0) - W(t) = 0 for the exact flow; RK4 makes it C h^4. Checked: max |r| at
    h = 1e-3 <= SAFETY max |r| at 2e-3 / 16 + round-off floor, and the ratio is ~16."""
    rng = np.random.default_rng(40 + IDS.index(model.NAME))
    n, dt = 5, 0.02
    x0 = _random_states(model, rng, n, rate=2.0)
    P = _random_params(model, rng, n, damping=True)
    U = rng.uniform(-5, 5, (int(round(T_END / dt)), n, 1))
    res = {}
    for h in (2 * H, H):
        m = int(round(dt / h))
        X, W = _augmented_run(model, x0, U, dt, P, m)
        np.testing.assert_array_equal(X, model.simulate(x0, U, dt, P, substeps=m))
        E = model.energy(X, P)
        scale = np.abs(E - E[0]).max(axis=0) + np.abs(W).max(axis=0) + _abs_energy(model, X, P)
        res[h] = np.abs(E - E[0] - W).max(axis=0)
        floor = U.shape[0] * m * 8 * EPS * scale
    bound = SAFETY * res[2 * H] / ORDER_RATIO + floor
    record(f"cart ref: {model.NAME} work-energy residual max (J), h=1e-3 [/bound]", float(res[H].max()), float((res[H] / bound).max()))
    assert (res[H] <= bound).all(), (res[H], bound)
    ok = res[H] > 10 * floor
    assert ok.any()
    ratio = res[2 * H][ok] / res[H][ok]
    record(f"cart ref: {model.NAME} work-energy residual ratio 2e-3/1e-3 (min) [max]", float(ratio.min()), float(ratio.max()))
    assert ((ratio >= RATIO_BAND[0]) & (ratio <= RATIO_BAND[1])).all(), ratio
    # the force did work of the order of the energy (the check is not vacuous)
    assert (np.abs(W).max(axis=0) > 0.1).all()


# ---------------------------------------------------------------------------------------------
# equilibria
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_equilibria(model):
    """At rest with the links vertical (hanging, upright; for the DIP also (0, pi) and (pi, pi))
    and u = 0, xdot = 0 for any cart position and damping. Only sin(fl(pi)) ~ 1.2e-16 is not 0:
    |qdd| <= ||M^-1||_2 ||e|| with |e_i| <= g sum m_i r_i |sin fl(pi)| (x 2 for round-off)."""
    rng = np.random.default_rng(50)
    P = np.concatenate([model.default_vector()[None], _random_params(model, rng, 20, damping=True)])
    configs = [(0.0,), (np.pi,)] if model is rc.cartpole else [(0.0, 0.0), (np.pi, 0.0), (0.0, np.pi), (np.pi, np.pi)]
    worst = 0.0
    for angles in configs:
        x = np.zeros((len(P), model.NX))
        x[:, 0] = rng.uniform(-2, 2, len(P))
        x[:, 1:model.NQ] = angles
        f = model.xdot(x, np.zeros((len(P), 1)), P)
        Minv = np.linalg.norm(np.linalg.inv(model.mass_matrix(x[:, : model.NQ], P)), 2, axis=(-2, -1))
        ge = -model.energy_min(P)  # = g sum m_i r_i
        tol = 4 * np.sqrt(model.NQ) * Minv * ge * np.abs(np.sin(np.pi))
        assert (f[:, : model.NQ] == 0).all()
        err = np.abs(f[:, model.NQ:]).max(axis=1)
        worst = max(worst, float((err / tol).max()))
        record(f"cart ref: {model.NAME} |xdot| at equilibria (max) [/tol]", float(err.max()), worst)
        assert (err <= tol).all(), (angles, err, tol)
        # the energy extremes: hanging is the minimum
        if all(a == 0.0 for a in angles):
            assert (err == 0).all()
            np.testing.assert_array_equal(model.energy(x, P), model.energy_min(P))


# ---------------------------------------------------------------------------------------------
# kinetic / potential energy from the geometry
# ---------------------------------------------------------------------------------------------


def _bodies(model, P):
    """(mass, inertia about the COM) of the cart and each link, and for each body the index of
    the points() segment whose direction is the body's orientation (None: the cart)."""
    d = {k: P[..., i] for i, k in enumerate(model.PARAM_NAMES)}
    zero = np.zeros_like(d["mc"])
    if model is rc.cartpole:
        return [(d["mc"], zero, None), (d["mp"], d["Ip"], 0)]
    return [(d["mc"], zero, None), (d["m1"], d["I1"], 0), (d["m2"], d["I2"], 1)]


def _analytic_body_velocities(model, x, P):
    """COM velocities (k, ..., 2) and angular velocities (k, ...), differentiated by hand from
    the positions of the brief (written here independently of reference_cart's M)."""
    d = {k: P[..., i] for i, k in enumerate(model.PARAM_NAMES)}
    pd = x[..., model.NQ]
    zero = np.zeros_like(pd)
    cart = np.stack([pd, zero], -1)
    if model is rc.cartpole:
        th, w = x[..., 1], x[..., 3]
        pole = np.stack([pd + d["lc"] * np.cos(th) * w, d["lc"] * np.sin(th) * w], -1)
        return np.stack([cart, pole]), np.stack([zero, w])
    th1, th12, w1, w12 = x[..., 1], x[..., 1] + x[..., 2], x[..., 4], x[..., 4] + x[..., 5]
    v1 = np.stack([pd + d["lc1"] * np.cos(th1) * w1, d["lc1"] * np.sin(th1) * w1], -1)
    v2 = np.stack([pd + d["l1"] * np.cos(th1) * w1 + d["lc2"] * np.cos(th12) * w12,
                   d["l1"] * np.sin(th1) * w1 + d["lc2"] * np.sin(th12) * w12], -1)
    return np.stack([cart, v1, v2]), np.stack([zero, w1, w12])


def _kinetic_from_bodies(model, P, v, w):
    return sum(0.5 * m * np.sum(v[i] ** 2, -1) + 0.5 * inertia * w[i] ** 2
               for i, (m, inertia, _) in enumerate(_bodies(model, P)))


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_kinetic_energy_from_body_velocities(model):
    """(a) T = sum 1/2 m |v_com|^2 + 1/2 I w^2 with the velocities differentiated by hand:
    agreement to 16 eps x (the sum of magnitudes of both sides' terms)."""
    rng = np.random.default_rng(60 + IDS.index(model.NAME))
    n = 300
    X = _random_states(model, rng, n, rate=5.0, cart_rate=3.0)
    P = _random_params(model, rng, n)
    T = model.kinetic_energy(X, P)
    v, w = _analytic_body_velocities(model, X, P)
    T_bodies = _kinetic_from_bodies(model, P, v, w)
    qd = X[:, model.NQ:]
    magnitude = 0.5 * np.einsum("...i,...ij,...j->...", np.abs(qd), np.abs(model.mass_matrix(X[:, : model.NQ], P)), np.abs(qd)) + T_bodies
    tol = 16 * EPS * magnitude
    err = np.abs(T - T_bodies)
    record(f"cart ref: {model.NAME} T = 1/2 qd'M qd vs analytic body velocities", float(err.max()), float((err / tol).max()))
    assert (err <= tol).all()


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_kinetic_energy_from_point_differences(model):
    """(b) The body velocities by central differences of com_points() (COMs) and of the directions
    of the points() segments (orientations) along q(s) = q + s qd, s = +-h: only the positions
    are used, so this checks M against the geometry alone.
    Error of a COM velocity component: truncation h^2/6 |d^3 y/ds^3| <= h^2/6 sum_j r_j |w_j|^3
    (y = cart + sum of r_j sin/cos of angles moving at rates w_j) plus round-off
    4 eps (|p| + sum r_j) / h; orientation angles are linear in s (no truncation), round-off
    4 eps (|p| + sum r_j) / (h L_min). Then |dT| <= sum m |v| |dv| sqrt(2) + I |w| |dw| + O(d^2)."""
    rng = np.random.default_rng(70 + IDS.index(model.NAME))
    n = 300
    X = _random_states(model, rng, n, rate=5.0, cart_rate=3.0)
    P = _random_params(model, rng, n)
    nq = model.NQ
    q, qd = X[:, :nq], X[:, nq:]
    wmax = np.abs(_analytic_body_velocities(model, X, P)[1]).max(axis=0)
    h = np.cbrt(EPS) / np.maximum(wmax, 1.0)  # balances the h^2 |w|^3 and eps/h terms
    xp = np.concatenate([q + h[:, None] * qd, qd], -1)
    xm = np.concatenate([q - h[:, None] * qd, qd], -1)
    v = np.moveaxis((model.com_points(xp, P) - model.com_points(xm, P)) / (2 * h[:, None, None]), 1, 0)

    def seg_angles(xx):
        pts = model.points(xx, P)
        seg = pts[:, 1:] - pts[:, :-1]
        return np.arctan2(seg[..., 0], -seg[..., 1])  # 0 hanging, counter-clockwise positive

    da = np.angle(np.exp(1j * (seg_angles(xp) - seg_angles(xm)))) / (2 * h[:, None])
    bodies = _bodies(model, P)
    w = np.stack([np.zeros(n) if b[2] is None else da[:, b[2]] for b in bodies])
    T_fd = _kinetic_from_bodies(model, P, v, w)
    T = model.kinetic_energy(X, P)
    d = {k: P[:, i] for i, k in enumerate(model.PARAM_NAMES)}
    if model is rc.cartpole:
        radii, lmin = d["lc"] + 2 * d["lc"], 2 * d["lc"]
    else:
        radii, lmin = d["l1"] + d["l2"] + d["lc1"] + d["lc2"], np.minimum(d["l1"], d["l2"])
    size = np.abs(X[:, 0]) + radii
    dv = h**2 / 6 * radii * wmax**3 + 4 * EPS * size / h
    dw = 4 * EPS * size / (h * lmin)
    vmag = np.linalg.norm(v, axis=-1)
    tol = sum(m * (np.sqrt(2) * vmag[i] * dv + dv**2) + inertia * (np.abs(w[i]) * dw + dw**2)
              for i, (m, inertia, _) in enumerate(bodies)) + 16 * EPS * T
    err = np.abs(T - T_fd)
    record(f"cart ref: {model.NAME} T = 1/2 qd'M qd vs finite-difference of points", float(err.max()), float((err / tol).max()))
    assert (err <= tol).all(), (err / tol).max()


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_potential_energy_from_points(model):
    """V = g sum m_i y_i over the com_points() (the cart at y = 0), to 8 eps g sum m_i |y_i|."""
    rng = np.random.default_rng(80 + IDS.index(model.NAME))
    n = 300
    X = _random_states(model, rng, n)
    P = _random_params(model, rng, n)
    y = model.com_points(X, P)[..., 1]
    masses = np.stack([b[0] for b in _bodies(model, P)], -1)
    g = P[:, model.PARAM_NAMES.index("g")]
    V_pts = g * np.sum(masses * y, -1)
    err = np.abs(model.potential_energy(X[:, : model.NQ], P) - V_pts)
    tol = 8 * EPS * g * np.sum(masses * np.abs(y), -1)
    record(f"cart ref: {model.NAME} V vs g sum m y(com_points)", float(err.max()), float((err / tol).max()))
    assert (err <= tol).all()
    np.testing.assert_array_equal(model.com_points(X, P)[:, 0], model.points(X, P)[:, 0])
    assert (model.points(X, P)[:, 0, 1] == 0).all()


# ---------------------------------------------------------------------------------------------
# Newton-Euler cross-check of the cart-pole, reduction of the DIP
# ---------------------------------------------------------------------------------------------


def _newton_euler_cartpole(x, u, d):
    """Free bodies, unknowns z = [pdd, thdd, Fx, Fy], F = force of the cart on the pole at the
    pivot. Cart (horizontal):   mc pdd = u - bc pd - Fx
    Pole COM acceleration a = (pdd + lc c thdd - lc s thd^2, lc s thdd + lc c thd^2):
                                mp a = F + (0, -mp g)
    Pole about its COM (lever r = pivot - COM = (-lc s, lc c)), pivot friction -bp thd:
                                Ip thdd = r_x Fy - r_y Fx - bp thd
    Returns z, A, b, |b| (magnitudes of the terms of b)."""
    _, th, pd, thd = x
    s, c = np.sin(th), np.cos(th)
    mc, mp, lc, Ip, g, bc, bp = (d[k] for k in ("mc", "mp", "lc", "Ip", "g", "bc", "bp"))
    A = np.array([[mc, 0.0, 1.0, 0.0],
                  [mp, mp * lc * c, -1.0, 0.0],
                  [0.0, mp * lc * s, 0.0, -1.0],
                  [0.0, Ip, lc * c, lc * s]])
    terms = [[u, -bc * pd], [mp * lc * s * thd**2], [-mp * g, -mp * lc * c * thd**2], [-bp * thd]]
    b = np.array([sum(t) for t in terms])
    babs = np.array([sum(abs(v) for v in t) for t in terms])
    return np.linalg.solve(A, b), A, b, babs


def test_cartpole_matches_newton_euler():
    """xdot (Lagrange, M qdd = B u - bias) == the Newton-Euler solution at random states, forces
    and parameters. Both are backward-stable solves: forward error <= 4 n eps (cond(A) |z| +
    ||A^-1|| ||b|_abs|) for each, summed (2-norms)."""
    model = rc.cartpole
    rng = np.random.default_rng(90)
    n = 300
    X = _random_states(model, rng, n, rate=10.0, cart_rate=3.0)
    U = rng.uniform(-20, 20, (n, 1))
    P = _random_params(model, rng, n, damping=True)
    F = model.xdot(X, U, P)
    M = model.mass_matrix(X[:, :2], P)
    worst = (0.0, 0.0)
    for i in range(n):
        d = dict(zip(model.PARAM_NAMES, P[i]))
        z, A, _, babs = _newton_euler_cartpole(X[i], U[i, 0], d)
        qdd = F[i, 2:]
        rhs_abs = np.abs(U[i]) * np.array([1.0, 0.0]) + np.abs(model.coriolis(X[i, :2], X[i, 2:], P[i])) \
            + np.abs(model.gravity(X[i, :2], P[i])) + np.abs(model.damping_coefficients(P[i]) * X[i, 2:])
        tol = 4 * 4 * EPS * (np.linalg.cond(A) * np.linalg.norm(z) + np.linalg.norm(np.linalg.inv(A), 2) * np.linalg.norm(babs)) \
            + 4 * 2 * EPS * (np.linalg.cond(M[i]) * np.linalg.norm(qdd) + np.linalg.norm(np.linalg.inv(M[i]), 2) * np.linalg.norm(rhs_abs))
        err = np.abs(qdd - z[:2]).max()
        worst = (max(worst[0], err), max(worst[1], err / tol))
        assert err <= tol, (i, qdd, z[:2], tol)
    record("cart ref: cartpole xdot vs Newton-Euler", *map(float, worst))


def _cross(r, F):
    """z-component of r x F for 2-vectors written as (rx, ry), F as rows over the unknowns."""
    return r[0] * F[1] - r[1] * F[0]


def _newton_euler_dip(x, u, d):
    """Free bodies of the cart, link 1 and link 2; unknowns z = [pdd, th1dd, th2dd, F1x, F1y,
    F2x, F2y], F1 = force of the cart on link 1 at joint 1, F2 = force of link 1 on link 2 at
    joint 2. Joint friction: -b1 th1d on link 1 (from the cart); -b2 th2d on link 2 and
    +b2 th2d on link 1 (relative rotation). Each row: A_row . z = b_row, accelerations of the
    COMs as (coefficient of z, velocity term):
        a1 = (pdd + lc1 c1 th1dd - lc1 s1 th1d^2,   lc1 s1 th1dd + lc1 c1 th1d^2)
        a2 = (pdd + l1 c1 th1dd + lc2 c12 (th1dd + th2dd) - l1 s1 th1d^2 - lc2 s12 w^2,
                    l1 s1 th1dd + lc2 s12 (th1dd + th2dd) + l1 c1 th1d^2 + lc2 c12 w^2),  w = th1d + th2d."""
    _, th1, th2, pd, w1, w2 = x
    mc, m1, m2, l1, lc1, lc2, I1, I2, g, bc, b1, b2 = (
        d[k] for k in ("mc", "m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "g", "bc", "b1", "b2"))
    s1, c1, s12, c12 = np.sin(th1), np.cos(th1), np.sin(th1 + th2), np.cos(th1 + th2)
    w = w1 + w2
    e = np.eye(7)
    PDD, T1, T2, F1x, F1y, F2x, F2y = e
    F1, F2 = (F1x, F1y), (F2x, F2y)
    # COM accelerations: (row over z, known term) per component
    a1 = ((PDD + lc1 * c1 * T1, -lc1 * s1 * w1**2), (lc1 * s1 * T1, lc1 * c1 * w1**2))
    a2 = ((PDD + l1 * c1 * T1 + lc2 * c12 * (T1 + T2), -l1 * s1 * w1**2 - lc2 * s12 * w**2),
          (l1 * s1 * T1 + lc2 * s12 * (T1 + T2), l1 * c1 * w1**2 + lc2 * c12 * w**2))
    rows, rhs, mags = [], [], []

    def eq(lhs_row, known_terms):  # lhs_row . z = sum(known_terms)
        rows.append(lhs_row)
        rhs.append(sum(known_terms))
        mags.append(sum(abs(t) for t in known_terms))

    eq(mc * PDD + F1x, [u, -bc * pd])                                   # cart, horizontal
    eq(m1 * a1[0][0] - F1x + F2x, [-m1 * a1[0][1]])                      # link 1, x
    eq(m1 * a1[1][0] - F1y + F2y, [-m1 * a1[1][1], -m1 * g])             # link 1, y
    r_j1 = (-lc1 * s1, lc1 * c1)                                        # joint 1 - COM 1
    r_j2 = ((l1 - lc1) * s1, -(l1 - lc1) * c1)                          # joint 2 - COM 1
    eq(I1 * T1 - _cross(r_j1, F1) + _cross(r_j2, F2), [-b1 * w1, b2 * w2])  # link 1, rotation
    eq(m2 * a2[0][0] - F2x, [-m2 * a2[0][1]])                            # link 2, x
    eq(m2 * a2[1][0] - F2y, [-m2 * a2[1][1], -m2 * g])                   # link 2, y
    r_j2c2 = (-lc2 * s12, lc2 * c12)                                    # joint 2 - COM 2
    eq(I2 * (T1 + T2) - _cross(r_j2c2, F2), [-b2 * w2])                  # link 2, rotation
    A, b = np.array(rows), np.array(rhs)
    return np.linalg.solve(A, b), A, b, np.array(mags)


def test_double_pendulum_matches_newton_euler():
    """As for the cart-pole: xdot of the DIP == the Newton-Euler solution of the three free
    bodies, to 4 n eps (cond(A) |z| + ||A^-1|| ||b|_abs|) for each solve, summed."""
    model = rc.cart_double_pendulum
    rng = np.random.default_rng(95)
    n = 300
    X = _random_states(model, rng, n, rate=10.0, cart_rate=3.0)
    U = rng.uniform(-20, 20, (n, 1))
    P = _random_params(model, rng, n, damping=True)
    F = model.xdot(X, U, P)
    M = model.mass_matrix(X[:, :3], P)
    worst = (0.0, 0.0)
    for i in range(n):
        z, A, _, babs = _newton_euler_dip(X[i], U[i, 0], dict(zip(model.PARAM_NAMES, P[i])))
        qdd = F[i, 3:]
        rhs_abs = np.abs(U[i]) * np.array([1.0, 0.0, 0.0]) + np.abs(model.coriolis(X[i, :3], X[i, 3:], P[i])) \
            + np.abs(model.gravity(X[i, :3], P[i])) + np.abs(model.damping_coefficients(P[i]) * X[i, 3:])
        tol = 4 * 7 * EPS * (np.linalg.cond(A) * np.linalg.norm(z) + np.linalg.norm(np.linalg.inv(A), 2) * np.linalg.norm(babs)) \
            + 4 * 3 * EPS * (np.linalg.cond(M[i]) * np.linalg.norm(qdd) + np.linalg.norm(np.linalg.inv(M[i]), 2) * np.linalg.norm(rhs_abs))
        err = np.abs(qdd - z[:3]).max()
        worst = (max(worst[0], err), max(worst[1], err / tol))
        assert err <= tol, (i, qdd, z[:3], tol)
    record("cart ref: cart_double_pendulum xdot vs Newton-Euler", *map(float, worst))


def test_double_pendulum_with_massless_second_link_is_cartpole():
    """m2 = I2 = 0: the (p, th1) rows/columns of the DIP's M and bias are the cart-pole's with
    mp = m1, lc = lc1, Ip = I1 (the second link's angle and rate must not matter)."""
    rng = np.random.default_rng(100)
    n = 200
    X = _random_states(rc.cart_double_pendulum, rng, n, rate=5.0)
    P = _random_params(rc.cart_double_pendulum, rng, n, damping=True)
    d = {k: P[:, i] for i, k in enumerate(rc.cart_double_pendulum.PARAM_NAMES)}
    d["m2"], d["I2"] = np.zeros(n), np.zeros(n)
    Pd = rc.cart_double_pendulum.param_vector(d)
    Pc = rc.cartpole.param_vector({"g": d["g"], "mc": d["mc"], "mp": d["m1"], "lc": d["lc1"], "Ip": d["I1"], "bc": d["bc"], "bp": d["b1"]})
    q, qd = X[:, :3], X[:, 3:]
    Md = rc.cart_double_pendulum.mass_matrix(q, Pd)
    Mc = rc.cartpole.mass_matrix(q[:, :2], Pc)
    np.testing.assert_allclose(Md[:, :2, :2], Mc, rtol=4 * EPS, atol=0)
    np.testing.assert_array_equal(Md[:, 2, :], 0.0)
    bd = rc.cart_double_pendulum.bias(q, qd, Pd)[:, :2]
    bc = rc.cartpole.bias(q[:, :2], qd[:, :2], Pc)
    tol = 8 * EPS * (np.abs(rc.cartpole.coriolis(q[:, :2], qd[:, :2], Pc)) + np.abs(rc.cartpole.gravity(q[:, :2], Pc))
                     + np.abs(rc.cartpole.damping_coefficients(Pc) * qd[:, :2]))
    err = np.abs(bd - bc)
    record("cart ref: DIP(m2=I2=0) bias vs cartpole", float(err.max()), float((err / np.where(tol > 0, tol, 1)).max()))
    assert (err <= tol).all()
    np.testing.assert_allclose(rc.cart_double_pendulum.energy(X, Pd),
                               rc.cartpole.energy(X[:, [0, 1, 3, 4]], Pc), rtol=0,
                               atol=16 * EPS * (np.abs(rc.cartpole.energy(X[:, [0, 1, 3, 4]], Pc)).max() + 1))
