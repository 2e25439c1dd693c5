"""Integrator substeps of a model specification (codegen.spec.ModelSpec.substeps): the generated
step is `substeps` RK4 (or Euler) steps of dt / substeps, checked against NumPy integrators
written here; bad values are refused before any C is emitted."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
USER_MODEL = (ROOT / "examples" / "pendulum.py").read_text()


def _pendulum_rhs(x, u, p):
    g, m, l, b = p
    return np.array([x[1], (u - b * x[1] - m * g * l * np.sin(x[0])) / (m * l**2)])


def _rk4(x, u, p, h):
    k1 = _pendulum_rhs(x, u, p)
    k2 = _pendulum_rhs(x + h / 2 * k1, u, p)
    k3 = _pendulum_rhs(x + h / 2 * k2, u, p)
    k4 = _pendulum_rhs(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _codegen(*args):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, cwd=ROOT)


@pytest.mark.slow
def test_generated_step_is_substeps_of_the_integrator(tmp_path):
    from ddp_runtime.model import load_model
    model_file = tmp_path / "stiff_pendulum.py"
    assert 'horizon=200, duration=4.0)' in USER_MODEL
    model_file.write_text(USER_MODEL.replace("horizon=200, duration=4.0)", "horizon=200, duration=4.0), substeps=5"))
    gen = tmp_path / "gen"
    proc = _codegen("--model", str(model_file), "--generated-dir", str(gen), "--skip-sweep")
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((gen / "manifest.json").read_text())
    assert manifest["libraries"]["pendulum_rk4"]["model"]["substeps"] == 5
    rng = np.random.default_rng(3)
    for integ in ("rk4", "euler"):
        model = load_model("pendulum", integ, generated_dir=gen)
        p = np.array(model.params.vector(), dtype=float)
        for _ in range(20):
            x, u, dt = rng.uniform(-3, 3, 2), float(rng.uniform(-2, 2)), float(rng.uniform(0.05, 0.3))
            want = x.copy()
            for _ in range(5):
                want = _rk4(want, u, p, dt / 5) if integ == "rk4" else want + dt / 5 * _pendulum_rhs(want, u, p)
            one = _rk4(x, u, p, dt) if integ == "rk4" else x + dt * _pendulum_rhs(x, u, p)
            got = model.step(x, np.array([u]), model.params, dt)
            # round-off of 5 steps of O(10) operations on |x| <= O(10): 1e-12 is 1e4 ulps of headroom
            assert np.allclose(got, want, rtol=0, atol=1e-12), (integ, got, want)
            assert not np.allclose(got, one, rtol=0, atol=1e-9)  # it is not the single step


@pytest.mark.parametrize("value", ["0", "1.5", "True", "33"])
def test_bad_substeps_are_refused(tmp_path, value):
    model_file = tmp_path / "bad.py"
    model_file.write_text(USER_MODEL.replace("horizon=200, duration=4.0)", f"horizon=200, duration=4.0), substeps={value}"))
    proc = _codegen("--model", str(model_file), "--generated-dir", str(tmp_path / "gen"), "--skip-sweep")
    assert proc.returncode == 1
    assert "substeps must be an integer in [1, 32]" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
