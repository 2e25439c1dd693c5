"""Shared pytest configuration: print the worst errors recorded by the numerical checks."""
from __future__ import annotations

import reference_model


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not reference_model.WORST:
        return
    tr = terminalreporter
    tr.section("worst observed errors (max |err|, max err/allowed)")
    width = max(len(k) for k in reference_model.WORST)
    for check in sorted(reference_model.WORST):
        err, ratio = reference_model.WORST[check]
        tr.write_line(f"{check:<{width}}  {err:10.3e}  {ratio:8.3e}")
