"""Compiled backward sweep (issue 5): same gains, Q terms, d1/d2, counts and BackwardFailure as the
Python reference (backward.BackwardSweep) for all input modes, DDP and iLQR, nu = 1 and 2; same
full DDP solves; a missing or stale sweep library is refused."""
from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from codegen import sweep_build
from ddp_runtime import Bounds, CostWeights, load_model
from ddp_runtime.backward import BackwardFailure, BackwardSweep
from ddp_runtime.compiled import CompiledBackwardSweep, load_sweep_library
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.functions import GENERATED_DIR, GeneratedLibraryError, StaleLibraryError
from ddp_runtime.model import HorizonDerivatives
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, InputMode, SolverOptions
from ddp_runtime.arm.params import X_HANGING

LIMITS = {"pendubot": 5.0, "acrobot": 3.5, "full": 3.0}
ROBOTS = list(LIMITS)
MODES = list(InputMode)
MU_LADDER = (0.0, 1e-4, 1e-2, 1.0, 100.0, 1e4, 1e6, 1e8)
RTOL = 1e-9
_PROBLEMS: dict[str, Problem] = {}


def problem(robot: str) -> Problem:
    if robot not in _PROBLEMS:
        model = load_model(robot, "rk4")
        nu = model.nu
        w = CostWeights(np.diag([0.01, 0.01, 0, 0]), 1e-3 * np.eye(nu), np.diag([100, 100, 10, 10]))
        _PROBLEMS[robot] = Problem(model, X_HANGING, 300, w, Bounds.symmetric(LIMITS[robot], nu))
    return _PROBLEMS[robot]


def nominal(robot, mode, second_order, kind):
    """(solver, D, lf_x, lf_xx, X, controls): after a few DDP iterations of the swing-up ("ddp"),
    or the rollout of random bounded controls ("random")."""
    prob = problem(robot)
    solver = DDPSolver(prob, SolverOptions(input_mode=mode, second_order=second_order, max_iterations=4,
                                           backend=Backend.COMPILED))
    if kind == "ddp":
        res = solver.solve()
        X, ctrl = res.X, res.controls
    else:
        rng = np.random.default_rng(100 * ROBOTS.index(robot) + 10 * MODES.index(mode) + int(second_order))
        lim = LIMITS[robot]
        V = rng.uniform(-lim, lim, (prob.N, prob.nu))
        if mode is InputMode.SQUASH:
            V = rng.normal(0.0, 2.0, (prob.N, prob.nu))
        cur = solver.initial_rollout(V, prob.x0)
        X, ctrl = cur.X, cur.controls
    D = solver.derivatives(X, ctrl)
    lf_x, lf_xx = solver.terminal(X[prob.N])
    return solver, D, lf_x, lf_xx, X, ctrl


def assert_close(a, b, what):
    scale = max(float(np.abs(b).max()), 1e-300)
    err = float(np.abs(np.asarray(a) - np.asarray(b)).max())
    assert err <= RTOL * scale, f"{what}: max |diff| {err:.3e} > {RTOL} * {scale:.3e}"


def assert_same_result(c, p):
    assert_close(c.gains.k, p.gains.k, "k")
    assert_close(c.gains.K, p.gains.K, "K")
    assert_close(c.Q_u, p.Q_u, "Q_u")
    assert_close(c.Q_uu_reg, p.Q_uu_reg, "Q_uu_reg")
    assert_close(c.Q_ux, p.Q_ux, "Q_ux")
    assert abs(c.d1 - p.d1) <= RTOL * abs(p.d1), (c.d1, p.d1)
    assert abs(c.d2 - p.d2) <= RTOL * abs(p.d2), (c.d2, p.d2)
    assert (c.n_clamped, c.qp_solves) == (p.n_clamped, p.qp_solves)
    # the clamped rows of K are exactly zero in both
    np.testing.assert_array_equal(np.all(c.gains.K == 0, axis=2), np.all(p.gains.K == 0, axis=2))


def run(sweep, args, mu):
    try:
        return sweep(*args, mu)
    except BackwardFailure as exc:
        return exc


# -- one backward sweep, both backends, same inputs ----------------------------------------------
@pytest.mark.parametrize("kind", ["ddp", "random"])
@pytest.mark.parametrize("second_order", [True, False], ids=["DDP", "iLQR"])
@pytest.mark.parametrize("mode", MODES, ids=[m.value for m in MODES])
@pytest.mark.parametrize("robot", ROBOTS)
def test_backward_sweep_matches_python(robot, mode, second_order, kind):
    solver, *args = nominal(robot, mode, second_order, kind)
    prob = solver.problem
    py = BackwardSweep(prob, mode, second_order)
    routes = ("exact", "proxsuite") if mode is InputMode.BOXQP and kind == "random" else ("exact",)
    cs = {r: CompiledBackwardSweep(prob, mode, second_order, qp_route=r) for r in routes}
    compared = 0
    for mu in MU_LADDER:
        p = run(py, args, mu)
        for route, cc in cs.items():
            c = run(cc, args, mu)
            if isinstance(p, BackwardFailure):
                assert isinstance(c, BackwardFailure), (route, mu, p)
                assert (c.knot, c.why) == (p.knot, p.why), (route, mu)
                continue
            assert not isinstance(c, BackwardFailure), (route, mu, c)
            assert_same_result(c, p)
            if route == "proxsuite":
                assert cc.last_proxsuite_solves == p.qp_solves
            compared += 1
        if not isinstance(p, BackwardFailure):
            break  # compared at the smallest mu of the ladder that works (failures before it too)
    assert compared > 0
    if mode is InputMode.BOXQP:
        assert p.n_clamped > 0  # the box QP was exercised


def test_failure_knot_and_reason_match_for_indefinite_quu():
    # full DDP on random controls: Q_uu (with the second-order terms) is indefinite somewhere
    for robot in ("acrobot", "full"):
        solver, *args = nominal(robot, InputMode.NONE, True, "random")
        py = BackwardSweep(solver.problem, InputMode.NONE, True)
        cc = CompiledBackwardSweep(solver.problem, InputMode.NONE, True)
        p, c = run(py, args, 0.0), run(cc, args, 0.0)
        assert isinstance(p, BackwardFailure) and isinstance(c, BackwardFailure)
        assert (c.knot, c.why) == (p.knot, p.why)
        assert "not positive" in c.why


@pytest.mark.parametrize("robot", ["pendubot", "full"])
def test_non_finite_input_raises_as_python(robot):
    solver, D, lf_x, lf_xx, X, U = nominal(robot, InputMode.BOXQP, False, "random")
    l_u = D.l_u.copy()
    l_u[150, 0] = np.nan
    D_bad = dataclasses.replace(D, l_u=l_u)
    for mode in (InputMode.NONE, InputMode.BOXQP):
        py = BackwardSweep(solver.problem, mode, False)
        cc = CompiledBackwardSweep(solver.problem, mode, False)
        outcome = []
        for sweep in (py, cc):
            try:
                sweep(D_bad, lf_x, lf_xx, X, U, 1.0)
                outcome.append(None)
            except BackwardFailure as exc:
                outcome.append(("BackwardFailure", exc.knot, exc.why))
            except ValueError:
                outcome.append(("ValueError",))
        assert outcome[0] is not None and outcome[0] == outcome[1], (mode, outcome)


def test_results_are_not_overwritten_by_later_calls():
    solver, *args = nominal("pendubot", InputMode.BOXQP, True, "ddp")
    cc = CompiledBackwardSweep(solver.problem, InputMode.BOXQP, True)
    first = cc(*args, 1.0)
    k, K = first.gains.k.copy(), first.gains.K.copy()
    cc(*args, 10.0)
    run(cc, args, 0.0)  # possibly a failure half way through the sweep
    np.testing.assert_array_equal(first.gains.k, k)
    np.testing.assert_array_equal(first.gains.K, K)


# -- the box QP on synthetic knots ------------------------------------------------------------------
def synthetic_qps(nu, N, rng, lim):
    """HorizonDerivatives with F_u = 0, so that knot i is the independent box QP
    min l_u'd + d'l_uu d/2 on [-lim - U_i, lim - U_i]; every other knot has its unconstrained (or, for
    nu = 2, its partially clamped) minimiser at 1e-11 .. 1e-5 (relative) from a bound."""
    U = rng.uniform(-lim, lim, (N, nu))
    H = np.zeros((N, nu, nu))
    g = np.zeros((N, nu))
    for i in range(N):
        Q, _ = np.linalg.qr(rng.normal(size=(nu, nu)))
        Hi = Q @ np.diag(10 ** rng.uniform(-1.5, 1.5, nu)) @ Q.T
        Hi = 0.5 * (Hi + Hi.T)
        lo, hi = -lim - U[i], lim - U[i]
        d = rng.uniform(-2 * lim, 2 * lim, nu)
        if i % 2:
            eps = rng.choice([-1, 1]) * 10.0 ** rng.integers(-11, -4)
            j = rng.integers(nu)
            bound = hi[j] if rng.random() < 0.5 else lo[j]
            if nu == 1 or rng.random() < 0.5:
                d[j] = bound + eps * max(1.0, abs(bound))
            else:  # the other input clamped, input j's conditional minimiser next to its bound
                c = 1 - j
                d[c] = hi[c] + 0.5 if rng.random() < 0.5 else lo[c] - 0.5
                d[j] = bound + eps - Hi[j, c] / Hi[j, j] * (np.clip(d[c], lo[c], hi[c]) - d[c])
        H[i], g[i] = Hi, -Hi @ d
    eye = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    D = HorizonDerivatives(np.zeros((N, 4)), eye, np.zeros((N, 4, nu)), np.zeros(N), rng.normal(size=(N, 4)),
                           g, 0.1 * eye, H, rng.normal(size=(N, nu, 4)))
    return D, U


@pytest.mark.parametrize("robot", ["pendubot", "full"])
def test_box_qp_matches_python_on_synthetic_knots(robot):
    model = load_model(robot, "rk4")
    nu, N, lim = model.nu, 400, 2.0
    w = CostWeights(np.diag([0.01, 0.01, 0, 0]), 1e-3 * np.eye(nu), np.diag([100, 100, 10, 10]))
    prob = Problem(model, X_HANGING, N, w, Bounds.symmetric(lim, nu))
    rng = np.random.default_rng(11)
    D, U = synthetic_qps(nu, N, rng, lim)
    args = (D, np.zeros(4), np.eye(4), np.zeros((N + 1, 4)), U)
    p = BackwardSweep(prob, InputMode.BOXQP, False)(*args, 0.0)
    assert p.qp_solves > N / 3 and p.n_clamped > N / 3
    for route in ("exact", "proxsuite"):
        cc = CompiledBackwardSweep(prob, InputMode.BOXQP, False, qp_route=route)
        assert_same_result(cc(*args, 0.0), p)
        if route == "exact":
            assert cc.last_proxsuite_solves <= 2  # the exact active set verified almost everywhere
        else:
            assert cc.last_proxsuite_solves == p.qp_solves


def test_proxsuite_failure_is_reported_at_the_same_knot():
    from ddp_runtime.boxqp import BoxQPSolver
    solver, *args = nominal("full", InputMode.BOXQP, False, "random")
    py = BackwardSweep(solver.problem, InputMode.BOXQP, False)
    py._qp = BoxQPSolver(2, eps_abs=1e-10, max_iter=1)
    cc = CompiledBackwardSweep(solver.problem, InputMode.BOXQP, False, qp_route="proxsuite", qp_max_iter=1)
    p, c = run(py, args, 1.0), run(cc, args, 1.0)
    assert isinstance(p, BackwardFailure) and isinstance(c, BackwardFailure)
    assert c.knot == p.knot
    assert c.why.split("(")[0] == p.why.split("(")[0] == "ProxSuite returned PROXQP_MAX_ITER_REACHED after 1 iterations "


# -- full solves ---------------------------------------------------------------------------------
# Full DDP runs are sensitive to round-off: a 1e-15 change of U_init changes the Python
# solve of these cases by more than 1e-9 within 15 iterations (full/boxqp/DDP by ~1e-5), so for
# them the compiled solve is compared with the Python solve's own sensitivity instead.
SENSITIVE = {("full", InputMode.BOXQP, True), ("full", InputMode.CLAMP, True),
             ("pendubot", InputMode.SQUASH, False), ("pendubot", InputMode.SQUASH, True),
             ("pendubot", InputMode.BOXQP, True)}


def _diff(a, b):
    cost = max(abs(x - y) / abs(x) for x, y in zip(a.costs, b.costs))
    return cost, float(np.abs(a.U - b.U).max() / np.abs(a.U).max())


@pytest.mark.slow
@pytest.mark.parametrize("second_order", [True, False], ids=["DDP", "iLQR"])
@pytest.mark.parametrize("mode", MODES, ids=[m.value for m in MODES])
@pytest.mark.parametrize("robot", ROBOTS)
def test_full_solve_matches_python(robot, mode, second_order):
    prob = problem(robot)

    def solve(backend, U0=None):
        opts = SolverOptions(input_mode=mode, second_order=second_order, max_iterations=15, backend=backend)
        return DDPSolver(prob, opts).solve(U0)

    p, c = solve(Backend.PYTHON), solve(Backend.COMPILED)
    assert (c.iterations, c.stop_reason, len(c.costs)) == (p.iterations, p.stop_reason, len(p.costs))
    cost_tol = u_tol = RTOL
    if (robot, mode, second_order) in SENSITIVE:
        pp = solve(Backend.PYTHON, np.full((prob.N, prob.nu), 1e-15))
        s_cost, s_u = _diff(p, pp)
        cost_tol, u_tol = max(RTOL, 10 * s_cost), max(RTOL, 10 * s_u)
    else:
        assert [h.alpha for h in c.history] == [h.alpha for h in p.history]
        assert [h.backward_failures for h in c.history] == [h.backward_failures for h in p.history]
    d_cost, d_u = _diff(p, c)
    assert d_cost <= cost_tol and d_u <= u_tol, (d_cost, d_u, cost_tol, u_tol)


# -- options and the library check ----------------------------------------------------------------
def test_backend_option():
    assert SolverOptions().backend is Backend.PYTHON
    assert SolverOptions(backend="compiled").backend is Backend.COMPILED
    with pytest.raises(ValueError, match="unknown backend"):
        SolverOptions(backend="fortran")
    solver = DDPSolver(problem("pendubot"), SolverOptions(backend="compiled"))
    assert isinstance(solver.backward, CompiledBackwardSweep)
    with pytest.raises(ValueError, match="qp_route"):
        CompiledBackwardSweep(problem("pendubot"), InputMode.BOXQP, True, qp_route="magic")


KEY = sweep_build.size_key(4, 1)


def _copy_generated(tmp_path):
    manifest = json.loads((GENERATED_DIR / sweep_build.MANIFEST).read_text())
    shutil.copy(GENERATED_DIR / sweep_build.MANIFEST, tmp_path / sweep_build.MANIFEST)
    shutil.copy(GENERATED_DIR / "ddp_sweep.h", tmp_path / "ddp_sweep.h")
    entry = manifest["libraries"][KEY]
    shutil.copy(GENERATED_DIR / entry["library"], tmp_path / entry["library"])
    return manifest, entry


def test_missing_corrupt_or_foreign_sweep_library_is_refused(tmp_path, monkeypatch):
    load_sweep_library(4, 1)  # the real one
    with pytest.raises(GeneratedLibraryError, match="make codegen"):
        load_sweep_library(4, 1, tmp_path)  # no manifest
    with pytest.raises(GeneratedLibraryError, match="make codegen"):
        CompiledBackwardSweep(problem("pendubot"), InputMode.BOXQP, True, generated_dir=tmp_path)
    manifest, entry = _copy_generated(tmp_path)
    load_sweep_library(4, 1, tmp_path, verify=True)
    with pytest.raises(GeneratedLibraryError, match="nx = 5, nu = 1"):
        load_sweep_library(5, 1, tmp_path)  # no library of that size
    path = tmp_path / sweep_build.MANIFEST

    def write(e, **top):
        path.write_text(json.dumps({**manifest, **top, "libraries": {KEY: e}}))

    # the library file does not match its checksum
    write({**entry, "library_sha256": "0" * 64})
    with pytest.raises(StaleLibraryError, match="checksum"):
        load_sweep_library(4, 1, tmp_path)
    # built for another ABI, platform or manifest layout
    from ddp_runtime.artifacts import SWEEP_ABI_VERSION
    write({**entry, "abi": SWEEP_ABI_VERSION - 1})
    with pytest.raises(StaleLibraryError, match=f"has ABI {SWEEP_ABI_VERSION - 1}, this runtime calls {SWEEP_ABI_VERSION}"):
        load_sweep_library(4, 1, tmp_path)
    write({**entry, "platform": "darwin-arm64"})
    with pytest.raises(StaleLibraryError, match="built for darwin-arm64"):
        load_sweep_library(4, 1, tmp_path)
    write(entry, schema=1)
    with pytest.raises(StaleLibraryError, match="schema 1"):
        load_sweep_library(4, 1, tmp_path)
    # the header the declarations are read from was altered
    write(entry)
    (tmp_path / "ddp_sweep.h").write_text("/* BEGIN CDEF */ int x; /* END CDEF */")
    with pytest.raises(StaleLibraryError, match="ddp_sweep.h is missing or does not match"):
        load_sweep_library(4, 1, tmp_path)
    # the manifest names a library that is not there
    (tmp_path / entry["library"]).unlink()
    with pytest.raises(GeneratedLibraryError, match="missing"):
        load_sweep_library(4, 1, tmp_path)


def test_codegen_check_reports_a_stale_sweep(tmp_path, monkeypatch):
    """Freshness against the C++ sources is `python -m codegen check`'s (it asks the installed
    compiler, not the one the manifest recorded); the runtime still loads the library."""
    from codegen.check import stale_libraries
    _copy_generated(tmp_path)
    shutil.copy(GENERATED_DIR / "manifest.json", tmp_path / "manifest.json")
    for so in GENERATED_DIR.glob("*.so"):
        shutil.copy(so, tmp_path / so.name)
    assert stale_libraries(tmp_path) == []
    from codegen import fingerprint
    real = fingerprint.compiler_identity
    monkeypatch.setattr(fingerprint, "compiler_identity",
                        lambda c="gcc": "g++ (upgraded) 99.0" if c == sweep_build.CXX else real(c))
    sizes = json.loads((tmp_path / sweep_build.MANIFEST).read_text())["libraries"]
    assert [s.split(":")[0] for s in stale_libraries(tmp_path)] == [f"sweep {k}" for k in sorted(sizes)]
    from ddp_runtime import compiled
    compiled._LOADED.clear()
    assert load_sweep_library(4, 1, tmp_path).nx == 4


def test_sweep_build_reports_compiler_errors(tmp_path, monkeypatch):
    from codegen import fingerprint
    (tmp_path / sweep_build.MAIN_SOURCE).write_text("int broken = ;\n")
    monkeypatch.setattr(sweep_build, "SWEEP_DIR", tmp_path)
    with pytest.raises(fingerprint.CompilerError, match=r"(?s)ddp_solve.cpp \(nx = 4, nu = 1\) failed.*expected primary-expression"):
        sweep_build.compile_sweep(tmp_path / "libddp_sweep_test.so", 4, 1)
    assert not list(tmp_path.glob("libddp_sweep_test.so*"))
