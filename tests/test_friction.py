"""Unmodelled Coulomb friction and a torque bias (issue 11, item 3; docs/friction.md): the fault
levels and their flags, the friction slope kf of the arm models (derivatives against the
independent reference), the identification of cf1, cf2 and of a bias, the controller's choice
of model, cf1, cf2 in the Kalman filter's state (filter_friction), and (slow) closed loops: a
constant torque bias ends upright only with the bias estimate; the plant's law with a trusting
filter holds the pendubot at 0.2 N m and, with the filter's friction, the acrobot at 0.1 N m."""
from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime import load_model
from ddp_runtime.arm.estimation import (BIAS_NAME, FRICTION_NAMES, EstimationOptions, OnlineEstimator,
                                        ParameterEstimator, base_parameters)
from ddp_runtime.arm.faults import FaultConfig
from ddp_runtime.arm.params import X_HANGING, PhysicalParams
from ddp_runtime.plant import PlantConfig, arm_plant

NOMINAL = PhysicalParams()
EPS = np.finfo(float).eps


# -- the fault levels --------------------------------------------------------------------------
def test_friction_level_is_the_plants_coulomb_limit_on_both_joints():
    """--friction LEVEL: cf = LEVEL 2/pi on both plant joints, so the law cf atan(100 qd) tends to
    LEVEL at speed; nothing is drawn (the rest of the realisation is unchanged)."""
    base = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2).realize(3, "acrobot", 0.01, 50)
    real = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, friction=0.1).realize(3, "acrobot", 0.01, 50)
    p = real.plant_params
    assert p.cf1 == p.cf2 == 0.1 * 2 / math.pi
    assert abs(p.cf1 * math.atan(100 * 1e9) - 0.1) < 1e-9  # the limit at speed
    assert replace(p, cf1=0.0, cf2=0.0) == base.plant_params
    np.testing.assert_array_equal(real.measurement_noise, base.measurement_noise)
    assert not FaultConfig(friction=0.1).nominal and FaultConfig().friction == 0.0


@pytest.mark.parametrize("robot, joint", [("pendubot", 0), ("acrobot", 1), ("arm_full", 0)])
def test_bias_is_a_constant_torque_on_the_actuated_joint(robot, joint):
    real = FaultConfig(bias=-0.3).realize(0, robot, 0.01, 40)
    assert real.disturbance is not None
    tau = np.array([real.disturbance(s) for s in range(40)])
    expected = np.zeros((40, 2))
    expected[:, joint] = -0.3
    np.testing.assert_array_equal(tau, expected)
    assert real.describe()["bias"] == {"joint": joint, "torque": -0.3}
    assert FaultConfig().realize(0, robot, 0.01, 40).disturbance is None


@pytest.mark.parametrize("kw, match", [
    (dict(friction=-0.1), "friction must be >= 0"), (dict(friction=float("nan")), "friction must be finite"),
    (dict(friction="0.1"), "friction must be a number"), (dict(bias=float("inf")), "bias must be finite"),
    (dict(bias=True), "bias must be a number")])
def test_bad_friction_and_bias_levels_are_one_line_errors(kw, match):
    with pytest.raises(ValueError, match=match) as exc:
        FaultConfig(**kw)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("flags, match", [(["--friction", "-0.1"], "argument --friction"),
                                          (["--friction", "abc"], "argument --friction"),
                                          (["--bias", "nan"], "argument --bias")])
def test_bad_friction_and_bias_flags_are_one_line_cli_errors(tmp_path, flags, match):
    r = subprocess.run([sys.executable, "-m", "ddp_runtime", "robustness", "--runs", "1", "--out", str(tmp_path / "o"),
                        *flags], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and match in lines[0], r.stderr


# -- the friction slope in the generated models -------------------------------------------------
def _central_difference(F, z, j, h):
    e = np.zeros_like(z)
    e[j] = h
    return (F(z + e) - F(z - e)) / (2 * h)


@pytest.mark.parametrize("name, S", [("pendubot_friction", [[1.0], [0.0]]), ("acrobot_friction", [[0.0], [1.0]])])
def test_friction_slope_kf_enters_the_model_and_its_derivatives(name, S):
    """cf atan(kf qd) with kf = 30 s/rad (not the default 100): the continuous dynamics against the
    independent benchmark-form NumPy model to round-off, and F_x, F_u of the RK4 step against
    central differences of it, half of the samples at |qd| <= 1/kf where the law bends. The
    difference tolerance is the truncation error h^2/6 |F'''| (|F'''| <= 1e3 bounds the sampled
    states' third derivative with this law: kf^2 cf dt M^-1 ~ 900 cf) plus the round-off
    eps |F| / h, with h = 1e-4."""
    import realaigym_reference as rg
    p = replace(PhysicalParams(), cf1=0.08, cf2=0.06, kf=30.0)
    c = rg.from_params(p)
    assert c["kf"] == 30.0
    S = np.asarray(S)
    model = load_model(name, "rk4", params=p)
    w = model.task.weights()
    rng = np.random.default_rng(21)
    h = 1e-4
    for k in range(8):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-1 / 30, 1 / 30, 2) if k % 2
                            else rng.uniform(-3, 3, 2)])
        u = rng.uniform(-2, 2, S.shape[1])
        f_ref = rg.f(x, S @ u, c)
        assert np.abs(model.continuous(x, u) - f_ref).max() <= 1e3 * EPS * (1 + np.abs(f_ref).max())
        d = model.knot(x, u, w)
        z = np.concatenate([x, u])

        def F(zz):
            return rg.rk4(zz[:4], S @ zz[4:], c, model.dt, 1)

        np.testing.assert_allclose(d.x_next, F(z), rtol=0, atol=1e-11)
        J = np.hstack([d.F_x, d.F_u])
        tol = h ** 2 / 6 * 1e3 + EPS * (1 + np.abs(F(z)).max()) / h
        for j in range(z.size):
            D = _central_difference(F, z, j, h)
            assert np.abs(J[:, j] - D).max() <= tol, (name, k, j, np.abs(J[:, j] - D).max(), tol)
    # the slope changes the friction torque where the law bends: kf = 100 and 30 differ there
    x = np.array([1.0, 0.5, 0.01, -0.01])
    a30 = model.continuous(x, np.zeros(S.shape[1]))
    a100 = load_model(name, "rk4", params=replace(p, kf=100.0)).continuous(x, np.zeros(S.shape[1]))
    assert np.abs(a30 - a100).max() > 0.1


def test_rigid_models_ignore_kf_and_bad_kf_is_refused():
    rigid = load_model("pendubot", "rk4")
    x, u = np.array([0.3, -0.2, 1.0, -0.5]), np.array([0.7])
    np.testing.assert_array_equal(rigid.step(x, u, params=replace(NOMINAL, kf=7.0)), rigid.step(x, u))
    with pytest.raises(ValueError, match="kf must be positive"):
        PhysicalParams(kf=0.0)


# -- identification ----------------------------------------------------------------------------
def _excited_run(plant_params, dt, T, seed, bias=None):
    """States (S+1, nx) and commanded joint torques (S, 2) of the fully actuated plant (RK4, 10
    substeps) under smooth random torques; ``bias`` (2,) is added to what the plant receives."""
    rng = np.random.default_rng(seed)
    plant = arm_plant(PlantConfig(params=plant_params, substeps=10))
    S = int(round(T / dt))
    amp, freq, phase = rng.uniform(0.5, 1.5, (3, 2)), rng.uniform(0.3, 2.0, (3, 2)), rng.uniform(0, 6.3, (3, 2))
    t = np.arange(S) * dt
    tau = (amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])).sum(axis=1)
    extra = np.zeros(2) if bias is None else np.asarray(bias, dtype=float)
    X = np.empty((S + 1, 4))
    X[0] = X_HANGING
    for s in range(S):
        X[s + 1] = plant.step_from(X[s], tau[s] + extra, dt)
    return X, tau


def _identify(X, tau, dt, bias_joint=None, **opts):
    kw = dict(prior_rel_std=1e3, damping_prior_std=1e3, qd_std=0.0, torque_std=1e-3, window=1)
    kw.update(opts)
    est = ParameterEstimator(NOMINAL, dt, EstimationOptions(**kw), bias_joint)
    for s in range(len(tau)):
        est.add(X[s], tau[s], X[s + 1])
    return est


def test_identification_learns_coulomb_friction_and_converges_with_dt():
    """Noise-free data of a plant with cf1 = 0.05, cf2 = 0.08 N m (kf = 100): with the friction
    columns at the plant's slope the estimate of cf is close, and its error falls when dt halves
    (the midpoint rule; intervals in which a speed crosses 0 dominate it); without the columns the
    friction goes into b1, b2 (the issue's finding) and a1..a5 are worse."""
    truth = replace(NOMINAL, cf1=0.05, cf2=0.08)
    errs = []
    for dt in (0.01, 0.005):
        X, tau = _excited_run(truth, dt, 6.0, seed=4)
        est = _identify(X, tau, dt, friction=True, friction_slope=100.0, friction_prior_std=10.0)
        assert est.names == ("a1", "a2", "a3", "a4", "a5", "b1", "b2") + FRICTION_NAMES
        errs.append(np.abs(est.theta()[7:] - [0.05, 0.08]).max())
    assert errs[0] > 2 * errs[1] and errs[1] < 0.1 * 0.05, errs  # at least first order in dt
    plain = _identify(X, tau, 0.005)
    theta = base_parameters(truth)
    rel_with = np.abs((est.theta()[:5] - theta[:5]) / theta[:5]).max()
    rel_without = np.abs((plain.theta()[:5] - theta[:5]) / theta[:5]).max()
    assert plain.theta()[5:7].max() > 0.01  # friction absorbed as damping
    assert rel_with < rel_without, (rel_with, rel_without)
    p = est.params()
    assert (p.cf1, p.cf2) == (pytest.approx(est.theta()[7]), pytest.approx(est.theta()[8])) and p.kf == 100.0


def test_identification_slope_sets_the_columns_apart_from_the_models_law():
    """identification_slope: the columns assume the plant's law (here the benchmark's 100 s/rad)
    while the model keeps its gentle friction_slope. On the plant's noise-free data (kf = 100) the
    columns at 100 recover cf better than at the model's 10, and the model's law stays 10."""
    truth = replace(NOMINAL, cf1=0.05, cf2=0.08)
    dt = 0.005
    X, tau = _excited_run(truth, dt, 6.0, seed=4)
    common = dict(friction=True, friction_slope=10.0, friction_prior_std=10.0)
    steep = _identify(X, tau, dt, identification_slope=100.0, **common)
    gentle = _identify(X, tau, dt, **common)
    err = lambda e: np.abs(e.theta()[7:] - [0.05, 0.08]).max()  # noqa: E731
    assert err(steep) < 0.1 * 0.05 and err(steep) < 0.5 * err(gentle), (err(steep), err(gentle))
    assert steep.params().kf == 10.0
    x0, x1 = X[100], X[101]
    Y = steep.row(x0, x1)
    qd_mid = 0.5 * (x0[2:] + x1[2:])
    assert np.allclose(np.diag(Y[:, 7:9]), np.arctan(100.0 * qd_mid), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="identification_slope"):
        EstimationOptions(identification_slope=-1.0)


def test_identification_estimates_a_torque_bias_and_follows_a_step_in_it():
    """A constant 0.3 N m on the elbow (joint 2) that the commanded torques do not contain: the
    bias feature recovers it (noise-free, no walk) to the midpoint rule's accuracy, and with the
    random walk (bias_walk_std 0.02 N m per window) it follows a step to -0.2 N m within 2 s."""
    dt = 0.01
    X, tau = _excited_run(NOMINAL, dt, 4.0, seed=7, bias=[0.0, 0.3])
    est = _identify(X, tau, dt, bias_joint=1, bias=True, bias_walk_std=0.0)
    assert est.names[-1] == BIAS_NAME
    assert abs(est.bias() - 0.3) < 0.01, est.bias()
    no_walk = _identify(X, tau, dt, bias_joint=1, bias=False)
    assert no_walk.names[-1] == "b2" and no_walk.bias() == 0.0
    # a step in the bias half way
    X1, tau1 = _excited_run(NOMINAL, dt, 4.0, seed=8, bias=[0.0, -0.2])
    walk = _identify(X, tau, dt, bias_joint=1, bias=True, bias_walk_std=0.02, window=10, torque_std=0.1)
    frozen = _identify(X, tau, dt, bias_joint=1, bias=True, bias_walk_std=0.0, window=10, torque_std=0.1)
    for s in range(len(tau1)):
        walk.add(X1[s], tau1[s], X1[s + 1])
        frozen.add(X1[s], tau1[s], X1[s + 1])
    assert abs(walk.bias() + 0.2) < 0.05, walk.bias()
    assert abs(frozen.bias() - 0.05) < 0.05, frozen.bias()  # without the walk: about the mean of both


def test_estimation_options_of_friction_and_bias_reject_bad_values():
    for kw in (dict(friction_slope=0.0), dict(friction_slope=-5.0), dict(friction_prior_std=0.0),
               dict(bias_prior_std=0.0), dict(bias_walk_std=-0.1),
               dict(friction=1)):
        with pytest.raises(ValueError, match="estimation") as exc:
            EstimationOptions(**kw)
        assert "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="one actuated joint"):
        OnlineEstimator(load_model("arm_full", "rk4"), NOMINAL, 0.01, EstimationOptions(bias=True))


def test_friction_identification_plans_with_the_friction_model_and_its_slope():
    from ddp_runtime.experiments import build_controller, make_config
    for robot in ("pendubot", "acrobot"):
        cfg = make_config(robot, "boxqp", estimation=EstimationOptions(friction=True, friction_slope=40.0),
                          duration=0.05)
        ctrl = build_controller(cfg)
        assert ctrl.model.name == robot + "_friction"
        assert ctrl.problem.params.kf == 40.0 and ctrl.problem.params.cf1 == 0.0
        assert ctrl.estimator.identifier.names[-2:] == FRICTION_NAMES
        # the default keeps the rigid model
        assert build_controller(make_config(robot, "boxqp", duration=0.05)).model.name == robot


def test_bias_estimate_is_cancelled_at_the_input_only_while_holding():
    """The controller subtracts the estimator's input offset from its control in hold mode only."""
    from ddp_runtime.experiments import build_controller, make_config
    cfg = make_config("acrobot", "boxqp", estimation=EstimationOptions(bias=True), duration=0.05)
    mpc = build_controller(cfg).mpc
    x_up = np.array([math.pi, 0.0, 0.0, 0.0])
    u_ref, *_ = mpc.control(x_up)
    mpc.reset()
    mpc.estimator._offset = np.array([0.25])
    mpc.estimator.params_update = lambda: None  # keep the injected offset
    u, *_ = mpc.control(x_up)
    assert mpc.holding
    np.testing.assert_allclose(u, u_ref - 0.25, rtol=0, atol=1e-12)
    mpc.reset()
    mpc.estimator._offset = np.array([0.25])
    mpc.estimator.params_update = lambda: None
    u_far, *_ = mpc.control(X_HANGING)
    assert not mpc.holding
    mpc.reset()
    u_far_ref, *_ = mpc.control(X_HANGING)
    np.testing.assert_array_equal(u_far, u_far_ref)


# -- closed loop ---------------------------------------------------------------------------------
def _swingup(robot, faults: FaultConfig, seed: int, **estimation):
    from ddp_runtime.experiments import make_config, run_swingup
    cfg = make_config(robot, "boxqp", estimation=EstimationOptions(**estimation))
    return run_swingup(cfg, faults=faults.realize(seed, robot, cfg.period, cfg.control_steps)).summary


@pytest.mark.slow
def test_constant_torque_bias_ends_upright_only_with_the_bias_estimate():
    """The pendubot with +0.3 N m on its motor and the target noise (first seed of the campaign
    of docs/friction.md): with the bias estimate (integral action) it ends upright and close;
    without it, it fails."""
    seed = int(np.random.SeedSequence(0).generate_state(1)[0])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, bias=0.3)
    with_bias = _swingup("pendubot", faults, seed, bias=True)
    without = _swingup("pendubot", faults, seed)
    assert with_bias.success and max(with_bias.final_q_error) < 0.01, with_bias.final_q_error
    assert not without.success, without.final_q_error


@pytest.mark.slow
def test_friction_identification_swings_up_the_pendubot_where_the_default_fails():
    """The pendubot with unmodelled Coulomb friction of 0.1 N m on both joints and the target
    noise (first seed of the campaign of docs/friction.md): the default controller does not get it
    up within 5 s; with friction identified and planned with (examples/friction.toml: slope
    10 s/rad) it ends upright within the success tolerance."""
    seed = int(np.random.SeedSequence(0).generate_state(1)[0])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=0.1)
    with_friction = _swingup("pendubot", faults, seed, friction=True, friction_slope=10.0)
    default = _swingup("pendubot", faults, seed)
    assert with_friction.success and max(with_friction.final_q_error) < 0.05, with_friction.final_q_error
    assert not default.success, default.final_q_error


def _online_updates(X, tau, dt, **opts):
    """(time s, PhysicalParams) of every model update of an OnlineEstimator fed the run (X, tau)
    (both joints' torques given: the arm_full model)."""
    kw = dict(friction=True, filter=False, identification_slope=100.0, friction_prior_std=1.0,
              prior_rel_std=1e-4, damping_prior_std=1e-4, qd_std=0.0, torque_std=1e-3)
    kw.update(opts)
    est = OnlineEstimator(load_model("arm_full_friction", "rk4"), NOMINAL, dt, EstimationOptions(**kw))
    out = []
    for s in range(len(tau)):
        est.observe(X[s])
        est.applied(tau[s])
        p = est.params_update()
        if p is not None:
            out.append((s * dt, p))
    return out


def test_friction_rate_limits_how_fast_identified_friction_enters_the_model():
    """friction_rate = 0.02 N m/s: the model's cf moves toward the estimate by at most 0.02 N m per
    second of the run (each update at most rate x the time since the previous one), so the
    0.1 N m of the plant is reached after ~5 s instead of within the first updates; freeze_after =
    1 s: no model update after the first second."""
    truth = replace(NOMINAL, cf1=0.1, cf2=0.1)
    dt = 0.01
    X, tau = _excited_run(truth, dt, 8.0, seed=5)
    free = _online_updates(X, tau, dt)
    limited = _online_updates(X, tau, dt, friction_rate=0.02)
    assert max(abs(p.cf2 - 0.1) for t, p in free if t > 1.0) < 0.02  # the free estimate is there early
    prev_t, prev = 0.0, np.zeros(2)
    for t, p in limited:
        cf = np.array([p.cf1, p.cf2])
        assert (np.abs(cf - prev) <= 0.02 * (t - prev_t) + 0.02 * dt + 1e-12).all(), (t, cf, prev)
        prev_t, prev = t, cf
    assert max(p.cf2 for t, p in limited if t < 2.0) <= 0.02 * 2.0 + 1e-12
    assert abs(limited[-1][1].cf2 - 0.1) < 0.02
    frozen = _online_updates(X, tau, dt, freeze_after=1.0)
    assert frozen and max(t for t, _ in frozen) <= 1.0 + dt
    for bad in (dict(friction_rate=-0.1), dict(freeze_after=-1.0), dict(freeze_after=float("nan"))):
        with pytest.raises(ValueError, match="estimation") as exc:
            EstimationOptions(**bad)
        assert "\n" not in str(exc.value)


def test_identify_base_false_holds_the_base_parameters_and_learns_friction():
    """identify_base = false: on noise-free data of a plant with the nominal base parameters and
    cf 0.05 / 0.08 N m the base parameters stay nominal (to 1e-6 relative) and cf is learnt as
    well as with the base parameters free (within 10 % of that error plus 1e-4 N m); the filter
    keeps its trust in the model (prior_rel_std) through the model updates."""
    truth = replace(NOMINAL, cf1=0.05, cf2=0.08)
    dt = 0.005
    X, tau = _excited_run(truth, dt, 6.0, seed=4)
    common = dict(friction=True, friction_slope=100.0, friction_prior_std=10.0)
    held = _identify(X, tau, dt, identify_base=False, **common)
    free = _identify(X, tau, dt, **common)
    theta = base_parameters(NOMINAL)
    assert np.abs(held.theta()[:7] - theta[:7]).max() <= 1e-6 * np.abs(theta[:5]).max()
    err = lambda e: np.abs(e.theta()[7:] - [0.05, 0.08]).max()  # noqa: E731
    assert err(held) <= 1.1 * err(free) + 1e-4, (err(held), err(free))
    est = OnlineEstimator(load_model("arm_full_friction", "rk4"), NOMINAL, dt,
                          EstimationOptions(friction=True, identify_base=False, qd_std=0.0, torque_std=1e-3))
    for s in range(200):
        est.observe(X[s])
        est.applied(tau[s])
        est.params_update()
    assert est.updates and est.filter.model_rel_std == est.options.prior_rel_std


def test_rotor_identification_recovers_the_reflected_inertia():
    """rotor = true: on noise-free data of a plant with a geared rotor (Ir 1e-3 kg m^2, gr 6:
    gr^2 Ir = 0.036 kg m^2 on the elbow, which no base parameters represent, its M12 share being
    -gr Ir) and friction, the estimate with the base parameters held recovers Ir to 1 % and cf to
    1e-3 N m; the controller then plans with a friction model (the rotor terms are only there)."""
    from ddp_runtime.experiments import build_controller, make_config
    truth = replace(NOMINAL, cf1=0.05, cf2=0.08, Ir=1e-3, gr=6.0)
    dt = 0.005
    X, tau = _excited_run(truth, dt, 6.0, seed=4)
    est = ParameterEstimator(replace(NOMINAL, gr=6.0), dt, EstimationOptions(
        prior_rel_std=1e3, damping_prior_std=1e3, qd_std=0.0, torque_std=1e-3, window=1, friction=True,
        friction_slope=100.0, friction_prior_std=10.0, rotor=True, identify_base=False))
    for s in range(len(tau)):
        est.add(X[s], tau[s], X[s + 1])
    assert est.names[-3:] == FRICTION_NAMES + ("Ir",)
    th = est.theta()
    assert abs(th[-1] - 1e-3) < 1e-5 and np.abs(th[7:9] - [0.05, 0.08]).max() < 1e-3, th[7:]
    assert est.params().Ir == pytest.approx(th[-1])
    ctrl = build_controller(make_config("acrobot", "boxqp", duration=0.05, friction_step="implicit",
                                        estimation=EstimationOptions(rotor=True)))
    assert ctrl.model.name == "acrobot_friction_implicit" and ctrl.estimator.identifier.names[-1] == "Ir"
    with pytest.raises(ValueError, match="rotor_prior_std"):
        EstimationOptions(rotor_prior_std=0.0)


def test_known_rotor_and_friction_are_not_absorbed_by_the_base_parameters():
    """A rotor (Ir 1e-3 kg m^2, gr 6) and Coulomb friction (0.05 / 0.08 N m) the controller knows
    (its prior's) but does not identify: the regression takes their torques off (known_torque), so
    on noise-free data a1..a5, b1, b2 come out as the rigid arm's and params() keeps the prior's Ir
    and cf once. Told nothing of them, the same regression bends the base parameters to fit them
    (what made the paper's arm with a known rotor fall, docs/friction.md)."""
    truth = replace(NOMINAL, cf1=0.05, cf2=0.08, Ir=1e-3, gr=6.0)
    dt = 0.005
    X, tau = _excited_run(truth, dt, 6.0, seed=4)
    opts = EstimationOptions(prior_rel_std=1e3, damping_prior_std=1e3, qd_std=0.0, torque_std=1e-3, window=1)
    known = ParameterEstimator(truth, dt, opts)
    blind = ParameterEstimator(replace(NOMINAL, gr=6.0), dt, opts)
    for s in range(len(tau)):
        known.add(X[s], tau[s], X[s + 1])
        blind.add(X[s], tau[s], X[s + 1])
    theta = base_parameters(truth)
    err_known = np.abs(known.theta() - theta)[:5].max() / np.abs(theta[:5]).max()
    err_blind = np.abs(blind.theta() - theta)[:5].max() / np.abs(theta[:5]).max()
    assert err_known < 1e-3 and err_blind > 10 * err_known, (err_known, err_blind)
    p = known.params()
    assert (p.Ir, p.gr, p.cf1, p.cf2) == (truth.Ir, truth.gr, truth.cf1, truth.cf2)
    assert ParameterEstimator(NOMINAL, dt, opts).known_torque(X[0], X[1]) is None  # nothing known: unchanged


@pytest.mark.slow
def test_a_known_rotor_swings_up_with_the_default_identification():
    """The paper's arm with the geared rotor of examples/paper_arm_rotor.toml, told to the
    controller: with the default online identification the acrobot swings up (it fell before the
    known rotor was taken off the regression; docs/friction.md, "A rotor inertia")."""
    from pathlib import Path

    from ddp_runtime.experiments import make_config, run_swingup
    rotor = Path(__file__).resolve().parent.parent / "examples" / "paper_arm_rotor.toml"
    s = run_swingup(make_config("acrobot", "boxqp", robot_file=str(rotor), duration=6.0)).summary
    assert s.success and s.t_upright < 4.0 and max(s.final_q_error) < 0.01, (s.t_upright, s.final_q_error)


def _config_swingup(robot, config_file, faults: FaultConfig, seed: int, overrides=None, **estimation):
    """One swing-up with a --config file, SwingupConfig ``overrides`` and EstimationOptions fields
    over its [estimation]."""
    from pathlib import Path

    from ddp_runtime.experiments import load_config, make_config, run_swingup
    root = Path(__file__).resolve().parent.parent
    overrides = dict(overrides or {})
    cfg = make_config(robot, "boxqp", load_config(root / config_file), **overrides)
    if estimation:
        cfg = make_config(robot, "boxqp", load_config(root / config_file),
                          estimation=replace(cfg.estimation, **estimation), **overrides)
    return run_swingup(cfg, faults=faults.realize(seed, robot, cfg.period, cfg.control_steps)).summary


@pytest.mark.slow
def test_the_plants_law_with_a_trusting_filter_holds_the_pendubot_offset_free_at_0_2_N_m():
    """Coulomb friction of 0.2 N m on both joints of the pendubot, not told to the controller, and
    the target noise (first seed of the campaign of docs/friction.md): examples/friction_exact.toml
    (cf estimated in the filter's state and planned with the plant's law atan(100 qd), the
    rigid-body parameters held, a filter that trusts the model, iLQR) ends upright within the
    issue's 0.01 rad with cf within 10 % of the plant's; the gentle law of examples/friction.toml
    does not get it up."""
    seed = int(np.random.SeedSequence(0).generate_state(1)[0])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=0.2)
    exact = _config_swingup("pendubot", "examples/friction_exact.toml", faults, seed)
    gentle = _config_swingup("pendubot", "examples/friction.toml", faults, seed)
    assert exact.success and max(exact.final_q_error) < 0.01, exact.final_q_error
    cf = np.array(exact.estimation["filter_cf"])
    np.testing.assert_allclose(cf, 0.2 * 2 / math.pi, rtol=0.1)
    assert not gentle.success, gentle.final_q_error


@pytest.mark.slow
def test_friction_driver_tells_the_controller_the_plants_friction_with_known(tmp_path):
    """examples/friction_driver.py (the docs/friction.md cells the command line cannot express),
    setting A0.1: the pendubot's first campaign run with a controller told the plant's cf
    (known=1; the plant's law, filter only, trusting it, iLQR) ends upright within 0.01 rad; the
    same controller not told it (a rigid model) does not succeed. Each call prints its line and
    writes TAG_ROBOT/robustness.json under $FRICTION_OUT."""
    import json
    import os
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    common = ["pendubot", "0", "1", "A0.1", "kf=100", "est.identify=false", "est.prior_rel_std=0.001",
              "est.accel_std=0.001", "ilqr=1"]
    env = dict(os.environ, FRICTION_OUT=str(tmp_path))
    lines = {}
    for tag, extra in (("known", ["known=1"]), ("unknown", [])):
        proc = subprocess.run([sys.executable, str(root / "examples" / "friction_driver.py"), tag, *common, *extra],
                              capture_output=True, text=True, env=env, cwd=root, timeout=300)
        assert proc.returncode == 0, proc.stderr
        lines[tag] = proc.stdout
        report = json.loads((tmp_path / f"{tag}_pendubot" / "robustness.json").read_text())
        assert len(report["per_run"]) == 1 and report["faults"]["friction"] == 0.1
    known = json.loads((tmp_path / "known_pendubot" / "robustness.json").read_text())["per_run"][0]
    unknown = json.loads((tmp_path / "unknown_pendubot" / "robustness.json").read_text())["per_run"][0]
    assert "success 1/1" in lines["known"] and known["success"] and known["final_q_error"] < 0.01, lines["known"]
    assert "success 0/1" in lines["unknown"] and not unknown["success"], lines["unknown"]


def test_state_filter_estimates_friction_consistently_with_its_covariance():
    """filter_friction: the Kalman filter's state carries cf1, cf2. On 5 s of the fully actuated
    arm under random torques with Coulomb friction 0.1 N m (cf 0.064) and the target noise, from a
    prior of 0: each estimate lies within 4 of its posterior standard deviations of the truth, and
    those are below 1.5e-3 N m (2.4 % of cf)."""
    from ddp_runtime.arm.estimation import StateFilter
    cf = 0.1 * 2 / math.pi
    truth = replace(NOMINAL, cf1=cf, cf2=cf)
    dt = 0.01
    X, tau = _excited_run(truth, dt, 5.0, seed=1)
    rng = np.random.default_rng(101)
    Z = X + rng.normal(size=X.shape) * np.array([1e-3, 1e-3, 1e-2, 1e-2])
    opts = EstimationOptions(friction=True, friction_slope=100.0, filter_friction=True, identify_base=False,
                             accel_std=1e-3, prior_rel_std=1e-3)
    filt = StateFilter(load_model("arm_full_friction", "rk4"), replace(NOMINAL, kf=100.0), dt, opts)
    for s in range(len(tau) + 1):
        filt.update(Z[s], tau[s - 1] if s > 0 else None)
    sd = np.sqrt(np.diag(filt.P)[4:])
    assert filt.P.shape == (6, 6) and (sd < 1.5e-3).all(), sd
    assert (np.abs(filt.cf - cf) < 4 * sd).all(), (filt.cf - cf, sd)
    assert filt.model_params().cf1 == max(filt.cf[0], 0.0) and filt.model_params().kf == 100.0


def test_filter_friction_needs_the_friction_model_and_the_filter():
    """filter_friction without friction, the filter or the identification, or with an exact sensor
    (whose states the filter passes through): a one-line error; its random walk must be > 0."""
    for bad in (dict(filter_friction=True), dict(filter_friction=True, friction=True, filter=False),
                dict(filter_friction=True, friction=True, identify=False)):
        with pytest.raises(ValueError, match="filter_friction needs identify, friction and filter"):
            EstimationOptions(**bad)
    with pytest.raises(ValueError, match="filter_friction_walk must be > 0"):
        EstimationOptions(friction=True, filter_friction=True, filter_friction_walk=0.0)
    with pytest.raises(ValueError, match="filter_friction needs a sensor noise model"):
        EstimationOptions(friction=True, filter_friction=True, q_std=0.0, qd_std=0.0, torque_std=0.1)


@pytest.mark.slow
def test_friction_in_the_filter_holds_the_acrobot_where_the_window_regression_fails():
    """The acrobot with 0.1 N m of Coulomb friction on both joints, the target noise (the first run
    of campaign seed 1, the run docs/friction.md examines): examples/friction_exact.toml with the
    window regression instead (filter_friction = false) identifies the shoulder's cf 16 % high and
    falls; as shipped (filter_friction) the filter's shoulder cf is within 5 % and the arm ends
    upright within 0.01 rad."""
    from ddp_runtime.robustness import run_seeds
    seed = int(run_seeds(1, 1)[0])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=0.1)
    regression = _config_swingup("acrobot", "examples/friction_exact.toml", faults, seed, filter_friction=False)
    filtered = _config_swingup("acrobot", "examples/friction_exact.toml", faults, seed)
    cf = 0.1 * 2 / math.pi
    assert not regression.success, regression.final_q_error
    assert abs(regression.estimation["theta_final"][7] - cf) > 0.1 * cf, regression.estimation["theta_final"]
    assert filtered.success and max(filtered.final_q_error) < 0.01, filtered.final_q_error
    assert abs(filtered.estimation["filter_cf"][0] - cf) < 0.05 * cf, filtered.estimation["filter_cf"]


@pytest.mark.slow
def test_warm_start_rescue_holds_the_acrobot_at_0_05_N_m():
    """The acrobot with 0.05 N m of Coulomb friction and the target noise (run 2 of campaign seed
    2, not the campaign's seed 0): examples/friction_exact.toml as shipped (warm_start_rescue 20)
    rescues diverged warm starts through the rigid arm's LQR gain and ends upright within 0.01 rad;
    with the rescue off the warm starts diverge and the arm falls."""
    from ddp_runtime.robustness import run_seeds
    seed = int(run_seeds(2, 2)[1])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=0.05)
    rescued = _config_swingup("acrobot", "examples/friction_exact.toml", faults, seed)
    off = _config_swingup("acrobot", "examples/friction_exact.toml", faults, seed, overrides=dict(warm_start_rescue=0.0))
    assert rescued.warm_start_rescues > 0 and off.warm_start_rescues == 0
    assert rescued.success and max(rescued.final_q_error) < 0.01, rescued.final_q_error
    assert not off.success, off.final_q_error


@pytest.mark.slow
def test_scaled_gain_warm_starts_keep_the_acrobot_swing_up_at_0_2_N_m():
    """The acrobot with 0.2 N m of Coulomb friction and the target noise (run 4 of campaign seed 1,
    the run docs/friction.md examines; not the campaign's seed 0): in the final approach the warm
    start through the plan's gains diverges (cost 14 -> 3e3) and, without rescue_scales, neither the
    open-loop shift nor the LQR gain nor the 50-iteration solve recovers it: the arm falls (cost
    160) and is not up at 5 s. As shipped (the plan's gains x 0.5, 0.25, 0.1 as further candidates)
    it ends upright within 0.01 rad."""
    from ddp_runtime.robustness import run_seeds
    seed = int(run_seeds(1, 5)[4])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=0.2)
    scaled = _config_swingup("acrobot", "examples/friction_exact.toml", faults, seed)
    unscaled = _config_swingup("acrobot", "examples/friction_exact.toml", faults, seed, overrides=dict(rescue_scales=()))
    assert scaled.success and max(scaled.final_q_error) < 0.01, scaled.final_q_error
    assert not unscaled.success and unscaled.warm_start_rescues > 0, unscaled.final_q_error


@pytest.mark.slow
def test_a_filter_fed_every_period_stops_the_acrobots_kicks_at_0_05_N_m():
    """The acrobot with 0.05 N m of Coulomb friction and the target noise at 500 Hz (run 6 of
    campaign seed 1, not the campaign's seed 0; noise drawn per control period):
    examples/friction_exact_500hz.toml as shipped, whose filter takes every period's measurement
    (filter_every_period), ends upright within 0.01 rad and calm (joint speeds below 0.2 rad/s at
    the end); with the filter at the knots only (the local policy between knots then
    sees the raw measurement) it fails the success rule (measured: a kick of 0.96 rad/s in the
    last 0.5 s, past the rule's 0.5)."""
    from ddp_runtime.robustness import run_seeds
    seed = int(run_seeds(1, 7)[6])
    faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=0.05)
    every = _config_swingup("acrobot", "examples/friction_exact_500hz.toml", faults, seed)
    knots = _config_swingup("acrobot", "examples/friction_exact_500hz.toml", faults, seed,
                            filter_every_period=False)
    assert every.success and max(every.final_q_error) < 0.01, every.final_q_error
    assert max(every.final_qd_error) < 0.2, every.final_qd_error
    assert not knots.success, knots.final_q_error


def test_identify_damping_learns_b_with_the_rigid_body_held():
    """identify_damping (with identify_base = false): on noise-free data of a plant with the nominal
    rigid-body parameters, viscous damping b 0.05 / 0.05 N m s/rad and cf 0.05 N m on both joints,
    a1..a5 stay nominal (to 1e-6 relative) and b1, b2 come out within 0.005 N m s/rad (10 %) with
    cf; without it b stays at the nominal 0. With identify_base it is refused (one line)."""
    truth = replace(NOMINAL, b1=0.05, b2=0.05, cf1=0.05, cf2=0.05)
    dt = 0.005
    X, tau = _excited_run(truth, dt, 6.0, seed=4)
    common = dict(friction=True, friction_slope=100.0, friction_prior_std=10.0, identify_base=False)
    damp = _identify(X, tau, dt, identify_damping=True, damping_prior_std=1.0, **common)
    held = _identify(X, tau, dt, **common)
    theta = base_parameters(NOMINAL)
    assert np.abs(damp.theta()[:5] - theta[:5]).max() <= 1e-6 * np.abs(theta[:5]).max()
    assert np.abs(damp.theta()[5:7] - 0.05).max() < 0.005, damp.theta()[5:9]
    assert np.abs(held.theta()[5:7]).max() < 1e-6
    with pytest.raises(ValueError, match="identify_damping applies with identify_base = false") as e:
        EstimationOptions(identify_damping=True)
    assert "\n" not in str(e.value)


def test_identify_damping_with_filter_friction_estimates_b_beside_cf_in_the_filter():
    """identify_damping with filter_friction: b1, b2 are in the Kalman filter's state after cf1, cf2
    (the window regression, without friction columns then, would read the Coulomb torque as
    damping). On 5 s of the fully actuated arm under random torques with cf 0.032 N m on both
    joints, b 0.046 / 0.019 N m s/rad and the target noise, from priors of 0: each of the four
    lies within 4 posterior standard deviations of the truth, b within 0.005 N m s/rad; the
    model's updates take the filter's b and cf (the regression holds b at the nominal 0)."""
    from ddp_runtime.arm.estimation import StateFilter
    cf = 0.05 * 2 / math.pi
    truth = replace(NOMINAL, cf1=cf, cf2=cf, b1=0.046, b2=0.019)
    dt = 0.01
    X, tau = _excited_run(truth, dt, 5.0, seed=1)
    rng = np.random.default_rng(102)
    Z = X + rng.normal(size=X.shape) * np.array([1e-3, 1e-3, 1e-2, 1e-2])
    opts = EstimationOptions(friction=True, friction_slope=100.0, filter_friction=True, identify_base=False,
                             identify_damping=True, damping_prior_std=0.1, accel_std=1e-3, prior_rel_std=1e-3)
    model = load_model("arm_full_friction", "rk4")
    filt = StateFilter(model, replace(NOMINAL, kf=100.0), dt, opts)
    assert filt.param_names == ("cf1", "cf2", "b1", "b2")
    est = OnlineEstimator(model, NOMINAL, dt, opts)
    for s in range(len(tau) + 1):
        filt.update(Z[s], tau[s - 1] if s > 0 else None)
        est.observe(Z[s])
        if s < len(tau):
            est.applied(tau[s])
            est.params_update()
    assert filt.P.shape == (8, 8)
    sd = np.sqrt(np.diag(filt.P)[4:])
    err = np.concatenate([filt.cf, filt.b]) - [cf, cf, truth.b1, truth.b2]
    assert (np.abs(err) < 4 * sd).all() and (np.abs(err[2:]) < 0.005).all(), (err, sd)
    assert np.abs(est.identifier.theta()[5:7]).max() < 1e-6  # the regression holds b
    assert est.updates  # the model's last parameters (given to the filter as well): the filter's b and cf
    last = est.filter.params
    assert abs(last.b1 - truth.b1) < 0.005 and abs(last.b2 - truth.b2) < 0.005 and abs(last.cf1 - cf) < 0.005
