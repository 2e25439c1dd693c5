"""State bounds in the DDP (issue 21, item 2): the augmented-Lagrangian solve against a ProxSuite
solution of the same stacked QP (a linear model, quadratic cost, control box and state bounds:
KKT conditions of the QP checked, the DDP's answer equal to it); the bound term's derivatives
against central differences of an independent NumPy expression; the compiled constrained solve
equal to the Python one; no bounds: the plain solve, bit for bit; the swing-up's joint speeds held."""
from __future__ import annotations

import numpy as np
import proxsuite
import pytest

import reference_model as ref
from ddp_runtime import load_model
from ddp_runtime.constrained import ALOptions, solve_constrained
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, Bounds, CostWeights, InputMode, SolverOptions, StateBounds
from stacked_qp import lq_blocks


def phr(x, x_min, x_max, y_lo, y_hi, rho):
    """sum (max(0, y + rho g)^2 - y^2) / (2 rho), g = (x_min - x, x - x_max), over the last axis."""
    r = np.asarray(rho)[..., None]
    a_lo = np.maximum(0.0, y_lo + r * (x_min - x))
    a_hi = np.maximum(0.0, y_hi + r * (x - x_max))
    return ((a_lo**2).sum(-1) - (y_lo**2).sum(-1) + (a_hi**2).sum(-1) - (y_hi**2).sum(-1)) / (2 * np.asarray(rho))


def test_bound_term_derivatives_against_central_differences():
    m = load_model("acrobot", "rk4")
    t = m.task
    rng = np.random.default_rng(5)
    S = 200
    x = rng.uniform(-3, 3, (S, 4))
    u = rng.uniform(-3, 3, (S, 1))
    P, R = ref.random_spd(rng, S, 4), ref.random_spd(rng, S, 1)
    x_ref = rng.normal(size=(S, 4))
    lo = np.where(rng.random((S, 4)) < 0.5, -np.inf, rng.uniform(-3, 0, (S, 4)))
    hi = np.where(rng.random((S, 4)) < 0.5, np.inf, rng.uniform(0, 3, (S, 4)))
    y_lo, y_hi = rng.uniform(0, 2, (S, 4)), rng.uniform(0, 2, (S, 4))
    rho = rng.uniform(0.5, 50.0, S)
    out = [m.knot(x[i], u[i], CostWeights(P[i], R[i], np.eye(4), x_ref[i]), state_bounds=StateBounds(lo[i], hi[i]),
                  y_lo=y_lo[i], y_hi=y_hi[i], rho=rho[i]) for i in range(S)]
    z = np.concatenate([x, u], axis=1)

    def cost(zz):
        xx, uu = zz[..., :4], zz[..., 4:]
        return ref.stage_cost(xx, uu, x_ref, P, R) + phr(xx, lo, hi, y_lo, y_hi, rho)

    g = ref.gradient_fd(cost, z)
    H = ref.hessian_fd(cost, z)
    # the term is C1 with a Hessian jump where y + rho g = 0: keep the samples away from it
    a = np.concatenate([y_lo + rho[:, None] * (lo - x), y_hi + rho[:, None] * (x - hi)], axis=1)
    far = (np.abs(a) > 1e-2 * (1 + rho[:, None])).all(axis=1)
    assert far.sum() > 150 and (a > 0).any(axis=1).sum() > 50  # active bounds are exercised
    for name, got, fd in (("l_x", np.array([o.l_x for o in out]), ref.FDResult(g.value[:, :4], g.tol[:, :4])),
                          ("l_u", np.array([o.l_u for o in out]), ref.FDResult(g.value[:, 4:], g.tol[:, 4:])),
                          ("l_xx", np.array([o.l_xx for o in out]), ref.FDResult(H.value[:, :4, :4], H.tol[:, :4, :4]))):
        err, ratio = ref.FDResult(fd.value[far], fd.tol[far]).check(got[far], extra_rtol=1e-12)
        ref.record(f"state-bound term {name}", err, ratio)
        assert ratio <= 1.0, (name, err, ratio)
    l = np.array([o.l for o in out])
    np.testing.assert_allclose(l, cost(z), rtol=1e-12, atol=1e-12)


def test_without_bounds_the_term_is_exactly_zero():
    """Infinite bounds and zero multipliers (what the update leaves for an infinite bound): the plain
    cost and derivatives, bit for bit; nonzero multipliers there shift the value by the constant
    -y^2 / (2 rho) and leave every derivative as it was."""
    m = load_model("pendubot", "rk4")
    w = m.task.weights()
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, u = rng.normal(size=4), rng.normal(size=1)
        a = m.knot(x, u, w)
        b = m.knot(x, u, w, state_bounds=StateBounds.none(4), rho=3.0)
        for f in ("l", "l_x", "l_u", "l_xx", "l_uu", "l_ux"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        y = rng.uniform(0, 1, 4)
        c = m.knot(x, u, w, state_bounds=StateBounds.none(4), y_lo=y, rho=3.0)
        for f in ("l_x", "l_u", "l_xx", "l_uu", "l_ux"):
            assert np.array_equal(getattr(a, f), getattr(c, f)), f
        assert c.l == pytest.approx(a.l - (y @ y) / 6.0, rel=1e-14, abs=1e-14)


def _stacked_qp(A, B, c, x0, N, P, R, P_N, x_ref, u_lim, sb):
    """The LQ problem as one QP in z = (x_1..x_N, u_0..u_{N-1}): min 1/2 z'Hz + g'z, C z = d,
    l <= z <= u; solved by ProxSuite with tight tolerances. Returns (X (N+1, nx), U (N, nu), qp, H, g, C, d, l, u)."""
    nx, nu = B.shape
    nX, nU = N * nx, N * nu
    n = nX + nU
    H, g, C, d = lq_blocks(A, B, c, x0, N, P, R, P_N, x_ref)
    lo = np.concatenate([np.tile(sb.x_min, N), np.full(nU, -u_lim)])
    hi = np.concatenate([np.tile(sb.x_max, N), np.full(nU, u_lim)])
    big = 1e6  # ProxSuite wants finite box bounds (1e20 reported the problem primal infeasible)
    qp = proxsuite.proxqp.dense.QP(n, nX, 0, True)
    qp.settings.eps_abs = 1e-11
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = 100000
    qp.init(H, g, C, d, None, None, None, l_box=np.maximum(lo, -big), u_box=np.minimum(hi, big))
    qp.solve()
    zs = qp.results.x
    X = np.vstack([x0, zs[:nX].reshape(N, nx)])
    return X, zs[nX:].reshape(N, nu), qp, H, g, C, d, lo, hi


def test_lq_with_state_bounds_equals_the_stacked_qp():
    """The linearised pendubot (affine step, checked), quadratic cost, |u| <= 5, a speed bound that
    binds: the AL-DDP solution equals ProxSuite's solution of the same QP, whose KKT conditions hold."""
    m = load_model("arm_linear", "rk4")
    N, nx = 40, 4
    x0 = np.array([np.pi - 0.2, 0.0, 0.0, 0.0])
    x_ref = np.array([np.pi, 0.0, 0.0, 0.0])
    P, R, P_N = np.diag([1.0, 1.0, 0.1, 0.1]), np.array([[1e-2]]), np.diag([100.0, 100.0, 10.0, 10.0])
    d0 = m.knot(np.zeros(4), np.zeros(1), CostWeights(P, R, P_N, x_ref))
    A, B, c = d0.F_x, d0.F_u, m.step(np.zeros(4), np.zeros(1))
    rng = np.random.default_rng(0)
    xs, us = rng.normal(size=4), rng.normal(size=1)
    assert np.abs(m.step(xs, us) - (A @ xs + B @ us + c)).max() < 1e-13  # the step is affine
    sb = StateBounds([-np.inf, -np.inf, -0.5, -np.inf], [np.inf, np.inf, 0.5, np.inf])  # free: 0.89 rad/s
    Xq, Uq, qp, H, g, C, d, lo, hi = _stacked_qp(A, B, c, x0, N, P, R, P_N, x_ref, 5.0, sb)
    assert qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    # KKT of the QP's answer: stationarity, feasibility, complementarity of the box multipliers
    z, y, zb = qp.results.x, qp.results.y, qp.results.z
    scale = 1 + np.abs(H @ z).max() + np.abs(g).max()
    assert np.abs(H @ z + g + C.T @ y + zb).max() < 1e-7 * scale
    assert np.abs(C @ z - d).max() < 1e-9 and (z >= lo - 1e-9).all() and (z <= hi + 1e-9).all()
    at_lo, at_hi = np.abs(z - lo) < 1e-7, np.abs(z - hi) < 1e-7
    assert (zb[~(at_lo | at_hi)] == pytest.approx(0.0, abs=1e-7))
    assert (zb[at_lo] <= 1e-7).all() and (zb[at_hi] >= -1e-7).all()
    assert at_lo[:N * nx].any() or at_hi[:N * nx].any()  # the speed bound binds
    prob = Problem(m, x0, N, CostWeights(P, R, P_N, x_ref), Bounds.symmetric(5.0), state_bounds=sb)
    s = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=50,
                                      cost_rtol=1e-14, feedforward_tol=1e-12))
    res = solve_constrained(s, options=ALOptions(tol=1e-9, max_outer=30, rho_init=100.0))
    assert res.feasible and res.max_violation <= 1e-9
    scale_x = np.abs(Xq).max()
    assert np.abs(res.plan.X - Xq).max() < 1e-6 * scale_x, np.abs(res.plan.X - Xq).max()
    assert np.abs(res.plan.U - Uq).max() < 1e-5 * 5.0, np.abs(res.plan.U - Uq).max()
    # the multipliers estimate the QP's: y_hi at the bound's knots ~ the box multipliers of those states
    qp_mult = zb[:N * nx].reshape(N, nx)
    np.testing.assert_allclose(res.Y_hi[1:, 2] - res.Y_lo[1:, 2], qp_mult[:, 2], atol=1e-3 * (1 + np.abs(qp_mult).max()))


@pytest.mark.parametrize("mode", [InputMode.BOXQP, InputMode.CLAMP, InputMode.SQUASH, InputMode.NONE])
def test_compiled_constrained_solve_equals_python(mode):
    m = load_model("acrobot", "rk4")
    t = m.task
    sb = StateBounds([-np.inf, -np.inf, -16.0, -16.0], [np.inf, np.inf, 16.0, 16.0])
    prob = Problem(m, t.x0, 60, t.weights(), t.bounds(), state_bounds=sb)
    U0 = np.random.default_rng(1).uniform(-3, 3, (60, 1))
    x0 = np.array([0.5, -1.0, 8.0, -12.0])
    out = {}
    for b in (Backend.PYTHON, Backend.COMPILED):
        s = DDPSolver(prob, SolverOptions(input_mode=mode, backend=b, max_iterations=4))
        out[b] = solve_constrained(s, U0, x0=x0, options=ALOptions(tol=1e-6, max_outer=4))
    a, c = out[Backend.PYTHON], out[Backend.COMPILED]
    assert (a.outer_iterations, a.inner_iterations, a.feasible) == (c.outer_iterations, c.inner_iterations, c.feasible)
    for f in ("X", "U"):
        A, Cc = getattr(a.plan, f), getattr(c.plan, f)
        assert np.abs(A - Cc).max() <= 1e-9 * max(1.0, np.abs(A).max())
    for A, Cc in ((a.Y_lo, c.Y_lo), (a.Y_hi, c.Y_hi)):
        assert np.abs(A - Cc).max() <= 1e-9 * max(1.0, np.abs(A).max())
    assert a.rho == c.rho and abs(a.max_violation - c.max_violation) <= 1e-9 * 16


def test_without_state_bounds_it_is_the_plain_solve():
    m = load_model("pendubot", "rk4")
    t = m.task
    prob = Problem(m, t.x0, 300, t.weights(), t.bounds())
    s = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED))
    plain = s.solve()
    res = solve_constrained(s)
    assert np.array_equal(plain.X, res.plan.X) and res.outer_iterations == 1 and res.max_violation == 0.0


def test_open_loop_swing_up_holds_the_joint_speeds():
    """The acrobot's swing-up plan reaches 23 rad/s at the elbow; with |qd| <= 16 rad/s it stays
    within 1e-3 rad/s of the bound (issue 21's speed limit, the tolerance of its done-when)."""
    m = load_model("acrobot", "rk4")
    t = m.task
    sb = StateBounds([-np.inf, -np.inf, -16.0, -16.0], [np.inf, np.inf, 16.0, 16.0])
    free = DDPSolver(Problem(m, t.x0, 300, t.weights(), t.bounds()),
                     SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=200)).solve()
    s = DDPSolver(Problem(m, t.x0, 300, t.weights(), t.bounds(), state_bounds=sb),
                  SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=200))
    res = solve_constrained(s, options=ALOptions(tol=1e-3))
    assert np.abs(free.X[:, 2:]).max() > 20.0
    assert res.feasible and np.abs(res.plan.X[:, 2:]).max() <= 16.0 + 1e-3
    assert np.abs(res.plan.U).max() <= 3.5


def test_bad_options_and_bounds_are_one_line_errors():
    with pytest.raises(ValueError, match="x_min must be below x_max"):
        StateBounds([1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="rho_factor must be > 1"):
        ALOptions(rho_factor=1.0)
    with pytest.raises(ValueError, match="tol must be a finite number > 0"):
        ALOptions(tol=0.0)
    m = load_model("pendubot", "rk4")
    t = m.task
    with pytest.raises(ValueError, match="state_bounds must be a StateBounds with 4 entries"):
        Problem(m, t.x0, 10, t.weights(), t.bounds(), state_bounds=StateBounds([-1.0], [1.0]))
    s = DDPSolver(Problem(m, t.x0, 10, t.weights(), t.bounds()), SolverOptions())
    with pytest.raises(ValueError, match="must be >= 0"):
        s.set_multipliers(-np.ones((11, 4)), np.zeros((11, 4)), 1.0)
    with pytest.raises(ValueError, match="rho must be a finite number > 0"):
        s.set_multipliers(np.zeros((11, 4)), np.zeros((11, 4)), 0.0)


# -- closed loop against the plant: the bound held at every plant step, the penalty-only run breaks it --
def _run(model, tmp_path, tag, *flags):
    import json
    import subprocess
    import sys
    out = tmp_path / tag
    proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", "--model", model, "--method", "boxqp",
                           "--out", str(out), "--no-figures", "--no-progress", *flags], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return json.loads((out / "summary.json").read_text()), np.load(out / "trajectory.npz")["X"], proc.stdout


@pytest.mark.slow  # two closed-loop runs through the CLI (4-5 s)
def test_cartpole_keeps_the_cart_on_its_rail(tmp_path):
    free, Xf, _ = _run("cartpole", tmp_path, "free")
    held, Xh, line = _run("cartpole", tmp_path, "held", "--x-min", "p=-0.2", "--x-max", "p=0.2")
    assert free["success"] and np.abs(Xf[:, 0]).max() > 0.25 and free["max_state_violation"] is None
    assert held["success"] and np.abs(Xh[:, 0]).max() <= 0.2 + 1e-3
    assert held["max_state_violation"] <= 1e-3 and held["state_violation"] == {"p": held["max_state_violation"]}
    assert held["x_max"][0] == 0.2 and held["x_max"][1] == "inf" and "state bounds: max violation" in line


def test_quadrotor_keeps_off_the_floor(tmp_path):
    from pathlib import Path
    cfg = str(Path(__file__).resolve().parent.parent / "examples" / "quadrotor_floor.toml")
    free, Xf, _ = _run("planar_quadrotor", tmp_path, "free", "--config", cfg)
    held, Xh, _ = _run("planar_quadrotor", tmp_path, "held", "--config", cfg, "--x-min", "z=0")
    assert Xf[:, 1].min() < -0.01  # the plan that ignores the floor goes through it
    assert held["success"] and Xh[:, 1].min() >= -1e-3 and held["max_state_violation"] <= 1e-3


def test_constraints_table_of_a_config_file(tmp_path):
    from ddp_runtime.experiments import ConfigError, load_config, make_config
    f = tmp_path / "c.toml"
    f.write_text("[constraints]\nqd_max = 16\nx_max = { q1 = 4.0 }\ntol = 1e-4\n")
    cfg = make_config("acrobot", "boxqp", load_config(f))
    assert cfg.constraints.x_min == (-np.inf, -np.inf, -16.0, -16.0) and cfg.constraints.x_max == (4.0, np.inf, 16.0, 16.0)
    assert cfg.constraints.tol == 1e-4
    for text, msg in (("x_max = { qq = 1.0 }", "unknown state 'qq' of acrobot"),
                      ("x_max = 3.0", "x_max must be a table"), ("qd_max = -1", "qd_max must be a positive number"),
                      ("x_min = { q1 = 2.0 }\nx_max = { q1 = 1.0 }", "x_min must be below x_max")):
        f.write_text("[constraints]\n" + text + "\n")
        with pytest.raises(ConfigError, match=msg):
            make_config("acrobot", "boxqp", load_config(f)).constraints.state_bounds(4)


def test_a_margin_tightens_the_planned_bounds_only(tmp_path):
    """[constraints] margin: the problem's bounds are the run's tightened by it, the run's
    (reported) bounds stay; a margin that leaves no room is a one-line error."""
    from ddp_runtime.experiments import ConfigError, build_controller, load_config, make_config
    f = tmp_path / "m.toml"
    f.write_text("[constraints]\nx_min = { p = -0.2 }\nx_max = { p = 0.2 }\nmargin = 0.01\n")
    cfg = make_config("cartpole", "boxqp", load_config(f))
    assert cfg.constraints.margin == 0.01 and cfg.constraints.state_bounds(4).x_max[0] == 0.2
    sb = build_controller(cfg).problem.state_bounds
    assert sb.x_max[0] == pytest.approx(0.19) and sb.x_min[0] == pytest.approx(-0.19) and sb.x_max[1] == np.inf
    f.write_text("[constraints]\nx_min = { p = -0.2 }\nx_max = { p = 0.2 }\nmargin = 0.3\n")
    with pytest.raises(ConfigError, match=r"margin 0.3 leaves no room") as exc:
        build_controller(make_config("cartpole", "boxqp", load_config(f)))
    assert "\n" not in str(exc.value)


@pytest.mark.slow
def test_acrobot_swings_up_with_its_joint_speeds_held(tmp_path):
    """Issue 21: the acrobot's closed-loop swing-up (realistic setting) with examples/arm_qd16.toml
    (|qd| <= 16 rad/s on both joints, margin 0.01, 10 s) succeeds with the plant's joint speeds
    within 16 + 1e-3 rad/s at every step; without the bound the elbow passes 16 rad/s (25.9)."""
    from pathlib import Path
    cfg = str(Path(__file__).resolve().parent.parent / "examples" / "arm_qd16.toml")
    held, Xh, _ = _run("acrobot", tmp_path, "held", "--config", cfg)
    free, Xf, _ = _run("acrobot", tmp_path, "free", "--duration", "10")
    assert held["success"] and free["success"]
    assert np.abs(Xh[:, 2:]).max() <= 16.0 + 1e-3 and held["max_state_violation"] <= 1e-3
    assert held["x_max"][2:] == [16.0, 16.0] and held["x_min"][2:] == [-16.0, -16.0]
    assert np.abs(Xf[:, 2:]).max() > 16.0 and free["max_state_violation"] is None
