"""A model's own inequalities (issue 21, item 1): path g(x, u) <= 0 and terminal h(x_N) <= 0
written in the specification, generated with the rest, held by the augmented-Lagrangian DDP.

Known answers: a linear model with a mixed state-control inequality and a terminal one against
ProxSuite's solution of the same stacked QP (its KKT conditions checked); the penalty's
derivatives against central differences of a NumPy penalty; the compiled solve against the
Python one; the specification's one-line refusals; the planar quadrotor around its obstacle."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import proxsuite
import pytest

from codegen.models import SHIPPED
from codegen.spec import Constraint, SpecError, validate
from ddp_runtime import load_model
from ddp_runtime.constrained import ALOptions, inequality_residuals, solve_constrained
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, Bounds, CostWeights, InputMode, SolverOptions
from stacked_qp import lq_blocks

ROOT = Path(__file__).resolve().parent.parent
QUAD = "planar_quadrotor"


# ---- the specification ------------------------------------------------------------------------

@pytest.mark.parametrize("change, needle", [
    (dict(path_g=lambda x, u, p: x[0] * 0 + 1.0), "does not depend on x or u"),
    (dict(path_g=None), "path_g and path_constraints go together"),
    (dict(path_constraints=(Constraint("a", "m"), Constraint("a", "m"))), "names must be distinct"),
    (dict(path_g=lambda x, u, p: 0.01 - (x[0] + 1.0) ** 2), "the start state violates path_g: obstacle > 0"),
    (dict(terminal_h=lambda x, p: x[0] - 0.0), "the target state violates terminal_h: final_speed > 0"),
    (dict(path_g=lambda x, u, p: [x[0], x[1]]), "path_g must have shape (1, 1)"),
])
def test_bad_constraints_are_one_line_spec_errors(change, needle):
    spec = dataclasses.replace(SHIPPED[QUAD], **change)
    with pytest.raises(SpecError, match=needle.replace("(", r"\(").replace(")", r"\)")) as exc:
        validate(spec)
    assert "\n" not in str(exc.value)


def test_switches_default_and_unknown_names():
    m = load_model(QUAD, "rk4")
    assert m.constraint_names == ("obstacle", "final_speed") and (m.ng, m.nh) == (1, 1)
    g_on, h_on = m.constraint_switches()
    assert g_on.tolist() == [0.0] and h_on.tolist() == [0.0]  # both off by default
    g_on, h_on = m.constraint_switches(("obstacle",))
    assert g_on.tolist() == [1.0] and h_on.tolist() == [0.0]
    with pytest.raises(ValueError, match="has no constraint 'nope' \\(it has obstacle, final_speed\\)"):
        Problem(m, m.task.x0, 20, m.task.weights(), m.task.bounds(), constraints_on=("nope",))
    assert load_model("pendubot", "rk4").constraint_names == ()


# ---- values and derivatives against NumPy -------------------------------------------------------

def _g_ref(x, p):
    y_o, z_o, r_o = p["y_obs"], p["z_obs"], p["r_obs"]
    return r_o ** 2 - (x[0] - y_o) ** 2 - (x[1] - z_o) ** 2


def _penalty_ref(c, y, rho):
    return (max(0.0, y + rho * c) ** 2 - y ** 2) / (2 * rho)


def test_inequalities_and_their_penalty_against_numpy():
    """g and h against their formulas; the knot's and the terminal's penalty term (with the
    switch on minus off) and its gradient and Hessian in x against central differences of the
    NumPy PHR term (step 1e-5: the term is quadratic where active, so the differences are exact
    up to round-off ~ eps |l| / h^2)."""
    m = load_model(QUAD, "rk4")
    p = m.default_params()
    w = m.task.weights()
    rng = np.random.default_rng(4)
    rho = 7.0
    h = 1e-5
    for _ in range(30):
        x = np.concatenate([rng.uniform(-0.4, 0.4, 1), 1.0 + rng.uniform(-0.4, 0.4, 1), rng.normal(size=4)])
        u = rng.uniform(0.5, 4.0, 2)
        y = float(rng.uniform(0.0, 2.0))
        assert m.path_g(x, u) == pytest.approx(_g_ref(x, p), abs=1e-14)
        assert m.terminal_h(x)[0] == pytest.approx(x[3] ** 2 + x[4] ** 2 - p["v_final"] ** 2, abs=1e-14)
        on = m.knot(x, u, w, rho=rho, y_g=[y], g_on=[1.0])
        off = m.knot(x, u, w, rho=rho, y_g=[y], g_on=[0.0])
        pen = lambda xx: _penalty_ref(_g_ref(xx, p), y, rho)  # noqa: E731
        assert on.l - off.l == pytest.approx(pen(x), abs=1e-12 * (1 + abs(on.l)))
        E = np.eye(6)
        grad = np.array([(pen(x + h * E[j]) - pen(x - h * E[j])) / (2 * h) for j in range(6)])
        np.testing.assert_allclose(on.l_x - off.l_x, grad, atol=1e-8 * (1 + np.abs(grad).max()))
        hess = np.array([[(pen(x + h * E[i] + h * E[j]) - pen(x + h * E[i] - h * E[j]) - pen(x - h * E[i] + h * E[j])
                           + pen(x - h * E[i] - h * E[j])) / (4 * h * h) for j in range(6)] for i in range(6)])
        if abs(y + rho * _g_ref(x, p)) > 1e-3:  # away from the kink of max(0, .)
            np.testing.assert_allclose(on.l_xx - off.l_xx, hess, atol=1e-4 * (1 + np.abs(hess).max()))
        assert np.array_equal(on.l_u, off.l_u)  # the obstacle does not depend on u
        lf_on = m.terminal(x, w, rho=rho, y_h=[y], h_on=[1.0])
        lf_off = m.terminal(x, w, rho=rho, y_h=[y], h_on=[0.0])
        assert lf_on[0] - lf_off[0] == pytest.approx(
            _penalty_ref(x[3] ** 2 + x[4] ** 2 - p["v_final"] ** 2, y, rho), abs=1e-12 * (1 + abs(lf_on[0])))


def test_switched_off_inequalities_add_exactly_nothing():
    m = load_model(QUAD, "rk4")
    w = m.task.weights()
    x, u = np.array([0.0, 1.1, 0.1, 0.2, 0.0, 0.0]), np.array([2.0, 2.5])  # inside the obstacle
    a = m.knot(x, u, w)
    b = m.knot(x, u, w, rho=5.0, y_g=[3.0], g_on=[0.0])
    for f in ("l", "l_x", "l_u", "l_xx", "l_uu", "l_ux"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


# ---- the constrained solve ----------------------------------------------------------------------

def _quad_problem(N=150, on=("obstacle", "final_speed")):
    m = load_model(QUAD, "rk4")
    t = m.task
    return Problem(m, t.x0, N, t.weights(), t.bounds(), constraints_on=on)


@pytest.mark.parametrize("mode", [InputMode.BOXQP, InputMode.SQUASH])
def test_compiled_constrained_solve_equals_python(mode):
    """The augmented-Lagrangian loop around either backend's inner solve: the same X, U and
    multipliers to 1e-9 (the inner solves agree to 1e-9 per iterate)."""
    prob = _quad_problem(100)
    out = {}
    for backend in (Backend.PYTHON, Backend.COMPILED):
        s = DDPSolver(prob, SolverOptions(input_mode=mode, backend=backend, max_iterations=30))
        out[backend] = solve_constrained(s, options=ALOptions(max_outer=3))
    a, b = out[Backend.PYTHON], out[Backend.COMPILED]
    scale = 1 + np.abs(a.plan.X).max()
    assert np.abs(a.plan.X - b.plan.X).max() < 1e-9 * scale
    assert np.abs(a.plan.U - b.plan.U).max() < 1e-9 * (1 + np.abs(a.plan.U).max())
    assert np.abs(a.Y_g - b.Y_g).max() < 1e-9 * (1 + np.abs(a.Y_g).max())
    assert a.outer_iterations == b.outer_iterations


@pytest.mark.slow  # two long constrained solves (5-8 s)
def test_the_quadrotor_flies_around_its_obstacle():
    """Open loop, the whole task: without the obstacle the plan flies through the disc (g up to
    r_obs^2 = 0.09 m^2); with it the plan keeps out to the tolerance, and arrives slowly."""
    free = solve_constrained(DDPSolver(_quad_problem(on=()), SolverOptions(input_mode=InputMode.BOXQP,
                                                                           max_iterations=200)))
    held = solve_constrained(DDPSolver(_quad_problem(), SolverOptions(input_mode=InputMode.BOXQP,
                                                                      max_iterations=200)),
                             options=ALOptions(tol=1e-4, max_outer=20))
    s = DDPSolver(_quad_problem(), SolverOptions(input_mode=InputMode.BOXQP))
    G_free, _ = inequality_residuals(s, free.plan.X, free.plan.U)
    G, hN = inequality_residuals(s, held.plan.X, held.plan.U)
    assert G_free.max() > 0.05
    assert held.feasible and G.max() <= 1e-4 and hN.max() <= 1e-4
    assert held.max_violation == pytest.approx(max(G.max(), hN.max(), 0.0), abs=1e-15)
    lo, hi = s.problem.bounds.u_min, s.problem.bounds.u_max
    assert (held.plan.U >= lo - 1e-12).all() and (held.plan.U <= hi + 1e-12).all()  # the box still exact


# ---- a known answer: the linear-quadratic problem as one QP ---------------------------------------

LINEAR_MODEL = textwrap.dedent('''
    """Two double integrators driven by one force (nx = 4, nu = 1), for the stacked-QP test."""
    import casadi as ca
    from codegen.spec import Constraint, Control, ModelSpec, Param, State, Task

    def dynamics(x, u, p):
        return ca.vertcat(x[2], x[3], u[0], p[0] * u[0] - x[1])

    SPEC = ModelSpec(
        name="lq_ineq", states=(State("a", "m"), State("b", "m"), State("ad", "m/s"), State("bd", "m/s")),
        controls=(Control("F", "N"),), params=(Param("k", 0.5, "1"), Param("c", 0.3, "m/s")),
        dynamics=dynamics, integrators=("euler",),
        path_constraints=(Constraint("speed_and_force", "m/s"),),
        path_g=lambda x, u, p: ca.vertcat(x[2] + 0.1 * u[0] - p[1]),
        terminal_constraints=(Constraint("arrive_slowly", "m/s"),),
        terminal_h=lambda x, p: ca.vertcat(x[2] - 0.1),
        task=Task(x0=(0.0, 0.0, 0.0, 0.0), target=(1.0, 0.0, 0.0, 0.0), u_max=(2.0,), P=(1.0, 1.0, 0.1, 0.1),
                  R=(0.1,), P_N=(50.0, 50.0, 5.0, 5.0), success_tol=(0.1, 0.1, 0.1, 0.1), horizon=30, dt=0.1),
    )
''')


def _stacked_qp(A, B, x0, N, P, R, P_N, x_ref, u_lim, Gx, Gu, gc, Hx, hc):
    """min sum (x-x_ref)'P(x-x_ref) + u'Ru (+ P_N at N) over z = (x_1..x_N, u_0..u_{N-1}), x+ = A x + B u,
    Gx x_i + Gu u_i <= gc (i = 0..N-1), Hx x_N <= hc, |u| <= u_lim: ProxSuite, tight tolerances."""
    nx, nu = B.shape
    nX, nU = N * nx, N * nu
    n = nX + nU
    H, g, C, d = lq_blocks(A, B, np.zeros(nx), x0, N, P, R, P_N, x_ref)
    Cin, uin = np.zeros((N + 1, n)), np.zeros(N + 1)
    for i in range(N):
        if i > 0:
            Cin[i, (i - 1) * nx:i * nx] = Gx
            uin[i] = gc
        else:
            uin[i] = gc - Gx @ x0
        Cin[i, nX + i * nu:nX + (i + 1) * nu] = Gu
    Cin[N, (N - 1) * nx:N * nx] = Hx
    uin[N] = hc
    lo = np.concatenate([np.full(nX, -1e6), np.full(nU, -u_lim)])
    hi = np.concatenate([np.full(nX, 1e6), np.full(nU, u_lim)])
    qp = proxsuite.proxqp.dense.QP(n, nX, N + 1, True)
    qp.settings.eps_abs = 1e-11
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = 100000
    qp.init(H, g, C, d, Cin, np.full(N + 1, -1e20), uin, l_box=lo, u_box=hi)
    qp.solve()
    z = qp.results.x
    return np.vstack([x0, z[:nX].reshape(N, nx)]), z[nX:].reshape(N, nu), qp, (H, g, C, d, Cin, uin, lo, hi)


@pytest.mark.slow
def test_lq_with_path_and_terminal_inequalities_equals_the_stacked_qp(tmp_path):
    model_file = tmp_path / "lq_ineq.py"
    model_file.write_text(LINEAR_MODEL)
    gen = tmp_path / "gen"
    proc = subprocess.run([sys.executable, "-m", "codegen", "--model", str(model_file), "--generated-dir", str(gen),
                           "--skip-sweep"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    m = load_model("lq_ineq", "euler", generated_dir=gen)
    N, dt = 30, 0.1
    P, R, P_N = np.diag([1.0, 1.0, 0.1, 0.1]), np.array([[0.1]]), np.diag([50.0, 50.0, 5.0, 5.0])
    x_ref, x0 = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(4)
    d0 = m.step_jacobians(np.zeros(4), np.zeros(1), dt=dt)
    A, B = d0.F_x, d0.F_u
    # free of the terminal row the QP's plan ends at ad_N = 0.23 m/s: both kinds bind
    Gx, Gu, gc, Hx, hc = np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.1]), 0.3, np.array([0.0, 0.0, 1.0, 0.0]), 0.1
    Xq, Uq, qp, (H, g, C, d, Cin, uin, lo, hi) = _stacked_qp(A, B, x0, N, P, R, P_N, x_ref, 2.0, Gx, Gu, gc, Hx, hc)
    assert qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    z, y, zi = qp.results.x, qp.results.y, qp.results.z
    act = Cin @ z - uin
    assert (act <= 1e-9).all() and (act[:N] > -1e-7).any() and act[N] > -1e-7  # both kinds bind
    assert np.abs(C @ z - d).max() < 1e-9
    prob = Problem(m, x0, N, CostWeights(P, R, P_N, x_ref), Bounds.symmetric(2.0), dt=dt)
    s = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON, max_iterations=60,
                                      cost_rtol=1e-14, feedforward_tol=1e-12))
    res = solve_constrained(s, options=ALOptions(tol=1e-9, max_outer=40, rho_init=100.0))
    assert res.feasible and res.max_violation <= 1e-9
    assert np.abs(res.plan.X - Xq).max() < 1e-6, np.abs(res.plan.X - Xq).max()
    assert np.abs(res.plan.U - Uq).max() < 1e-5, np.abs(res.plan.U - Uq).max()
    # the multipliers estimate the QP's inequality multipliers (ProxSuite's z of the C_in rows)
    np.testing.assert_allclose(res.Y_g[:, 0], zi[:N], atol=1e-3 * (1 + np.abs(zi).max()))
    assert res.y_h[0] == pytest.approx(zi[N], abs=1e-3 * (1 + abs(zi[N])))
