"""The compiled backward sweep: same gains, Q terms, d1/d2, counts and BackwardFailure as
backward.BackwardSweep, from one C call (codegen/sweep/backward_sweep.cpp, built by
``python -m codegen`` / ``python -m codegen.sweep_build`` into the generated directory as
libddp_sweep_nx<nx>_nu<nu>_<hash>.so, one library per model size).

    sweep = CompiledBackwardSweep(problem, InputMode.BOXQP, second_order=True)
    result = sweep(D, lf_x, lf_xx, X, U, mu)      # BackwardResult, or raises BackwardFailure

The library is loaded with cffi (ABI mode) from the declarations of the generated directory's
ddp_sweep.h and refused, with the advice to run ``make codegen``, when it is missing, built for
another ABI or platform, or when its checksum does not match (GeneratedLibraryError /
StaleLibraryError, as for the generated model libraries; artifacts.py). Whether it is fresh
against the C++ sources is checked by ``python -m codegen check``, not at load.

The generated ``knot_hess`` / ``knot_hess_sq`` is called from C through its function pointer, with
the work arrays of this instance's own CompiledFunction. All buffers are made once per instance;
a call passes pointers to D's arrays (C-contiguous float64, no copy) and copies the five result
arrays out, so that a returned BackwardResult is never changed by a later (possibly failing) call.

Box-QP route (``qp_route``):
  * ``"exact"`` (default): at a knot where the unconstrained k leaves the box, the exact polish of
    boxqp.py is first tried from the active set of the violated bounds; when it satisfies the KKT
    conditions exactly it is the QP's unique minimiser (what boxqp.py's polish of ProxSuite's active
    set returns), and ProxSuite is not called. When it does not verify (near-degenerate QPs),
    ProxSuite runs exactly as in the ``"proxsuite"`` route. ``qp_solves`` counts the knots that
    needed the QP (as boxqp.py's ``used_qp``); ``last_proxsuite_solves`` those that ran ProxSuite.
  * ``"proxsuite"``: ProxSuite at every such knot, as boxqp.py: same settings, objective scaled by
    max diag H, no preconditioner, primal warm start from the previous knot's k, then the
    clamped-set rule, polish and fallback. Slower (several ProxSuite iterations per clamped knot),
    and it alone reproduces a ProxSuite failure (status not solved) of the Python sweep.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import cffi
import numpy as np

from .artifacts import (HINT as _MODEL_HINT, SWEEP_ABI_VERSION, SWEEP_HEADER, SWEEP_MANIFEST, GeneratedLibraryError,
                        StaleLibraryError, check_manifest_schema, file_sha256, generated_dir, size_key, verify_library)
from .backward import BackwardFailure, BackwardResult, Gains
from .model import HorizonDerivatives
from .problem import Problem
from .types import InputMode

_HINT = f"{_MODEL_HINT}; the sweep alone: `python -m codegen.sweep_build --sizes NXxNU`"
# proxsuite::proxqp::QPSolverOutput, in the order of proxsuite/proxqp/status.hpp
_QP_STATUS = ("PROXQP_SOLVED", "PROXQP_MAX_ITER_REACHED", "PROXQP_PRIMAL_INFEASIBLE",
              "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE", "PROXQP_DUAL_INFEASIBLE", "PROXQP_NOT_RUN")


def _cdef(header: Path) -> str:
    """The C declarations between the BEGIN/END CDEF markers of the generated directory's copy of
    ddp_sweep.h (written beside the libraries by codegen.sweep_build)."""
    m = re.search(r"/\* BEGIN CDEF \*/(.*)/\* END CDEF \*/", header.read_text(), re.S)
    if m is None:
        raise GeneratedLibraryError(f"{header} has no BEGIN/END CDEF block; {_HINT}")
    return m.group(1)


class SweepLibrary:
    """The loaded sweep library (cffi ABI mode)."""

    def __init__(self, manifest: dict, path: Path, header: Path):
        self.manifest = manifest
        self.path = path
        self.ffi = cffi.FFI()
        self.ffi.cdef(_cdef(header))
        try:
            self.lib = self.ffi.dlopen(str(path))
        except OSError as exc:
            raise GeneratedLibraryError(f"cannot load {path}: {exc}; {_HINT}") from exc
        abi = self.lib.ddp_sweep_abi_version()
        if abi != SWEEP_ABI_VERSION:
            raise StaleLibraryError(f"sweep library {path.name} has ABI version {abi}, the runtime expects "
                                    f"{SWEEP_ABI_VERSION}; {_HINT}")
        self.nx, self.nu = self.lib.ddp_sweep_nx(), self.lib.ddp_sweep_nu()
        if (self.nx, self.nu) != (manifest["nx"], manifest["nu"]):
            raise StaleLibraryError(f"sweep library {path.name} is built for nx = {self.nx}, nu = {self.nu}, its "
                                    f"manifest says {manifest['nx']}, {manifest['nu']}; {_HINT}")
        #: input modes and failure codes, from the one definition in ddp_sweep.h
        self.mode_code = {InputMode.NONE: self.lib.DDP_MODE_NONE, InputMode.CLAMP: self.lib.DDP_MODE_CLAMP,
                          InputMode.SQUASH: self.lib.DDP_MODE_SQUASH, InputMode.BOXQP: self.lib.DDP_MODE_BOXQP}
        self.route_code = {"proxsuite": self.lib.DDP_ROUTE_PROXSUITE, "exact": self.lib.DDP_ROUTE_EXACT}


_LOADED: dict[tuple, SweepLibrary] = {}


def load_sweep_library(nx: int, nu: int, directory: Path | None = None, *, verify: bool = True) -> SweepLibrary:
    """Load (once per process) the compiled solver of size (nx, nu), refusing a missing, corrupt or
    foreign one (manifest schema, ABI, platform, sha256 of the library and of its header; the
    library's own ABI version is asked again at load). Freshness against the C++ sources is
    ``python -m codegen check``'s."""
    directory = generated_dir(directory)
    mpath = directory / SWEEP_MANIFEST
    if not mpath.exists():
        raise GeneratedLibraryError(f"no compiled backward sweep: {mpath} is missing; {_HINT}")
    key = size_key(nx, nu)
    try:
        manifest = json.loads(mpath.read_text())
        entry = manifest["libraries"].get(key)
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise GeneratedLibraryError(f"corrupt sweep manifest {mpath}: {exc!r}; {_HINT}") from exc
    check_manifest_schema(manifest, mpath, _HINT)
    if entry is None:
        raise GeneratedLibraryError(f"no compiled backward sweep for nx = {nx}, nu = {nu} in {mpath}; {_HINT}")
    path = directory / entry["library"]
    header = directory / SWEEP_HEADER
    if verify:
        verify_library(entry, path, "compiled backward sweep", SWEEP_ABI_VERSION, _HINT)
        if not header.is_file() or file_sha256(header) != manifest.get("header_sha256"):
            raise StaleLibraryError(f"{header} is missing or does not match its manifest checksum; {_HINT}")
    elif not path.exists():
        raise GeneratedLibraryError(f"compiled backward sweep {path} is missing; {_HINT}")
    cache = (str(directory), key, entry.get("library_sha256"))
    if cache not in _LOADED:
        _LOADED[cache] = SweepLibrary(entry, path, header)
    return _LOADED[cache]


def _c_array(arr: np.ndarray, shape: tuple, name: str) -> np.ndarray:
    """arr itself when it is a C-contiguous float64 array of this shape, else a converted copy."""
    if not (isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.flags.c_contiguous):
        arr = np.ascontiguousarray(arr, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


class CompiledBackwardSweep:
    """Drop-in replacement of backward.BackwardSweep (same constructor and call, same result)."""

    def __init__(self, problem: Problem, mode: InputMode, second_order: bool, qp_eps_abs: float = 1e-10,
                 *, qp_route: str = "exact", qp_max_iter: int = 1000, generated_dir: Path | None = None):
        if qp_route not in ("proxsuite", "exact"):
            raise ValueError(f"qp_route must be 'exact' or 'proxsuite', got {qp_route!r}")
        if not (np.isfinite(qp_eps_abs) and qp_eps_abs > 0):
            raise ValueError(f"qp_eps_abs must be finite and > 0, got {qp_eps_abs}")
        mode = InputMode(mode)
        self.problem = problem
        self.mode = mode
        self._second_order = bool(second_order)
        self.qp_route = qp_route
        self.N, self.nu = N, nu = problem.N, problem.nu
        self.nx = NX = problem.nx
        self._sl = sl = load_sweep_library(NX, nu, generated_dir)
        ffi, lib = sl.ffi, sl.lib
        self._ffi, self._lib = ffi, lib
        err = ffi.new("char[256]")
        h = lib.ddp_sweep_create(nu, float(qp_eps_abs), int(qp_max_iter), err, 256)
        if h == ffi.NULL:
            raise RuntimeError(ffi.string(err).decode())
        self._handle = ffi.gc(h, lib.ddp_sweep_destroy)

        # generated second-order terms, called from C (as BackwardSweep.second_order_terms)
        squash = mode is InputMode.SQUASH
        self._hess = problem.model.library.function("knot_hess_sq" if squash else "knot_hess")
        self._p = np.array(problem.params.vector(), dtype=np.float64)  # own, writable copy
        self._u_min = np.ascontiguousarray(np.broadcast_to(problem.bounds.u_min, (nu,)), dtype=np.float64)
        self._u_max = np.ascontiguousarray(np.broadcast_to(problem.bounds.u_max, (nu,)), dtype=np.float64)
        # the C sweep passes knot_hess's arguments in CasADi's order: check that order by port name
        expected = ["x", "v" if squash else "u", "p", "dt", "lam"] + (["u_min", "u_max"] if squash else [])
        if [port.name for port in self._hess.inputs] != expected:
            raise StaleLibraryError(f"{self._hess.name} has inputs {[port.name for port in self._hess.inputs]}, the "
                                    f"compiled sweep passes {expected}; {_HINT}")
        hf = self._hess.native()
        self._hess_arg = ffi.new("const double*[]", max(hf.n_arg, 7))
        self._hess_res = ffi.new("double*[]", max(hf.n_res, 3))

        # outputs, written by C; copied out on success
        self._k = np.zeros((N, nu))
        self._K = np.zeros((N, nu, NX))
        self._Qu = np.zeros((N, nu))
        self._Quu = np.zeros((N, nu, nu))
        self._Qux = np.zeros((N, nu, NX))

        a = ffi.new("ddp_sweep_args*")
        a.N, a.nu, a.mode = N, nu, sl.mode_code[mode]
        a.second_order = int(self._second_order)
        a.qp_route = sl.route_code[qp_route]
        a.u_min = ffi.from_buffer("double[]", self._u_min)
        a.u_max = ffi.from_buffer("double[]", self._u_max)
        a.p = ffi.from_buffer("double[]", self._p)
        a.dt = float(problem.dt)
        a.hess = ffi.cast("ddp_casadi_fn", hf.fn)  # cffi casts a function pointer across FFI instances
        a.hess_arg = self._hess_arg
        a.hess_res = self._hess_res
        a.hess_iw = ffi.cast("long long*", hf.iw.ctypes.data)
        a.hess_w = ffi.cast("double*", hf.w.ctypes.data)
        a.k = ffi.from_buffer("double[]", self._k)
        a.K = ffi.from_buffer("double[]", self._K)
        a.Q_u = ffi.from_buffer("double[]", self._Qu)
        a.Q_uu_reg = ffi.from_buffer("double[]", self._Quu)
        a.Q_ux = ffi.from_buffer("double[]", self._Qux)
        self._args = a
        self._keep = (a.u_min, a.u_max, a.p, a.k, a.K, a.Q_u, a.Q_uu_reg, a.Q_ux, hf)  # keep the buffers alive
        self._shapes = {"F_x": (N, NX, NX), "F_u": (N, NX, nu), "l_x": (N, NX), "l_u": (N, nu),
                        "l_xx": (N, NX, NX), "l_uu": (N, nu, nu), "l_ux": (N, nu, NX)}
        #: ProxSuite solves / iterations of the last call (qp_solves counts the knots needing the QP)
        self.last_proxsuite_solves = 0
        self.last_proxsuite_iterations = 0

    @property
    def library_path(self) -> Path:
        """The sweep library this instance calls."""
        return self._sl.path

    def set_params(self, problem: Problem) -> None:
        """Adopt ``problem.params`` (same problem otherwise); the C sweep reads them through a.p."""
        self._p[:] = problem.params.vector()
        self.problem = problem

    @property
    def second_order(self) -> bool:
        """Full DDP's sweep (True: the dynamics' second-order terms through knot_hess) or iLQR's."""
        return self._second_order

    @second_order.setter
    def second_order(self, value: bool) -> None:
        self._second_order = bool(value)
        self._args.second_order = int(self._second_order)

    def __call__(self, D: HorizonDerivatives, lf_x: np.ndarray, lf_xx: np.ndarray, X: np.ndarray,
                 U: np.ndarray, mu: float) -> BackwardResult:
        """As BackwardSweep.__call__: D at the nominal (X (N+1, nx), U (N, nu), U = V in squash mode),
        lf_x, lf_xx of the terminal cost, mu >= 0. Raises BackwardFailure."""
        ffi, a, N, nu, NX = self._ffi, self._args, self.N, self.nu, self.nx
        fb = ffi.from_buffer
        sh = self._shapes
        arrs = [_c_array(getattr(D, f), sh[f], f) for f in ("F_x", "F_u", "l_x", "l_u", "l_xx", "l_uu", "l_ux")]
        X = np.asarray(X)
        if not (X.dtype == np.float64 and X.flags.c_contiguous) or X.ndim != 2 or X.shape[0] < N:
            X = np.ascontiguousarray(X, dtype=np.float64)
            if X.ndim != 2 or X.shape[0] < N or X.shape[1] != NX:
                raise ValueError(f"X must have shape ({N + 1}, {NX}), got {X.shape}")
        elif X.shape[1] != NX:
            raise ValueError(f"X must have shape ({N + 1}, {NX}), got {X.shape}")
        U = _c_array(U, (N, nu), "U")
        lf_x = _c_array(lf_x, (NX,), "lf_x")
        lf_xx = _c_array(lf_xx, (NX, NX), "lf_xx")
        bufs = [fb("double[]", x) for x in arrs]
        a.F_x, a.F_u, a.l_x, a.l_u, a.l_xx, a.l_uu, a.l_ux = bufs
        a.X = bx = fb("double[]", X)
        a.U = bu = fb("double[]", U)
        a.lf_x = b1 = fb("double[]", lf_x)
        a.lf_xx = b2 = fb("double[]", lf_xx)
        a.mu = float(mu)
        rc = self._lib.ddp_backward(self._handle, a)
        del bufs, bx, bu, b1, b2  # the arrays stayed alive across the call
        self.last_proxsuite_solves = a.proxsuite_solves
        self.last_proxsuite_iterations = a.proxsuite_iterations
        if rc != self._lib.DDP_OK:
            self._raise(rc)
        return BackwardResult(Gains(self._k.copy(), self._K.copy()), a.d1, a.d2, a.n_clamped, a.qp_solves,
                              self._Qu.copy(), self._Quu.copy(), self._Qux.copy())

    def _raise(self, rc: int):
        raise_sweep_failure(self._ffi, self._lib, self._args, self.nu, rc)


def raise_sweep_failure(ffi, c, a, nu: int, rc: int):
    """Raise what the Python sweep raises for the failure code rc recorded in the ddp_sweep_args a:
    BackwardFailure (the caller raises mu), ValueError (invalid input) or RuntimeError."""
    i = a.fail_knot
    data = [a.fail_data[j] for j in range(max(nu * nu, 2 * nu, 3))]
    msg = ffi.string(a.message).decode(errors="replace")
    if rc == c.DDP_FAIL_QUU_NOT_POSITIVE:
        raise BackwardFailure(i, f"Q_uu + mu I = {data[0]:.3g} is not positive")
    if rc == c.DDP_FAIL_QUU_NOT_PD:
        raise BackwardFailure(i, "Q_uu + mu I is not positive definite")
    if rc in (c.DDP_FAIL_QP_H_NOT_PD, c.DDP_FAIL_QP_FREE_NOT_PD):
        m = a.fail_status
        M = np.array(data[: m * m]).reshape(m, m)
        what = "H" if rc == c.DDP_FAIL_QP_H_NOT_PD else "free block H_ff of H"
        raise BackwardFailure(i, f"{what} is not positive definite (Cholesky failed; "
                                 f"eigenvalues {np.linalg.eigvalsh(M)}); regularise Q_uu first")
    if rc == c.DDP_FAIL_QP_H_NONFINITE:
        raise BackwardFailure(i, "H: Cholesky factor is not finite")
    if rc == c.DDP_FAIL_QP_FREE_NONFINITE:
        raise BackwardFailure(i, "free block H_ff of H: Cholesky factor is not finite")
    if rc == c.DDP_FAIL_QP_STATUS:
        s = a.fail_status
        name = _QP_STATUS[s] if 0 <= s < len(_QP_STATUS) else f"status {s}"
        raise BackwardFailure(i, f"ProxSuite returned {name} after {a.fail_iter} iterations "
                                 f"(pri_res={data[0]:.3e}, dua_res={data[1]:.3e}, gap={data[2]:.3e})")
    if rc == c.DDP_FAIL_QP_NONFINITE:
        raise BackwardFailure(i, f"ProxSuite returned a non-finite answer x={np.array(data[:nu])}, "
                                 f"z={np.array(data[nu:2 * nu])}")
    if rc == c.DDP_FAIL_NONFINITE_GAINS:
        raise BackwardFailure(0, "non-finite gains")
    if rc == c.DDP_FAIL_INVALID_INPUT:
        raise ValueError(f"box QP at knot {i}: {msg}")
    raise RuntimeError(f"compiled backward sweep failed at knot {i} (code {rc}): {msg}")
