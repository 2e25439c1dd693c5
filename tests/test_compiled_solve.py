"""The whole solve compiled (issue 20, item 2): every iterate of the compiled solve (X, U, V, k, K,
cost, mu, stop reason, history) equals the Python solver's (ddp.py + backward.py, the oracle) to
1e-9 for every shipped model, all four input modes, DDP and iLQR, the stopping rules and options;
the compiled rollout equals forward.Rollout; a horizon without generated horizon-wide functions
is solved at the same cost per knot; the call releases the GIL."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from ddp_runtime import load_model
from ddp_runtime.ddp import DDPSolver, NonFiniteRolloutError
from ddp_runtime.forward import Rollout
from ddp_runtime.functions import available_models, read_manifest
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, Bounds, InputMode, LineSearchRule, SolverOptions

#: relative agreement of every iterate: |a - b| <= RTOL * max(1, max |a|) per array
RTOL = 1e-9
ITERATES = 6
N_SHORT = 60  # not a generated horizon: the oracle then calls the per-knot functions from Python


def _libraries():
    """(model name, integrator) of every library in the generated directory."""
    libs = read_manifest().get("libraries", {})
    return sorted({(e["model"]["name"], e["integrator"]) for e in libs.values() if "model" in e})


#: the libraries the fast subset (-m "not slow") solves on both backends: the paper's robots, friction,
#: the implicit step and the quadrotor; `make test` solves every library
FAST_LIBRARIES = {("pendubot", "euler"), ("pendubot", "rk4"), ("acrobot", "rk4"), ("arm_full_friction", "rk4"),
                  ("acrobot_friction_implicit", "rk4"), ("planar_quadrotor", "rk4")}


def _library_params():
    """_libraries() as pytest parameters, those outside FAST_LIBRARIES marked slow."""
    return [pytest.param(n, i, marks=() if (n, i) in FAST_LIBRARIES else pytest.mark.slow) for n, i in _libraries()]


def _problem(name, integrator, N):
    model = load_model(name, integrator)
    t = model.task
    bounds = t.bounds() if np.isfinite(t.u_max).all() else Bounds.symmetric(1.0, model.nu)
    return Problem(model, t.x0, N, t.weights(), bounds)


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    scale = max(1.0, float(np.max(np.abs(a)))) if a.size else 1.0
    err = float(np.max(np.abs(a - b))) if a.size else 0.0
    assert err <= RTOL * scale, f"{what}: max |python - compiled| = {err:.3e} > {RTOL:g} x {scale:.3g}"


def _same(ref, res, tag):
    assert ref.iterations == res.iterations, f"{tag}: iterations {ref.iterations} vs {res.iterations}"
    assert ref.stop_reason is res.stop_reason, f"{tag}: stop {ref.stop_reason} vs {res.stop_reason}"
    for f in ("X", "U"):
        _close(getattr(ref, f), getattr(res, f), f"{tag} {f}")
    assert (ref.V is None) == (res.V is None)
    if ref.V is not None:
        _close(ref.V, res.V, f"{tag} V")
    _close(ref.gains.k, res.gains.k, f"{tag} k")
    _close(ref.gains.K, res.gains.K, f"{tag} K")
    _close([ref.cost, ref.initial_cost], [res.cost, res.initial_cost], f"{tag} cost")
    _close([ref.mu, ref.mu_factor], [res.mu, res.mu_factor], f"{tag} mu")
    assert len(ref.history) == len(res.history)
    for hr, hc in zip(ref.history, res.history):
        assert (hr.iteration, hr.accepted, hr.backward_failures, hr.n_clamped) == \
            (hc.iteration, hc.accepted, hc.backward_failures, hc.n_clamped), f"{tag} history {hr} vs {hc}"
        _close([hr.cost, hr.mu, hr.alpha, hr.expected, hr.actual], [hc.cost, hc.mu, hc.alpha, hc.expected, hc.actual],
               f"{tag} history {hr.iteration}")


def _compare(prob, options, iterates=ITERATES, **solve_kw):
    """Solve with 1..iterates iterations on both backends (every iterate) and compare."""
    py = DDPSolver(prob, options)
    cc = DDPSolver(prob, SolverOptions(**{**options.__dict__, "backend": Backend.COMPILED}))
    for it in range(1, iterates + 1):
        _same(py.solve(max_iterations=it, **solve_kw), cc.solve(max_iterations=it, **solve_kw),
              f"{prob.model.name} {options.input_mode.value} 2nd={options.second_order} it={it}")


def test_every_shipped_library_is_covered():
    names = {n for n, _ in _libraries()}
    assert names == set(available_models()) and len(names) >= 10
    assert FAST_LIBRARIES <= set(_libraries())


@pytest.mark.parametrize("name,integrator", _library_params())
@pytest.mark.parametrize("mode", list(InputMode))
def test_every_iterate_equals_python_every_model(name, integrator, mode):
    prob = _problem(name, integrator, N_SHORT)
    _compare(prob, SolverOptions(input_mode=mode, backend=Backend.PYTHON))


@pytest.mark.parametrize("name", ["pendubot", "acrobot", "cartpole"])
def test_ilqr_every_iterate_equals_python(name):
    prob = _problem(name, "rk4", N_SHORT)
    _compare(prob, SolverOptions(input_mode=InputMode.BOXQP, second_order=False, backend=Backend.PYTHON))


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("built", [True, False])
def test_a_solve_of_the_other_method_equals_a_solver_built_for_it(backend, built):
    """solve(second_order=...) on a solver built for the other method gives the iterates of a
    solver built for this one (the MPC's ilqr_replans), and the solver's own method is restored."""
    prob = _problem("acrobot", "rk4", N_SHORT)
    x0 = np.array([0.4, -0.3, 1.0, 0.5])
    U0 = np.random.default_rng(3).uniform(-1.0, 1.0, (N_SHORT, 1))
    other = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, second_order=built, backend=backend))
    own = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, second_order=not built, backend=backend))
    for it in (1, 3, 6):
        _same(own.solve(U0, x0=x0, max_iterations=it),
              other.solve(U0, x0=x0, max_iterations=it, second_order=not built), f"{backend.value} it={it}")
    _same(DDPSolver(prob, other.options).solve(U0, x0=x0, max_iterations=4),
          other.solve(U0, x0=x0, max_iterations=4), f"{backend.value}: its own method afterwards")
    a = own.solve(U0, x0=x0, max_iterations=4)
    b = other.solve(U0, x0=x0, max_iterations=4)
    assert np.abs(a.U - b.U).max() > 1e-6, "the two methods gave the same iterate: the test cannot tell them apart"


def test_generated_horizon_every_iterate_equals_python():
    """At the generated N = 300 the oracle uses the horizon-wide functions (map / mapaccum)."""
    prob = _problem("pendubot", "rk4", 300)
    _compare(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON))


def test_long_solve_equals_python_within_its_own_roundoff_sensitivity():
    """A full solve to its stop (18 iterations): full DDP amplifies round-off (numpy's and Eigen's
    sums differ in the last bits), so beyond the first iterates the compiled solve is compared
    with the oracle's own sensitivity: the Python solve against itself from U_init = 1e-15."""
    prob = _problem("pendubot", "rk4", 300)
    o = SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON, max_iterations=40)
    py = DDPSolver(prob, o)
    ref, pert = py.solve(), py.solve(np.full((300, 1), 1e-15))
    res = DDPSolver(prob, SolverOptions(**{**o.__dict__, "backend": Backend.COMPILED})).solve()
    assert ref.stop_reason.value == res.stop_reason.value == "cost_converged"
    assert ref.iterations == res.iterations
    for f in ("X", "U"):
        a, b, c = getattr(ref, f), getattr(res, f), getattr(pert, f)
        sens = float(np.abs(a - c).max())
        assert float(np.abs(a - b).max()) <= max(RTOL * np.abs(a).max(), 10 * sens), f
    assert abs(ref.cost - res.cost) <= max(RTOL * ref.cost, 10 * abs(ref.cost - pert.cost))


@pytest.mark.parametrize("options", [
    dict(line_search=LineSearchRule.DECREASE),
    dict(stop_on_line_search_failure=True, mu_init=1e-6),
    dict(final_gains=True),
    dict(feedforward_tol=0.5),  # small_feedforward stop
    dict(cost_rtol=1e-2),
], ids=lambda d: ",".join(d))
def test_options_and_stopping_rules_equal_python(options):
    prob = _problem("acrobot", "rk4", N_SHORT)
    _compare(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON, **options), iterates=8)


def test_stopping_rules_are_exercised():
    """The option cases above reach the stops they are meant for (else they would test nothing)."""
    prob = _problem("acrobot", "rk4", N_SHORT)
    seen = set()
    for kw in (dict(feedforward_tol=0.5), dict(cost_rtol=1e-2), dict(stop_on_line_search_failure=True, mu_init=1e-6)):
        res = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED,
                                            max_iterations=8, **kw)).solve()
        seen.add(res.stop_reason.value)
    assert {"small_feedforward", "cost_converged"} <= seen


@pytest.mark.parametrize("mu_max", [1e3, 1e-4], ids=["retries", "max_regularization"])
def test_backward_failures_raise_mu_as_in_python(mu_max):
    """Far from the nominal with a tiny mu, full DDP's Q_uu is indefinite: the sweep fails, mu rises
    (Tassa's schedule) and the sweep is redone, or the solve stops at mu_max."""
    prob = _problem("acrobot", "rk4", N_SHORT)
    U0 = np.random.default_rng(3).uniform(-3, 3, (N_SHORT, 1))
    x0 = np.array([2.0, -1.0, 3.0, -4.0])
    o = SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON, mu_init=1e-6, mu_max=mu_max)
    py = DDPSolver(prob, o)
    cc = DDPSolver(prob, SolverOptions(**{**o.__dict__, "backend": Backend.COMPILED}))
    for it in range(1, 6):
        a, b = py.solve(U0, x0=x0, max_iterations=it), cc.solve(U0, x0=x0, max_iterations=it)
        _same(a, b, f"failures it={it}")
    assert a.history[0].backward_failures > 0
    assert (a.stop_reason.value == "max_regularization") == (mu_max < 1)


def test_warm_started_solve_with_carried_regularization():
    prob = _problem("pendubot", "rk4", N_SHORT)
    o = SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON)
    rng = np.random.default_rng(7)
    U0 = rng.uniform(-2, 2, (N_SHORT, 1))
    x0 = np.array([0.3, -0.2, 1.0, 0.5])
    _compare(prob, o, iterates=4, x0=x0, mu=0.3, mu_factor=2.56)
    py = DDPSolver(prob, o)
    cc = DDPSolver(prob, SolverOptions(**{**o.__dict__, "backend": Backend.COMPILED}))
    _same(py.solve(U0, x0=x0, mu=0.3, mu_factor=2.56, max_iterations=5),
          cc.solve(U0, x0=x0, mu=0.3, mu_factor=2.56, max_iterations=5), "warm start")


def test_params_and_stage_weights_reach_the_compiled_solve():
    prob = _problem("acrobot", "rk4", N_SHORT)
    o = SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON, max_iterations=5)
    py, cc = DDPSolver(prob, o), DDPSolver(prob, SolverOptions(**{**o.__dict__, "backend": Backend.COMPILED}))
    params = prob.params
    names, vec = params.names, np.array(params.vector())
    new = type(params)(names, vec * np.where(np.arange(vec.size) % 2 == 0, 1.1, 1.0))
    P_seq = np.broadcast_to(np.diag([1.0, 2.0, 0.1, 0.1]), (N_SHORT, 4, 4)).copy()
    for s in (py, cc):
        s.set_params(new)
        s.set_stage_weights(P_seq)
    a, b = py.solve(), cc.solve()
    _same(a, b, "set_params + set_stage_weights")
    c = DDPSolver(prob, SolverOptions(**{**o.__dict__, "backend": Backend.COMPILED})).solve()
    assert abs(c.cost - b.cost) > 1e-6 * abs(c.cost)  # the change did reach the compiled solve


@pytest.mark.parametrize("mode", list(InputMode))
def test_compiled_rollout_equals_python(mode):
    prob = _problem("acrobot", "rk4", 300)  # forward.Rollout uses the generated rollout_300
    b = prob.bounds
    lo, hi = (np.full(1, -np.inf), np.full(1, np.inf)) if mode is InputMode.NONE else (b.u_min, b.u_max)
    ref = Rollout(prob, lo, hi, mode is InputMode.SQUASH)
    cc = DDPSolver(prob, SolverOptions(input_mode=mode, backend=Backend.COMPILED)).rollout
    rng = np.random.default_rng(11)
    Xbar = rng.normal(0, 0.5, (301, 4))
    Ubar = rng.uniform(-3, 3, (300, 1))
    k = rng.normal(0, 0.5, (300, 1))
    K = rng.normal(0, 0.3, (300, 1, 4))
    for alpha in (1.0, 0.25, 0.0):
        r1, r2 = ref(prob.x0, Xbar, Ubar, k, K, alpha), cc(prob.x0, Xbar, Ubar, k, K, alpha)
        for f in ("X", "U"):
            _close(getattr(r1, f), getattr(r2, f), f"rollout {mode.value} {f}")
        _close(r1.J, r2.J, "rollout J")
        if mode is InputMode.SQUASH:
            _close(r1.V, r2.V, "rollout V")


def _bitwise(a, b, tag):
    """Two SolveResults equal bit for bit (the arrays, costs, mu, stop and history but its timings)."""
    for f in ("X", "U", "V"):
        va, vb = getattr(a, f), getattr(b, f)
        assert (va is None) == (vb is None) and (va is None or np.array_equal(va, vb)), f"{tag}: {f} differs"
    assert np.array_equal(a.gains.k, b.gains.k) and np.array_equal(a.gains.K, b.gains.K), f"{tag}: gains differ"
    assert (a.cost, a.initial_cost, a.iterations, a.stop_reason, a.mu, a.mu_factor) == \
        (b.cost, b.initial_cost, b.iterations, b.stop_reason, b.mu, b.mu_factor), f"{tag}: scalars differ"
    strip = [(h.iteration, h.cost, h.mu, h.alpha, h.expected, h.actual, h.accepted, h.backward_failures, h.n_clamped)
             for h in a.history]
    assert strip == [(h.iteration, h.cost, h.mu, h.alpha, h.expected, h.actual, h.accepted, h.backward_failures,
                      h.n_clamped) for h in b.history], f"{tag}: history differs"


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("mode", list(InputMode))
def test_a_given_initial_rollout_gives_the_solve_bit_for_bit(backend, mode):
    """solve(initial=...) with the warm start an MPC has (a closed-loop re-simulation of a plan from a
    new state, whose controls are then U_init) skips the solve's own initial rollout and returns the
    same solve bit for bit, every iterate count; a rollout that is not of (x0, U_init) is refused."""
    prob = _problem("pendubot", "rk4", N_SHORT)
    solver = DDPSolver(prob, SolverOptions(input_mode=mode, backend=backend))
    plan = solver.solve(max_iterations=4)
    x = plan.X[1] + np.array([0.02, -0.01, 0.1, -0.05])
    Xs = np.vstack([plan.X[1:], plan.X[-1:]])
    Cs = np.vstack([(plan.V if plan.V is not None else plan.U)[1:], (plan.V if plan.V is not None else plan.U)[-1:]])
    Ks = np.concatenate([plan.gains.K[1:], plan.gains.K[-1:]])
    warm = solver.rollout(x, Xs, Cs, np.zeros_like(Cs), Ks, 0.0)
    assert not np.array_equal(warm.controls, Cs)  # the feedback moved the controls: not the open-loop shift
    for it in (1, 2, 5):
        _bitwise(solver.solve(warm.controls, x0=x, max_iterations=it, mu=0.1, mu_factor=2.0),
                 solver.solve(warm.controls, x0=x, max_iterations=it, mu=0.1, mu_factor=2.0, initial=warm),
                 f"{backend.value} {mode.value} it={it}")
    with pytest.raises(ValueError, match="start at x0 with the controls U_init"):
        solver.solve(warm.controls, x0=x + 1e-9, initial=warm)
    with pytest.raises(ValueError, match="start at x0 with the controls U_init"):
        solver.solve(warm.controls + 1e-9, x0=x, initial=warm)
    with pytest.raises(ValueError, match="must be a RolloutResult"):
        solver.solve(warm.controls, x0=x, initial=(warm.X, warm.U))


def test_nonfinite_initial_rollout_is_refused():
    prob = _problem("pendubot", "rk4", N_SHORT)
    cc = DDPSolver(prob, SolverOptions(input_mode=InputMode.NONE, backend=Backend.COMPILED))
    U = np.zeros((N_SHORT, 1))
    U[3] = 1e300
    with pytest.raises(NonFiniteRolloutError, match="not finite"):
        cc.solve(U)


def test_time_budget_stops_the_compiled_solve():
    prob = _problem("pendubot", "rk4", 300)
    cc = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, time_budget_s=1e-9,
                                       max_iterations=50))
    res = cc.solve()
    assert res.stop_reason.value == "time_budget" and res.iterations == 1 and res.history == ()
    assert cc.solve(budget=False).stop_reason.value != "time_budget"


def _per_knot_seconds(N, repeats=15):
    """Min over repeats of (rollout + first iteration's derivatives and backward sweep) / N."""
    prob = _problem("pendubot", "rk4", N)
    s = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=1))
    Z, X, K = np.zeros((N, 1)), np.zeros((N + 1, 4)), np.zeros((N, 1, 4))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        s.rollout(prob.x0, X, Z, Z, K, 1.0)
        roll = time.perf_counter() - t0
        res = s.solve()
        best = min(best, (roll + res.history[0].backward_s) / N)
    return best


def test_any_horizon_costs_the_same_per_knot():
    """N = 300 has generated horizon-wide functions, N = 347 has none: the compiled solve uses
    neither, so the per-knot cost is the same (the Python loop over a non-generated horizon was
    150-200x slower). Minimum of interleaved repeats (robust to a noisy machine); 20 % allowed (issue 20)."""
    lib = load_model("pendubot", "rk4").library
    assert 300 in lib.horizons and 347 not in lib.horizons
    ratios = []
    for _ in range(3):
        ratios.append(_per_knot_seconds(347) / _per_knot_seconds(300))
    assert min(ratios) < 1.2, f"per-knot time ratio N=347 / N=300: {ratios}"


def test_the_compiled_solve_releases_the_gil():
    """A solve on a thread leaves the main thread running Python (cffi releases the GIL in the call)."""
    prob = _problem("pendubot", "rk4", 2000)
    s = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=3,
                                      cost_rtol=1e-300, feedforward_tol=1e-300))
    s.solve()
    t0 = time.perf_counter()
    s.solve()
    alone = time.perf_counter() - t0
    ticks = 0
    th = threading.Thread(target=s.solve)
    t0 = time.perf_counter()
    th.start()
    while th.is_alive():
        ticks += 1
        time.sleep(0)
    th.join()
    # with the GIL held for the whole call the main thread would get no ticks until it returns
    assert alone > 5e-3 and ticks > 10, (alone, ticks)
