"""`python -m ddp_runtime bench realtime` (ddp_runtime/bench_realtime.py): a short run writes its
JSON with the expected structure and self-consistent numbers, the calls' arrays and the figure;
`bench --out DIR` still parses as before. The benchmark itself asserts nothing about speed, and
neither does this test."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from ddp_runtime import bench_realtime as br
from ddp_runtime.cli import build_parser, main


def _check_run(r: dict, backends: list[str]) -> None:
    assert r["backend"] in backends
    assert r["control_dt"] == pytest.approx(1.0 / r["rate_hz"])
    k = r["kinds"]
    assert set(k) == {"replan", "policy", "all"}
    # the first call is excluded: replan + policy = all = every call but the first
    assert k["replan"]["n"] + k["policy"]["n"] == k["all"]["n"] == r["calls"] - 1
    assert r["first_ms"] is not None and r["first_ms"] > 0
    for name, s in k.items():
        if s["n"] == 0:
            continue
        assert 0 < s["p50"] <= s["p99"] <= s["max"], (name, s)
        assert s["p50"] <= s["mean"] * 10  # a sanity bound only
        assert 0 <= s["over_2ms"] <= s["over_1ms"] <= s["n"]
        assert 0 <= s["over_period"] <= s["n"]
        c = r["cpu"][name]
        assert c["n"] == s["n"] and c["p50"] <= c["p99"] <= c["max"]
    for kind in ("over_period", "over_1ms", "over_2ms"):
        assert k["replan"][kind] + k["policy"][kind] == k["all"][kind]
    assert len(r["load_start"]) == 3 and len(r["load_end"]) == 3


def test_short_run_writes_consistent_json_and_figure(tmp_path, capsys):
    """0.3 s of the default pendubot swing-up at 500 Hz with both backends: one replan per knot
    (every 5th call), 150 calls per backend; the CPU affinity is restored afterwards."""
    before = os.sched_getaffinity(0)
    out = tmp_path / "rt"
    assert main(["bench", "realtime", "--out", str(out), "--cases", "swingup_pendubot", "--rates", "500",
                 "--duration", "0.3"]) == 0
    assert os.sched_getaffinity(0) == before
    printed = capsys.readouterr().out
    assert "pinned to CPU" in printed and "synchronous" in printed and "sweep / compiled p50 / p99" in printed
    rep = json.loads((out / br.JSON_NAME).read_text())
    assert rep["synchronous"] is True
    assert rep["cpu"] == max(before) and rep["affinity"] == [rep["cpu"]]
    assert rep["backends"] == ["sweep", "compiled"] and rep["rates_hz"] == [500]
    assert [(r["case"], r["backend"]) for r in rep["runs"]] == [("swingup_pendubot", "sweep"),
                                                                ("swingup_pendubot", "compiled")]
    for r in rep["runs"]:
        _check_run(r, rep["backends"])
        assert r["calls"] == 150 and r["kinds"]["replan"]["n"] == 29 and r["kinds"]["policy"]["n"] == 120
    assert {(x["kind"]) for x in rep["ratios"]} == {"first", "replan", "policy", "all"}
    for x in rep["ratios"]:
        if x["kind"] != "first":
            old = next(r for r in rep["runs"] if r["backend"] == "sweep")["kinds"][x["kind"]]
            new = next(r for r in rep["runs"] if r["backend"] == "compiled")["kinds"][x["kind"]]
            assert x["p50"] == pytest.approx(old["p50"] / new["p50"])
            assert x["p99"] == pytest.approx(old["p99"] / new["p99"])
    assert len(rep["load_start"]) == 3 and len(rep["load_end"]) == 3
    calls = np.load(out / br.NPZ_NAME)
    for r in rep["runs"]:
        key = f"{r['case']}/{r['rate_hz']}/{r['backend']}"
        wall, kind = calls[f"{key}/wall_s"], calls[f"{key}/kind"]
        assert wall.shape == kind.shape == (r["calls"],)
        assert kind[0] == br.FIRST and (kind[1:] != br.FIRST).all()
        assert wall[0] * 1e3 == pytest.approx(r["first_ms"])
        assert np.percentile(wall[kind == br.REPLAN] * 1e3, 99) == pytest.approx(r["kinds"]["replan"]["p99"])
    fig = out / br.FIGURE_NAME
    assert fig.is_file() and fig.stat().st_size > 1000 and fig.read_bytes()[:4] == b"\x89PNG"


def test_entry_at_another_rate_is_skipped_with_its_reason():
    todo, skipped = br.plan_runs(br.expand_cases(["entry", "swingup_acrobot"]), [500, 1000])
    assert [(c.name, r) for c, r in todo] == [("entry_pendubot", 500), ("entry_acrobot", 500),
                                              ("swingup_acrobot", 500), ("swingup_acrobot", 1000)]
    assert [(s["case"], s["rate_hz"]) for s in skipped] == [("entry_pendubot", 1000), ("entry_acrobot", 1000)]
    assert "2 ms" in skipped[0]["reason"]


def test_kind_stats_counts():
    s = br.kind_stats(np.array([0.5e-3, 1.5e-3, 2.5e-3, 0.1e-3]), 0.002)
    assert s["n"] == 4 and s["over_1ms"] == 2 and s["over_2ms"] == 1 and s["over_period"] == 1
    assert s["max"] == pytest.approx(2.5)
    assert br.kind_stats(np.array([]), 0.002)["p50"] is None


def test_plain_bench_still_parses():
    """`bench --out DIR` keeps its flags; `bench realtime` is a subcommand of it."""
    a = build_parser().parse_args(["bench", "--out", "x", "--iterations", "5", "--no-codegen"])
    assert a.bench_command is None and str(a.out) == "x" and a.iterations == 5 and a.no_codegen
    b = build_parser().parse_args(["bench", "realtime", "--out", "y", "--cases", "entry", "--cpu", "0"])
    assert b.bench_command == "realtime" and str(b.out) == "y" and b.cases == ["entry"] and b.cpu == 0
    assert b.rates == [500, 1000] and b.backends == ["sweep", "compiled"] and b.duration is None


class _FakeClock:
    """A clock that moves only when slept on or spun on (1 us per read): the pacer's schedule without
    the machine's scheduling in it."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


def test_pacer_keeps_the_period_and_counts_late_starts():
    """Each call starts no earlier than the previous start + period (the ticks are exact); after an
    overrun at once, and the schedule moves back. On a clock of the test's own (a real one would put
    the machine's scheduling into the gaps: under load a call between two ticks can itself overrun)."""
    clock = _FakeClock()
    p = br.Pacer(0.002, clock=clock, sleep=clock.sleep)
    ticks = []
    for i in range(6):
        p.wait()
        ticks.append(p.last_start)
        assert clock.t >= p.last_start  # never before its tick
        clock.t += 3e-4  # the call
        if i == 3:
            clock.t += 0.005  # an overrun of the 2 ms period
    gaps = np.diff(ticks)
    # a tick is the previous one + 0.002 in floating point: a difference of two ticks is 0.002 to a
    # few ulps of the tick's magnitude
    tol = 4 * float(np.spacing(max(ticks)))
    assert gaps[:3] == pytest.approx([0.002] * 3, abs=tol)
    assert gaps[3] >= 0.0053 and gaps[4] == pytest.approx(0.002, abs=tol) and p.late == 1
    assert br.Pacer(None).late == 0


def test_pacer_on_the_real_clock_never_starts_a_call_before_its_tick():
    import time
    p = br.Pacer(0.002)
    for i in range(4):
        p.wait()
        assert time.perf_counter() >= p.last_start
        if i == 1:
            time.sleep(0.005)  # an overrun: at least this one is late (the machine may add others)
    assert p.late >= 1


def test_rt_priority_needs_paced_and_a_valid_priority(tmp_path):
    with pytest.raises(ValueError, match="--rt-priority needs --paced"):
        br.run_realtime(tmp_path / "a", cases=["swingup_pendubot"], rates=[500], duration=0.02, rt_priority=10)
    with pytest.raises(ValueError, match="--rt-priority must be an integer from 1 to"):
        br.check_rt_priority(1000, True)
    assert not (tmp_path / "a").exists()


def test_paced_run_with_fifo_restores_the_scheduler(tmp_path, capsys):
    """0.1 s paced at 500 Hz (50 calls, at least 98 ms of wall time) under SCHED_FIFO 1 where this
    process may set it; the report says so, and the policy is SCHED_OTHER again afterwards."""
    try:
        before = br.set_fifo(1)
    except ValueError as exc:
        assert "not permitted to set SCHED_FIFO" in str(exc)
        pytest.skip("SCHED_FIFO not permitted here: the refusal is checked above")
    br.restore_scheduler(before)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    out = tmp_path / "rt"
    assert main(["bench", "realtime", "--out", str(out), "--cases", "swingup_pendubot", "--rates", "500",
                 "--backends", "compiled", "--duration", "0.1", "--paced", "--rt-priority", "1", "--no-figure"]) == 0
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert "paced at the control period (SCHED_FIFO 1)" in capsys.readouterr().out
    rep = json.loads((out / br.JSON_NAME).read_text())
    assert rep["paced"] is True and rep["scheduler"] == "SCHED_FIFO 1"
    (r,) = rep["runs"]
    assert r["calls"] == 50 and r["wall_s"] >= 49 * 0.002 and 0 <= r["started_late"] <= 49
    assert r["steal_s"] is None or r["steal_s"] >= 0.0
    _check_run(r, ["compiled"])


def test_steal_is_read_for_an_existing_cpu_and_none_for_another():
    s = br.steal_s(min(os.sched_getaffinity(0)))
    assert s is None or s >= 0.0
    assert br.steal_s(10 ** 6) is None
