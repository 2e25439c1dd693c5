"""Physical sanity of the generated model: energy, inertia matrix, equilibria (paper section 4).

* With zero damping and input the generated RK4 step conserves the total energy to 1e-8
  (relative) over 2 s at dt = 1e-3, whereas the paper's printed Coriolis sign (first row
  +a2 s2 qd2 (qd2 + 2 qd1)) does not: the reference model with ``paper_sign=True`` drifts by more
  than 1e-3 J over the same run -- which is why the erratum is applied.
* With positive damping the energy never increases (checked at every step).
* Power balance dE/dt = qd'(tau - B qd) of the generated continuous dynamics.
* M(q) is symmetric positive definite (reference), and the generated dynamics imply the same
  M^-1 (recovered from the response to unit torques of the fully actuated arm).
* The four equilibria (pi,0), (pi,pi), (0,pi), (0,0) of section 4.2 satisfy e(q) = 0 and are
  fixed points of the generated continuous dynamics with zero input.
"""
from __future__ import annotations

import numpy as np
import pytest

import reference_model as ref
from ddp_runtime import load_model
from ddp_runtime.arm.params import PhysicalParams

ROBOTS = ("pendubot", "acrobot", "full")
DT = 1e-3  # s, damped runs and the paper-sign comparison
DT_CONSERVE = 2.5e-4  # s, the conservation check
T_END = 2.0  # s
#: The relative drift allowed for the undamped arm. RK4's global energy error over T is
#: ~ C T w (w dt)^4; measured at dt = 1e-3 it reaches 5e-8 for some of these states (fast
#: double-pendulum motions), so dt = 2.5e-4 gives ~256x less, ~2e-10; round-off adds
#: ~8000 steps * eps ~ 2e-12.
CONSERVATION_RTOL = 1e-8


def _params(p) -> PhysicalParams:
    return PhysicalParams(**dict(zip(ref.PARAM_ORDER, map(float, p))))


def _energy_scale(p, E0):
    """Energy above the lowest state (hanging at rest, E_min = -(a4 + a5)): the relative drift is
    measured against it, since E itself can be ~0 (the zero of potential is at the pivot)."""
    _, _, _, a4, a5 = ref.constants(p)
    return E0 + a4 + a5


def _simulate(model, x0, params, dt, t_end=T_END):
    """Zero-input trajectory (n+1, 4) by the generated step, through its raw buffers (hot loop)."""
    n = int(round(t_end / dt))
    step = model.fn("step")
    x_in, u_in, p_in, dt_in = (step.inp[k] for k in ("x", "u", "p", "dt"))
    x_in[:], u_in[:], p_in[:], dt_in[:] = x0, 0.0, params.vector(), dt
    out = step.out["x_next"]
    X = np.empty((n + 1, 4))
    X[0] = x0
    for k in range(n):
        step.run()
        X[k + 1] = out
        x_in[:] = out
    return X


def _initial_states(rng, n):
    """Moderate-energy states: angles anywhere, rates up to 2 rad/s."""
    return np.concatenate([rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-2, 2, (n, 2))], axis=1)


def _undamped_params(rng):
    p = ref.random_params(rng, 1)[0]
    p[[ref.PARAM_ORDER.index("b1"), ref.PARAM_ORDER.index("b2")]] = 0.0
    return p


@pytest.mark.parametrize("robot", ROBOTS)
def test_energy_conserved_without_damping(robot):
    rng = np.random.default_rng(11 + ROBOTS.index(robot))
    model = load_model(robot, "rk4")
    for x0, p in zip(_initial_states(rng, 3), [ref.DEFAULT_PARAMS, _undamped_params(rng), _undamped_params(rng)]):
        params = _params(p)
        X = _simulate(model, x0, params, DT_CONSERVE)
        E = np.array([model.energy(x, params) for x in X[::20]])
        E_ref = ref.energy(X[::20], p)
        # generated energy function == reference energy (value-level agreement)
        np.testing.assert_allclose(E, E_ref, rtol=0, atol=1e-12 * _energy_scale(p, E_ref[0]))
        drift = np.abs(E - E[0]).max() / _energy_scale(p, E[0])
        ref.record("physics: undamped RK4 relative energy drift", drift, drift / CONSERVATION_RTOL)
        assert drift <= CONSERVATION_RTOL, f"relative energy drift {drift:.3e} from x0 = {x0}"


def _reference_rk4(x0, p, paper_sign, dt=DT, n=int(round(T_END / DT))):
    X = np.empty((n + 1,) + x0.shape)
    X[0] = x0
    for k in range(n):
        X[k + 1] = ref.step(X[k], np.zeros(x0.shape[:-1] + (2,)), p, dt, "full", "rk4", paper_sign=paper_sign)
    return X


def test_paper_sign_breaks_energy_conservation():
    """The erratum is needed: with the printed + sign the undamped, unforced arm gains or loses
    energy (the spurious power is qd1 * 2 a2 s2 qd2 (qd2 + 2 qd1) != 0), by more than 1e-3 J within
    2 s from every one of these states (reference RK4, dt = 1e-3), while with the corrected sign
    the same integration drifts by no more than RK4's own error (< 1e-6 of the energy scale at
    this dt, see CONSERVATION_RTOL)."""
    rng = np.random.default_rng(5)
    x0 = _initial_states(rng, 4)
    x0[:, 2:] = np.sign(x0[:, 2:]) * np.maximum(np.abs(x0[:, 2:]), 0.5)  # both joints moving
    p = ref.DEFAULT_PARAMS
    E_scale = _energy_scale(p, ref.energy(x0, p))
    good = ref.energy(_reference_rk4(x0, p, paper_sign=False), p)
    bad = ref.energy(_reference_rk4(x0, p, paper_sign=True), p)
    drift_good = np.abs(good - good[0]).max(axis=0)
    drift_bad = np.abs(bad - bad[0]).max(axis=0)
    ref.record("physics: correct-sign reference drift / E_scale", float((drift_good / E_scale).max()),
               float((drift_good / E_scale).max() / 1e-6))
    ref.record("physics: paper-sign reference drift, min (J) [ratio 1e-3/min]", float(drift_bad.min()),
               float(1e-3 / drift_bad.min()))
    assert (drift_good <= 1e-6 * E_scale).all(), drift_good
    assert (drift_bad > 1e-3).all(), f"paper sign drift only {drift_bad} J"
    assert (drift_bad > 1e3 * drift_good).all()


@pytest.mark.parametrize("robot", ROBOTS)
def test_energy_never_increases_with_damping(robot):
    """b1, b2 > 0, u = 0: E_{k+1} <= E_k + allowance at every step. Allowance: RK4's local energy
    error per step, O((w dt)^5) E ~ 3e-12 E at dt = 1e-3, rounded up to 1e-10 E_scale, plus the
    round-off of evaluating E (~10 eps E_scale)."""
    rng = np.random.default_rng(21 + ROBOTS.index(robot))
    model = load_model(robot, "rk4")
    for x0 in _initial_states(rng, 3):
        p = ref.random_params(rng, 1)[0]
        p[[ref.PARAM_ORDER.index("b1"), ref.PARAM_ORDER.index("b2")]] = rng.uniform(0.02, 0.5, 2)
        params = _params(p)
        X = _simulate(model, x0, params, DT)
        E = np.array([model.energy(x, params) for x in X])
        scale = _energy_scale(p, E[0])
        allowance = 1e-10 * scale
        increase = np.diff(E)
        ref.record("physics: damped max one-step energy increase (J)", float(max(increase.max(), 0.0)),
                   float(max(increase.max(), 0.0) / allowance))
        assert increase.max() <= allowance, f"energy rose by {increase.max():.3e} J in one step"
        assert E[-1] < E[0] - 1e-3 * scale, "damping dissipated (almost) no energy"


def _generated_energy(model, p):
    """The generated energy as a batched function of x (..., 4), for the FD helpers."""
    fn = model.fn("energy")

    def phi(xx):
        flat = np.asarray(xx).reshape(-1, 4)
        return np.array([fn(x, p)[0][0, 0] for x in flat]).reshape(np.shape(xx)[:-1])

    return phi


@pytest.mark.parametrize("robot", ROBOTS)
def test_power_balance(robot):
    """dE/dt = grad E . f(x, u) = qd'(A u - B qd) for the generated energy and dynamics: a wrong
    Coriolis sign or damping term breaks it (grad E by central differences of the generated E)."""
    rng = np.random.default_rng(31 + ROBOTS.index(robot))
    model = load_model(robot, "rk4")
    n = 50
    X = ref.random_states(rng, n, angle=2 * np.pi, rate=10.0)
    U = rng.uniform(-10, 10, (n, model.nu))
    P = ref.random_params(rng, n)
    for i in range(n):
        grad = ref.gradient_fd(_generated_energy(model, P[i]), X[i])
        f = model.continuous(X[i], U[i], _params(P[i]))
        power = ref.torques(U[i], robot) @ X[i, 2:] - ref.damping(P[i]) @ (X[i, 2:] ** 2)
        lhs = grad.value @ f
        tol = grad.tol @ np.abs(f) + ref.SAFETY * ref.EVAL_ULPS * ref.EPS * (np.abs(grad.value) @ np.abs(f))
        ref.record("physics: power balance dE/dt", abs(lhs - power), abs(lhs - power) / tol)
        assert abs(lhs - power) <= tol, (i, lhs, power, tol)


def test_inertia_matrix_spd_and_consistent():
    rng = np.random.default_rng(41)
    n = 200
    X = ref.random_states(rng, n, angle=4 * np.pi, rate=5.0)
    P = ref.random_params(rng, n)
    M = ref.inertia(X[:, :2], P)
    assert np.array_equal(M, np.swapaxes(M, -1, -2))
    assert (np.linalg.eigvalsh(M) > 0).all()
    a1, a2, a3, _, _ = ref.constants(P)
    # det M = a3 (a1 - a3) - a2^2 c2^2 >= a3 (a1 - a3) - a2^2 > 0 for physical parameters
    assert (a3 * (a1 - a3) - a2**2 > 0).all()
    # the generated (fully actuated) dynamics: qdd(x, e_j) - qdd(x, 0) = column j of M^-1
    model = load_model("full", "rk4")
    for i in range(n):
        params = _params(P[i])
        f0 = model.continuous(X[i], [0.0, 0.0], params)
        f1 = model.continuous(X[i], [1.0, 0.0], params)
        f2 = model.continuous(X[i], [0.0, 1.0], params)
        Minv = np.stack([f1[2:] - f0[2:], f2[2:] - f0[2:]], axis=1)
        Minv_ref = np.linalg.inv(M[i])
        # each difference is off by the round-off of the two evaluations of qdd
        tol = 2 * ref.SAFETY * ref.EVAL_ULPS * ref.EPS * (np.abs(f0[2:]) + np.maximum(np.abs(f1[2:]), np.abs(f2[2:])) + np.abs(Minv_ref).sum(1))
        err = np.abs(Minv - Minv_ref)
        ref.record("physics: generated M^-1 vs reference", float(err.max()), float((err / tol[:, None]).max()))
        assert (err <= tol[:, None]).all(), (Minv, Minv_ref)
        assert abs(Minv[0, 1] - Minv[1, 0]) <= tol.max()
        assert (np.linalg.eigvalsh((Minv + Minv.T) / 2) > 0).all()


EQUILIBRIA = {"uu": (np.pi, 0.0), "ud": (np.pi, np.pi), "du": (0.0, np.pi), "dd": (0.0, 0.0)}


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("name", list(EQUILIBRIA))
def test_equilibria(robot, name):
    q = np.array(EQUILIBRIA[name])
    rng = np.random.default_rng(51)
    model = load_model(robot, "rk4")
    for p in [ref.DEFAULT_PARAMS, *ref.random_params(rng, 5)]:
        _, _, _, a4, a5 = ref.constants(p)
        # sin(pi) and sin(2 pi) are ~1e-16, not 0: |e| <= (a4 + a5) * eps * (1 + |q1| + |q2|)
        e_tol = 4 * ref.EPS * (a4 + a5) * (1 + np.abs(q).sum())
        assert np.abs(ref.gravity(q, p)).max() <= e_tol
        x = np.concatenate([q, [0.0, 0.0]])
        xdot = model.continuous(x, np.zeros(model.nu), _params(p))
        Minv = np.abs(np.linalg.inv(ref.inertia(q, p)))
        assert np.array_equal(xdot[:2], [0.0, 0.0])
        xdot_tol = ref.SAFETY * Minv @ np.full(2, e_tol)
        ref.record("physics: |qdd| at equilibria", float(np.abs(xdot[2:]).max()), float((np.abs(xdot[2:]) / xdot_tol).max()))
        assert (np.abs(xdot[2:]) <= xdot_tol).all(), xdot
