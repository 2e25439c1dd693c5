"""The RealAIGym entry's online estimate of an unknown measurement delay and its predictor
(ddp_runtime/realaigym/delay.py): against the benchmark's own plant (realaigym/plant.py) driven by
a seeded torque sequence, with the benchmark's delayed measurement (simulate.delayed_measurement)."""
from __future__ import annotations

import numpy as np
import pytest

from ddp_runtime import load_model
from ddp_runtime.realaigym.ddp_controller import CALL_DT, DDPFactory, project_params, validate_factory
from ddp_runtime.realaigym.delay import DelayEstimator
from ddp_runtime.realaigym.params import leaderboard_params
from ddp_runtime.realaigym.plant import Plant
from ddp_runtime.realaigym.simulate import Faults, delayed_measurement, run_episode

STEPS = 1000  # 2 s of 2 ms calls


def _torques(seed):
    """A smooth random shoulder torque (N m): a sum of a few sines, as a swing-up's varies."""
    rng = np.random.default_rng(seed)
    t = np.arange(STEPS) * CALL_DT
    f, a, ph = rng.uniform(0.3, 3.0, 4), rng.uniform(0.3, 1.5, 4), rng.uniform(0, 2 * np.pi, 4)
    return (a[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(axis=0)


def _run(delay_steps, vel_noise=0.0, seed=0):
    """Simulate the benchmark's pendubot under the torque sequence; feed the estimator the delayed
    (noisy) measurements and the torques. Returns (estimates per call, predictions, true states)."""
    p = leaderboard_params("pendubot")
    plant = Plant(p)
    model = load_model("pendubot", "rk4", project_params(p), CALL_DT)
    est = DelayEstimator(model, model.params, CALL_DT, max_steps=25)
    rng = np.random.default_rng(100 + seed)
    U = _torques(seed)
    history = [(0.0, 0.0, 0.0, 0.0)]
    d_hat, pred, true = [], [], []
    for k in range(STEPS):
        y = np.array(delayed_measurement(history, delay_steps))
        y[2:] += rng.normal(0.0, vel_noise, 2) if vel_noise else 0.0
        d_hat.append(est.update(y))
        pred.append(est.predict(y))
        true.append(np.array(history[-1]))
        est.sent_torque(U[k])
        history.append(plant.step(history[-1], (U[k], 0.0), CALL_DT))
    return np.array(d_hat), np.array(pred), np.array(true)


@pytest.mark.parametrize("delay_steps", [0, 1, 6, 20])
def test_the_delay_is_found_and_predicted_away(delay_steps):
    d_hat, pred, true = _run(delay_steps)
    settled = np.arange(STEPS) >= 250  # after 0.5 s of a varying torque
    assert (d_hat[settled] == delay_steps).all(), np.unique(d_hat[settled])
    # the controller's model is the plant's to round-off per step (test_realaigym: 1.8e-15 per row);
    # d steps of |x| <= ~30 accumulate far below 1e-10
    np.testing.assert_allclose(pred[settled], true[settled], rtol=0, atol=1e-10)


def test_before_the_delay_has_elapsed_the_hypothesis_grows_with_time():
    """The first d measurements are the initial state at rest: every hypothesis >= k explains them,
    the estimate is the smallest such (so the prediction from the initial state is exact)."""
    d_hat, pred, true = _run(15)
    assert d_hat[5] >= 4 and d_hat[14] >= 13
    np.testing.assert_allclose(pred[20:], true[20:], rtol=0, atol=1e-10)


@pytest.mark.parametrize("vel_noise", [0.1, 0.5])
def test_velocity_noise_alone_does_not_invent_a_delay(vel_noise):
    for seed in range(3):
        d_hat, _, _ = _run(0, vel_noise=vel_noise, seed=seed)
        assert (d_hat == 0).all(), (vel_noise, seed, np.unique(d_hat))


@pytest.mark.slow
def test_the_entry_with_the_estimate_survives_a_30_ms_delay():
    """The benchmark's delay test at 30 ms (15 calls): the entry without the estimate falls, with it
    the run ends within the benchmark's goal region."""
    from ddp_runtime.realaigym import scoring
    p = leaderboard_params("pendubot")
    ok = {}
    for steps in (0, 25):
        ctrl = DDPFactory(robot="pendubot", ff_interp=True, delay_max_steps=steps)()
        ep = run_episode(ctrl, p, Faults(delay_steps=15), robot="pendubot")
        ok[steps] = ep.error is None and scoring.robust_success(ep.X[-1])
    assert ok == {0: False, 25: True}


@pytest.mark.parametrize("value", [-1, True, 2.0])
def test_delay_max_steps_is_validated(value):
    with pytest.raises(ValueError, match="delay_max_steps must be an integer >= 0"):
        validate_factory(DDPFactory(delay_max_steps=value))


@pytest.mark.parametrize("kw, needle", [(dict(replan_every=0), "replan_every must be an integer >= 1"),
                                         (dict(replan_every=300), "replan_every must be below the horizon")])
def test_replan_every_is_validated(kw, needle):
    with pytest.raises(ValueError, match=needle):
        validate_factory(DDPFactory(**kw))
