"""The measurements of docs/friction.md that the command line cannot express (a controller's
friction law other than its robot file's), as one campaign per call:

    python examples/friction_driver.py TAG ROBOT SEED RUNS SETTING [key=value ...]

SETTING: ``B`` (the benchmark's robot realaigym_c1 as the plant, 500 Hz, 10 s) or ``A<level>``
(the paper arm with Coulomb friction LEVEL N m on both joints, 5 s); noise 1e-3 rad / 1e-2 rad/s,
no mismatch, no impulse, in both. Keys: fs=explicit|implicit (the friction step), kf=S (the
controller's friction law, s/rad), ilqr=1, known=1 (B: the controller's robot file is
realaigym_c1, i.e. it knows cf and the rotor; default realaigym_c1_rigid; A: the controller is told
the plant's cf = LEVEL 2/pi on both joints), config=FILE (a --config file, e.g.
examples/friction_exact.toml), est.FIELD=VALUE (EstimationOptions fields). Writes OUT/TAG_ROBOT/robustness.json (OUT: $FRICTION_OUT, default
results/friction) and prints successes, the benchmark rule's successes, the median final max
joint error and the solver fallbacks. Runs with one worker."""
import os
import sys
import time
from dataclasses import replace

import numpy as np

from ddp_runtime.arm.faults import FaultConfig
from ddp_runtime.experiments import load_config, make_config
from ddp_runtime.robustness import campaign


def _value(v: str):
    if v in ("true", "false"):
        return v == "true"
    return float(v) if any(c in v for c in ".e") else int(v)


def main(argv) -> int:
    tag, robot, seed, runs, setting = argv[0], argv[1], int(argv[2]), int(argv[3]), argv[4]
    kv = dict(a.split("=", 1) for a in argv[5:])
    est = {k[4:]: _value(v) for k, v in kv.items() if k.startswith("est.")}
    ov = dict(friction_step=kv.get("fs", "explicit"), second_order=kv.get("ilqr", "0") != "1")
    if setting == "B":
        ov.update(robot_file="realaigym_c1" if kv.get("known") == "1" else "realaigym_c1_rigid",
                  plant_robot_file="realaigym_c1", control_dt=0.002, duration=10.0)
        faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2)
    else:
        ov.update(duration=5.0)
        faults = FaultConfig(q_noise=1e-3, qd_noise=1e-2, friction=float(setting[1:]))
    cfg = load_config(kv["config"]) if "config" in kv else load_config()
    if "ilqr" not in kv:  # the config file's solver unless the flag says otherwise
        ov.pop("second_order")
    base = make_config(robot, "boxqp", cfg, **ov)
    params = base.controller_params
    if setting != "B" and kv.get("known") == "1":
        cf = float(setting[1:]) * 2 / np.pi
        params = replace(params, cf1=cf, cf2=cf)
    if "kf" in kv:
        params = replace(params, kf=float(kv["kf"]))
        est.setdefault("friction_slope", float(kv["kf"]))
    ov.update(controller_params=params, estimation=replace(base.estimation, **est) if est else base.estimation)
    out = os.path.join(os.environ.get("FRICTION_OUT", "results/friction"), f"{tag}_{robot}")
    t0 = time.time()
    rep = campaign(robot, "boxqp", runs, faults, seed=seed, workers=1, overrides=ov, cfg=cfg, progress=False,
                   out=out, figures=False)
    pr = rep.per_run
    rule = sum(bool(r.height_rule is not None and r.height_rule.success) for r in pr)
    err = np.median([r.final_q_error for r in pr])
    print(f"{tag} {robot} seed {seed} {setting} {kv}: success {rep.successes}/{runs} rule {rule}/{runs} "
          f"median final error {err:.4f} rad, fallbacks {rep.fallbacks} ({time.time() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
