"""Load a generated library named in the generated directory's manifest.json and call its
functions through cffi.

cffi ABI mode (``ffi.dlopen``) on the library file named by its hash. Each ``CompiledFunction``
owns its input, output and work buffers, made once and bound by port name (``fn.inp["p"]``,
``fn.out["x_next"]``); a call copies the inputs in (dense, column-major) and runs the C function.
The library is refused, with an error saying to run ``make codegen``, when it is missing, when
its recorded hash differs from the hash of the current generator sources / model specification
file / CasADi version / compiler (asked now, not read from the manifest) and flags, or when its
checksum does not match. The generated directory: ``generated_dir()`` (codegen.fingerprint).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cffi
import numpy as np

from codegen import fingerprint

#: the default generated directory at import time (generated_dir() re-reads the environment)
GENERATED_DIR = fingerprint.default_generated_dir()
HINT = "run `make codegen` (or `python -m codegen`) to regenerate it"
_HINT = HINT


def generated_dir(directory: Path | str | None = None) -> Path:
    """``directory`` if given, else the default generated directory (codegen.fingerprint)."""
    return Path(directory).expanduser().resolve() if directory is not None else fingerprint.default_generated_dir()


class GeneratedLibraryError(RuntimeError):
    """The generated library is missing, corrupt or inconsistent with its manifest."""


class StaleLibraryError(GeneratedLibraryError):
    """The generated library was produced by other sources, options, CasADi or compiler."""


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
    path = generated_dir(directory) / "manifest.json"
    if not path.exists():
        raise GeneratedLibraryError(f"no generated code: {path} is missing; {_HINT}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise GeneratedLibraryError(f"corrupt manifest {path}: {exc}; {_HINT}") from exc


def available_models(directory: Path | None = None) -> dict:
    """{model name: its manifest description} of the libraries in the generated directory."""
    libs = read_manifest(directory).get("libraries", {})
    return {e["model"]["name"]: e["model"] for e in libs.values() if "model" in e}


_LOADED: dict[tuple, Library] = {}
_COMPILERS: dict[str, str] = {}


def compiler_identity(compiler: str = fingerprint.COMPILER) -> str:
    """The installed compiler's identity (part of every hash), asked once per process."""
    if compiler not in _COMPILERS:
        _COMPILERS[compiler] = fingerprint.compiler_identity(compiler)
    return _COMPILERS[compiler]


def load_library(model: str, integrator: str, directory: Path | None = None, *, check_hash: bool = True) -> Library:
    """Load (once per process) the library of (model, integrator), refusing a stale or corrupt one."""
    directory = generated_dir(directory)
    model = {"full": "arm_full", "linear": "arm_linear"}.get(model, model)  # the arm's earlier names
    key = f"{model}_{integrator}"
    manifest = read_manifest(directory)
    entry = manifest.get("libraries", {}).get(key)
    if entry is None or "model" not in entry:
        known = sorted({e["model"]["name"] for e in manifest.get("libraries", {}).values() if "model" in e})
        raise GeneratedLibraryError(f"{directory}/manifest.json has no library {key!r} (models: {', '.join(known)}); "
                                    f"{_HINT}, with --model for a model of your own")
    path = directory / entry["library"]
    if not path.exists():
        raise GeneratedLibraryError(f"generated library {path} is missing; {_HINT}")
    if check_hash:
        _check_fresh(entry, key, path)
    cache_key = (str(directory), key, entry["hash"])
    if cache_key not in _LOADED:
        _LOADED[cache_key] = Library(entry, directory)
    return _LOADED[cache_key]


def _check_fresh(entry: dict, key: str, path: Path) -> None:
    """StaleLibraryError unless the library's hash is the one today's sources, model file, CasADi
    and compiler (asked now) give, and its checksum matches."""
    spec_file = fingerprint.resolve_spec_source(entry["spec_source"])
    if not spec_file.is_file():
        raise StaleLibraryError(f"the model file {spec_file} that library {key!r} was built from is missing; {_HINT}")
    record = {"path": entry["spec_source"]["path"], "sha256": fingerprint.file_sha256(spec_file)}
    try:
        compiler_id = compiler_identity()
    except fingerprint.CompilerError as exc:
        raise StaleLibraryError(f"cannot check library {key!r} against the compiler: {exc}") from None
    expected = fingerprint.library_hash(key, tuple(entry["horizons"]), compiler_id, record)
    if entry["hash"] != expected or not entry["library"].endswith(f"_{expected}.so"):
        raise StaleLibraryError(
            f"generated library {entry['library']} is stale (built from hash {entry['hash']}, current "
            f"generator/model file/CasADi/compiler give {expected}); {_HINT}")
    if fingerprint.file_sha256(path) != entry["library_sha256"]:
        raise StaleLibraryError(f"generated library {path.name} does not match its manifest checksum; {_HINT}")


def model_name_for_file(path, directory: Path | None = None) -> str:
    """The name of the model built from the model file ``path`` (from the manifest: no CasADi)."""
    target = Path(path).expanduser().resolve()
    for entry in read_manifest(directory).get("libraries", {}).values():
        rec = entry.get("spec_source")
        if rec and fingerprint.resolve_spec_source(rec).resolve() == target:
            return entry["model"]["name"]
    raise GeneratedLibraryError(f"no generated model was built from {target}; run `python -m codegen --model {path}`")
