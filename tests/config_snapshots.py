"""The configurations the shipped and tested config files load into, as plain JSON (frozen in
tests/data/config_snapshots.json before the options schema replaced the loader; issue 23, item 1).

    PYTHONPATH=. python tests/config_snapshots.py --write   # re-freeze (only on purpose)
"""
from __future__ import annotations

import dataclasses
import enum
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOT_FILE = ROOT / "tests" / "data" / "config_snapshots.json"

#: (name, config text or example file, model, method, make_config keywords)
CASES = [
    ("defaults pendubot", "", "pendubot", "boxqp", {}),
    ("defaults acrobot", "", "acrobot", "boxqp", {}),
    ("defaults acrobot paper", "", "acrobot", "clamp", {"setting": "paper"}),
    ("defaults cartpole", "", "cartpole", "boxqp", {}),
    ("defaults cart_double_pendulum", "", "cart_double_pendulum", "squash", {}),
    ("defaults planar_quadrotor", "", "planar_quadrotor", "boxqp", {}),
    ("defaults pendubot_periodic", "", "pendubot_periodic", "boxqp", {"seed_model": "pendubot"}),
    ("friction.toml pendubot", "examples/friction.toml", "pendubot", "boxqp", {}),
    ("friction.toml acrobot", "examples/friction.toml", "acrobot", "boxqp", {}),
    ("friction_benchmark.toml acrobot", "examples/friction_benchmark.toml", "acrobot", "boxqp",
     {"robot_file": "realaigym_c1_rigid", "plant_robot_file": "realaigym_c1", "control_dt": 0.002}),
    ("friction_exact.toml pendubot", "examples/friction_exact.toml", "pendubot", "boxqp", {}),
    # (the 500 Hz configuration has its own file since session 10: the same configuration as
    # friction_exact.toml with --control-dt 0.002 was)
    ("friction_exact.toml 500 Hz", "examples/friction_exact_500hz.toml", "acrobot", "boxqp", {}),
    ("quadrotor_floor.toml", "examples/quadrotor_floor.toml", "planar_quadrotor", "boxqp", {}),
    # (added in session 11, frozen then)
    ("arm_qd16.toml acrobot", "examples/arm_qd16.toml", "acrobot", "boxqp", {}),
    # (added in issue 23 item 5's comparison on the arm, frozen then)
    ("arm_model_estimation.toml pendubot", "examples/arm_model_estimation.toml", "pendubot", "boxqp", {}),
    # (added in issue 22 item 2's friction and damping campaign, frozen then)
    ("friction_damping_500hz.toml acrobot", "examples/friction_damping_500hz.toml", "acrobot", "boxqp", {}),
    ("test_cold_start", "[run]\ncold_multistart = true\nkeep_failed_cold_plan = true\n", "pendubot", "boxqp", {}),
    ("test_constrained", "[constraints]\nqd_max = 16\nx_max = { q1 = 4.0 }\ntol = 1e-4\n", "pendubot", "boxqp",
     {}),
    ("test_controller_options between",
     '[run]\nff_interp = true\nbetween = "hold"\ncold_gap = 0.05\ncontrol_dt = 0.002\n', "pendubot", "boxqp", {}),
    ("test_controller_options observer",
     "[run]\ncontrol_dt = 0.002\nobserver_gain = 0.1\nobserver_q_gain = 0.25\ndelay_max_steps = 5\n"
     "[estimation]\nenabled = false\n", "pendubot", "boxqp", {}),
    ("test_mpc", "[acrobot]\nu_max = 2.0\n[run]\nstep_iterations = 3\n", "acrobot", "boxqp", {}),
    ("test_solver", "[run]\ntime_budget = 0.004\n", "pendubot", "boxqp", {}),
    ("every [run] key",
     "[run]\nhorizon = 120\ndt = 0.02\nduration = 3.0\nfirst_iterations = 50\nstep_iterations = 3\n"
     "second_order = false\nterminal_slide = false\ncontrol_dt = 0.005\nreplan_every = 2\n"
     "plan_interpolation = \"linear\"\nfriction_step = \"implicit\"\nwarm_start_rescue = 5.0\n"
     "rescue_iterations = 30\nrescue_scales = [0.5, 0.2]\ntime_budget = 0.01\nlatency = 0.01\n"
     "planner = \"sync\"\ncold_multistart = true\nkeep_failed_cold_plan = true\nff_interp = true\n"
     "between = \"hold\"\ncold_gap = 0.1\nobserver_gain = 0.2\nobserver_q_gain = 0.3\ndelay_max_steps = 3\n"
     "wrap_on_start = true\nrewrap = 0.5\n[plant]\nsubsteps = 4\n[estimation]\nenabled = false\n"
     "[pendubot]\nu_max = 4.0\nu_min = -3.0\nP = [1.0, 1.0, 0.1, 0.1]\nR = [0.5]\nP_N = [10.0, 10.0, 1.0, 1.0]\n"
     "hold_P = [2.0, 2.0, 0.2, 0.2]\nhold_enter = [0.1, 0.1, 0.5, 0.5]\nhold_exit = [0.3, 0.3, 1.0, 1.0]\n"
     "x0 = [0.1, 0.0, 0.0, 0.0]\n[constraints]\nx_min = { q1 = -1.0 }\nx_max = { qd1 = 9.0 }\n",
     "pendubot", "boxqp", {}),
    ("vel filter", "[run]\ncontrol_dt = 0.002\nvel_filter_tau = 0.01\n[estimation]\nenabled = false\n",
     "acrobot", "boxqp", {}),
    ("every [estimation] key",
     "[estimation]\nidentify = true\nfilter = true\nq_std = 2e-3\nqd_std = 2e-2\naccel_std = 0.2\ntorque_std = 0.2\n"
     "prior_rel_std = 0.3\ndamping_prior_std = 0.2\nwindow = 5\nupdate_every = 7\nmin_intervals = 3\nfriction = true\n"
     "friction_slope = 12.0\nfriction_prior_std = 0.2\nidentification_slope = 50.0\nfilter_friction = true\n"
     "filter_friction_walk = 2e-4\nrotor = true\nrotor_prior_std = 2e-3\nidentify_base = false\nfriction_rate = 0.1\n"
     "freeze_after = 2.0\nbias = true\nbias_walk_std = 0.03\nbias_prior_std = 0.4\nfilter_every_period = true\n",
     "acrobot", "boxqp", {"control_dt": 0.002}),  # (filter_every_period needs control_dt < dt since session 10)
    ("terminal_slide", "[run]\nterminal_slide = true\nlatency = \"measured\"\nplanner = \"thread\"\n", "pendubot",
     "boxqp", {"hold": False}),
    ("setting = paper", "", "pendubot", "boxqp", {"setting": "paper", "controller_integrator": "rk4"}),
]


def plain(v):
    """JSON-able form of a configuration value (dataclasses by field, enums by value, arrays as lists)."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {"__type__": type(v).__name__, **{f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}}
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [plain(a) for a in v]
    if isinstance(v, dict):
        return {str(k): plain(a) for k, a in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if isinstance(v, (np.floating, np.integer)):
        return plain(v.item())
    return v


def flat(cfg) -> dict:
    """plain(cfg) of a SwingupConfig with its groups (ddp_runtime.run_options) spread back into the
    flat keywords the snapshots were frozen with (FIELD_PATHS: keyword -> (group, attribute))."""
    from ddp_runtime.run_options import FIELD_PATHS, GROUPS
    out = plain(cfg)
    groups = {g: out.pop(g) for g in GROUPS}
    for keyword, (g, a) in FIELD_PATHS.items():
        out[keyword] = groups[g][a]
    return out


def snapshot(tmp_dir: Path) -> dict:
    from ddp_runtime.experiments import load_config, make_config
    from ddp_runtime.realaigym.presets import load_preset, preset_names
    out = {}
    for i, (name, text, model, method, kw) in enumerate(CASES):
        if text.startswith("examples/"):
            path = ROOT / text
        elif text:
            path = tmp_dir / f"case{i}.toml"
            path.write_text(text)
        else:
            path = None
        cfg = make_config(model, method, load_config(path), **kw)
        out[f"config: {name}"] = flat(cfg)
    for preset in preset_names():
        for robot in ("pendubot", "acrobot"):
            out[f"preset: {preset}.{robot}"] = plain(load_preset(preset, robot))
    return out


if __name__ == "__main__":
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        snap = snapshot(Path(d))
    if "--write" in sys.argv:
        SNAPSHOT_FILE.write_text(json.dumps(snap, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(snap)} snapshots to {SNAPSHOT_FILE}")
    else:
        print(json.dumps(snap, indent=1, sort_keys=True)[:2000])
