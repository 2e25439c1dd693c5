"""The generated directory as the runtime sees it: where it is, what its manifests promise, and
how a library is verified before it is loaded. No codegen import and no compiler: a generated
directory built on one machine runs on another that has neither (issue 23, item 4).

    <generated dir>/manifest.json         model libraries: per library its file, sha256, ports, abi, platform
    <generated dir>/sweep_manifest.json   compiled solvers, one per model size (nx, nu)
    <generated dir>/ddp_sweep.h           the compiled solver's C declarations (cffi reads them)

At load the runtime checks the manifest's schema, the library's ABI (the calling convention of
the generated functions; the compiled solver's ABI version, asked from the library itself), the
platform it was built for, and the library file's sha256. Whether a library is fresh against
the sources that produced it (generator, model file, CasADi, compiler, flags) is a question for
a checkout: ``python -m codegen check`` (run by the tests and CI; ``make codegen`` rebuilds).

codegen writes these manifests and imports the constants below from here, so the two sides
agree by construction.
"""
from __future__ import annotations

import hashlib
import os
import platform
import sys
from pathlib import Path

#: environment variable naming the generated directory (overrides the default)
GENERATED_ENV = "DDP_GENERATED_DIR"
MODEL_MANIFEST = "manifest.json"
SWEEP_MANIFEST = "sweep_manifest.json"
SWEEP_HEADER = "ddp_sweep.h"
SWEEP_LIB_PREFIX = "libddp_sweep_"
#: layout version of both manifests (entries: library, library_sha256, abi, platform)
MANIFEST_SCHEMA = 2
#: the generated model functions' C calling convention the runtime binds (functions.py cdef)
MODEL_ABI = "casadi-c: int f(const double** arg, double** res, long long* iw, double* w, int mem)"
#: the compiled solver's ABI (ddp_sweep.h); must equal ABI_VERSION in codegen/sweep/backward_sweep.cpp
SWEEP_ABI_VERSION = 7

PACKAGE_ROOT = Path(__file__).resolve().parent.parent  # the checkout, or site-packages
HINT = "run `make codegen` (or `python -m codegen`) to regenerate it"


class GeneratedLibraryError(RuntimeError):
    """The generated library is missing, corrupt or inconsistent with its manifest."""


class StaleLibraryError(GeneratedLibraryError):
    """The generated library was produced for another runtime (ABI, schema, platform), or its file
    does not match the manifest's checksum."""


def platform_tag() -> str:
    """What a compiled library is built for: operating system and machine, e.g. linux-x86_64."""
    return f"{sys.platform}-{platform.machine()}"


def default_generated_dir() -> Path:
    """Where generated code lives: $DDP_GENERATED_DIR if set; else the checkout's generated/ when
    this package runs from a checkout (a pyproject.toml and generated/ beside ddp_runtime/); else a
    per-user cache directory ($XDG_CACHE_HOME or ~/.cache, /ddp2r/generated)."""
    env = os.environ.get(GENERATED_ENV)
    if env:
        return Path(env).expanduser().resolve()
    if (PACKAGE_ROOT / "pyproject.toml").is_file() and (PACKAGE_ROOT / "generated").is_dir():
        return PACKAGE_ROOT / "generated"
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache).expanduser().resolve() / "ddp2r" / "generated"


def generated_dir(directory: Path | str | None = None) -> Path:
    """``directory`` if given, else the default generated directory."""
    return Path(directory).expanduser().resolve() if directory is not None else default_generated_dir()


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def size_key(nx: int, nu: int) -> str:
    """The compiled solver's key for a model size."""
    return f"nx{nx}_nu{nu}"


def resolve_spec_source(record: dict) -> Path:
    """The file a manifest's spec_source record names ("codegen:<path>" for a shipped model)."""
    path = record["path"]
    if path.startswith("codegen:"):
        return PACKAGE_ROOT / "codegen" / path[len("codegen:"):]
    return Path(path)


def check_manifest_schema(manifest: dict, path: Path, hint: str = HINT) -> None:
    """StaleLibraryError unless the manifest at path has this runtime's layout."""
    schema = manifest.get("schema")
    if schema != MANIFEST_SCHEMA:
        raise StaleLibraryError(f"{path} has manifest schema {schema!r}, this runtime reads schema "
                                f"{MANIFEST_SCHEMA}; {hint}")


def verify_library(entry: dict, path: Path, what: str, abi, hint: str = HINT) -> None:
    """Refuse (GeneratedLibraryError / StaleLibraryError, one line) a library file that is missing,
    built for another ABI or platform, or whose sha256 differs from its manifest entry."""
    if not path.is_file():
        raise GeneratedLibraryError(f"{what} {path} is missing; {hint}")
    if entry.get("abi") != abi:
        raise StaleLibraryError(f"{what} {path.name} has ABI {entry.get('abi')!r}, this runtime calls {abi!r}; {hint}")
    built_for = entry.get("platform")
    if built_for != platform_tag():
        raise StaleLibraryError(f"{what} {path.name} is built for {built_for}, this machine is {platform_tag()}; "
                                f"{hint} on this machine")
    if file_sha256(path) != entry.get("library_sha256"):
        raise StaleLibraryError(f"{what} {path.name} does not match its manifest checksum; {hint}")
