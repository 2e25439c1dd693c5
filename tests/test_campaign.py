"""ddp_runtime.campaign: spec order, process pool = in-process = Dask, JSON-lines streaming and resume."""
from __future__ import annotations

import json

import pytest

from ddp_runtime.campaign import CampaignError, load_done, run_campaign
from ddp_runtime.realaigym import campaigns as C
from ddp_runtime.realaigym.simulate import Faults, PDFactory

CALLS: list = []


def square(spec):
    CALLS.append(spec)
    return {"spec": spec, "sq": spec * spec}


def slow_first(spec):
    import time
    time.sleep(0.3 if spec == 0 else 0.0)
    return {"spec": spec}


def _bench_jobs(n=4, robot="pendubot"):
    """Short (0.4 s) benchmark runs of a trivial controller with noise / perturbation faults."""
    specs = C.robustness_specs(robot)
    picks = [specs[i] for i in (0, 215, 430, 700)][:n]
    return [C.Job(PDFactory(robot=robot), C.RunSpec(s.robot, s.test, s.level, s.value, s.rep, s.param, s.params,
                                                    s.faults, t_final=0.4)) for s in picks]


def test_order_and_pool_equals_inprocess():
    specs = list(range(6))
    a = run_campaign(square, specs, progress=False)
    b = run_campaign(slow_first, specs, workers=2, progress=False)
    assert [r["spec"] for r in a] == specs
    assert [r["spec"] for r in b] == specs  # spec order although spec 0 finishes last


def test_jsonl_stream_and_resume(tmp_path):
    f = tmp_path / "runs.jsonl"
    CALLS.clear()
    run_campaign(square, [1, 2, 3], jsonl=f, progress=False)
    assert CALLS == [1, 2, 3]
    lines = f.read_text().splitlines()
    assert [json.loads(x)["key"] for x in lines] == ["1", "2", "3"]
    # an interruption: the last record torn mid-write
    f.write_text("\n".join(lines[:2]) + "\n" + lines[2][:10])
    assert set(load_done(f)) == {"1", "2"}
    CALLS.clear()
    res = run_campaign(square, [1, 2, 3, 4], jsonl=f, progress=False)
    assert CALLS == [3, 4]
    assert [r["sq"] for r in res] == [1, 4, 9, 16]
    assert set(load_done(f)) == {"1", "2", "3", "4"}
    CALLS.clear()
    run_campaign(square, [1, 2, 3, 4], jsonl=f, progress=False)
    assert CALLS == []


def test_a_file_of_another_configuration_is_refused_not_resumed(tmp_path):
    f = tmp_path / "runs.jsonl"
    CALLS.clear()
    run_campaign(square, [1, 2], jsonl=f, progress=False, config="A")
    assert all(json.loads(x)["config"] == "A" for x in f.read_text().splitlines())
    CALLS.clear()
    res = run_campaign(square, [1, 2, 3], jsonl=f, progress=False, config="A")  # same config: resumed
    assert CALLS == [3] and [r["sq"] for r in res] == [1, 4, 9]
    before = f.read_text()
    with pytest.raises(CampaignError, match="another configuration"):
        run_campaign(square, [1, 2, 3], jsonl=f, progress=False, config="B")
    assert f.read_text() == before  # nothing written, nothing lost
    plain = tmp_path / "plain.jsonl"
    run_campaign(square, [1], jsonl=plain, progress=False)  # written without a config
    with pytest.raises(CampaignError, match="another configuration"):
        load_done(plain, "A")


def test_bad_arguments():
    with pytest.raises(CampaignError):
        run_campaign(square, [1, 1], progress=False)
    with pytest.raises(CampaignError):
        run_campaign(square, [1], workers=0, progress=False)
    with pytest.raises(CampaignError):
        run_campaign(square, [1], scheduler="localhost:1", progress=False)


def _strip(results):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "controller_s", "plant_s")} for r in results]


def test_benchmark_runs_pool_vs_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    jobs = _bench_jobs()
    pool = run_campaign(C.run_job, jobs, key=C.job_key, workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        das = run_campaign(C.run_job, jobs, key=C.job_key, scheduler=cluster.scheduler_address,
                           jsonl=tmp_path / "d.jsonl", progress=False)
    assert [r["key"] for r in das] == [j.key for j in jobs]
    assert _strip(pool) == _strip(das)
    assert any(r["x_final"] != pool[0]["x_final"] for r in pool[1:])
    assert len(load_done(tmp_path / "d.jsonl")) == len(jobs)


def test_jobs_are_deterministic():
    j = _bench_jobs(1)[0]
    j = C.Job(j.factory, C.RunSpec("pendubot", "vel_noise", 3, 0.1, 2, params=j.spec.params,
                                   faults=Faults(vel_noise=0.1, seed=(0, 2, 3, 2)), t_final=0.4))
    assert _strip([C.run_job(j)]) == _strip([C.run_job(j)])


def boom(spec):
    if spec == 3:
        raise RuntimeError("run 3 failed")
    return {"spec": spec}


def test_failing_run_keeps_finished_results(tmp_path):
    f = tmp_path / "r.jsonl"
    with pytest.raises(RuntimeError):
        run_campaign(boom, [1, 2, 3], jsonl=f, progress=False)
    assert set(load_done(f)) == {"1", "2"}
    with pytest.raises(RuntimeError):
        run_campaign(boom, [4, 5, 3, 6], workers=2, jsonl=tmp_path / "p.jsonl", progress=False)
