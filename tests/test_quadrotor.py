"""The planar quadrotor (issue 21): a box that does not contain zero in its interior and a control
reference. Its generated functions against an independent NumPy model (Newton's laws of a rigid
body with two thrusts, written here, not derived from the CasADi specification): xdot, the
Euler / RK4 step, F_x, F_u by central differences, the Hessians of lam'F by differences of the
difference Jacobian, and the cost (u - u_ref)'R(u - u_ref) and its derivatives; the DDP solve
holds 0 <= T <= T_max while the unconstrained one asks for negative thrust."""
from __future__ import annotations

import numpy as np
import pytest

import reference_model as ref
from ddp_runtime import load_model
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, CostWeights, InputMode, Params, SolverOptions

S = 200  # random samples
NAME = "planar_quadrotor"


def f_ref(x, u, p):
    """Newton-Euler of a planar rigid body: thrust T1 + T2 along the body's up axis (-sin th, cos th),
    gravity -m g, moment r (T2 - T1) (right rotor at +r along the body axis). x (..., 6), u (..., 2),
    p (..., 4) = (g, m, I, r)."""
    g, m, I, r = (p[..., i] for i in range(4))
    th = x[..., 2]
    T = u[..., 0] + u[..., 1]
    acc = np.stack([-T * np.sin(th) / m, T * np.cos(th) / m - g, r * (u[..., 1] - u[..., 0]) / I], axis=-1)
    return np.concatenate([x[..., 3:6], acc], axis=-1)


def step_ref(x, u, p, dt, integrator):
    dt = np.asarray(dt)[..., None]
    if integrator == "euler":
        return x + dt * f_ref(x, u, p)
    k1 = f_ref(x, u, p)
    k2 = f_ref(x + dt / 2 * k1, u, p)
    k3 = f_ref(x + dt / 2 * k2, u, p)
    k4 = f_ref(x + dt * k3, u, p)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _samples(seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-2, 2, (S, 2)), rng.uniform(-np.pi, np.pi, (S, 1)), rng.uniform(-3, 3, (S, 3))],
                       axis=1)
    u = rng.uniform(0.0, 5.0, (S, 2))
    p = np.stack([np.full(S, 9.81), rng.uniform(0.2, 2.0, S), rng.uniform(1e-3, 1e-2, S), rng.uniform(0.05, 0.3, S)],
                 axis=1)
    dt = rng.uniform(0.005, 0.02, S)
    return x, u, p, dt, rng


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_dynamics_step_and_jacobians_against_the_reference(integrator):
    m = load_model(NAME, integrator)
    assert (m.nx, m.nu, m.param_names[:4]) == (6, 2, ("g", "m", "I", "r"))
    x, u, p, dt, rng = _samples(1 if integrator == "euler" else 2)
    rest = m.default_params().vector()[4:]  # the inequalities' coefficients (the dynamics omit them)
    par = [Params(m.param_names, np.concatenate([p[i], rest])) for i in range(S)]
    xdot = np.array([m.continuous(x[i], u[i], par[i]) for i in range(S)])
    z = np.concatenate([x, u], axis=1)
    F = lambda zz: step_ref(zz[..., :6], zz[..., 6:], p, dt, integrator)  # noqa: E731
    J = ref.jacobian_fd(F, z)
    fz = lambda zz: f_ref(zz[..., :6], zz[..., 6:], p)  # noqa: E731
    Jf = ref.jacobian_fd(fz, z).value
    assert (np.abs(xdot - f_ref(x, u, p)) <= ref.value_tol(np.abs(f_ref(x, u, p)), Jf, z)).all()
    w = CostWeights.diagonal(np.ones(6), np.ones(2), np.ones(6))
    lam = rng.normal(size=(S, 6))
    H = ref.hessian_contracted_fd(F, z, lam)
    Fz = F(z)
    for i in range(S):
        d = m.knot(x[i], u[i], w, params=par[i], dt=dt[i])
        assert (np.abs(d.x_next - Fz[i]) <= ref.value_tol(np.abs(Fz[i]), J.value[i], z[i])).all()
        err, ratio = J.__class__(J.value[i], J.tol[i]).check(np.hstack([d.F_x, d.F_u]), extra_rtol=1e-13)
        assert ratio <= 1, (i, err)
        h = m.knot_hess(x[i], u[i], lam[i], params=par[i], dt=dt[i])
        full = np.block([[h.H_xx, h.H_ux.T], [h.H_ux, h.H_uu]])
        err, ratio = J.__class__(H.value[i], H.tol[i]).check(full, extra_rtol=1e-12)
        assert ratio <= 1, (i, err)


def test_cost_with_a_control_reference():
    """l = e'Pe + (u - u_ref)'R(u - u_ref): value and derivatives against the closed form."""
    m = load_model(NAME, "rk4")
    x, u, p, dt, rng = _samples(3)
    for i in range(20):
        P, R = ref.random_spd(rng, 1, 6)[0], ref.random_spd(rng, 1, 2)[0]
        x_ref, u_ref = rng.normal(size=6), rng.uniform(0, 5, 2)
        d = m.knot(x[i], u[i], CostWeights(P, R, np.eye(6), x_ref, u_ref))
        e, du = x[i] - x_ref, u[i] - u_ref
        scale = 1e-13 * (1 + abs(e @ P @ e) + abs(du @ R @ du))
        assert abs(d.l - (e @ P @ e + du @ R @ du)) <= scale
        np.testing.assert_allclose(d.l_u, 2 * R @ du, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d.l_x, 2 * P @ e, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d.l_uu, 2 * R, rtol=1e-12, atol=1e-13)
        assert np.abs(d.l_ux).max() == 0.0


def test_task_box_and_reference_come_from_the_manifest():
    t = load_model(NAME, "rk4").task
    assert t.u_min.tolist() == [0.0, 0.0] and t.u_max.tolist() == [5.0, 5.0]
    np.testing.assert_allclose(t.u_ref, [9.81 * 0.5 / 2] * 2)
    assert t.weights().u_ref is not None and t.bounds().neutral().tolist() == [0.0, 0.0]
    pend = load_model("pendubot", "rk4").task
    assert pend.weights().u_ref is None  # no reference: the paper's u'Ru, unchanged


@pytest.mark.parametrize("mode", [InputMode.BOXQP, InputMode.CLAMP])
def test_the_solve_holds_a_box_without_zero_inside(mode):
    m = load_model(NAME, "rk4")
    t = m.task
    prob = Problem(m, t.x0, t.horizon, t.weights(), t.bounds())
    U0 = np.tile(t.u_ref, (t.horizon, 1))
    free = DDPSolver(prob, SolverOptions(input_mode=InputMode.NONE, backend=Backend.COMPILED)).solve(U0)
    res = DDPSolver(prob, SolverOptions(input_mode=mode, backend=Backend.COMPILED)).solve(U0)
    assert free.U.min() < -0.1  # without the box the plan pushes with negative thrust
    assert res.U.min() >= 0.0 and res.U.max() <= 5.0
    assert np.abs(res.X[-1] - t.target).max() < 0.05 and res.cost < 0.5 * res.initial_cost


@pytest.mark.slow  # closed-loop flights through the CLI (4-5 s)
def test_closed_loop_flight_holds_the_thrust_box(tmp_path):
    """The command line as a user runs it: the task's box 0 <= T <= 5 N and hover reference come
    from the manifest; --umin / --umax override the box per control."""
    import json
    import subprocess
    import sys
    out = tmp_path / "fly"
    cmd = [sys.executable, "-m", "ddp_runtime", "swingup", "--model", NAME, "--method", "boxqp", "--out", str(out),
           "--no-figures", "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["bound_violations"] == 0 and s["u_min"] == [0.0, 0.0] and s["u_max"] == [5.0, 5.0]
    U = np.load(out / "trajectory.npz")["U"][:-1]  # the last row (the final state's) has no control
    assert U.min() >= 0.0 and U.max() <= 5.0 and U.max() > 4.0  # the box is active
    proc = subprocess.run(cmd[:-4] + ["--out", str(tmp_path / "b"), "--umin", "0.5", "--umax", "4,4.5", "--no-figures",
                                      "--no-progress"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    U = np.load(tmp_path / "b" / "trajectory.npz")["U"][:-1]
    assert s["u_min"] == [0.5, 0.5] and s["u_max"] == [4.0, 4.5] and U.min() >= 0.5 and U[:, 0].max() <= 4.0
    proc = subprocess.run(cmd[:-4] + ["--out", str(tmp_path / "c"), "--umin", "6"], capture_output=True, text=True)
    assert proc.returncode != 0 and "control box is empty" in proc.stderr and "Traceback" not in proc.stderr
