"""A seeded study of online estimation on any model: the same mismatched, noisy plant swung up
with and without the model's state filter and identification (ddp_runtime.model_estimation).

    python -m ddp_runtime.estimation_study --model cartpole --scale mp=1.3 --set bc=5 \
        --identify mp,bc --meas-std 1e-3,1e-3,1e-2,1e-2 --runs 20 --out results/cartpole_estimation.json

Each run: the model's default swing-up configuration (box-QP, realistic setting) against the plant
with the given parameters (--scale multiplies a default, --set sets one), the measurement noise
of ModelFaults seeded by the run's index; three controllers: nominal (raw measurement, nominal
model), filter (the state filter only) and identify (filter + the named parameters). Prints and
writes (atomically) the success counts and each run's outcome and final estimate.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from .experiments import ConfigError, make_config, run_swingup
from .model_estimation import ModelEstimationOptions
from .model_faults import ModelFaults

ARMS = ("nominal", "filter", "identify")


@dataclass(frozen=True)
class StudyRun:
    arm: str
    seed: int
    success: bool
    t_upright: float | None
    final: list | None  # identified parameters at the end (identify arm)


def run_study(model: str, plant_params, meas_std, identify: tuple, runs: int, method: str = "boxqp",
              arms: tuple = ARMS) -> list[StudyRun]:
    """runs seeded runs of each arm (see the module docstring)."""
    out = []
    for arm in arms:
        kw = {}
        if arm != "nominal":
            kw["model_estimation"] = ModelEstimationOptions(identify=identify if arm == "identify" else (),
                                                            meas_std=meas_std)
        cfg = make_config(model, method, plant_params=plant_params, **kw)
        for seed in range(runs):
            r = run_swingup(cfg, faults=ModelFaults(plant_params=plant_params, meas_std=meas_std, seed=seed))
            me = r.summary.model_estimation
            out.append(StudyRun(arm, seed, bool(r.summary.success), r.summary.t_upright,
                                None if me is None or not me["identify"] else me["final"]))
    return out


def _assignments(items, what):
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--{what} takes NAME=NUMBER, got {item!r}") from None
        if not sep:
            raise ConfigError(f"--{what} takes NAME=NUMBER, got {item!r}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime.estimation_study", description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--scale", action="append", metavar="NAME=FACTOR", help="plant parameter = FACTOR x default")
    ap.add_argument("--set", action="append", metavar="NAME=VALUE", help="plant parameter = VALUE (its unit)")
    ap.add_argument("--identify", default="", help="parameters to identify, comma-separated")
    ap.add_argument("--meas-std", default="1e-3", help="measurement noise std: one number or one per state")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args(argv)
    try:
        from .model import load_model
        m = load_model(args.model, "rk4")
        plant = m.default_params().scaled(**_assignments(args.scale, "scale")).replace(**_assignments(args.set, "set"))
        meas = tuple(float(v) for v in args.meas_std.split(","))
        identify = tuple(n.strip() for n in args.identify.split(",") if n.strip())
        if args.runs < 1:
            raise ConfigError(f"--runs must be >= 1, got {args.runs}")
        results = run_study(args.model, plant, meas if len(meas) > 1 else meas[0], identify, args.runs)
    except (ConfigError, ValueError) as exc:
        print(f"python -m ddp_runtime.estimation_study: error: {exc}", file=sys.stderr)
        return 2
    counts = {a: sum(r.success for r in results if r.arm == a) for a in ARMS}
    for a in ARMS:
        finals = [r.final for r in results if r.arm == a and r.final is not None]
        est = f" final {dict(zip(identify, np.round(np.median(finals, axis=0), 3).tolist()))} (median)" if finals else ""
        print(f"{args.model} {a}: {counts[a]}/{args.runs} swing-ups{est}")
    if args.out:
        from dataclasses import asdict
        from .io import write_json
        write_json(args.out, {"model": args.model, "plant_params": plant.as_dict(), "meas_std": list(meas),
                              "identify": list(identify), "runs": args.runs, "successes": counts,
                              "per_run": [asdict(r) for r in results]})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
