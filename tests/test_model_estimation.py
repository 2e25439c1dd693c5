"""Estimation for any model (ddp_runtime.model_estimation): the EKF's identification against a
simulated plant (consistent with its own covariance), its validation, and the closed loop of a
mismatched cart-pole with and without it."""
from __future__ import annotations

import numpy as np
import pytest

from ddp_runtime.model import load_model
from ddp_runtime.model_estimation import ModelEstimationOptions, ModelEstimator
from ddp_runtime.model_faults import ModelFaults

MEAS_STD = np.array([1e-3, 1e-3, 1e-2, 1e-2])


def _excite(model, plant, n, seed):
    """n knots of the plant (RK4 of the model with ``plant``) under a seeded random force, and the
    noisy measurements (n+1, nx) and forces (n, nu)."""
    rng = np.random.default_rng(seed)
    U = rng.uniform(-5.0, 5.0, (n, model.nu))
    X = [np.zeros(model.nx)]
    for u in U:
        X.append(model.step(X[-1], u, plant))
    X = np.array(X)
    return X + MEAS_STD * rng.standard_normal(X.shape), U, X


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identification_converges_within_its_own_uncertainty(seed):
    """The pole's mass and the cart's damping of a cart-pole driven by a random force are found
    from noisy measurements: each final estimate within 4 of its own standard deviations of the
    truth (a consistency check: the filter's covariance, not a guessed tolerance, sets the bound),
    and the standard deviation shrinks below 10 % of the prior's. The plant is the model itself
    (no process noise): the filter is told a small process noise (1e-3 per sqrt(s)), as the truth
    is; with the default 0.05 (for a real plant's mismatch) the state corrections absorb part of
    the damping and its estimate is biased by about 6 of its std."""
    model = load_model("cartpole", "rk4")
    nominal = model.default_params()
    plant = nominal.scaled(mp=1.3).replace(bc=2.0)
    Z, U, X = _excite(model, plant, 1500, seed)
    est = ModelEstimator(model, nominal, model.dt, ModelEstimationOptions(identify=("mp", "bc"), meas_std=MEAS_STD,
                                                                         process_std=1e-3))
    prior_std = est.std()
    X_hat = []
    for k, z in enumerate(Z):
        X_hat.append(est.observe(z))
        if k < len(U):
            est.applied(U[k])
    truth = np.array([plant["mp"], plant["bc"]])
    std = est.std()
    assert (np.abs(est.theta - truth) <= 4 * std).all(), (est.theta, truth, std)
    assert (std < 0.1 * prior_std).all(), (std, prior_std)
    # the filtered state is closer to the truth than the measurement: over the last 1000 knots its
    # rms error is below the measurement's in every state
    late = slice(-1000, None)
    rms = lambda E: np.sqrt(np.mean(E[late] ** 2, axis=0))  # noqa: E731
    assert (rms(np.array(X_hat) - X) < rms(Z - X)).all(), (rms(np.array(X_hat) - X), rms(Z - X))
    assert est.params_update() is not None  # adopted after min_knots
    assert est.summary()["identify"] == ["mp", "bc"]


def test_filter_only_changes_no_parameter_and_starts_from_the_measurement():
    model = load_model("cartpole", "rk4")
    est = ModelEstimator(model, model.default_params(), model.dt, ModelEstimationOptions(meas_std=1e-3))
    z = np.array([0.1, 0.2, 0.0, 0.0])
    np.testing.assert_array_equal(est.observe(z), z)  # the first measurement is taken as it is
    est.applied(np.zeros(1))
    est.observe(z)
    assert est.params_update() is None and est.theta.size == 0


@pytest.mark.parametrize("kw, needle", [
    (dict(identify=("nope",)), "has no parameter 'nope'"),
    (dict(identify=("mp", "mp")), "distinct parameter names"),
    (dict(meas_std=(1e-3, 1e-3)), "meas_std must be a number >= 0 or one per state"),
    (dict(update_every=0), "update_every must be an integer >= 1"),
    (dict(param_rel_std=-1.0), "param_rel_std must be a finite number >= 0"),
])
def test_bad_options_are_one_line_errors(kw, needle):
    model = load_model("cartpole", "rk4")
    with pytest.raises(ValueError, match=needle) as exc:
        ModelEstimator(model, model.default_params(), model.dt, ModelEstimationOptions(**kw))
    assert "\n" not in str(exc.value)


def test_a_fixed_parameter_cannot_be_identified():
    model = load_model("pendubot", "rk4")  # the rigid arm: cf1 fixed at 0
    with pytest.raises(ValueError, match="'cf1' of model 'pendubot' is fixed"):
        ModelEstimator(model, model.params, model.dt, ModelEstimationOptions(identify=("cf1",)))


def test_noise_is_seeded_per_period():
    f = ModelFaults(meas_std=(1e-3, 1e-3, 1e-2, 1e-2), seed=3)
    x = np.zeros(4)
    np.testing.assert_array_equal(f.measure(x, 5), f.measure(x, 5))
    assert not np.array_equal(f.measure(x, 5), f.measure(x, 6))
    assert not np.array_equal(f.measure(x, 5), ModelFaults(meas_std=1e-3, seed=4).measure(x, 5))


@pytest.mark.slow
def test_mismatched_cartpole_swings_up_with_identification_only():
    """A 30 % heavier pole and a cart damping of 5 N s/m unknown to the controller, noise
    1e-3 / 1e-2: the nominal controller fails and identification of (mp, bc) succeeds, on the
    same seeds (docs/estimation.md has 20 seeds of each)."""
    from ddp_runtime.estimation_study import run_study
    model = load_model("cartpole", "rk4")
    plant = model.default_params().scaled(mp=1.3).replace(bc=5.0)
    runs = run_study("cartpole", plant, tuple(MEAS_STD), ("mp", "bc"), 2, arms=("nominal", "identify"))
    by = {a: [r.success for r in runs if r.arm == a] for a in ("nominal", "identify")}
    assert by["identify"] == [True, True] and by["nominal"] == [False, False]


def test_the_robustness_command_takes_the_generic_estimator_for_the_arm():
    """docs/estimation.md "Measured on the arm": the robustness command runs the arm with the
    generic estimator from examples/arm_model_estimation.toml, the same as with the flags
    --no-estimation --identify ... --meas-std ...; the default keeps the arm's own."""
    from pathlib import Path

    from ddp_runtime.cli import build_parser
    from ddp_runtime.experiments import load_config, make_config
    from ddp_runtime.runflags import overrides
    example = Path(__file__).resolve().parents[1] / "examples" / "arm_model_estimation.toml"
    flags = ["--no-estimation", "--identify", "m1,m2,l1,d1,d2,I1,I2,b1,b2", "--meas-std", "1e-3,1e-3,1e-2,1e-2"]
    configs = []
    for argv, cfg in ((["--config", str(example)], example), (flags, None), ([], None)):
        args = build_parser().parse_args(["robustness", "--robot", "both", "--out", "x", *argv])
        o = {k: v for k, v in overrides(args).items() if k != "setting"}
        configs.append(make_config("acrobot", "boxqp", load_config(cfg), setting=args.setting, **o))
    from_file, from_flags, default = configs
    assert from_file.estimation is None and from_flags.estimation is None
    assert from_file.model_estimation == from_flags.model_estimation
    assert from_file.model_estimation.identify == ("m1", "m2", "l1", "d1", "d2", "I1", "I2", "b1", "b2")
    assert from_file.model_estimation.meas_std == (1e-3, 1e-3, 1e-2, 1e-2)
    assert default.model_estimation is None and default.estimation.active


def _pushed_cartpole(n=900, push=(400, 450), force=-30.0, seed=0):
    """A cart-pole under a seeded random force (N) with an unmodelled push of ``force`` N over the
    knots ``push``: the measurements (n+1, nx) and the forces the estimator is told (n, nu)."""
    model = load_model("cartpole", "rk4")
    rng = np.random.default_rng(seed)
    U = rng.uniform(-5.0, 5.0, (n, model.nu))
    X = [np.zeros(model.nx)]
    for k, u in enumerate(U):
        X.append(model.step(X[-1], u + (force if push[0] <= k < push[1] else 0.0), model.default_params()))
    return np.array(X) + MEAS_STD * rng.standard_normal((n + 1, model.nx)), U


def _run_period(Z, U, **kw):
    """A PeriodModelEstimator (mp, bc; gate 0.01 over 100 periods unless kw) fed Z, U: per period
    theta, P, the inflation count, whether it was gated, and what params_update handed out."""
    from ddp_runtime.model_estimation import PeriodModelEstimator
    model = load_model("cartpole", "rk4")
    opts = ModelEstimationOptions(identify=("mp", "bc"), meas_std=MEAS_STD, process_std=1e-3)
    e = PeriodModelEstimator(model, model.default_params(), model.dt, opts, **{"gate": 0.01, "gate_window": 100, **kw})
    rec = []
    for k, z in enumerate(Z):
        e.observe(z)
        p = e.params_update()
        rec.append((e.ekf.theta.copy(), e.ekf.P.copy(), e.ekf.inflations, e.inconsistent, p))
        if k < len(U):
            e.period_input(U[k], model.dt)
    return e, rec


def test_the_gated_stretch_ends_with_the_estimate_from_before_its_failures():
    """restore: a push the model does not know fails the NIS gate and drags the estimate (mp) off;
    when the gated stretch ends, theta and its covariance are the snapshot taken RESTORE_EVERY-wise
    at least RESTORE_MARGIN periods before the window's first failure (bit for bit: a copy), the
    cross-covariance with the state is 0, and up to then everything is as without restore."""
    from ddp_runtime.model_estimation import RESTORE_EVERY, RESTORE_MARGIN
    Z, U = _pushed_cartpole()
    off, r_off = _run_period(Z, U)
    on, r_on = _run_period(Z, U, restore=True)
    gated = np.array([r[3] for r in r_off])
    start = int(np.argmax(gated))  # index k: period k + 1
    end = start + int(np.argmin(gated[start:]))  # the first period after the stretch
    assert gated[start] and not gated[end] and gated[start:end].all() and not gated[end:].any()
    fails = np.flatnonzero(np.diff([0] + [r[2] for r in r_off])) + 1  # periods (1-based) that failed
    first = fails[fails > start + 1 - 100].min()  # the window's first failure when the stretch began
    snap = (first - RESTORE_MARGIN) // RESTORE_EVERY * RESTORE_EVERY  # the period of the snapshot
    theta_s, P_s = r_off[snap - 1][0], r_off[snap - 1][1][4:, 4:]
    for a, b in zip(r_off[:end], r_on[:end]):
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    # the drift it forgets: mp at the stretch's end without restore, in the snapshot's own stds (4.3)
    assert abs(r_off[end][0][0] - theta_s[0]) > 3 * np.sqrt(P_s[0, 0])
    np.testing.assert_array_equal(r_on[end][0], theta_s)
    np.testing.assert_array_equal(r_on[end][1][4:, 4:], P_s)
    assert not r_on[end][1][:4, 4:].any() and not r_on[end][1][4:, :4].any()
    assert on.restored == 1 and on.summary()["restored"] == 1 and off.summary()["restored"] == 0
    assert on.gated == off.gated > 0
    on.reset()
    assert on.restored == 0 and not on._snaps


def test_without_restore_the_gate_only_chooses_what_the_plans_get():
    """restore off: theta every period as the bare ModelEstimator's (bit for bit), and params_update
    hands out the nominal parameters exactly while the full window's failed fraction is above the
    gate, the estimate otherwise (the behaviour before the restore existed)."""
    Z, U = _pushed_cartpole()
    e, rec = _run_period(Z, U)
    model = load_model("cartpole", "rk4")
    bare = ModelEstimator(model, model.default_params(), model.dt,
                          ModelEstimationOptions(identify=("mp", "bc"), meas_std=MEAS_STD, process_std=1e-3))
    fails = np.diff([0] + [r[2] for r in rec]) > 0
    n_gated = 0
    for k, z in enumerate(Z):
        bare.observe(z)
        p = bare.params_update()
        np.testing.assert_array_equal(bare.theta, rec[k][0])
        window = fails[max(0, k - 99):k + 1]
        if p is not None and window.size == 100 and window.mean() > 0.01:
            p, n_gated = bare.nominal_params, n_gated + 1
        assert (p is None) == (rec[k][4] is None) and (p is None or np.array_equal(p.vector(), rec[k][4].vector()))
        if k < len(U):
            bare.applied(U[k])
    assert e.gated == n_gated > 0 and e.restored == 0


@pytest.mark.parametrize("kw, needle", [
    (dict(restore="yes", gate=0.01), "restore must be true or false"),
    (dict(restore=True), "true only with gate > 0"),
    (dict(restore=1, gate=0.01), "restore must be true or false"),
])
def test_bad_restore_is_a_one_line_error(kw, needle):
    from ddp_runtime.model_estimation import PeriodModelEstimator
    model = load_model("cartpole", "rk4")
    with pytest.raises(ValueError, match=needle) as exc:
        PeriodModelEstimator(model, model.default_params(), model.dt, ModelEstimationOptions(identify=("mp",)), **kw)
    assert "\n" not in str(exc.value)
