"""The machine a benchmark ran on (bench.py, bench_realtime.py): Python, platform, CPU model,
CPU count and the versions of the numerical packages."""
from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path


def machine() -> dict:
    def v(p):
        try:
            return metadata.version(p)
        except metadata.PackageNotFoundError:
            return None
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"python": platform.python_version(), "platform": platform.platform(), "cpu": cpu,
            "cpus": os.cpu_count(), "numpy": v("numpy"), "casadi": v("casadi"), "proxsuite": v("proxsuite"),
            "cffi": v("cffi")}
