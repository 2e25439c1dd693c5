"""The benchmark's run lists (performance, robustness v2, global v3), one run per picklable Job,
and the aggregation of run summaries into scores.

Robustness v2 (leaderboard/{robot}/robustness_v2/benchmark_controller.py, analysis/benchmark.py):
  model         21 values per parameter, one parameter at a time, the controller unchanged:
                Ir linspace(0, 1e-4); m1r1, I1, m2r2, m2, I2 at linspace(0.75, 1.25) x nominal
                (analysis/utils.py get_par_list); b1, b2 linspace(-0.1, 0.1); cf1, cf2
                linspace(-0.2, 0.2). "m1r1" keeps m1 and sets r1 = value / m1, "m2r2" keeps m2 and
                sets r2 = value / m2 (benchmark.py check_modelpar_robustness); the inertias about
                the joints are not changed with them; "m2" changes m2 alone (r2, I2 kept). 210 runs.
  vel_noise     sigma linspace(0, 0.5, 21) rad/s on both measured velocities, 10 runs per level.
  torque_noise  sigma linspace(0, 1.1, 21) N m on the actuated joint, 10 runs per level.
  response      k linspace(0.1, 2.0, 21).
  delay         linspace(0, 0.04, 21) s = 0..20 steps of 2 ms, position and velocity.
  perturbation  50 random profiles (3 pulses per joint, sigma 0.05-0.1 s, |amplitude| 0.5-5 N m).
  722 runs per robot.

Seeds: every random stream is numpy's default_rng(SeedSequence([seed, test, level, rep])) with
test = 2 (vel_noise), 3 (torque_noise), 6 (perturbation profiles), 7 (v3 resets), 8 (the simulated
ICRA 2025 hardware stage: [seed, 8, 0] its resets, [seed, 8, 1] its velocity noise); seed = 0
unless --seed is given (a held-out draw).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import scoring
from .params import PendulumParams, leaderboard_params
from .simulate import DT, T_FINAL, ControllerFactory, Faults, random_perturbation, run_episode

N_VAR = 21
REPETITIONS = 10
N_PERTURBATIONS = 50
TESTS = ("model", "vel_noise", "torque_noise", "response", "delay", "perturbation")
MODEL_VARS = ("Ir", "m1r1", "I1", "b1", "cf1", "m2r2", "m2", "I2", "b2", "cf2")
TEST_CODE = {"vel_noise": 2, "torque_noise": 3, "perturbation": 6, "global": 7, "hardware": 8}


def _par_list(x0: float, lo: float, hi: float, n: int) -> np.ndarray:
    """analysis/utils.py get_par_list."""
    if x0 != 0:
        if n % 2 == 0:
            n += 1
        return np.linspace(lo, hi, n) * x0
    return np.linspace(0, hi, n) * x0


def model_variations(p: PendulumParams) -> dict[str, np.ndarray]:
    return {
        "Ir": np.linspace(0.0, 1e-4, N_VAR),
        "m1r1": _par_list(p.m1 * p.r1, 0.75, 1.25, N_VAR),
        "I1": _par_list(p.I1, 0.75, 1.25, N_VAR),
        "b1": np.linspace(-0.1, 0.1, N_VAR),
        "cf1": np.linspace(-0.2, 0.2, N_VAR),
        "m2r2": _par_list(p.m2 * p.r2, 0.75, 1.25, N_VAR),
        "m2": _par_list(p.m2, 0.75, 1.25, N_VAR),
        "I2": _par_list(p.I2, 0.75, 1.25, N_VAR),
        "b2": np.linspace(-0.1, 0.1, N_VAR),
        "cf2": np.linspace(-0.2, 0.2, N_VAR),
    }


def varied(p: PendulumParams, name: str, value: float) -> PendulumParams:
    value = float(value)
    if name == "m1r1":
        return replace(p, r1=value / p.m1)
    if name == "m2r2":
        return replace(p, r2=value / p.m2)
    return replace(p, **{name: value})


@dataclass(frozen=True)
class RunSpec:
    robot: str
    test: str  # performance | model | vel_noise | torque_noise | response | delay | perturbation | global
    level: int = 0
    value: float = 0.0
    rep: int = 0
    param: str = ""
    params: PendulumParams | None = None
    faults: Faults = Faults()
    t_final: float = T_FINAL
    global_seed: tuple | None = None
    hardware: object = None  # test "hardware": its hardware.HardwareOptions (the seed is the level)

    @property
    def key(self) -> str:
        p = f"{self.param}/" if self.param else ""
        return f"{self.robot}/{self.test}/{p}{self.level:02d}/{self.rep:02d}"


@dataclass(frozen=True)
class Job:
    """What a worker runs: build the controller from the factory, run the spec."""

    factory: ControllerFactory
    spec: RunSpec
    save_dir: str | None = None  # write the run's trajectory CSV there
    return_trajectory: bool = False  # put the trajectory rows into the summary ("trajectory")

    @property
    def key(self) -> str:
        return self.spec.key


def job_key(job: Job) -> str:
    return job.key


def performance_specs(robot: str) -> list[RunSpec]:
    return [RunSpec(robot, "performance", params=leaderboard_params(robot))]


def robustness_specs(robot: str, seed: int = 0) -> list[RunSpec]:
    nominal = leaderboard_params(robot)
    specs: list[RunSpec] = []
    for name, values in model_variations(nominal).items():
        for i, v in enumerate(values):
            specs.append(RunSpec(robot, "model", i, float(v), 0, name, varied(nominal, name, v)))
    for test, sigmas in (("vel_noise", np.linspace(0.0, 0.5, N_VAR)), ("torque_noise", np.linspace(0.0, 1.1, N_VAR))):
        for i, s in enumerate(sigmas):
            for r in range(REPETITIONS):
                f = Faults(vel_noise=float(s)) if test == "vel_noise" else Faults(torque_noise=float(s))
                f = replace(f, seed=(seed, TEST_CODE[test], i, r))
                specs.append(RunSpec(robot, test, i, float(s), r, params=nominal, faults=f))
    for i, k in enumerate(np.linspace(0.1, 2.0, N_VAR)):
        specs.append(RunSpec(robot, "response", i, float(k), params=nominal, faults=Faults(response=float(k))))
    for i, d in enumerate(np.linspace(0.0, 0.04, N_VAR)):
        steps = int(d / DT)  # the benchmark's n_delay = int(delay / dt) + 1 rows back (simulation.py)
        specs.append(RunSpec(robot, "delay", i, float(d), params=nominal, faults=Faults(delay_steps=steps)))
    for i in range(N_PERTURBATIONS):
        rng = np.random.default_rng(np.random.SeedSequence([seed, TEST_CODE["perturbation"], i]))
        specs.append(RunSpec(robot, "perturbation", i, float(i), params=nominal,
                             faults=Faults(perturbation=random_perturbation(rng))))
    return specs


def global_specs(robot: str, seed: int = 0) -> list[RunSpec]:
    p = leaderboard_params(robot).with_(tl1=6.0, tl2=6.0)  # simulation_v3: plant with mpar_nolim
    return [RunSpec(robot, "global", params=p, t_final=60.0, global_seed=(seed, TEST_CODE["global"]))]


def hardware_specs(robot: str, seeds, options=None) -> list[RunSpec]:
    """One simulated ICRA 2025 hardware run per seed (hardware.py); level = the seed."""
    from .hardware import HardwareOptions, hardware_params
    o = options if options is not None else HardwareOptions()
    return [RunSpec(robot, "hardware", int(s), float(s), params=hardware_params(), t_final=o.t_final, hardware=o)
            for s in seeds]


def run_hardware_job(job: Job) -> dict:
    """One simulated hardware run: the score of its saved trajectory (scoring.hardware_score)."""
    from .hardware import hardware_params, run_hardware_episode
    spec = job.spec
    w0 = time.perf_counter()
    ep = run_hardware_episode(job.factory(), spec.robot, spec.level, spec.hardware)
    sc = scoring.hardware_score(ep.T, ep.Y, hardware_params(), spec.t_final)
    out = {"key": spec.key, "robot": spec.robot, "test": "hardware", "param": "", "level": spec.level,
           "value": spec.value, "rep": 0, "seed": spec.level, "error": ep.error, "steps": len(ep.T),
           "score": sc["score"], "uptime": sc["uptime"], "n_swingups": sc["n_swingups"],
           "success": ep.error is None and ep.safety_stop is None,
           "resets": ep.resets, "forced_resets": ep.forced_resets, "safety_stop": ep.safety_stop,
           "t_end": float(ep.T[-1]) if len(ep.T) else 0.0,
           "max_abs_qd": float(np.abs(ep.X[:, 2:]).max()) if len(ep.X) else None,
           "max_abs_qd_measured": float(np.abs(ep.Y[:, 2:]).max()) if len(ep.Y) else None,
           "controller_s": ep.controller_s, "plant_s": ep.plant_s, "calls": ep.extra.get("calls"),
           "wall_s": None}
    if "missed_periods" in ep.extra:  # a paced run (the thread planner): periods its calls overran
        out["missed_periods"] = ep.extra["missed_periods"]
    if job.return_trajectory:
        out["trajectory"] = np.column_stack([ep.T, ep.Y, ep.U, ep.X, ep.in_reset]).tolist()
    if job.save_dir is not None:
        from ..io import write_csv
        write_csv(Path(job.save_dir) / f"trajectory_seed{spec.level}.csv", list(HARDWARE_COLUMNS),
                  np.column_stack([ep.T, ep.Y, ep.U, ep.X, ep.in_reset]))
    out["wall_s"] = time.perf_counter() - w0
    return out


#: the simulated hardware trajectory: time, the reading (what the controller and the score saw),
#: the applied torque, the true state, 1 during a reset
HARDWARE_COLUMNS = ("time", "pos_meas1", "pos_meas2", "vel_meas1", "vel_meas2", "tau_con1", "tau_con2",
                    "pos1", "pos2", "vel1", "vel2", "in_reset")


def hardware_aggregate(results: list[dict]) -> dict:
    """Best and mean score over the runs (the board's "Best" / "Average RealAI Score")."""
    scores = [r["score"] for r in results]
    return {"best": max(scores) if scores else None, "mean": float(np.mean(scores)) if scores else None,
            "seeds": [r["seed"] for r in results]}


def run_job(job: Job) -> dict:
    """Module-level worker function: one run, its summary (JSON-serialisable)."""
    spec = job.spec
    if spec.test == "hardware":
        return run_hardware_job(job)
    w0 = time.perf_counter()
    controller = job.factory()
    wrapper = None
    if spec.test == "global":
        from .global_v3 import GlobalResets
        wrapper = GlobalResets.draw(spec.global_seed, spec.params, spec.t_final)
    ep = run_episode(controller, spec.params, spec.faults, spec.t_final, robot=spec.robot, wrapper=wrapper)
    x_final = ep.X[-1]
    out = {"key": spec.key, "robot": spec.robot, "test": spec.test, "param": spec.param, "level": spec.level,
           "value": spec.value, "rep": spec.rep, "error": ep.error, "steps": len(ep.U),
           "x_final": [float(v) for v in x_final], "wall_s": None,
           "controller_s": ep.controller_s, "plant_s": ep.plant_s, "calls": ep.extra.get("calls")}
    if "missed_periods" in ep.extra:  # a paced run (the thread planner): periods its calls overran
        out["missed_periods"] = ep.extra["missed_periods"]
        out["missed_bursts"] = [[float(t), int(n)] for t, n in ep.extra["missed_bursts"]]  # (t [s], periods)
    finished = ep.error is None
    T, X, U = ep.saved_rows()
    lb = leaderboard_params(spec.robot)
    # the plant's largest joint speed (rad/s) over the run (the hardware rules: a reset above 20, a stop at 25)
    out["max_abs_qd"] = float(np.abs(X[:, 2:]).max()) if len(X) else None
    if spec.test == "performance":
        crit = scoring.performance_criteria(T, X, U, lb, spec.t_final) if finished else None
        out["criteria"] = crit
        out["score"] = scoring.performance_score(crit) if crit else 0.0
        out["success"] = bool(crit and crit["success"])
    elif spec.test == "global":
        up = scoring.uptime(T, X, lb) if finished else 0.0
        out["uptime"] = up
        out["score"] = up / spec.t_final
        out["resets"] = wrapper.log
        out["success"] = finished
    else:
        out["success"] = bool(finished and scoring.robust_success(x_final))
        if spec.faults.perturbation is not None:
            out["perturbation"] = spec.faults.describe()["perturbation"]
    if job.return_trajectory:
        out["trajectory"] = trajectory_rows(ep).tolist()
    if job.save_dir is not None:
        from ..io import write_csv
        name = spec.key.replace("/", "_") + ".csv"
        write_csv(Path(job.save_dir) / name, list(TRAJECTORY_COLUMNS), trajectory_rows(ep))
    out["wall_s"] = time.perf_counter() - w0
    return out


TRAJECTORY_COLUMNS = ("time", "pos_meas1", "pos_meas2", "vel_meas1", "vel_meas2", "tau_con1", "tau_con2")


def trajectory_rows(ep) -> np.ndarray:
    """The benchmark's CSV rows: time, true state, applied torque (first len(U) rows)."""
    T, X, U = ep.saved_rows()
    return np.column_stack([T, X, U])


def robustness_scores(results: list[dict]) -> dict:
    """Six test scores (fractions), their mean, and each level's result."""
    by_test: dict[str, list[dict]] = {t: [] for t in TESTS}
    for r in results:
        if r is not None and r["test"] in by_test:
            by_test[r["test"]].append(r)
    scores, levels = {}, {}
    for test, rs in by_test.items():
        if not rs:
            continue
        if test in ("vel_noise", "torque_noise"):
            groups: dict[int, list[dict]] = {}
            for r in rs:
                groups.setdefault(r["level"], []).append(r)
            lv = []
            for i in sorted(groups):
                g = groups[i]
                frac = sum(r["success"] for r in g) / len(g)
                lv.append({"level": i, "value": g[0]["value"], "successes": sum(r["success"] for r in g),
                           "runs": len(g), "passed": frac > 0.5})
            scores[test] = sum(x["passed"] for x in lv) / len(lv)
            levels[test] = lv
        else:
            rs = sorted(rs, key=lambda r: (r["param"], r["level"]))
            scores[test] = sum(r["success"] for r in rs) / len(rs)
            levels[test] = [{"param": r["param"], "level": r["level"], "value": r["value"], "success": r["success"]}
                            for r in rs]
    complete = all(t in scores for t in TESTS)
    overall = sum(scores[t] for t in TESTS) / len(TESTS) if complete else None
    from ..latency import merge_reports
    calls = merge_reports(r.get("calls") for r in results if r is not None)
    return {"overall": overall, "tests": scores, "levels": levels, "complete": complete, "calls": calls}
