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

This module defines the runs, their execution, the campaign and the sweep; the statistics are in
ddp_runtime.stats, the figures in ddp_runtime.robustness_plots, the command line
(``python -m ddp_runtime robustness --robot pendubot --method boxqp --runs 50 --out DIR``) in
ddp_runtime.robustness_cli.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field, replace

from .arm.faults import FaultConfig
from .io import ensure_dir, write_json
from .latency import merge_reports
from .results import CampaignResult, CampaignRun
from .stats import check_int as _check_int
from .stats import distribution, run_seeds, wilson_interval

MISMATCH_LEVELS = (0.0, 0.025, 0.05, 0.10)
Q_NOISE_LEVELS = (0.0, 1e-4, 3e-4, 1e-3)  # rad; qd_noise = QD_RATIO * q_noise
QD_RATIO = 10.0  # (rad/s) / rad
#: The project's target campaign (the CLI defaults): factors in [0.9, 1.1], 1 mrad / 10 mrad/s
#: measurement noise, one 0.5 N m pulse of 0.05 s at a random time; no torque noise, no delay.
TARGET_FAULTS = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, impulse=0.5, impulse_duration=0.05)
#: Per-run fields that measure the machine, not the controller (excluded from determinism checks).
TIMING_FIELDS = ("wall_s", "step_ms", "calls")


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


def run_one(args) -> CampaignRun:
    """One seeded run of a campaign (a RunSpec, or a dict of its fields) -> its record
    (ddp_runtime.results.CampaignRun): seed, success, t_upright, final_q_error (max |wrapped joint
    error| at the end, rad), final_qd_error (max |joint speed| at the end, rad/s), max_abs_u,
    bound_violations, nonfinite_controls, fallbacks, steps, error (None, or why the run stopped /
    crashed), step_ms {p50, p99}, wall_s, faults (FaultRealization.describe()), calls (the
    controller's call times by kind, RunSummary.calls; None for a crashed run), and for the arm
    height_rule. A run that raises is reported with its error (success False) instead of ending
    the campaign."""
    from .experiments import run_swingup
    spec = args if isinstance(args, RunSpec) else RunSpec(**args)
    config = _config(spec)
    # faults are drawn on the control grid (one measurement / disturbance row per control period)
    real = spec.faults.realize(spec.seed, config.robot, config.period, config.control_steps, config.plant.params)
    try:
        res = run_swingup(config, progress=False, generated_dir=spec.generated_dir, faults=real)
    except Exception as exc:  # noqa: BLE001 -- one crashed run is a campaign result, not its end
        return CampaignRun(seed=int(spec.seed), success=False, t_upright=None, final_q_error=None,
                           final_qd_error=None, max_abs_u=None, bound_violations=0, nonfinite_controls=0, fallbacks=0,
                           steps=0, error=f"{type(exc).__name__}: {exc}", step_ms={"p50": None, "p99": None},
                           wall_s=None, faults=real.describe(), calls=None)
    return CampaignRun.from_summary(spec.seed, res.summary, real.describe())


# -- execution -------------------------------------------------------------------------------
def _default_executor(workers: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    # spawn: no fork of a process that may hold threads (tqdm's monitor, BLAS pools)
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def execute(specs: list[RunSpec], executor: Executor | None = None, workers: int | None = None,
            progress: bool = True, desc: str = "runs", scheduler: str | None = None) -> list[CampaignRun]:
    """run_one over ``specs`` through ``executor`` (default: a ProcessPoolExecutor of ``workers``
    processes, default min(len(specs), cpu count)), or on the Dask distributed cluster whose
    scheduler is at ``scheduler`` ("tcp://HOST:PORT", ddp_runtime.campaign); results in the order
    of ``specs`` either way."""
    if workers is not None:
        workers = _check_int("workers", workers, 1)
    if scheduler is not None:
        from .campaign import run_campaign
        done = run_campaign(run_one, specs, key=repr, scheduler=scheduler, progress=progress, desc=desc)
        return [CampaignRun.from_json(r) for r in done]  # run_campaign hands back JSON dicts
    if executor is not None and not isinstance(executor, Executor) and not hasattr(executor, "submit"):
        raise TypeError(f"executor must be a concurrent.futures.Executor, got {type(executor).__name__}")
    if not specs:
        return []
    own = executor is None
    if own:
        executor = _default_executor(workers or max(1, min(len(specs), os.cpu_count() or 1)))
    from tqdm import tqdm
    results: list[CampaignRun | None] = [None] * len(specs)
    bar = tqdm(total=len(specs), desc=desc, unit="run", disable=not progress, leave=False)
    ok = 0
    try:
        futures = {executor.submit(run_one, spec): i for i, spec in enumerate(specs)}
        for fut in as_completed(futures):
            r = fut.result()
            results[futures[fut]] = r
            ok += bool(r.success)
            bar.update(1)
            bar.set_postfix(successes=ok, refresh=False)
    finally:
        bar.close()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    return results  # type: ignore[return-value]


def _prepare(robot, method, setting, overrides, cfg, generated_dir):
    """Validate the run configuration in the caller's process (fail before any worker starts)."""
    from .experiments import ConfigError, Setting, build_controller, build_plant, load_config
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
    build_controller(config, gdir)
    build_plant(config, generated_dir=gdir)
    return spec, config


def _check_faults(faults) -> FaultConfig:
    if faults is None:
        return FaultConfig()
    if not isinstance(faults, FaultConfig):
        raise TypeError(f"faults must be a FaultConfig, got {type(faults).__name__}")
    return faults


def aggregate(results: list[CampaignRun]) -> dict:
    """Success count and rate with its 95 % Wilson interval, totals, distributions (the aggregate
    fields of ddp_runtime.results.CampaignResult, as JSON data)."""
    n = len(results)
    k = sum(bool(r.success) for r in results)
    lo, hi = wilson_interval(k, n)
    timing_p50 = [r.step_ms.p50 for r in results]
    return {
        "runs": n, "successes": k, "success_rate": k / n if n else None, "success_rate_ci95": [lo, hi],
        "errors": sum(r.error is not None for r in results),
        "bound_violations": sum(r.bound_violations for r in results),
        "nonfinite_controls": sum(r.nonfinite_controls for r in results),
        "fallbacks": sum(r.fallbacks for r in results),
        "runs_with_fallbacks": sum(r.fallbacks > 0 for r in results),
        "max_abs_u": max((r.max_abs_u for r in results if r.max_abs_u is not None), default=None),
        "t_upright": distribution(r.t_upright for r in results if r.success),
        **_height_rule_aggregate(results),
        "final_q_error": distribution(r.final_q_error for r in results),
        "final_qd_error": distribution(r.final_qd_error for r in results),
        "timing": {"wall_s_total": float(sum(r.wall_s or 0.0 for r in results)),
                   "wall_s": distribution(r.wall_s for r in results),
                   "step_ms_p50": distribution(timing_p50),
                   "step_ms_p99_max": max((r.step_ms.p99 for r in results if r.step_ms.p99 is not None),
                                          default=None),
                   # each kind of call's time over the runs (ddp_runtime.latency.merge_reports): median p50,
                   # largest p99 and max in ms, overruns of the control period summed
                   "calls": merge_reports(r.calls for r in results)},
    }


def _height_rule_aggregate(results: list[CampaignRun]) -> dict:
    """The benchmark's rule over the runs that report it (the arm's): successes, rate, interval."""
    rows = [r.height_rule for r in results if r.height_rule is not None]
    if not rows:
        return {}
    k = sum(bool(h.success) for h in rows)
    lo, hi = wilson_interval(k, len(rows))
    return {"height_rule": {"runs": len(rows), "successes": k, "success_rate": k / len(rows),
                            "success_rate_ci95": [lo, hi], "line_m": rows[0].line_m,
                            "t_swingup": distribution(h.t_swingup for h in rows if h.success)}}


# -- campaign --------------------------------------------------------------------------------
def campaign(robot, method, runs: int, faults: FaultConfig | None = None, seed: int = 0,
             executor: Executor | None = None, workers: int | None = None, setting="realistic",
             overrides: dict | None = None, progress: bool = True, out=None, cfg: dict | None = None,
             generated_dir=None, figures: bool = True, scheduler: str | None = None) -> CampaignResult:
    """``runs`` seeded swing-ups of ``robot`` with ``method`` under ``faults``; returns the report
    (ddp_runtime.results.CampaignResult) and, with ``out`` (a directory), writes robustness.json
    (atomically) and, with ``figures``, robustness.png. ``overrides`` are experiments.make_config
    keywords (duration, horizon, ...);
    ``cfg`` a loaded config dict (experiments.load_config)."""
    runs = _check_int("runs", runs, 1)
    seeds = run_seeds(seed, runs)
    faults = _check_faults(faults)
    if workers is not None:
        _check_int("workers", workers, 1)
    base, config = _prepare(robot, method, setting, overrides, cfg, generated_dir)
    out_dir = ensure_dir(out) if out is not None else None  # fail before the runs, not after
    specs = [replace(base, seed=s, faults=faults) for s in seeds]
    results = execute(specs, executor, workers, progress, desc=f"{config.model} {config.method.value}",
                      scheduler=scheduler)
    report = CampaignResult(
        robot=config.model, method=config.method, setting=config.setting, seed=int(seed),
        seed_derivation="run i: numpy.random.SeedSequence(seed).generate_state(runs)[i]",
        faults=faults.as_dict(), config=_config_dict(config), **aggregate(results), per_run=tuple(results))
    if out_dir is not None:
        write_json(out_dir / "robustness.json", report)
        if figures:
            _plots().plot_campaign(report.to_json(), out_dir / "robustness.png")
    return report


def _config_dict(config) -> dict:
    return {"u_max": config.u_max, "horizon": config.horizon, "dt": config.dt, "duration": config.duration,
            "steps": config.steps, "first_iterations": config.mpc.first_iterations,
            "step_iterations": config.mpc.step_iterations, "second_order": config.solver.second_order,
            "terminal_slide": config.mpc.terminal_slide, "substeps": config.plant.substeps,
            "controller_model": config.integrator.value, "plant": config.plant_kind.value,
            "friction_step": config.friction_step.value, "control_dt": config.period,
            "latency": config.rate.latency.describe(), "planner": config.rate.planner.value}


def deterministic_view(report) -> dict:
    """``report`` (a CampaignResult or its JSON dict) without the fields that measure the machine
    (timing), for comparisons."""
    if hasattr(report, "to_json"):
        report = report.to_json()
    out = {k: v for k, v in report.items() if k != "timing"}
    if "per_run" in out:
        out["per_run"] = [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in out["per_run"]]
    return out


# -- sweep -----------------------------------------------------------------------------------
def sweep(robots=("pendubot", "acrobot"), method="boxqp", runs: int = 20, seed: int = 0,
          mismatch_levels=MISMATCH_LEVELS, q_noise_levels=Q_NOISE_LEVELS, qd_ratio: float = QD_RATIO,
          base: FaultConfig | None = None, executor: Executor | None = None, workers: int | None = None,
          setting="realistic", overrides: dict | None = None, progress: bool = True, out=None,
          cfg: dict | None = None, generated_dir=None, figures: bool = True, scheduler: str | None = None) -> dict:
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
    done = execute(specs, executor, workers, progress, desc="sweep", scheduler=scheduler)
    report = {"robots": list(prepared), "method": next(iter(prepared.values()))[1].method.value,
              "setting": next(iter(prepared.values()))[1].setting.value, "seed": int(seed), "runs_per_level": runs,
              "seed_derivation": "run i: numpy.random.SeedSequence(seed).generate_state(runs)[i], same at every level",
              "base_faults": base.as_dict(), "qd_ratio": qd_ratio, "unique_runs": len(specs),
              "config": _config_dict(next(iter(prepared.values()))[1]), "axes": {},
              # each kind of call's time over the sweep's unique runs (merge_reports; machine timing)
              "timing": {"calls": merge_reports(r.calls for r in done)}}
    for axis, levels in axes.items():
        ax = {"levels": [lv for lv, _ in levels],
              "field": "mismatch" if axis == "mismatch" else "q_noise (qd_noise = qd_ratio * q_noise)",
              "robots": {}}
        for robot in prepared:
            rows = []
            for level, f in levels:
                res = [replace(done[i], seed=s) for (r, a, lv, s, i) in keys
                       if r == robot and a == axis and lv == level]
                agg = aggregate(res)
                rows.append({"level": level, "faults": f.as_dict(),
                             **{k: agg[k] for k in ("runs", "successes", "success_rate", "success_rate_ci95",
                                                    "errors", "bound_violations", "nonfinite_controls", "fallbacks",
                                                    "t_upright", "final_q_error")},
                             "per_run": [{k: getattr(r, k) for k in ("seed", "success", "t_upright", "final_q_error",
                                                                    "fallbacks", "error")} for r in res]})
            ax["robots"][robot] = rows
        report["axes"][axis] = ax
    if out_dir is not None:
        write_json(out_dir / "sweep.json", report)
        if figures:
            _plots().plot_sweep(report, out_dir / "robustness_curves.png")
    return report


def _plots():
    from . import robustness_plots  # matplotlib stays out of the campaign workers' import graph
    return robustness_plots
