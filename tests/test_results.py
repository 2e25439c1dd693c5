"""Typed results (issue 23, item 2; ddp_runtime.results): a run summary, a campaign result and the
benchmark scores round-trip exactly through to_json / from_json, the files keep today's keys
(plus "schema_version") and the same numbers, and a wrong version or a missing key is refused
with a one-line message."""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import pytest

from ddp_runtime.arm.faults import FaultConfig
from ddp_runtime.experiments import make_config, run_swingup, save_run
from ddp_runtime.results import (CampaignResult, CampaignRun, GlobalScore, PerformanceScore, RobustnessScore,
                                 RunSummary, load_score)
from ddp_runtime.types import InputMode, Setting

SHORT = dict(duration=0.3, first_iterations=20, step_iterations=2)

#: the keys of summary.json before the typed results (read from experiments.summarize / run_swingup
#: as they were): every run has these ...
SUMMARY_KEYS = (
    "model", "robot", "method", "setting", "controller_integrator", "plant", "success", "t_upright", "final_error",
    "final_q_error", "final_qd_error", "max_abs_u", "bound_violations", "constrained", "x_min", "x_max",
    "max_state_violation", "steps", "sim_s", "wall_s", "realtime_factor", "first_solve_s", "first_solve_iterations",
    "first_solve_stop", "fallbacks", "nonfinite_controls", "step_ms", "iterations_per_step", "weights", "u_max",
    "u_min", "horizon", "dt", "duration", "first_iterations", "step_iterations", "second_order", "backend",
    "control_dt", "replan_every", "plan_interpolation", "replans", "friction_step", "policy_us", "latency", "planner",
    "calls", "max_plan_violation", "infeasible_solves", "hold_steps", "warm_start_rescues", "estimation")
#: ... and these in the runs that have them: the arm (height_rule), faults, state bounds (state_violation),
#: control_dt < dt (plan_gap), the thread planner (late_periods), a run stopped early (error)
CONDITIONAL_KEYS = ("height_rule", "faults", "state_violation", "plan_gap", "late_periods", "error")
NESTED_KEYS = {"step_ms": {"mean", "p50", "p95", "p99", "max"}, "policy_us": {"mean", "p50", "p95", "p99", "max"},
               "iterations_per_step": {"mean", "max"}, "weights": {"P", "R", "P_N"},
               "height_rule": {"success", "t_swingup", "line_m"},
               "plan_gap": {"mean", "p95", "max", "norm_mean", "norm_p95", "norm_max"}}


@pytest.fixture(scope="module")
def arm_run():
    """The pendubot under faults with state bounds and control_dt < dt: every conditional part but
    the thread planner's and an early stop's."""
    cfg = make_config("pendubot", "boxqp", control_dt=0.005, constraints={"qd_max": 8.0}, **SHORT)
    faults = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2).realize(7, "pendubot", cfg.period,
                                                                            cfg.control_steps, cfg.plant.params)
    return run_swingup(cfg, faults=faults)


@pytest.fixture(scope="module")
def cart_run():
    return run_swingup(make_config("cartpole", "clamp", **SHORT))


def test_run_summary_is_typed(arm_run):
    s = arm_run.summary
    assert isinstance(s, RunSummary)
    assert s.method is InputMode.BOXQP and s.setting is Setting.REALISTIC
    assert s.step_ms.p50 is None or s.step_ms.p50 > 0
    assert s.height_rule is not None and s.height_rule.line_m > 0
    assert s.plan_gap is not None and s.plan_gap.norm_max >= 0
    assert s.x_min[0] == float("-inf") and s.x_min[2] == -8.0  # in memory a number; "-inf" in the file
    with pytest.raises(AttributeError):
        s.success = True  # frozen


@pytest.mark.parametrize("which", ["arm_run", "cart_run"])
def test_run_summary_round_trips_and_the_file_is_its_json(which, request, tmp_path):
    res = request.getfixturevalue(which)
    s = res.summary
    d = s.to_json()
    assert d["schema_version"] == RunSummary.SCHEMA_VERSION == 1
    assert RunSummary.from_json(d) == s
    assert RunSummary.from_json(json.loads(json.dumps(d))) == s
    save_run(res, tmp_path, figures=False)
    text = (tmp_path / "summary.json").read_text()
    assert json.loads(text) == json.loads(json.dumps(d))  # the same keys, in order, and the same floats
    assert list(json.loads(text)) == list(d)
    assert RunSummary.from_json(json.loads(text)) == s


#: keys added to summary.json after the keys above were frozen (docs/result_files.md lists them):
#: the globalised start's record (always), any model's estimation and inequalities (when used)
ADDED_KEYS = ("stationary_restarts", "stationary", "model_estimation", "model_constraints", "pumped_replans")


def test_summary_keys_are_todays_plus_the_schema_version(arm_run, cart_run):
    for res in (arm_run, cart_run):
        d = res.summary.to_json()
        assert set(d) >= set(SUMMARY_KEYS), sorted(set(SUMMARY_KEYS) - set(d))
        assert set(d) - set(SUMMARY_KEYS) <= {"schema_version", *CONDITIONAL_KEYS, *ADDED_KEYS}
        for key, sub in NESTED_KEYS.items():
            if key in d:
                assert set(d[key]) == sub, key
    arm = arm_run.summary.to_json()
    assert {"height_rule", "faults", "state_violation", "plan_gap"} <= set(arm)
    assert not set(CONDITIONAL_KEYS) & set(cart_run.summary.to_json())
    assert arm["x_min"][:2] == ["-inf", "-inf"]  # JSON has no infinity: the strings, as before


def test_an_old_summary_without_the_version_reads_as_version_0(cart_run):
    d = cart_run.summary.to_json()
    del d["schema_version"]
    assert RunSummary.from_json(d) == cart_run.summary


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(schema_version=99), "RunSummary: unknown schema_version 99"),
    (lambda d: d.pop("success"), "RunSummary: missing key 'success'"),
    (lambda d: d["step_ms"].pop("p50"), "RunSummary.step_ms: missing key 'p50'"),
    (lambda d: d.update(surprise=1), "RunSummary: unknown key 'surprise'"),
    (lambda d: d.update(method="pid"), "RunSummary.method: unknown value 'pid'"),
    (lambda d: d.update(steps="many"), "RunSummary.steps: expected an integer"),
])
def test_a_bad_summary_is_refused_in_one_line(cart_run, edit, message):
    d = json.loads(json.dumps(cart_run.summary.to_json()))
    edit(d)
    with pytest.raises(ValueError) as exc:
        RunSummary.from_json(d)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


# -- a campaign ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def campaign_result(tmp_path_factory):
    from ddp_runtime.robustness import campaign
    out = tmp_path_factory.mktemp("campaign")
    with ThreadPoolExecutor(max_workers=1) as ex:
        rep = campaign("pendubot", "boxqp", 2, FaultConfig(q_noise=1e-3, qd_noise=1e-2), seed=5, executor=ex,
                       overrides=dict(duration=0.1, first_iterations=5, step_iterations=1), progress=False,
                       out=out, figures=False)
    return rep, json.loads((out / "robustness.json").read_text())


def test_campaign_result_round_trips(campaign_result):
    rep, on_disk = campaign_result
    assert isinstance(rep, CampaignResult) and all(isinstance(r, CampaignRun) for r in rep.per_run)
    assert rep.runs == 2 == len(rep.per_run) and rep.height_rule is not None
    assert CampaignResult.from_json(rep.to_json()) == rep
    assert CampaignResult.from_json(on_disk) == rep
    assert on_disk == json.loads(json.dumps(rep.to_json()))
    keys = ["schema_version", "robot", "method", "setting", "seed", "seed_derivation", "faults", "config", "runs",
            "successes", "success_rate", "success_rate_ci95", "errors", "bound_violations", "nonfinite_controls",
            "fallbacks", "runs_with_fallbacks", "max_abs_u", "t_upright", "height_rule", "final_q_error",
            "final_qd_error", "timing", "per_run"]
    assert list(on_disk) == keys
    assert list(on_disk["per_run"][0]) == ["seed", "success", "t_upright", "final_q_error", "final_qd_error",
                                           "max_abs_u", "bound_violations", "nonfinite_controls", "fallbacks",
                                           "steps", "error", "step_ms", "wall_s", "faults", "calls", "height_rule"]


def test_a_bad_campaign_result_is_refused_in_one_line(campaign_result):
    _, on_disk = campaign_result
    for edit, message in ((lambda d: d.update(schema_version="1"), "CampaignResult: unknown schema_version '1'"),
                          (lambda d: d["per_run"][1].pop("seed"), "CampaignResult.per_run[1]: missing key 'seed'")):
        d = json.loads(json.dumps(on_disk))
        edit(d)
        with pytest.raises(ValueError) as exc:
            CampaignResult.from_json(d)
        assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


# -- benchmark scores ----------------------------------------------------------------------------
def _realaigym(*argv):
    from ddp_runtime.realaigym.cli import main
    assert main(["realaigym", *argv, "--controller", "zero", "--no-progress"]) == 0


def test_performance_score_round_trips(tmp_path):
    _realaigym("performance", "--robot", "pendubot", "--out", str(tmp_path))
    d = json.loads((tmp_path / "scores.json").read_text())
    s = load_score(d)
    assert isinstance(s, PerformanceScore) and s.score == 0.0 and s.criteria.success is False
    assert set(s.terms) == {"swingup_time", "energy", "torque_cost", "torque_smoothness", "velocity_cost"}
    assert PerformanceScore.from_json(s.to_json()) == s and s.to_json() == d
    assert list(d)[:2] == ["schema_version", "robot"] and list(d)[-7:] == ["score", "success", "error", "calls",
                                                                         "criteria", "terms", "max_abs_qd"]
    with pytest.raises(ValueError, match=r"^PerformanceScore\.criteria: missing key 'energy'$"):
        d["criteria"].pop("energy")
        PerformanceScore.from_json(d)


def test_robustness_score_round_trips(tmp_path):
    _realaigym("robustness", "--robot", "acrobot", "--tests", "response", "--out", str(tmp_path))
    d = json.loads((tmp_path / "scores.json").read_text())
    s = load_score(d)
    assert isinstance(s, RobustnessScore) and s.complete is False and s.overall is None
    assert s.tests == {"response": 0.0} and s.to_json() == d and RobustnessScore.from_json(s.to_json()) == s


def test_global_score_round_trips():
    base = dict(robot="pendubot", benchmark="global", seed=0, controller="zero", preset=None, preset_file=None,
                controller_config=None, workers=1, scheduler=None, tests_run=None, runs=1, campaign_wall_s=1.5,
                run_wall_s_sum=1.25, reference_source="x")
    s = GlobalScore(**base, score=0.1, success=True, error=None, calls=None, uptime_s=6.0,
                    resets=[{"t_start": 3.5, "goal": [0.1, -0.2], "t_end": 3.7}])
    assert load_score(s.to_json()) == s and s.resets[0]["goal"] == [0.1, -0.2]
    with pytest.raises(ValueError, match=r"^scores: unknown benchmark 'sprint'"):
        load_score(dict(s.to_json(), benchmark="sprint"))
    assert replace(s, score=0.2) != s
