"""The simulated ICRA 2025 hardware stage (ddp_runtime/realaigym/hardware.py): its reset schedule,
forced resets, safety stop, PID resets, score, the noise / delay estimator, the CLI."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from paced_controllers import SlowPaced

from ddp_runtime.realaigym import hardware as H
from ddp_runtime.realaigym import scoring
from ddp_runtime.realaigym.simulate import ZeroController

ROOT = Path(__file__).resolve().parents[1]
QUIET = H.HardwareOptions(vel_noise=0.0, delay_s=0.0, pos_quantum=0.0)


def _cli(*args):
    """One realaigym command in a subprocess (what a user runs)."""
    return subprocess.run([sys.executable, "-m", "ddp_runtime", "realaigym", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def _cli_in_process(capsys, *args) -> tuple[int, str]:
    """The same command in this process (no interpreter start): its exit code and stderr."""
    from ddp_runtime.realaigym.cli import main
    try:
        code = main(["realaigym", *args])
    except SystemExit as exc:  # argparse's errors
        code = exc.code
    return code, capsys.readouterr().err


class _Spinner:
    """Full torque on the actuated joint until told to stop (a scripted limit violator)."""

    def __init__(self, joint: int, until: float = math.inf):
        self.joint, self.until = joint, until
        self.calls = []

    def reset(self):
        self.calls = []

    def control(self, t, x):
        self.calls.append(t)
        u = np.zeros(2)
        u[self.joint] = 6.0 if t < self.until else 0.0
        return u


def test_reset_schedule_is_the_benchmarks_and_seeded():
    p = H.hardware_params()
    r = H.HardwareResets.draw((0, H.SEED_CODE, 0), p)
    times = r.reset_times
    assert len(times) == 11 and times[-1] == math.inf
    nominal = np.linspace(60 / 11, 60 - 60 / 11, 10)
    assert np.all(np.abs(np.array(times[:-1]) - nominal) <= 1.0)
    assert len(r.goals) == 101 and all(-math.pi <= g <= math.pi for goal in r.goals for g in goal)
    again = H.HardwareResets.draw((0, H.SEED_CODE, 0), p)
    other = H.HardwareResets.draw((1, H.SEED_CODE, 0), p)
    assert again.reset_times == times and again.goals == r.goals and other.reset_times != times


def test_forced_reset_is_inserted_and_later_resets_move_back():
    p = H.hardware_params()
    r = H.HardwareResets([5.0, 10.0, math.inf], [(0.1, 0.2), (0.3, 0.4), (0.5, 0.6)], p)
    inner = ZeroController()
    ok = (0.0, 0.0, 0.0, 0.0)
    t = 0.0
    for _ in range(500):  # 1 s of normal readings
        r.control(t, ok, inner)
        t = round(t + 0.002, 9)
    u, in_reset = r.control(t, (0.0, 0.0, 21.0, 0.0), inner)  # speed limit violated at t = 1.0
    assert in_reset and r.log[0]["forced"] and r.log[0]["goal"] == [0.1, 0.2]
    assert r.reset_times == [1.0, 6.0, 11.0, math.inf]  # inserted; the rest moved back by t (the first reset)
    # the reset lasts > 1 s and until 10 readings without a violation
    for k in range(700):
        t = round(t + 0.002, 9)
        y = (0.0, 0.0, 21.0, 0.0) if k < 600 else ok
        u, in_reset = r.control(t, y, inner)
        if not in_reset:
            break
    assert not in_reset and r.log[0]["t_end"] == pytest.approx(1.0 + 0.002 * 610)  # the 10th clean reading (its own included)
    assert r.forced == 1 and r.counter == 1
    # a violation later: moved back by the time since the previous reset's scheduled start
    u, in_reset = r.control(3.0, (3.6 * math.pi, 0.0, 0.0, 0.0), inner)
    assert in_reset and r.reset_times == [1.0, 3.0, 8.0, 13.0, math.inf] and r.log[1]["goal"] == [0.3, 0.4]


def test_scripted_speed_violation_forces_an_extra_reset_in_an_episode():
    o = H.HardwareOptions(t_final=8.0, n_resets=1)
    ctl = _Spinner(joint=0)
    ep = H.run_hardware_episode(ctl, "pendubot", 3, o)
    forced = [r for r in ep.resets if r["forced"]]
    assert ep.forced_resets == len(forced) >= 1 and ep.error is None
    first = forced[0]
    assert max(abs(first["reading"][2]), abs(first["reading"][3])) > H.VEL_LIMIT
    # the controller is not called during a reset, and the reading at the start is the first above 20 rad/s
    i = int(np.searchsorted(ep.T, first["t_start"]))
    assert ep.in_reset[i] and not ep.in_reset[i - 1]
    assert np.all(np.abs(ep.Y[:i, 2:]) <= H.VEL_LIMIT) and np.abs(ep.Y[i, 2:]).max() > H.VEL_LIMIT
    called = set(np.round(ctl.calls, 6))
    assert not any(round(t, 6) in called for t in ep.T[ep.in_reset])
    # the scheduled reset was moved back by the forced one
    drawn = H.HardwareResets.draw((3, H.SEED_CODE, 0), H.hardware_params(), 8.0, 1).reset_times[0]
    scheduled = [r for r in ep.resets if not r["forced"]]
    assert not scheduled or scheduled[0]["t_start"] > drawn


@pytest.mark.parametrize("x0, why", [((0.0, 0.0, 30.0, 0.0), "speed"), ((4 * math.pi + 0.1, 0.0, 0.0, 0.0), "position")])
def test_safety_stop_ends_the_run_and_drops_the_reading(x0, why):
    ep = H.run_hardware_episode(ZeroController(), "acrobot", 0, QUIET, x0=x0)
    assert ep.safety_stop is not None and ep.error is None
    assert len(ep.T) == 1 and ep.safety_stop["t"] == pytest.approx(0.002)  # the first new reading stops it
    y = ep.safety_stop["reading"]
    assert (abs(y[2]) > H.SAFETY_VEL) if why == "speed" else (abs(y[0]) > H.SAFETY_POS)
    sc = scoring.hardware_score(ep.T, ep.Y, H.hardware_params())
    assert sc["uptime"] == 0.0 and sc["score"] == 0.0


def test_between_the_limits_a_forced_reset_not_a_stop():
    ep = H.run_hardware_episode(ZeroController(), "pendubot", 0, H.HardwareOptions(vel_noise=0.0, delay_s=0.0,
                                                                                  t_final=2.0, n_resets=0),
                                x0=(0.0, 0.0, 22.0, 0.0))
    assert ep.safety_stop is None and ep.forced_resets == 1 and ep.resets[0]["t_start"] == 0.0
    assert np.abs(ep.X[-1, 2:]).max() < H.VEL_LIMIT


@pytest.mark.parametrize("goal", [(1.0, -0.5), (-2.5, 2.0)])
def test_pid_reset_reaches_its_target(goal):
    """The PID with gravity compensation on the robot with friction: within the Coulomb band
    (cf / kp = 0.08, 0.06 rad) after 3 s, near it after the benchmark's 1 s."""
    for length, tol, vtol in ((3.0, 0.09, 0.05), (1.0, 0.3, 0.5)):
        r = H.HardwareResets([0.0, math.inf], [goal], H.hardware_params(), reset_length=length)
        o = H.HardwareOptions(vel_noise=0.0, delay_s=0.0, t_final=length + 0.1, n_resets=0)
        ep = H.run_hardware_episode(ZeroController(), "pendubot", 0, o, resets=r)
        i = int(np.searchsorted(ep.T, r.log[0]["t_end"])) - 1  # the last row of the reset
        assert ep.in_reset[i] and not ep.in_reset[i + 1]
        assert np.all(np.abs(ep.X[i, :2] - np.array(goal)) < tol), (length, ep.X[i])
        assert np.all(np.abs(ep.X[i, 2:]) < vtol), (length, ep.X[i])


def test_pid_terms():
    r = H.HardwareResets([0.0, math.inf], [(3.0, 0.0)], H.hardware_params())
    r.goal = (3.0, 0.0)
    u1 = r.pid((0.0, 0.0, 0.0, 0.0))
    G = r._plant.gravity(0.0, 0.0)
    assert u1 == pytest.approx((min(H.KP * 3.0, H.P_LIMIT) - G[0], -G[1]))  # the position term clipped to 3
    r.pid((0.0, 0.0, 0.0, 0.0))
    u3 = r.pid((0.001, 0.0, 0.0, 0.0))  # D from the third error on, over the PID's own dt 0.001 s
    G3 = r._plant.gravity(0.001, 0.0)
    assert u3[0] == pytest.approx(H.P_LIMIT + H.KD * (-0.001) / H.PID_DT - G3[0])


def test_score_of_a_synthetic_trajectory():
    p = H.hardware_params()
    T = np.arange(30000) * 0.002
    Y = np.zeros((len(T), 4))
    up = ((T >= 10.0) & (T < 20.0)) | ((T >= 30.0) & (T < 30.4)) | ((T >= 30.6) & (T < 35.6))
    Y[up, 0] = math.pi
    sc = scoring.hardware_score(T, Y, p)
    # each up row counts its step from the previous row (7700 rows of 2 ms)
    assert sc["uptime"] == pytest.approx(15.4, abs=1e-9)
    assert sc["score"] == pytest.approx(15.4 / 60.0)
    assert sc["n_swingups"] == 2  # the third rising edge is within 1 s of the second counted one
    # a run stopped early: the rest counts as down, still over 60 s
    half = T < 30.0
    assert scoring.hardware_score(T[half], Y[half], p)["score"] == pytest.approx(10.0 / 60.0)
    assert scoring.hardware_score(T[:0], Y[:0], p) == {"uptime": 0.0, "score": 0.0, "n_swingups": 0}


def test_measurement_noise_delay_and_quantum_are_seeded():
    o = H.HardwareOptions(t_final=0.5, n_resets=0, vel_noise=0.05, delay_s=0.01)
    a = H.run_hardware_episode(_Spinner(0), "pendubot", 0, o)
    b = H.run_hardware_episode(_Spinner(0), "pendubot", 0, o)
    c = H.run_hardware_episode(_Spinner(0), "pendubot", 1, o)
    assert np.array_equal(a.Y, b.Y) and not np.array_equal(a.Y, c.Y)
    d = o.delay_substeps() // o.substeps  # 5 calls of 2 ms
    assert np.all(a.Y[:d + 1, :2] == 0.0)  # the initial state until the delay has passed
    # positions are the true ones 10 ms before, quantised
    assert np.allclose(a.Y[d + 1:, :2], a.X[1:len(a.T) - d, :2], atol=H.POS_QUANTUM / 2 + 1e-12)
    assert np.allclose(a.Y[:, :2] / H.POS_QUANTUM, np.round(a.Y[:, :2] / H.POS_QUANTUM))
    r = a.Y[d + 1:, 2:] - a.X[1:len(a.T) - d, 2:]
    assert 0.04 < r.std() < 0.06


def test_estimator_recovers_a_known_delay_and_noise(tmp_path):
    from ddp_runtime.io import write_csv
    from ddp_runtime.realaigym.hw_estimate import estimate, load_real_csv

    class Chirp:
        def reset(self):
            pass

        def control(self, t, x):
            return np.array([2.0 * math.sin(2 * math.pi * (0.5 + 0.4 * t) * t) - 1.0 * x[2], 0.0])

    o = H.HardwareOptions(t_final=6.0, n_resets=0, vel_noise=0.05, delay_s=0.008)
    ep = H.run_hardware_episode(Chirp(), "pendubot", 0, o)
    path = tmp_path / "run.csv"
    write_csv(path, ["time", "pos_meas1", "pos_meas2", "vel_meas1", "vel_meas2", "tau_con1", "tau_con2"],
              np.column_stack([ep.T, ep.Y, ep.U]))
    est = estimate(load_real_csv(path), "pendubot")
    assert est["delay_s"] == pytest.approx(0.008, abs=0.001)
    assert all(0.035 < s < 0.07 for s in est["vel_noise"])
    assert est["pos_quantum"] == pytest.approx(H.POS_QUANTUM, rel=1e-6)
    with pytest.raises(ValueError, match="missing column"):
        bad = tmp_path / "bad.csv"
        bad.write_text("time,x\n0,1\n")
        load_real_csv(bad)


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"^substeps must be an integer >= 1, got 0$"):
        H.HardwareOptions(substeps=0)
    with pytest.raises(ValueError, match=r"^delay_s must be a number >= 0, got -1$"):
        H.HardwareOptions(delay_s=-1)
    with pytest.raises(ValueError, match=r"^unknown robot 'crane'"):
        H.run_hardware_episode(ZeroController(), "crane")
    with pytest.raises(ValueError, match=r"^seed must be an integer >= 0"):
        H.run_hardware_episode(ZeroController(), "pendubot", -1)
    out = str(tmp_path / "o")
    for args, msg in (
            (["hardware", "--robot", "pendubot", "--out", out, "--seeds", "3-1"], "argument --seeds: expected non-negative"),
            (["hardware", "--robot", "pendubot", "--out", out, "--seeds", "a"], "argument --seeds: expected seeds"),
            (["hardware", "--robot", "pendubot", "--out", out, "--hw-delay", "-1"], "argument --hw-delay"),
            (["hardware", "--robot", "pendubot", "--out", out, "--tests", "model"], "--tests: only with the robustness"),
            (["performance", "--robot", "pendubot", "--out", out, "--seeds", "0-1"], "--seeds: only with the hardware"),
    ):
        code, err = _cli_in_process(capsys, *args, "--no-progress", "--controller", "zero")
        assert code == 2, (args, err)
        assert "Traceback" not in err and msg in err.strip().splitlines()[-1], (args, err)
    r = _cli("hardware", "--robot", "pendubot", "--out", out, "--seeds", "3-1")  # as a user runs it
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--seeds" in r.stderr.strip().splitlines()[-1]


@pytest.mark.slow  # two hardware episodes on the campaign runner (5 s)
def test_cli_hardware_seeds_on_the_campaign_runner(tmp_path, capsys):
    from ddp_runtime.results import HardwareScore, load_score
    out = tmp_path / "hw"
    args = ("hardware", "--robot", "acrobot", "--controller", "zero", "--seeds", "0-1", "--out", str(out), "--no-progress")
    code, err = _cli_in_process(capsys, *args)
    assert code == 0, err
    s = load_score(json.loads((out / "scores.json").read_text()))
    assert isinstance(s, HardwareScore) and s.seeds == (0, 1) and s.score == 0.0 and s.mean_score == 0.0
    assert [d["seed"] for d in s.per_seed] == [0, 1] and all(len(d["resets"]) >= 10 for d in s.per_seed)
    assert (out / "figure.png").stat().st_size > 0 and (out / "trajectories" / "trajectory_seed1.csv").exists()
    assert "SIMULATED" in (out / "comparison.md").read_text()
    assert HardwareScore.from_json(s.to_json()) == s
    # the same command resumes: nothing runs again
    lines = (out / "runs.jsonl").read_text().splitlines()
    code, err = _cli_in_process(capsys, *args)
    assert code == 0 and (out / "runs.jsonl").read_text().splitlines() == lines


def test_ddp_entry_short_hardware_episode():
    """The DDP entry (default preset, a fixed 2 ms latency: reproducible) over 4 s with one reset."""
    from ddp_runtime.realaigym.presets import load_preset, with_overrides
    f = with_overrides(load_preset("tuned", "pendubot"), latency=0.002)
    w0 = time.perf_counter()
    ep = H.run_hardware_episode(f(), "pendubot", 0, H.HardwareOptions(t_final=4.0, n_resets=1))
    wall = time.perf_counter() - w0
    assert ep.error is None and ep.safety_stop is None and len(ep.T) == 2000
    assert len(ep.resets) >= 1 and not ep.resets[0]["forced"]
    assert ep.extra["calls"]["latency_periods"]["n"] > 0
    assert np.all(np.abs(ep.U[~ep.in_reset, 1]) <= H.PASSIVE_LIMIT)  # the pendubot's passive elbow
    sc = scoring.hardware_score(ep.T, ep.Y, H.hardware_params(), 4.0)
    assert 0.0 <= sc["score"] <= 1.0
    assert wall < 120.0


def test_a_paced_hardware_run_skips_the_periods_a_call_overran():
    """The hardware loop in real time: a call that overruns its 2 ms period makes the periods it
    overran pass without a call (no row: the run's T has a gap there, which the uptime's DT counts),
    the torque sent last held; no reset in these 0.2 s."""
    ctl = SlowPaced()
    w0 = time.perf_counter()
    ep = H.run_hardware_episode(ctl, "pendubot", 0, H.HardwareOptions(t_final=0.2, n_resets=0))
    assert time.perf_counter() - w0 >= 0.2 - 0.002 and ep.error is None
    missed = ep.extra["missed_periods"]
    assert missed >= 9 and len(ep.T) == len(ctl.calls) and len(ep.T) + missed == 100
    gaps = np.round(np.diff(ep.T) / 0.002).astype(int)
    assert gaps.min() >= 1 and (gaps - 1).sum() == missed - (100 - round(ep.T[-1] / 0.002) - 1)
    assert np.allclose(ep.T, np.round(np.array(ctl.calls), 12))


class _Failing:
    """An entry that raises at its call at t >= t_fail, or answers with three torques (wrong size)."""

    def __init__(self, t_fail: float, wrong_size: bool = False):
        self.t_fail, self.wrong_size = t_fail, wrong_size

    def reset(self) -> None:
        pass

    def control(self, t, x):
        if t >= self.t_fail - 1e-12:
            if self.wrong_size:
                return np.zeros(3)
            raise RuntimeError("boom")
        return np.zeros(2)


@pytest.mark.parametrize("wrong_size", [False, True])
def test_a_failing_entry_ends_its_run_with_the_error_not_the_campaign(wrong_size):
    """simulate.run_episode and hardware.run_hardware_episode (closed_loop.timed_call): an entry that
    raises, or answers with a control of another size, ends its episode early with the error
    "controller raised <type>: ..."; the rows before it are kept."""
    from ddp_runtime.realaigym.simulate import run_episode
    ep = run_episode(_Failing(0.1, wrong_size), t_final=0.5)
    kind = "ValueError" if wrong_size else "RuntimeError: boom"
    assert ep.error is not None and ep.error.startswith(f"controller raised {kind}"), ep.error
    assert 0 < len(ep.U) < 250
    hw = H.run_hardware_episode(_Failing(0.0, wrong_size), "pendubot", 0, H.HardwareOptions(t_final=1.5, n_resets=1))
    assert hw.error is not None and hw.error.startswith(f"controller raised {kind}"), hw.error
    assert len(hw.T) < 750 and hw.safety_stop is None  # (ended early)
