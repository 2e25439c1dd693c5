"""Box-constrained QP for the feedforward step of box-DDP.

In box-constrained DDP (Tassa, Mansard & Todorov 2014, eqs. 3.3-3.4) the
feedforward term ``k`` at every knot solves::

    min_d  g'd + 1/2 d'H d    s.t.  lower <= d <= upper

with ``H`` the (regularised) ``Q_uu`` (n x n, symmetric positive definite),
``g = Q_u``, ``lower = u_min - u_bar`` and ``upper = u_max - u_bar``.  The box
need not contain 0 (``lower <= upper`` is all that is assumed).  The feedback
gain then uses the inverse of the *free* block of ``H``; rows of clamped
inputs are zero (eq. 3.4).

The QP is solved with ProxSuite's dense ProxQP solver using its native box
constraints (``proxsuite.proxqp.dense.QP(n, 0, 0, True)``).  Only numpy and
proxsuite are imported.

ProxSuite details this module relies on (checked against proxsuite 0.8.0):

* One ``QP`` object is built and ``init``-ed once in the constructor with a
  dummy problem; every ``solve`` then calls ``update(...)`` followed by
  ``solve()``.  ``solve()`` is never called again without an ``update()``
  (that re-uses stale iterates; it was measured to hit ``max_iter`` most of
  the time).
* Box bounds are always passed by keyword (``l_box=``, ``u_box=``); by
  position they would bind to the general-inequality arguments ``l``/``u``.
* ``QP.solve(x, y, z)`` is positional-only in the nanobind binding (a call
  with ``x=`` raises ``TypeError``), so a warm start is passed as
  ``solve(x0, None, None)`` after setting
  ``settings.initial_guess = InitialGuess.WARM_START`` *before* ``update()``
  (``update`` consults ``initial_guess`` to decide what to reset).  A dual
  warm start cannot be given: ProxSuite checks ``z`` against ``n_in = 0``.
* Ruiz equilibration is disabled (``compute_preconditioner=False`` at init,
  ``update_preconditioner=False`` afterwards, i.e. identity scaling always).
  Instead the objective is divided by ``s = max_i H_ii`` before it is handed
  to ProxSuite, which leaves the minimiser unchanged, makes the absolute
  tolerances below independent of the magnitude of ``Q_uu``, and keeps every
  solve independent of the problems solved before it.
* Termination: ``eps_abs`` (default 1e-10) on the primal/dual residuals of the
  scaled problem, ``eps_rel = 0``, plus ``check_duality_gap=True`` with
  ``eps_duality_gap_abs = eps_abs / 10`` and ``eps_duality_gap_rel = 1e-12``.
  The residual test alone is not enough with box constraints: ProxSuite can
  report ``PROXQP_SOLVED`` with a tiny dual residual while an active input sits
  ``~gap/|z|`` inside its bound (complementarity is not part of the residual
  test).  The duality gap ``x'Hx + g'x + sum_active z_i*bound_i`` is, at a
  dual-feasible point, ``sum_i z_i (bound_i - x_i)``, so bounding it bounds the
  complementarity error.  The relative part (1e-12 times the largest term of
  the gap) only matters when the terms are so large that an absolute 1e-11 is
  below floating-point noise, where it prevents ``max_iter`` failures.

Polishing: ProxSuite's answer is only accurate to its tolerances (and in
near-degenerate problems, where the unconstrained minimiser is within the
tolerance of a bound, to about ``sqrt(gap tolerance)``).  ``solve`` therefore
takes the active set ProxSuite identified, solves the reduced linear system
exactly and keeps that answer when it satisfies the KKT conditions exactly
(see :meth:`BoxQPSolver.solve`).  With polishing off (``solver.polish =
False``) the settings above alone agree with an exact active-set enumeration
to within 3e-8 (worst measured, cond(H) <= 1e3) on well-posed random problems;
with polishing the agreement is at rounding level (~1e-14).

Multiplier sign convention (ProxSuite's, kept unchanged): the box multipliers
``z`` satisfy ``H d + g + z = 0`` with ``z_i > 0`` when input ``i`` is at its
*upper* bound, ``z_i < 0`` at its *lower* bound and ``z_i = 0`` when free.
Returned multipliers are in the units of the original (unscaled) problem.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import proxsuite

__all__ = [
    "BoxQPError",
    "NotPositiveDefiniteError",
    "BoxQPResult",
    "BoxQPSolver",
]

_proxqp = proxsuite.proxqp

#: Relative duality-gap tolerance handed to ProxSuite (see module docstring).
DUALITY_GAP_REL = 1e-12
#: Duality-gap absolute tolerance as a fraction of ``eps_abs``.
DUALITY_GAP_ABS_FACTOR = 0.1
#: Maximum number of active sets tried by the exact polishing step.
_POLISH_ATTEMPTS = 3
#: Relative tolerance on ``|H - H'|`` (w.r.t. ``max(1, max|H|)``) accepted as
#: rounding noise; ``H`` is then symmetrised.  Larger asymmetry is an error.
SYMMETRY_RTOL = 1e-9


class BoxQPError(RuntimeError):
    """ProxSuite returned a status other than ``PROXQP_SOLVED``, or a
    non-finite answer."""


class NotPositiveDefiniteError(BoxQPError):
    """``H`` (or the free block of ``H``) is not positive definite
    (its Cholesky factorisation failed)."""


@dataclass(frozen=True)
class BoxQPResult:
    """Solution of one box QP.

    Attributes
    ----------
    delta : np.ndarray, shape (n,)
        The minimiser, always inside ``[lower, upper]`` exactly, with every
        clamped input exactly at its bound.  ProxSuite solves to a tolerance,
        so its answer is clipped into the box and then polished (exact solve
        on the active set, see :meth:`BoxQPSolver.solve`).
    free : np.ndarray, shape (n,), dtype bool
        ``True`` where the input is free (not clamped); see
        :meth:`BoxQPSolver.solve` for the rule.
    multipliers : np.ndarray, shape (n,)
        Box multipliers ``z`` in ProxSuite's convention ``H d + g + z = 0``:
        ``z_i > 0`` at the upper bound, ``z_i < 0`` at the lower bound
        (in the units of the caller's ``H``, ``g``).  Exactly 0 for free
        inputs.
    iterations : int
        ProxSuite iterations (0 when the interior shortcut was used).
    used_qp : bool
        ``False`` when the exact interior shortcut applied.
    """

    delta: np.ndarray
    free: np.ndarray
    multipliers: np.ndarray
    iterations: int
    used_qp: bool


def _cholesky(M: np.ndarray, what: str) -> np.ndarray:
    """Lower Cholesky factor of ``M`` or :class:`NotPositiveDefiniteError`."""
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError as exc:
        raise NotPositiveDefiniteError(
            f"{what} is not positive definite (Cholesky failed; "
            f"eigenvalues {np.linalg.eigvalsh(M)}); regularise Q_uu first"
        ) from exc
    if not np.all(np.isfinite(L)):
        raise NotPositiveDefiniteError(f"{what}: Cholesky factor is not finite")
    return L


def _cho_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``(L L') X = B`` given the lower Cholesky factor ``L``."""
    return np.linalg.solve(L.T, np.linalg.solve(L, B))


def _polish(H, g, lower, upper, at_up, at_lo, max_attempts):
    """Exact solve on an active set, starting from the one ProxSuite found.

    For a candidate set, clamped inputs are fixed at their bound and the free
    ones solve ``H_ff d_f = -(g_f + H_fc d_c)`` by Cholesky; multipliers are
    ``z = -(H d + g)`` on clamped inputs and 0 on free ones.  The candidate is
    accepted only if it satisfies the KKT conditions exactly (free inputs
    inside ``[lower, upper]``, ``z >= 0`` at upper and ``z <= 0`` at lower
    bounds).  If not, the set is corrected once per attempt (clamped inputs
    with a wrong-sign multiplier are released, free inputs outside the box
    are clamped at the violated bound) -- this only happens in near-degenerate
    cases where ProxSuite's tolerance blurs the active set.  Returns
    ``(d, z, at_up, at_lo)`` or ``None`` if no candidate verified.
    """
    seen = set()
    for _ in range(max_attempts):
        key = (tuple(at_up.tolist()), tuple(at_lo.tolist()))
        if key in seen:
            return None
        seen.add(key)
        free = ~(at_up | at_lo)
        d = np.where(at_up, upper, np.where(at_lo, lower, 0.0))
        if np.any(free):
            c = ~free
            rhs = -g[free] - H[np.ix_(free, c)] @ d[c]
            try:
                L = np.linalg.cholesky(H[np.ix_(free, free)])
            except np.linalg.LinAlgError:
                return None
            d[free] = _cho_solve(L, rhs)
        if not np.all(np.isfinite(d)):
            return None
        z = -(H @ d + g)
        z[free] = 0.0
        over = free & (d > upper)
        under = free & (d < lower)
        wrong = (at_up & (z < 0.0)) | (at_lo & (z > 0.0))
        if not (over.any() or under.any() or wrong.any()):
            return d, z, at_up, at_lo
        at_up = (at_up & ~wrong) | over
        at_lo = (at_lo & ~wrong) | under
    return None


class BoxQPSolver:
    """Reusable solver for ``min g'd + 1/2 d'H d  s.t.  lower <= d <= upper``.

    Parameters
    ----------
    n : int
        Number of inputs (``n >= 1``).
    eps_abs : float
        ProxSuite absolute primal/dual residual tolerance, applied to the
        problem whose objective is divided by ``s = max_i H_ii`` (so, in the
        original units, the dual residual is at most ``eps_abs * s``).  The
        duality-gap tolerance is ``eps_abs / 10``.
    max_iter : int
        ProxSuite iteration limit; reaching it raises :class:`BoxQPError`.
    skip_interior : bool
        If ``True`` and the unconstrained minimiser ``-H^{-1} g`` lies strictly
        inside the box, return it directly (exact, ProxSuite not called).
    active_tol : float
        Multiplier threshold for the clamped-set rule, relative to ``s``:
        input ``i`` can be clamped only if ``|z_i| > active_tol * s``.

    One ProxSuite ``QP`` object is created (and initialised with a dummy
    problem) here and reused by every :meth:`solve`.
    """

    def __init__(
        self,
        n: int,
        *,
        eps_abs: float = 1e-10,
        max_iter: int = 1000,
        skip_interior: bool = True,
        active_tol: float = 1e-9,
    ) -> None:
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
            raise TypeError(f"n must be an int, got {type(n).__name__}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        if not (np.isfinite(eps_abs) and eps_abs > 0):
            raise ValueError(f"eps_abs must be finite and > 0, got {eps_abs}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
            raise ValueError(f"max_iter must be an int >= 1, got {max_iter!r}")
        if not (np.isfinite(active_tol) and active_tol >= 0):
            raise ValueError(f"active_tol must be finite and >= 0, got {active_tol}")

        self.n = int(n)
        self.eps_abs = float(eps_abs)
        self.max_iter = int(max_iter)
        self.skip_interior = bool(skip_interior)
        self.active_tol = float(active_tol)
        #: Refine ProxSuite's answer by an exact solve on its active set
        #: (kept only if it satisfies the KKT conditions exactly).
        self.polish = True
        self.eps_duality_gap_abs = DUALITY_GAP_ABS_FACTOR * self.eps_abs
        #: Distance (in units of ``delta``, times ``max(1, |bound|)``) within
        #: which an input with a matching multiplier counts as at its bound.
        #: At a dual-feasible point the gap is ``sum z_i (bound_i - d_i)`` and
        #: ``|z_i| >~ (bound_i - d_i)`` in the scaled problem, so the distance
        #: of a clamped input to its bound is at most ``sqrt(gap tolerance)``.
        self.bound_tol = float(np.sqrt(self.eps_duality_gap_abs))

        qp = _proxqp.dense.QP(self.n, 0, 0, True)
        st = qp.settings
        st.eps_abs = self.eps_abs
        st.eps_rel = 0.0
        st.max_iter = self.max_iter
        st.check_duality_gap = True
        st.eps_duality_gap_abs = self.eps_duality_gap_abs
        st.eps_duality_gap_rel = DUALITY_GAP_REL
        st.verbose = False
        st.compute_timings = False
        st.initial_guess = _proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        one = np.ones(self.n)
        # Dummy init so that every solve goes through update(): identity
        # preconditioner (compute_preconditioner=False), kept by update().
        qp.init(
            np.eye(self.n), np.zeros(self.n), None, None, None, None, None,
            l_box=-one, u_box=one, compute_preconditioner=False,
        )
        self._qp = qp

    # ------------------------------------------------------------------ #
    # validation
    # ------------------------------------------------------------------ #
    def _vector(self, name: str, v) -> np.ndarray:
        a = np.asarray(v, dtype=float)
        if a.ndim == 0 and self.n == 1:
            a = a.reshape(1)
        if a.shape != (self.n,):
            raise ValueError(f"{name} must have shape ({self.n},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite, got {a}")
        return a

    def _hessian(self, H) -> np.ndarray:
        A = np.asarray(H, dtype=float)
        if A.ndim == 0 and self.n == 1:
            A = A.reshape(1, 1)
        if A.shape != (self.n, self.n):
            raise ValueError(
                f"H must have shape ({self.n}, {self.n}), got {A.shape}"
            )
        if not np.all(np.isfinite(A)):
            raise ValueError(f"H must be finite, got {A.tolist()}")
        asym = np.max(np.abs(A - A.T))
        if asym > SYMMETRY_RTOL * max(1.0, np.max(np.abs(A))):
            raise ValueError(f"H must be symmetric (max |H - H'| = {asym:.3e})")
        return 0.5 * (A + A.T)

    # ------------------------------------------------------------------ #
    # solve
    # ------------------------------------------------------------------ #
    def solve(self, H, g, lower, upper, warm_start=None) -> BoxQPResult:
        """Solve ``min g'd + 1/2 d'H d  s.t.  lower <= d <= upper``.

        Parameters
        ----------
        H : array_like, shape (n, n)
            Symmetric positive definite (regularised ``Q_uu``).  Asymmetry
            above ``SYMMETRY_RTOL * max(1, max|H|)`` is rejected; smaller
            asymmetry is removed by ``(H + H')/2``.
        g : array_like, shape (n,)
            Linear term (``Q_u``).
        lower, upper : array_like, shape (n,)
            Finite box bounds with ``lower <= upper`` (0 need not be inside;
            ``lower == upper`` is allowed).
        warm_start : array_like, shape (n,), optional
            Primal starting guess for ProxSuite (``InitialGuess.WARM_START``).
            It does not change the answer beyond the solver tolerance.

        Returns
        -------
        BoxQPResult

        Clamped-set rule
        ----------------
        With ``s = max_i H_ii``, ``z`` ProxSuite's box multipliers (in the
        caller's units) and ``d`` its primal answer clipped into the box,
        input ``i`` is *clamped at the upper bound* iff
        ``z_i > active_tol * s`` and
        ``upper_i - d_i <= bound_tol * max(1, |upper_i|)``, and *clamped at
        the lower bound* iff ``z_i < -active_tol * s`` and
        ``d_i - lower_i <= bound_tol * max(1, |lower_i|)``, where
        ``bound_tol = sqrt(eps_abs / 10)`` (``~3.2e-6`` for the default
        ``eps_abs``; see ``self.bound_tol``).  Otherwise it is free.  Both
        conditions are needed: ProxSuite can leave small non-zero ``z`` on an
        inactive bound, and can stop with an active input slightly inside
        its bound.

        Polishing (``self.polish``, on by default): with this active set the
        clamped inputs are fixed at their bounds, the free ones solve
        ``H_ff d_f = -(g_f + H_fc d_c)`` exactly and ``z_c = -(H d + g)_c``.
        The result is used only if it satisfies the KKT conditions exactly
        (free inputs inside the box, ``z >= 0`` at upper, ``z <= 0`` at lower
        bounds).  If it does not -- near-degenerate problems where the
        unconstrained optimum is within ProxSuite's tolerance of a bound --
        clamped inputs with a wrong-sign multiplier are released and free
        inputs outside the box are clamped, for at most
        ``_POLISH_ATTEMPTS`` active sets; if none verifies, ProxSuite's
        clipped answer (clamped inputs snapped to their bound, free
        multipliers zeroed) is returned.  ``free`` always describes the
        active set of the returned ``delta``.

        Raises
        ------
        ValueError
            Wrong shape, non-finite entry, asymmetric ``H``, ``lower > upper``.
        NotPositiveDefiniteError
            ``H`` is not positive definite (checked by Cholesky before the QP
            is called: ProxSuite on an indefinite ``H`` runs to ``max_iter``
            and can return points outside the box).
        BoxQPError
            ProxSuite status other than ``PROXQP_SOLVED`` or a non-finite
            answer.
        """
        n = self.n
        H = self._hessian(H)
        g = self._vector("g", g)
        lower = self._vector("lower", lower)
        upper = self._vector("upper", upper)
        bad = lower > upper
        if np.any(bad):
            idx = np.flatnonzero(bad).tolist()
            raise ValueError(
                f"lower > upper at indices {idx}: lower={lower[idx]}, upper={upper[idx]}"
            )
        x0 = None if warm_start is None else self._vector("warm_start", warm_start)

        L = _cholesky(H, "H")

        if self.skip_interior:
            d = -_cho_solve(L, g)
            if np.all(np.isfinite(d)) and np.all(lower < d) and np.all(d < upper):
                return BoxQPResult(
                    delta=d,
                    free=np.ones(n, dtype=bool),
                    multipliers=np.zeros(n),
                    iterations=0,
                    used_qp=False,
                )

        # Objective scaling: the minimiser of (g'd + d'Hd/2)/s is the same.
        s = float(np.max(np.diag(H)))
        qp = self._qp
        IG = _proxqp.InitialGuess
        qp.settings.initial_guess = (
            IG.EQUALITY_CONSTRAINED_INITIAL_GUESS if x0 is None else IG.WARM_START
        )
        qp.update(
            H=H / s, g=g / s, l_box=lower, u_box=upper, update_preconditioner=False
        )
        if x0 is None:
            qp.solve()
        else:
            qp.solve(x0, None, None)  # positional-only binding: (x, y, z)

        res = qp.results
        status = res.info.status
        if status != _proxqp.QPSolverOutput.PROXQP_SOLVED:
            raise BoxQPError(
                f"ProxSuite returned {status.name} after {res.info.iter} "
                f"iterations (pri_res={res.info.pri_res:.3e}, "
                f"dua_res={res.info.dua_res:.3e}, gap={res.info.duality_gap:.3e})"
            )
        x = np.array(res.x, dtype=float)
        z = np.array(res.z, dtype=float)[-n:] * s
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
            raise BoxQPError(f"ProxSuite returned a non-finite answer x={x}, z={z}")

        d = np.clip(x, lower, upper)
        ztol = self.active_tol * s
        at_up = (z > ztol) & (upper - d <= self.bound_tol * np.maximum(1.0, np.abs(upper)))
        at_lo = (z < -ztol) & (d - lower <= self.bound_tol * np.maximum(1.0, np.abs(lower)))
        if self.polish:
            polished = _polish(H, g, lower, upper, at_up, at_lo, _POLISH_ATTEMPTS)
            if polished is not None:
                d, z, at_up, at_lo = polished
        d = np.where(at_up, upper, np.where(at_lo, lower, d))
        free = ~(at_up | at_lo)
        mult = np.where(free, 0.0, z)
        return BoxQPResult(
            delta=d,
            free=free,
            multipliers=mult,
            iterations=int(res.info.iter),
            used_qp=True,
        )

    # ------------------------------------------------------------------ #
    # feedback gain
    # ------------------------------------------------------------------ #
    def free_block_gain(self, H, Q_ux, free) -> np.ndarray:
        """Feedback gain of box-DDP (Tassa et al. 2014, eq. 3.4).

        Parameters
        ----------
        H : array_like, shape (n, n)
            The same (regularised) ``Q_uu`` passed to :meth:`solve`.
        Q_ux : array_like, shape (n, nx)
        free : array_like of bool, shape (n,)
            ``BoxQPResult.free``.

        Returns
        -------
        K : np.ndarray, shape (n, nx)
            ``K[free] = -(H_ff)^{-1} Q_ux[free]`` (via Cholesky of the free
            block ``H_ff = H[free][:, free]``); rows of clamped inputs are 0.

        Raises
        ------
        ValueError
            Wrong shapes, non-finite entries, ``free`` not boolean.
        NotPositiveDefiniteError
            The free block is not positive definite.
        """
        n = self.n
        H = self._hessian(H)
        Q_ux = np.asarray(Q_ux, dtype=float)
        if Q_ux.ndim != 2 or Q_ux.shape[0] != n:
            raise ValueError(f"Q_ux must have shape ({n}, nx), got {Q_ux.shape}")
        if not np.all(np.isfinite(Q_ux)):
            raise ValueError("Q_ux must be finite")
        f = np.asarray(free)
        if f.dtype != np.bool_:
            raise ValueError(f"free must be a boolean array, got dtype {f.dtype}")
        if f.shape != (n,):
            raise ValueError(f"free must have shape ({n},), got {f.shape}")

        K = np.zeros((n, Q_ux.shape[1]))
        if np.any(f):
            Hff = H[np.ix_(f, f)]
            L = _cholesky(Hff, "free block H_ff of H")
            K[f] = -_cho_solve(L, Q_ux[f])
        return K
