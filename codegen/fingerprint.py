"""Hash of everything that produces a generated library (no CasADi import).

The hash covers the generator's source files, the file that defines the model specification
(a shipped model's module or a user's model file), the generation options, the CasADi version,
the compiler's identity and the compiler flags. The library file is named by it; ``make codegen``
rebuilds a library whose hash differs from the one of the current tree, and ``python -m codegen
check`` reports it (codegen/check.py). The runtime does not recompute it: it verifies what it
loads against the manifest (ddp_runtime/artifacts.py, whose layout constants this package uses).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path

from ddp_runtime.artifacts import (GENERATED_ENV, MANIFEST_SCHEMA, MODEL_ABI, default_generated_dir,  # noqa: F401
                                   file_sha256, platform_tag, resolve_spec_source)

CODEGEN_DIR = Path(__file__).resolve().parent
SOURCE_FILES = ("spec.py", "cost.py", "bundle.py", "emit.py", "fingerprint.py", "models/lagrange.py")
COMPILER = "gcc"
CFLAGS = ("-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off")
DEFAULT_HORIZONS = (300,)


class CompilerError(RuntimeError):
    """The C compiler failed or could not be run; carries its stderr."""


def casadi_version() -> str:
    return metadata.version("casadi")


def compiler_identity(compiler: str = COMPILER) -> str:
    path = shutil.which(compiler)
    if path is None:
        raise CompilerError(f"C compiler {compiler!r} not found on PATH (needed by `make codegen`)")
    proc = subprocess.run([path, "--version"], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise CompilerError(f"`{compiler} --version` failed ({proc.returncode}):\n{proc.stderr}")
    return proc.stdout.splitlines()[0].strip()


def source_digest() -> str:
    h = hashlib.sha256()
    for name in SOURCE_FILES:
        h.update(name.encode())
        h.update((CODEGEN_DIR / name).read_bytes())
    return h.hexdigest()


def spec_source_record(source: str | None) -> dict:
    """{"path", "sha256"} of the file defining a specification: relative to codegen/ for a
    shipped model (so a checkout or an installed package can move), absolute for a user's file."""
    if source is None:
        raise CompilerError("the model specification has no source file (set ModelSpec.source)")
    path = Path(source).resolve()
    try:
        rel = path.relative_to(CODEGEN_DIR)
        shown = f"codegen:{rel.as_posix()}"
    except ValueError:
        shown = str(path)
    return {"path": shown, "sha256": file_sha256(path)}


def library_hash(key: str, horizons: tuple[int, ...], compiler_id: str, spec_source: dict) -> str:
    """16 hex digits identifying one generated library (key = <model>_<integrator>)."""
    payload = {
        "library": key,
        "spec_source": spec_source["sha256"],
        "horizons": list(horizons),
        "sources": source_digest(),
        "casadi": casadi_version(),
        "compiler": compiler_id,
        "cflags": list(CFLAGS),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def read_libraries_manifest(path: Path) -> dict:
    """A build manifest {"libraries": {...}, ...} at path; a missing or corrupt one, or one of
    another layout, counts as empty (everything is rebuilt)."""
    try:
        data = json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return {"libraries": {}}
    if not isinstance(data, dict) or not isinstance(data.get("libraries"), dict):
        return {"libraries": {}}
    return data


def atomic_write_text(path: Path, text: str) -> None:
    """Write text to path through a temporary file in the same directory (mode 0644)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def run_compiler(cmd: list[str], tmp: Path, target: Path, what: str) -> None:
    """Run a compiler command that writes tmp, then move tmp onto target. CompilerError, with the
    compiler's stderr, when it cannot be run or exits non-zero (tmp is then removed)."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:  # compiler not found or not executable
        raise CompilerError(f"cannot run the compiler {cmd[0]!r}: {exc}") from exc
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise CompilerError(f"compiling {what} failed (exit {proc.returncode}): {' '.join(cmd)}\n{proc.stderr}")
    os.replace(tmp, target)
