"""Online estimation (issue 6): base-parameter identification, its realisation as physical
parameters, the Kalman filter, and the solver's run-time parameter / weight updates."""
from __future__ import annotations

import numpy as np
import pytest

from ddp_runtime import Bounds, CostWeights, load_model
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.arm.estimation import (EstimationOptions, OnlineEstimator, ParameterEstimator, StateFilter,
                                    UnrealizableParameters, base_parameters,
                                    params_from_base, regressor)
from ddp_runtime.plant import PlantConfig, arm_plant as Plant
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, InputMode, SolverOptions
from ddp_runtime.arm.params import X_HANGING, X_UPRIGHT, PhysicalParams
NX = 4

W = CostWeights.diagonal([0.01, 0.01, 0, 0], [3e-2], [100, 100, 10, 10])
NOMINAL = PhysicalParams()


def _random_params(rng, spread=0.3, damping=0.2) -> PhysicalParams:
    f = rng.uniform(1 - spread, 1 + spread, 7)
    b = rng.uniform(0, damping, 2)
    return PhysicalParams(m1=2 * f[0], m2=2 * f[1], l1=0.5 * f[2], d1=0.25 * f[3], d2=0.25 * f[4],
                          I1=NOMINAL.I1 * f[5], I2=NOMINAL.I2 * f[6], b1=b[0], b2=b[1])


def test_regressor_reproduces_the_generated_dynamics():
    """Y(q, qd, qdd) theta = tau with qdd from the generated model (corrected Coriolis sign):
    an independent check of both, to round-off."""
    rng = np.random.default_rng(1)
    full = load_model("full", "rk4")
    for _ in range(50):
        p = _random_params(rng)
        x = rng.uniform([-4, -4, -10, -10], [4, 4, 10, 10])
        tau = rng.uniform(-5, 5, 2)
        qdd = full.continuous(x, tau, p)[2:]
        lhs = regressor(x[:2], x[2:], qdd) @ base_parameters(p)
        np.testing.assert_allclose(lhs, tau, rtol=0, atol=1e-11 * (1 + np.abs(qdd).max()))


def test_params_from_base_round_trip_and_rejects_unphysical():
    rng = np.random.default_rng(2)
    for _ in range(500):
        p = _random_params(rng, spread=0.4)
        theta = base_parameters(p)
        q = params_from_base(theta, NOMINAL)  # a valid PhysicalParams: positivity is checked on construction
        np.testing.assert_allclose(base_parameters(q), theta, rtol=1e-12, atol=1e-15)
        assert q.g == NOMINAL.g and q.l2 == NOMINAL.l2
    theta = base_parameters(NOMINAL)
    # the template's split is kept when it fits
    np.testing.assert_allclose(params_from_base(theta, NOMINAL).vector(), NOMINAL.vector(), rtol=1e-12, atol=0)
    for bad in (np.r_[theta[:2], -0.1, theta[3:]],  # a3 <= 0
                np.r_[0.2, theta[1:]],  # a1 too small: M(q) not positive definite
                np.r_[theta[:4], 0.0, theta[5:]]):  # a5 = 0
        with pytest.raises(UnrealizableParameters):
            params_from_base(bad, NOMINAL)
    negative_damping = np.r_[theta[:5], -0.01, 0.02]
    q = params_from_base(negative_damping, NOMINAL)
    assert q.b1 == 0.0 and q.b2 == 0.02


def _excited_run(plant_params, dt, T, seed, noise=(0.0, 0.0), amplitude=(1.0, 3.0)):
    """Measured states (S+1, nx) and joint torques (S, 2) of the fully actuated true-physics plant
    under smooth random torques (sums of sines), with optional Gaussian measurement noise."""
    rng = np.random.default_rng(seed)
    plant = Plant(PlantConfig(params=plant_params, substeps=10))
    S = int(round(T / dt))
    amp, freq, phase = rng.uniform(*amplitude, (3, 2)), rng.uniform(0.3, 2.0, (3, 2)), rng.uniform(0, 6.3, (3, 2))
    t = np.arange(S) * dt
    tau = (amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])).sum(axis=1)
    X = np.empty((S + 1, NX))
    X[0] = X_HANGING
    for s in range(S):
        X[s + 1] = plant.step_from(X[s], tau[s], dt)
    Z = X + rng.standard_normal(X.shape) * np.array([noise[0], noise[0], noise[1], noise[1]])
    return Z, tau


def _identify(Z, tau, dt, **opts):
    est = ParameterEstimator(NOMINAL, dt, EstimationOptions(**opts))
    for s in range(len(tau)):
        est.add(Z[s], tau[s], Z[s + 1])
    return est


def test_interval_regression_is_second_order_in_dt():
    """Noise-free identification from true-physics data: the midpoint rule's error in theta
    falls by ~4 when dt halves (O(dt^2)); the prior is made negligible."""
    truth = _random_params(np.random.default_rng(3), spread=0.1, damping=0.05)
    theta = base_parameters(truth)
    errs = []
    for dt in (0.02, 0.01):
        Z, tau = _excited_run(truth, dt, 4.0, seed=4, amplitude=(0.5, 1.5))
        est = _identify(Z, tau, dt, prior_rel_std=1e3, damping_prior_std=1e3, qd_std=0.0, torque_std=1e-3, window=1)
        errs.append(np.abs((est.theta() - theta)[:5] / theta[:5]).max())
    ratio = errs[0] / errs[1]
    assert 3.0 < ratio < 5.5, (errs, ratio)
    assert errs[1] < 5e-3, errs


def test_windowed_rows_remove_most_of_the_noise_bias():
    """With qd noise of 1e-2 rad/s at dt = 0.01 s, per-interval rows put noise of ~1.4 rad/s^2 in
    the regressor (errors in variables: the estimate shrinks); summing 10 intervals per row
    makes it several times smaller (seeded data)."""
    truth = _random_params(np.random.default_rng(5), spread=0.1, damping=0.0)
    theta = base_parameters(truth)
    Z, tau = _excited_run(truth, 0.01, 5.0, seed=6, noise=(1e-3, 1e-2))
    rel = {}
    for window in (1, 10):
        est = _identify(Z, tau, 0.01, window=window)
        rel[window] = np.abs((est.theta() - theta)[:5] / theta[:5]).max()
    assert rel[10] < 0.02, rel
    assert rel[10] < rel[1] / 2, rel


def test_state_filter_reduces_velocity_noise_and_passes_an_exact_sensor():
    model = load_model("full", "rk4")
    truth = NOMINAL
    dt = 0.01
    rng = np.random.default_rng(7)
    plant = Plant(PlantConfig(params=truth))
    std = np.array([1e-3, 1e-3, 1e-2, 1e-2])
    filt = StateFilter(model, truth, dt, EstimationOptions())
    filt.model_rel_std = 0.0  # the model is exact here (in the controller the identification sets it)
    exact = StateFilter(model, truth, dt,
                        EstimationOptions(q_std=0.0, qd_std=0.0))  # an exact sensor: nothing to filter
    x, u = X_UPRIGHT + np.array([0.3, -0.2, 0.0, 0.0]), None
    raw, filtered = [], []
    for s in range(300):
        z = x + rng.standard_normal(NX) * std
        xf = filt.update(z, u)
        np.testing.assert_array_equal(exact.update(z, u), z)
        if s >= 50:
            raw.append(z - x)
            filtered.append(xf - x)
        u = np.array([0.5 * np.sin(0.02 * s), 0.0])
        x = plant.step_from(x, u, dt)
    rms_raw = np.sqrt(np.mean(np.square(raw), axis=0))
    rms_f = np.sqrt(np.mean(np.square(filtered), axis=0))
    assert (rms_f[2:] < rms_raw[2:] / 2).all(), (rms_raw, rms_f)
    assert (rms_f[:2] < rms_raw[:2]).all(), (rms_raw, rms_f)


def test_filter_every_period_uses_the_measurements_between_knots():
    """filter_every_period: the state filter also takes the 4 measurements between the knots of a
    500 Hz loop (period_input, observe_between; its knot update is over the last control period),
    and at the knots its speed error is lower than the knot-only filter's. With 5x the measurements
    the steady-state error std falls to between 5^-1/2 = 0.45 (no process noise: plain averaging)
    and 5^-1/4 = 0.67 (process noise dominating: P ~ sqrt(q R dt) for a random walk seen through
    white noise) of the knot-only filter's; asserted below 0.75, the upper end plus the ratio's
    scatter (two RMS over 200 knots: about 1/sqrt(400) = 5 % each). Measured here: 0.55 and 0.40
    (below 0.45 for the elbow: the knot-only filter also carries the O(dt^2) error of predicting
    with the knot's mean control). Without the option observe_between is z."""
    model = load_model("pendubot", "rk4")
    dt, n = 0.01, 5
    cdt = dt / n
    rng = np.random.default_rng(11)
    plant = Plant(PlantConfig(params=NOMINAL))
    std = np.array([1e-3, 1e-3, 1e-2, 1e-2])
    opts = dict(identify=False, filter=True, prior_rel_std=1e-3)  # the default accel_std (0.1 rad/s^2)
    every = OnlineEstimator(model, NOMINAL, dt, EstimationOptions(filter_every_period=True, **opts))
    knots = OnlineEstimator(model, NOMINAL, dt, EstimationOptions(**opts))
    assert every.filters_every_period and not knots.filters_every_period
    x = X_HANGING + np.array([0.3, -0.2, 0.0, 0.0])
    err_every, err_knots, u_sum = [], [], np.zeros(1)
    for k in range(300 * n):
        z = x + rng.standard_normal(NX) * std
        if k % n == 0:
            if k:
                every.applied(u_sum / n)
                knots.applied(u_sum / n)
            x_every, x_knots = every.observe(z), knots.observe(z)
            if k >= 100 * n:
                err_every.append(x_every - x)
                err_knots.append(x_knots - x)
            u_sum[:] = 0.0
        else:
            np.testing.assert_array_equal(knots.observe_between(z), z)
            assert not np.array_equal(every.observe_between(z), z)
        u = np.array([0.3 * np.sin(0.01 * k)])  # held over this control period
        every.period_input(u, cdt)
        u_sum += u
        x = plant.step_from(x, np.array([u[0], 0.0]), cdt)
    rms_every = np.sqrt(np.mean(np.square(err_every), axis=0))
    rms_knots = np.sqrt(np.mean(np.square(err_knots), axis=0))
    assert (rms_every[2:] < 0.75 * rms_knots[2:]).all(), (rms_every, rms_knots)


@pytest.mark.parametrize("bad", [dict(q_std=-1.0), dict(qd_std=float("nan")), dict(accel_std=0.0),
                                 dict(window=0), dict(update_every=1.5), dict(identify="yes"),
                                 dict(prior_rel_std=0.0), dict(qd_std=0.0, torque_std=0.0),
                                 dict(filter=False, filter_every_period=True), dict(filter_every_period=1)])
def test_estimation_options_reject_bad_values(bad):
    with pytest.raises(ValueError, match="estimation"):
        EstimationOptions(**bad)


@pytest.mark.parametrize("backend", [Backend.COMPILED, Backend.PYTHON])
def test_set_params_and_stage_weights_equal_a_fresh_solver(backend):
    model = load_model("pendubot", "rk4")
    other = _random_params(np.random.default_rng(8), spread=0.1, damping=0.05)
    P_seq = np.broadcast_to(np.diag([1.0, 1.0, 0.1, 0.1]), (300, NX, NX)).copy()
    opts = SolverOptions(input_mode=InputMode.BOXQP, backend=backend, max_iterations=3)
    base = Problem(model, X_HANGING, 300, W, Bounds.symmetric(5.0))
    fresh = DDPSolver(Problem(model, X_HANGING, 300, W, Bounds.symmetric(5.0), other, None, P_seq), opts)
    updated = DDPSolver(base, opts)
    updated.solve(None)  # used before the update
    updated.set_params(other)
    updated.set_stage_weights(P_seq)
    a, b = fresh.solve(None), updated.solve(None)
    np.testing.assert_array_equal(a.U, b.U)
    assert a.cost == b.cost
    with pytest.raises(TypeError):
        updated.set_params("heavy")
    with pytest.raises(ValueError, match="P_seq"):
        updated.set_stage_weights(-P_seq)


@pytest.mark.slow
def test_closed_loop_identification_converges_on_a_mismatched_plant():
    """Box-QP swing-up of the pendubot against a plant with 10 % mismatch and measurement noise:
    the controller's identified base parameters end within 2 % of the plant's."""
    from ddp_runtime.experiments import make_config, run_swingup
    from ddp_runtime.arm.faults import FaultConfig

    captured = {}

    class Spy(OnlineEstimator):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            captured["est"] = self

    import ddp_runtime.arm.estimation as arm_estimation  # the arm's kit builds it (arm/kit.py, at call time)
    orig = arm_estimation.OnlineEstimator
    arm_estimation.OnlineEstimator = Spy
    try:
        cfg = make_config("pendubot", "boxqp", estimation=EstimationOptions(), duration=3.0)
        real = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2).realize(11, "pendubot", cfg.dt, cfg.steps)
        run_swingup(cfg, faults=real)
    finally:
        arm_estimation.OnlineEstimator = orig
    est = captured["est"]
    truth = base_parameters(real.plant_params)
    assert est.updates, "the model was never updated"
    rel = np.abs((est.identifier.theta() - truth)[:5] / truth[:5])
    assert rel.max() < 0.02, rel


# -- hold mode and the configuration of both ---------------------------------------------------
def test_hold_mode_enters_near_upright_and_leaves_far_from_it():
    """The controller switches its stage weights to diag(hold_P) inside hold_enter and back
    outside hold_exit (hysteresis), and the solver then plans with them."""
    from ddp_runtime.mpc import MPCOptions, RecedingHorizonController
    model = load_model("pendubot", "rk4")
    prob = Problem(model, X_HANGING, 300, W, Bounds.symmetric(5.0))
    opts = MPCOptions(first_iterations=5, step_iterations=1, hold_P=(1.0, 1.0, 0.1, 0.1))
    ctl = RecedingHorizonController(prob, SolverOptions(), opts)
    ctl.control(X_HANGING)
    assert not ctl.holding and ctl.solver.problem.P_seq is None
    near = X_UPRIGHT + np.array([0.1, -0.1, 0.5, 0.5])
    ctl.control(near)
    assert ctl.holding
    np.testing.assert_array_equal(ctl.solver.problem.stage_weights()[123], np.diag([1.0, 1.0, 0.1, 0.1]))
    ctl.control(X_UPRIGHT + np.array([0.3, 0.0, 0.0, 1.5]))  # outside hold_enter, inside hold_exit: stays
    assert ctl.holding
    ctl.control(X_UPRIGHT + np.array([0.5, 0.0, 0.0, 0.0]))  # beyond hold_exit
    assert not ctl.holding
    np.testing.assert_array_equal(ctl.solver.problem.stage_weights()[123], W.P)


@pytest.mark.parametrize("bad, match", [
    (dict(hold_P=(1.0, 1.0, -0.1, 0.1)), "hold_P"), (dict(hold_P=(1.0, float("nan"), 1.0, 1.0)), "hold_P"),
    (dict(hold_P=(1.0,) * 4, hold_enter=(0.5, 1.0), hold_exit=(0.4, 2.0)), "tighter"),
    (dict(hold_P=(1.0,) * 4, hold_enter=(0.0, 1.0)), "hold_enter"), (dict(hold_P=(1.0,) * 4, terminal_slide=True), "choose one")])
def test_hold_options_reject_bad_values(bad, match):
    from ddp_runtime.mpc import MPCOptions
    with pytest.raises(ValueError, match=match):
        MPCOptions(**bad)


def test_configuration_switches_estimation_and_hold(tmp_path):
    from ddp_runtime.experiments import ConfigError, load_config, make_config
    real = make_config("acrobot", "boxqp")
    assert real.estimation == EstimationOptions(**{k: v for k, v in load_config()["estimation"].items()
                                                   if k != "enabled"})
    assert real.mpc.hold_P == (1.0, 1.0, 0.3, 0.3)
    paper = make_config("acrobot", "boxqp", setting="paper")  # the paper's controller: neither
    assert paper.estimation is None and paper.mpc.hold_P is None
    off = make_config("acrobot", "boxqp", estimation_enabled=False, hold=False)
    assert off.estimation is None and off.mpc.hold_P is None
    f = tmp_path / "c.toml"
    f.write_text("[estimation]\nwindow = 0\n")
    with pytest.raises(ConfigError, match="window"):
        make_config("acrobot", "boxqp", load_config(f))
    f.write_text("[estimation]\nsmoothing = 3\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(f)
    f.write_text("[acrobot]\nhold_P = [1, 1, 0.1]\n")
    with pytest.raises(ConfigError, match="hold_P"):
        make_config("acrobot", "boxqp", load_config(f))


def _jump_tracking_error(monkeypatch, gate: float) -> tuple[float, int]:
    """|velocity estimate - measurement| three steps after a 0.5 rad/s jump the model does not
    know, with exact measurements of the modelled motion before it; and the inflation count."""
    import ddp_runtime.arm.estimation as estimation
    monkeypatch.setattr(estimation, "NIS_GATE", gate)
    model = load_model("full", "rk4")
    filt = StateFilter(model, NOMINAL, 0.01, EstimationOptions())
    filt.model_rel_std = 0.0
    plant = Plant(PlantConfig())
    x, u = X_UPRIGHT + np.array([0.01, 0.0, 0.0, 0.0]), None
    for _ in range(30):
        filt.update(x, u)
        u = np.zeros(2)
        x = plant.step_from(x, u, 0.01)
    x = x + np.array([0.0, 0.0, 0.0, 0.5])
    for _ in range(3):
        est = filt.update(x, u)
        x_seen = x
        x = plant.step_from(x, u, 0.01)
    return abs(est[3] - x_seen[3]), filt.inflations


def test_filter_nis_gate_follows_an_unmodelled_jump(monkeypatch):
    """With the gate the filter follows a jump it cannot predict (an impulse) within three
    steps; without it (gate at infinity) it keeps trusting its prediction and lags."""
    from ddp_runtime.arm.estimation import NIS_GATE
    err_gate, inflations = _jump_tracking_error(monkeypatch, NIS_GATE)
    err_none, none_inflations = _jump_tracking_error(monkeypatch, float("inf"))
    assert inflations >= 1 and none_inflations == 0
    assert err_gate < 0.05, err_gate
    assert err_none > 0.2, err_none


def test_delay_compensation_plans_from_the_predicted_state():
    """With a known actuation delay of 2 periods the plan starts from the model's prediction
    2 periods ahead under the controls already sent, and those are applied in order."""
    from ddp_runtime.mpc import MPCOptions, RecedingHorizonController
    model = load_model("pendubot", "rk4")
    prob = Problem(model, X_HANGING, 300, W, Bounds.symmetric(5.0))
    ctl = RecedingHorizonController(prob, SolverOptions(), MPCOptions(first_iterations=3, step_iterations=1,
                                                                       compensate_delay=2))
    x = X_HANGING + np.array([0.01, 0.0, 0.0, 0.0])
    sent = []
    for _ in range(3):
        expected_x0 = x
        for u in ([np.zeros(1)] * 2 + sent)[-2:]:
            expected_x0 = model.step(expected_x0, u)
        u, plan, _, _ = ctl.control(x)
        np.testing.assert_allclose(plan.X[0], expected_x0, rtol=0, atol=1e-14)
        sent.append(u)
    np.testing.assert_array_equal(np.array(ctl._pending), np.array(sent[1:]))
    with pytest.raises(ValueError, match="compensate_delay must be an integer >= 0"):
        MPCOptions(compensate_delay=-1)
    # the old names: one line naming the new one
    with pytest.raises(ValueError, match="^delay_steps is the old name of compensate_delay: write compensate_delay"):
        MPCOptions(delay_steps=2)
    from dataclasses import replace
    from ddp_runtime.experiments import make_config
    with pytest.raises(ValueError, match="^delay_compensation_steps is the old name of compensate_delay"):
        replace(make_config("pendubot", "boxqp"), delay_compensation_steps=1)
    with pytest.raises(ValueError, match="delay_compensation_steps is the old name of compensate_delay"):
        make_config("pendubot", "boxqp", delay_compensation_steps=1)


@pytest.mark.slow
def test_delay_compensation_swings_up_the_acrobot_with_a_delayed_actuator():
    """Acrobot, one period of actuation delay and measurement noise (1e-3 rad, 1e-2 rad/s), two
    seeds: the uncompensated controller does not hold the goal set over the last 0.5 s, the
    compensated one does (seeded and deterministic; in the campaign with all target faults plus
    the delay it was 0 / 50 against 49 / 50)."""
    from ddp_runtime.experiments import make_config, run_swingup
    from ddp_runtime.arm.faults import FaultConfig
    for seed in (0, 1):
        real = FaultConfig(delay_steps=1, q_noise=1e-3, qd_noise=1e-2).realize(seed, "acrobot", 0.01, 500)
        plain = run_swingup(make_config("acrobot", "boxqp"), faults=real)
        compensated = run_swingup(make_config("acrobot", "boxqp", compensate_delay=1), faults=real)
        assert not plain.summary.success
        assert compensated.summary.success, compensated.summary
