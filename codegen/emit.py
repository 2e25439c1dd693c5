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


def _variant_key(model: dict):
    v = model.get("variant")
    return None if v is None else (v["of"], tuple(sorted(v["features"].items())))


def _check_variants(specs, libs: dict, force: bool, out_dir: Path, log=print) -> None:
    """The variants of the models being built and of those already in the manifest: each (base,
    features) names one model, and a base among them is no variant itself and has the variant's
    states and controls. SpecError (one line) otherwise. A built model that is the same variant as
    one being built from the same file (a renamed model), or from another file with ``force``, is
    dropped from the manifest (its libraries deleted)."""
    new = {s.name: s for s in specs}
    built = {e["model"]["name"]: (e["model"], e["spec_source"]["path"]) for e in libs.values()
             if e["model"]["name"] not in new}
    models = {**{n: m for n, (m, _) in built.items()}, **{n: s.manifest() for n, s in new.items()}}
    for spec in specs:
        key = _variant_key(models[spec.name])
        if key is None:
            continue
        shown = ", ".join(f"{k}={v!r}" for k, v in key[1])
        for other in new.values():
            if other.name != spec.name and _variant_key(models[other.name]) == key:
                raise SpecError(f"models {spec.name!r} and {other.name!r} are both the variant of {key[0]!r} with "
                                f"{shown}: give one of them other features")
        for name, (model, path) in built.items():
            if _variant_key(model) != key:
                continue
            own = fingerprint.spec_source_record(spec.source)["path"]
            if path != own and not force:
                raise SpecError(f"model {spec.name!r} is the variant of {key[0]!r} with {shown}, which {name!r} (built "
                                f"from {path}) already is: give one of them other features (or pass --force to "
                                f"replace the built one)")
            for k in [k for k, e in libs.items() if e["model"]["name"] == name]:
                for stale in out_dir.glob(f"libddp_{k}_*.so"):
                    stale.unlink()
                del libs[k]
            log(f"  {name}: dropped (the same variant of {key[0]!r} as {spec.name!r})")
        base = models.get(key[0])
        if base is not None:
            if base.get("variant") is not None:
                raise SpecError(f"model {spec.name!r}: variant.of {key[0]!r} is itself a variant (of "
                                f"{base['variant']['of']!r}); declare it a variant of that model with all its features")
            mine = models[spec.name]
            for part in ("states", "controls"):
                if [x["name"] for x in base[part]] != [x["name"] for x in mine[part]]:
                    raise SpecError(f"model {spec.name!r}: its {part} differ from those of {key[0]!r}, the model it is "
                                    f"a variant of")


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
    _check_variants(specs, libs, force, out_dir, log)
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
