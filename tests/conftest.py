"""Shared pytest configuration: print the worst errors recorded by the numerical checks (with
pytest-xdist, `make test`'s two workers: each worker's records are sent to the controller at
its end and merged there)."""
from __future__ import annotations

import pytest

import reference_model


def pytest_sessionfinish(session):
    """On an xdist worker: its records to the controller (config.workeroutput)."""
    out = getattr(session.config, "workeroutput", None)
    if out is not None:
        out["worst"] = {k: [float(e), float(r)] for k, (e, r) in reference_model.WORST.items()}


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """On the xdist controller: a finished worker's records merged into this process's."""
    for check, (err, ratio) in getattr(node, "workeroutput", {}).get("worst", {}).items():
        reference_model.record(check, err, ratio)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not reference_model.WORST:
        return
    tr = terminalreporter
    tr.section("worst observed errors (max |err|, max err/allowed)")
    width = max(len(k) for k in reference_model.WORST)
    for check in sorted(reference_model.WORST):
        err, ratio = reference_model.WORST[check]
        tr.write_line(f"{check:<{width}}  {err:10.3e}  {ratio:8.3e}")
