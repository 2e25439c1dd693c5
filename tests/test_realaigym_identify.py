"""Online identification in the RealAIGym entry (issue 22, item 3): the preset keys identify_*
(ddp_controller.DDPFactory), model_estimation.PeriodModelEstimator in the entry's estimator chain,
the identified parameters adopted by the plans and the velocity observer."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.estimators import EstimatorChain, VelocityObserver
from ddp_runtime.model_estimation import PeriodModelEstimator
from ddp_runtime.realaigym.ddp_controller import DDPFactory, validate_factory
from ddp_runtime.realaigym.params import leaderboard_params
from ddp_runtime.realaigym.presets import PresetError, load_preset
from ddp_runtime.realaigym.simulate import run_episode


def _b1(params) -> float:
    """b1 of the model's Params (identified) or of the nominal PhysicalParams."""
    from ddp_runtime.types import Params
    return params["b1"] if isinstance(params, Params) else params.b1


def test_entry_identifies_damping_and_plans_with_it():
    """A short acrobot episode on a plant with b1 = 0.06 (the entry's model: 0): the estimate moves to it,
    and the MPC and the velocity observer adopt it; the next episode starts from the nominal again."""
    f = replace(load_preset("identify", "acrobot"), identify_params=("b1",))
    c = f()
    chain = c.estimator
    assert isinstance(chain, EstimatorChain)
    kinds = [type(p) for p in chain.parts]
    assert PeriodModelEstimator in kinds and kinds[-1] is VelocityObserver  # the observer still runs, last
    plant = replace(leaderboard_params("acrobot"), b1=0.06)
    ep = run_episode(c, plant, t_final=1.0, robot="acrobot")
    assert ep.error is None
    ekf = next(p for p in chain.parts if isinstance(p, PeriodModelEstimator)).ekf
    b1 = float(ekf.theta[0])
    assert abs(b1 - 0.06) < 0.25 * 0.06, b1
    assert ekf.updates  # adopted during the episode
    assert c.rhc.problem.params["b1"] == pytest.approx(ekf.updates[-1][1][0])
    obs = chain.parts[-1]
    assert obs.params["b1"] == pytest.approx(ekf.updates[-1][1][0])
    c.reset()
    assert _b1(c.rhc.problem.params) == 0.0 and _b1(obs.params) == 0.0


def test_identify_filter_replaces_the_observer():
    f = replace(load_preset("identify", "pendubot"), identify_filter=True)
    kinds = [type(p) for p in f().estimator.parts]
    assert VelocityObserver not in kinds and kinds[-1] is PeriodModelEstimator


@pytest.mark.parametrize("kw, needle", [
    ({"identify_params": ("cf1",)}, "identify_params: unknown or fixed parameter 'cf1'; identifiable: g, m1"),
    ({"identify_params": ("b1", "b1")}, "identify_params must be a list of distinct parameter names"),
    ({"identify_params": ("b1",), "identify_update_every": 0}, "identify_update_every must be an integer >= 1"),
    ({"identify_params": ("b1",), "identify_meas_std": (1.0, 2.0)}, "identify_meas_std must be a list of 4 numbers"),
    ({"identify_params": ("b1",), "identify_gate_restore": True}, "identify_gate_restore needs identify_gate > 0"),
    ({"identify_gate": 0.01, "identify_gate_restore": "yes"}, "identify_gate_restore must be true or false"),
])
def test_bad_identification_keys_are_one_line_value_errors(kw, needle):
    with pytest.raises(ValueError) as e:
        validate_factory(DDPFactory(robot="acrobot", **kw))
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_bad_identification_key_in_a_preset_file(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('[x.acrobot]\nidentify_params = ["zz"]\n')
    with pytest.raises(PresetError) as e:
        load_preset("x", "acrobot", path=p)
    assert str(e.value).startswith("p.toml: preset x.acrobot: identify_params: unknown or fixed parameter 'zz'") \
        or "identify_params: unknown or fixed parameter 'zz'" in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("robot", ("pendubot", "acrobot"))
def test_identify_preset_is_tuned_plus_identification(robot):
    t, i = load_preset("tuned", robot), load_preset("identify", robot)
    assert i.identify_params and not i.identify_filter and i.identify_bound > 0
    off = {k: getattr(DDPFactory(), k) for k in ("identify_params", "identify_meas_std", "identify_bound",
                                                  "identify_gate", "identify_gate_restore")}
    assert replace(i, **off) == t  # everything else as tuned


@pytest.mark.slow
def test_the_gate_hands_out_the_nominal_model_while_the_innovations_are_inconsistent():
    """identify_gate: on a plant the entry's model explains (b1 = 0.06, its rigid model can be that)
    the estimate is adopted; on one it cannot (Coulomb friction 0.2 N m on the passive joint, which
    the rigid models fix at 0: its innovations fail the NIS gate) the plans get the nominal model
    back (the estimator counts it) while the filter keeps estimating."""
    from ddp_runtime.realaigym.ddp_controller import CALL_DT
    f = replace(load_preset("identify", "acrobot"), identify_params=("b1",), identify_gate_window=100)
    assert f.identify_gate == 0.01  # the acrobot's identify preset
    c = f()
    gate = next(p for p in c.estimator.parts if isinstance(p, PeriodModelEstimator))
    assert gate.gate == 0.01
    ep = run_episode(c, replace(leaderboard_params("acrobot"), b1=0.06), t_final=1.0, robot="acrobot")
    assert ep.error is None and gate.gated == 0 and _b1(c.rhc.problem.params) > 0.03
    c.reset()
    assert gate.gated == 0 and gate.failed_fraction == 0.0
    ep = run_episode(c, replace(leaderboard_params("acrobot"), cf2=0.2), t_final=1.0, robot="acrobot")
    assert ep.error is None and gate.gated > 0
    assert gate.failed_fraction > 0.01
    assert _b1(c.rhc.problem.params) == 0.0  # the nominal model, while the estimate is not
    assert gate.ekf.theta[0] != 0.0 and CALL_DT == 0.002
    with pytest.raises(ValueError, match="gate must be a fraction in"):
        PeriodModelEstimator(gate.ekf.model, gate.ekf.nominal_params, CALL_DT, gate.ekf.options, gate=2.0)
