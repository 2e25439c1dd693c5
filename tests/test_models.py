"""The general toolchain on the models beyond the arm: the generated cart models against the
hand-written NumPy references (tests/reference_cart.py), their derivatives against central
differences of those references, compiled == Python sweep for nx = 6, closed-loop swing-ups
re-simulated independently, and a user's own model built from a file."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import reference_cart as ref
from ddp_runtime.backward import BackwardSweep
from ddp_runtime.compiled import CompiledBackwardSweep
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.model import load_model
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, InputMode, SolverOptions

ROOT = Path(__file__).resolve().parent.parent
EPS = np.finfo(float).eps
CART_MODELS = {"cartpole": ref.cartpole, "cart_double_pendulum": ref.cart_double_pendulum}


def _random_states(rng, nx, n):
    nq = nx // 2
    q = np.column_stack([rng.uniform(-1, 1, n)] + [rng.uniform(-np.pi, np.pi, n) for _ in range(nq - 1)])
    qd = rng.uniform(-3, 3, (n, nq))
    return np.hstack([q, qd])


@pytest.mark.parametrize("name", list(CART_MODELS))
def test_generated_dynamics_equal_the_hand_written_reference(name):
    rm = CART_MODELS[name]
    model = load_model(name, "rk4")
    assert model.param_names == tuple(rm.PARAM_NAMES)
    rng = np.random.default_rng(10)
    p = rm.default_vector() * rng.uniform(0.8, 1.2, len(rm.PARAM_NAMES))
    p[-3:] = rng.uniform(0.0, 0.2, 3)[: 3] if name == "cart_double_pendulum" else p[-3:]
    params = model.default_params().replace(**dict(zip(rm.PARAM_NAMES, p)))
    worst = 0.0
    for x in _random_states(rng, model.nx, 50):
        u = rng.uniform(-5, 5, 1)
        f_gen = model.continuous(x, u, params)
        f_ref = rm.xdot(x, u, p)
        # both solve M qdd = rhs (M's condition number < 1e4 here): a few hundred eps of |f|
        tol = 1e4 * EPS * (1.0 + np.abs(f_ref).max())
        assert np.abs(f_gen - f_ref).max() < tol
        worst = max(worst, np.abs(f_gen - f_ref).max())
        assert abs(model.energy(x, params) - float(rm.energy(x, p))) < 1e3 * EPS * (1 + abs(float(rm.energy(x, p))))
    assert worst < 1e-9


def _central_difference(F, z, j, roundoff_ulps, floor):
    """Central difference of F along z[j] with step h = 1e-4 max(1, |z_j|) and its tolerance: the
    Richardson estimate of the truncation (|D(h) - D(2h)| * 4/3, the error being O(h^2)), plus the
    round-off of F's evaluations (roundoff_ulps eps |F| / h), plus an absolute floor."""
    h = 1e-4 * max(1.0, abs(z[j]))
    e = np.zeros_like(z)
    e[j] = h
    D1 = (F(z + e) - F(z - e)) / (2 * h)
    D2 = (F(z + 2 * e) - F(z - 2 * e)) / (4 * h)
    return D1, 4.0 / 3.0 * np.abs(D1 - D2) + roundoff_ulps * EPS * np.abs(F(z)).max() / h + floor


@pytest.mark.parametrize("name", list(CART_MODELS))
def test_step_derivatives_against_central_differences_of_the_reference(name):
    """F_x, F_u of the generated RK4 step against central differences of the reference's RK4 step;
    the tolerance is the Richardson estimate of the truncation (|D(h) - D(2h)| * 4/3) plus round-off."""
    rm = CART_MODELS[name]
    model = load_model(name, "rk4")
    w = model.task.weights()
    dt = model.dt
    rng = np.random.default_rng(11)
    p = rm.default_vector()

    def F(z):
        return rm.rk4_step(rm.xdot, z[: model.nx], z[model.nx:], p, dt)

    for x in _random_states(rng, model.nx, 10):
        u = rng.uniform(-5, 5, 1)
        d = model.knot(x, u, w)
        z = np.concatenate([x, u])
        J = np.hstack([d.F_x, d.F_u])
        for j in range(z.size):
            D1, tol = _central_difference(F, z, j, 10, 1e-12)
            assert (np.abs(J[:, j] - D1) <= tol).all(), (name, j, np.abs(J[:, j] - D1).max(), tol.max())


@pytest.mark.parametrize("name", list(CART_MODELS))
def test_step_parameter_jacobian_against_central_differences_of_the_reference(name):
    """step_jac's F_p (nx, np) (state filters, online identification) against central differences
    of the reference's RK4 step in each parameter, at perturbed parameter vectors (damping > 0)."""
    rm = CART_MODELS[name]
    model = load_model(name, "rk4")
    dt = model.dt
    rng = np.random.default_rng(12)
    for x in _random_states(rng, model.nx, 10):
        u = rng.uniform(-5, 5, 1)
        p = rm.default_vector() * rng.uniform(0.8, 1.2, len(rm.PARAM_NAMES))
        p[-2:] = rng.uniform(0.05, 0.5, 2)  # the damping coefficients (defaults 0)
        d = model.step_jacobians(x, u, model.default_params().replace(**dict(zip(rm.PARAM_NAMES, p))), dt)
        assert np.array_equal(d.x_next, model.step(x, u, model.default_params().replace(**dict(zip(rm.PARAM_NAMES, p))), dt))

        def F(pp):
            return rm.rk4_step(rm.xdot, x, u, pp, dt)

        for j in range(p.size):
            D1, tol = _central_difference(F, p, j, 10, 1e-12)
            assert (np.abs(d.F_p[:, j] - D1) <= tol).all(), (name, rm.PARAM_NAMES[j], np.abs(d.F_p[:, j] - D1).max())


@pytest.mark.parametrize("name", list(CART_MODELS))
def test_hessian_contraction_against_differences_of_the_jacobian(name):
    """knot_hess's H_xx, H_ux, H_uu (Hessians of lam'F) against central differences of the
    generated Jacobian lam'[F_x, F_u] (itself checked above against the reference)."""
    model = load_model(name, "rk4")
    w = model.task.weights()
    rng = np.random.default_rng(12)
    for x in _random_states(rng, model.nx, 4):
        u = rng.uniform(-5, 5, 1)
        lam = rng.standard_normal(model.nx)
        H = model.knot_hess(x, u, lam)
        z = np.concatenate([x, u])
        Hz = np.block([[H.H_xx, H.H_ux.T], [H.H_ux, H.H_uu]])

        def g(zz):
            d = model.knot(zz[: model.nx], zz[model.nx:], w)
            return lam @ np.hstack([d.F_x, d.F_u])

        for j in range(z.size):
            D1, tol = _central_difference(g, z, j, 100, 1e-10)
            assert (np.abs(Hz[:, j] - D1) <= tol).all(), (name, j, np.abs(Hz[:, j] - D1).max())


def test_compiled_sweep_equals_python_for_nx6():
    model = load_model("cart_double_pendulum", "rk4")
    t = model.task
    prob = Problem(model, t.x0, t.horizon, t.weights(), t.bounds())
    runs = {}
    for backend in (Backend.PYTHON, Backend.COMPILED):
        solver = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=backend, max_iterations=6))
        runs[backend] = solver.solve()
    a, b = runs[Backend.PYTHON], runs[Backend.COMPILED]
    assert a.iterations == b.iterations == 6
    np.testing.assert_allclose(b.U, a.U, rtol=0, atol=1e-9 * max(1.0, np.abs(a.U).max()))
    np.testing.assert_allclose(b.gains.K, a.gains.K, rtol=0, atol=1e-9 * max(1.0, np.abs(a.gains.K).max()))
    assert abs(a.cost - b.cost) <= 1e-9 * abs(a.cost)
    # one sweep alone, gains and Q terms
    solver = DDPSolver(prob, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON))
    D = solver.derivatives(a.X, a.U)
    lf_x, lf_xx = solver.terminal(a.X[-1])
    r1 = BackwardSweep(prob, InputMode.BOXQP, True)(D, lf_x, lf_xx, a.X, a.U, 1e-3)
    r2 = CompiledBackwardSweep(prob, InputMode.BOXQP, True)(D, lf_x, lf_xx, a.X, a.U, 1e-3)
    np.testing.assert_allclose(r2.gains.k, r1.gains.k, rtol=0, atol=1e-9 * max(1.0, np.abs(r1.gains.k).max()))
    np.testing.assert_allclose(r2.Q_ux, r1.Q_ux, rtol=0, atol=1e-9 * max(1.0, np.abs(r1.Q_ux).max()))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CART_MODELS))
def test_swingup_cli_succeeds_and_resimulates_with_the_reference(name, tmp_path):
    """`swingup --model NAME` with box-QP on the compiled backend: success, bounds kept, and every
    saved row reproduced by the hand-written reference (RK4, 10 substeps, control held)."""
    out = tmp_path / name
    proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", "--model", name, "--out", str(out),
                           "--no-progress", "--no-figures"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["backend"] == "compiled" and s["method"] == "boxqp" and s["model"] == name
    d = np.load(out / "trajectory.npz")
    X, U, t = d["X"], d["controls"], d["t"]
    u_max = load_model(name, "rk4").task.u_max
    assert (np.abs(U) <= u_max + 1e-12).all() and s["bound_violations"] == 0
    rm = CART_MODELS[name]
    p = rm.default_vector()
    dt = t[1] - t[0]
    worst = 0.0
    for k in range(len(U)):
        x = X[k]
        for _ in range(10):
            x = rm.rk4_step(rm.xdot, x, U[k], p, dt / 10)
        worst = max(worst, np.abs(x - X[k + 1]).max())
    # the two implementations differ by round-off per step (1e-13); chaotic growth over the run stays far below 1e-8
    assert worst < 1e-8, worst


USER_MODEL = (ROOT / "examples" / "pendulum.py").read_text()


def _codegen(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.slow
def test_user_model_file_builds_solves_and_goes_stale_when_edited(tmp_path):
    model_file = tmp_path / "my_pendulum.py"
    model_file.write_text(USER_MODEL)
    gen = tmp_path / "gen"
    proc = _codegen("--model", str(model_file), "--generated-dir", str(gen), "--skip-sweep")
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((gen / "manifest.json").read_text())
    assert set(manifest["libraries"]) == {"pendulum_euler", "pendulum_rk4"}
    model = load_model("pendulum", "rk4", generated_dir=gen)
    assert (model.nx, model.nu, model.param_names) == (2, 1, ("g", "m", "l", "b"))
    t = model.task
    res = DDPSolver(Problem(model, t.x0, t.horizon, t.weights(), t.bounds()),
                    SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.PYTHON, max_iterations=100)).solve()
    assert res.cost < 0.5 * res.initial_cost and np.isfinite(res.X).all()
    assert np.abs(res.U).max() <= 2.0 + 1e-12
    # the closed loop from the command line, the model named by its file
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", "--model", str(model_file), "--out",
                           str(out), "--backend", "python", "--no-progress", "--no-figures"],
                          capture_output=True, text=True, cwd=ROOT, env=_env(gen))
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["success"]
    # an edited model file makes its library stale: `python -m codegen check` says so (the runtime
    # verifies integrity and ABI only), naming the command that rebuilds it
    proc = _codegen("check", "--generated-dir", str(gen))
    assert proc.returncode == 0, proc.stderr
    model_file.write_text(USER_MODEL.replace('Param("b", 0.05', 'Param("b", 0.06'))
    proc = _codegen("check", "--generated-dir", str(gen))
    assert proc.returncode == 1 and "pendulum_rk4: stale" in proc.stderr and "Traceback" not in proc.stderr
    # a second model file defining the same name is refused, not silently built over the first
    other = tmp_path / "other_pendulum.py"
    other.write_text(USER_MODEL)
    proc = _codegen("--model", str(other), "--generated-dir", str(gen), "--skip-sweep")
    assert proc.returncode == 1 and "already built from" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert json.loads((gen / "manifest.json").read_text())["libraries"]["pendulum_rk4"]["spec_source"]["path"] == \
        str(model_file)


def _env(gen):
    import os
    env = dict(os.environ)
    env["DDP_GENERATED_DIR"] = str(gen)
    return env


BAD_SPECS = [
    ('Param("b", 0.05, "N m s/rad")', 'Param("b", None, "N m s/rad")', "has no default"),
    ("return ca.vertcat(thd, thdd)", "return ca.vertcat(thd, thdd, thd)", "must have shape"),
    ("return ca.vertcat(thd, thdd)", "return ca.vertcat(thd, thdd + ca.SX.sym('k'))", "other than x, u, p"),
    ("return ca.vertcat(thd, thdd)", "return ca.vertcat(thd, thdd / (x[0] - x[0]))", "not finite"),
    ("u_max=(2.0,)", "u_max=(2.0, 1.0)", "task.u_max must have 1 entries (one per control)"),
    ("return ca.vertcat(thd, thdd)", "import math; return ca.vertcat(thd, math.sin(x[0]))",
     "is a constant NaN: a function of the math module"),
]


@pytest.mark.parametrize("old,new,message", BAD_SPECS)
def test_bad_specification_is_refused_before_any_c_is_emitted(tmp_path, old, new, message):
    model_file = tmp_path / "bad.py"
    assert old in USER_MODEL
    model_file.write_text(USER_MODEL.replace(old, new))
    gen = tmp_path / "gen"
    proc = _codegen("--model", str(model_file), "--generated-dir", str(gen), "--skip-sweep")
    assert proc.returncode == 1
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not list(gen.glob("*.c")) if gen.exists() else True


def test_old_model_flag_and_disagreeing_robot_are_one_line_errors(tmp_path):
    for argv, msg in ((["swingup", "--model", "euler"], "--integrator"),
                      (["reproduce", "--model", "rk4"], "--integrator"),
                      (["swingup", "--robot", "acrobot", "--model", "pendubot"], "disagree")):
        proc = subprocess.run([sys.executable, "-m", "ddp_runtime", *argv, "--out", str(tmp_path / "o")],
                              capture_output=True, text=True, cwd=ROOT)
        assert proc.returncode == 2 and msg in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.slow
def test_single_run_figure_fills_its_canvas(tmp_path):
    """figure.png of one run is one panel set (states, velocities, controls), not one column of the
    four-mode grid: every quarter of the canvas is drawn on."""
    from PIL import Image
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", "--model", "cartpole", "--duration", "0.3",
                           "--out", str(out), "--no-progress"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    img = np.asarray(Image.open(out / "figure.png").convert("L"), dtype=float)
    h, w = img.shape
    for r in (slice(0, h // 2), slice(h // 2, h)):
        for c in (slice(0, w // 2), slice(w // 2, w)):
            ink = (img[r, c] < 200).mean()
            assert ink > 0.01, (r, c, ink)  # measured 3-8 % ink per quarter; a blank quarter has < 0.1 %
    assert (out / "frames.png").is_file() and (out / "animation.gif").is_file()


def test_solver_loads_the_sweep_from_its_models_generated_directory(tmp_path):
    """A model loaded from another generated directory is solved with that directory's compiled
    sweep (DDPSolver passes the model library's directory on), never with a second build's."""
    import shutil
    from ddp_runtime.functions import GENERATED_DIR
    gen = tmp_path / "gen"
    shutil.copytree(GENERATED_DIR, gen)
    model = load_model("pendubot", "rk4", generated_dir=gen)
    t = model.task
    solver = DDPSolver(Problem(model, t.x0, t.horizon, t.weights(), t.bounds()),
                       SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED, max_iterations=2))
    assert solver.backward.library_path.parent == gen.resolve()
    solver.solve()


def test_no_import_cycle_between_the_command_modules():
    """robustness (and every command module) takes the shared flags from runflags, never from cli."""
    for name in ("robustness.py", "robustness_cli.py", "reproduce.py", "bench.py", "runflags.py", "experiments.py"):
        text = (ROOT / "ddp_runtime" / name).read_text()
        assert "from .cli import" not in text and "import ddp_runtime.cli" not in text, name


def test_friction_models_against_the_benchmark_form_reference():
    """The *_friction arm models (Coulomb friction cf atan(100 qd), reflected rotor inertia) against
    tests/realaigym_reference.py, an independent NumPy model in the benchmark's form (inertias about
    the joints), including |qd| <= 0.01 where the friction law is steepest; and the rigid models
    refuse friction or a rotor instead of omitting it silently."""
    import realaigym_reference as rg
    from ddp_runtime.arm.params import PhysicalParams
    from ddp_runtime.arm.robot_file import preset
    p = preset("realaigym_c1").params()
    c = rg.from_params(p)
    rng = np.random.default_rng(13)
    for name, S in (("pendubot_friction", [[1.0], [0.0]]), ("acrobot_friction", [[0.0], [1.0]]),
                    ("arm_full_friction", np.eye(2))):
        model = load_model(name, "rk4", params=p)
        S = np.asarray(S)
        for k in range(40):
            x = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-0.01, 0.01, 2) if k % 2
                                else rng.uniform(-5, 5, 2)])
            u = rng.uniform(-3, 3, S.shape[1])
            f_ref = rg.f(x, S @ u, c)
            assert np.abs(model.continuous(x, u) - f_ref).max() <= 1e3 * EPS * (1 + np.abs(f_ref).max())
    with pytest.raises(ValueError, match="built for cf1 = 0"):
        load_model("pendubot", "rk4", params=PhysicalParams(cf1=0.1))
    with pytest.raises(ValueError, match="built for Ir = 0"):
        load_model("acrobot", "rk4").step(np.zeros(4), [0.0], params=PhysicalParams(Ir=1e-5))
    from ddp_runtime.experiments import build_controller, build_plant, make_config
    cfg = make_config("pendubot", "boxqp", robot_file="realaigym_c1", duration=0.05)  # its [controller]: implicit
    assert build_controller(cfg).model.name == "pendubot_friction_implicit"
    cfg = make_config("pendubot", "boxqp", robot_file="realaigym_c1", duration=0.05, friction_step="explicit")
    assert build_controller(cfg).model.name == "pendubot_friction"
    rigid = make_config("pendubot", "boxqp", robot_file="realaigym_c1_rigid", duration=0.05)
    assert build_controller(rigid).model.name == "pendubot"
    plant = build_plant(rigid, plant_params=p)  # a rigid controller against a plant with friction
    plant.reset(np.zeros(4))
    x = plant.step(np.array([1.0]), 0.01)
    x_ref = np.zeros(4)
    for _ in range(10):
        x_ref = rg.rk4(x_ref, np.array([1.0, 0.0]), c, 1e-3, 1)
    assert np.abs(x - x_ref).max() < 1e-12


@pytest.mark.parametrize("name, S", [("pendubot_friction", [[1.0], [0.0]]), ("acrobot_friction", [[0.0], [1.0]]),
                                     ("arm_full_friction", [[1.0, 0.0], [0.0, 1.0]])])
def test_friction_model_derivatives_against_central_differences_of_the_reference(name, S):
    """F_x, F_u of the *_friction models' RK4 step against central differences of the independent
    benchmark-form NumPy model (tests/realaigym_reference.py) with friction and rotor, half of the
    samples at |qd| <= 0.01 where cf atan(100 qd) is steepest; tolerances as for the cart models."""
    import realaigym_reference as rg
    from ddp_runtime.arm.robot_file import preset
    p = preset("realaigym_c1").params()
    c = rg.from_params(p)
    S = np.asarray(S)
    model = load_model(name, "rk4", params=p)
    w = model.task.weights()
    rng = np.random.default_rng(14)

    def F(z):
        return rg.rk4(z[:4], S @ z[4:], c, model.dt, 1)

    for k in range(8):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 2),
                            rng.uniform(-0.01, 0.01, 2) if k % 2 else rng.uniform(-3, 3, 2)])
        u = rng.uniform(-2, 2, S.shape[1])
        d = model.knot(x, u, w)
        z = np.concatenate([x, u])
        J = np.hstack([d.F_x, d.F_u])
        np.testing.assert_allclose(d.x_next, F(z), rtol=0, atol=1e-11)
        for j in range(z.size):
            # the steep friction law near qd = 0: a smaller step there (its curvature is ~1e4 s^2/rad^2)
            D1, tol = _central_difference(F, z, j, 10, 1e-10)
            assert (np.abs(J[:, j] - D1) <= tol).all(), (name, k, j, np.abs(J[:, j] - D1).max(), tol.max())


def test_linearised_arm_is_the_references_jacobian_at_upright():
    """arm_linear (Euler): F_x = I + dt A, F_u = dt B at every state, with A, B the Jacobians of the
    independent NumPy arm (tests/reference_model.py, the pendubot) at upright, by central differences."""
    import reference_model as rm
    model = load_model("arm_linear", "euler")
    w = model.task.weights()
    p = rm.DEFAULT_PARAMS
    x_up = np.array([np.pi, 0.0, 0.0, 0.0])

    def f(z):
        return rm.f(z[:4], rm.torques(z[4:], "pendubot"), p)

    z0 = np.concatenate([x_up, [0.0]])
    AB = np.zeros((4, 5))
    TOL = np.zeros((4, 5))
    for j in range(5):
        AB[:, j], TOL[:, j] = _central_difference(f, z0, j, 10, 1e-10)
    rng = np.random.default_rng(15)
    for _ in range(4):
        x, u = x_up + rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 1)
        d = model.knot(x, u, w)
        J = np.hstack([d.F_x - np.eye(4), d.F_u]) / model.dt
        assert (np.abs(J - AB) <= TOL).all(), np.abs(J - AB).max()
