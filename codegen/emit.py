"""Emit deterministic C for one library per (model, integrator), compile it with checked
subprocess calls, and record it in the manifest.

<generated dir>/
  ddp_<model>_<integrator>.c / .h        CasADi-generated source and header
  libddp_<model>_<integrator>_<hash>.so   the compiled library, named by its hash
  manifest.json                           per library: hash, files, sha256 of the .so, the model's
                                          names, sizes, parameters and task (codegen.spec), and
                                          every function with its input/output names and shapes
A library whose hash and .so checksum already match is not rebuilt. Building some models keeps
the manifest entries of the others.
"""
from __future__ import annotations

import json
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi as ca

from . import fingerprint
from .bundle import Integrator, build_functions
from .spec import ModelSpec, SpecError, validate

MANIFEST = "manifest.json"


def _shapes(fn: ca.Function, which: str):
    n = fn.n_in() if which == "in" else fn.n_out()
    names = fn.name_in() if which == "in" else fn.name_out()
    sp = fn.sparsity_in if which == "in" else fn.sparsity_out
    out = []
    for i in range(n):
        s = sp(i)
        if not s.is_dense():
            raise RuntimeError(f"{fn.name()}: {which}put {names[i]} is sparse; outputs must be densified")
        out.append({"name": names[i], "shape": [s.size1(), s.size2()]})
    return out


def read_manifest(out_dir: Path) -> dict:
    """The manifest in out_dir ({"libraries": {}} if missing, corrupt or of another layout)."""
    return fingerprint.read_libraries_manifest(Path(out_dir) / MANIFEST)


def compile_library(c_file: Path, so_file: Path, compiler: str = fingerprint.COMPILER) -> None:
    tmp = so_file.with_suffix(".so.tmp")
    cmd = [compiler, *fingerprint.CFLAGS, str(c_file), "-o", str(tmp), "-lm"]
    fingerprint.run_compiler(cmd, tmp, so_file, c_file.name)


def _emit_c(fns: list[ca.Function], base: str, out_dir: Path) -> None:
    """CasADi's CodeGenerator writes into the working directory: generate in a temporary
    directory (no chdir of this process) and move the files into out_dir atomically."""
    cg = ca.CodeGenerator(f"{base}.c", {"with_header": True, "casadi_real": "double",
                                         "casadi_int": "long long int"})
    for fn in fns:
        cg.add(fn)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cg.generate(str(tmp) + "/")
        for ext in (".c", ".h"):
            fingerprint.atomic_write_text(out_dir / f"{base}{ext}", (Path(tmp) / f"{base}{ext}").read_text())


def library_key(spec: ModelSpec, integrator: Integrator) -> str:
    return f"{spec.name}_{integrator.value}"


def generate_library(spec: ModelSpec, integrator: Integrator, out_dir: Path, horizons: tuple[int, ...],
                     compiler_id: str, force: bool = False, log=print, submit=None) -> dict:
    """Generate and build one library unless an up-to-date one exists; return its manifest entry.
    With ``submit`` (an executor's submit), the compiler runs there and the entry's checksum is
    filled in by the returned entry's "_job" future (generate() waits for it)."""
    key = library_key(spec, integrator)
    source = fingerprint.spec_source_record(spec.source)
    digest = fingerprint.library_hash(key, horizons, compiler_id, source)
    base = f"ddp_{key}"
    so_name = f"lib{base}_{digest}.so"
    old = read_manifest(out_dir)["libraries"].get(key)
    so_path = out_dir / so_name
    if (not force and old and old["hash"] == digest and so_path.exists() and old.get("abi") == fingerprint.MODEL_ABI
            and old.get("platform") == fingerprint.platform_tag()
            and fingerprint.file_sha256(so_path) == old["library_sha256"]):
        log(f"  {key}: up to date ({digest})")
        return old
    fns = build_functions(spec, integrator, horizons)
    _emit_c(fns, base, out_dir)
    for stale in out_dir.glob(f"lib{base}_*.so"):
        if stale.name != so_name:
            stale.unlink()
    entry = {
        "hash": digest,
        "model": spec.manifest(),
        "integrator": integrator.value,
        "spec_source": source,
        "horizons": list(horizons),
        "source": f"{base}.c",
        "header": f"{base}.h",
        "library": so_name,
        "abi": fingerprint.MODEL_ABI,
        "platform": fingerprint.platform_tag(),
        "functions": {fn.name(): {"inputs": _shapes(fn, "in"), "outputs": _shapes(fn, "out")} for fn in fns},
    }

    def build() -> None:
        compile_library(out_dir / f"{base}.c", so_path)
        entry["library_sha256"] = fingerprint.file_sha256(so_path)
        log(f"  {key}: built {so_name}")

    if submit is None:
        build()
    else:
        entry["_job"] = submit(build)
    return entry


def _check_no_name_clash(spec: ModelSpec, libs: dict, force: bool) -> None:
    """SpecError (one line) when a library of the same model name was built from another file:
    a second model file must not replace the first without a word (--force replaces it)."""
    new = fingerprint.spec_source_record(spec.source)["path"]
    for entry in libs.values():
        if entry["model"]["name"] == spec.name and entry["spec_source"]["path"] != new and not force:
            raise SpecError(f"model {spec.name!r} is already built from {entry['spec_source']['path']}; {new} defines "
                            f"the same name: rename one of them (or pass --force to replace the built one)")


def generate(specs, out_dir: Path, horizons: tuple[int, ...] = fingerprint.DEFAULT_HORIZONS,
             force: bool = False, log=print) -> dict:
    """Build the libraries of ``specs`` (each of its integrators; horizon-wide functions for
    ``horizons`` and the model's task horizon) into out_dir and update its manifest (entries of
    other models are kept). Every spec is validated before any C is emitted. The C compiler runs
    in a pool (one per core) while CasADi generates the next library."""
    specs = [validate(s) for s in specs]
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    compiler_id = fingerprint.compiler_identity()
    libs = {k: v for k, v in read_manifest(out_dir)["libraries"].items() if "model" in v}  # drop old layouts
    for spec in specs:
        _check_no_name_clash(spec, libs, force)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for spec in specs:
            for dropped in set(Integrator) - {Integrator(i) for i in spec.integrators}:  # no longer generated
                if libs.pop(library_key(spec, dropped), None) is not None:
                    for stale in out_dir.glob(f"libddp_{library_key(spec, dropped)}_*.so"):
                        stale.unlink()
            hz = tuple(sorted(set(horizons) | {spec.task.horizon}))
            for integrator in (Integrator(i) for i in spec.integrators):
                libs[library_key(spec, integrator)] = generate_library(spec, integrator, out_dir, hz, compiler_id,
                                                                       force, log, submit=pool.submit)
        for entry in libs.values():
            job = entry.pop("_job", None)
            if job is not None:
                job.result()  # re-raises a CompilerError
    manifest = {
        "schema": fingerprint.MANIFEST_SCHEMA,
        "generator": "codegen",
        "casadi": fingerprint.casadi_version(),
        "compiler": compiler_id,
        "cflags": list(fingerprint.CFLAGS),
        "libraries": libs,
    }
    fingerprint.atomic_write_text(out_dir / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest
