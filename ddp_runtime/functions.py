"""Load a generated library named in the generated directory's manifest.json and call its
functions through cffi.

cffi ABI mode (``ffi.dlopen``) on the library file the manifest names. Each ``CompiledFunction``
owns its input, output and work buffers, made once and bound by port name (``fn.inp["p"]``,
``fn.out["x_next"]``); a call copies the inputs in (dense, column-major) and runs the C function.
Before loading, the library is verified (artifacts.py: manifest schema, ABI, platform, sha256);
no compiler is asked and no codegen module is imported, so a prebuilt generated directory runs
where there is no build environment. Freshness against the sources: ``python -m codegen check``.
The generated directory: ``generated_dir()`` (artifacts.default_generated_dir).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cffi
import numpy as np

from .artifacts import (GENERATED_ENV, HINT, MODEL_ABI, MODEL_MANIFEST, GeneratedLibraryError,  # noqa: F401
                        StaleLibraryError, check_manifest_schema, default_generated_dir, generated_dir,
                        resolve_spec_source, verify_library)

#: the default generated directory at import time (generated_dir() re-reads the environment)
GENERATED_DIR = default_generated_dir()
_HINT = HINT


class CallError(RuntimeError):
    """A generated function returned a non-zero status."""


@dataclass(frozen=True)
class Port:
    name: str
    shape: tuple[int, int]

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]


@dataclass(frozen=True)
class NativeFunction:
    """A generated function for C callers: fn (cffi function pointer, CasADi's signature),
    n_arg / n_res (sizes of the arg / res pointer arrays), iw / w (work arrays, kept alive by the
    owning CompiledFunction; one caller at a time)."""

    fn: object
    n_arg: int
    n_res: int
    iw: np.ndarray
    w: np.ndarray


class CompiledFunction:
    """One generated function with preallocated buffers (never allocated per call in ``run``)."""

    def __init__(self, lib, ffi, name: str, inputs: list[Port], outputs: list[Port]):
        self.name = name
        self.inputs = inputs
        self.outputs = outputs
        self._fn = getattr(lib, name)
        sz = [ffi.new("long long int*") for _ in range(4)]
        if getattr(lib, f"{name}_work")(*sz) != 0:
            raise GeneratedLibraryError(f"{name}_work failed")
        n_arg, n_res, n_iw, n_w = (int(s[0]) for s in sz)
        if lib_n := getattr(lib, f"{name}_n_in")():
            if lib_n != len(inputs) or getattr(lib, f"{name}_n_out")() != len(outputs):
                raise StaleLibraryError(f"{name}: library ports differ from the manifest; {_HINT}")
        self._in = [np.zeros(p.size) for p in inputs]
        self._out = [np.zeros(p.size) for p in outputs]
        #: input / output buffers by port name (flat, column-major): write, ``run()``, read
        self.inp = {p.name: b for p, b in zip(inputs, self._in)}
        self.out = {p.name: b for p, b in zip(outputs, self._out)}
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._arg = ffi.new("const double*[]", max(n_arg, len(inputs)))
        self._res = ffi.new("double*[]", max(n_res, len(outputs)))
        for i, a in enumerate(self._in):
            self._arg[i] = ffi.cast("double*", a.ctypes.data)
        for i, a in enumerate(self._out):
            self._res[i] = ffi.cast("double*", a.ctypes.data)
        self._iw_p = ffi.cast("long long int*", self._iw.ctypes.data)
        self._w_p = ffi.cast("double*", self._w.ctypes.data)

    def native(self) -> "NativeFunction":
        """What a C caller needs to call this function itself (its pointer and this instance's
        work arrays; the caller provides its own arg/res pointer arrays of n_arg / n_res entries)."""
        return NativeFunction(self._fn, len(self._arg), len(self._res), self._iw, self._w)

    def run(self) -> None:
        """Evaluate on the current input buffers."""
        status = self._fn(self._arg, self._res, self._iw_p, self._w_p, 0)
        if status != 0:
            raise CallError(f"generated function {self.name} returned status {status}")

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        """Copy ``args`` in (any array of the port's size; 2-D arrays read column-major), run, and
        return fresh 2-D arrays of the declared output shapes."""
        if len(args) != len(self.inputs):
            raise TypeError(f"{self.name} takes {len(self.inputs)} inputs "
                            f"({', '.join(p.name for p in self.inputs)}), got {len(args)}")
        for buf, port, a in zip(self._in, self.inputs, args):
            arr = np.asarray(a, dtype=float)
            if arr.size != port.size:
                raise ValueError(f"{self.name}: input {port.name} must have shape {port.shape}, got {arr.shape}")
            buf[:] = arr.reshape(-1, order="F")
        self.run()
        return tuple(buf.reshape(port.shape, order="F").copy() for buf, port in zip(self._out, self.outputs))


class Library:
    """A loaded generated library: ``lib.function(name)`` returns a CompiledFunction."""

    def __init__(self, entry: dict, directory: Path):
        self.entry = entry
        self.directory = directory
        self.info = entry["model"]
        self.nx, self.nu, self.np = self.info["nx"], self.info["nu"], self.info["np"]
        self.horizons = tuple(entry["horizons"])
        path = directory / entry["library"]
        decls = []
        for name, sig in entry["functions"].items():
            decls.append(f"int {name}(const double** arg, double** res, long long int* iw, double* w, int mem);")
            decls.append(f"int {name}_work(long long int *a, long long int* r, long long int *i, long long int *w);")
            decls.append(f"long long int {name}_n_in(void);")
            decls.append(f"long long int {name}_n_out(void);")
        self._ffi = cffi.FFI()
        self._ffi.cdef("\n".join(decls))
        try:
            self._lib = self._ffi.dlopen(str(path))
        except OSError as exc:
            raise GeneratedLibraryError(f"cannot load {path}: {exc}; {_HINT}") from exc

    def has(self, name: str) -> bool:
        return name in self.entry["functions"]

    def function(self, name: str) -> CompiledFunction:
        """A new CompiledFunction with its own buffers (one per user; not shared across threads)."""
        sig = self.entry["functions"].get(name)
        if sig is None:
            raise KeyError(f"{name!r} is not in library {self.entry['library']}")
        ins = [Port(p["name"], tuple(p["shape"])) for p in sig["inputs"]]
        outs = [Port(p["name"], tuple(p["shape"])) for p in sig["outputs"]]
        return CompiledFunction(self._lib, self._ffi, name, ins, outs)


def read_manifest(directory: Path | None = None) -> dict:
    path = generated_dir(directory) / MODEL_MANIFEST
    if not path.exists():
        raise GeneratedLibraryError(f"no generated code: {path} is missing (the generated directory is "
                                    f"${GENERATED_ENV} if set, else the checkout's generated/, else "
                                    f"~/.cache/ddp2r/generated); {_HINT}")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise GeneratedLibraryError(f"corrupt manifest {path}: {exc}; {_HINT}") from exc
    check_manifest_schema(manifest, path)
    return manifest


def available_models(directory: Path | None = None) -> dict:
    """{model name: its manifest description} of the libraries in the generated directory."""
    libs = read_manifest(directory).get("libraries", {})
    return {e["model"]["name"]: e["model"] for e in libs.values() if "model" in e}


_LOADED: dict[tuple, Library] = {}


def rebuild_hint(entry: dict) -> str:
    """How to rebuild the library of a manifest entry: `make codegen` for a shipped model, the
    model file's own command for a user's model."""
    source = entry.get("spec_source", {}).get("path", "")
    if source and not source.startswith("codegen:"):
        return f"run `python -m codegen --model {source}` to regenerate it"
    return _HINT


def load_library(model: str, integrator: str, directory: Path | None = None, *, verify: bool = True) -> Library:
    """Load (once per process) the library of (model, integrator), refusing a missing, corrupt or
    foreign one (artifacts.verify_library); ``verify=False`` skips the checksum and ABI checks."""
    directory = generated_dir(directory)
    model = {"full": "arm_full", "linear": "arm_linear"}.get(model, model)  # the arm's earlier names
    key = f"{model}_{integrator}"
    manifest = read_manifest(directory)
    entry = manifest.get("libraries", {}).get(key)
    if entry is None or "model" not in entry:
        known = sorted({e["model"]["name"] for e in manifest.get("libraries", {}).values() if "model" in e})
        raise GeneratedLibraryError(f"{directory}/{MODEL_MANIFEST} has no library {key!r} (models: {', '.join(known)}; "
                                    f"directory from ${GENERATED_ENV} or the default); {_HINT}, with --model for "
                                    f"a model of your own")
    path = directory / entry["library"]
    if verify:
        verify_library(entry, path, "generated library", MODEL_ABI, rebuild_hint(entry))
    elif not path.exists():
        raise GeneratedLibraryError(f"generated library {path} is missing; {rebuild_hint(entry)}")
    cache_key = (str(directory), key, entry["library_sha256"] if verify else entry["library"])
    if cache_key not in _LOADED:
        _LOADED[cache_key] = Library(entry, directory)
    return _LOADED[cache_key]


def model_name_for_file(path, directory: Path | None = None) -> str:
    """The name of the model built from the model file ``path`` (from the manifest: no CasADi)."""
    target = Path(path).expanduser().resolve()
    for entry in read_manifest(directory).get("libraries", {}).values():
        rec = entry.get("spec_source")
        if rec and resolve_spec_source(rec).resolve() == target:
            return entry["model"]["name"]
    raise GeneratedLibraryError(f"no generated model was built from {target}; run `python -m codegen --model {path}`")
