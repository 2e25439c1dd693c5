"""Benchmark ``bench realtime`` (issue 20, item 5): the time of every controller call at the
control rate (500 Hz, 1 kHz), the process pinned to one core. It measures and reports; it asserts
nothing.

    python -m ddp_runtime bench realtime --out DIR [--cases C ...] [--rates 500 1000]
        [--backends sweep compiled] [--duration S] [--cpu N] [--paced] [--rt-priority P]

Cases (one per robot each; ``--cases swingup`` names both robots' runs, ``swingup_pendubot`` one):
  swingup             the default swing-up MPC: ``make_config(robot, "boxqp")`` with the default
                      configuration (N = 300 knots 10 ms apart, online estimation, hold mode), the
                      realistic setting, from hanging at rest, 5 s; ``controller.Controller`` at
                      control_dt 1 / rate: it replans every knot and follows the plan's local policy
                      in between. Any rate whose period divides the 10 ms knot spacing.
  entry               the benchmark entry (realaigym ``DDPController``, preset ``tuned``) in the v2
                      performance episode (10 s from hanging, no faults, the leaderboard's plant).
                      500 Hz only: the entry is written for the benchmark's 2 ms calls (its knot
                      spacing must be a multiple of 2 ms and its delay estimate counts 2 ms calls),
                      so other rates are reported as skipped.
  friction_benchmark  ``examples/friction_benchmark.toml`` as docs/friction.md runs it: the
                      controller with the rigid-body file realaigym_c1_rigid, the plant
                      realaigym_c1 (friction, rotor), noise 1e-3 rad / 1e-2 rad/s, no mismatch, no
                      impulse, 10 s; the campaign's first run (seed 0).
  friction_exact      ``examples/friction_exact_500hz.toml``: the paper's arm with Coulomb friction
                      0.2 N m in the plant, the same noise, no mismatch, no impulse, 5 s; seed 0,
                      first run. The friction cases run at 500 Hz only (as documented).

Synchronous: the simulation waits for the controller (its time is not charged to the robot).
Each call is timed with time.perf_counter around the controller call only (``Controller.step``;
the entry's ``control(t, x)``), and classified as
  first   the first call: the cold first solve (the benchmark's init allows it before t = 0);
          excluded from the distributions and reported on its own;
  replan  a call that solved (a replan);
  policy  a call between replans (the plan's local policy; at some, the estimator's update);
  all     replan and policy together (every call but the first).
Per run and kind: n, p50, p99, max (ms), the calls over the control period (overruns), over 1 ms
and over 2 ms; the thread's CPU time per call (time.thread_time, read outside the wall-clock
pair) as well; os.getloadavg() at the run's start and end; the time the hypervisor took from the
pinned core during the run (``steal_s``, /proc/stat; a virtual machine's stolen time, which no
priority inside it prevents).

Paced (``--paced``): as the benchmark's hardware loop runs (one thread; each period the controller
is called, then the loop waits to the period's end; a call that overruns its period makes the
robot run late: the next call starts at once and the schedule moves back), each call starts no
earlier than the previous call's start plus the control period, in wall time. The simulation is
still synchronous (the plant is stepped once per call, whatever the wall time), so the runs and
their results are the same as unpaced; what changes is that the controller is called the way a
robot calls it, after an idle wait, not back to back. ``--rt-priority P`` (with ``--paced``)
runs every thread of the process under SCHED_FIFO at priority P (1-99), as a robot's control
loop is run, so that other processes on the pinned core do not preempt the calls; it needs the
privilege to set it (root or CAP_SYS_NICE). Unpaced, a FIFO process never idles and the kernel
throttles it (sched_rt_runtime_us: 50 ms stolen each second), so it is refused. The previous
scheduling policy is restored at the end.

Old and new code in one run: ``--backends sweep compiled`` (the default). ``sweep`` is the code
of before the whole solve was compiled (ddp.py's Python iterations around the compiled backward
sweep), ``compiled`` the whole solve in one C++ call; ``python`` (the reference) may be added.
The backends are interleaved per case and rate (the case with sweep, then with compiled, then
the next case), so that a change of the machine's load shows in both; the ratio sweep / compiled
of p50 and p99 is printed per kind.

Writes into DIR (atomically): bench_realtime.json (everything above, the machine, the pinned
core, the command), bench_realtime_calls.npz (every call's wall and CPU time in s and its kind,
per run) and bench_realtime.png (histograms, log-x call time, one panel per case and rate,
replan vs policy, both backends). The previous CPU affinity is restored at the end.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .io import ensure_dir, write_json, write_npz
from .types import Backend

ROBOTS = ("pendubot", "acrobot")
EXAMPLES_DIR = Path(__file__).resolve().parent.parent / "examples"
KNOT_DT = 0.01  # s: the swing-up's and the friction configurations' knot spacing
ENTRY_DT = 0.002  # s: the benchmark's call period
KINDS = ("first", "replan", "policy")
FIRST, REPLAN, POLICY = 0, 1, 2
JSON_NAME, NPZ_NAME, FIGURE_NAME = "bench_realtime.json", "bench_realtime_calls.npz", "bench_realtime.png"


@dataclass(frozen=True)
class Case:
    name: str
    group: str  # swingup, entry, friction_benchmark, friction_exact
    robot: str
    duration: float  # s, the natural duration
    rates: tuple | None  # Hz it runs at (None: any rate whose period divides the knot spacing)
    why_not: str = ""  # why the other rates are skipped


_ENTRY_WHY = ("the entry runs at the benchmark's 2 ms calls only (its dt must be a multiple of 2 ms, its delay "
              "estimate counts 2 ms calls)")
_FRICTION_WHY = "the friction configurations are run at 500 Hz, as docs/friction.md runs them"
GROUPS = ("swingup", "entry", "friction_benchmark", "friction_exact")
CASES = {c.name: c for g in GROUPS for c in (
    Case(f"{g}_{r}", g, r,
         {"swingup": 5.0, "entry": 10.0, "friction_benchmark": 10.0, "friction_exact": 5.0}[g],
         None if g == "swingup" else (500,),
         "" if g == "swingup" else (_ENTRY_WHY if g == "entry" else _FRICTION_WHY))
    for r in ROBOTS)}


def expand_cases(names) -> list[Case]:
    """Case names or group names (both robots) -> the cases, in the order given, without repeats."""
    out = []
    for n in names:
        if n in CASES:
            picked = [CASES[n]]
        elif n in GROUPS:
            picked = [CASES[f"{n}_{r}"] for r in ROBOTS]
        else:
            raise ValueError(f"unknown case {n!r}; choose from {', '.join(GROUPS + tuple(CASES))}")
        out += [c for c in picked if c not in out]
    return out


def check_rate(rate) -> float:
    """The control period 1 / rate (s) of a rate in Hz that divides the knot spacing; ValueError
    (one line) otherwise."""
    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or rate < 1:
        raise ValueError(f"--rates: a rate must be a positive integer number of Hz, got {rate!r}")
    n = KNOT_DT * rate
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"--rates: {rate} Hz does not divide the 10 ms knot spacing "
                         "(the rate must be a multiple of 100 Hz)")
    return 1.0 / rate


# -- pinning ---------------------------------------------------------------------------------
def allowed_cpus() -> list[int]:
    if not hasattr(os, "sched_getaffinity"):
        raise ValueError("pinning to one core needs os.sched_setaffinity (Linux)")
    return sorted(os.sched_getaffinity(0))


def _tasks() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def pin(cpu: int) -> dict:
    """Pin every thread of this process to ``cpu``; returns the previous affinities (for unpin)."""
    before = {}
    for tid in _tasks():
        try:
            before[tid] = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, {cpu})
        except OSError:  # a thread that ended meanwhile
            continue
    return before


def steal_s(cpu: int) -> float | None:
    """The time (s) the hypervisor has taken from ``cpu`` since boot (/proc/stat's steal column;
    None where there is none): time a call lost that no scheduling inside the machine can prevent."""
    try:
        with open("/proc/stat") as f:
            for line in f:
                fields = line.split()
                if fields[0] == f"cpu{cpu}" and len(fields) > 8:
                    return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError):
        return None
    return None


def check_rt_priority(priority, paced: bool) -> None:
    """One-line ValueError unless ``priority`` is None or a SCHED_FIFO priority usable here."""
    if priority is None:
        return
    if not paced:
        raise ValueError("--rt-priority needs --paced: a SCHED_FIFO process that never idles is throttled by the "
                         "kernel (sched_rt_runtime_us), which would show as 50 ms stalls")
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError("--rt-priority needs os.sched_setscheduler (Linux)")
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= top:
        raise ValueError(f"--rt-priority must be an integer from 1 to {top}, got {priority!r}")


def set_fifo(priority: int) -> dict:
    """Every thread of this process under SCHED_FIFO at ``priority``; returns the previous policies
    (for restore_scheduler). ValueError (one line) without the privilege to set it."""
    before = {}
    try:
        for tid in _tasks():
            try:
                before[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # a thread that ended meanwhile
                continue
    except PermissionError as exc:
        restore_scheduler(before)
        raise ValueError(f"--rt-priority {priority}: not permitted to set SCHED_FIFO here ({exc.strerror}; it needs "
                         "root or CAP_SYS_NICE)") from None
    return before


def restore_scheduler(before: dict) -> None:
    for tid, (policy, param) in before.items():
        try:
            os.sched_setscheduler(tid, policy, param)
        except ProcessLookupError:
            continue


def unpin(before: dict) -> None:
    for tid, cpus in before.items():
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:
            continue


# -- the timed controllers -------------------------------------------------------------------
class _Calls:
    """Wall and CPU time (s) and kind of each call, in call order."""

    def __init__(self):
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.kind: list[int] = []

    def add(self, wall: float, cpu: float, replan: bool) -> None:
        self.kind.append(FIRST if not self.wall else (REPLAN if replan else POLICY))
        self.wall.append(wall)
        self.cpu.append(cpu)

    def arrays(self):
        return np.array(self.wall, dtype=float), np.array(self.cpu, dtype=float), np.array(self.kind, dtype=np.int8)


class Pacer:
    """The hardware loop's timing: ``wait()`` before each call returns no earlier than the previous
    call's start plus ``period_s`` (wall time); after an overrun at once (the robot runs late).
    Sleeps until 0.2 ms before the tick, then spins (time.sleep alone overshoots by 50-100 us).
    ``period_s = None``: no pacing (back-to-back calls). ``late``: the calls that started late.
    ``clock`` (s) and ``sleep`` are time.perf_counter and time.sleep unless a test passes its own."""

    SPIN_S = 2e-4

    def __init__(self, period_s: float | None, clock=time.perf_counter, sleep=time.sleep):
        self.period_s = period_s
        self.last_start: float | None = None
        self.late = 0
        self._clock, self._sleep = clock, sleep

    def wait(self) -> None:
        if self.period_s is None:
            return
        now = self._clock()
        if self.last_start is not None:
            tick = self.last_start + self.period_s
            if now > tick:
                self.late += 1
            else:
                if tick - now > self.SPIN_S:
                    self._sleep(tick - now - self.SPIN_S)
                while self._clock() < tick:
                    pass
                now = tick
        self.last_start = now


def _timed_controller_class():
    from .controller import Controller

    class TimedController(Controller):
        """controller.Controller whose step (what the closed loop calls each control period) is timed."""

        bench_calls: _Calls  # not `calls`: Controller's own call record (ddp_runtime.latency)
        bench_pacer: Pacer

        def step(self, x, k):
            self.bench_pacer.wait()
            c0 = time.thread_time()
            t0 = time.perf_counter()
            out = super().step(x, k)
            t1 = time.perf_counter()
            c1 = time.thread_time()
            self.bench_calls.add(t1 - t0, c1 - c0, out.replan)
            return out

    return TimedController


class _EntryTimer:
    """run_episode's ``wrapper``: times the entry's control(t, x); a call replanned when the entry
    took its plan at this t."""

    def __init__(self, pacer: Pacer):
        self.calls = _Calls()
        self.pacer = pacer

    def control(self, t, x, inner):
        before = getattr(inner, "replans", None)
        self.pacer.wait()
        c0 = time.thread_time()
        t0 = time.perf_counter()
        u = inner.control(t, x)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        replan = getattr(inner, "t_plan", None) == t or (before is not None and inner.replans != before)
        self.calls.add(t1 - t0, c1 - c0, replan)
        return u


# -- one run per case ------------------------------------------------------------------------
def _example(name: str) -> Path:
    p = EXAMPLES_DIR / name
    if not p.is_file():
        raise ValueError(f"{p} not found: the friction cases need the source checkout's examples/")
    return p


def _swingup_config(case: Case, control_dt: float, backend: Backend, duration: float):
    from .experiments import load_config, make_config
    ov = dict(control_dt=control_dt, backend=backend, duration=duration)
    if case.group == "swingup":
        cfg = load_config()
    elif case.group == "friction_benchmark":
        cfg = load_config(_example("friction_benchmark.toml"))
        ov.update(robot_file="realaigym_c1_rigid", plant_robot_file="realaigym_c1")
    else:
        cfg = load_config(_example("friction_exact_500hz.toml"))  # (control_dt overridden by the case's rate)
    return make_config(case.robot, "boxqp", cfg, **ov)


def _faults(case: Case):
    """The documented commands' faults (robustness: --mismatch 0 --impulse 0, noise 1e-3 / 1e-2;
    friction_exact: --friction 0.2), or None for the default swing-up."""
    if case.group == "swingup":
        return None
    from .arm.faults import FaultConfig
    return FaultConfig(mismatch=0.0, q_noise=1e-3, qd_noise=1e-2, impulse=0.0,
                       friction=0.2 if case.group == "friction_exact" else 0.0)


def run_swingup_case(case: Case, control_dt: float, backend: Backend, duration: float,
                     pacer: Pacer | None = None) -> tuple[_Calls, dict]:
    """One closed loop of the swing-up or a friction configuration (closed_loop.run_closed_loop, as
    experiments.run_swingup builds it) with the controller's step timed."""
    from .experiments import build_controller, build_plant, summarize
    from .closed_loop import NonFiniteStateError, run_closed_loop
    from .stats import run_seeds
    config = _swingup_config(case, control_dt, backend, duration)
    parts = build_controller(config)
    ctrl = _timed_controller_class()(parts.mpc, config.rate.control_dt, config.rate.replan_every, config.rate.plan_interpolation,
                                     record=False)
    ctrl.bench_calls = _Calls()
    ctrl.bench_pacer = pacer or Pacer(None)
    fc = _faults(case)
    plant_params, hooks, faults_desc = config.plant.params, {}, None
    if fc is not None:  # the campaign's first run of seed 0 (robustness.run_one)
        real = fc.realize(run_seeds(0, 1)[0], config.robot, config.period, config.control_steps, config.plant.params)
        plant_params = real.plant_params
        hooks = dict(measure=real.measure, disturbance=real.disturbance, delay_steps=real.delay_steps)
        faults_desc = asdict(fc)
    plant = build_plant(config, plant_params)
    error = None
    try:
        run = run_closed_loop(ctrl, plant, parts.problem.x0, config.control_steps, config.period, **hooks)
    except NonFiniteStateError as exc:
        run, error = exc.run, str(exc)
    s = summarize(config, run, parts.model)
    outcome = {"success": bool(s.success) and error is None, "t_upright": s.t_upright,
               "final_error": float(np.linalg.norm(s.final_error)),
               "fallbacks": s.fallbacks, "warm_start_rescues": int(parts.mpc.rescues), "error": error,
               "horizon": config.horizon, "knot_dt": config.dt, "replan_every": config.rate.replan_every,
               "faults": faults_desc}
    return ctrl.bench_calls, outcome


def run_entry_case(case: Case, backend: Backend, duration: float, preset: str = "tuned",
                   pacer: Pacer | None = None) -> tuple[_Calls, dict]:
    """The entry's v2 performance episode (``preset``, no faults) with its control(t, x) timed."""
    from .realaigym.params import leaderboard_params
    from .realaigym.presets import load_preset
    from .realaigym.simulate import Faults, T_FINAL, run_episode
    f = load_preset(preset, case.robot)
    ctrl = f()
    if not hasattr(ctrl, "sopt"):
        raise ValueError("the entry has no SolverOptions to choose the backend from (DDPController.sopt)")
    ctrl.sopt = replace(ctrl.sopt, backend=backend)  # the entry's solver options (compiled in the preset)
    ctrl.reset()  # its receding-horizon controller with that backend (run_episode resets it again)
    timer = _EntryTimer(pacer or Pacer(None))
    lb = leaderboard_params(case.robot)
    ep = run_episode(ctrl, lb, Faults(), t_final=duration, dt=ENTRY_DT, robot=case.robot, wrapper=timer)
    outcome = {"error": ep.error, "score": None, "success": None, "horizon": f.horizon, "knot_dt": f.dt,
               "replan_every": f.replan_every, "preset": preset,
               "second_order": f.second_order, "time_budget_s": f.time_budget, "step_iterations": f.step_iterations}
    if ep.error is None and abs(duration - T_FINAL) < 1e-9:
        from .realaigym import scoring
        T, X, U = ep.saved_rows()
        crit = scoring.performance_criteria(T, X, U, lb, duration)
        outcome.update(score=scoring.performance_score(crit), success=bool(crit["success"]))
    return timer.calls, outcome


# -- statistics ------------------------------------------------------------------------------
def kind_stats(t_s: np.ndarray, period_s: float) -> dict:
    """n, p50, p99, max, mean (ms) and the calls over the control period, 1 ms and 2 ms."""
    a = np.asarray(t_s, dtype=float) * 1e3
    out = {"n": int(a.size)}
    if a.size == 0:
        out.update({k: None for k in ("p50", "p99", "max", "mean")})
        out.update(over_period=0, over_1ms=0, over_2ms=0)
        return out
    out.update(p50=float(np.percentile(a, 50)), p99=float(np.percentile(a, 99)), max=float(a.max()),
               mean=float(a.mean()), over_period=int((a > period_s * 1e3).sum()), over_1ms=int((a > 1.0).sum()),
               over_2ms=int((a > 2.0).sum()))
    return out


def run_stats(wall, cpu, kind, period_s: float) -> dict:
    """The per-kind statistics of one run (first excluded from replan / policy / all)."""
    out = {"calls": int(wall.size), "first_ms": float(wall[0] * 1e3) if wall.size else None,
           "first_cpu_ms": float(cpu[0] * 1e3) if cpu.size else None, "kinds": {}, "cpu": {}}
    for name, sel in (("replan", kind == REPLAN), ("policy", kind == POLICY), ("all", kind != FIRST)):
        out["kinds"][name] = kind_stats(wall[sel], period_s)
        c = kind_stats(cpu[sel], period_s)
        out["cpu"][name] = {k: c[k] for k in ("n", "p50", "p99", "max")}
    return out


def ratios(runs: list[dict], backends: list[str]) -> list[dict]:
    """p50 and p99 of each other backend over compiled's, per case, rate and kind."""
    if "compiled" not in backends:
        return []
    by = {(r["case"], r["rate_hz"], r["backend"]): r for r in runs}
    out = []
    for r in runs:
        if r["backend"] == "compiled":
            continue
        new = by.get((r["case"], r["rate_hz"], "compiled"))
        if new is None:
            continue
        for kind in ("replan", "policy", "all"):
            a, b = r["kinds"][kind], new["kinds"][kind]
            row = {"case": r["case"], "rate_hz": r["rate_hz"], "kind": kind, "old": r["backend"], "new": "compiled"}
            for q in ("p50", "p99"):
                row[q] = (a[q] / b[q]) if a[q] is not None and b[q] not in (None, 0.0) else None
            out.append(row)
        f_old, f_new = r["first_ms"], new["first_ms"]
        out.append({"case": r["case"], "rate_hz": r["rate_hz"], "kind": "first", "old": r["backend"],
                    "new": "compiled", "p50": f_old / f_new if f_old and f_new else None, "p99": None})
    return out


# -- the whole benchmark ---------------------------------------------------------------------
def plan_runs(cases: list[Case], rates: list[int]) -> tuple[list[tuple[Case, int]], list[dict]]:
    """(case, rate) pairs to run, in order, and the skipped ones with the reason."""
    todo, skipped = [], []
    for c in cases:
        for rate in rates:
            if c.rates is None or rate in c.rates:
                todo.append((c, rate))
            else:
                skipped.append({"case": c.name, "rate_hz": rate, "reason": c.why_not})
    return todo, skipped


def run_realtime(out_dir, cases=None, rates=(500, 1000), backends=("sweep", "compiled"), duration: float | None = None,
                 cpu: int | None = None, figure: bool = True, progress=print, presets=("tuned",),
                 paced: bool = False, rt_priority: int | None = None) -> dict:
    """The benchmark (see the module docstring); returns the report written to bench_realtime.json.
    ``presets``: the entry's presets (realaigym/presets.toml), each run as its own case
    (``entry_ROBOT`` for tuned, ``entry_ROBOT@NAME`` for another). ``paced``: each call starts
    no earlier than a control period after the previous one (wall time, the hardware loop's
    timing); ``rt_priority``: SCHED_FIFO at that priority while running (needs ``paced``)."""
    check_rt_priority(rt_priority, paced)
    cases = expand_cases(cases or GROUPS)
    presets = list(dict.fromkeys(presets))
    if not presets:
        raise ValueError("--presets: give at least one preset")
    from .realaigym.presets import preset_names
    unknown = [n for n in presets if n not in preset_names()]
    if unknown:
        raise ValueError(f"--presets: unknown preset(s) {', '.join(unknown)}; choose from {', '.join(preset_names())}")
    rates = list(dict.fromkeys(rates))
    for r in rates:
        check_rate(r)
    try:
        backends = [Backend(b).value for b in dict.fromkeys(getattr(b, "value", b) for b in backends)]
    except ValueError:
        raise ValueError(f"unknown backend in {list(backends)}; choose from python, sweep, compiled") from None
    if not backends:
        raise ValueError("--backends: give at least one backend")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not math.isfinite(duration) or duration < 2 * KNOT_DT):
        raise ValueError(f"--duration must be at least 0.02 s (two knots), got {duration!r}")
    allowed = allowed_cpus()
    cpu = allowed[-1] if cpu is None else cpu
    if cpu not in allowed:
        raise ValueError(f"--cpu {cpu} is not among the CPUs this process may use ({', '.join(map(str, allowed))})")
    todo, skipped = plan_runs(cases, rates)
    if not todo:
        raise ValueError("nothing to run: " + "; ".join(f"{s['case']} at {s['rate_hz']} Hz: {s['reason']}"
                                                        for s in skipped))
    out = ensure_dir(out_dir)
    from .machine_info import machine
    report = {"what": "per-call time of the controller, synchronous: the simulation waited for the controller",
              "synchronous": True, "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "command": [Path(sys.argv[0]).name, *sys.argv[1:]], "machine": machine(), "cpu": cpu,
              "cpus_allowed_before": allowed, "backends": backends, "rates_hz": rates,
              "cases": [c.name for c in cases], "duration_s": duration, "load_start": list(os.getloadavg()),
              "presets": presets, "paced": bool(paced), "rt_priority": rt_priority,
              "scheduler": "SCHED_OTHER" if rt_priority is None else f"SCHED_FIFO {rt_priority}",
              "runs": [], "skipped": skipped}
    arrays = {}
    before = pin(cpu)
    sched_before = None
    t_start = time.perf_counter()
    try:
        if rt_priority is not None:
            sched_before = set_fifo(rt_priority)
        report["affinity"] = sorted(os.sched_getaffinity(0))
        if progress:
            progress(f"bench realtime: pinned to CPU {cpu} (os.sched_setaffinity, every thread; allowed before: "
                     f"{allowed}); synchronous{_pacing(report)}; load {_load()}")
        for c, rate, preset in ((c, rate, p) for c, rate in todo for p in (presets if c.group == "entry" else (None,))):
            period = 1.0 / rate
            d = c.duration if duration is None else float(duration)
            name = c.name if preset in (None, "tuned") else f"{c.name}@{preset}"
            for b in backends:
                load0 = list(os.getloadavg())
                steal0 = steal_s(cpu)
                w0 = time.perf_counter()
                pacer = Pacer(period if paced else None)
                if c.group == "entry":
                    calls, outcome = run_entry_case(c, Backend(b), d, preset, pacer)
                else:
                    calls, outcome = run_swingup_case(c, period, Backend(b), d, pacer)
                wall_s = time.perf_counter() - w0
                wall, cpu_t, kind = calls.arrays()
                r = {"case": name, "group": c.group, "robot": c.robot, "rate_hz": rate, "control_dt": period,
                     "backend": b, "duration_s": d, "wall_s": wall_s, "load_start": load0,
                     "load_end": list(os.getloadavg()), "outcome": outcome,
                     "started_late": pacer.late if paced else None, "steal_s": _diff(steal_s(cpu), steal0)}
                r.update(run_stats(wall, cpu_t, kind, period))
                report["runs"].append(r)
                key = f"{name}/{rate}/{b}"
                arrays[f"{key}/wall_s"], arrays[f"{key}/cpu_s"], arrays[f"{key}/kind"] = wall, cpu_t, kind
                if progress:
                    progress(_run_line(r))
    finally:
        if sched_before is not None:
            restore_scheduler(sched_before)
        unpin(before)
    report["wall_s"] = time.perf_counter() - t_start
    report["load_end"] = list(os.getloadavg())
    report["ratios"] = ratios(report["runs"], backends)
    write_npz(out / NPZ_NAME, kinds=np.array(KINDS), **arrays)
    if figure:
        plot_histograms(report, arrays, out / FIGURE_NAME)
        report["figure"] = FIGURE_NAME
    write_json(out / JSON_NAME, report)
    if progress:
        progress(format_table(report))
    return report


def _diff(after, before):
    return None if after is None or before is None else after - before


def _pacing(rep: dict) -> str:
    if not rep.get("paced"):
        return ""
    return f", paced at the control period ({rep.get('scheduler', 'SCHED_OTHER')})"


def _load() -> str:
    return " / ".join(f"{v:.2f}" for v in os.getloadavg())


def _fmt(v, nd=2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _run_line(r: dict) -> str:
    a, o = r["kinds"]["all"], r["outcome"]
    res = f"score {o['score']:.3f}" if o.get("score") is not None else (
        f"success {o.get('success')}" if o.get("success") is not None else "no score")
    return (f"  {r['case']} {r['rate_hz']} Hz {r['backend']}: {r['calls']} calls, first {_fmt(r['first_ms'], 1)} ms, "
            f"p50 / p99 / max {_fmt(a['p50'], 3)} / {_fmt(a['p99'], 3)} / {_fmt(a['max'], 2)} ms, "
            f"over period {a['over_period']}, {res}, steal {_fmt(r.get('steal_s'))} s, load {r['load_start'][0]:.2f} -> {r['load_end'][0]:.2f}, "
            f"wall {r['wall_s']:.1f} s")


def format_table(rep: dict) -> str:
    """Markdown tables: per case, rate and kind both backends side by side and their ratio; the runs."""
    bks = rep["backends"]
    by = {(r["case"], r["rate_hz"], r["backend"]): r for r in rep["runs"]}
    rat = {(x["case"], x["rate_hz"], x["kind"], x["old"]): x for x in rep.get("ratios", [])}
    pairs = list(dict.fromkeys((r["case"], r["rate_hz"]) for r in rep["runs"]))
    m = rep["machine"]
    lines = [f"bench realtime: {m['cpu']}, pinned to CPU {rep['cpu']}; synchronous (the simulation waited for "
             f"the controller){_pacing(rep)}; load (1 / 5 / 15 min) {_loads(rep['load_start'])} at the start, "
             f"{_loads(rep['load_end'])} at the end; {rep['date']}", ""]
    head = "| case | Hz | kind | n |"
    sep = "|---|---|---|---|"
    for b in bks:
        head += f" {b} p50 / p99 / max [ms] | {b} > period / 1 ms / 2 ms |"
        sep += "---|---|"
    olds = [b for b in bks if b != "compiled"] if "compiled" in bks else []
    for b in olds:
        head += f" {b} / compiled p50 / p99 |"
        sep += "---|"
    lines += [head, sep]
    for case, rate in pairs:
        runs = [by.get((case, rate, b)) for b in bks]
        for kind in ("first", "replan", "policy", "all"):
            n = next((r["kinds"][kind]["n"] if kind != "first" else 1) for r in runs if r is not None)
            row = f"| {case} | {rate} | {kind} | {n} |"
            for r in runs:
                if r is None:
                    row += " - | - |"
                elif kind == "first":
                    row += f" {_fmt(r['first_ms'], 1)} | |"
                else:
                    s = r["kinds"][kind]
                    row += (f" {_fmt(s['p50'], 3)} / {_fmt(s['p99'], 3)} / {_fmt(s['max'], 2)} |"
                            f" {s['over_period']} / {s['over_1ms']} / {s['over_2ms']} |")
            for b in olds:
                x = rat.get((case, rate, kind, b))
                row += (f" {_fmt(x['p50'])} / {_fmt(x['p99'])} |" if kind != "first" else f" {_fmt(x['p50'])} |") \
                    if x else " - |"
            lines.append(row)
    lines += ["", "| case | Hz | backend | calls | wall [s] | load start -> end | outcome |",
              "|---|---|---|---|---|---|---|"]
    for r in rep["runs"]:
        o = r["outcome"]
        if o.get("score") is not None:
            res = f"score {o['score']:.3f}, success {o['success']}"
        elif r["group"] == "entry":
            res = "no score (shorter than 10 s)" if o.get("error") is None else f"error: {o['error']}"
        else:
            t_up = "-" if o.get("t_upright") is None else f"{o['t_upright']:.2f} s"
            res = f"success {o['success']}, t_upright {t_up}, fallbacks {o['fallbacks']}"
        lines.append(f"| {r['case']} | {r['rate_hz']} | {r['backend']} | {r['calls']} | {r['wall_s']:.1f} | "
                     f"{r['load_start'][0]:.2f} -> {r['load_end'][0]:.2f} | {res} |")
    for s in rep["skipped"]:
        lines.append(f"\nskipped {s['case']} at {s['rate_hz']} Hz: {s['reason']}")
    return "\n".join(lines)


def _loads(v) -> str:
    return " / ".join(f"{x:.2f}" for x in v)


# -- figure ----------------------------------------------------------------------------------
def plot_histograms(rep: dict, arrays: dict, path) -> Path:
    """One panel per case and rate: histograms of the call times (ms, log x, log counts), replan
    and policy, one line style per backend; the control period, 1 ms and 2 ms marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plots import DPI, atomic_write
    pairs = list(dict.fromkeys((r["case"], r["rate_hz"]) for r in rep["runs"]))
    bks = rep["backends"]
    ncol = min(3, len(pairs))
    nrow = math.ceil(len(pairs) / ncol)
    fig = Figure(figsize=(5.2 * ncol, 3.4 * nrow), dpi=DPI, constrained_layout=True)
    FigureCanvasAgg(fig)
    styles = {"compiled": "-", "sweep": "--", "python": ":"}
    colors = {REPLAN: "tab:red", POLICY: "tab:blue"}
    for i, (case, rate) in enumerate(pairs):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        keys = [f"{case}/{rate}/{b}" for b in bks]
        ms = [arrays[k + "/wall_s"][arrays[k + "/kind"] != FIRST] * 1e3 for k in keys]
        allv = np.concatenate([m for m in ms if m.size] or [np.array([1e-3, 1.0])])
        allv = allv[allv > 0]
        lo, hi = (allv.min(), allv.max()) if allv.size else (1e-3, 1.0)
        bins = np.geomspace(max(lo, 1e-4) / 1.05, max(hi, lo * 1.1) * 1.05, 60)
        for b, k in zip(bks, keys):
            w, kind = arrays[k + "/wall_s"] * 1e3, arrays[k + "/kind"]
            for kk, name in ((REPLAN, "replan"), (POLICY, "policy")):
                v = w[kind == kk]
                if v.size:
                    ax.hist(v, bins=bins, histtype="step", color=colors[kk], linestyle=styles.get(b, "-."),
                            linewidth=1.3, label=f"{name}, {b}")
        period_ms = 1e3 / rate
        marks = {1.0: "1 ms", 2.0: "2 ms"}
        marks[period_ms] = marks[period_ms] + " = period" if period_ms in marks else "period"
        for j, (x, lab) in enumerate(sorted(marks.items())):
            ax.axvline(x, color="0.3" if "period" in lab else "0.7", linestyle=":", linewidth=1.0)
            ax.text(x, 0.99 - 0.06 * j, f" {lab}", transform=ax.get_xaxis_transform(), fontsize=6, va="top",
                    ha="left", color="0.3")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{case}, {rate} Hz (period {period_ms:g} ms)", fontsize=9)
        ax.set_xlabel("call time [ms] (first call excluded)", fontsize=8)
        ax.set_ylabel("calls", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="best")
    fig.suptitle(f"controller call times, pinned to CPU {rep['cpu']}, synchronous; load {_loads(rep['load_start'])}"
                 f" -> {_loads(rep['load_end'])}", fontsize=10)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))


# -- command line ----------------------------------------------------------------------------
def add_realtime_parser(sub) -> argparse.ArgumentParser:
    from .argtypes import nonnegative_int, positive_float, positive_int
    p = sub.add_parser("realtime", help="per-call controller time at 500 Hz / 1 kHz on one core (old vs new code)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output directory (bench_realtime.json, .npz, .png)")
    p.add_argument("--cases", nargs="+", choices=GROUPS + tuple(CASES), default=list(GROUPS), metavar="CASE",
                   help=f"cases or groups of both robots: {', '.join(GROUPS)} or e.g. swingup_pendubot (default all)")
    p.add_argument("--rates", nargs="+", type=positive_int, default=[500, 1000], metavar="HZ",
                   help="control rates in Hz, each dividing the 10 ms knot spacing (default 500 1000; the entry "
                        "and the friction cases run at 500 only)")
    p.add_argument("--backends", nargs="+", choices=tuple(b.value for b in Backend), default=["sweep", "compiled"],
                   help="solver backends, interleaved per case (default: sweep compiled, the old and the new code)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="simulated seconds per run (default: each case's own, 5 or 10 s; at least 0.02)")
    p.add_argument("--presets", nargs="+", default=["tuned"], metavar="NAME",
                   help="the entry's presets (ddp_runtime/realaigym/presets.toml), each a case of its own "
                        "(entry_ROBOT@NAME; default: tuned)")
    p.add_argument("--cpu", type=nonnegative_int, default=None, metavar="N",
                   help="the core to pin to (default: the last one this process may use)")
    p.add_argument("--paced", action="store_true",
                   help="call the controller as the hardware loop does: each call no earlier than a control period "
                        "after the previous one's start (wall time; an overrun makes the robot run late)")
    p.add_argument("--rt-priority", type=positive_int, default=None, metavar="P",
                   help="with --paced: run under SCHED_FIFO at priority P (1-99; needs root or CAP_SYS_NICE), as a "
                        "robot's control loop is run")
    p.add_argument("--no-figure", action="store_true", help="skip the histogram figure")
    return p


def cmd_realtime(args) -> int:
    """``bench realtime``; raises ValueError / OutputDirError for cli.main's one-line error."""
    for r in args.rates:
        check_rate(r)
    if args.duration is not None and args.duration < 2 * KNOT_DT:
        raise ValueError(f"--duration must be at least 0.02 s (two knots), got {args.duration:g}")
    run_realtime(args.out, cases=args.cases, rates=args.rates, backends=args.backends, duration=args.duration,
                 cpu=args.cpu, figure=not args.no_figure, presets=args.presets, paced=args.paced,
                 rt_priority=args.rt_priority)
    return 0
