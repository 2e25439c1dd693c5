"""The runtime needs no build environment (issue 23, item 4): with no compiler on PATH and the
codegen package unimportable, a prebuilt generated directory is loaded, verified and solved with
the compiled solve, and a closed-loop swing-up runs; no codegen module is ever imported."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from ddp_runtime.functions import GENERATED_DIR

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent("""
    import importlib.abc, shutil, sys

    class NoCodegen(importlib.abc.MetaPathFinder):  # the build is not there: importing it fails loudly
        def find_spec(self, name, path, target=None):
            if name == "codegen" or name.startswith("codegen."):
                raise ImportError(f"the runtime imported {name}")
            return None

    sys.meta_path.insert(0, NoCodegen())
    assert shutil.which("gcc") is None and shutil.which("g++") is None, "a compiler is on PATH"
    import numpy as np
    from ddp_runtime import load_model
    from ddp_runtime.ddp import DDPSolver
    from ddp_runtime.problem import Problem
    from ddp_runtime.types import Backend, InputMode, SolverOptions
    from ddp_runtime.experiments import make_config, run_swingup
    m = load_model("pendubot", "rk4")
    t = m.task
    res = DDPSolver(Problem(m, t.x0, 300, t.weights(), t.bounds()),
                    SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED)).solve()
    assert res.iterations > 1 and np.isfinite(res.cost)
    run = run_swingup(make_config("pendubot", "boxqp", duration=0.3))
    assert run is not None
    assert not [k for k in sys.modules if k == "codegen" or k.startswith("codegen.")]
    print("ok", res.iterations, res.stop_reason.value)
""")


def test_prebuilt_directory_runs_without_compiler_or_codegen(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(PATH=str(tmp_path / "empty-bin"), PYTHONPATH=str(ROOT), DDP_GENERATED_DIR=str(GENERATED_DIR),
               MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert proc.stdout.startswith("ok ")
