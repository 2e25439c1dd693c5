"""A table of bad inputs everywhere a user can reach: the command line (swingup, reproduce,
robustness), configuration files, the public API and the generated-library loader.

CLI cases: non-zero exit, no traceback, exactly one ``error:`` line on stderr (the last line;
argparse prints its usage lines before it, errors found after parsing print that line alone)
containing the expected text. API / loader cases: the specific exception type and message.
Run with ``-s`` to print the table (case -> message).
"""
from __future__ import annotations

import re

import argparse
import math
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from ddp_runtime import Bounds, CostWeights, PhysicalParams, load_model
from ddp_runtime.experiments import ConfigError, load_config, make_config, run_swingup
from ddp_runtime.ddp import DDPSolver
from ddp_runtime.arm.estimation import EstimationOptions, UnrealizableParameters, params_from_base
from ddp_runtime.arm.faults import FaultConfig
from ddp_runtime.functions import GENERATED_DIR, GeneratedLibraryError, StaleLibraryError, load_library
from ddp_runtime.io import OutputDirError
from ddp_runtime.mpc import MPCOptions
from ddp_runtime.plant import PlantConfig, arm_plant as Plant
from ddp_runtime.problem import Problem
from ddp_runtime.robustness import campaign, sweep
from ddp_runtime.robustness_cli import add_robustness_parser, cmd_robustness
from ddp_runtime.types import SolverOptions

P4, PN4 = [0.01, 0.01, 0, 0], [100, 100, 10, 10]
W = CostWeights.diagonal(P4, [1e-3], PN4)
NAN = float("nan")


#: the schema's refusal of a control weight that is not positive (options_schema: [<model>] R, each > 0)
R_SCHEMA = "R must be a number or one per control (each > 0)"


def _print_table(title: str, rows: list[tuple[str, str]]) -> None:
    width = min(60, max(len(c) for c, _ in rows))
    print(f"\n### {title} ({len(rows)} cases)\n")
    print("| case | message |\n|---|---|")
    for case, msg in rows:
        print(f"| {case:<{width}} | {msg.replace('|', '/')} |")


def _robustness_entry() -> list[str]:
    """``-m ddp_runtime`` once cli.py has the robustness subcommand, else the module's own entry."""
    from ddp_runtime import cli
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return ["-m", "ddp_runtime"] if "robustness" in sub.choices else ["-m", "ddp_runtime.robustness"]


# -- command line ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad_inputs")
    texts = {
        "malformed": "[pendubot\nu_max = 5\n",
        "unknown_key": "[pendubot]\nweight = 5\n",
        "unknown_table": "[crane]\nu_max = 5\n",
        "not_a_table": "pendubot = 5\n",
        "horizon0": "[run]\nhorizon = 0\n",
        "horizon_float": "[run]\nhorizon = 2.5\n",
        "dt_neg": "[run]\ndt = -0.01\n",
        "umax_str": "[pendubot]\nu_max = \"five\"\n",
        "R_neg": "[pendubot]\nR = [-1.0]\n",
        "P_short": "[acrobot]\nP = [1.0, 1.0]\n",
        "iters0": "[run]\nstep_iterations = 0\n",
        "budget0": "[run]\ntime_budget = 0\n",
        "every_nofilter": "[estimation]\nfilter = false\nfilter_every_period = true\n",
        "budget_str": "[run]\ntime_budget = \"fast\"\n",
        "substeps0": "[plant]\nsubsteps = 0\n",
        "friction_step": "[run]\nfriction_step = \"semi\"\n",
        "est_rate_neg": "[estimation]\nfriction_rate = -0.1\n",
        "est_window0": "[estimation]\nwindow = 0\n",
        "est_qstd_neg": "[estimation]\nq_std = -1e-3\n",
        "est_unknown": "[estimation]\nsmoothing = 3\n",
        "hold_short": "[acrobot]\nhold_P = [1.0, 1.0, 0.1]\n",
        "hold_exit_tight": "[pendubot]\nhold_exit = [0.1, 0.1, 2.0, 2.0]\n",
        "latency_str": "[run]\nlatency = \"soon\"\n",
        "latency_neg": "[run]\nlatency = -1\n",
        "planner_bad": "[run]\nplanner = \"fast\"\n",
        "replan_knots": "[run]\nreplan_knots = 2\n",
        "knot_dt": "[run]\nknot_dt = 0.004\n",
        "multistart_str": "[run]\ncold_multistart = \"yes\"\n",
        "keep_int": "[run]\nkeep_failed_cold_plan = 1\n",
        "preset_old": "[mine.pendubot]\nreplan_knots = 2\n",
        "observer_big": "[run]\nobserver_gain = 2.0\n",
        "between_bad": "[run]\nbetween = \"never\"\n",
    }
    out = {}
    for name, text in texts.items():
        out[name] = d / f"{name}.toml"
        out[name].write_text(text)
    out["missing"] = d / "missing.toml"
    out["a_file"] = d / "a_file"
    out["a_file"].write_text("not a directory")
    out["out"] = d / "out"
    return out


def _cli_cases(f: dict[str, Path]) -> list[tuple[str, list[str], str]]:
    out = str(f["out"])
    # every case would finish in well under a second if it were (wrongly) accepted
    # (several steps: a one-step run trips the cmd_swingup bug of test_one_step_swingup_prints_its_summary)
    fast = ["--duration", "0.05", "--first-iterations", "1", "--no-figures", "--no-progress"]
    sw = ["swingup", "--out", out, *fast]
    rp = ["reproduce", "--out", out, *fast]
    rb = ["robustness", "--out", out, "--runs", "1", "--workers", "1", *fast]
    bt = ["bench", "realtime", "--out", out, "--duration", "0.05", "--cases", "swingup_pendubot", "--rates", "500"]
    cases = [
        ("swingup: unknown robot", sw + ["--robot", "crane"], "invalid choice: 'crane'"),
        ("swingup: unknown method", sw + ["--method", "magic"], "invalid choice: 'magic'"),
        ("swingup: negative --umax", sw + ["--umax", "-1"], "expected a positive finite number"),
        ("swingup: non-numeric --umax", sw + ["--umax", "abc"], "expected comma-separated numbers, got 'abc'"),
        ("swingup: NaN --umax", sw + ["--umax", "nan"], "expected a positive finite number"),
        ("swingup: zero --dt", sw + ["--dt", "0"], "expected a positive finite number"),
        ("swingup: negative --dt", sw + ["--dt", "-0.01"], "expected a positive finite number"),
        ("swingup: zero --horizon", sw + ["--horizon", "0"], "expected a positive integer"),
        ("swingup: negative --horizon", sw + ["--horizon", "-5"], "expected a positive integer"),
        ("swingup: fractional --horizon", sw + ["--horizon", "2.5"], "expected an integer"),
        ("swingup: negative --duration", sw + ["--duration", "-1"], "expected a positive finite number"),
        ("swingup: zero --substeps", sw + ["--substeps", "0"], "expected a positive integer"),
        ("swingup: zero --step-iterations", sw + ["--step-iterations", "0"], "expected a positive integer"),
        ("swingup: non-PD --R -1", sw + ["--R", "-1"], R_SCHEMA),
        ("swingup: singular --R 0", sw + ["--R", "0"], R_SCHEMA),
        ("swingup: non-PD --PN", sw + ["--PN", "1,1,1,0"], "P_N must be positive definite"),
        ("swingup: indefinite --P=-1,0,0,0", sw + ["--P=-1,0,0,0"], "--P: [pendubot] P must be a number or one per state (each >= 0)"),
        # argparse reads "-1,0,0,0" after a space as an option, not as a value (so does "-1e-3")
        ("swingup: --P -1,0,0,0 (space)", sw + ["--P", "-1,0,0,0"], "argument --P: expected one argument"),
        ("swingup: --P of 3 numbers", sw + ["--P", "1,2,3"], "P must have shape (4, 4)"),
        ("swingup: non-numeric --R", sw + ["--R", "abc"], "expected comma-separated numbers"),
        ("swingup: --time-budget 0", sw + ["--time-budget", "0"], "argument --time-budget: expected a positive"),
        ("swingup: --compensate-delay -1", sw + ["--compensate-delay=-1"],
         "argument --compensate-delay: expected a non-negative integer"),
        ("swingup: --latency soon", sw + ["--latency", "soon"],
         "argument --latency: expected 'measured' or a number of seconds >= 0, got 'soon'"),
        ("swingup: --latency -1", sw + ["--latency", "-1"],
         "argument --latency: expected 'measured' or a number of seconds >= 0, got '-1'"),
        ("swingup: --latency nan", sw + ["--latency", "nan"], "argument --latency: expected 'measured' or a number"),
        ("swingup: unknown --planner", sw + ["--planner", "fast"], "argument --planner: invalid choice: 'fast'"),
        ("swingup: --latency with --compensate-delay", sw + ["--latency", "0.01", "--compensate-delay", "1"],
         "a compensated actuation delay (--compensate-delay) is not combined with a latency or the thread planner"),
        ("config: latency = \"soon\"", sw + ["--config", str(f["latency_str"])],
         "[run] latency must be 'measured' or a number of seconds >= 0, got 'soon'"),
        ("config: latency = -1", sw + ["--config", str(f["latency_neg"])],
         "[run] latency must be 'measured' or a number of seconds >= 0, got -1"),
        ("config: planner = \"fast\"", sw + ["--config", str(f["planner_bad"])],
         "[run] unknown planner 'fast'; choose from sync, thread"),
        ("config: [run] replan_knots (old name)", sw + ["--config", str(f["replan_knots"])],
         "[run] replan_knots is the old name of replan_every: write replan_every instead"),
        ("config: [run] knot_dt (old name)", sw + ["--config", str(f["knot_dt"])],
         "[run] knot_dt is the old name of dt: write dt instead"),
        ("config: cold_multistart = \"yes\"", sw + ["--config", str(f["multistart_str"])],
         "cold_multistart must be true or false, got 'yes'"),
        ("config: keep_failed_cold_plan = 1", sw + ["--config", str(f["keep_int"])],
         "keep_failed_cold_plan must be true or false, got 1"),
        ("config: observer_gain = 2", sw + ["--config", str(f["observer_big"])],
         "observer_gain must be a finite number >= 0 and <= 1, got 2.0"),
        ("config: between = \"never\"", sw + ["--config", str(f["between_bad"])],
         "unknown between 'never'; choose from policy, hold"),
        ("swingup: --observer-gain without --control-dt", sw + ["--observer-gain", "0.1", "--no-estimation"],
         "they need control_dt < dt (--control-dt)"),
        ("swingup: --observer-gain with the arm's estimation", sw + ["--observer-gain", "0.1", "--control-dt", "0.002"],
         "replace the arm's online estimation: disable it"),
        ("swingup: --cold-gap 0", sw + ["--cold-gap", "0"], "argument --cold-gap: expected a positive"),
        ("swingup: --between sometimes", sw + ["--between", "sometimes"], "argument --between: invalid choice"),
        ("robustness: [run] replan_knots (old name)", rb + ["--config", str(f["replan_knots"])],
         "[run] replan_knots is the old name of replan_every"),
        ("realaigym: preset with replan_knots (old name)",
         ["realaigym", "performance", "--robot", "pendubot", "--out", out, "--no-progress", "--preset", "mine",
          "--preset-file", str(f["preset_old"])],
         "preset mine.pendubot: replan_knots is the old name of replan_every: write replan_every instead"),
        ("robustness: --latency soon", rb + ["--latency", "soon"], "argument --latency: expected 'measured'"),
        ("robustness: unknown --planner", rb + ["--planner", "fast"], "invalid choice: 'fast'"),
        ("realaigym: --latency soon", ["realaigym", "performance", "--robot", "pendubot", "--out", out, "--no-progress",
                                       "--latency", "soon"], "argument --latency: expected 'measured'"),
        ("realaigym: --latency=-0.002", ["realaigym", "performance", "--robot", "pendubot", "--out", out,
                                         "--no-progress", "--latency=-0.002"],
         "argument --latency: expected 'measured' or a number of seconds >= 0, got '-0.002'"),
        ("swingup: missing --out", ["swingup"], "the following arguments are required: --out"),
        ("swingup: unwritable --out", ["swingup", "--out", "/proc/forbidden/x", *fast],
         "cannot create output directory /proc/forbidden/x"),
        ("swingup: --out is a file", ["swingup", "--out", str(f["a_file"]), *fast], "cannot create output directory"),
        ("config: malformed TOML", sw + ["--config", str(f["malformed"])], "malformed TOML"),
        ("config: unknown key", sw + ["--config", str(f["unknown_key"])], "unknown key(s) ['weight'] in [pendubot]"),
        ("config: unknown table", sw + ["--config", str(f["unknown_table"])], "unknown table [crane]"),
        ("config: value instead of table", sw + ["--config", str(f["not_a_table"])], "pendubot must be a table"),
        ("config: missing file", sw + ["--config", str(f["missing"])], "not found"),
        ("config: horizon = 0", sw + ["--config", str(f["horizon0"])], "[run] horizon must be an integer >= 1 (knots), got 0"),
        ("config: horizon = 2.5", sw + ["--config", str(f["horizon_float"])],
         "[run] horizon must be an integer >= 1 (knots), got 2.5"),
        ("--x-max without a value", sw + ["--x-max", "qd1"], "expected STATE=NUMBER"),
        ("--x-max of an unknown state", sw + ["--x-max", "speed=3"], "unknown state 'speed' of pendubot"),
        ("--qd-max -1", sw + ["--qd-max=-1"], "expected a positive finite number"),
        ("--x-min above --x-max", sw + ["--x-min", "q1=2", "--x-max", "q1=1"], "x_min must be below x_max"),
        ("config: dt < 0", sw + ["--config", str(f["dt_neg"])], "[run] dt must be a positive number of seconds, got -0.01"),
        ("config: u_max a string", sw + ["--config", str(f["umax_str"])],
         "[pendubot] u_max must be a number or one per control (N m or N), got 'five'"),
        ("config: R = [-1]", sw + ["--config", str(f["R_neg"])], R_SCHEMA),
        ("config: [estimation] window = 0", sw + ["--config", str(f["est_window0"])],
         "[estimation] window must be an integer >= 1 (knots), got 0"),
        ("config: [estimation] q_std < 0", sw + ["--config", str(f["est_qstd_neg"])],
         "[estimation] q_std must be a finite number >= 0 (rad), got -0.001"),
        ("config: [estimation] unknown key", sw + ["--config", str(f["est_unknown"])],
         "unknown key(s) ['smoothing'] in [estimation]"),
        ("config: hold_P of 3 numbers", ["swingup", "--robot", "acrobot", "--out", str(f["out"]), "--config",
                                         str(f["hold_short"])], "hold_P must have 4 entries"),
        ("config: hold_exit tighter than hold_enter", sw + ["--config", str(f["hold_exit_tight"])],
         "must not be tighter than hold_enter"),
        ("config: P of 2 numbers", ["swingup", "--robot", "acrobot", "--out", out, *fast, "--config",
                                    str(f["P_short"])], "P must have shape (4, 4)"),
        ("config: step_iterations = 0", sw + ["--config", str(f["iters0"])], "step_iterations must be an integer >= 1"),
        ("config: substeps = 0", sw + ["--config", str(f["substeps0"])], "substeps must be an integer >= 1"),
        ("config: time_budget = 0", sw + ["--config", str(f["budget0"])],
         "[run] time_budget must be a positive number of seconds, got 0"),
        ("config: filter_every_period without the filter", sw + ["--config", str(f["every_nofilter"])],
         "estimation filter_every_period needs filter to be true"),
        ("config: time_budget a string", sw + ["--config", str(f["budget_str"])],
         "[run] time_budget must be a positive number of seconds, got 'fast'"),
        ("config: friction_step = semi", sw + ["--config", str(f["friction_step"])],
         "[run] unknown friction_step 'semi'; choose from explicit, implicit"),
        ("config: [estimation] friction_rate < 0", sw + ["--config", str(f["est_rate_neg"])],
         "[estimation] friction_rate must be a finite number >= 0 (N m/s), got -0.1"),
        ("swingup: unknown --friction-step", sw + ["--friction-step", "semi"], "invalid choice: 'semi'"),
        ("reproduce: unknown robot", rp + ["--robots", "crane"], "invalid choice: 'crane'"),
        ("reproduce: unknown setting", rp + ["--settings", "lab"], "invalid choice: 'lab'"),
        ("reproduce: negative --duration", rp + ["--duration", "-1"], "expected a positive finite number"),
        ("reproduce: malformed TOML", rp + ["--config", str(f["malformed"])], "malformed TOML"),
        ("reproduce: unknown key", rp + ["--config", str(f["unknown_key"])], "unknown key"),
        ("reproduce: unwritable --out", ["reproduce", "--out", "/proc/forbidden/x", *fast],
         "cannot create output directory"),
        ("robustness: unknown robot", rb + ["--robot", "crane"], "invalid choice: 'crane'"),
        ("robustness: unknown method", rb + ["--method", "magic"], "invalid choice: 'magic'"),
        ("robustness: zero --runs", rb + ["--runs", "0"], "expected a positive integer"),
        ("robustness: negative --runs", rb + ["--runs", "-3"], "expected a positive integer"),
        ("robustness: non-numeric --runs", rb + ["--runs", "many"], "expected an integer"),
        ("robustness: zero --workers", rb + ["--workers", "0"], "expected a positive integer"),
        ("robustness: negative --seed", rb + ["--seed", "-1"], "expected a non-negative integer"),
        ("robustness: negative --q-noise=-1e-3", rb + ["--q-noise=-1e-3"], "expected a non-negative number"),
        ("robustness: --q-noise -1e-3 (space)", rb + ["--q-noise", "-1e-3"], "argument --q-noise: expected one argument"),
        ("robustness: negative --qd-noise", rb + ["--qd-noise", "-0.01"], "expected a non-negative number"),
        ("robustness: non-numeric --qd-noise", rb + ["--qd-noise", "abc"], "expected a number, got 'abc'"),
        ("robustness: infinite --torque-noise", rb + ["--torque-noise", "inf"], "expected a finite number"),
        ("robustness: negative --impulse", rb + ["--impulse", "-0.5"], "expected a non-negative number"),
        ("robustness: zero --impulse-duration", rb + ["--impulse-duration", "0"], "expected a positive finite number"),
        ("robustness: reversed --impulse-window", rb + ["--impulse-window", "3,1"], "expected T_LO <= T_HI"),
        ("robustness: --impulse-window of 1 number", rb + ["--impulse-window", "3"], "expected two numbers"),
        ("robustness: negative --mismatch", rb + ["--mismatch", "-0.1"], "expected a non-negative number"),
        ("robustness: --mismatch >= 1", rb + ["--mismatch", "1.5"], "expected a number in [0, 1)"),
        ("robustness: negative --delay-steps", rb + ["--delay-steps", "-1"], "expected a non-negative integer"),
        ("robustness: fractional --delay-steps", rb + ["--delay-steps", "1.5"], "expected an integer"),
        ("robustness: zero --horizon", rb + ["--horizon", "0"], "expected a positive integer"),
        ("robustness: negative --dt", rb + ["--dt", "-0.01"], "expected a positive finite number"),
        ("robustness: non-PD R in config", rb + ["--config", str(f["R_neg"])], R_SCHEMA),
        ("robustness: malformed TOML", rb + ["--config", str(f["malformed"])], "malformed TOML"),
        ("robustness: unknown key", rb + ["--config", str(f["unknown_key"])], "unknown key"),
        ("robustness: unwritable --out", rb + ["--out", "/proc/forbidden/x"], "cannot create output directory"),
        ("bench: missing --out", ["bench", "--no-codegen"], "the following arguments are required: --out"),
        ("bench realtime: missing --out", ["bench", "realtime"], "the following arguments are required: --out"),
        ("bench realtime: unknown case", bt + ["--cases", "crane"], "invalid choice: 'crane'"),
        ("bench realtime: unknown backend", bt + ["--backends", "fast"], "invalid choice: 'fast'"),
        ("bench realtime: zero rate", bt + ["--rates", "0"], "argument --rates: expected a positive integer"),
        ("bench realtime: 250 Hz", bt + ["--rates", "250"], "250 Hz does not divide the 10 ms knot spacing"),
        ("bench realtime: negative --duration", bt + ["--duration", "-1"], "expected a positive finite number"),
        ("bench realtime: --duration below two knots", bt + ["--duration", "0.001"],
         "--duration must be at least 0.02 s (two knots)"),
        ("bench realtime: negative --cpu", bt + ["--cpu=-1"], "argument --cpu: expected a non-negative integer"),
        ("bench realtime: --cpu not allowed", bt + ["--cpu", "999"], "--cpu 999 is not among the CPUs"),
        ("bench realtime: entry at 1 kHz only", bt + ["--cases", "entry", "--rates", "1000"],
         "nothing to run: entry_pendubot at 1000 Hz"),
        ("bench realtime: unwritable --out", bt + ["--out", "/proc/forbidden/x"], "cannot create output directory"),
    ]
    return cases


def _run(entry: list[str], args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *entry, *args], capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_cli_bad_inputs(files):
    cases = _cli_cases(files)
    rob = _robustness_entry()
    jobs = [(name, (rob if args[0] == "robustness" else ["-m", "ddp_runtime"]), args, msg)
            for name, args, msg in cases]
    with ThreadPoolExecutor(max_workers=2) as pool:  # at most two interpreters at a time
        done = list(pool.map(lambda j: _run(j[1], j[2]), jobs))
    rows, failures = [], []
    for (name, entry, args, msg), r in zip(jobs, done):
        err_lines = [line for line in r.stderr.splitlines() if "error:" in line]
        line = err_lines[-1] if err_lines else r.stderr.strip().splitlines()[-1:] or ["<no stderr>"]
        line = line if isinstance(line, str) else line[0]
        rows.append((name, f"exit {r.returncode}: {line}"))
        problems = []
        if r.returncode == 0:
            problems.append("exit code 0")
        if "Traceback" in r.stderr:
            problems.append("traceback on stderr")
        if len(err_lines) != 1:
            problems.append(f"{len(err_lines)} error lines")
        elif r.stderr.strip().splitlines()[-1] != err_lines[0]:
            problems.append("the error line is not the last line")
        elif not r.stderr.lstrip().startswith("usage:") and len(r.stderr.strip().splitlines()) != 1:
            problems.append("a post-parsing error of more than one line")
        if msg not in r.stderr:
            problems.append(f"expected {msg!r}")
        if problems:
            failures.append((name, args, problems, r.stderr[-500:]))
    _print_table(f"command line ({' '.join(rob)} for robustness)", rows)
    assert not failures, failures


def test_robustness_parser_in_process(files, capsys):
    """cmd_robustness through a parser built here with add_robustness_parser (as cli.py will)."""
    ap = argparse.ArgumentParser(prog="test")
    add_robustness_parser(ap.add_subparsers(dest="command", required=True))
    base = ["robustness", "--out", str(files["out"]), "--runs", "1", "--duration", "0.01", "--no-progress",
            "--no-figures"]
    rows = []
    for name, extra, msg in [("--runs 0", ["--runs", "0"], "expected a positive integer"),
                             ("--q-noise -1", ["--q-noise", "-1"], "expected a non-negative number")]:
        with pytest.raises(SystemExit) as exc:
            ap.parse_args(base + extra)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert msg in err
        rows.append((f"parser: {name}", err.strip().splitlines()[-1]))
    for name, extra, exc_type, msg in [
        ("malformed TOML", ["--config", str(files["malformed"])], ConfigError, "malformed TOML"),
        ("R = [-1] in config", ["--config", str(files["R_neg"])], ConfigError, re.escape(R_SCHEMA)),
        ("unwritable --out", ["--out", "/proc/forbidden/x"], OutputDirError, "cannot create output directory"),
    ]:
        args = ap.parse_args(base + extra)
        with pytest.raises(exc_type, match=msg) as exc:
            cmd_robustness(args)
        rows.append((f"cmd_robustness: {name}", f"{type(exc.value).__name__}: {exc.value}"))
    help_text = ap._subparsers._group_actions[0].choices["robustness"].format_help()
    for unit in ("rad/s", "N m", " s ", "[1-F, 1+F]", "--sweep"):
        assert unit in help_text, unit
    _print_table("robustness parser built in the test", rows)


# -- public API ------------------------------------------------------------------------------
def _ddp_factory(**kw):
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    return DDPFactory(**kw)


def _api_cases():
    model = load_model("pendubot", "rk4")
    x0 = np.zeros(4)
    b = Bounds.symmetric(5.0)
    tiny = dict(duration=0.01, first_iterations=1, step_iterations=1)
    return [
        ("load_model unknown model", lambda: load_model("crane"), GeneratedLibraryError, "no library 'crane_rk4'"),
        ("load_model unknown integrator", lambda: load_model("pendubot", "midpoint"), ValueError,
         "unknown integrator 'midpoint'"),
        ("load_model dt = 0", lambda: load_model("pendubot", dt=0.0), ValueError, "time step dt must be positive"),
        ("PhysicalParams m1 < 0", lambda: PhysicalParams(m1=-1.0), ValueError, "m1 must be positive"),
        ("PhysicalParams joint inertia 0", lambda: PhysicalParams(I2=-0.125), ValueError, "the inertia about joint 2"),
        ("PhysicalParams d1 < 0", lambda: PhysicalParams(d1=-0.1), ValueError, "d1 must be non-negative"),
        ("PhysicalParams Ir < 0", lambda: PhysicalParams(Ir=-0.1), ValueError, "Ir must be non-negative"),
        ("PhysicalParams g NaN", lambda: PhysicalParams(g=NAN), ValueError, "g must be a finite number"),
        ("PhysicalParams m1 a string", lambda: PhysicalParams(m1="2"), ValueError, "m1 must be a finite number"),
        ("PhysicalParams.scaled unknown name", lambda: PhysicalParams().scaled(mass=2.0), ValueError,
         "unknown physical parameter 'mass'"),
        ("PhysicalParams.scaled to m1 < 0", lambda: PhysicalParams().scaled(m1=-1.0), ValueError,
         "m1 must be positive"),
        ("Bounds u_min > u_max", lambda: Bounds(1.0, -1.0), ValueError, "u_min must not exceed u_max"),
        ("EstimationOptions window = 0", lambda: EstimationOptions(window=0), ValueError,
         "estimation window must be an integer >= 1"),
        ("EstimationOptions accel_std = 0", lambda: EstimationOptions(accel_std=0.0), ValueError,
         "estimation accel_std must be > 0"),
        ("params_from_base unrealisable", lambda: params_from_base([0.2, 0.25, 0.17, 14.7, 4.9, 0, 0]),
         UnrealizableParameters, "no positive masses and inertias realise"),
        ("DDPSolver.set_params a string",
         lambda: DDPSolver(Problem(model, x0, 10, W, b)).set_params("heavy"), TypeError,
         "params must be a Params"),
        ("MPCOptions hold_P negative", lambda: MPCOptions(hold_P=(1, 1, -1, 1)), ValueError,
         "hold_P must be finite numbers >= 0"),
        ("SwingupConfig time budget < 0", lambda: make_config("pendubot", "boxqp", time_budget_s=-1.0), ConfigError,
         "time_budget_s must be a positive number"),
        ("Bounds empty", lambda: Bounds(np.inf, np.inf), ValueError, "is empty"),
        ("SwingupConfig latency < 0", lambda: make_config("pendubot", "boxqp", latency=-0.002), ConfigError,
         "latency must be 'measured' or a number of seconds >= 0, got -0.002"),
        ("SwingupConfig latency 'soon'", lambda: make_config("pendubot", "boxqp", latency="soon"), ConfigError,
         "latency must be 'measured' or a number of seconds >= 0, got 'soon'"),
        ("SwingupConfig unknown planner", lambda: make_config("pendubot", "boxqp", planner="fast"), ConfigError,
         "unknown planner 'fast'; choose from sync, thread"),
        ("DDPFactory knot_dt (old name)", lambda: _ddp_factory(knot_dt=0.004), ValueError,
         "knot_dt is the old name of dt: write dt instead"),
        ("DDPFactory replan_knots (old name)", lambda: _ddp_factory(replan_knots=2), ValueError,
         "replan_knots is the old name of replan_every: write replan_every instead"),
        ("MPCOptions cold_multistart = 1", lambda: MPCOptions(cold_multistart=1), ValueError,
         "cold_multistart must be true or false, got 1"),
        ("MPCOptions keep_failed_cold_plan 'yes'", lambda: MPCOptions(keep_failed_cold_plan="yes"), ValueError,
         "keep_failed_cold_plan must be true or false, got 'yes'"),
        ("DDPFactory latency 'soon'", lambda: _ddp_factory(latency="soon"), ValueError,
         "latency must be 'measured' or a number of seconds >= 0, got 'soon'"),
        ("Bounds NaN", lambda: Bounds([NAN], [1.0]), ValueError, "u_min contains NaN"),
        ("Bounds shapes differ", lambda: Bounds([-1.0, -1.0], [1.0]), ValueError, "u_max must have shape (2,)"),
        ("Bounds.symmetric negative limit", lambda: Bounds.symmetric(-1.0), ValueError,
         "torque limit must be non-negative"),
        ("CostWeights R = 0", lambda: CostWeights.diagonal(P4, [0.0], PN4), ValueError,
         "R must be positive definite"),
        ("CostWeights P_N indefinite", lambda: CostWeights.diagonal(P4, [1e-3], [1, 1, 1, -1]), ValueError,
         "P_N must be positive definite"),
        ("CostWeights P indefinite", lambda: CostWeights.diagonal([-1, 0, 0, 0], [1e-3], PN4), ValueError,
         "P must be positive semidefinite"),
        ("CostWeights P not symmetric", lambda: CostWeights(np.triu(np.ones((4, 4))), [[1e-3]], np.eye(4)),
         ValueError, "P must be symmetric"),
        ("CostWeights P and P_N of other sizes", lambda: CostWeights.diagonal([1, 1, 1], [1e-3], PN4), ValueError,
         "P_N must have shape (3, 3)"),
        ("CostWeights R NaN", lambda: CostWeights.diagonal(P4, [NAN], PN4), ValueError, "R contains NaN"),
        ("Problem x0 shape (3,)", lambda: Problem(model, np.zeros(3), 300, W, b), ValueError,
         "x0 must have shape (4,)"),
        ("Problem x0 NaN", lambda: Problem(model, [NAN, 0, 0, 0], 300, W, b), ValueError, "x0 contains NaN"),
        ("Problem N = 0", lambda: Problem(model, x0, 0, W, b), ValueError, "horizon N must be a positive integer"),
        ("Problem N = 2.5", lambda: Problem(model, x0, 2.5, W, b), ValueError, "horizon N must be a positive integer"),
        ("Problem bounds nu = 2", lambda: Problem(model, x0, 10, W, Bounds.symmetric(5.0, 2)), ValueError,
         "bounds have 2 entries but the model has nu = 1"),
        ("Problem R 2x2 for nu = 1", lambda: Problem(model, x0, 10, CostWeights.diagonal(P4, [1, 1], PN4), b),
         ValueError, "R is 2x2 but the model has nu = 1"),
        ("Problem model not a Model", lambda: Problem(None, x0, 10, W, b), TypeError, "model must be"),
        ("Problem weights not CostWeights", lambda: Problem(model, x0, 10, {"P": 1}, b), TypeError,
         "weights must be a CostWeights"),
        ("SolverOptions max_iterations = 0", lambda: SolverOptions(max_iterations=0), ValueError,
         "max_iterations must be an integer >= 1"),
        ("SolverOptions mu_factor = 1", lambda: SolverOptions(mu_factor=1.0), ValueError, "mu_factor must be > 1"),
        ("SolverOptions alpha_min = 2", lambda: SolverOptions(alpha_min=2.0), ValueError,
         r"alpha_min must be in \(0, 1\]"),
        ("SolverOptions mu_init < 0", lambda: SolverOptions(mu_init=-1.0), ValueError,
         "mu_init must be a positive finite number"),
        ("SolverOptions mu_min >= mu_max", lambda: SolverOptions(mu_min=1.0, mu_max=0.5, mu_init=0.1), ValueError,
         "need mu_min < mu_max"),
        ("SolverOptions accept_ratio = 1", lambda: SolverOptions(accept_ratio=1.0), ValueError,
         r"accept_ratio must be in \[0, 1\)"),
        ("SolverOptions unknown input mode", lambda: SolverOptions(input_mode="magic"), ValueError,
         "unknown input mode 'magic'"),
        ("SolverOptions time_budget_s = 0", lambda: SolverOptions(time_budget_s=0.0), ValueError,
         "time_budget_s must be a positive finite number"),
        ("SolverOptions unknown line search", lambda: SolverOptions(line_search="wolfe"), ValueError,
         "unknown line search rule 'wolfe'"),
        ("MPCOptions step_iterations = 0", lambda: MPCOptions(step_iterations=0), ValueError,
         "step_iterations must be an integer >= 1"),
        ("MPCOptions slide_weight < 0", lambda: MPCOptions(slide_weight=-1.0), ValueError,
         "slide_weight must be finite and >= 0"),
        ("make_config horizon = 0", lambda: make_config("pendubot", "boxqp", horizon=0), ConfigError,
         "horizon must be an integer >= 1 (knots), got 0"),
        ("make_config dt = inf", lambda: make_config("pendubot", "boxqp", dt=math.inf), ConfigError,
         "dt must be a positive number of seconds, got inf"),
        ("make_config u_max = 0", lambda: make_config("pendubot", "boxqp", u_max=0.0), ConfigError,
         "u_max must be a positive number"),
        ("make_config unknown model", lambda: make_config("crane", "boxqp"), ConfigError, "no library 'crane_rk4'"),
        ("make_config full arm", lambda: make_config("full", "boxqp"), ConfigError,
         "defined for the pendubot and the acrobot"),
        ("make_config unknown method", lambda: make_config("pendubot", "magic"), ConfigError,
         "unknown method 'magic'"),
        ("make_config unknown setting", lambda: make_config("pendubot", "boxqp", setting="lab"), ValueError,
         "unknown setting 'lab'"),
        ("load_config missing file", lambda: load_config(Path("/nonexistent/cfg.toml")), ConfigError,
         "config file /nonexistent/cfg.toml not found"),
        ("PlantConfig substeps = 0", lambda: PlantConfig(substeps=0), ValueError,
         "plant substeps must be an integer >= 1"),
        ("FaultConfig mismatch < 0", lambda: FaultConfig(mismatch=-0.1), ValueError, "mismatch must be >= 0"),
        ("FaultConfig mismatch >= 1", lambda: FaultConfig(mismatch=1.0), ValueError, "mismatch must be < 1"),
        ("FaultConfig damping < 0", lambda: FaultConfig(damping=-0.1), ValueError,
         r"damping must be >= 0 \(N m s/rad\)"),
        ("FaultConfig q_noise < 0", lambda: FaultConfig(q_noise=-1e-3), ValueError, r"q_noise must be >= 0 \(rad\)"),
        ("FaultConfig qd_noise NaN", lambda: FaultConfig(qd_noise=NAN), ValueError,
         r"qd_noise must be finite \(rad/s\)"),
        ("FaultConfig torque_noise a string", lambda: FaultConfig(torque_noise="big"), ValueError,
         r"torque_noise must be a number \(N m\)"),
        ("FaultConfig impulse < 0", lambda: FaultConfig(impulse=-0.5), ValueError, r"impulse must be >= 0 \(N m\)"),
        ("FaultConfig impulse_duration = 0", lambda: FaultConfig(impulse_duration=0.0), ValueError,
         r"impulse_duration must be > 0 \(s\)"),
        ("FaultConfig impulse_window reversed", lambda: FaultConfig(impulse_window=(3.0, 1.0)), ValueError,
         "impulse_window must have start <= end"),
        ("FaultConfig impulse_window not a pair", lambda: FaultConfig(impulse_window=(1.0,)), ValueError,
         r"impulse_window must be a pair \(t_lo, t_hi\)"),
        ("FaultConfig delay_steps < 0", lambda: FaultConfig(delay_steps=-1), ValueError,
         "delay_steps must be a non-negative integer"),
        ("FaultConfig delay_steps = 1.5", lambda: FaultConfig(delay_steps=1.5), ValueError,
         "delay_steps must be a non-negative integer"),
        ("FaultConfig delay_steps = True", lambda: FaultConfig(delay_steps=True), ValueError,
         "delay_steps must be a non-negative integer"),
        ("realize seed < 0", lambda: FaultConfig().realize(-1, "pendubot", 0.01, 10), ValueError,
         "seed must be a non-negative integer"),
        ("realize unknown robot", lambda: FaultConfig().realize(0, "crane", 0.01, 10), ValueError,
         "unknown robot 'crane'"),
        ("realize dt = 0", lambda: FaultConfig().realize(0, "pendubot", 0.0, 10), ValueError, "dt must be > 0"),
        ("realize steps = 0", lambda: FaultConfig().realize(0, "pendubot", 0.01, 0), ValueError,
         "steps must be a positive integer"),
        ("realize base not PhysicalParams", lambda: FaultConfig().realize(0, "pendubot", 0.01, 5, base={}), TypeError,
         "base must be a PhysicalParams"),
        ("campaign runs = 0", lambda: campaign("pendubot", "boxqp", 0, progress=False), ValueError,
         "runs must be a positive integer"),
        ("campaign seed < 0", lambda: campaign("pendubot", "boxqp", 1, seed=-1, progress=False), ValueError,
         "seed must be a non-negative integer"),
        ("campaign workers = 0", lambda: campaign("pendubot", "boxqp", 1, workers=0, progress=False), ValueError,
         "workers must be a positive integer"),
        ("campaign faults not FaultConfig", lambda: campaign("pendubot", "boxqp", 1, faults={"q_noise": 1},
                                                             progress=False), TypeError,
         "faults must be a FaultConfig"),
        ("campaign unknown setting", lambda: campaign("pendubot", "boxqp", 1, setting="lab", progress=False),
         ConfigError, "unknown setting 'lab'"),
        ("campaign unknown model", lambda: campaign("crane", "boxqp", 1, progress=False), ConfigError,
         "no library 'crane_rk4'"),
        ("campaign horizon = 0 override", lambda: campaign("pendubot", "boxqp", 1, overrides=dict(horizon=0),
                                                           progress=False), ConfigError,
         "horizon must be an integer >= 1 (knots), got 0"),
        ("campaign robot in overrides", lambda: campaign("pendubot", "boxqp", 1, overrides=dict(robot="acrobot"),
                                                         progress=False), ValueError,
         "overrides must not contain 'robot'"),
        ("campaign unwritable out", lambda: campaign("pendubot", "boxqp", 1, overrides=tiny, progress=False,
                                                     out="/proc/forbidden/x"), OutputDirError,
         "cannot create output directory"),
        ("sweep no robot", lambda: sweep((), runs=1, progress=False), ValueError, "at least one robot"),
        ("sweep no level", lambda: sweep("pendubot", runs=1, mismatch_levels=(), progress=False), ValueError,
         "at least one level"),
        ("sweep negative qd_ratio", lambda: sweep("pendubot", runs=1, qd_ratio=-1, progress=False), ValueError,
         "qd_ratio must be finite and >= 0"),
    ]


def test_api_bad_inputs():
    rows, failures = [], []
    for name, call, exc_type, pattern in _api_cases():
        try:
            call()
        except Exception as exc:  # noqa: BLE001 -- the table checks the type itself
            rows.append((name, f"{type(exc).__name__}: {exc}"))
            import re
            if not isinstance(exc, exc_type) or not (pattern in str(exc) or re.search(pattern, str(exc))):
                failures.append((name, f"expected {exc_type.__name__} matching {pattern!r}, got {exc!r}"))
            if "\n" in str(exc):
                failures.append((name, "multi-line message"))
        else:
            rows.append((name, "<no exception>"))
            failures.append((name, "no exception"))
    _print_table("public API", rows)
    assert not failures, failures


# -- generated-library loader ----------------------------------------------------------------
def _copy_generated(dst: Path) -> Path:
    dst.mkdir()
    shutil.copy2(GENERATED_DIR / "manifest.json", dst / "manifest.json")
    for so in GENERATED_DIR.glob("*.so"):
        shutil.copy2(so, dst / so.name)
    return dst


def _so(d: Path, key: str) -> Path:
    import json
    return d / json.loads((d / "manifest.json").read_text())["libraries"][key]["library"]


def test_loader_bad_inputs(tmp_path):
    import json

    def corrupt_so(d):
        _so(d, "pendubot_rk4").write_bytes(b"\x7fELF garbage" * 100)

    def missing_manifest(d):
        (d / "manifest.json").unlink()

    def corrupt_manifest(d):
        (d / "manifest.json").write_text("{ not json")

    def missing_so(d):
        _so(d, "pendubot_rk4").unlink()

    def missing_entry(d):
        m = json.loads((d / "manifest.json").read_text())
        del m["libraries"]["pendubot_rk4"]
        (d / "manifest.json").write_text(json.dumps(m))

    def foreign_platform(d):
        m = json.loads((d / "manifest.json").read_text())
        m["libraries"]["pendubot_rk4"]["platform"] = "linux-riscv64"
        (d / "manifest.json").write_text(json.dumps(m))

    def old_schema(d):
        m = json.loads((d / "manifest.json").read_text())
        del m["schema"]
        (d / "manifest.json").write_text(json.dumps(m))

    cfg = make_config("pendubot", "boxqp", duration=0.01, first_iterations=1)
    cases = [
        ("corrupt .so: load_model", corrupt_so, lambda d: load_model("pendubot", "rk4", generated_dir=d),
         StaleLibraryError, "does not match its manifest checksum"),
        ("corrupt .so, not verified: dlopen", corrupt_so,
         lambda d: load_library("pendubot", "rk4", d, verify=False), GeneratedLibraryError, "cannot load"),
        ("missing manifest: load_model", missing_manifest, lambda d: load_model("pendubot", "rk4", generated_dir=d),
         GeneratedLibraryError, "manifest.json is missing"),
        ("missing manifest: run_swingup", missing_manifest, lambda d: run_swingup(cfg, generated_dir=d),
         GeneratedLibraryError, "manifest.json is missing"),
        ("missing manifest: Plant", missing_manifest, lambda d: Plant(PlantConfig(), d),
         GeneratedLibraryError, "manifest.json is missing"),
        ("missing manifest: campaign (before any worker)", missing_manifest,
         lambda d: campaign("pendubot", "boxqp", 1, overrides=dict(duration=0.01), generated_dir=d, progress=False),
         GeneratedLibraryError, "manifest.json is missing"),
        ("corrupt manifest", corrupt_manifest, lambda d: load_model("pendubot", "rk4", generated_dir=d),
         GeneratedLibraryError, "corrupt manifest"),
        ("missing .so", missing_so, lambda d: load_model("pendubot", "rk4", generated_dir=d),
         GeneratedLibraryError, "is missing"),
        ("manifest without the library", missing_entry, lambda d: load_model("pendubot", "rk4", generated_dir=d),
         GeneratedLibraryError, "has no library 'pendubot_rk4'"),
        ("library built for another platform", foreign_platform,
         lambda d: load_model("pendubot", "rk4", generated_dir=d), StaleLibraryError, "is built for linux-riscv64"),
        ("manifest of an older layout", old_schema, lambda d: load_model("pendubot", "rk4", generated_dir=d),
         StaleLibraryError, "manifest schema None, this runtime reads schema 2"),
    ]
    rows, failures = [], []
    for i, (name, damage, call, exc_type, msg) in enumerate(cases):
        d = _copy_generated(tmp_path / f"gen{i}")
        damage(d)
        try:
            call(d)
        except Exception as exc:  # noqa: BLE001
            text = str(exc).replace(str(d), "<copy>")
            rows.append((name, f"{type(exc).__name__}: {text}"))
            if not isinstance(exc, exc_type) or msg not in str(exc) or "make codegen" not in str(exc):
                failures.append((name, f"expected {exc_type.__name__} with {msg!r} and the make codegen hint, "
                                       f"got {exc!r}"))
        else:
            rows.append((name, "<no exception>"))
            failures.append((name, "no exception"))
    _print_table("generated-library loader (tmp copy of generated/)", rows)
    assert not failures, failures


def test_one_step_swingup_prints_its_summary(tmp_path):
    r = _run(["-m", "ddp_runtime"], ["swingup", "--out", str(tmp_path), "--duration", "0.01", "--first-iterations", "1",
                                      "--no-figures", "--no-progress"])
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr


@pytest.mark.slow
def test_swingup_prints_its_figures_rounded(tmp_path):
    """The swing-up's printed line rounds its figures (issue 11: it printed
    t_upright=3.5100000000000002): t_upright and the step times to two decimals, max|u| to three,
    wall to one. A 4 s pendubot run, upright before its end, so t_upright is a number."""
    import re
    r = _run(["-m", "ddp_runtime"], ["swingup", "--robot", "pendubot", "--duration", "4", "--out", str(tmp_path),
                                      "--no-figures", "--no-progress"])
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip().splitlines()[-1]
    m = re.search(r"t_upright=(\S+) s max\|u\|=(\S+) violations=\d+ step p50=(\S+) ms p99=(\S+) ms wall=(\S+) s", line)
    assert m, line
    t_up, max_u, p50, p99, wall = m.groups()
    assert re.fullmatch(r"\d+\.\d\d", t_up) and re.fullmatch(r"\d+\.\d{3}", max_u), line
    assert re.fullmatch(r"\d+\.\d", wall), line
    assert all(re.fullmatch(r"\d+\.\d\d", v) for v in (p50, p99)), line
