"""Tests for ddp_runtime.boxqp (box-constrained QP of box-DDP, Tassa et al. 2014).

Tolerances (the solver default is ``eps_abs = 1e-10``; the objective handed to
ProxSuite is divided by ``s = max_i H_ii``, so "scaled" below means that):

* ``TOL_EXACT = 1e-9`` (relative to ``1 + |d|``): answers are polished by an
  exact Cholesky solve on the active set, so they agree with the enumeration
  oracle to rounding (measured worst ~5e-14 on 2000 problems per n).  The test
  problems have ``cond(H) <= 1e4``, so rounding stays below
  ``1e4 * 1e-16 * |d|`` -- 1e-9 is a wide margin and still 10 * eps_abs.
* ``TOL_RAW = 1e-7``: ProxSuite alone (``polish = False``).  Its stopping
  test bounds the scaled dual residual by ``eps_abs`` and the duality gap by
  ``eps_abs / 10``; the error of a free input is then
  ``<~ eps_abs * cond(H) = 1e-10 * 1e3`` and the distance of a clamped input
  to its bound ``<~ gap / |z/s| = 1e-11 / 1e-2`` for the well-posed problems
  used there (``cond(H) <= 1e3``, ``|z|/s >= 1e-2``), i.e. <= ~1e-7.
  Measured worst over 2000 such problems per n: ~3e-8 (n = 2).
* ``kkt_tol``: ``|H d + g + z| <= eps_abs * (max|H| (1 + max|d|) + max|g|)``,
  the dual-residual tolerance ProxSuite itself guarantees, expressed in the
  scale of the problem (polished answers meet it with ~1e6 margin).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import proxsuite
import pytest

from ddp_runtime.boxqp import (
    BoxQPError,
    BoxQPResult,
    BoxQPSolver,
    NotPositiveDefiniteError,
)

EPS_ABS = 1e-10
TOL_EXACT = 1e-9
TOL_RAW = 1e-7
N_RANDOM = 250  # problems per dimension in the randomized tests (>= 200)


# --------------------------------------------------------------------------- #
# problem generators and the exact oracle
# --------------------------------------------------------------------------- #
def random_spd(rng, n, max_log_cond=3.0, log_scale=3.0):
    """SPD matrix with cond <= 10**max_log_cond and norm 10**U(-log_scale, log_scale)."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    scale = 10.0 ** rng.uniform(-log_scale, log_scale)
    eig = scale * 10.0 ** rng.uniform(-max_log_cond, 0.0, size=n)
    eig[0] = scale
    H = (Q * eig) @ Q.T
    return 0.5 * (H + H.T)


def random_box(rng, n, contains_zero):
    """Box with lower < upper; either lower < 0 < upper, or 0 outside the box."""
    if contains_zero:
        lower = -rng.uniform(0.05, 3.0, size=n)
        upper = rng.uniform(0.05, 3.0, size=n)
    else:
        lower = rng.uniform(0.1, 3.0, size=n)
        upper = lower + rng.uniform(0.05, 3.0, size=n)
        flip = rng.random(n) < 0.5
        lower, upper = np.where(flip, -upper, lower), np.where(flip, -lower, upper)
    return lower, upper


def constructed_problem(rng, n, pattern, contains_zero, max_log_cond=3.0):
    """Problem with a known, strictly complementary solution.

    ``pattern[i]`` is 'f' (free, strictly inside, >= 5% of the width from the
    bounds), 'l' (at lower, z_i <= -0.01 s) or 'u' (at upper, z_i >= 0.01 s).
    g is chosen so that (d*, z*) satisfies H d* + g + z* = 0.
    """
    H = random_spd(rng, n, max_log_cond)
    lower, upper = random_box(rng, n, contains_zero)
    s = np.max(np.diag(H))
    d = np.empty(n)
    z = np.zeros(n)
    for i, p in enumerate(pattern):
        if p == "f":
            d[i] = lower[i] + (upper[i] - lower[i]) * rng.uniform(0.05, 0.95)
        elif p == "l":
            d[i] = lower[i]
            z[i] = -s * rng.uniform(0.01, 3.0)
        else:
            d[i] = upper[i]
            z[i] = s * rng.uniform(0.01, 3.0)
    g = -(H @ d + z)
    return H, g, lower, upper, d, z


def plain_random_problem(rng, n):
    """Unstructured random problem (H, g, box all random)."""
    H = random_spd(rng, n, max_log_cond=3.0)
    g = rng.normal(size=n) * 10.0 ** rng.uniform(-2, 2) * np.max(np.diag(H))
    lower, upper = random_box(rng, n, contains_zero=rng.random() < 0.5)
    return H, g, lower, upper


def enumerate_active_sets(H, g, lower, upper):
    """Exact minimiser by enumerating the 3^n free/at-lower/at-upper patterns.

    For each pattern the clamped inputs are fixed and the free ones solve the
    reduced system; a candidate is kept if it is feasible and its multipliers
    z = -(H d + g) have the KKT signs (z >= 0 at upper, <= 0 at lower), up to
    rounding (1e-12 of the problem scale).  Among the kept ones (several only
    in degenerate cases, and then equal up to rounding) the lowest objective
    wins.  Returns (d, z, pattern).
    """
    n = g.shape[0]
    scale = np.max(np.abs(H)) * (1 + np.max(np.abs(np.r_[lower, upper]))) + np.max(np.abs(g))
    rtol = 1e-12
    best = None
    for pattern in itertools.product("flu", repeat=n):
        pat = np.array(pattern)
        free = pat == "f"
        d = np.where(pat == "l", lower, np.where(pat == "u", upper, 0.0))
        if free.any():
            c = ~free
            d[free] = np.linalg.solve(
                H[np.ix_(free, free)], -g[free] - H[np.ix_(free, c)] @ d[c]
            )
        z = -(H @ d + g)
        z[free] = 0.0
        wtol = rtol * (1 + np.max(np.abs(d)))
        if np.any(d < lower - wtol) or np.any(d > upper + wtol):
            continue
        if np.any(z[pat == "u"] < -rtol * scale) or np.any(z[pat == "l"] > rtol * scale):
            continue
        obj = g @ d + 0.5 * d @ H @ d
        if best is None or obj < best[0]:
            best = (obj, d, z, "".join(pattern))
    assert best is not None, "enumeration found no KKT point"
    return best[1], best[2], best[3]


def kkt_tol(H, g, d):
    return EPS_ABS * (np.max(np.abs(H)) * (1 + np.max(np.abs(d))) + np.max(np.abs(g)))


def assert_kkt(res: BoxQPResult, H, g, lower, upper):
    """KKT conditions of the box QP, in ProxSuite's sign convention."""
    d, z, free = res.delta, res.multipliers, res.free
    assert d.shape == z.shape == free.shape == (g.shape[0],)
    assert free.dtype == np.bool_
    # primal feasibility, exactly
    assert np.all(lower <= d) and np.all(d <= upper)
    # stationarity  H d + g + z = 0  (so the projected gradient vanishes)
    tol = kkt_tol(H, g, d)
    assert np.max(np.abs(H @ d + g + z)) <= tol
    # free inputs: gradient zero, multiplier zero
    assert np.all(np.abs((H @ d + g)[free]) <= tol)
    assert np.all(z[free] == 0.0)
    # clamped inputs: exactly at a bound, multiplier sign matches the bound
    clamped = ~free
    at_up = clamped & (d == upper) & (z > 0)
    at_lo = clamped & (d == lower) & (z < 0)
    assert np.array_equal(at_up | at_lo, clamped), (d, z, free, lower, upper)


def rel_err(a, b):
    return np.max(np.abs(a - b)) / (1.0 + np.max(np.abs(b)))


PATTERNS = {n: ["".join(p) for p in itertools.product("flu", repeat=n)] for n in (1, 2)}


# --------------------------------------------------------------------------- #
# KKT and exactness on random problems
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("n", [1, 2])
def test_kkt_and_enumeration_on_constructed_problems(n):
    """All clamped / none clamped / mixed, boxes with and without 0."""
    rng = np.random.default_rng(1000 + n)
    solver = BoxQPSolver(n)
    seen = {"all": 0, "none": 0, "mixed": 0, "zero_outside": 0}
    worst = 0.0
    for k in range(N_RANDOM):
        pattern = PATTERNS[n][k % len(PATTERNS[n])]
        contains_zero = (k // len(PATTERNS[n])) % 2 == 0
        H, g, lo, up, d_star, z_star = constructed_problem(rng, n, pattern, contains_zero)
        res = solver.solve(H, g, lo, up)
        assert_kkt(res, H, g, lo, up)
        np.testing.assert_array_equal(res.free, np.array(list(pattern)) == "f")
        d_enum, z_enum, pat_enum = enumerate_active_sets(H, g, lo, up)
        assert pat_enum == pattern  # oracle sanity
        worst = max(worst, rel_err(res.delta, d_enum), rel_err(res.delta, d_star))
        assert rel_err(res.multipliers, z_star) <= TOL_EXACT * max(1.0, np.max(np.abs(z_star)))
        nfree = res.free.sum()
        seen["all" if nfree == 0 else "none" if nfree == n else "mixed"] += 1
        seen["zero_outside"] += not (np.all(lo < 0) and np.all(up > 0))
    assert worst <= TOL_EXACT, worst
    assert seen["all"] >= 20 and seen["none"] >= 20 and seen["zero_outside"] >= 50
    assert n == 1 or seen["mixed"] >= 50


@pytest.mark.parametrize("n", [1, 2, 3])
def test_matches_enumeration_on_plain_random_problems(n):
    rng = np.random.default_rng(2000 + n)
    solver = BoxQPSolver(n)
    worst = 0.0
    counts = {"all": 0, "none": 0, "mixed": 0}
    for _ in range(N_RANDOM if n < 3 else 60):
        H, g, lo, up = plain_random_problem(rng, n)
        res = solver.solve(H, g, lo, up)
        assert_kkt(res, H, g, lo, up)
        d_enum, _, pat = enumerate_active_sets(H, g, lo, up)
        worst = max(worst, rel_err(res.delta, d_enum))
        nfree = pat.count("f")
        counts["all" if nfree == 0 else "none" if nfree == n else "mixed"] += 1
    assert worst <= TOL_EXACT, worst
    assert counts["all"] > 0 and counts["none"] > 0 and (n == 1 or counts["mixed"] > 0)


@pytest.mark.parametrize("n", [1, 2])
def test_proxsuite_settings_alone_are_accurate(n):
    """Without polishing, the chosen ProxSuite settings give <= 1e-7 (see TOL_RAW)."""
    rng = np.random.default_rng(3000 + n)
    solver = BoxQPSolver(n, skip_interior=False)
    solver.polish = False
    worst = 0.0
    for k in range(N_RANDOM):
        pattern = PATTERNS[n][k % len(PATTERNS[n])]
        H, g, lo, up, d_star, z_star = constructed_problem(rng, n, pattern, k % 2 == 0)
        res = solver.solve(H, g, lo, up)
        assert res.used_qp
        assert np.all(lo <= res.delta) and np.all(res.delta <= up)
        np.testing.assert_array_equal(res.free, np.array(list(pattern)) == "f")
        # clamped inputs are snapped exactly onto their bound
        np.testing.assert_array_equal(res.delta[~res.free], d_star[~res.free])
        assert np.all(res.multipliers[res.free] == 0.0)
        assert np.all(np.sign(res.multipliers) == np.sign(z_star))
        worst = max(worst, rel_err(res.delta, d_star))
    assert worst <= TOL_RAW, worst


def test_n1_equals_clip():
    rng = np.random.default_rng(4)
    for skip in (True, False):
        solver = BoxQPSolver(1, skip_interior=skip)
        for _ in range(N_RANDOM):
            h = 10.0 ** rng.uniform(-3, 3)
            g = rng.normal() * h * 10.0 ** rng.uniform(-1, 1)
            lo, up = random_box(rng, 1, contains_zero=rng.random() < 0.5)
            res = solver.solve([[h]], [g], lo, up)
            expected = np.clip(-g / h, lo, up)
            assert rel_err(res.delta, expected) <= TOL_EXACT
            assert res.free[0] == (lo[0] < -g / h < up[0])
            # multiplier: z = -(h d + g), positive at upper, negative at lower
            np.testing.assert_allclose(res.multipliers, -(h * expected + g), rtol=1e-9, atol=1e-12 * h)


# --------------------------------------------------------------------------- #
# shortcut, warm start, reuse
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("n", [1, 2])
def test_skip_interior_on_and_off_agree(n):
    rng = np.random.default_rng(5 + n)
    on, off = BoxQPSolver(n, skip_interior=True), BoxQPSolver(n, skip_interior=False)
    used = {True: 0, False: 0}
    for k in range(N_RANDOM):
        if k % 2:
            H, g, lo, up = plain_random_problem(rng, n)
        else:  # ensure plenty of interior optima
            H, g, lo, up, *_ = constructed_problem(rng, n, "f" * n, k % 4 == 0)
        r_on, r_off = on.solve(H, g, lo, up), off.solve(H, g, lo, up)
        assert r_off.used_qp
        interior = np.all(lo < -np.linalg.solve(H, g)) and np.all(-np.linalg.solve(H, g) < up)
        assert r_on.used_qp == (not interior)
        if not r_on.used_qp:
            assert r_on.iterations == 0 and np.all(r_on.free) and np.all(r_on.multipliers == 0)
        used[r_on.used_qp] += 1
        assert rel_err(r_on.delta, r_off.delta) <= TOL_EXACT
        np.testing.assert_array_equal(r_on.free, r_off.free)
    assert used[True] > 20 and used[False] > 20


@pytest.mark.parametrize("n", [1, 2])
def test_warm_start_gives_same_answer(n):
    rng = np.random.default_rng(7 + n)
    solver = BoxQPSolver(n, skip_interior=False)
    for k in range(N_RANDOM):
        H, g, lo, up = plain_random_problem(rng, n)
        cold = solver.solve(H, g, lo, up)
        for guess in (cold.delta, rng.normal(size=n) * 3, (lo + up) / 2, up + 10.0):
            warm = solver.solve(H, g, lo, up, warm_start=guess)
            assert warm.used_qp
            assert rel_err(warm.delta, cold.delta) <= TOL_EXACT
            np.testing.assert_array_equal(warm.free, cold.free)
    # a cold solve after warm ones is not affected by them
    again = solver.solve(H, g, lo, up)
    np.testing.assert_array_equal(again.delta, cold.delta)


def test_one_qp_object_and_history_independence():
    rng = np.random.default_rng(11)
    solver = BoxQPSolver(2, skip_interior=False)
    solver.polish = False  # look at ProxSuite's own output
    qp = solver._qp
    H, g, lo, up, *_ = constructed_problem(rng, 2, "fu", True)
    first = solver.solve(H, g, lo, up)
    for _ in range(30):
        solver.solve(*plain_random_problem(rng, 2), warm_start=rng.normal(size=2))
        solver.solve(*plain_random_problem(rng, 2))
    second = solver.solve(H, g, lo, up)
    assert solver._qp is qp
    np.testing.assert_array_equal(first.delta, second.delta)
    np.testing.assert_array_equal(first.multipliers, second.multipliers)
    assert first.iterations == second.iterations


def test_scale_invariance():
    """Scaling (H, g) by c leaves delta unchanged and scales the multipliers by c."""
    rng = np.random.default_rng(12)
    solver = BoxQPSolver(2)
    for k in range(40):
        H, g, lo, up, d_star, z_star = constructed_problem(rng, 2, PATTERNS[2][k % 9], True)
        for c in (1e-6, 1e6):
            res = solver.solve(c * H, c * g, lo, up)
            assert rel_err(res.delta, d_star) <= TOL_EXACT
            assert np.max(np.abs(res.multipliers - c * z_star)) <= TOL_EXACT * c * np.max(np.abs(H))


# --------------------------------------------------------------------------- #
# multiplier sign convention
# --------------------------------------------------------------------------- #
def test_proxsuite_native_box_sign_convention():
    """ProxSuite itself: H x + g + z = 0 with z > 0 at u_box, z < 0 at l_box."""
    qp = proxsuite.proxqp.dense.QP(1, 0, 0, True)
    qp.settings.eps_abs = 1e-12
    H = np.array([[1.0]])
    qp.init(H, np.array([-2.0]), None, None, None, None, None,
            l_box=np.array([-1.0]), u_box=np.array([1.0]))
    qp.solve()
    assert qp.results.x[0] == pytest.approx(1.0, abs=1e-8)
    assert qp.results.z[0] == pytest.approx(1.0, abs=1e-8)  # 1 - 2 + z = 0
    qp.update(g=np.array([2.0]))
    qp.solve()
    assert qp.results.x[0] == pytest.approx(-1.0, abs=1e-8)
    assert qp.results.z[0] == pytest.approx(-1.0, abs=1e-8)  # -1 + 2 + z = 0


def test_wrapper_sign_convention():
    solver = BoxQPSolver(2)
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    # pushes input 0 up and input 1 down
    res = solver.solve(H, [-10.0, 10.0], [-1.0, -1.0], [1.0, 1.0])
    np.testing.assert_array_equal(res.delta, [1.0, -1.0])
    np.testing.assert_array_equal(res.free, [False, False])
    assert res.multipliers[0] > 0 > res.multipliers[1]
    np.testing.assert_allclose(H @ res.delta + [-10.0, 10.0] + res.multipliers, 0, atol=1e-12)


def test_degenerate_zero_width_box():
    """lower == upper is allowed: the input is clamped unless its gradient is 0."""
    solver = BoxQPSolver(2)
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    g = np.array([1.0, 1.0])
    res = solver.solve(H, g, [0.3, -1.0], [0.3, 1.0])
    assert_kkt(res, H, g, np.array([0.3, -1.0]), np.array([0.3, 1.0]))
    np.testing.assert_allclose(res.delta, [0.3, -1.0], atol=0)
    d_enum, _, _ = enumerate_active_sets(H, g, np.array([0.3, -1.0]), np.array([0.3, 1.0]))
    assert rel_err(res.delta, d_enum) <= TOL_EXACT


# --------------------------------------------------------------------------- #
# free-block gain
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("n", [1, 2, 3])
def test_free_block_gain(n):
    rng = np.random.default_rng(20 + n)
    solver = BoxQPSolver(n)
    nx = 4
    for _ in range(20):
        H = random_spd(rng, n)
        Q_ux = rng.normal(size=(n, nx)) * np.max(np.diag(H))
        for mask in itertools.product([False, True], repeat=n):
            free = np.array(mask)
            K = solver.free_block_gain(H, Q_ux, free)
            assert K.shape == (n, nx)
            assert np.all(K[~free] == 0.0)  # exactly zero
            if free.any():
                expected = -np.linalg.inv(H[np.ix_(free, free)]) @ Q_ux[free]
                # cond(H_ff) <= 1e3: 1e-10 relative is rounding with margin
                np.testing.assert_allclose(K[free], expected, rtol=1e-10,
                                           atol=1e-10 * np.max(np.abs(expected)))
    # consistency with solve(): all free -> K = -H^{-1} Q_ux
    H = random_spd(rng, n)
    Q_ux = rng.normal(size=(n, nx))
    np.testing.assert_allclose(solver.free_block_gain(H, Q_ux, np.ones(n, bool)),
                               -np.linalg.solve(H, Q_ux), rtol=1e-10, atol=1e-12)


def test_free_block_gain_only_needs_the_free_block_pd():
    solver = BoxQPSolver(2)
    H = np.array([[1.0, 0.0], [0.0, -1.0]])
    Q_ux = np.ones((2, 3))
    K = solver.free_block_gain(H, Q_ux, np.array([True, False]))
    np.testing.assert_array_equal(K, [[-1.0, -1.0, -1.0], [0.0, 0.0, 0.0]])
    with pytest.raises(NotPositiveDefiniteError, match="free block"):
        solver.free_block_gain(H, Q_ux, np.array([False, True]))


def test_free_block_gain_bad_input():
    solver = BoxQPSolver(2)
    H = np.eye(2)
    with pytest.raises(ValueError, match=r"Q_ux must have shape \(2, nx\)"):
        solver.free_block_gain(H, np.ones((3, 2)), np.array([True, True]))
    with pytest.raises(ValueError, match="Q_ux must be finite"):
        solver.free_block_gain(H, np.array([[np.nan], [0.0]]), np.array([True, True]))
    with pytest.raises(ValueError, match="free must be a boolean array"):
        solver.free_block_gain(H, np.ones((2, 1)), np.array([1, 0]))
    with pytest.raises(ValueError, match=r"free must have shape \(2,\)"):
        solver.free_block_gain(H, np.ones((2, 1)), np.array([True]))
    with pytest.raises(ValueError, match=r"H must have shape \(2, 2\)"):
        solver.free_block_gain(np.eye(3), np.ones((2, 1)), np.array([True, True]))


# --------------------------------------------------------------------------- #
# bad input and failures
# --------------------------------------------------------------------------- #
def test_result_is_frozen():
    res = BoxQPSolver(1).solve([[1.0]], [0.0], [-1.0], [1.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.delta = np.zeros(1)


def test_constructor_validation():
    with pytest.raises(ValueError, match="n must be >= 1"):
        BoxQPSolver(0)
    with pytest.raises(TypeError, match="n must be an int"):
        BoxQPSolver(1.5)
    with pytest.raises(ValueError, match="eps_abs must be finite and > 0"):
        BoxQPSolver(2, eps_abs=0.0)
    with pytest.raises(ValueError, match="max_iter must be an int >= 1"):
        BoxQPSolver(2, max_iter=0)
    with pytest.raises(ValueError, match="active_tol must be finite and >= 0"):
        BoxQPSolver(2, active_tol=-1.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(H=np.eye(3)), r"H must have shape \(2, 2\)"),
        (dict(H=np.ones(2)), r"H must have shape \(2, 2\)"),
        (dict(g=np.ones(3)), r"g must have shape \(2,\)"),
        (dict(g=np.ones((2, 1))), r"g must have shape \(2,\)"),
        (dict(lower=np.ones(1)), r"lower must have shape \(2,\)"),
        (dict(upper=np.ones(3)), r"upper must have shape \(2,\)"),
        (dict(warm_start=np.ones(3)), r"warm_start must have shape \(2,\)"),
        (dict(H=np.array([[1.0, np.nan], [np.nan, 1.0]])), "H must be finite"),
        (dict(g=np.array([np.nan, 0.0])), "g must be finite"),
        (dict(lower=np.array([-np.inf, -1.0])), "lower must be finite"),
        (dict(upper=np.array([1.0, np.nan])), "upper must be finite"),
        (dict(warm_start=np.array([np.nan, 0.0])), "warm_start must be finite"),
        (dict(lower=np.array([-1.0, 2.0])), r"lower > upper at indices \[1\]"),
        (dict(H=np.array([[1.0, 0.5], [0.0, 1.0]])), "H must be symmetric"),
    ],
)
def test_solve_bad_input(kwargs, match):
    args = dict(H=np.eye(2), g=np.zeros(2), lower=-np.ones(2), upper=np.ones(2))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        BoxQPSolver(2).solve(**args)


@pytest.mark.parametrize("skip_interior", [True, False])
@pytest.mark.parametrize(
    "H",
    [np.array([[1.0, 2.0], [2.0, 1.0]]),  # indefinite
     np.array([[1.0, 1.0], [1.0, 1.0]]),  # singular PSD
     -np.eye(2)],
)
def test_not_positive_definite(H, skip_interior):
    solver = BoxQPSolver(2, skip_interior=skip_interior)
    with pytest.raises(NotPositiveDefiniteError, match="H is not positive definite"):
        solver.solve(H, np.ones(2), -np.ones(2), np.ones(2))
    assert issubclass(NotPositiveDefiniteError, BoxQPError)
    # the solver is still usable afterwards
    res = solver.solve(np.eye(2), np.array([5.0, 0.0]), -np.ones(2), np.ones(2))
    np.testing.assert_array_equal(res.delta, [-1.0, 0.0])


def test_tiny_asymmetry_is_accepted():
    H = np.array([[2.0, 0.5 + 1e-13], [0.5, 1.0]])
    res = BoxQPSolver(2).solve(H, [1.0, 1.0], [-1.0, -1.0], [1.0, 1.0])
    assert np.all(np.isfinite(res.delta))


def test_max_iter_raises_boxqp_error():
    solver = BoxQPSolver(2, max_iter=1, skip_interior=False)
    H = np.array([[2.0, 0.9], [0.9, 1.0]])
    with pytest.raises(BoxQPError, match="PROXQP_MAX_ITER_REACHED"):
        solver.solve(H, np.array([-10.0, 3.0]), -np.ones(2), np.ones(2))
