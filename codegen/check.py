"""`python -m codegen check [--generated-dir DIR]`: is every library of a generated directory fresh
against the sources of this checkout (or installed package)?

For each model library the hash of today's generator sources, model file, CasADi version,
compiler identity and flags (codegen.fingerprint.library_hash) is compared with the one recorded
at build time, and the library file with its checksum; likewise for every compiled solver
(codegen.sweep_build.sweep_hash: C++ sources, size, flags, ProxSuite, CasADi's Eigen, compiler).
Prints one line per stale library and exits 1 if any, 0 if all are fresh. This is a check of a
checkout (it asks the compiler, reads the sources); the runtime only verifies integrity and ABI
(ddp_runtime/artifacts.py). `make codegen` rebuilds what is stale.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import fingerprint, sweep_build


def stale_libraries(directory: Path) -> list[str]:
    """One line per library of ``directory`` that today's sources would build differently (or
    whose file is missing or altered); empty when everything is fresh."""
    problems: list[str] = []
    directory = Path(directory)
    cc = fingerprint.compiler_identity()
    models = fingerprint.read_libraries_manifest(directory / "manifest.json")["libraries"]
    if not models:
        problems.append(f"{directory}/manifest.json: no model libraries")
    for key, entry in sorted(models.items()):
        spec_file = fingerprint.resolve_spec_source(entry["spec_source"])
        if not spec_file.is_file():
            problems.append(f"{key}: its model file {spec_file} is missing")
            continue
        record = {"path": entry["spec_source"]["path"], "sha256": fingerprint.file_sha256(spec_file)}
        expected = fingerprint.library_hash(key, tuple(entry["horizons"]), cc, record)
        problems += _compare(key, entry, expected, directory)
    cxx = fingerprint.compiler_identity(sweep_build.CXX)
    for key, entry in sorted(sweep_build.read_manifest(directory)["libraries"].items()):
        problems += _compare(f"sweep {key}", entry, sweep_build.sweep_hash(cxx, entry["nx"], entry["nu"]), directory)
    return problems


def _compare(what: str, entry: dict, expected: str, directory: Path) -> list[str]:
    if entry.get("hash") != expected:
        return [f"{what}: stale (built from hash {entry.get('hash')}, today's sources give {expected})"]
    path = directory / entry["library"]
    if not path.is_file():
        return [f"{what}: {path} is missing"]
    if fingerprint.file_sha256(path) != entry.get("library_sha256"):
        return [f"{what}: {path.name} does not match its manifest checksum"]
    return []


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m codegen check", description=__doc__.splitlines()[0])
    ap.add_argument("--generated-dir", type=Path, default=None,
                    help=f"the generated directory (default: ${fingerprint.GENERATED_ENV}, else the checkout's "
                         "generated/, else ~/.cache/ddp2r/generated)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    directory = args.generated_dir if args.generated_dir is not None else fingerprint.default_generated_dir()
    try:
        problems = stale_libraries(directory)
    except fingerprint.CompilerError as exc:
        print(f"codegen check: {exc}", file=sys.stderr)
        return 1
    for line in problems:
        print(f"codegen check: {line}", file=sys.stderr)
    if problems:
        print(f"codegen check: {len(problems)} stale in {directory}; run `make codegen`", file=sys.stderr)
        return 1
    print(f"codegen check: every library in {directory} is fresh")
    return 0


if __name__ == "__main__":
    sys.exit(main())
