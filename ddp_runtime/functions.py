"""Load a generated library named in generated/manifest.json and call its functions through cffi.

cffi ABI mode (``ffi.dlopen``) on the library file named by its hash. Each ``CompiledFunction``
owns its input, output and work buffers, made once; a call copies the inputs in (dense,
column-major) and runs the C function. The library is refused, with an error saying to run
``make codegen``, when it is missing, when its recorded hash differs from the hash of the current
generator sources / CasADi version / compiler and flags, or when its checksum does not match.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cffi
import numpy as np

from codegen import fingerprint

GENERATED_DIR = Path(__file__).resolve().parent.parent / "generated"
_HINT = "run `make codegen` (or `python -m codegen`) to regenerate it"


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

    @property
    def in_buffers(self) -> list[np.ndarray]:
        """Flat (column-major) input buffers; write into them, then ``run()`` (hot loops)."""
        return self._in

    @property
    def out_buffers(self) -> list[np.ndarray]:
        """Flat (column-major) output buffers, overwritten by each ``run()``."""
        return self._out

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
        self.nx, self.nu, self.np = entry["nx"], entry["nu"], entry["np"]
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
        self._cache: dict[str, CompiledFunction] = {}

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


def read_manifest(directory: Path = GENERATED_DIR) -> dict:
    path = Path(directory) / "manifest.json"
    if not path.exists():
        raise GeneratedLibraryError(f"no generated code: {path} is missing; {_HINT}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise GeneratedLibraryError(f"corrupt manifest {path}: {exc}; {_HINT}") from exc


_LOADED: dict[tuple, Library] = {}
_COMPILER_ID: list[str] = []


def _compiler_identity() -> str:
    """The installed compiler's identity (part of the hash), queried once per process."""
    if not _COMPILER_ID:
        _COMPILER_ID.append(fingerprint.compiler_identity())
    return _COMPILER_ID[0]


def load_library(robot: str, integrator: str, directory: Path | None = None, *, check_hash: bool = True) -> Library:
    """Load (once per process) the library for (robot, integrator), refusing a stale or corrupt one."""
    directory = Path(directory or GENERATED_DIR).resolve()
    key = f"{robot}_{integrator}"
    manifest = read_manifest(directory)
    entry = manifest.get("libraries", {}).get(key)
    if entry is None:
        raise GeneratedLibraryError(f"{directory}/manifest.json has no library {key!r}; {_HINT}")
    path = directory / entry["library"]
    if not path.exists():
        raise GeneratedLibraryError(f"generated library {path} is missing; {_HINT}")
    if check_hash:
        try:
            compiler_id = _compiler_identity()
        except fingerprint.CompilerError:
            compiler_id = manifest.get("compiler", "")  # no compiler here: trust the recorded one
        expected = fingerprint.library_hash(robot, integrator, tuple(entry["horizons"]), compiler_id)
        if entry["hash"] != expected or not entry["library"].endswith(f"_{expected}.so"):
            raise StaleLibraryError(
                f"generated library {entry['library']} is stale (built from hash {entry['hash']}, "
                f"current generator/CasADi/compiler give {expected}); {_HINT}")
        if fingerprint.file_sha256(path) != entry["library_sha256"]:
            raise StaleLibraryError(f"generated library {path.name} does not match its manifest checksum; {_HINT}")
    cache_key = (str(directory), key, entry["hash"])
    if cache_key not in _LOADED:
        _LOADED[cache_key] = Library(entry, directory)
    return _LOADED[cache_key]
