"""The DDP entry's presets (ddp_runtime/realaigym/presets.toml): loading, validation, the command
line, and (slow) the tuned performance episodes against their recorded scores."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ddp_runtime.realaigym import campaigns as C
from ddp_runtime.realaigym.ddp_controller import DDPFactory, validate_factory
from ddp_runtime.realaigym.presets import PresetError, load_preset, preset_names

ROBOTS = ("pendubot", "acrobot")


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_presets_load_and_validate(robot):
    assert {"baseline", "tuned", "tuned_10ms"} <= set(preset_names())
    assert load_preset("baseline", robot) == DDPFactory(robot=robot)  # the entry as first measured
    t = load_preset("tuned", robot)
    validate_factory(t)
    assert t.robot == robot and t.ff_interp and t != DDPFactory(robot=robot)
    assert len(t.P) == 4 and len(t.R) == 1
    assert t.periodic_cost and t.dt == 0.004 and t.replan_every == 2 and t.delay_max_steps == 25
    old = load_preset("tuned_10ms", robot)  # the same weights with 10 ms knots, no periodic cost, no delay estimate
    assert (old.P, old.R, old.observer_gain) == (t.P, t.R, t.observer_gain) and old.dt == 0.01


@pytest.mark.parametrize("robot", ROBOTS)
def test_the_realtime_preset_ranks_its_restart_candidates_by_goal_time(robot, tmp_path):
    """realtime: 14 restart candidates beside the replans, solved by iLQR (ilqr_candidates), each taken
    when its rollout spends more knots above the benchmark's line (restart_candidate_rank goal_time);
    a bad rank is a one-line error."""
    from ddp_runtime.mpc import CandidateRank
    rt = load_preset("realtime", robot)
    assert rt.restart_candidates == 14 and rt.restart_candidates_beside and rt.ilqr_candidates
    assert rt().controller.mpc.options.ilqr_candidates
    assert CandidateRank(rt.restart_candidate_rank) is CandidateRank.GOAL_TIME
    assert rt().controller.mpc.options.restart_candidate_rank is CandidateRank.GOAL_TIME
    with pytest.raises(PresetError, match="restart_candidate_rank"):
        load_preset("x", robot, _write(tmp_path, f'[x.{robot}]\nrestart_candidate_rank = "soonest"\n'))


def _write(tmp_path, text):
    p = tmp_path / "p.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, needle", [
    ("[x.pendubot]\nR = [-1.0]\n", "R must be a list of 1 numbers (each > 0)"),
    ("[x.pendubot]\nP = [1.0, 2.0]\n", "P must be a list of 4 numbers"),
    ("[x.pendubot]\nP = [1.0, 2.0, 3.0, -4.0]\n", "P must be a list of 4 numbers (each >= 0)"),
    ("[x.pendubot]\nhorizon = 1\n", "replan_every must be below the horizon"),
    ("[x.pendubot]\nhorizon = 2.5\n", "horizon must be an integer"),
    ("[x.pendubot]\ndt = 0.005\n", "dt must be a multiple of the benchmark's 2 ms"),
    ("[x.pendubot]\nknot_dt = 0.004\n", "knot_dt is the old name of dt: write dt instead"),
    ("[x.pendubot]\nreplan_knots = 2\n", "replan_knots is the old name of replan_every: write replan_every instead"),
    ("[x.pendubot]\nbetween = \"sometimes\"\n", "unknown between 'sometimes'; choose from policy, hold"),
    ("[x.pendubot]\nobserver_gain = 1.5\n", "observer_gain must be a finite number >= 0 and <= 1, got 1.5"),
    ("[x.pendubot]\nff_interp = 1\n", "ff_interp must be true or false"),
    ("[x.pendubot]\nrewrap = -1.0\n", "rewrap must be a positive number (rad)"),
    ("[x.pendubot]\ndelay = 0.01\n", "unknown key 'delay'"),
    ("[x.pendubot]\ndelay_max_steps = -2\n", "delay_max_steps must be an integer >= 0"),
    ("[x.pendubot]\nreplan_every = 0\n", "replan_every must be an integer >= 1"),
    ("[x.pendubot]\nperiodic_cost = \"yes\"\n", "periodic_cost must be true or false"),
    ("[x.robot3]\n", "unknown robot table"),
    ("[x.acrobot]\n", "no table for robot 'pendubot'"),
    ("[x.pendubot\n", "not valid TOML"),
])
def test_bad_presets_are_one_line_errors(tmp_path, text, needle):
    path = _write(tmp_path, text)
    with pytest.raises(PresetError) as e:
        load_preset("x", "pendubot", path)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


def test_unknown_preset_name_and_missing_file(tmp_path):
    with pytest.raises(PresetError, match="unknown preset 'nope'.*tuned"):
        load_preset("nope", "pendubot")
    with pytest.raises(PresetError, match="cannot read presets file"):
        load_preset("tuned", "pendubot", tmp_path / "missing.toml")


def test_cli_bad_preset_is_one_line_and_writes_nothing(tmp_path):
    path = _write(tmp_path, "[x.pendubot]\nR = [0.0]\n")
    out = tmp_path / "out"
    for extra in (["--preset", "nope"], ["--preset", "x", "--preset-file", str(path)]):
        r = subprocess.run([sys.executable, "-m", "ddp_runtime", "realaigym", "performance", "--robot", "pendubot",
                            "--out", str(out), "--no-progress", *extra], capture_output=True, text=True)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("python -m ddp_runtime realaigym: error:")
        assert not out.exists()


# Recorded with `python -m ddp_runtime realaigym performance --robot R --out D` (preset tuned) on
# this machine (docs/realaigym.md). The episode is deterministic: same inputs, same operations.
RECORDED = {"pendubot": 0.6901692042267638, "acrobot": 0.6953712615640932}
# Tolerance: perturbing one component of the start state by +-1e-9 (far above the ~1e-16 relative
# round-off another BLAS / compiler could introduce per operation) moved the score by at most
# 7.7e-11 (pendubot) and 1.9e-11 (acrobot) (measured for this preset, docs/realaigym.md; the
# 10 ms-knot preset before it: 3.9e-10 and 6.6e-10); the test allows 10 times the larger.
SENSITIVITY = 7.7e-11


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOTS)
def test_tuned_performance_score_is_the_recorded_one(robot):
    f = load_preset("tuned", robot)
    r = C.run_job(C.Job(f, C.performance_specs(robot)[0]))
    assert r["success"]
    assert abs(r["score"] - RECORDED[robot]) <= 10 * SENSITIVITY, (r["score"], RECORDED[robot])


def test_cold_multistart_keeps_a_plan_where_plain_ddp_discards_it():
    # a state after a v3 reset (seed 0, reset 5 of the pendubot): plain DDP from zero controls ends
    # at mu_max, the base controller drops the plan and applies 0; the multistart keeps a finite plan
    import numpy as np
    x = np.array([2.92, -1.37, -8.35, -3.79])
    w = dict(P=(0.01, 0.01, 8e-3, 8e-3), R=(0.22,))  # the tuned pendubot's weights
    base = DDPFactory(robot="pendubot", **w)()
    base.reset()
    assert np.all(base.control(0.0, x) == 0.0) and base.rhc.plan is None
    ms = DDPFactory(robot="pendubot", cold_multistart=True, **w)()
    ms.reset()
    u = ms.control(0.0, x)
    assert ms.rhc.plan is not None and np.isfinite(ms.rhc.plan.X).all() and u[0] != 0.0


def test_ff_interp_blends_the_knot_controls():
    import numpy as np
    f = DDPFactory(robot="pendubot", ff_interp=True)
    c = f()
    c.reset()
    x = np.zeros(4)
    c.control(0.0, x)
    plan = c.plan
    u_mid = c.control(0.004, plan.X[0] * 0.6 + plan.X[1] * 0.4)[0]  # on the plan's line: feedback 0
    expect = np.clip(0.6 * plan.U[0, 0] + 0.4 * plan.U[1, 0], -6, 6)
    assert abs(u_mid - expect) <= 1e-12 * max(1.0, abs(expect))
