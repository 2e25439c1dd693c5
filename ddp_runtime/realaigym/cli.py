"""python -m ddp_runtime realaigym performance|robustness|global|hardware --robot R --out D [...]

Runs the project's DDP entry (ddp_controller.py) through the RealAIGym re-implementation and
writes, atomically, into D:
  scores.json       overall score, each test's score and each level's result (robustness), criteria
  runs.jsonl        one summary per run, streamed as runs finish (an interrupted campaign resumes:
                    runs already there are not run again)
  trajectory.csv    performance / global: the benchmark's columns (time, pos_meas1, pos_meas2,
                    vel_meas1, vel_meas2, tau_con1, tau_con2; true state, applied torque)
  trajectories/     robustness with --save-trajectories: one CSV per run (written by the worker:
                    with a remote Dask cluster, D must be on a filesystem the workers share)
  figure.png        time series (performance, global) or success per level (robustness)
  comparison.md     side by side with the published leaderboard entries (reference.py)

hardware: the ICRA 2025 hardware stage simulated as its code runs it (hardware.py: model 1.0 with
friction, 10 resets of 1 s by the PID, a forced reset above 20 rad/s or 3.5 pi, the safety stop at
25 rad/s or 4 pi, measurement noise and delay, score = uptime of the measured state / 60 s);
--seeds A-B runs several seeds (campaign runner), the score file holds the best and the mean;
with one seed trajectory.csv holds its rows (the reading, the torque, the true state, in_reset),
with several trajectories/trajectory_seed{S}.csv.

library: a plan library of the preset's restarts (ddp_runtime/plan_library.py, library.py): --states N
start states where the v3 reset hands the arm back (seeded by --seed), each one's best start; written
to D/{preset}_{robot}.npz (the preset key plan_library takes it).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

from ..argtypes import nonnegative_float, nonnegative_int, positive_int
from . import reference

ROBOTS = ("pendubot", "acrobot")


def _scheduler(text: str) -> str:
    if not text.startswith("tcp://") or ":" not in text[len("tcp://"):]:
        raise argparse.ArgumentTypeError(f"expected tcp://HOST:PORT, got {text!r}")
    return text


def add_realaigym_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("realaigym", help="the RealAIGym double-pendulum benchmark (v2 performance / "
                                                "robustness, v3 global) with the DDP controller",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("benchmark", choices=("performance", "robustness", "global", "hardware", "library"))
    p.add_argument("--robot", choices=ROBOTS, required=True)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--workers", type=positive_int, default=1, help="local worker processes (default 1)")
    p.add_argument("--scheduler", type=_scheduler, help="run on a Dask cluster: tcp://HOST:PORT of its scheduler")
    p.add_argument("--save-trajectories", action="store_true", help="robustness: one CSV per run")
    p.add_argument("--seed", type=nonnegative_int, default=0,
                   help="seed of the noise / perturbation / reset draws (default 0; another for a held-out check)")
    p.add_argument("--preset", default="tuned", metavar="NAME",
                   help="the DDP entry's configuration: a preset of ddp_runtime/realaigym/presets.toml "
                        "(tuned: the benchmark configuration, default; baseline: the entry as first measured)")
    p.add_argument("--preset-file", type=Path, default=None, metavar="FILE",
                   help="read --preset from this TOML file instead (tables [NAME.pendubot], [NAME.acrobot])")
    # the preset overrides: the schema's options of these names (flags, types, old flags refused)
    from ..options_schema import add_flag, add_old_flags, option
    for o in (option(k) for k in OVERRIDES):
        add_flag(p, o, "override the preset: " + o.help, boolean_optional=True)
    add_old_flags(p, [option(k) for k in OVERRIDES])
    p.add_argument("--controller", choices=("ddp", "zero"), default="ddp",
                   help="the entry: the project's DDP controller (default) or zero torque (a harness check)")
    p.add_argument("--tests", type=_tests, default=None, metavar="T1,T2",
                   help="robustness: run only these tests (comma-separated from model, vel_noise, torque_noise, "
                        "response, delay, perturbation); the overall score then stays unset")
    p.add_argument("--seeds", type=_seeds, default=None, metavar="A-B",
                   help="hardware: the seeds to run (A-B inclusive or A,B,...; default: --seed)")
    p.add_argument("--hw-vel-noise", type=nonnegative_float, default=None, metavar="RAD_S",
                   help="hardware: velocity noise sigma [rad/s] (default: the per-robot estimate, hardware.VEL_NOISE)")
    p.add_argument("--hw-delay", type=nonnegative_float, default=None, metavar="S",
                   help="hardware: measurement delay [s] (default 0.006, the estimate)")
    p.add_argument("--hw-pos-quantum", type=nonnegative_float, default=None, metavar="RAD",
                   help="hardware: position quantisation [rad] (default 25/65536, the motors'; 0: none)")
    p.add_argument("--hw-substeps", type=positive_int, default=None, metavar="N",
                   help="hardware: RK4 steps of the plant per 2 ms call (default 4)")
    p.add_argument("--states", type=positive_int, default=None, metavar="N",
                   help="library: the number of start states (default 1200)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _seeds(text: str):
    from ..argtypes import seeds
    return seeds(text)


def _hardware_options(args):
    from .hardware import HardwareOptions
    kw = {k: v for k, v in (("vel_noise", args.hw_vel_noise), ("delay_s", args.hw_delay),
                            ("pos_quantum", args.hw_pos_quantum), ("substeps", args.hw_substeps)) if v is not None}
    return HardwareOptions(**kw)


#: the preset keys the command line overrides (flags of the same names as the swing-up's)
OVERRIDES = ("between", "vel_filter_tau", "filter_plan", "observer_gain", "dt", "replan_every", "ff_interp",
             "cold_multistart", "wrap_on_start", "rewrap", "cold_gap", "delay_max_steps", "latency", "planner", "qd_max",
             "margin", "step_iterations", "second_order", "ilqr_replans", "warm_start_choice", "time_budget",
             "restart_multistart", "restart_candidates", "restart_candidates_beside",
             "ilqr_candidates", "restart_candidate_rank", "plan_library")


def _tests(text: str) -> tuple:
    from .campaigns import TESTS
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in names if t not in TESTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown test(s) {', '.join(bad) or text!r}; choose from {', '.join(TESTS)}")
    return names


def _factory(args):
    if args.controller == "zero":
        from .simulate import ZeroFactory
        return ZeroFactory()
    from .presets import load_preset, with_overrides
    f = load_preset(args.preset, args.robot, args.preset_file)
    from ..options_schema import option
    return with_overrides(f, **{k: getattr(args, option(k).dest, None) for k in OVERRIDES})


def cmd_realaigym(args) -> int:
    from ..campaign import CampaignError
    from ..io import OutputDirError
    try:
        return _run(args)
    except (CampaignError, OutputDirError, ValueError, OSError) as exc:
        print(f"python -m ddp_runtime realaigym: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"python -m ddp_runtime realaigym: interrupted; finished runs are kept in {args.out}/runs.jsonl "
              f"(the same command resumes)", file=sys.stderr)
        return 130


def _run(args) -> int:
    from ..latency import format_calls
    from ..io import ensure_dir, write_csv, write_json, write_text
    from ..results import GlobalScore, PerformanceScore, RobustnessScore
    from . import campaigns as C
    factory = _factory(args)  # a bad preset fails before anything is written
    if args.states is not None and args.benchmark != "library":
        raise ValueError("--states: only with library")
    if args.benchmark == "library":  # (the preset's own library is not needed to build one)
        return _run_library(args, factory)
    if args.controller == "ddp":
        from .ddp_controller import check_library
        check_library(factory)
    if args.benchmark == "hardware":
        return _run_hardware(args, factory)
    hw_flags = [f for f, v in (("--seeds", args.seeds), ("--hw-vel-noise", args.hw_vel_noise),
                               ("--hw-delay", args.hw_delay), ("--hw-pos-quantum", args.hw_pos_quantum),
                               ("--hw-substeps", args.hw_substeps)) if v is not None]
    if hw_flags:
        raise ValueError(f"{', '.join(hw_flags)}: only with the hardware benchmark")
    out = ensure_dir(args.out)
    if args.benchmark == "performance":
        specs = C.performance_specs(args.robot)
    elif args.benchmark == "global":
        specs = C.global_specs(args.robot, args.seed)
    else:
        specs = C.robustness_specs(args.robot, args.seed)
        if args.tests:
            specs = [s for s in specs if s.test in args.tests]
    single = args.benchmark != "robustness"
    tdir = None
    if args.save_trajectories and not single:
        tdir = str(ensure_dir(out / "trajectories").resolve())
    jobs = [C.Job(factory, s, tdir, return_trajectory=single) for s in specs]
    from dataclasses import asdict
    config = asdict(factory) if args.controller == "ddp" else None
    # what a stored run's result depends on beyond its key: a changed one is not resumed
    results, wall = _campaign(args, jobs, out, f"realaigym {args.benchmark} {args.robot}",
                              _fingerprint(args, config, seed=args.seed))
    meta = {"robot": args.robot, "benchmark": args.benchmark, "seed": args.seed, "controller": args.controller,
            "preset": args.preset if args.controller == "ddp" else None,
            "preset_file": str(args.preset_file) if args.preset_file else None, "controller_config": config,
            "workers": args.workers,
            "scheduler": args.scheduler, "tests_run": list(args.tests) if args.tests else None, "runs": len(results), "campaign_wall_s": wall,
            "run_wall_s_sum": sum(r["wall_s"] for r in results), "reference_source": reference.SOURCE}
    if single:
        r = results[0]
        rows = r.pop("trajectory", None)
        if rows is not None:
            write_csv(out / "trajectory.csv", list(C.TRAJECTORY_COLUMNS), _np(rows))
        if args.benchmark == "performance":
            terms = None
            if r["criteria"]:
                from .scoring import score_terms
                terms = score_terms(r["criteria"])
            scores = PerformanceScore(**meta, score=r["score"], success=r["success"], error=r["error"],
                                      calls=r.get("calls"), criteria=r["criteria"], terms=terms,
                                      max_abs_qd=r.get("max_abs_qd"))
        else:
            scores = GlobalScore(**meta, score=r["score"], success=r["success"], error=r["error"],
                                 calls=r.get("calls"), uptime_s=r["uptime"], resets=r["resets"],
                                 max_abs_qd=r.get("max_abs_qd"))
        write_json(out / "scores.json", scores)
        if rows is not None:
            _figure_timeseries(out / "figure.png", _np(rows), args)
        write_text(out / "comparison.md", _comparison(args, scores, factory))
        calls = f" [{format_calls(r['calls'])}]" if r.get("calls") else ""
        qd = f" max|qd| {r['max_abs_qd']:.2f} rad/s" if r.get("max_abs_qd") is not None else ""
        print(f"realaigym {args.benchmark} {args.robot}: score {r['score']:.4f} "
              f"(success {r['success']}){qd}{_missed(r)} wall {wall:.1f} s{calls} -> {out}")
        return 0
    agg = C.robustness_scores(results)
    scores = RobustnessScore(**meta, **agg)
    write_json(out / "scores.json", scores)
    _figure_robustness(out / "figure.png", agg, args)
    write_text(out / "comparison.md", _comparison(args, scores, factory))
    tests = " ".join(f"{k} {v:.3f}" for k, v in agg["tests"].items())
    ov = "incomplete" if agg["overall"] is None else f"{agg['overall']:.3f}"
    calls = f" [{format_calls(agg['calls'], merged=True)}]" if agg["calls"].get("runs") else ""
    print(f"realaigym robustness {args.robot}: overall {ov} ({tests}) wall {wall:.1f} s{calls} -> {out}")
    return 0


def _missed(r: dict) -> str:
    """A paced run's (the thread planner's) periods without a call: its calls overran them."""
    return f" missed periods {r['missed_periods']}" if r.get("missed_periods") is not None else ""


def _fingerprint(args, config, **more) -> str:
    """What a campaign's stored runs depend on beyond their keys (the controller, its configuration
    and ``more``): runs.jsonl rows of another fingerprint are not resumed."""
    what = {"controller": args.controller, "config": config, **more}
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _campaign(args, jobs, out, desc: str, fingerprint: str) -> tuple[list, float]:
    """The jobs through the campaign runner (resuming out/runs.jsonl); their results and the wall time (s)."""
    from ..campaign import run_campaign
    from . import campaigns as C
    t0 = time.perf_counter()
    results = run_campaign(C.run_job, jobs, key=C.job_key, workers=args.workers, scheduler=args.scheduler,
                           jsonl=out / "runs.jsonl", progress=not args.no_progress, desc=desc, config=fingerprint)
    return results, time.perf_counter() - t0


def _run_library(args, factory) -> int:
    """realaigym library: the preset's plan library from --states start states (library.py), through
    the campaign runner (resuming D/entries_{preset}_{robot}.jsonl); D/{preset}_{robot}.npz."""
    from dataclasses import asdict
    from ..campaign import run_campaign
    from ..io import ensure_dir
    from ..plan_library import save_library
    from . import library as L
    if args.controller != "ddp":
        raise ValueError("library: only for the DDP entry (--controller ddp)")
    n = args.states if args.states is not None else L.DEFAULT_STATES
    out = ensure_dir(args.out)
    states = L.reset_states(args.robot, n, args.seed)
    config = asdict(L.builder_factory(factory))
    fp = _fingerprint(args, config, seed=args.seed, states=n)
    t0 = time.perf_counter()

    def run(fn, specs):
        return run_campaign(fn, specs, key=lambda s: s.key, workers=args.workers, scheduler=args.scheduler,
                            jsonl=out / f"entries_{args.preset}_{args.robot}.jsonl", progress=not args.no_progress,
                            desc=f"realaigym library {args.robot}", config=fp)
    meta = {"robot": args.robot, "preset": args.preset, "states": n, "seed": args.seed,
            "sampler": "v3 reset hand-backs (ddp_runtime/realaigym/library.py)"}
    lib = L.build_library(factory, states, run, meta)
    path = save_library(out / f"{args.preset}_{args.robot}.npz", lib)
    print(f"realaigym library {args.robot}: {lib.n} entries, wall {time.perf_counter() - t0:.1f} s -> {path}")
    return 0


def _run_hardware(args, factory) -> int:
    """realaigym hardware: one run per seed through the campaign runner; scores.json (HardwareScore)."""
    from dataclasses import asdict
    from ..io import ensure_dir, write_csv, write_json, write_text
    from ..latency import format_calls, merge_reports
    from ..results import HardwareScore
    from . import campaigns as C
    if args.tests:
        raise ValueError("--tests: only with the robustness benchmark")
    options = _hardware_options(args)
    seeds = args.seeds if args.seeds is not None else (args.seed,)
    out = ensure_dir(args.out)
    single = len(seeds) == 1
    tdir = None if single else str(ensure_dir(out / "trajectories").resolve())
    jobs = [C.Job(factory, s, tdir, return_trajectory=single) for s in C.hardware_specs(args.robot, seeds, options)]
    config = asdict(factory) if args.controller == "ddp" else None
    # the seeds are the runs' keys: the same options and controller resume, whatever seeds were run before
    results, wall = _campaign(args, jobs, out, f"realaigym hardware {args.robot}",
                              _fingerprint(args, config, hardware=asdict(options)))
    rows = results[0].pop("trajectory", None) if single else None
    if rows is not None:
        write_csv(out / "trajectory.csv", list(C.HARDWARE_COLUMNS), _np(rows))
    agg = C.hardware_aggregate(results)
    keys = ("seed", "score", "uptime", "n_swingups", "forced_resets", "safety_stop", "error", "t_end",
            "max_abs_qd", "max_abs_qd_measured", "wall_s", "resets")
    per_seed = [{k: r.get(k) for k in keys} for r in results]
    calls = merge_reports(r.get("calls") for r in results)
    scores = HardwareScore(robot=args.robot, benchmark="hardware", seed=seeds[0], controller=args.controller,
                           preset=args.preset if args.controller == "ddp" else None,
                           preset_file=str(args.preset_file) if args.preset_file else None, controller_config=config,
                           workers=args.workers, scheduler=args.scheduler, tests_run=None, runs=len(results),
                           campaign_wall_s=wall, run_wall_s_sum=sum(r["wall_s"] for r in results),
                           reference_source=reference.HARDWARE_SOURCE, score=agg["best"], mean_score=agg["mean"],
                           seeds=seeds, per_seed=per_seed, options=asdict(options),
                           calls=calls if calls.get("runs") else None)
    write_json(out / "scores.json", scores)
    if rows is not None:
        _figure_hardware(out / "figure.png", _np(rows), results[0], args)
    else:
        _figure_hardware_seeds(out / "figure.png", results, args)
    write_text(out / "comparison.md", _comparison_hardware(args, scores, factory))
    for r in results:
        stop = f" safety stop at {r['safety_stop']['t']:.2f} s" if r["safety_stop"] else ""
        err = f" error: {r['error']}" if r["error"] else ""
        c = f" [{format_calls(r['calls'])}]" if r.get("calls") else ""
        print(f"realaigym hardware {args.robot} seed {r['seed']}: score {r['score']:.4f} (uptime {r['uptime']:.2f} s, "
              f"{r['n_swingups']} swing-ups, {len(r['resets'])} resets of which {r['forced_resets']} forced){stop}{err} "
              f"{_missed(r)} run wall {r['wall_s']:.1f} s{c}")
    print(f"realaigym hardware {args.robot}: best {agg['best']:.4f} mean {agg['mean']:.4f} over {len(results)} "
          f"seed(s) wall {wall:.1f} s -> {out}")
    return 0


def _comparison_hardware(args, scores, factory) -> str:
    ours = (f"this project's DDP (preset {args.preset}, latency {factory.latency.describe()})"
            if args.controller == "ddp" else "zero torque (harness check)")
    lines = [f"# RealAIGym ICRA 2025 hardware stage ({args.robot}): SIMULATED here, published: real robots", "",
             "| entry | best | average |", "|---|---|---|"]
    entries = {k + " (real robot)": v for k, v in reference.HARDWARE_ICRA2025[args.robot].items()}
    entries[ours + f" (simulated, seeds {','.join(map(str, scores.seeds))})"] = (scores.score, scores.mean_score)
    for name, (b, m) in sorted(entries.items(), key=lambda kv: -kv[1][0]):
        lines.append(f"| {name} | {b:.3f} | {m:.3f} |")
    lines += ["", f"Published figures: {reference.HARDWARE_SOURCE}.", ""]
    return "\n".join(lines)


def _figure_hardware(path: Path, rows, result: dict, args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..plots import save_png
    from . import hardware as H
    from ..arm.height_rule import end_effector_height
    from .scoring import height_line
    p = H.hardware_params()
    T, Y, U = rows[:, 0], rows[:, 1:5], rows[:, 5:7]
    fig, ax = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    ax[0].plot(T, Y[:, 0], lw=0.7, label="q1 (reading)")
    ax[0].plot(T, Y[:, 1], lw=0.7, label="q2 (reading)")
    for v in (H.POS_LIMIT, -H.POS_LIMIT):
        ax[0].axhline(v, color="tab:orange", ls="--", lw=0.7)
    ax[0].set_ylabel("rad")
    ax[1].plot(T, Y[:, 2], lw=0.5, label="qd1 (reading)")
    ax[1].plot(T, Y[:, 3], lw=0.5, label="qd2 (reading)")
    for v, c, lab in ((H.VEL_LIMIT, "tab:orange", "forced reset"), (H.SAFETY_VEL, "tab:red", "safety stop")):
        ax[1].axhline(v, color=c, ls="--", lw=0.7, label=lab)
        ax[1].axhline(-v, color=c, ls="--", lw=0.7)
    ax[1].set_ylabel("rad/s")
    ax[2].plot(T, U[:, 0], lw=0.6, label="u1")
    ax[2].plot(T, U[:, 1], lw=0.6, label="u2")
    ax[2].set_ylabel("N m")
    y = end_effector_height(Y, p.l1, p.l2)
    ax[3].plot(T, y, lw=0.7, label="end-effector height (reading)")
    ax[3].axhline(height_line(p), color="k", ls="--", lw=0.8, label="0.9 (l1 + l2)")
    ax[3].set_ylabel("m")
    ax[3].set_xlabel("t [s]")
    for r in result["resets"]:
        t1 = r.get("t_end", T[-1] if len(T) else r["t_start"])
        for a in ax:
            a.axvspan(r["t_start"], t1, color="tab:red" if r["forced"] else "0.6", alpha=0.2, lw=0)
    for a in ax:
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=0.3)
    stop = f", safety stop at {result['safety_stop']['t']:.2f} s" if result["safety_stop"] else ""
    fig.suptitle(f"Simulated ICRA 2025 hardware stage, {args.robot}, seed {result['seed']}: score "
                 f"{result['score']:.3f} (resets grey, forced red{stop})")
    fig.tight_layout()

    save_png(fig, path, dpi=90)
    plt.close(fig)


def _figure_hardware_seeds(path: Path, results: list, args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..plots import save_png
    fig, ax = plt.subplots(figsize=(8, 4))
    seeds = [r["seed"] for r in results]
    ax.bar([str(s) for s in seeds], [r["score"] for r in results], color="tab:blue", label="simulated (this entry)")
    for name, (best, mean) in reference.HARDWARE_ICRA2025[args.robot].items():
        ax.axhline(best, lw=0.8, ls="--", color="k" if name == "AcadosMPC" else "0.6")
        ax.text(len(seeds) - 0.5, best, f"{name} best {best:.3f} (real)", fontsize=7, va="bottom", ha="right")
    ax.set_xlabel("seed")
    ax.set_ylabel("score (uptime / 60 s)")
    ax.set_ylim(0, 1)
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"Simulated ICRA 2025 hardware stage, {args.robot}")
    fig.tight_layout()

    save_png(fig, path, dpi=90)
    plt.close(fig)


def _np(rows):
    import numpy as np
    return np.asarray(rows, dtype=float)


def _comparison(args, scores, factory=None) -> str:
    """comparison.md: the measured score (a ddp_runtime.results score) beside the published ones."""
    robot = args.robot
    if args.controller == "ddp":
        f = factory
        filt = (f", vel filter {f.vel_filter_tau:g} s{' (plan too)' if f.filter_plan else ''}" if f.vel_filter_tau else "")
        filt += f", observer {f.observer_gain:g}" if f.observer_gain else ""
        ours = f"this project's DDP (preset {args.preset}, {f.between.value}{filt})"
    else:
        ours = "zero torque (harness check)"
    lines = [f"# RealAIGym {args.benchmark} ({robot})", ""]
    if args.benchmark == "performance":
        entries = dict(reference.PERFORMANCE_V2[robot])
        entries[ours + " (measured here)"] = scores.score
        lines += ["| entry | v2 performance score |", "|---|---|"]
        for name, s in sorted(entries.items(), key=lambda kv: -kv[1]):
            lines.append(f"| {name} | {s:.4f} |")
        c = scores.criteria
        if c:
            lines += ["", "| criterion | value | tanh(pi c / n) |", "|---|---|---|"]
            for k, term in scores.terms.items():
                v = getattr(c, k)
                lines.append(f"| {k} | {float('inf') if v is None else v:.6g} | {term:.4f} |")
    elif args.benchmark == "global":
        entries = dict(reference.GLOBAL_V3[robot])
        entries[ours + " (measured here)"] = scores.score
        lines += ["| entry | v3 global score |", "|---|---|"]
        for name, s in sorted(entries.items(), key=lambda kv: -kv[1]):
            lines.append(f"| {name} | {s:.4f} |")
    else:
        from .campaigns import TESTS
        (best_name, best), = reference.ROBUSTNESS_V2[robot].items()
        t = scores.tests
        lines += [f"| test | {ours} | published best: {best_name} |", "|---|---|---|"]
        for k in TESTS:
            lines.append(f"| {k} | {t.get(k, float('nan')):.3f} | {best[k]:.3f} |")
        ov = scores.overall
        lines.append(f"| **overall** | {ov:.3f} | {best['overall']:.3f} |" if ov is not None else
                     f"| **overall** | incomplete | {best['overall']:.3f} |")
    lines += ["", f"Published figures: {reference.SOURCE}.", ""]
    return "\n".join(lines)


def _figure_timeseries(path: Path, rows, args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..plots import save_png
    from .params import leaderboard_params
    from ..arm.height_rule import end_effector_height
    from .scoring import height_line
    p = leaderboard_params(args.robot)
    T, X, U = rows[:, 0], rows[:, 1:5], rows[:, 5:7]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(T, X[:, 0], label="q1")
    ax[0].plot(T, X[:, 1], label="q2")
    ax[0].set_ylabel("rad")
    ax[1].plot(T, X[:, 2], label="qd1")
    ax[1].plot(T, X[:, 3], label="qd2")
    ax[1].set_ylabel("rad/s")
    ax[2].plot(T, U[:, 0], label="u1")
    ax[2].plot(T, U[:, 1], label="u2")
    ax[2].set_ylabel("N m")
    y = end_effector_height(X, p.l1, p.l2)
    ax[3].plot(T, y, label="end-effector height")
    ax[3].axhline(height_line(p), color="k", ls="--", lw=0.8, label="0.9 (l1 + l2)")
    ax[3].set_ylabel("m")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.legend(loc="upper right", fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(f"RealAIGym {args.benchmark}, {args.robot}")
    fig.tight_layout()

    save_png(fig, path, dpi=100)
    plt.close(fig)


def _figure_robustness(path: Path, agg: dict, args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..plots import save_png
    from .campaigns import MODEL_VARS, TESTS
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for ax, test in zip(axes.flat, TESTS):
        lv = agg["levels"].get(test, [])
        if test == "model":
            grid = [[0.0] * 21 for _ in MODEL_VARS]
            for r in lv:
                grid[MODEL_VARS.index(r["param"])][r["level"]] = 1.0 if r["success"] else 0.0
            ax.imshow(grid, aspect="auto", cmap="RdYlGn", vmin=0, vmax=1)
            ax.set_yticks(range(len(MODEL_VARS)), MODEL_VARS)
            ax.set_xlabel("level (0.75 .. 1.25 x, or the absolute range)")
        elif test in ("vel_noise", "torque_noise"):
            ax.bar([r["value"] for r in lv], [r["successes"] / r["runs"] for r in lv],
                   width=0.8 * (lv[1]["value"] - lv[0]["value"]) if len(lv) > 1 else 0.02,
                   color=["tab:green" if r["passed"] else "tab:red" for r in lv])
            ax.axhline(0.5, color="k", lw=0.8, ls="--")
            ax.set_xlabel("sigma")
        else:
            ax.bar([r["value"] for r in lv], [1.0 if r["success"] else 0.0 for r in lv],
                   width=0.8 * (lv[1]["value"] - lv[0]["value"]) if len(lv) > 1 else 0.02,
                   color=["tab:green" if r["success"] else "tab:red" for r in lv])
        s = agg["tests"].get(test)
        ax.set_title(f"{test}: {s:.3f}" if s is not None else test)
    ov = agg["overall"]
    fig.suptitle(f"RealAIGym robustness v2, {args.robot}: overall {ov:.3f}" if ov is not None else args.robot)
    fig.tight_layout()

    save_png(fig, path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:  # for python -m ddp_runtime.realaigym.cli
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime")
    sub = ap.add_subparsers(dest="command", required=True)
    add_realaigym_parser(sub)
    return cmd_realaigym(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
