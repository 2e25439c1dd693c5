"""Installable as a package, not only as a checkout: build the wheel, install it into a fresh
virtualenv (no editable install, the dependencies taken from this environment), and from a
directory outside the checkout run codegen and a short swing-up. Fails (never skips) when the
wheel cannot be built or installed."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def _run(cmd, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc


def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    dist = tmp_path / "dist"
    src = tmp_path / "src"  # build from a copy: setuptools writes build/ into the source tree
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "results", "generated",
                                                             "*.egg-info", "__pycache__", ".pytest_cache"))
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)])
    wheel = next(dist.glob("*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("codegen/sweep/ddp_solve.cpp", "codegen/sweep/backward_sweep.cpp", "codegen/sweep/ddp_sweep.h", "codegen/models/arm2r.py",
                   "ddp_runtime/defaults.toml", "ddp_runtime/arm/robots/paper_arm.toml", "ddp_runtime/arm/params.py"):
        assert needed in names, needed
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    # the dependencies (casadi, proxsuite, ...) from this environment, read after the venv's own
    # site-packages; .pth lines add paths without running this environment's .pth files, so the
    # checkout's editable install is not visible in the new venv
    purelib = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    import casadi
    import cffi
    import proxsuite  # a cmeel package: its own directory, added by a .pth of this environment
    deps = {sysconfig.get_paths()["purelib"]} | {str(Path(m.__file__).resolve().parent.parent)
                                                  for m in (casadi, cffi, proxsuite)}
    (purelib / "zz_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)])
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DDP_GENERATED_DIR")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # the per-user default generated directory
    where = _run([str(py), "-c", "import ddp_runtime, codegen; print(ddp_runtime.__file__); print(codegen.__file__)"],
                 cwd=work, env=env).stdout.split()
    assert all(str(purelib) in w for w in where), where  # the installed package, not the checkout
    _run([str(py), "-m", "codegen", "--model", "pendubot", "--model", "arm_full", "--skip-sweep"], cwd=work, env=env)
    gen = tmp_path / "cache" / "ddp2r" / "generated"
    assert (gen / "manifest.json").is_file()
    out = work / "run"
    # the run itself needs no build environment: no compiler on PATH, and no codegen module imported
    no_cc = dict(env, PATH=str(tmp_path / "empty-bin"))
    proc = _run([str(py), "-X", "importtime", "-m", "ddp_runtime", "swingup", "--robot", "pendubot", "--backend",
                 "python", "--duration", "0.1", "--no-estimation", "--first-iterations", "3", "--out", str(out),
                 "--no-progress", "--no-figures"], cwd=work, env=no_cc)
    imported = [line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")]
    assert "ddp_runtime.ddp" in imported and not [m for m in imported if m.split(".")[0] == "codegen"]
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 10 and s["bound_violations"] == 0 and s["nonfinite_controls"] == 0
    # --generated-dir and the environment variable choose another directory
    other = tmp_path / "other"
    _run([str(py), "-m", "codegen", "--model", "cartpole", "--skip-sweep", "--generated-dir", str(other)], cwd=work,
         env=env)
    env2 = dict(env, DDP_GENERATED_DIR=str(other))
    _run([str(py), "-c", "from ddp_runtime import load_model; m = load_model('cartpole'); assert m.nx == 4"],
         cwd=work, env=env2)
