"""The RealAIGym re-implementation (ddp_runtime/realaigym) against the published trajectories,
and unit tests of its fault models, run lists, v3 resets, DDP entry and command line."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddp_runtime.realaigym import campaigns as C
from ddp_runtime.realaigym import scoring
from ddp_runtime.realaigym.global_v3 import GlobalResets
from ddp_runtime.realaigym.params import DESIGN_C1_MODEL_1_0, leaderboard_params
from ddp_runtime.realaigym.plant import Plant
from ddp_runtime.realaigym.simulate import (DT, Faults, Perturbation, ReplayController, ZeroController,
                                            random_perturbation, run_episode)

DATA = Path(__file__).parent / "data" / "realaigym"
EPS = np.finfo(float).eps


def load(robot):
    d = np.loadtxt(DATA / f"{robot}_v2_history_sac.csv", delimiter=",", skiprows=1)
    return d[:, 0], d[:, 1:5], d[:, 5:7]


# ---- plant and scoring against the published History SAC trajectories ------------------------

@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_plant_resimulates_published_rows(robot):
    """Each row from the previous one with that row's torque, one RK4 step of 2 ms.
    Tolerance: the benchmark inverts M with LAPACK, we in closed form; both round differently by a
    few ulp of the acceleration (|qdd| < 1e3 rad/s^2, ulp ~ 1e-13, times dt = 2e-3 -> ~1e-15) and
    the state itself carries a few ulp (|x| < 16, ulp ~ 3.6e-15): 1e-12 is a ~300x margin on
    that, and a wrong term of the dynamics (e.g. the Coriolis sign) gives >= 1e-6."""
    T, X, U = load(robot)
    assert len(T) == 5000
    pl = Plant(leaderboard_params(robot))
    err = np.array([np.subtract(pl.step(X[k], U[k], DT), X[k + 1]) for k in range(len(T) - 1)])
    assert np.abs(err).max() < 1e-12
    assert np.allclose(np.diff(T), DT, atol=1e-12)


def test_wrong_dynamics_is_detected():
    T, X, U = load("pendubot")
    bad = Plant(leaderboard_params("pendubot").with_(m2=0.6255677234174437 * (1 + 1e-6)))
    err = max(np.abs(np.subtract(bad.step(X[k], U[k], DT), X[k + 1])).max() for k in range(0, 4000, 50))
    assert err > 1e-9


def test_scores_of_published_trajectories():
    T, X, U = load("pendubot")
    c = scoring.performance_criteria(T, X, U, leaderboard_params("pendubot"))
    assert c["success"]
    assert round(c["swingup_time"], 3) == 1.152
    assert round(c["energy"], 3) == 7.674
    assert round(c["torque_cost"], 4) == 2.3595
    assert round(c["torque_smoothness"], 7) == 0.0071466
    assert round(c["velocity_cost"], 3) == 62.073
    assert round(scoring.performance_score(c), 4) == 0.6824
    T, X, U = load("acrobot")
    c = scoring.performance_criteria(T, X, U, leaderboard_params("acrobot"))
    assert round(c["swingup_time"], 3) == 1.000
    assert round(scoring.performance_score(c), 4) == 0.6553


def test_energy_uses_position_increments():
    T, X, U = load("pendubot")
    p = leaderboard_params("pendubot")
    c = scoring.performance_criteria(T, X, U, p)
    dq = np.diff(X[:, :2], axis=0)
    assert c["energy"] == pytest.approx(np.abs(dq * U[:-1]).sum(), rel=1e-12)
    assert abs(np.abs(X[:-1, 2:] * U[:-1]).sum() - c["energy"]) > 1.0  # the velocity reading is far off


def test_swingup_time_rules():
    p = leaderboard_params("pendubot")
    T = np.arange(10) * 1.0
    X = np.zeros((10, 4))
    X[4:, 0] = math.pi  # above from row 4 on
    assert scoring.swingup_time(T, X, p, t_final=9.0) == 4.0
    X[8, 0] = 0.0  # row N-2 below: never swung up
    assert scoring.swingup_time(T, X, p, t_final=9.0) == T[-1]
    X[8, 0], X[9, 0] = math.pi, 0.0  # the last row is not tested
    assert scoring.swingup_time(T, X, p, t_final=9.0) == 4.0
    c = scoring.performance_criteria(T, X, np.zeros((10, 2)), p, t_final=9.0)
    assert c["success"] and scoring.performance_score(c) > 0
    Xd = np.zeros((10, 4))
    cd = scoring.performance_criteria(T, Xd, np.zeros((10, 2)), p, t_final=9.0)
    assert not cd["success"] and scoring.performance_score(cd) == 0.0


def test_robust_success_wraps_angles():
    ok = scoring.robust_success
    assert ok([math.pi, 0, 0, 0])
    assert ok([3 * math.pi + 0.3, 2 * math.pi - 0.3, 0.9, -0.9])
    assert ok([-math.pi, 0, 0, 0])
    assert not ok([math.pi + 0.36, 0, 0, 0])
    assert not ok([math.pi, 0.36, 0, 0])
    assert not ok([math.pi, 0, 1.01, 0])
    assert not ok([math.nan, 0, 0, 0])


def test_plant_step_cost():
    pl = Plant(leaderboard_params("acrobot"))
    import time
    x = (0.1, 0.2, 0.0, 0.0)
    t0 = time.perf_counter()
    for _ in range(5000):
        x = pl.step(x, (0.0, 1.0), DT)
    assert time.perf_counter() - t0 < 1.0


def test_plant_matches_benchmark_formulas_with_friction_and_rotor():
    """The full model 1.0 (Ir, b, cf non-zero), written out directly from the benchmark's
    equations in matrix form with numpy.linalg.solve."""
    p = DESIGN_C1_MODEL_1_0
    pl = Plant(p)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q1, q2, qd1, qd2 = rng.uniform(-4, 4, 4)
        u = rng.uniform(-6, 6, 2)
        h = p.m2 * p.l1 * p.r2
        M = np.array([[p.I1 + p.I2 + p.m2 * p.l1 ** 2 + 2 * h * math.cos(q2) + p.gr ** 2 * p.Ir + p.Ir,
                       p.I2 + h * math.cos(q2) - p.gr * p.Ir],
                      [p.I2 + h * math.cos(q2) - p.gr * p.Ir, p.I2 + p.gr ** 2 * p.Ir]])
        Cm = np.array([[-2 * h * math.sin(q2) * qd2, -h * math.sin(q2) * qd2], [h * math.sin(q2) * qd1, 0.0]])
        G = np.array([-p.m1 * p.g * p.r1 * math.sin(q1) - p.m2 * p.g * (p.l1 * math.sin(q1) + p.r2 * math.sin(q1 + q2)),
                      -p.m2 * p.g * p.r2 * math.sin(q1 + q2)])
        F = np.array([p.b1 * qd1 + p.cf1 * math.atan(100 * qd1), p.b2 * qd2 + p.cf2 * math.atan(100 * qd2)])
        qdd = np.linalg.solve(M, u - Cm @ [qd1, qd2] + G - F)
        got = pl.rhs((q1, q2, qd1, qd2), u)
        assert np.allclose(got[2:], qdd, rtol=1e-12, atol=1e-11)


def test_project_model_equals_benchmark_plant():
    """The DDP entry's model (the project's generated RK4 with I_com = I_joint - m r^2) has the
    benchmark's continuous dynamics."""
    from ddp_runtime.model import load_model
    from ddp_runtime.realaigym.ddp_controller import project_params
    rng = np.random.default_rng(5)
    for robot, j in (("pendubot", 0), ("acrobot", 1)):
        p = leaderboard_params(robot)
        model = load_model(robot, "rk4", project_params(p), 0.01)
        pl = Plant(p)
        for _ in range(20):
            x = rng.uniform(-3, 3, 4)
            u = rng.uniform(-6, 6)
            uu = [0.0, 0.0]
            uu[j] = u
            assert np.allclose(model.continuous(x, [u]), pl.rhs(x, uu), rtol=1e-10, atol=1e-10)


# ---- fault models --------------------------------------------------------------------------------

class Recorder:
    """Records what it measures; plays a torque pattern on both joints."""

    def __init__(self, amp=2.0):
        self.amp = amp
        self.seen = []

    def reset(self):
        self.seen = []

    def control(self, t, x):
        self.seen.append(np.array(x))
        return np.array([self.amp * math.sin(7 * t), self.amp * math.cos(5 * t)])


def _short(faults=Faults(), robot="pendubot", t_final=1.0, controller=None, params=None):
    c = controller if controller is not None else Recorder()
    return run_episode(c, params, faults, t_final=t_final, robot=robot), c


def test_episode_layout_and_clip():
    ep, _ = _short(controller=ReplayController(np.array([[100.0, 3.0]] * 600)), t_final=1.0)
    assert len(ep.T) == 501 and len(ep.U) == 500 and ep.X.shape == (501, 4)
    assert np.all(ep.U[:, 0] == 6.0) and np.all(ep.U[:, 1] == 0.0)  # passive joint's limit is 0
    ep, _ = _short(controller=ReplayController(np.array([[-100.0, -100.0]] * 600)), robot="acrobot")
    assert np.all(ep.U[:, 0] == 0.0) and np.all(ep.U[:, 1] == -6.0)
    full = run_episode(ZeroController(), t_final=10.0)
    assert len(full.U) == 5000 and full.saved_rows()[0].shape == (5000,)


@pytest.mark.parametrize("d", [1, 3, 20])
def test_delay_returns_initial_state_until_elapsed(d):
    ep, c = _short(Faults(delay_steps=d))
    seen = np.array(c.seen)
    for k in range(len(seen)):
        np.testing.assert_array_equal(seen[k], ep.X[max(k - d, 0)])
    assert np.all(seen[: d + 1] == 0.0)
    assert np.any(seen[d + 2] != 0.0)


def test_delay_levels_are_whole_steps():
    specs = [s for s in C.robustness_specs("pendubot") if s.test == "delay"]
    assert [s.faults.delay_steps for s in specs] == list(range(21))


def test_response_one_is_identity_and_k_blends_applied():
    ep0, _ = _short()
    ep1, _ = _short(Faults(response=1.0))
    np.testing.assert_array_equal(ep0.X, ep1.X)
    np.testing.assert_array_equal(ep0.U[:, 0], np.clip(ep0.U_cmd[:, 0], -6, 6))
    k = 0.3
    ep, _ = _short(Faults(response=k))
    last = np.vstack([[0.0, 0.0], ep.U[:-1]])
    expect = np.clip(last + k * (ep.U_cmd - last), [-6, 0], [6, 0])
    np.testing.assert_allclose(ep.U, expect, rtol=0, atol=1e-15)


def test_torque_noise_only_on_active_joint():
    ep, _ = _short(Faults(torque_noise=0.5, seed=(0, 3, 1, 1)), t_final=4.0,
                   controller=ReplayController(np.zeros((3000, 2))))
    assert np.all(ep.U[:, 1] == 0.0)
    assert 0.45 < np.std(ep.U[:, 0]) < 0.55
    ep2, _ = _short(Faults(torque_noise=0.5, seed=(0, 3, 1, 1)), t_final=4.0,
                    controller=ReplayController(np.zeros((3000, 2))))
    np.testing.assert_array_equal(ep.U, ep2.U)  # seeded
    ep3, _ = _short(Faults(torque_noise=0.5, seed=(1, 3, 1, 1)), t_final=4.0,
                    controller=ReplayController(np.zeros((3000, 2))))
    assert np.any(ep3.U != ep.U)


def test_velocity_noise_on_velocities_only():
    ep, c = _short(Faults(vel_noise=0.2, seed=(0, 2, 0, 0)), t_final=4.0)
    seen = np.array(c.seen)
    np.testing.assert_array_equal(seen[:, :2], ep.X[:-1, :2])
    noise = seen[:, 2:] - ep.X[:-1, 2:]
    assert 0.18 < noise.std() < 0.22


def test_perturbation_profiles_ranges():
    for i in range(50):
        rng = np.random.default_rng(np.random.SeedSequence([0, 6, i]))
        pr = random_perturbation(rng)
        mu = np.array(pr.mu)
        sig = np.array(pr.sigma)
        amp = np.array(pr.amplitude)
        assert mu.shape == sig.shape == amp.shape == (2, 3)
        m = np.sort(mu.ravel())
        assert np.all(np.diff(m) >= 1.0 - 1e-12)
        assert m[0] >= 1.0 and m[-1] <= 9.0
        assert np.all((0.05 <= sig) & (sig <= 0.1))
        assert np.all((0.5 <= np.abs(amp)) & (np.abs(amp) <= 5.0))
    arr = pr.array()
    assert arr.shape == (2, 5000)
    j, n = 0, 0
    k = int(round(pr.mu[j][n] / DT))
    assert arr[j, k] == pytest.approx(pr.amplitude[j][n], rel=1e-2)


def test_signs_of_perturbations_are_random():
    amps = np.array([random_perturbation(np.random.default_rng(np.random.SeedSequence([0, 6, i]))).amplitude
                     for i in range(50)])
    assert 0.3 < (amps > 0).mean() < 0.7


def test_passive_joint_pulses_have_no_effect_and_pulses_add_after_clip():
    pulse = Perturbation(((), (0.3,)), ((), (0.05,)), ((), (4.0,)))
    ref, _ = _short(controller=ReplayController(np.array([[100.0, 0.0]] * 600)))
    ep, _ = _short(Faults(perturbation=pulse), controller=ReplayController(np.array([[100.0, 0.0]] * 600)))
    np.testing.assert_array_equal(ep.X, ref.X)  # pendubot: joint 2 passive
    assert ep.U[:, 1].max() > 3.9  # the record shows the pulse
    pulse1 = Perturbation(((0.3,), ()), ((0.05,), ()), ((4.0,), ()))
    ep1, _ = _short(Faults(perturbation=pulse1), controller=ReplayController(np.array([[100.0, 0.0]] * 600)))
    arr = pulse1.array(1.0)
    t = 0.0
    for k in range(len(ep1.U)):
        assert ep1.U[k, 0] == pytest.approx(6.0 + arr[0, int(t / DT)], abs=1e-12)  # clip, then pulse
        t += DT
    assert ep1.U[:, 0].max() > 9.9  # exceeds the limit
    assert np.abs(ep1.X - ref.X).max() > 1e-2


def test_robustness_run_list():
    specs = C.robustness_specs("pendubot")
    assert len(specs) == 722
    assert len({s.key for s in specs}) == 722
    counts = {}
    for s in specs:
        counts[s.test] = counts.get(s.test, 0) + 1
    assert counts == {"model": 210, "vel_noise": 210, "torque_noise": 210, "response": 21, "delay": 21,
                      "perturbation": 50}
    nom = leaderboard_params("pendubot")
    m1r1 = [s for s in specs if s.param == "m1r1"]
    assert all(s.params.m1 == nom.m1 for s in m1r1)
    assert m1r1[0].params.r1 == pytest.approx(0.75 * nom.r1) and m1r1[-1].params.r1 == pytest.approx(1.25 * nom.r1)
    m2r2 = [s for s in specs if s.param == "m2r2"]
    assert all(s.params.m2 == nom.m2 and s.params.I2 == nom.I2 for s in m2r2)
    ir = [s for s in specs if s.param == "Ir"]
    assert ir[-1].params.Ir == pytest.approx(1e-4) and ir[0].params.Ir == 0.0
    b1 = [s for s in specs if s.param == "b1"]
    assert b1[0].params.b1 == pytest.approx(-0.1)
    # another seed draws other noise and perturbations, the same deterministic levels
    other = C.robustness_specs("pendubot", seed=7)
    assert [s.key for s in other] == [s.key for s in specs]
    assert other[300].faults.seed != specs[300].faults.seed
    assert other[-1].faults.perturbation != specs[-1].faults.perturbation
    assert C.robustness_specs("pendubot")[-1].faults.perturbation == specs[-1].faults.perturbation


def test_robustness_aggregation_rules():
    res = []
    for i in range(21):
        for r in range(10):
            res.append({"test": "vel_noise", "level": i, "value": i / 40, "param": "", "success": r < (6 if i < 7 else 5)})
    for test in ("model", "torque_noise", "response", "delay", "perturbation"):
        res.append({"test": test, "level": 0, "value": 0.0, "param": "b1" if test == "model" else "", "success": True})
        res.append({"test": test, "level": 1, "value": 0.1, "param": "b1" if test == "model" else "", "success": False})
    agg = C.robustness_scores(res)
    assert agg["tests"]["vel_noise"] == pytest.approx(7 / 21)  # 5 of 10 is not more than half
    assert agg["tests"]["model"] == 0.5
    assert agg["overall"] == pytest.approx((7 / 21 + 0.5 * 5) / 6)


def test_zero_controller_runs_fail_robustness():
    spec = C.robustness_specs("acrobot")[0]
    from ddp_runtime.realaigym.simulate import ZeroFactory
    out = C.run_job(C.Job(ZeroFactory(), spec))
    assert out["success"] is False and out["steps"] == 5000 and out["error"] is None


# ---- v3 resets -------------------------------------------------------------------------------------

def test_global_reset_draw():
    p = leaderboard_params("pendubot").with_(tl1=6.0, tl2=6.0)
    g = GlobalResets.draw((0, 7), p)
    base = np.linspace(3.75, 56.25, 15)
    assert len(g.reset_times) == 16 and g.reset_times[-1] == math.inf
    assert np.all(np.abs(np.array(g.reset_times[:15]) - base) <= 1.0)
    assert np.all(np.abs(np.array(g.goals)) <= math.pi)
    assert GlobalResets.draw((0, 7), p).goals == g.goals
    assert GlobalResets.draw((1, 7), p).goals != g.goals


def test_global_reset_pid_takes_over_for_0_2_s():
    p = leaderboard_params("pendubot").with_(tl1=6.0, tl2=6.0)
    g = GlobalResets([0.1, math.inf], [(1.0, -0.5)], p)
    calls = []

    class Inner:
        def reset(self):
            pass

        def control(self, t, x):
            calls.append(t)
            return np.zeros(2)

    ep = run_episode(Inner(), p, Faults(), t_final=1.0, wrapper=g)
    assert g.log[0]["t_start"] == pytest.approx(0.1, abs=DT)
    assert g.log[0]["t_end"] - g.log[0]["t_start"] == pytest.approx(0.2, abs=1.5 * DT)
    inside = [t for t in calls if 0.1 + 1e-9 < t < 0.3 - 1e-9]
    assert not inside
    k = int(0.3 / DT)
    assert ep.X[k, 0] > 0.3 and ep.X[k, 1] < -0.1  # both joints driven towards the goal
    assert np.abs(ep.U[int(0.2 / DT)]).max() > 0.5


# ---- the DDP entry and the command line -----------------------------------------------------------

def test_ddp_entry_short_run_and_reset():
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    f = DDPFactory(robot="acrobot")
    import pickle
    assert pickle.loads(pickle.dumps(f)) == f
    c = f()
    ep = run_episode(c, t_final=0.5, robot="acrobot")
    assert ep.error is None and np.all(ep.U[:, 0] == 0.0) and np.abs(ep.U[:, 1]).max() > 0.5
    assert c.replans == 50
    ep2 = run_episode(c, t_final=0.5, robot="acrobot")  # run_episode resets the controller
    np.testing.assert_array_equal(ep.U, ep2.U)
    h = DDPFactory(robot="acrobot", between="hold")()
    eph = run_episode(h, t_final=0.1, robot="acrobot")
    assert np.all(eph.U[0:5, 1] == eph.U[0, 1])


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ddp_runtime", "realaigym", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_cli_bad_flags_one_line(tmp_path):
    for bad in (["performance", "--robot", "x", "--out", str(tmp_path)],
                ["robustness", "--robot", "pendubot", "--out", str(tmp_path), "--workers", "0"],
                ["robustness", "--robot", "pendubot", "--out", str(tmp_path), "--scheduler", "localhost:1"],
                ["global", "--robot", "acrobot", "--out", str(tmp_path), "--seed", "-1"]):
        r = _cli(*bad)
        assert r.returncode == 2
        assert "Traceback" not in r.stderr
        assert r.stderr.strip().splitlines()[-1].startswith("python -m ddp_runtime realaigym: error:")
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = _cli("performance", "--robot", "pendubot", "--out", str(blocker / "sub"), "--controller", "zero")
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_cli_performance_outputs(tmp_path):
    out = tmp_path / "perf"
    r = _cli("performance", "--robot", "pendubot", "--out", str(out), "--controller", "zero", "--no-progress")
    assert r.returncode == 0, r.stderr
    import json
    s = json.loads((out / "scores.json").read_text())
    assert s["score"] == 0.0 and s["success"] is False
    head = (out / "trajectory.csv").read_text().splitlines()
    assert head[0] == "time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2"
    assert len(head) == 5001
    assert (out / "figure.png").stat().st_size > 1000
    md = (out / "comparison.md").read_text()
    assert "History SAC | 0.6824" in md


@pytest.mark.slow  # three CLI episodes (5-8 s)
def test_cli_does_not_resume_runs_of_another_configuration(tmp_path):
    """The same command resumes; another seed (or controller configuration) into the same --out is
    a one-line error, not the old runs' results returned as the new ones."""
    out = tmp_path / "glob"
    args = ("global", "--robot", "pendubot", "--out", str(out), "--controller", "zero", "--no-progress")
    assert _cli(*args).returncode == 0
    before = (out / "runs.jsonl").read_text()
    r = _cli(*args)
    assert r.returncode == 0 and (out / "runs.jsonl").read_text() == before  # resumed: nothing re-run
    r = _cli(*args, "--seed", "1")
    assert r.returncode == 2 and "another configuration" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_ddp_entry_wraps_whole_turns_at_start():
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    c = DDPFactory(robot="pendubot", first_iterations=5)()
    c.reset()
    c.control(0.0, np.array([2 * math.pi + 0.1, -2 * math.pi + 0.2, 0.0, 0.0]))
    np.testing.assert_allclose(c.offset, [2 * math.pi, -2 * math.pi, 0.0, 0.0])
    c.reset()
    c.control(0.0, np.zeros(4))
    assert not c.offset.any()


# ---- the entry's joint-speed bound (issue 21) ------------------------------------------------------

def test_ddp_entry_speed_bound_is_validated():
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    for bad in (0.0, -1.0, float("inf"), True):
        with pytest.raises(ValueError, match="qd_max must be a positive number"):
            DDPFactory(robot="pendubot", qd_max=bad)()
    with pytest.raises(ValueError, match=r"margin \(16\) must be below qd_max \(16\)"):
        DDPFactory(robot="pendubot", qd_max=16.0, margin=16.0)()
    assert DDPFactory(robot="pendubot", qd_max=16.0, margin=0.5)().problem.state_bounds.x_max[2] == 15.5
    c = DDPFactory(robot="pendubot", qd_max=16.0)()
    sb = c.problem.state_bounds
    np.testing.assert_array_equal(sb.x_max, [np.inf, np.inf, 16.0, 16.0])
    np.testing.assert_array_equal(sb.x_min, [-np.inf, -np.inf, -16.0, -16.0])


@pytest.mark.slow
def test_ddp_entry_holds_a_speed_bound_over_the_performance_run():
    """v2 performance, pendubot, the entry as submitted (preset tuned): unbounded it reaches about
    9.9 rad/s; with |qd| <= 8 the
    plant's speed stays within 0.01 rad/s of 8 (the plans hold it to the constraint tolerance 1e-3
    at their 10 ms knots; the plant between them may pass it by the change of qd over a 2 ms call)
    and the score stays within 0.01."""
    from dataclasses import replace
    from ddp_runtime.realaigym.presets import load_preset
    [spec] = C.performance_specs("pendubot")
    tuned = load_preset("tuned", "pendubot")
    free = C.run_job(C.Job(tuned, spec))
    held = C.run_job(C.Job(replace(tuned, qd_max=8.0), spec))
    assert free["success"] and held["success"]
    assert free["max_abs_qd"] > 8.5
    assert held["max_abs_qd"] < 8.0 + 0.01
    assert abs(held["score"] - free["score"]) < 0.01
    # with the plans holding 8 - 0.005 (a margin of about the measured excess), the plant stays within 8
    kept = C.run_job(C.Job(replace(tuned, qd_max=8.0, margin=0.005), spec))
    assert kept["success"] and kept["max_abs_qd"] <= 8.0 and abs(kept["score"] - free["score"]) < 0.01


def test_entry_restart_P_reaches_the_mpc_and_is_checked():
    """The preset key restart_P (the plans' stage weight after a restart: the v3 / hardware resets)
    reaches the entry's MPCOptions; a wrong size or a negative weight is a one-line error."""
    from ddp_runtime.realaigym.ddp_controller import DDPFactory, validate_factory
    f = DDPFactory(robot="acrobot", restart_P=[30.0, 30.0, 0.0, 1e-3])
    validate_factory(f)
    assert f().mopt.restart_P == (30.0, 30.0, 0.0, 1e-3)
    assert DDPFactory(robot="acrobot")().mopt.restart_P is None
    for bad in ([1.0, 2.0], [1.0, -1.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match=r"^restart_P must be a list of 4 numbers \(each >= 0\)"):
            validate_factory(DDPFactory(robot="acrobot", restart_P=bad))


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_realtime_preset_plans_with_restart_P_after_a_reset_only(robot):
    """The realtime preset's restart_P: from hanging (the v2 start) the plans weigh the states by P;
    after a v3 reset (a gap in the entry's calls) by diag(restart_P); v2 episodes have no gap, so
    their plans never take it (restarts 0)."""
    from ddp_runtime.realaigym.presets import load_preset
    f = load_preset("realtime", robot)
    assert f.restart_P is not None
    p = leaderboard_params(robot).with_(tl1=6.0, tl2=6.0)
    ctrl = f()
    run_episode(ctrl, p, Faults(), t_final=0.3, robot=robot)
    mpc = ctrl.controller.mpc
    assert ctrl.controller.restarts == 0
    np.testing.assert_array_equal(mpc.problem.stage_weights()[0], np.diag(f.P))
    g = GlobalResets([0.1, math.inf], [(1.0, -0.5)], p)
    run_episode(ctrl, p, Faults(), t_final=0.5, robot=robot, wrapper=g)
    assert ctrl.controller.restarts == 1
    Ps = ctrl.controller.mpc.problem.stage_weights()  # (reset() builds the entry's controller anew)
    assert Ps.shape[0] == f.horizon
    np.testing.assert_array_equal(Ps[0], np.diag(f.restart_P))


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_the_entrys_goal_set_is_the_benchmarks_height_rule(robot):
    """The entry's MPC counts a rollout's knots in the goal by the benchmark's own rule
    (scoring.above_line: the v3 uptime), for restart_candidate_rank = goal_time."""
    from ddp_runtime.realaigym.presets import load_preset
    ctrl = load_preset("realtime", robot)()
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-2 * np.pi, 2 * np.pi, (400, 2)), rng.uniform(-5, 5, (400, 2))])
    X[0] = (np.pi, 0, 0, 0)
    inside = ctrl.controller.mpc.goal_set(X)
    np.testing.assert_array_equal(inside, scoring.above_line(X, leaderboard_params(robot)))
    assert inside[0] and 0 < inside.sum() < len(X)
