"""DDP solver core (issue 3): LQ in one step, box-QP KKT per knot, expected vs actual reduction,
monotone cost, bounds respected, swing-up convergence of DDP and iLQR, bad input."""
from __future__ import annotations

import numpy as np
import pytest

from ddp_runtime import Bounds, CostWeights, load_model
from ddp_runtime.backward import BackwardFailure
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.problem import Problem
from ddp_runtime.types import InputMode, LineSearchRule, SolverOptions, StopReason
from ddp_runtime.arm.params import X_HANGING, X_UPRIGHT

from reference_model import DEFAULT_PARAMS, f as ref_f, jacobian_fd

W_SWING = CostWeights.diagonal([0.01, 0.01, 0, 0], [1e-3], [100, 100, 10, 10])


# -- LQ: one iteration equals an independent Riccati recursion --------------------------------
def riccati(A, B, P, R, P_N, e0, N):
    """Finite-horizon LQR for e+ = A e + B u with cost sum e'Pe + u'Ru + e_N'P_N e_N."""
    S = P_N.copy()
    Ks = []
    for _ in range(N):
        K = -np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
        S = P + A.T @ S @ A + A.T @ S @ B @ K
        S = 0.5 * (S + S.T)
        Ks.append(K)
    Ks.reverse()
    e = e0.copy()
    U = []
    for K in Ks:
        u = K @ e
        U.append(u)
        e = A @ e + B @ u
    return np.array(U), e


@pytest.mark.parametrize("second_order", [True, False])
def test_lq_problem_solves_in_one_iteration(second_order):
    # N = 60 (0.6 s): the upright linearisation is unstable (growth ~e^(9.6 t)), so the zero-control
    # nominal of a 3 s horizon reaches ~1e12 and x - xbar loses all precision; 60 is also not a
    # compiled horizon, so this exercises the per-knot fallback of rollout and derivatives
    dt, N = 0.01, 60
    model = load_model("linear", "euler", dt=dt)
    p = DEFAULT_PARAMS
    x_up = X_UPRIGHT.copy()
    # independent linearisation of the reference model at upright (central differences)
    Ac_fd = jacobian_fd(lambda x: ref_f(x, np.zeros(2), p), x_up)
    Bc_fd = jacobian_fd(lambda t: ref_f(np.broadcast_to(x_up, t.shape[:-1] + (4,)), t, p), np.zeros(2))
    Ac, Bc = Ac_fd.value, Bc_fd.value[:, :1]
    A, B = np.eye(4) + dt * Ac, dt * Bc
    rng = np.random.default_rng(3)
    Pm = np.diag(rng.uniform(0.5, 2, 4))
    R = np.array([[0.1]])
    P_N = np.diag(rng.uniform(10, 50, 4))
    w = CostWeights(Pm, R, P_N, x_up)
    x0 = x_up + np.array([0.1, -0.2, 0.3, 0.1])
    prob = Problem(model, x0, N, w, Bounds.unbounded(1))
    solver = DDPSolver(prob, SolverOptions(input_mode=InputMode.NONE, second_order=second_order))
    res = solver.solve(np.zeros((N, 1)), mu=0.0, max_iterations=1)
    U_ref, eN = riccati(A, B, Pm, R, P_N, x0 - x_up, N)
    assert res.history[0].accepted and res.history[0].alpha == 1.0
    # FD linearisation of the reference model: its error bound (Ac_fd.tol, < 4e-7 absolute on entries up
    # to 92) enters U amplified by the closed-loop sensitivity; 1e-6 relative is loose but can fail
    scale = np.abs(U_ref).max()
    assert Ac_fd.tol.max() < 1e-6
    assert np.abs(res.U - U_ref).max() <= 1e-6 * scale
    # the generated model's own linearisation: same problem, exact to round-off
    D = solver.derivatives(res.X, res.U)
    U_exact, _ = riccati(D.F_x[0], D.F_u[0], Pm, R, P_N, x0 - x_up, N)
    assert np.abs(res.U - U_exact).max() <= 1e-9 * scale
    # and a second iteration finds nothing left to do
    res2 = solver.solve(res.U, mu=0.0, max_iterations=3)
    assert res2.stop_reason in (StopReason.SMALL_FEEDFORWARD, StopReason.COST_CONVERGED)
    assert abs(res2.cost - res.cost) <= 1e-9 * res.cost


# -- box-QP feedforward KKT at every knot -------------------------------------------------------
@pytest.mark.parametrize("robot", ["pendubot", "full"])
def test_boxqp_feedforward_satisfies_kkt_at_every_knot(robot):
    model = load_model(robot, "rk4")
    nu = model.nu
    w = CostWeights(np.diag([0.01, 0.01, 0, 0]), 1e-3 * np.eye(nu), np.diag([100, 100, 10, 10]))
    lim = 1.0  # tight so that many knots clamp
    prob = Problem(model, X_HANGING, 300, w, Bounds.symmetric(lim, nu))
    solver = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP))
    rng = np.random.default_rng(0)
    U = np.clip(rng.normal(0, 1.0, (300, nu)), -lim, lim)
    cur = solver.initial_rollout(U, prob.x0)
    D = solver.derivatives(cur.X, cur.U)
    lf_x, lf_xx = solver.terminal(cur.X[-1])
    back = solver.backward(D, lf_x, lf_xx, cur.X, cur.U, 1.0)
    n_all_clamped = n_none = 0
    for i in range(300):
        H, g, k = back.Q_uu_reg[i], back.Q_u[i], back.gains.k[i]
        lo, hi = -lim - cur.U[i], lim - cur.U[i]
        assert np.all(k >= lo - 1e-12) and np.all(k <= hi + 1e-12)
        grad = H @ k + g
        at_lo = np.isclose(k, lo, atol=1e-9)
        at_hi = np.isclose(k, hi, atol=1e-9)
        free = ~(at_lo | at_hi)
        tol = 1e-7 * max(1.0, np.abs(g).max())  # ProxSuite eps_abs 1e-10 on the scaled problem, polished
        assert np.all(np.abs(grad[free]) <= tol), (i, grad, free)
        assert np.all(grad[at_lo] >= -tol) and np.all(grad[at_hi] <= tol)  # multipliers of the right sign
        assert np.all(back.gains.K[i][~free] == 0.0)  # clamped rows of K are exactly zero
        if free.any():
            Hf = H[np.ix_(free, free)]
            np.testing.assert_allclose(back.gains.K[i][free], -np.linalg.solve(Hf, back.Q_ux[i][free]),
                                       rtol=1e-9, atol=1e-12)
        n_all_clamped += (~free).all()
        n_none += free.all()
    assert n_all_clamped > 0 and n_none > 0  # both extremes were exercised


# -- expected reduction is first-order exact ----------------------------------------------------
@pytest.mark.parametrize("second_order", [True, False])
def test_expected_reduction_matches_actual_as_alpha_to_zero(second_order):
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.unbounded(1))
    solver = DDPSolver(prob, SolverOptions(input_mode=InputMode.NONE, second_order=second_order))
    rng = np.random.default_rng(1)
    cur = solver.initial_rollout(rng.normal(0, 1, (300, 1)), prob.x0)
    D = solver.derivatives(cur.X, cur.U)
    # the first-order prediction sum k'Q_u holds for any mu (the value update is consistent with the
    # gains used); take the smallest mu of the schedule that the sweep accepts
    for mu in (1e-6, 1e-3, 1.0, 1e3):
        try:
            back = solver.backward(D, *solver.terminal(cur.X[-1]), cur.X, cur.U, mu)
            break
        except BackwardFailure:
            continue
    errs = []
    for alpha in (1e-2, 1e-3, 1e-4):
        trial = solver.rollout(prob.x0, cur.X, cur.U, back.gains.k, back.gains.K, alpha)
        actual = cur.J - trial.J
        errs.append(abs(actual / back.expected_reduction(alpha) - 1))
    # the ratio's error is O(alpha): it shrinks about tenfold per decade
    assert errs[-1] < 1e-3
    assert errs[1] < 0.2 * errs[0] and errs[2] < 0.2 * errs[1]


# -- monotone cost, bounds, convergence ---------------------------------------------------------
@pytest.mark.parametrize("mode", [InputMode.CLAMP, InputMode.SQUASH, InputMode.BOXQP])
def test_cost_never_increases_and_bounds_hold(mode):
    model = load_model("pendubot", "rk4")
    lim = 5.0
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.symmetric(lim))
    res = DDPSolver(prob, SolverOptions(input_mode=mode, max_iterations=40)).solve()
    costs = res.costs
    assert all(b <= a for a, b in zip(costs, costs[1:]))
    assert len(costs) > 5
    assert np.all(res.U >= -lim) and np.all(res.U <= lim)
    # the states are the rollout of the controls actually applied
    X = [prob.x0]
    for u in res.U:
        X.append(model.step(X[-1], u))
    np.testing.assert_allclose(np.array(X), res.X, rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("robot,lim", [("pendubot", 5.0), ("acrobot", 3.5)])
@pytest.mark.parametrize("second_order", [True, False])
def test_open_loop_swingup_converges(robot, lim, second_order, record_property):
    model = load_model(robot, "rk4")
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.symmetric(lim))
    opts = SolverOptions(input_mode=InputMode.BOXQP, second_order=second_order, max_iterations=400,
                         cost_rtol=1e-7)
    res = DDPSolver(prob, opts).solve()
    record_property("iterations", res.iterations)
    record_property("cost", res.cost)
    print(f"{robot} {'DDP' if second_order else 'iLQR'}: {res.iterations} iterations, J = {res.cost:.4f}, "
          f"stop {res.stop_reason.value}, x_N = {np.round(res.X[-1], 3)}")
    assert res.stop_reason in (StopReason.COST_CONVERGED, StopReason.SMALL_FEEDFORWARD, StopReason.ALPHA_MIN)
    assert res.cost < 0.5 * res.initial_cost
    assert np.all(np.abs(res.U) <= lim)
    if robot == "acrobot":  # reaches upright within 3 s; the pendubot ends in a local minimum (q1 ~ 2)
        # within the goal set of the closed-loop success test: angles < 0.1 rad, speeds < 0.5 rad/s
        assert np.abs(res.X[-1, :2] - X_UPRIGHT[:2]).max() < 0.1
        assert np.abs(res.X[-1, 2:]).max() < 0.5


def test_paper_line_search_rule_also_descends():
    model = load_model("acrobot", "euler")
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.symmetric(3.5))
    res = DDPSolver(prob, SolverOptions(line_search=LineSearchRule.DECREASE, max_iterations=20)).solve()
    c = res.costs
    assert all(b < a for a, b in zip(c, c[1:])) and len(c) > 3


# -- bad input ------------------------------------------------------------------------------------
def test_bad_input_raises_clear_errors():
    model = load_model("pendubot", "rk4")
    good = dict(model=model, x0=X_HANGING, N=300, weights=W_SWING, bounds=Bounds.symmetric(5.0))
    with pytest.raises(ValueError, match="x0 must have shape"):
        Problem(**{**good, "x0": np.zeros(3)})
    with pytest.raises(ValueError, match="horizon N"):
        Problem(**{**good, "N": 0})
    with pytest.raises(ValueError, match="u_min must not exceed u_max"):
        Bounds([1.0], [-1.0])
    with pytest.raises(ValueError, match="R must be positive definite"):
        CostWeights.diagonal([1, 1, 0, 0], [0.0], [1, 1, 1, 1])
    with pytest.raises(ValueError, match="P_N must be positive definite"):
        CostWeights.diagonal([1, 1, 0, 0], [1.0], [1, 1, 1, -1])
    with pytest.raises(ValueError, match="P must be positive semidefinite"):
        CostWeights.diagonal([1, -1, 0, 0], [1.0], [1, 1, 1, 1])
    with pytest.raises(ValueError, match="nu = 1"):
        Problem(**{**good, "bounds": Bounds.symmetric(1.0, 2)})
    solver = DDPSolver(Problem(**good))
    U = np.zeros((300, 1))
    U[7] = np.nan
    with pytest.raises(ValueError, match="U_init contains NaN"):
        solver.solve(U)
    with pytest.raises(ValueError, match="U_init must have shape"):
        solver.solve(np.zeros((299, 1)))
    with pytest.raises(ValueError, match="needs finite bounds"):
        DDPSolver(Problem(**{**good, "bounds": Bounds.unbounded(1)}), SolverOptions(input_mode=InputMode.BOXQP))
    with pytest.raises(ValueError, match="max_iterations"):
        SolverOptions(max_iterations=0)
    with pytest.raises(ValueError, match="unknown input mode"):
        SolverOptions(input_mode="bogus")
    with pytest.raises(ValueError, match="mu_factor"):
        SolverOptions(mu_factor=1.0)


def test_final_gains_match_a_backward_sweep_at_the_returned_trajectory():
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.symmetric(3.5))
    # iLQR: Q_uu = R + F_u'V_xx F_u stays positive, so the final sweep runs at the returned mu
    solver = DDPSolver(prob, SolverOptions(max_iterations=4, final_gains=True, second_order=False))
    res = solver.solve()
    D = solver.derivatives(res.X, res.U)
    back = solver.backward(D, *solver.terminal(res.X[-1]), res.X, res.U, res.mu)
    np.testing.assert_array_equal(res.gains.K, back.gains.K)
    np.testing.assert_array_equal(res.gains.k, back.gains.k)


def test_time_budget_returns_the_best_plan_so_far():
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.symmetric(3.5))
    res = DDPSolver(prob, SolverOptions(max_iterations=400, time_budget_s=0.02, backend="compiled")).solve()
    assert res.stop_reason is StopReason.TIME_BUDGET
    assert res.cost <= res.initial_cost and res.cost == min(res.costs)
    assert 0.02 <= res.total_s < 1.0


def test_time_budget_can_be_waived_for_one_solve_and_mpc_waives_it_for_the_first_plan():
    from ddp_runtime.mpc import MPCOptions, RecedingHorizonController
    model = load_model("acrobot", "rk4")
    prob = Problem(model, X_HANGING, 300, W_SWING, Bounds.symmetric(3.5))
    opts = SolverOptions(max_iterations=30, time_budget_s=1e-9, backend="compiled")  # over before iteration 1
    res = DDPSolver(prob, opts).solve(budget=False)
    assert res.stop_reason is not StopReason.TIME_BUDGET and res.iterations > 1
    ctl = RecedingHorizonController(prob, opts, MPCOptions(first_iterations=30, step_iterations=5))
    _, first, _, _ = ctl.control(X_HANGING)
    assert first.stop_reason is not StopReason.TIME_BUDGET and first.iterations > 1
    _, step, _, _ = ctl.control(first.X[1])
    assert step.stop_reason is StopReason.TIME_BUDGET


def test_time_budget_from_a_config_file_reaches_the_solver_and_the_flag_wins(tmp_path):
    """[run] time_budget (s) sets SwingupConfig.time_budget_s and the controller's solver option;
    a flag (make_config's time_budget_s, --time-budget) overrides it; absent, there is none."""
    from ddp_runtime.experiments import build_controller, load_config, make_config
    f = tmp_path / "budget.toml"
    f.write_text("[run]\ntime_budget = 0.004\n")
    cfg = load_config(f)
    config = make_config("acrobot", "boxqp", cfg)
    assert config.solver.time_budget_s == 0.004
    assert build_controller(config).mpc.solver_options.time_budget_s == 0.004
    assert make_config("acrobot", "boxqp", cfg, time_budget_s=0.5).solver.time_budget_s == 0.5
    assert make_config("acrobot", "boxqp", load_config()).solver.time_budget_s is None
