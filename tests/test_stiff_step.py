"""The linearly implicit step of a declared stiff force (codegen.spec.StiffForce; the arm's
*_friction_implicit models, docs/friction.md): stable at the benchmark's friction slope kf = 100
s/rad with h = 10 ms (where one explicit RK4 step is not), first-order convergent to the
continuous solution, in the manifest, validated, and chosen by the controller's friction_step.
The derivatives of these models are checked against finite differences of an independent NumPy
step in tests/test_derivatives_vs_numeric.py (reference_model.implicit_step)."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import reference_model as ref
from codegen.models import SHIPPED
from codegen.spec import SpecError, StiffForce, validate
from ddp_runtime import load_model
from ddp_runtime.arm.params import FrictionStep, PhysicalParams, arm_model_name, robot_of_model
from ddp_runtime.functions import GENERATED_DIR

#: the benchmark's friction (cf 0.16 / 0.12 N m, kf = 100) on the paper arm, no gravity and no
#: viscous damping: a friction-only system
FRICTION_ONLY = PhysicalParams(g=0.0, cf1=0.16, cf2=0.12, kf=100.0)
H = 0.01  # s, the controller's knot spacing


def _vec(p: PhysicalParams) -> np.ndarray:
    return np.array(p.vector(), dtype=float)


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_velocity_factor_at_rest_is_the_backward_euler_one(robot):
    """At rest without gravity the step's velocity block is (M + h D)^-1 M, D = diag(cf kf): its
    eigenvalues are 1 / (1 + h lambda) with lambda the (real, positive) eigenvalues of M^-1 D, all
    in (0, 1): the velocity decays without overshoot. The explicit RK4 step of the *_friction model
    has an eigenvalue beyond 1 there (h lambda ~ 9 exceeds RK4's stability limit ~2.8)."""
    x0 = np.zeros(4)
    p = _vec(FRICTION_ONLY)
    M = ref.inertia_rotor(x0[:2], p)
    D = np.diag(ref.coulomb_slope(x0[2:], p))
    lam = np.sort(np.linalg.eigvals(np.linalg.solve(M, D)).real)
    want = np.sort(1.0 / (1.0 + H * lam))
    implicit = load_model(robot + "_friction_implicit", "rk4", params=FRICTION_ONLY, dt=H)
    d = implicit.knot(x0, np.zeros(1), implicit.task.weights())
    got = np.linalg.eigvals(d.F_x[2:, 2:])
    assert np.abs(got.imag).max() == 0.0
    # two evaluations of the same 2x2 expressions: agreement to round-off of O(1) numbers
    np.testing.assert_allclose(np.sort(got.real), want, rtol=0, atol=1e-12)
    assert ((want > 0) & (want < 1)).all()
    explicit = load_model(robot + "_friction", "rk4", params=FRICTION_ONLY, dt=H)
    e = np.abs(np.linalg.eigvals(explicit.knot(x0, np.zeros(1), explicit.task.weights()).F_x[2:, 2:]))
    assert H * lam.max() > 2.8 and e.max() > 1.0


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_friction_only_velocity_decays_monotonically_at_h_10ms(robot):
    """A friction-only arm started in the saturated part of the law (0.3 rad/s: Coulomb braking
    of ~0.1-0.3 N m) and in its steep part (mrad/s): with h = 10 ms the kinetic energy
    1/2 qd' M qd never grows and the arm comes to rest (|qd| < 1e-6 rad/s after 5 s), while the
    explicit RK4 model from the same small speed does not: its unstable mode grows until the law
    saturates and then chatters (speeds ~1e-3 rad/s, the energy going up and down)."""
    implicit = load_model(robot + "_friction_implicit", "rk4", params=FRICTION_ONLY, dt=H)
    explicit = load_model(robot + "_friction", "rk4", params=FRICTION_ONLY, dt=H)
    p = _vec(FRICTION_ONLY)
    u = np.zeros(1)

    def kinetic(x):
        return 0.5 * x[2:] @ ref.inertia_rotor(x[:2], p) @ x[2:]

    for qd0 in ([0.3, -0.2], [0.004, -0.003]):
        x = np.array([0.3, -0.2, *qd0])
        E = [kinetic(x)]
        for _ in range(500):
            x = implicit.step(x, u)
            E.append(kinetic(x))
        assert (np.diff(E) <= 1e-15 * E[0]).all(), np.diff(E).max()
        assert np.abs(x[2:]).max() < 1e-6
    x = np.array([0.3, -0.2, 0.004, -0.003])
    E = [kinetic(x)]
    for _ in range(500):
        x = explicit.step(x, u)
        E.append(kinetic(x))
    assert np.abs(x[2:]).max() > 1e-4 and np.diff(E).max() > 0


def _fine_reference(x0, tau, p, T, n):
    """The continuous friction dynamics (reference_model.f_friction) by n classical RK4 steps."""
    x, h = np.array(x0, dtype=float), T / n
    f = lambda xx: ref.f_friction(xx, tau, p)  # noqa: E731
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_implicit_step_converges_at_first_order_to_the_continuous_solution():
    """0.2 s of the acrobot with gravity, friction (kf = 100) and a torque, speeds crossing zero:
    the error of the step at h against a fine RK4 solution of the continuous dynamics (h = 5e-5 s,
    lambda h <= 0.012, RK4's error ~(lambda h)^4: negligible) halves with h (a Lie splitting with
    one linearised backward-Euler step is first order). Measured: max errors 0.051, 0.029, 0.015,
    0.0083 (rad/s) at h = 10, 5, 2.5, 1.25 ms, ratios 1.76-1.88; required >= 1.7 (first order
    within 15 %) and below 0.01 at 1.25 ms."""
    p = PhysicalParams(cf1=0.16, cf2=0.12, kf=100.0)
    pv = _vec(p)
    x0 = np.array([0.4, -0.3, 0.05, -0.02])
    u = np.array([0.8])
    T = 0.2
    want = _fine_reference(x0, ref.torques(u, "acrobot"), pv, T, 4000)
    m = load_model("acrobot_friction_implicit", "rk4", params=p)
    errs = []
    for h in (0.01, 0.005, 0.0025, 0.00125):
        x = x0.copy()
        for _ in range(int(round(T / h))):
            x = m.step(x, u, dt=h)
        errs.append(np.abs(x - want).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert (ratios >= 1.7).all(), (errs, ratios)
    assert errs[-1] < 0.01


def test_manifest_records_the_stiff_scheme_and_other_models_have_none():
    libs = json.loads((GENERATED_DIR / "manifest.json").read_text())["libraries"]
    for robot in ("pendubot", "acrobot"):
        assert libs[f"{robot}_friction_implicit_rk4"]["model"]["stiff"] == {"scheme": "linearly_implicit"}
        assert libs[f"{robot}_friction_rk4"]["model"]["stiff"] is None
        assert libs[f"{robot}_rk4"]["model"]["stiff"] is None


def test_bad_stiff_declarations_are_one_line_spec_errors():
    spec = SHIPPED["acrobot_friction_implicit"]
    st = spec.stiff
    cases = [
        (replace(spec, stiff="friction"), "stiff must be a codegen.spec.StiffForce"),
        (replace(spec, stiff=replace(st, scheme="implicit_euler")), "stiff.scheme must be one of"),
        (replace(spec, stiff=replace(st, force=lambda x, p: 2 * st.force(x, p))),
         "dynamics differ from stiff.rest - [0; M^-1 stiff.force]"),
        (replace(spec, stiff=replace(st, mass=lambda x, p: x[0])), "stiff.mass must have shape (2, 2)"),
    ]
    for bad, match in cases:
        with pytest.raises(SpecError) as err:
            validate(bad)
        assert match in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert isinstance(validate(spec).stiff, StiffForce)


def test_friction_step_picks_the_model_and_bad_values_are_refused():
    from ddp_runtime.experiments import ConfigError, build_controller, make_config
    p = PhysicalParams(cf1=0.05, cf2=0.05)
    assert arm_model_name("acrobot", p, FrictionStep.IMPLICIT) == "acrobot_friction_implicit"
    assert arm_model_name("acrobot", p) == "acrobot_friction" and arm_model_name("acrobot") == "acrobot"
    assert robot_of_model("pendubot_friction_implicit").value == "pendubot"
    cfg = make_config("pendubot", "boxqp", controller_params=p, friction_step="implicit", estimation_enabled=False)
    assert cfg.friction_step is FrictionStep.IMPLICIT
    assert build_controller(cfg).model.name == "pendubot_friction_implicit"
    with pytest.raises(ConfigError, match="unknown friction_step 'semi'; choose from explicit, implicit"):
        make_config("pendubot", "boxqp", friction_step="semi")


def test_benchmark_friction_config_identifies_friction_and_rotor_in_the_first_second():
    """examples/friction_benchmark.toml (docs/friction.md): the benchmark's robot with its friction
    in the plant, the controller given the rigid-body parameters: it plans with the implicit model
    by iLQR, and after 1 s of a noise-free swing-up the model's cf1, cf2 and Ir are within 15 % of
    the plant's (0.16, 0.12 N m, 6.3e-5 kg m^2; measured: within 3 %)."""
    from pathlib import Path
    from ddp_runtime.experiments import build_controller, load_config, make_config, run_swingup
    cfg = load_config(Path(__file__).resolve().parent.parent / "examples" / "friction_benchmark.toml")
    c = make_config("acrobot", "boxqp", cfg, robot_file="realaigym_c1_rigid", plant_robot_file="realaigym_c1",
                    control_dt=0.002, duration=1.0)
    assert not c.solver.second_order and c.friction_step is FrictionStep.IMPLICIT
    ctrl = build_controller(c)
    assert ctrl.model.name == "acrobot_friction_implicit" and ctrl.problem.params.kf == 20.0
    assert ctrl.estimator.identifier.names[-3:] == ("cf1", "cf2", "Ir")
    res = run_swingup(c)
    cf1, cf2, Ir = res.run.plans["plan_params"][-1][[11, 12, 13]]
    truth = c.plant.params
    for got, want in ((cf1, truth.cf1), (cf2, truth.cf2), (Ir, truth.Ir)):
        assert abs(got - want) <= 0.15 * want, (cf1, cf2, Ir)
