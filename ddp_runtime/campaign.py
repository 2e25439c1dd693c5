"""Run a list of picklable specs through a top-level function, in parallel, resumably.

  results = run_campaign(fn, specs, key=lambda s: s.key, workers=2)            # process pool (spawn)
  results = run_campaign(fn, specs, key=..., scheduler="tcp://host:8786")      # Dask distributed

``fn(spec)`` must be a module-level function returning a JSON-serialisable dict. Results come back
in spec order whatever the executor and the completion order. With ``jsonl`` each result is
appended to that file as soon as it arrives (one line {"key": ..., "result": ...}, flushed), so an
interrupted campaign keeps what finished; run again with the same file and the specs whose key is
already there are not run again (their stored results are returned). A torn last line (the
interruption hit mid-write) is ignored. With ``config`` (a string naming everything a result
depends on beyond its key: the controller's configuration, seeds, ...) every line carries it, and
a file with lines of another config is refused (CampaignError) instead of resumed: changing the
configuration and re-running into the same file would otherwise return the old runs' results.
Dask is optional: pip install '.[dask]'.
"""
from __future__ import annotations

import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Sequence

from .io import _jsonable, ensure_dir


class CampaignError(RuntimeError):
    pass


def load_done(jsonl: Path | str | None, config: str | None = None) -> dict[str, Any]:
    """key -> result of the complete lines of a campaign file (missing file: empty). With
    ``config``, a line written under another config (or none) is a CampaignError."""
    done: dict[str, Any] = {}
    if jsonl is None or not Path(jsonl).exists():
        return done
    with open(jsonl, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn line from an interrupted write
            if isinstance(rec, dict) and "key" in rec and "result" in rec:
                if config is not None and rec.get("config") != config:
                    raise CampaignError(f"{jsonl} holds runs of another configuration (config "
                                        f"{rec.get('config')!r}, this campaign's {config!r}): write into "
                                        "another directory or delete the file to start over")
                done[str(rec["key"])] = rec["result"]
    return done


class _Sink:
    def __init__(self, path: Path | str | None, config: str | None = None):
        self.f = None
        self.config = config
        if path is not None:
            path = Path(path)
            ensure_dir(path.parent)
            # a torn last line would glue onto the next record: start on a fresh line
            needs_nl = path.exists() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
            self.f = open(path, "a", encoding="utf-8")
            if needs_nl:
                self.f.write("\n")

    def write(self, key: str, result) -> None:
        if self.f is None:
            return
        rec = {"key": key, "result": _jsonable(result)}
        if self.config is not None:
            rec["config"] = self.config
        self.f.write(json.dumps(rec) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self) -> None:
        if self.f is not None:
            self.f.close()


def run_campaign(fn: Callable[[Any], Any], specs: Sequence[Any], key: Callable[[Any], str] = str,
                 workers: int = 1, scheduler: str | None = None, jsonl: Path | str | None = None,
                 progress: bool = True, desc: str = "campaign", config: str | None = None) -> list:
    """Results of fn(spec) for every spec, in spec order (see the module docstring).

    workers: processes of a local pool (spawn); 1 (and no scheduler) runs in this process.
    scheduler: "tcp://HOST:PORT" of a running dask.distributed scheduler (workers is ignored).
    """
    keys = [str(key(s)) for s in specs]
    if len(set(keys)) != len(keys):
        raise CampaignError("spec keys must be unique")
    if not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers must be an integer >= 1, got {workers!r}")
    done = load_done(jsonl, config)
    results: list = [None] * len(specs)
    todo = []
    for i, k in enumerate(keys):
        if k in done:
            results[i] = done[k]
        else:
            todo.append(i)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=desc, unit="run")
    sink = _Sink(jsonl, config)

    def finish(i, res):
        res = _jsonable(res)
        results[i] = res
        sink.write(keys[i], res)
        if bar is not None:
            bar.update(1)

    try:
        if not todo:
            pass
        elif scheduler is not None:
            _run_dask(fn, specs, todo, scheduler, finish)
        elif workers == 1:
            for i in todo:
                finish(i, fn(specs[i]))
        else:
            ctx = multiprocessing.get_context("spawn")
            ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
            try:
                futs = {ex.submit(fn, specs[i]): i for i in todo}
                for fut in as_completed(futs):
                    finish(futs[fut], fut.result())
            except BaseException:
                # interrupted or a run raised: do not wait for the runs in flight (what finished
                # is in the JSON-lines file); stop the workers
                procs = list(getattr(ex, "_processes", {}).values())
                ex.shutdown(wait=False, cancel_futures=True)
                for proc in procs:
                    if proc.is_alive():
                        proc.terminate()
                raise
            ex.shutdown(wait=True)
    finally:
        sink.close()
        if bar is not None:
            bar.close()
    return results


def _run_dask(fn, specs, todo, scheduler: str, finish) -> None:
    try:
        from distributed import Client, as_completed as das_completed
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise CampaignError("a Dask scheduler needs dask.distributed: pip install '.[dask]'") from exc
    if not isinstance(scheduler, str) or not scheduler.startswith(("tcp://", "inproc://", "tls://")):
        raise CampaignError(f"scheduler must look like tcp://HOST:PORT, got {scheduler!r}")
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise CampaignError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from exc
    try:
        futs = client.map(fn, [specs[i] for i in todo], pure=False)
        index = {f.key: i for f, i in zip(futs, todo)}
        for fut in das_completed(futs):
            finish(index[fut.key], fut.result())
    finally:
        client.close()
