"""Build the compiled solver (codegen/sweep/ddp_solve.cpp: the whole DDP solve, with the backward sweep of
codegen/sweep/backward_sweep.cpp in the same translation unit) into the generated directory,
one library per model size (nx, nu): the sizes are compile-time constants (-DDDP_NX, -DDDP_NU).

    python -m codegen.sweep_build [--out generated] [--sizes 4x1 6x1] [--force]
    build_sweep(out_dir, sizes=[(4, 1)], force=False) -> manifest dict

generated/
  libddp_sweep_nx<nx>_nu<nu>_<hash>.so   one library per size, named by its hash
  ddp_sweep.h                            the C declarations the runtime hands to cffi
  sweep_manifest.json                    per size: hash, library name, sha256, ABI, platform; compiler, flags,
                                         versions; the header's sha256 (layout: ddp_runtime/artifacts.py)

The hash covers the C++ source and header, the size, the compiler flags, the compiler identity,
the ProxSuite version (its header-only solver is compiled in) and the CasADi version (whose wheel
ships the Eigen headers used). An up-to-date library (same hash, same checksum) is not rebuilt:
compiling the header-only ProxSuite solver takes about 20-30 s per size; missing sizes are
compiled in parallel (one compiler process per core).

Like codegen.fingerprint, this module does not import CasADi or ProxSuite (only their package
metadata); ``python -m codegen check`` recomputes the hash with it (the runtime does not).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from importlib import metadata
from pathlib import Path

from ddp_runtime.artifacts import (MANIFEST_SCHEMA, SWEEP_ABI_VERSION, SWEEP_HEADER, SWEEP_LIB_PREFIX, SWEEP_MANIFEST,
                                   platform_tag, size_key)

from . import fingerprint

SWEEP_DIR = Path(__file__).resolve().parent / "sweep"
SOURCES = ("ddp_solve.cpp", "backward_sweep.cpp", "ddp_sweep.h")
#: the one translation unit compiled (it includes backward_sweep.cpp)
MAIN_SOURCE = "ddp_solve.cpp"
CXX = "g++"
CXXFLAGS = ("-O2", "-std=c++17", "-fPIC", "-shared", "-DNDEBUG")
MANIFEST = SWEEP_MANIFEST
LIB_PREFIX = SWEEP_LIB_PREFIX
#: must equal ABI_VERSION in backward_sweep.cpp (the runtime asks the library at load time)
ABI_VERSION = SWEEP_ABI_VERSION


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


def sweep_hash(compiler_id: str, nx: int, nu: int) -> str:
    """16 hex digits identifying the sweep library of size (nx, nu) built by ``compiler_id``."""
    payload = {
        "size": [nx, nu],
        "sources": source_digest(),
        "cxxflags": list(CXXFLAGS),
        "compiler": compiler_id,
        "proxsuite": proxsuite_version(),
        "casadi": fingerprint.casadi_version(),
        "abi": ABI_VERSION,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def read_manifest(out_dir: Path) -> dict:
    """The sweep manifest in out_dir ({"libraries": {}} if missing, corrupt or of another layout)."""
    return fingerprint.read_libraries_manifest(Path(out_dir) / MANIFEST)


def compile_sweep(so_file: Path, nx: int, nu: int, compiler: str = CXX) -> list[str]:
    """Compile ddp_solve.cpp (with the backward sweep) for size (nx, nu) to so_file (via a temporary file); CompilerError on failure."""
    tmp = so_file.with_name(so_file.name + ".tmp")
    incs = [f"-I{SWEEP_DIR}"] + [f"-I{d}" for d in include_dirs()]
    cmd = [compiler, *CXXFLAGS, f"-DDDP_NX={nx}", f"-DDDP_NU={nu}", *incs, str(SWEEP_DIR / MAIN_SOURCE),
           "-o", str(tmp)]
    fingerprint.run_compiler(cmd, tmp, so_file, f"{MAIN_SOURCE} (nx = {nx}, nu = {nu})")
    return cmd


def _up_to_date(old: dict | None, digest: str, so_path: Path) -> bool:
    return bool(old and old.get("hash") == digest and so_path.exists() and old.get("platform") == platform_tag()
                and fingerprint.file_sha256(so_path) == old.get("library_sha256"))


def build_sweep(out_dir: Path, sizes=((4, 1),), force: bool = False, log=print) -> dict:
    """Build libddp_sweep_nx<nx>_nu<nu>_<hash>.so for each (nx, nu) in sizes unless up to date;
    return the manifest (entries of other sizes are kept)."""
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    compiler_id = fingerprint.compiler_identity(CXX)
    manifest = read_manifest(out_dir)
    libs = dict(manifest["libraries"])
    todo = []
    for nx, nu in sorted(set((int(a), int(b)) for a, b in sizes)):
        key = size_key(nx, nu)
        digest = sweep_hash(compiler_id, nx, nu)
        so_path = out_dir / f"{LIB_PREFIX}{key}_{digest}.so"
        if not force and _up_to_date(libs.get(key), digest, so_path):
            log(f"  sweep {key}: up to date ({digest})")
        else:
            todo.append((nx, nu, key, digest, so_path))

    def build(item):
        nx, nu, key, digest, so_path = item
        t0 = time.perf_counter()
        cmd = compile_sweep(so_path, nx, nu)
        return item, cmd, time.perf_counter() - t0

    with ThreadPoolExecutor(max_workers=max(1, min(len(todo), os.cpu_count() or 1))) as pool:
        for (nx, nu, key, digest, so_path), cmd, seconds in pool.map(build, todo):
            for stale in out_dir.glob(f"{LIB_PREFIX}{key}_*.so"):
                if stale.name != so_path.name:
                    stale.unlink()
            libs[key] = {"hash": digest, "nx": nx, "nu": nu, "library": so_path.name,
                         "library_sha256": fingerprint.file_sha256(so_path), "abi": ABI_VERSION,
                         "platform": platform_tag(), "command": cmd, "build_seconds": round(seconds, 1)}
            log(f"  sweep {key}: built {so_path.name} in {seconds:.1f} s")
    header = out_dir / SWEEP_HEADER  # the runtime's cffi declarations travel with the libraries
    fingerprint.atomic_write_text(header, (SWEEP_DIR / "ddp_sweep.h").read_text())
    manifest = {
        "schema": MANIFEST_SCHEMA,
        "header_sha256": fingerprint.file_sha256(header),
        "libraries": libs,
        "compiler": compiler_id,
        "cxxflags": list(CXXFLAGS),
        "proxsuite": proxsuite_version(),
        "casadi": fingerprint.casadi_version(),
        "abi_version": ABI_VERSION,
        "sources_sha256": source_digest(),
    }
    fingerprint.atomic_write_text(out_dir / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


def _size(text: str) -> tuple[int, int]:
    try:
        nx, nu = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 4x1 (nx x nu), got {text!r}") from None
    if nx < 1 or nu < 1:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return nx, nu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen.sweep_build", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=fingerprint.default_generated_dir(),
                    help="output directory (default: the generated directory, see codegen --help)")
    ap.add_argument("--sizes", type=_size, nargs="+", default=[(4, 1)], help="model sizes nx x nu, e.g. 4x1 6x1")
    ap.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = ap.parse_args(argv)
    try:
        build_sweep(args.out, args.sizes, force=args.force)
    except fingerprint.CompilerError as exc:
        print(f"codegen.sweep_build: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
