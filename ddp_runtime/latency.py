"""Charging a controller for its compute time (issue 20, item 4), the planner choice (item 3) and
the per-call timing report, shared by ddp_runtime.controller.Controller and the benchmark entry
(ddp_runtime.realaigym.ddp_controller).

Latency. A plan computed from the measurement taken at control period s takes effect at period
s + d; until then the previous plan's local policy keeps running (on the current measurements).
When it takes effect its origin is s: at period s + j the policy index is j (j control periods
into the new plan), so the plan and the time it is followed agree. d is, by ``Latency``:
  measured         the measured wall time w of that replan rounded up to whole control periods,
                   d = ceil(w / control_dt) (>= 1 for any w > 0; not reproducible: it is timing);
  SECONDS (> 0)    ceil(SECONDS / control_dt), a fixed, reproducible charge (0.002 s at 500 Hz: 1);
  0 (default)      none: the plan takes effect at the period it was planned from (today's loop).
One planner: the next replan cannot start before the previous plan took effect; it starts at the
first replan slot at or after that period (``next_slot``). The thread planner (``Planner.THREAD``)
is the same swap with the plan's real completion: it takes effect at the first call after its
worker finished (and not before s + d).

Timing report. ``CallTimes`` keeps every call's wall time by kind ("first": the first plan of a
run, computed before the robot moves and therefore excluded from the replans; "cold": a cold
solve in the middle of a run, e.g. after a gap in the calls; "replan"; "policy": the calls between
replans; "solve": the thread planner's solves on its worker) and reports, per kind, n, p50 / p99 /
max in ms and the number of calls longer than the control period (``overruns``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np


class LatencyKind(str, Enum):
    FIXED = "fixed"
    MEASURED = "measured"


class Planner(str, Enum):
    """Where replans run: in the control call (SYNC, reproducible) or on a worker thread (THREAD)."""

    SYNC = "sync"
    THREAD = "thread"

    @classmethod
    def parse(cls, value) -> "Planner":
        """A Planner from itself or its name; ValueError (one line) otherwise."""
        try:
            return cls(getattr(value, "value", value))
        except ValueError:
            raise ValueError(f"unknown planner {value!r}; choose from sync, thread") from None


LATENCY_HELP = "latency must be 'measured' or a number of seconds >= 0"

#: a fixed latency within this many control periods of a whole number is that number (the quotient
#: SECONDS / control_dt carries a relative round-off of a few 1e-16: 0.007 / 0.001 = 7.000000000000001)
PERIOD_TOL = 1e-9


@dataclass(frozen=True)
class Latency:
    """The compute time charged to a replan (see the module docstring): kind FIXED with
    ``seconds`` >= 0 (s), or MEASURED (``seconds`` unused, 0)."""

    kind: LatencyKind = LatencyKind.FIXED
    seconds: float = 0.0

    def __post_init__(self):
        try:
            object.__setattr__(self, "kind", LatencyKind(self.kind))
        except ValueError:
            raise ValueError(f"{LATENCY_HELP}, got kind {self.kind!r}") from None
        s = self.seconds
        if isinstance(s, bool) or not isinstance(s, (int, float, np.floating)) or not math.isfinite(s) or s < 0:
            raise ValueError(f"{LATENCY_HELP}, got {s!r}")
        object.__setattr__(self, "seconds", 0.0 if self.kind is LatencyKind.MEASURED else float(s))

    @classmethod
    def parse(cls, value) -> "Latency":
        """A Latency from itself, None (0), 'measured', a number of seconds or its text;
        ValueError (one line) otherwise."""
        if isinstance(value, Latency):
            return value
        if value is None:
            return cls()
        if isinstance(value, str):
            text = value.strip()
            if text.lower() == LatencyKind.MEASURED.value:
                return cls(LatencyKind.MEASURED)
            try:
                v = float(text)
            except ValueError:
                raise ValueError(f"{LATENCY_HELP}, got {value!r}") from None
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{LATENCY_HELP}, got {value!r}")
            return cls(LatencyKind.FIXED, v)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not math.isfinite(value) or value < 0:
            raise ValueError(f"{LATENCY_HELP}, got {value!r}")
        return cls(LatencyKind.FIXED, float(value))

    @property
    def zero(self) -> bool:
        """No charge: the plan takes effect at the period it was planned from."""
        return self.kind is LatencyKind.FIXED and self.seconds == 0.0

    @property
    def measured(self) -> bool:
        return self.kind is LatencyKind.MEASURED

    def periods(self, wall_s: float, period_s: float) -> int:
        """d, the control periods (of period_s s) after its measurement at which a replan that
        took wall_s s of wall time takes effect (measured: ceil(wall_s / period_s); fixed:
        ceil(seconds / period_s), a quotient within PERIOD_TOL of a whole number being that number)."""
        if self.measured:
            return max(0, math.ceil(wall_s / period_s))
        q = self.seconds / period_s
        return max(0, math.ceil(q - PERIOD_TOL))

    def describe(self) -> str:
        """'measured' or the seconds ('0', '0.002')."""
        return LatencyKind.MEASURED.value if self.measured else f"{self.seconds:g}"

    def __str__(self) -> str:
        return self.describe()


@dataclass(frozen=True)
class PendingPlan:
    """A plan computed but not yet in effect: ``payload`` (what the controller swaps in), the
    control period ``origin`` of the measurement it was planned from and the first period
    ``ready`` (>= origin) at which it may take effect."""

    payload: object
    origin: int
    ready: int


def next_slot(first: int, every: int, earliest: int) -> int:
    """The first replan slot first + i every (i >= 0 integer) at or after the period ``earliest``."""
    if earliest <= first:
        return first
    return first + every * (-(-(earliest - first) // every))


KINDS = ("first", "cold", "replan", "policy", "solve", "candidate")


def call_stats(times_s, period_s: float) -> dict:
    """n, p50_ms, p99_ms, max_ms (None without calls) and overruns (calls longer than period_s)
    of wall times times_s (s)."""
    a = np.asarray(times_s, dtype=float)
    if a.size == 0:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None, "overruns": 0}
    ms = a * 1e3
    return {"n": int(a.size), "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "overruns": int((a > period_s).sum())}


class CallTimes:
    """Wall times (s) of a run's calls by kind (KINDS) and the latencies (control periods) of
    its plans; ``report(period_s)`` for summaries."""

    def __init__(self):
        self.times: dict[str, list[float]] = {k: [] for k in KINDS}
        self.latencies: list[int] = []

    def add(self, kind: str, seconds: float) -> None:
        self.times[kind].append(float(seconds))

    def add_latency(self, periods: int) -> None:
        self.latencies.append(int(periods))

    def report(self, period_s: float) -> dict:
        """{"control_dt_ms", kind: call_stats for every kind with calls, "latency_periods":
        {n, mean, max, counts {d: plans}}}; the first plan ("first") is not among the replans."""
        out = {"control_dt_ms": period_s * 1e3}
        for k in KINDS:
            if self.times[k] or k in ("replan", "policy"):
                out[k] = call_stats(self.times[k], period_s)
        d = np.asarray(self.latencies, dtype=int)
        out["latency_periods"] = {"n": int(d.size), "mean": float(d.mean()) if d.size else None,
                                  "max": int(d.max()) if d.size else None,
                                  "counts": {str(int(v)): int(c) for v, c in zip(*np.unique(d, return_counts=True))}}
        return out


def merge_reports(reports) -> dict:
    """Campaign view of per-run ``CallTimes.report`` dicts (None entries skipped): per kind the
    calls in all runs, the median of the runs' p50, the largest p99 and max, the overruns summed;
    the latencies' counts summed."""
    reports = [r for r in reports if r]
    out: dict = {"runs": len(reports)}
    if not reports:
        return out
    out["control_dt_ms"] = reports[0]["control_dt_ms"]
    for k in KINDS:
        rows = [r[k] for r in reports if k in r and r[k]["n"]]
        if not rows and not any(k in r for r in reports):
            continue
        p50 = [r["p50_ms"] for r in rows]
        out[k] = {"n": int(sum(r["n"] for r in rows)), "p50_ms_median": float(np.median(p50)) if p50 else None,
                  "p99_ms_max": max((r["p99_ms"] for r in rows), default=None),
                  "max_ms": max((r["max_ms"] for r in rows), default=None),
                  "overruns": int(sum(r["overruns"] for r in rows))}
    counts: dict[str, int] = {}
    for r in reports:
        for d, c in r.get("latency_periods", {}).get("counts", {}).items():
            counts[d] = counts.get(d, 0) + int(c)
    out["latency_periods"] = {"counts": dict(sorted(counts.items(), key=lambda kv: int(kv[0])))}
    return out


def format_calls(report: dict, merged: bool = False) -> str:
    """One line for a printed summary: per kind of call (replan, policy, solve, cold) p50 / p99 /
    max ms and overruns / calls; ``merged``: a merge_reports dict (median p50 / largest p99 / max)."""
    parts = []
    for k in ("replan", "policy", "solve", "cold"):
        s = report.get(k)
        if not s or not s["n"]:
            continue
        if merged:
            figs = f"p50(median)/p99(max)/max {s['p50_ms_median']:.2f}/{s['p99_ms_max']:.2f}/{s['max_ms']:.2f}"
        else:
            figs = f"p50/p99/max {s['p50_ms']:.2f}/{s['p99_ms']:.2f}/{s['max_ms']:.2f}"
        parts.append(f"{k} {figs} ms overruns {s['overruns']}/{s['n']}")
    return "; ".join(parts)
