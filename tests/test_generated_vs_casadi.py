"""Every generated C function agrees with the same CasADi Function evaluated in-process.

For each library in generated/manifest.json the functions are rebuilt by
codegen.bundle.build_functions(robot, integrator, horizons) and evaluated by CasADi's own virtual
machine at random (physically meaningful) inputs; the compiled function from the .so must give
the same outputs to 1e-12, relative where values exceed 1 (|a - b| <= 1e-12 max(1, |b|)). Both
evaluate the same expression graph with IEEE double arithmetic (-ffp-contract=off, no fast-math),
so they should agree to the last few bits.
"""
from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

import reference_model as ref
from codegen.bundle import build_functions
from codegen.bundle import Integrator
from ddp_runtime.functions import GENERATED_DIR, load_library

RTOL = 1e-12
N_DRAWS = 3  # random input sets per function


def _manifest():
    return json.loads((GENERATED_DIR / "manifest.json").read_text())


LIBRARIES = sorted(_manifest()["libraries"])


def _spd_blocks(rng, rows, cols):
    """(rows, cols) made of side-by-side SPD (rows x rows) blocks."""
    return np.concatenate(list(ref.random_spd(rng, cols // rows, rows)), axis=1)


def _states(rng, rows, cols):
    if rows == 4:
        return ref.random_states(rng, cols, angle=2 * np.pi, rate=10.0).T
    return rng.uniform(-2.0, 2.0, (rows, cols))


def random_input(rng, name: str, shape):
    """A plausible value for the generated function input called ``name`` (bundle.py names)."""
    rows, cols = shape
    if name in ("x", "x0", "xbar", "x_ref", "X", "Xbar"):
        return _states(rng, rows, cols)
    if name == "p":
        if rows == len(ref.DEFAULT_PARAMS):
            return ref.random_params(rng, 1).T
        import reference_cart
        model = {7: reference_cart.cartpole, 13: reference_cart.cart_double_pendulum}.get(rows)
        base = model.default_vector() if model is not None else np.ones(rows)
        return (base * rng.uniform(0.8, 1.2, rows)).reshape(rows, 1)
    if name == "dt":
        return np.array([[rng.uniform(0.005, 0.02)]])
    if name in ("P", "R", "P_N"):
        return _spd_blocks(rng, rows, cols)
    if name == "u_min":
        return -rng.uniform(0.5, 5.0, shape)
    if name == "u_max":
        return rng.uniform(0.5, 5.0, shape)
    if name == "alpha":
        return rng.uniform(0.0, 1.0, shape)
    if name == "K":
        return rng.normal(scale=0.3, size=shape)
    if name in ("u", "v", "U", "V", "ubar", "Ubar", "k"):
        return rng.uniform(-5.0, 5.0, shape)
    return rng.normal(size=shape)  # lam, LAM


@pytest.fixture(scope="module", params=LIBRARIES)
def library(request):
    key = request.param
    entry = _manifest()["libraries"][key]
    from codegen.models import SHIPPED
    name = entry["model"]["name"]
    fns = build_functions(SHIPPED[name], Integrator(entry["integrator"]), tuple(entry["horizons"]))
    return key, entry, {f.name(): f for f in fns}, load_library(name, entry["integrator"])


def test_manifest_lists_the_bundle(library):
    """The manifest's function list and port names/shapes are those of build_functions."""
    key, entry, fns, _ = library
    assert set(entry["functions"]) == set(fns), key
    for name, sig in entry["functions"].items():
        f = fns[name]
        assert [p["name"] for p in sig["inputs"]] == f.name_in()
        assert [p["name"] for p in sig["outputs"]] == f.name_out()
        assert [tuple(p["shape"]) for p in sig["inputs"]] == [f.size_in(i) for i in range(f.n_in())]
        assert [tuple(p["shape"]) for p in sig["outputs"]] == [f.size_out(i) for i in range(f.n_out())]


def test_every_generated_function_matches_casadi(library):
    key, entry, fns, lib = library
    rng = np.random.default_rng(100 + LIBRARIES.index(key))
    worst = 0.0
    for name, sig in entry["functions"].items():
        f, compiled = fns[name], lib.function(name)
        for _ in range(N_DRAWS):
            args = [random_input(rng, p["name"], tuple(p["shape"])) for p in sig["inputs"]]
            expected = [np.array(o) for o in f.call([ca.DM(a) for a in args])]
            got = compiled(*args)
            assert len(got) == len(expected) == f.n_out()
            for port, g, e in zip(sig["outputs"], got, expected):
                assert g.shape == e.shape == tuple(port["shape"]), (name, port["name"])
                if g.size == 0:  # a model without inequalities: path_g / terminal_h have no entries
                    continue
                assert np.isfinite(e).all(), (name, port["name"], "non-finite reference value")
                err = np.abs(g - e) / np.maximum(1.0, np.abs(e))
                worst = max(worst, float(err.max()))
                assert err.max() <= RTOL, f"{key}.{name}.{port['name']}: relative error {err.max():.3e}"
    ref.record(f"generated vs casadi ({key})", worst, worst / RTOL)
