"""Bad input to the public API raises clear ValueErrors (ddp_runtime.model / ddp_runtime.types)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ddp_runtime import load_model
from ddp_runtime.types import Bounds, CostWeights
from ddp_runtime.arm.params import PhysicalParams

X0 = [0.1, -0.2, 0.3, -0.4]


@pytest.fixture(scope="module")
def pendubot():
    return load_model("pendubot", "rk4")


@pytest.fixture(scope="module")
def full():
    return load_model("full", "euler")


@pytest.fixture(scope="module")
def weights():
    return CostWeights.diagonal([1.0, 1.0, 0.1, 0.1], [0.1], [10.0] * 4)


def test_valid_calls_work(pendubot, weights):
    """Positive control for everything below."""
    assert pendubot.step(X0, [1.0]).shape == (4,)
    assert pendubot.step(X0, 1.0).shape == (4,)  # a scalar input for nu = 1
    d = pendubot.knot(X0, [1.0], weights, squash=Bounds.symmetric(5.0))
    assert d.F_u.shape == (4, 1)
    assert pendubot.knot_hess(X0, [1.0], np.ones(4)).H_xx.shape == (4, 4)


# -- shapes and values of x, u ------------------------------------------------------------------

@pytest.mark.parametrize("x", [[0.0, 0.0, 0.0], np.zeros(5), np.zeros((4, 1)), np.zeros((2, 2))])
def test_wrong_state_shape(pendubot, x):
    with pytest.raises(ValueError, match=r"x must have shape \(4,\)"):
        pendubot.step(x, [0.0])


@pytest.mark.parametrize("u", [[0.0, 0.0], np.zeros((1, 1, 1)), []])
def test_wrong_input_shape(pendubot, u):
    with pytest.raises(ValueError, match=r"u must have shape \(1,\)"):
        pendubot.step(X0, u)


def test_wrong_input_shape_full(full):
    with pytest.raises(ValueError, match=r"u must have shape \(2,\)"):
        full.step(X0, [1.0])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_state(pendubot, bad):
    x = list(X0)
    x[2] = bad
    with pytest.raises(ValueError, match="x contains NaN or inf"):
        pendubot.step(x, [0.0])
    with pytest.raises(ValueError, match="x contains NaN or inf"):
        pendubot.continuous(x, [0.0])
    with pytest.raises(ValueError, match="x contains NaN or inf"):
        pendubot.energy(x)


def test_non_finite_input(pendubot, weights):
    with pytest.raises(ValueError, match="u contains NaN or inf"):
        pendubot.knot(X0, [math.nan], weights)


def test_non_numeric_state(pendubot):
    with pytest.raises(ValueError, match="x must be numeric"):
        pendubot.step(["a", "b", "c", "d"], [0.0])


def test_wrong_lambda_shape(pendubot):
    with pytest.raises(ValueError, match=r"lam must have shape \(4,\)"):
        pendubot.knot_hess(X0, [0.0], np.ones(3))


def test_wrong_stage_weight_override_shape(pendubot, weights):
    with pytest.raises(ValueError, match=r"P must have shape \(4, 4\)"):
        pendubot.knot(X0, [0.0], weights, P=np.eye(3))


def test_wrong_trajectory_shapes(pendubot, weights):
    with pytest.raises(ValueError, match=r"X must have shape \(300, 4\)"):
        pendubot.horizon(np.zeros((250, 4)), np.zeros((300, 1)), weights)
    with pytest.raises(ValueError, match=r"U must be 2-D with shape \(N, 1\)"):
        pendubot.horizon(np.zeros((301, 4)), np.zeros((300, 2)), weights)


def test_one_dimensional_control_sequence_message(pendubot, weights):
    with pytest.raises(ValueError, match=r"U must have shape \(300, 1\)|U must be 2-D"):
        pendubot.horizon(np.zeros((301, 4)), np.zeros(300), weights)


# -- physical parameters ---------------------------------------------------------------------

@pytest.mark.parametrize("name", ["m1", "m2", "l1", "l2", "gr"])
@pytest.mark.parametrize("value", [-1.0, 0.0])
def test_non_positive_mass_length_gear(name, value):
    with pytest.raises(ValueError, match=f"physical parameter {name} must be positive"):
        PhysicalParams(**{name: value})


@pytest.mark.parametrize("j", [1, 2])
def test_joint_inertia_must_be_positive_com_inertia_may_not(j):
    """I about the centre of mass may be <= 0 (a plant whose joint inertia I + m d^2 is held while
    m d varies, as the public benchmark's robustness test does); the joint inertia may not."""
    with pytest.raises(ValueError, match=f"physical parameter I{j}: the inertia about joint {j}"):
        PhysicalParams(**{f"I{j}": -0.125})  # I + m d^2 = -0.125 + 2 * 0.25^2 = 0
    p = PhysicalParams(**{f"I{j}": -0.1})  # joint inertia 0.025 > 0
    assert getattr(p, f"I{j}") == -0.1


@pytest.mark.parametrize("name", ["g", "d1", "d2", "Ir"])
def test_negative_gravity_com_rotor(name):
    with pytest.raises(ValueError, match=f"physical parameter {name} must be non-negative"):
        PhysicalParams(**{name: -0.1})


@pytest.mark.parametrize("name", ["b1", "b2", "cf1", "cf2"])
def test_negative_damping_and_friction_are_accepted(name):
    """The benchmark's robustness test uses damping down to -0.1 N m s/rad and friction to -0.2 N m."""
    assert getattr(PhysicalParams(**{name: -0.2}), name) == -0.2


@pytest.mark.parametrize("value", [math.nan, math.inf, "2"])
def test_non_finite_parameter(value):
    with pytest.raises(ValueError, match="physical parameter m1 must be a finite number"):
        PhysicalParams(m1=value)


def test_scaled_rejects_unknown_and_negative():
    with pytest.raises(ValueError, match="unknown physical parameter 'mass'"):
        PhysicalParams().scaled(mass=2.0)
    with pytest.raises(ValueError, match="m2 must be positive"):
        PhysicalParams().scaled(m2=-1.0)


def test_params_must_be_physical_params(pendubot):
    with pytest.raises(TypeError, match="params must be a Params"):
        pendubot.step(X0, [0.0], params=np.ones(15))
    with pytest.raises(ValueError, match="params are named"):
        pendubot.step(X0, [0.0], params=load_model("cartpole", "rk4").default_params())


# -- robot, integrator, time step ----------------------------------------------------------------

def test_unknown_robot():
    from ddp_runtime.functions import GeneratedLibraryError
    with pytest.raises(GeneratedLibraryError, match="no library 'triplebot_rk4'.*models: .*pendubot"):
        load_model("triplebot", "rk4")


def test_unknown_integrator():
    with pytest.raises(ValueError, match="unknown integrator 'midpoint'"):
        load_model("pendubot", "midpoint")


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_bad_time_step(pendubot, dt):
    with pytest.raises(ValueError, match="time step dt must be positive and finite"):
        pendubot.step(X0, [0.0], dt=dt)
    with pytest.raises(ValueError, match="time step dt must be positive and finite"):
        load_model("pendubot", "rk4", dt=dt)


def test_non_numeric_time_step(pendubot):
    with pytest.raises(ValueError, match="time step dt must be a number"):
        pendubot.step(X0, [0.0], dt="0.01s")


# -- cost weights ----------------------------------------------------------------------------

P_OK, PN_OK = np.diag([1.0, 1.0, 0.1, 0.1]), 10 * np.eye(4)


@pytest.mark.parametrize("R", [[[0.0]], [[-1.0]], np.diag([1.0, -0.5])])
def test_non_pd_R(R):
    with pytest.raises(ValueError, match="R must be positive definite"):
        CostWeights(P_OK, R, PN_OK)


def test_non_pd_terminal_weight():
    P_N = np.diag([1.0, 1.0, 1.0, 0.0])  # semidefinite is not enough for P_N
    with pytest.raises(ValueError, match="P_N must be positive definite"):
        CostWeights(P_OK, [[1.0]], P_N)
    with pytest.raises(ValueError, match="P_N must be positive definite"):
        CostWeights(P_OK, [[1.0]], -PN_OK)


def test_indefinite_stage_weight():
    with pytest.raises(ValueError, match="P must be positive semidefinite"):
        CostWeights(np.diag([1.0, -1.0, 0.0, 0.0]), [[1.0]], PN_OK)
    CostWeights(np.zeros((4, 4)), [[1.0]], PN_OK)  # semidefinite P is allowed


def test_non_symmetric_weight():
    A = np.eye(4)
    A[0, 1] = 0.5
    with pytest.raises(ValueError, match="P_N must be symmetric"):
        CostWeights(P_OK, [[1.0]], A)


def test_weights_shapes_and_values():
    with pytest.raises(ValueError, match=r"P_N must have shape \(3, 3\)"):  # nx from P
        CostWeights(np.eye(3), [[1.0]], PN_OK)
    with pytest.raises(ValueError, match=r"x_ref must have shape \(4,\)"):
        CostWeights(P_OK, [[1.0]], PN_OK, x_ref=[math.pi, 0.0])
    with pytest.raises(ValueError, match="R contains NaN or inf"):
        CostWeights(P_OK, [[math.nan]], PN_OK)


def test_weights_for_other_robot(pendubot):
    w2 = CostWeights(P_OK, np.eye(2), PN_OK)
    with pytest.raises(ValueError, match="weights are for nx = 4, nu = 2 but model 'pendubot' has nx = 4, nu = 1"):
        pendubot.knot(X0, [0.0], w2)


# -- bounds ----------------------------------------------------------------------------------

def test_bounds_min_above_max():
    with pytest.raises(ValueError, match="u_min must not exceed u_max"):
        Bounds([0.0], [-1.0])
    with pytest.raises(ValueError, match="u_min must not exceed u_max"):
        Bounds([-1.0, 0.0], [1.0, -2.0])


def test_bounds_need_not_contain_zero():
    """A box of any sign (a rotor's 0 <= T <= T_max; issue 21): the neutral control is the point
    nearest zero; an empty box is refused."""
    b = Bounds([1.0, -3.0, -1.0], [2.0, -2.0, 1.0])
    assert b.neutral().tolist() == [1.0, -2.0, 0.0]
    with pytest.raises(ValueError, match="is empty"):
        Bounds([np.inf], [np.inf])
    with pytest.raises(ValueError, match="torque limit must be non-negative"):
        Bounds.symmetric(-5.0)
    with pytest.raises(ValueError, match="u_min contains NaN"):
        Bounds([math.nan], [1.0])


def test_bounds_shape_mismatch():
    with pytest.raises(ValueError, match=r"u_max must have shape \(1,\)"):
        Bounds([-1.0], [1.0, 2.0])


def test_squash_needs_finite_matching_bounds(pendubot, weights):
    with pytest.raises(ValueError, match="squashing .* needs finite bounds"):
        pendubot.knot(X0, [0.0], weights, squash=Bounds.unbounded(1))
    with pytest.raises(ValueError, match="squashing needs u_min < u_max"):
        pendubot.knot(X0, [0.0], weights, squash=Bounds([0.0], [0.0]))
    with pytest.raises(ValueError, match="squashing needs Bounds with nu = 1"):
        pendubot.knot_hess(X0, [0.0], np.ones(4), squash=Bounds.symmetric(5.0, nu=2))


@pytest.mark.parametrize("name", ["pendubot", "acrobot", "cartpole"])
def test_a_stepper_gives_model_step_bit_for_bit(name):
    """Model.stepper (the estimators' per-period step, parameters validated once) equals Model.step."""
    model = load_model(name, "rk4")
    rng = np.random.default_rng(11)
    p = model.params
    st = model.stepper(p, 0.002)
    for _ in range(20):
        x = rng.uniform(-2.0, 2.0, model.nx)
        u = rng.uniform(-1.0, 1.0, model.nu)
        dt = float(rng.uniform(1e-3, 5e-3))
        np.testing.assert_array_equal(st.step(x, u), model.step(x, u, p, 0.002))
        np.testing.assert_array_equal(st.step(x, u, dt), model.step(x, u, p, dt))
    if model.nu == 1:
        np.testing.assert_array_equal(st.step(x, float(u[0])), model.step(x, u, p, 0.002))
    with pytest.raises(ValueError, match=r"x must have shape \(%d,\)" % model.nx):
        st.step(np.zeros(model.nx + 1), u)
    assert not np.isfinite(st.step(np.full(model.nx, np.nan), u)).any()  # passed through for the caller to test
