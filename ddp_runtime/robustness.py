"""Robustness campaigns: many seeded closed-loop swing-ups under injected faults (ddp_runtime.faults).

    from ddp_runtime.faults import FaultConfig
    from ddp_runtime.robustness import campaign, sweep
    report = campaign("pendubot", "boxqp", runs=50, faults=FaultConfig(mismatch=0.1, q_noise=1e-3,
                      qd_noise=1e-2, impulse=0.5), seed=0, workers=2, out="results/robustness")

Seeds: run i of a campaign with seed S uses the run seed ``run_seeds(S, K)[i]``, the i-th 32-bit
word of ``numpy.random.SeedSequence(S).generate_state(K)`` (a prefix-stable list: the first runs
of a longer campaign are the runs of a shorter one with the same S). Each run seed feeds
FaultConfig.realize, which spawns one independent stream per fault kind from it. Every run is
computed from its spec alone, and the results are collected in seed order, so a campaign's
results do not depend on the executor or on the number of workers; only the timing fields
(``wall_s``, ``step_ms``, the ``timing`` block) do.

Executors: any ``concurrent.futures.Executor`` (e.g. ``ProcessPoolExecutor``, or a Dask client's
``get_executor()``) runs the picklable top-level ``run_one(RunSpec)``. By default a
``ProcessPoolExecutor`` of ``workers`` processes (spawn start method) is made and shut down.

Command line (hooked into ddp_runtime.cli by ``add_robustness_parser`` / ``cmd_robustness``;
also ``python -m ddp_runtime.robustness robustness ...``):
    python -m ddp_runtime robustness --robot pendubot --method boxqp --runs 50 --out DIR
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .arm.faults import FaultConfig
from .io import ensure_dir, write_json

Z95 = 1.959963984540054  # standard normal 97.5 % quantile
MISMATCH_LEVELS = (0.0, 0.025, 0.05, 0.10)
Q_NOISE_LEVELS = (0.0, 1e-4, 3e-4, 1e-3)  # rad; qd_noise = QD_RATIO * q_noise
QD_RATIO = 10.0  # (rad/s) / rad
#: The project's target campaign (the CLI defaults): factors in [0.9, 1.1], 1 mrad / 10 mrad/s
#: measurement noise, one 0.5 N m pulse of 0.05 s at a random time; no torque noise, no delay.
TARGET_FAULTS = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, impulse=0.5, impulse_duration=0.05)
#: Per-run fields that measure the machine, not the controller (excluded from determinism checks).
TIMING_FIELDS = ("wall_s", "step_ms")


# -- seeds and statistics --------------------------------------------------------------------
def _check_int(name: str, v, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        kind = "positive" if minimum == 1 else "non-negative"
        raise ValueError(f"{name} must be a {kind} integer, got {v!r}")
    return int(v)


def run_seeds(seed: int, runs: int) -> list[int]:
    """The run seeds of a campaign: SeedSequence(seed).generate_state(runs) as ints."""
    seed = _check_int("seed", seed, 0)
    runs = _check_int("runs", runs, 1)
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(runs, dtype=np.uint32)]


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default z); (0, 1) if n = 0."""
    successes = _check_int("successes", successes, 0)
    n = _check_int("n", n, 0)
    if successes > n:
        raise ValueError(f"successes ({successes}) must not exceed n ({n})")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends (round-off otherwise)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def distribution(values) -> dict:
    """n, min, p25, p50, p75, max, mean of the finite values (None entries when there are none)."""
    a = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, **{k: None for k in ("min", "p25", "p50", "p75", "max", "mean")}}
    p25, p50, p75 = np.percentile(a, [25, 50, 75])
    return {"n": int(a.size), "min": float(a.min()), "p25": float(p25), "p50": float(p50), "p75": float(p75),
            "max": float(a.max()), "mean": float(a.mean())}


# -- one run ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSpec:
    """Everything one worker needs (picklable). ``cfg`` is a loaded config dict
    (experiments.load_config; None: the defaults); ``overrides`` go to experiments.make_config."""

    robot: str
    method: str
    seed: int
    faults: FaultConfig = FaultConfig()
    setting: str = "realistic"
    overrides: dict = field(default_factory=dict)
    cfg: dict | None = None
    generated_dir: str | None = None


def _config(spec: RunSpec):
    from .experiments import make_config
    return make_config(spec.robot, spec.method, spec.cfg, setting=spec.setting, **spec.overrides)


def run_one(args) -> dict:
    """One seeded run of a campaign (a RunSpec, or a dict of its fields) -> a small result dict:
    seed, success, t_upright, final_q_error (max |wrapped joint error| at the end, rad),
    final_qd_error (max |joint speed| at the end, rad/s), max_abs_u, bound_violations,
    nonfinite_controls, fallbacks, steps, error (None, or why the run stopped / crashed),
    step_ms {p50, p99}, wall_s, faults (FaultRealization.describe()).
    A run that raises is reported with its error (success False) instead of ending the campaign."""
    from .experiments import run_swingup
    spec = args if isinstance(args, RunSpec) else RunSpec(**args)
    config = _config(spec)
    # faults are drawn on the control grid (one measurement / disturbance row per control period)
    real = spec.faults.realize(spec.seed, config.robot, config.period, config.control_steps, config.plant_params)
    out = {"seed": int(spec.seed)}
    try:
        res = run_swingup(config, progress=False, generated_dir=spec.generated_dir, faults=real)
    except Exception as exc:  # noqa: BLE001 -- one crashed run is a campaign result, not its end
        out.update(success=False, t_upright=None, final_q_error=None, final_qd_error=None, max_abs_u=None,
                   bound_violations=0, nonfinite_controls=0, fallbacks=0, steps=0,
                   error=f"{type(exc).__name__}: {exc}", step_ms={"p50": None, "p99": None}, wall_s=None,
                   faults=real.describe())
        return out
    s = res.summary
    out.update(success=bool(s["success"]), t_upright=s["t_upright"], final_q_error=float(max(s["final_q_error"])),
               final_qd_error=float(max(s["final_qd_error"])), max_abs_u=s["max_abs_u"],
               bound_violations=int(s["bound_violations"]), nonfinite_controls=int(s["nonfinite_controls"]),
               fallbacks=int(s["fallbacks"]), steps=int(s["steps"]), error=s.get("error"),
               step_ms={"p50": s["step_ms"]["p50"], "p99": s["step_ms"]["p99"]}, wall_s=s["wall_s"],
               faults=real.describe())
    return out


# -- execution -------------------------------------------------------------------------------
def _default_executor(workers: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    # spawn: no fork of a process that may hold threads (tqdm's monitor, BLAS pools)
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def execute(specs: list[RunSpec], executor: Executor | None = None, workers: int | None = None,
            progress: bool = True, desc: str = "runs") -> list[dict]:
    """run_one over ``specs`` through ``executor`` (default: a ProcessPoolExecutor of ``workers``
    processes, default min(len(specs), cpu count)); results in the order of ``specs``."""
    if workers is not None:
        workers = _check_int("workers", workers, 1)
    if executor is not None and not isinstance(executor, Executor) and not hasattr(executor, "submit"):
        raise TypeError(f"executor must be a concurrent.futures.Executor, got {type(executor).__name__}")
    if not specs:
        return []
    own = executor is None
    if own:
        executor = _default_executor(workers or max(1, min(len(specs), os.cpu_count() or 1)))
    from tqdm import tqdm
    results: list[dict | None] = [None] * len(specs)
    bar = tqdm(total=len(specs), desc=desc, unit="run", disable=not progress, leave=False)
    ok = 0
    try:
        futures = {executor.submit(run_one, spec): i for i, spec in enumerate(specs)}
        for fut in as_completed(futures):
            r = fut.result()
            results[futures[fut]] = r
            ok += bool(r["success"])
            bar.update(1)
            bar.set_postfix(successes=ok, refresh=False)
    finally:
        bar.close()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    return results  # type: ignore[return-value]


def _prepare(robot, method, setting, overrides, cfg, generated_dir):
    """Validate the run configuration in the caller's process (fail before any worker starts)."""
    from .experiments import ConfigError, Setting, build_plant, load_config
    from .model import load_model
    try:
        setting = Setting(getattr(setting, "value", setting)).value
    except ValueError:
        raise ConfigError(f"unknown setting {setting!r}; choose from {[s.value for s in Setting]}") from None
    overrides = {k: v for k, v in dict(overrides or {}).items() if v is not None}
    for k in ("robot", "method", "setting"):
        if k in overrides:
            raise ValueError(f"overrides must not contain {k!r}; pass it as an argument")
    cfg = load_config() if cfg is None else cfg
    gdir = None if generated_dir is None else str(generated_dir)
    spec = RunSpec(str(getattr(robot, "value", robot)), str(getattr(method, "value", method)), 0,
                   setting=setting, overrides=overrides, cfg=cfg, generated_dir=gdir)
    config = _config(spec)
    load_model(config.robot, config.integrator, config.controller_params, config.dt, gdir)
    build_plant(config, generated_dir=gdir)
    return spec, config


def _check_faults(faults) -> FaultConfig:
    if faults is None:
        return FaultConfig()
    if not isinstance(faults, FaultConfig):
        raise TypeError(f"faults must be a FaultConfig, got {type(faults).__name__}")
    return faults


def aggregate(results: list[dict]) -> dict:
    """Success count and rate with its 95 % Wilson interval, totals, distributions."""
    n = len(results)
    k = sum(bool(r["success"]) for r in results)
    lo, hi = wilson_interval(k, n)
    timing_p50 = [r["step_ms"]["p50"] for r in results]
    return {
        "runs": n, "successes": k, "success_rate": k / n if n else None, "success_rate_ci95": [lo, hi],
        "errors": sum(r.get("error") is not None for r in results),
        "bound_violations": sum(r["bound_violations"] for r in results),
        "nonfinite_controls": sum(r["nonfinite_controls"] for r in results),
        "fallbacks": sum(r["fallbacks"] for r in results),
        "runs_with_fallbacks": sum(r["fallbacks"] > 0 for r in results),
        "max_abs_u": max((r["max_abs_u"] for r in results if r["max_abs_u"] is not None), default=None),
        "t_upright": distribution(r["t_upright"] for r in results if r["success"]),
        "final_q_error": distribution(r["final_q_error"] for r in results),
        "final_qd_error": distribution(r["final_qd_error"] for r in results),
        "timing": {"wall_s_total": float(sum(r["wall_s"] or 0.0 for r in results)),
                   "wall_s": distribution(r["wall_s"] for r in results),
                   "step_ms_p50": distribution(timing_p50),
                   "step_ms_p99_max": max((r["step_ms"]["p99"] for r in results if r["step_ms"]["p99"] is not None),
                                          default=None)},
    }


# -- campaign --------------------------------------------------------------------------------
def campaign(robot, method, runs: int, faults: FaultConfig | None = None, seed: int = 0,
             executor: Executor | None = None, workers: int | None = None, setting="realistic",
             overrides: dict | None = None, progress: bool = True, out=None, cfg: dict | None = None,
             generated_dir=None, figures: bool = True) -> dict:
    """``runs`` seeded swing-ups of ``robot`` with ``method`` under ``faults``; returns the report
    and, with ``out`` (a directory), writes robustness.json (atomically) and, with ``figures``,
    robustness.png. ``overrides`` are experiments.make_config keywords (duration, horizon, ...);
    ``cfg`` a loaded config dict (experiments.load_config)."""
    runs = _check_int("runs", runs, 1)
    seeds = run_seeds(seed, runs)
    faults = _check_faults(faults)
    if workers is not None:
        _check_int("workers", workers, 1)
    base, config = _prepare(robot, method, setting, overrides, cfg, generated_dir)
    out_dir = ensure_dir(out) if out is not None else None  # fail before the runs, not after
    specs = [replace(base, seed=s, faults=faults) for s in seeds]
    results = execute(specs, executor, workers, progress, desc=f"{config.model} {config.method.value}")
    report = {"robot": config.model, "method": config.method.value, "setting": config.setting.value,
              "seed": int(seed), "seed_derivation": "run i: numpy.random.SeedSequence(seed).generate_state(runs)[i]",
              "faults": faults.as_dict(), "config": _config_dict(config)}
    report.update(aggregate(results))
    report["per_run"] = results
    if out_dir is not None:
        write_json(out_dir / "robustness.json", report)
        if figures:
            plot_campaign(report, out_dir / "robustness.png")
    return report


def _config_dict(config) -> dict:
    return {"u_max": config.u_max, "horizon": config.horizon, "dt": config.dt, "duration": config.duration,
            "steps": config.steps, "first_iterations": config.first_iterations,
            "step_iterations": config.step_iterations, "second_order": config.second_order,
            "terminal_slide": config.terminal_slide, "substeps": config.substeps,
            "controller_model": config.integrator.value, "plant": config.plant_kind.value}


def deterministic_view(report: dict) -> dict:
    """``report`` without the fields that measure the machine (timing), for comparisons."""
    out = {k: v for k, v in report.items() if k != "timing"}
    if "per_run" in out:
        out["per_run"] = [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in out["per_run"]]
    return out


# -- sweep -----------------------------------------------------------------------------------
def sweep(robots=("pendubot", "acrobot"), method="boxqp", runs: int = 20, seed: int = 0,
          mismatch_levels=MISMATCH_LEVELS, q_noise_levels=Q_NOISE_LEVELS, qd_ratio: float = QD_RATIO,
          base: FaultConfig | None = None, executor: Executor | None = None, workers: int | None = None,
          setting="realistic", overrides: dict | None = None, progress: bool = True, out=None,
          cfg: dict | None = None, generated_dir=None, figures: bool = True) -> dict:
    """Success rate (with 95 % Wilson interval) against the mismatch level and against the
    measurement-noise level (q_noise, qd_noise = qd_ratio * q_noise), per robot, ``runs`` runs per
    level. The other faults are those of ``base`` (default none: each axis alone); the swept
    field(s) of ``base`` are replaced. Every level uses the same run seeds (common random numbers).
    Writes sweep.json and robustness_curves.png into ``out`` when given."""
    runs = _check_int("runs", runs, 1)
    seeds = run_seeds(seed, runs)
    base = _check_faults(base)
    if workers is not None:
        _check_int("workers", workers, 1)
    if isinstance(robots, str):
        robots = (robots,)
    if not robots:
        raise ValueError("sweep needs at least one robot")
    qd_ratio = float(qd_ratio)
    if not (math.isfinite(qd_ratio) and qd_ratio >= 0):
        raise ValueError(f"qd_ratio must be finite and >= 0, got {qd_ratio!r}")
    axes = {"mismatch": [(float(m), replace(base, mismatch=float(m))) for m in mismatch_levels],
            "noise": [(float(q), replace(base, q_noise=float(q), qd_noise=qd_ratio * float(q)))
                      for q in q_noise_levels]}
    if not all(axes.values()):
        raise ValueError("sweep needs at least one level on each axis")
    prepared = {}
    for robot in robots:
        spec, config = _prepare(robot, method, setting, overrides, cfg, generated_dir)
        prepared[config.model] = (spec, config)
    out_dir = ensure_dir(out) if out is not None else None
    # unique specs: a nominal FaultConfig realises the same run whatever the seed
    keys, specs, index = [], [], {}
    for robot, (spec, _) in prepared.items():
        for axis, levels in axes.items():
            for level, f in levels:
                for s in seeds:
                    key = (robot, f, None if f.nominal else s)
                    if key not in index:
                        index[key] = len(specs)
                        specs.append(replace(spec, seed=s, faults=f))
                    keys.append((robot, axis, level, s, index[key]))
    done = execute(specs, executor, workers, progress, desc="sweep")
    report = {"robots": list(prepared), "method": next(iter(prepared.values()))[1].method.value,
              "setting": next(iter(prepared.values()))[1].setting.value, "seed": int(seed), "runs_per_level": runs,
              "seed_derivation": "run i: numpy.random.SeedSequence(seed).generate_state(runs)[i], same at every level",
              "base_faults": base.as_dict(), "qd_ratio": qd_ratio, "unique_runs": len(specs),
              "config": _config_dict(next(iter(prepared.values()))[1]), "axes": {}}
    for axis, levels in axes.items():
        ax = {"levels": [lv for lv, _ in levels],
              "field": "mismatch" if axis == "mismatch" else "q_noise (qd_noise = qd_ratio * q_noise)",
              "robots": {}}
        for robot in prepared:
            rows = []
            for level, f in levels:
                res = [dict(done[i], seed=s) for (r, a, lv, s, i) in keys if r == robot and a == axis and lv == level]
                agg = aggregate(res)
                rows.append({"level": level, "faults": f.as_dict(),
                             **{k: agg[k] for k in ("runs", "successes", "success_rate", "success_rate_ci95",
                                                    "errors", "bound_violations", "nonfinite_controls", "fallbacks",
                                                    "t_upright", "final_q_error")},
                             "per_run": [{k: r[k] for k in ("seed", "success", "t_upright", "final_q_error",
                                                            "fallbacks", "error")} for r in res]})
            ax["robots"][robot] = rows
        report["axes"][axis] = ax
    if out_dir is not None:
        write_json(out_dir / "sweep.json", report)
        if figures:
            plot_sweep(report, out_dir / "robustness_curves.png")
    return report


# -- figures ---------------------------------------------------------------------------------
def plot_campaign(report: dict, path) -> Path:
    """robustness.png: t_upright histogram (successful runs), final joint error histogram, and
    the success rate with its 95 % Wilson interval."""
    SUCCESS_Q_TOL = 0.1  # rad: the arm's task (codegen/models/arm2r.py success_tol)
    from .plots import new_figure as _new_figure, save_png as _save_png
    fig = _new_figure(figsize=(12, 3.8), layout="constrained")
    a1, a2, a3 = fig.subplots(1, 3, width_ratios=(1, 1, 0.5))
    runs = report["per_run"]
    t_up = [r["t_upright"] for r in runs if r["success"] and r["t_upright"] is not None]
    if t_up:
        a1.hist(t_up, bins=min(20, max(5, len(t_up) // 2)), color="tab:blue", edgecolor="white")
    else:
        a1.text(0.5, 0.5, "no successful run", ha="center", va="center", transform=a1.transAxes)
    a1.set_xlabel("t_upright [s]")
    a1.set_ylabel("runs")
    a1.set_title("time to stay upright (successful runs)")
    err = np.array([r["final_q_error"] for r in runs if r["final_q_error"] is not None], dtype=float)
    if err.size:
        e = np.maximum(err, 1e-8)
        bins = np.logspace(np.floor(np.log10(e.min())), np.ceil(np.log10(max(e.max(), SUCCESS_Q_TOL))) + 1e-9, 25)
        ok = np.array([r["success"] for r in runs if r["final_q_error"] is not None])
        a2.hist([e[ok], e[~ok]], bins=bins, stacked=True, color=["tab:green", "tab:red"],
                label=["success", "failure"], edgecolor="white")
        a2.axvline(SUCCESS_Q_TOL, color="k", ls="--", lw=1, label=f"tolerance {SUCCESS_Q_TOL} rad")
        a2.set_xscale("log")
        a2.legend(fontsize=8)
    else:
        a2.text(0.5, 0.5, "no final error", ha="center", va="center", transform=a2.transAxes)
    a2.set_xlabel("final max |joint error| [rad]")
    a2.set_title("final error to upright")
    rate, (lo, hi) = report["success_rate"], report["success_rate_ci95"]
    a3.bar([0], [rate], color="tab:green", width=0.6)
    a3.errorbar([0], [rate], yerr=[[rate - lo], [hi - rate]], color="k", capsize=8, lw=1.5)
    a3.set_xlim(-1, 1)
    a3.set_ylim(0, 1.05)
    a3.set_xticks([0], [f"{report['successes']}/{report['runs']}"])
    a3.set_ylabel("success rate (95 % Wilson CI)")
    a3.set_title(f"{rate:.0%} [{lo:.0%}, {hi:.0%}]")
    f = report["faults"]
    fig.suptitle(f"{report['robot']}, {report['method']}, {report['setting']}: mismatch {f['mismatch']:g}, "
                 f"noise {f['q_noise']:g} rad / {f['qd_noise']:g} rad/s, impulse {f['impulse']:g} N m, "
                 f"torque noise {f['torque_noise']:g} N m, delay {f['delay_steps']}", fontsize=10)
    return _save_png(fig, path)


def plot_sweep(report: dict, path) -> Path:
    """robustness_curves.png: success rate with 95 % Wilson error bars against each level, one
    line per robot."""
    from .plots import new_figure as _new_figure, save_png as _save_png
    fig = _new_figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    spec = {"mismatch": (100.0, "model mismatch [% of each parameter]"),
            "noise": (1e3, f"measurement noise std: q [mrad], qd = {report['qd_ratio']:g} x q [mrad/s]")}
    for ax, (axis, (scale, label)) in zip(axes, spec.items()):
        data = report["axes"][axis]
        for j, (robot, rows) in enumerate(data["robots"].items()):
            x = np.array([r["level"] for r in rows]) * scale
            y = np.array([r["success_rate"] for r in rows])
            lo = np.array([r["success_rate_ci95"][0] for r in rows])
            hi = np.array([r["success_rate_ci95"][1] for r in rows])
            span = (x.max() - x.min()) or 1.0
            ax.errorbar(x + (j - 0.5) * 0.01 * span, y, yerr=[y - lo, hi - y], marker="o", capsize=4, label=robot)
        ax.set_xlabel(label)
        ax.set_ylim(-0.02, 1.05)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("success rate (95 % Wilson CI)")
    fig.suptitle(f"{report['method']}, {report['setting']} setting, {report['runs_per_level']} runs per level",
                 fontsize=10)
    return _save_png(fig, path)


# -- command line ----------------------------------------------------------------------------
def add_robustness_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``robustness`` subcommand to an argparse subparsers object; returns its parser."""
    from .argtypes import fraction as _fraction
    from .argtypes import nonnegative_float as _nonnegative_float
    from .argtypes import nonnegative_int as _nonnegative_int
    from .argtypes import positive_float as _positive_float
    from .argtypes import positive_int as _positive_int
    from .argtypes import window as _window
    from .runflags import METHODS, ROBOTS, add_run_flags
    t = TARGET_FAULTS
    p = subparsers.add_parser(
        "robustness", help="seeded campaign of swing-ups under model mismatch, noise, impulse and delay",
        description="K seeded closed-loop swing-ups under injected faults; writes robustness.json and "
                    "robustness.png (with --sweep: sweep.json and robustness_curves.png). The defaults are the "
                    "target campaign: parameters scaled by factors in [0.9, 1.1], measurement noise 1e-3 rad / "
                    "1e-2 rad/s, one 0.5 N m impulse of 0.05 s at a random time, no torque noise, no delay.")
    p.add_argument("--robot", choices=ROBOTS + ("both",), default="pendubot",
                   help="pendubot, acrobot, or both (one campaign per robot in OUT/ROBOT; default pendubot)")
    p.add_argument("--method", choices=METHODS, default="boxqp", help="input-constraint handling (default boxqp)")
    p.add_argument("--runs", type=_positive_int, default=50, help="number of seeded runs K (per level with --sweep; "
                   "default 50)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="campaign seed S >= 0; run i uses SeedSequence(S).generate_state(K)[i] (default 0)")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes (default: min(K, number of CPUs))")
    p.add_argument("--mismatch", type=_fraction, default=t.mismatch,
                   help="plant parameter factors uniform in [1-F, 1+F], 0 <= F < 1 (default 0.1)")
    p.add_argument("--damping", type=_nonnegative_float, default=t.damping,
                   help="extra plant damping per joint uniform in [0, B] N m s/rad (default 0)")
    p.add_argument("--q-noise", type=_nonnegative_float, default=t.q_noise,
                   help="std of the measurement noise on the joint angles in rad (default 1e-3)")
    p.add_argument("--qd-noise", type=_nonnegative_float, default=t.qd_noise,
                   help="std of the measurement noise on the joint speeds in rad/s (default 1e-2)")
    p.add_argument("--torque-noise", type=_nonnegative_float, default=t.torque_noise,
                   help="std of the white torque noise on the actuated joint in N m per control period (default 0)")
    p.add_argument("--impulse", type=_nonnegative_float, default=t.impulse,
                   help="magnitude of one torque impulse on the actuated joint in N m, random sign; 0: none "
                        "(default 0.5)")
    p.add_argument("--impulse-duration", type=_positive_float, default=t.impulse_duration,
                   help="duration of the impulse in s (default 0.05)")
    p.add_argument("--impulse-window", type=_window, default=t.impulse_window, metavar="T_LO,T_HI",
                   help="the impulse starts at a time uniform in [T_LO, T_HI] s (default 0.5,4)")
    p.add_argument("--delay-steps", type=_nonnegative_int, default=t.delay_steps,
                   help="actuation delay in control periods (default 0)")
    p.add_argument("--sweep", action="store_true",
                   help="instead of one campaign: success rate vs mismatch (0, 2.5, 5, 10 %%) and vs noise "
                        "(q 0, 1e-4, 3e-4, 1e-3 rad, qd = 10 x q), K runs per level; the other faults are the "
                        "flags' (the swept ones are replaced)")
    add_run_flags(p)
    return p


def _faults_from(args) -> FaultConfig:
    return FaultConfig(mismatch=args.mismatch, damping=args.damping, q_noise=args.q_noise, qd_noise=args.qd_noise,
                       torque_noise=args.torque_noise, impulse=args.impulse,
                       impulse_duration=args.impulse_duration, impulse_window=tuple(args.impulse_window),
                       delay_steps=args.delay_steps)


def cmd_robustness(args) -> int:
    """Run the ``robustness`` subcommand; raises ConfigError / ValueError / OutputDirError /
    GeneratedLibraryError for cli.main to report in one line."""
    from .experiments import load_config
    from .runflags import overrides as run_overrides
    faults = _faults_from(args)
    cfg = load_config(args.config)
    overrides = {k: v for k, v in run_overrides(args).items() if k != "setting"}
    robots = ["pendubot", "acrobot"] if args.robot == "both" else [args.robot]
    figures, progress = not args.no_figures, not args.no_progress
    ensure_dir(args.out)
    if args.sweep:
        rep = sweep(robots, args.method, args.runs, args.seed, base=faults, workers=args.workers,
                    setting=args.setting, overrides=overrides, progress=progress, out=args.out, cfg=cfg,
                    figures=figures)
        for axis, data in rep["axes"].items():
            for robot, rows in data["robots"].items():
                cells = ", ".join(f"{r['level']:g}: {r['successes']}/{r['runs']}" for r in rows)
                print(f"{robot} {rep['method']} {axis}: {cells}")
        print(f"-> {Path(args.out) / 'sweep.json'}")
        return 0
    for robot in robots:
        out = Path(args.out) / robot if len(robots) > 1 else Path(args.out)
        rep = campaign(robot, args.method, args.runs, faults, seed=args.seed, workers=args.workers,
                       setting=args.setting, overrides=overrides, progress=progress, out=out, cfg=cfg,
                       figures=figures)
        lo, hi = rep["success_rate_ci95"]
        t = rep["t_upright"]["p50"]
        print(f"{rep['robot']} {rep['method']} ({rep['setting']}): {rep['successes']}/{rep['runs']} successes = "
              f"{rep['success_rate']:.2f} [95% CI {lo:.2f}, {hi:.2f}] violations={rep['bound_violations']} "
              f"nonfinite={rep['nonfinite_controls']} fallbacks={rep['fallbacks']} errors={rep['errors']} "
              f"t_upright p50={'-' if t is None else f'{t:.2f} s'} -> {out / 'robustness.json'}")
    return 0


def main(argv=None) -> int:
    """``python -m ddp_runtime.robustness robustness ...``: the subcommand on its own, with the
    error handling of ddp_runtime.cli.main."""
    from .experiments import ConfigError
    from .functions import GeneratedLibraryError
    from .io import OutputDirError
    parser = argparse.ArgumentParser(prog="python -m ddp_runtime", description="Robustness campaigns.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_robustness_parser(sub)
    args = parser.parse_args(argv)
    try:
        return cmd_robustness(args)
    except (ConfigError, ValueError, OutputDirError, GeneratedLibraryError) as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    from ddp_runtime.robustness import main as _main  # the importable module, so workers unpickle by name
    sys.exit(_main())
