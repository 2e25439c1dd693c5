"""The generated-library loader refuses missing, corrupt or stale code, and codegen rebuilds
only what is out of date. Every test works on a copy of generated/ (or a fresh build) in a
temporary directory, so nothing here disturbs the shared generated/ tree."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import codegen.__main__ as codegen_main
import codegen.emit as emit
from codegen import fingerprint
from ddp_runtime import load_model
from ddp_runtime.functions import GENERATED_DIR, GeneratedLibraryError, StaleLibraryError, load_library

ROBOT, INTEGRATOR = "pendubot", "rk4"
KEY = f"{ROBOT}_{INTEGRATOR}"
HINT = "make codegen"


@pytest.fixture
def gen_copy(tmp_path) -> Path:
    """A copy of generated/ (manifest and libraries; the loader needs nothing else)."""
    out = tmp_path / "generated"
    out.mkdir()
    shutil.copy2(GENERATED_DIR / "manifest.json", out / "manifest.json")
    for so in GENERATED_DIR.glob("*.so"):
        shutil.copy2(so, out / so.name)
    return out


def _manifest(d: Path) -> dict:
    return json.loads((d / "manifest.json").read_text())


def _so(d: Path) -> Path:
    return d / _manifest(d)["libraries"][KEY]["library"]


def test_intact_copy_loads_and_agrees(gen_copy):
    """Positive control: the untouched copy loads and computes what the original does."""
    x, u = [0.3, -0.2, 1.0, 0.5], [1.5]
    a = load_model(ROBOT, INTEGRATOR, generated_dir=gen_copy).step(x, u)
    b = load_model(ROBOT, INTEGRATOR).step(x, u)
    np.testing.assert_array_equal(a, b)


def test_missing_library_file(gen_copy):
    so = _so(gen_copy)
    so.unlink()
    with pytest.raises(GeneratedLibraryError, match=HINT) as exc:
        load_library(ROBOT, INTEGRATOR, gen_copy)
    assert not isinstance(exc.value, StaleLibraryError)
    assert so.name in str(exc.value) and "missing" in str(exc.value)
    with pytest.raises(GeneratedLibraryError, match=HINT):  # the public entry point too
        load_model(ROBOT, INTEGRATOR, generated_dir=gen_copy)


def test_corrupt_library_bytes(gen_copy):
    so = _so(gen_copy)
    data = bytearray(so.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])  # same size, other bytes
    so.write_bytes(bytes(data))
    with pytest.raises(StaleLibraryError, match="checksum") as exc:
        load_library(ROBOT, INTEGRATOR, gen_copy)
    assert HINT in str(exc.value)


def _fresh_check(d: Path) -> list[str]:
    from codegen.check import stale_libraries
    return [line for line in stale_libraries(d) if not line.startswith("sweep ")]  # the copy has no sweep


def test_edited_manifest_hash_is_reported_by_codegen_check_not_by_the_runtime(gen_copy):
    """Freshness against the sources is a check of a checkout (`python -m codegen check`); the
    runtime verifies integrity and ABI only, so a prebuilt directory loads without the build."""
    assert _fresh_check(gen_copy) == []
    m = _manifest(gen_copy)
    m["libraries"][KEY]["hash"] = "0" * 16
    (gen_copy / "manifest.json").write_text(json.dumps(m))
    stale = _fresh_check(gen_copy)
    assert len(stale) == 1 and stale[0].startswith(f"{KEY}: stale"), stale
    assert load_library(ROBOT, INTEGRATOR, gen_copy).nx == 4


def test_changed_generator_sources_are_reported_stale(gen_copy, monkeypatch):
    """Editing codegen/*.py changes the source digest, hence the expected hash of every library."""
    monkeypatch.setattr(fingerprint, "source_digest", lambda: "edited generator sources")
    stale = _fresh_check(gen_copy)
    assert len(stale) == len(_manifest(gen_copy)["libraries"]) and all("stale" in s for s in stale)


def test_other_compiler_is_reported_stale(gen_copy, monkeypatch):
    # the check hashes with the compiler installed now, not the one recorded in the manifest
    monkeypatch.setattr(fingerprint, "compiler_identity", lambda compiler="gcc": "cc (Other) 1.0")
    assert _fresh_check(gen_copy) and all("stale" in s for s in _fresh_check(gen_copy))


def test_codegen_check_command_exit_codes(gen_copy, capsys):
    from codegen.check import main
    shutil.copy2(GENERATED_DIR / "sweep_manifest.json", gen_copy / "sweep_manifest.json")
    assert main(["--generated-dir", str(gen_copy)]) == 0
    m = _manifest(gen_copy)
    m["libraries"][KEY]["hash"] = "0" * 16
    (gen_copy / "manifest.json").write_text(json.dumps(m))
    assert main(["--generated-dir", str(gen_copy)]) == 1
    assert f"{KEY}: stale" in capsys.readouterr().err


@pytest.mark.parametrize("field,value,message", [
    ("abi", "fortran-77", "has ABI 'fortran-77'"),
    ("platform", "linux-riscv64", "is built for linux-riscv64, this machine is"),
])
def test_foreign_library_is_refused_at_load(gen_copy, field, value, message):
    m = _manifest(gen_copy)
    m["libraries"][KEY][field] = value
    (gen_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StaleLibraryError, match=message):
        load_library(ROBOT, INTEGRATOR, gen_copy)


def test_manifest_of_another_schema_is_refused(gen_copy):
    m = _manifest(gen_copy)
    m["schema"] = 1
    (gen_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StaleLibraryError, match="manifest schema 1, this runtime reads schema 2"):
        load_library(ROBOT, INTEGRATOR, gen_copy)


def test_the_shipped_generated_directory_is_fresh():
    """What CI runs: every library of the generated directory matches today's sources."""
    from codegen.check import stale_libraries
    assert stale_libraries(GENERATED_DIR) == []


def test_missing_manifest(gen_copy):
    (gen_copy / "manifest.json").unlink()
    with pytest.raises(GeneratedLibraryError, match=HINT) as exc:
        load_library(ROBOT, INTEGRATOR, gen_copy)
    assert not isinstance(exc.value, StaleLibraryError)
    assert "manifest.json" in str(exc.value)


def test_corrupt_manifest_json(gen_copy):
    text = (gen_copy / "manifest.json").read_text()
    (gen_copy / "manifest.json").write_text(text[: len(text) // 2])  # truncated JSON
    with pytest.raises(GeneratedLibraryError, match="corrupt manifest") as exc:
        load_library(ROBOT, INTEGRATOR, gen_copy)
    assert not isinstance(exc.value, StaleLibraryError)
    assert HINT in str(exc.value)


def test_library_absent_from_manifest(gen_copy):
    m = _manifest(gen_copy)
    del m["libraries"][KEY]
    (gen_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(GeneratedLibraryError, match=HINT):
        load_library(ROBOT, INTEGRATOR, gen_copy)


# ---------------------------------------------------------------------------------------------
# compiler and rebuild behaviour
# ---------------------------------------------------------------------------------------------

def test_compiler_failure_reports_stderr(tmp_path):
    bad = tmp_path / "broken.c"
    bad.write_text("int broken(void) { return undeclared_identifier_xyz; }\n")
    so = tmp_path / "libbroken.so"
    with pytest.raises(fingerprint.CompilerError) as exc:
        emit.compile_library(bad, so)
    msg = str(exc.value)
    assert "undeclared_identifier_xyz" in msg and "error" in msg  # gcc's own diagnostic
    assert "broken.c" in msg
    assert not so.exists() and not so.with_suffix(".so.tmp").exists()


def test_missing_compiler_raises_compiler_error(tmp_path):
    c = tmp_path / "ok.c"
    c.write_text("int ok(void) { return 0; }\n")
    with pytest.raises(fingerprint.CompilerError):
        emit.compile_library(c, tmp_path / "libok.so", compiler="no-such-compiler-ddp2r")


def _euler_only_pendubot(monkeypatch):
    """Narrow codegen to one library (pendubot / Euler) to keep these tests at a few seconds."""
    from dataclasses import replace
    from codegen.models import SHIPPED
    monkeypatch.setitem(SHIPPED, "pendubot", replace(SHIPPED["pendubot"], integrators=("euler",)))


def test_codegen_second_run_is_up_to_date(tmp_path, monkeypatch, capsys):
    """`python -m codegen --out DIR` twice: the second run rebuilds nothing and says so. One
    library (pendubot/euler) instead of all, by narrowing the shipped pendubot to Euler, to keep the
    test at a few seconds; the library then loads from DIR."""
    _euler_only_pendubot(monkeypatch)
    out = tmp_path / "gen"
    assert codegen_main.main(["--model", "pendubot", "--out", str(out), "--skip-sweep"]) == 0
    first = capsys.readouterr().out
    assert "pendubot_euler: built" in first
    so = next(out.glob("libddp_pendubot_euler_*.so"))
    stamp = (so.stat().st_mtime_ns, fingerprint.file_sha256(so))
    c_stamp = (out / "ddp_pendubot_euler.c").stat().st_mtime_ns

    assert codegen_main.main(["--model", "pendubot", "--out", str(out), "--skip-sweep"]) == 0
    second = capsys.readouterr().out
    assert "pendubot_euler: up to date" in second and "built" not in second
    assert (so.stat().st_mtime_ns, fingerprint.file_sha256(so)) == stamp
    assert (out / "ddp_pendubot_euler.c").stat().st_mtime_ns == c_stamp
    assert sorted(p.name for p in out.glob("*.so")) == [so.name]

    m = load_model("pendubot", "euler", generated_dir=out)
    ref = load_model("pendubot", "euler")
    x, u = [0.1, 0.2, -0.3, 0.4], [2.0]
    np.testing.assert_array_equal(m.step(x, u), ref.step(x, u))


def test_codegen_cli_reports_compiler_error(tmp_path, monkeypatch, capsys):
    """A compiler failure surfaces as exit status 1 and a 'codegen:' message with the stderr."""
    _euler_only_pendubot(monkeypatch)
    # force-include a header that does not exist: gcc fails on any C file
    monkeypatch.setattr(fingerprint, "CFLAGS", fingerprint.CFLAGS + ("-include", "no_such_header_ddp2r.h"))
    assert codegen_main.main(["--model", "pendubot", "--out", str(tmp_path / "gen"), "--skip-sweep"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("codegen: compiling ddp_pendubot_euler.c failed")
    assert "no_such_header_ddp2r.h" in err and "error" in err
    assert not list((tmp_path / "gen").glob("*.so"))


@pytest.mark.parametrize("force", [False, True], ids=["plain", "force"])
def test_codegen_recovers_from_corrupt_manifest(tmp_path, monkeypatch, capsys, force):
    _euler_only_pendubot(monkeypatch)
    out = tmp_path / "gen"
    out.mkdir()
    (out / "manifest.json").write_text('{"libraries": {')  # what the runtime calls a corrupt manifest
    assert codegen_main.main(["--model", "pendubot", "--out", str(out), "--skip-sweep"] + (["--force"] if force else [])) == 0
    assert "pendubot_euler: built" in capsys.readouterr().out
    load_library("pendubot", "euler", out)
