"""Build the compiled backward sweep (codegen/sweep/backward_sweep.cpp) into generated/.

    python -m codegen.sweep_build [--out generated] [--force]
    build_sweep(out_dir, force=False) -> manifest dict

generated/
  libddp_sweep_<hash>.so   the library, named by its hash
  sweep_manifest.json      hash, library name and sha256, compiler, flags, versions

The hash covers the C++ source and header, the compiler flags, the compiler identity, the
ProxSuite version (its header-only solver is compiled in) and the CasADi version (whose wheel
ships the Eigen headers used). An up-to-date library (same hash, same checksum) is not rebuilt:
compiling the header-only ProxSuite solver takes about 20-30 s.

Like codegen.fingerprint, this module does not import CasADi or ProxSuite (only their package
metadata), so the runtime (ddp_runtime/compiled.py) imports it to recompute the hash.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from importlib import metadata
from pathlib import Path

from . import fingerprint

SWEEP_DIR = Path(__file__).resolve().parent / "sweep"
SOURCES = ("backward_sweep.cpp", "ddp_sweep.h")
CXX = "g++"
CXXFLAGS = ("-O2", "-std=c++17", "-fPIC", "-shared", "-DNDEBUG")
MANIFEST = "sweep_manifest.json"
LIB_PREFIX = "libddp_sweep_"
#: must equal ABI_VERSION in backward_sweep.cpp (checked at load time)
ABI_VERSION = 1


def proxsuite_version() -> str:
    return metadata.version("proxsuite")


def _locate(dist: str, suffix: str) -> Path:
    """Directory D such that D/<suffix> is a file installed by distribution ``dist``."""
    try:
        files = metadata.files(dist) or []
    except metadata.PackageNotFoundError as exc:
        raise fingerprint.CompilerError(f"package {dist!r} is not installed (needed to build the sweep)") from exc
    for f in files:
        if str(f).replace("\\", "/").endswith(suffix):
            path = Path(metadata.distribution(dist).locate_file(f)).resolve()
            root = path
            for _ in suffix.split("/"):
                root = root.parent
            if (root / suffix).is_file():
                return root
    raise fingerprint.CompilerError(f"cannot find {suffix} in the files of the installed {dist!r} package")


def include_dirs() -> list[Path]:
    """Eigen from the casadi wheel, ProxSuite's headers from the proxsuite wheel (found from the
    installed packages' file lists, never from a fixed path)."""
    return [_locate("casadi", "Eigen/Core"), _locate("proxsuite", "proxsuite/proxqp/dense/dense.hpp")]


def source_digest() -> str:
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode())
        h.update((SWEEP_DIR / name).read_bytes())
    return h.hexdigest()


def sweep_hash(compiler_id: str) -> str:
    """16 hex digits identifying the sweep library built by ``compiler_id``."""
    payload = {
        "sources": source_digest(),
        "cxxflags": list(CXXFLAGS),
        "compiler": compiler_id,
        "proxsuite": proxsuite_version(),
        "casadi": fingerprint.casadi_version(),
        "abi": ABI_VERSION,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def read_manifest(out_dir: Path) -> dict | None:
    path = Path(out_dir) / MANIFEST
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


def compile_sweep(so_file: Path, compiler: str = CXX) -> list[str]:
    """Compile backward_sweep.cpp to so_file (via a temporary file); CompilerError on failure."""
    tmp = so_file.with_name(so_file.name + ".tmp")
    incs = [f"-I{SWEEP_DIR}"] + [f"-I{d}" for d in include_dirs()]
    cmd = [compiler, *CXXFLAGS, *incs, str(SWEEP_DIR / "backward_sweep.cpp"), "-o", str(tmp)]
    fingerprint.run_compiler(cmd, tmp, so_file, "backward_sweep.cpp")
    return cmd


def build_sweep(out_dir: Path, force: bool = False, log=print) -> dict:
    """Build generated/libddp_sweep_<hash>.so unless an up-to-date one exists; return the manifest."""
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    compiler_id = fingerprint.compiler_identity(CXX)
    digest = sweep_hash(compiler_id)
    so_name = f"{LIB_PREFIX}{digest}.so"
    so_path = out_dir / so_name
    old = read_manifest(out_dir)
    if (not force and old and old.get("hash") == digest and so_path.exists()
            and fingerprint.file_sha256(so_path) == old.get("library_sha256")):
        log(f"  sweep: up to date ({digest})")
        return old
    t0 = time.perf_counter()
    cmd = compile_sweep(so_path)
    seconds = time.perf_counter() - t0
    for stale in out_dir.glob(f"{LIB_PREFIX}*.so"):
        if stale.name != so_name:
            stale.unlink()
    manifest = {
        "hash": digest,
        "library": so_name,
        "library_sha256": fingerprint.file_sha256(so_path),
        "compiler": compiler_id,
        "cxxflags": list(CXXFLAGS),
        "proxsuite": proxsuite_version(),
        "casadi": fingerprint.casadi_version(),
        "abi_version": ABI_VERSION,
        "sources_sha256": source_digest(),
        "command": cmd,
        "build_seconds": round(seconds, 1),
    }
    fingerprint.atomic_write_text(out_dir / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    log(f"  sweep: built {so_name} in {seconds:.1f} s")
    return manifest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen.sweep_build", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "generated",
                    help="output directory (default: generated/)")
    ap.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = ap.parse_args(argv)
    try:
        build_sweep(args.out, force=args.force)
    except fingerprint.CompilerError as exc:
        print(f"codegen.sweep_build: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
