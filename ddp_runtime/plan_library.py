"""A library of plans from sampled start states: a restart's first plan without a cold solve.

After a gap in a controller's calls (the benchmark's v3 and hardware resets) the receding-horizon
controller starts cold (mpc.RecedingHorizonController.restart). Charged for its compute time, a
cold DDP from zero controls costs the robot 10-50 control periods of the neutral control, and the
restart's other starts (MPCOptions.restart_candidates) arrive one after another, 20-300 ms each.
A plan library moves that search offline:

* **Built** (``build_entry``, one per start state, on the campaign runner): for each seeded start
  state, every start a restart tries (``RecedingHorizonController.best_start``: DDP from zeros, the
  multistart's, the seeded controls of global_start), each to ``first_iterations``, the best by the
  controller's candidate rank (MPCOptions.restart_candidate_rank). The problem is the controller's
  after ``restart()`` (its stage weights restart_P).
* **Stored** (``save_library`` / ``load_library``): an .npz of ``states`` (n, nx), ``controls``
  (n, N, nu) float32 (the model's controls) and ``meta`` (JSON: the format, the problem's
  fingerprint, the lookup's ``neighbours`` and ``scale``, how it was built). A library built for
  another problem (model, knot spacing, horizon, parameters, weights, bounds) is refused.
* **Looked up** (``LibraryLookup``, made once per process and problem: ``lookup_for``): each entry's
  plan re-simulated from its start state and its time-varying LQR gains computed (one backward
  sweep at the plan, DDPSolver.final_gains); at a restart from x, the ``neighbours`` entries
  nearest x by sum_i (scale_i e_i)^2 (e = x - x_entry, the angles' wrapped into [-pi, pi)) are
  shifted by whole turns to x's angles and rolled out from x through their gains
  (``RecedingHorizonController`` keeps the best by its candidate rank as the restart's first plan).

Shapes: x (nx,); states (n, nx); controls (n, N, nu); X (n, N+1, nx); K (n, N, nu, nx).
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .backward import Gains
from .global_start import as_decision
from .io import atomic_write
from .options_schema import ConfigError
from .problem import Problem

#: the file format's version (meta["format"])
FORMAT = 1


class LibraryError(ConfigError):
    """A plan library file is missing, malformed or built for another problem (one line, naming the file)."""


def fingerprint(problem: Problem) -> dict:
    """What a library's plans depend on: the model, knot spacing, horizon, parameters, stage weights
    (P_seq's first knot, or P), R, P_N, target, control reference and bounds. JSON-able; ``digest``
    is its sha256."""
    w, b = problem.weights, problem.bounds
    P = problem.P_seq[0] if problem.P_seq is not None else w.P
    fp = {"model": problem.model.name, "dt": float(problem.dt), "N": int(problem.N), "nx": int(problem.nx),
          "nu": int(problem.nu), "params": _floats(problem.params.vector()), "P": _floats(P), "R": _floats(w.R),
          "P_N": _floats(w.P_N), "x_ref": _floats(w.x_ref), "u_ref": None if w.u_ref is None else _floats(w.u_ref),
          "u_min": _floats(b.u_min), "u_max": _floats(b.u_max)}
    fp["digest"] = hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()
    return fp


def _floats(a) -> list:
    return [float(f"{v:.12g}") for v in np.asarray(a, dtype=float).ravel()]


@dataclass(frozen=True)
class PlanLibrary:
    """states (n, nx) start states; controls (n, N, nu) each one's plan's controls (the model's, in
    the box); meta: format, fingerprint (``fingerprint``), neighbours (entries tried per lookup),
    scale (nx,) of the lookup's distance, and how it was built."""

    states: np.ndarray
    controls: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        S, C = np.asarray(self.states, dtype=float), np.asarray(self.controls, dtype=float)
        if S.ndim != 2 or C.ndim != 3 or len(S) != len(C) or len(S) == 0:
            raise LibraryError(f"a plan library needs states (n, nx) and controls (n, N, nu) with n >= 1, got "
                               f"{S.shape} and {C.shape}")
        if not (np.isfinite(S).all() and np.isfinite(C).all()):
            raise LibraryError("a plan library's states and controls must be finite")
        object.__setattr__(self, "states", S)
        object.__setattr__(self, "controls", C)
        scale = np.asarray(self.meta.get("scale", np.ones(S.shape[1])), dtype=float)
        if scale.shape != (S.shape[1],) or not (np.isfinite(scale).all() and (scale >= 0).all()):
            raise LibraryError(f"a plan library's scale must be {S.shape[1]} finite numbers >= 0, got "
                               f"{self.meta.get('scale')!r}")
        k = self.meta.get("neighbours", 4)
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise LibraryError(f"a plan library's neighbours must be an integer >= 1, got {k!r}")

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def neighbours(self) -> int:
        return min(int(self.meta.get("neighbours", 4)), self.n)

    @property
    def scale(self) -> np.ndarray:
        return np.asarray(self.meta.get("scale", np.ones(self.states.shape[1])), dtype=float)

    def check(self, problem: Problem, source: str = "the plan library") -> None:
        """LibraryError (one line) unless the library was built for ``problem`` (``fingerprint``)."""
        have, want = self.meta.get("fingerprint", {}), fingerprint(problem)
        if have.get("digest") == want["digest"]:
            return
        diff = [k for k in want if k != "digest" and have.get(k) != want[k]]
        first = diff[0] if diff else "digest"
        raise LibraryError(f"{source} was built for another problem ({first}: {_short(have.get(first))} there, "
                           f"{_short(want.get(first))} here); rebuild it (docs/realaigym.md, \"A library of restart plans\")")

    def nearest(self, x: np.ndarray, angles: np.ndarray, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The indices (k,) of the k entries (default ``neighbours``) nearest x (nx,), nearest first,
        and each one's whole-turn offset (k, nx) (x's angles minus the entry's, less their wrapped
        difference: multiples of 2 pi, 0 off the angles)."""
        k = self.neighbours if k is None else min(int(k), self.n)
        E = np.asarray(x, dtype=float)[None, :] - self.states
        Ew = E.copy()
        Ew[:, angles] = (E[:, angles] + math.pi) % (2 * math.pi) - math.pi
        d = ((Ew * self.scale) ** 2).sum(axis=1)
        idx = np.argsort(d, kind="stable")[:k]
        return idx, E[idx] - Ew[idx]


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 40 else s[:37] + "..."


def save_library(path, library: PlanLibrary) -> Path:
    """Write ``library`` to ``path`` (.npz) atomically; controls stored as float32."""
    meta = dict(library.meta, format=FORMAT)

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, states=library.states, controls=library.controls.astype(np.float32),
                                meta=np.array(json.dumps(meta, sort_keys=True)))
    return atomic_write(path, write)


def load_library(path) -> PlanLibrary:
    """The library in ``path`` (save_library); LibraryError naming the file if it is missing or malformed."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            states, controls, meta = z["states"], z["controls"], json.loads(str(z["meta"]))
    except FileNotFoundError:
        raise LibraryError(f"{path}: no such plan library") from None
    except (OSError, ValueError, KeyError) as exc:
        raise LibraryError(f"{path}: not a plan library ({exc})") from None
    if meta.get("format") != FORMAT:
        raise LibraryError(f"{path}: plan library format {meta.get('format')!r}, this version reads {FORMAT}")
    try:
        return PlanLibrary(states, controls.astype(float), meta)
    except LibraryError as exc:
        raise LibraryError(f"{path}: {exc}") from None


class LibraryLookup:
    """A library ready to look up for one problem (``lookup_for``): each entry's plan X (n, N+1, nx)
    re-simulated from its start state through its controls, its gains K (n, N, nu, nx) from one
    backward sweep there (DDPSolver.final_gains). ``candidates(x)`` yields each near entry's
    (index, X shifted to x's turns, controls, K) for the solver's rollout from x."""

    def __init__(self, library: PlanLibrary, solver):
        self.library = library
        p = solver.problem
        library.check(p)
        n, N = library.n, p.N
        self.X = np.empty((n, N + 1, p.nx))
        self.C = np.empty((n, N, p.nu))
        self.K = np.empty((n, N, p.nu, p.nx))
        zeros = Gains(np.zeros((N, p.nu)), np.zeros((N, p.nu, p.nx)))
        for i in range(n):
            cur = solver.initial_rollout(as_decision(library.controls[i], p, solver.squash), library.states[i])
            if not cur.finite:
                raise LibraryError(f"plan library entry {i}: its plan is not finite on this problem")
            self.X[i], self.C[i] = cur.X, cur.controls
            self.K[i] = solver.final_gains(cur, zeros, solver.options.mu_min, 1.0).K
        self.angles = np.asarray(p.model.angles, dtype=bool)

    def candidates(self, x: np.ndarray):
        idx, offsets = self.library.nearest(x, self.angles)
        for i, off in zip(idx, offsets):
            yield int(i), self.X[i] + off[None, :], self.C[i], self.K[i]


_LOOKUPS: dict = {}
_FILES: dict = {}


def library_file(path) -> PlanLibrary:
    """load_library(path), read once per process while the file is unchanged (its size and mtime)."""
    p = Path(path).expanduser().resolve()
    try:
        st = p.stat()
    except OSError:
        raise LibraryError(f"{path}: no such plan library") from None
    key = (str(p), st.st_size, st.st_mtime_ns)
    if key not in _FILES:
        _FILES[key] = load_library(p)
    return _FILES[key]


def lookup_for(library: PlanLibrary, problem: Problem, make_solver) -> LibraryLookup:
    """The LibraryLookup of ``library`` for ``problem``, made with ``make_solver()`` (a DDPSolver of
    that problem) once per process (its gains cost one backward sweep per entry) and kept for later
    controllers of the same problem. LibraryError if the library was built for another problem
    (LibraryLookup checks it)."""
    key = (id(library), fingerprint(problem)["digest"])
    lk = _LOOKUPS.get(key)
    if lk is None or lk.library is not library:
        lk = _LOOKUPS[key] = LibraryLookup(library, make_solver())
    return lk
