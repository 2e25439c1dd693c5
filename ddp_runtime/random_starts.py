"""Swing-ups from seeded random states (issue 22, item 1): the measurement behind "swing-up from any
state, by default" (docs/global_swingup.md).

    python -m ddp_runtime.random_starts --robot both --runs 200 --seed 0 --robot-file realaigym_c1_rigid \
        --umax 6 --control-dt 0.002 --duration 4 --within 3 --out OUT.json

Each run starts from q ~ U(-q_range, q_range) per joint and qd ~ U(-qd_max, qd_max) per joint
(numpy default_rng(SeedSequence([seed, robot, i]))), with the configuration of ``swingup`` (the
default one unless --config / flags), and is judged by the benchmark's height rule
(ddp_runtime/arm/height_rule.py): a swing-up is a run whose tip stays above 0.9 of the reach from
some t_swingup <= within s to the end of the run. A run "never moves" when its largest |u| stays
below 5 % of the box.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .arm.kit import ARM_MODELS
from .experiments import ConfigError, load_config, make_config, run_swingup

ROBOT_CODE = {"pendubot": 1, "acrobot": 2}
#: a run whose largest |u| stays below this fraction of the box's half-width "never moves"
STILL_FRACTION = 0.05


@dataclass(frozen=True)
class StartRun:
    """One run from a random state: the state, the height rule's verdict, what the controller did."""

    robot: str
    index: int
    x0: tuple
    swung_up: bool  # the height rule holds with t_swingup <= within
    t_swingup: float | None
    max_abs_u: float
    never_moved: bool
    first_solve_stop: str
    first_solve_iterations: int
    fallbacks: int
    stationary_restarts: int
    wall_s: float
    pumped_replans: int = 0  # plans replaced by the energy pump (mpc.MPCOptions.energy_pump)


def random_states(robot: str, runs: int, seed: int, q_range: float, qd_max: float) -> np.ndarray:
    """(runs, 4) start states [q1, q2, qd1, qd2], run i from default_rng(SeedSequence([seed, robot, i]))."""
    out = np.empty((runs, 4))
    for i in range(runs):
        rng = np.random.default_rng(np.random.SeedSequence([seed, ROBOT_CODE[robot], i]))
        out[i, :2] = rng.uniform(-q_range, q_range, 2)
        out[i, 2:] = rng.uniform(-qd_max, qd_max, 2)
    return out


def run_one(robot: str, index: int, x0: np.ndarray, within: float, cfg: dict, overrides: dict) -> StartRun:
    config = make_config(robot, "boxqp", cfg, x0=tuple(float(v) for v in x0), **overrides)
    t0 = time.perf_counter()
    res = run_swingup(config)
    s = res.summary.to_json()  # the summary's JSON keys (ddp_runtime.results.RunSummary)
    hr = s["height_rule"]
    ok = bool(hr["success"] and hr["t_swingup"] is not None and hr["t_swingup"] <= within + 1e-9)
    half = float(np.min(config.bounds.u_max - config.bounds.u_min)) / 2
    return StartRun(robot, index, tuple(float(v) for v in x0), ok, hr["t_swingup"], s["max_abs_u"],
                    s["max_abs_u"] < STILL_FRACTION * half, s["first_solve_stop"], s["first_solve_iterations"],
                    s["fallbacks"], int(s.get("stationary_restarts", 0)), time.perf_counter() - t0,
                    int(s.get("pumped_replans") or 0))


def campaign(robots, runs: int, seed: int, q_range: float, qd_max: float, within: float, cfg: dict,
             overrides: dict, first: int = 0, log=None) -> list[StartRun]:
    """Runs first..first+runs-1 of each robot's sequence of random states; one line per run to ``log``."""
    out = []
    for robot in robots:
        states = random_states(robot, first + runs, seed, q_range, qd_max)[first:]
        for i, x0 in enumerate(states, start=first):
            r = run_one(robot, i, x0, within, cfg, overrides)
            out.append(r)
            if log is not None:
                print(f"{robot} {i:3d} x0 {np.round(x0, 2).tolist()} up={r.swung_up} t={r.t_swingup} "
                      f"max|u|={r.max_abs_u:.2f} stop={r.first_solve_stop} restarts={r.stationary_restarts} "
                      f"pumped={r.pumped_replans} "
                      f"wall={r.wall_s:.1f}s", file=log, flush=True)
    return out


def tally(results: list[StartRun]) -> dict:
    """Per robot: runs, swing-ups (and %), runs that never moved, t_swingup p50 / max of the swing-ups."""
    out = {}
    for robot in dict.fromkeys(r.robot for r in results):
        rs = [r for r in results if r.robot == robot]
        ts = [r.t_swingup for r in rs if r.swung_up]
        out[robot] = {"runs": len(rs), "swung_up": len(ts), "percent": 100.0 * len(ts) / len(rs),
                      "never_moved": sum(r.never_moved for r in rs),
                      "stationary_restarts": sum(r.stationary_restarts for r in rs),
                      "pumped_runs": [r.index for r in rs if r.pumped_replans],
                      "failed": [r.index for r in rs if not r.swung_up],
                      "t_swingup_p50": float(np.median(ts)) if ts else None, "t_swingup_max": max(ts) if ts else None}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime.random_starts", description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", choices=[*ARM_MODELS, "both"], default="both")
    ap.add_argument("--runs", type=int, default=20, help="random states per robot (default 20)")
    ap.add_argument("--first", type=int, default=0, help="skip the first runs of each robot's sequence (default 0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--q-range", type=float, default=math.pi, help="q ~ U(-R, R) per joint, rad (default pi)")
    ap.add_argument("--qd-max", type=float, default=5.0, help="qd ~ U(-V, V) per joint, rad/s (default 5)")
    ap.add_argument("--within", type=float, default=3.0, help="a swing-up's t_swingup limit, s (default 3)")
    ap.add_argument("--robot-file", default="realaigym_c1_rigid")
    ap.add_argument("--plant-robot-file", default=None)
    ap.add_argument("--umax", type=float, default=6.0)
    ap.add_argument("--control-dt", type=float, default=0.002)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--config", type=Path, default=None, help="TOML merged over ddp_runtime/defaults.toml")
    ap.add_argument("--out", type=Path, default=None, help="JSON file of the runs and the tally")
    a = ap.parse_args(argv)
    robots = ARM_MODELS if a.robot == "both" else (a.robot,)
    try:
        cfg = load_config(a.config)
        overrides = dict(robot_file=a.robot_file, plant_robot_file=a.plant_robot_file, u_max=a.umax,
                         control_dt=a.control_dt, duration=a.duration)
        results = campaign(robots, a.runs, a.seed, a.q_range, a.qd_max, a.within, cfg, overrides, a.first,
                           log=sys.stdout)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = tally(results)
    for robot, t in summary.items():
        print(f"{robot}: {t['swung_up']}/{t['runs']} swing-ups ({t['percent']:.1f} %) within {a.within:g} s, "
              f"never moved {t['never_moved']}, stationary restarts {t['stationary_restarts']}, "
              f"energy pump in runs {t['pumped_runs']}, "
              f"t_swingup p50 {t['t_swingup_p50']} max {t['t_swingup_max']}, failed {t['failed']}")
    if a.out is not None:
        from .io import write_json  # atomic
        a.out.parent.mkdir(parents=True, exist_ok=True)
        write_json(a.out, {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()},
                           "tally": summary, "runs": [asdict(r) for r in results]})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
