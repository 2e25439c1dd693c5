"""The whole DDP solve compiled: one C++ call per solve (codegen/sweep/ddp_solve.cpp, in the same
library as the compiled backward sweep, see compiled.py), the Python solver of ddp.py line by line.

    solve = CompiledSolve(problem, options)       # what DDPSolver uses for Backend.COMPILED
    out = solve(x0, U_init, mu, mu_factor, max_iterations, budget)   # solve_result.SolveResult
    roll = solve.rollout(x0, Xbar, Ubar, k, K, alpha)                # forward.RolloutResult

Inside the call: rollouts through the generated per-knot ``fwd_step`` (``fwd_step_sq``), the
derivatives through the per-knot ``knot`` (``knot_sq``) and ``terminal``, the backward sweep with its
box QP (``knot_hess`` / ``knot_hess_sq`` for full DDP), the line search (eq. 2.20), Tassa's
regularization schedule (eq. 2.19), the stopping rules, the time budget and the final gains. The
generated functions are bound by port name here (StaleLibraryError if a library's ports differ) and
called per knot from C, so any horizon N costs the same per knot; no horizon-specific code is needed.

cffi releases the GIL during the call, so a solve on one thread runs beside Python on another.
One instance, one caller at a time: the instance owns its C handle and its generated functions'
work arrays (a second thread needs a second instance, e.g. a second DDPSolver).

The Python backend (ddp.py with backward.py) is the oracle: every iterate (X, U, K, cost, mu, stop
reason) agrees to 1e-9 (tests/test_compiled_solve.py).
"""
from __future__ import annotations


import numpy as np

from .backward import Gains
from .compiled import load_sweep_library, raise_sweep_failure
from .forward import NonFiniteRolloutError, RolloutResult
from .functions import HINT, StaleLibraryError
from .problem import Problem
from .solve_result import IterationRecord, SolveResult
from .types import InputMode, LineSearchRule, SolverOptions, StopReason


#: the generated functions the solve calls and the port order ddp_solve.cpp passes (ddp_sweep.h)
_AL = ["x_min", "x_max", "mult_lo", "mult_hi", "rho"]
_G, _H = ["mult_g", "g_on"], ["mult_h", "h_on"]  # the model's inequalities (appended last)
PORTS = {
    "knot": ["x", "u", "p", "dt", "x_ref", "P", "R", "u_ref"] + _AL + _G,
    "knot_sq": ["x", "v", "p", "dt", "x_ref", "P", "R", "u_ref"] + _AL + ["u_min", "u_max"] + _G,
    "fwd_step": ["x", "xbar", "ubar", "k", "K", "alpha", "p", "dt", "x_ref", "P", "R", "u_ref"] + _AL +
                ["u_min", "u_max"] + _G,
    "fwd_step_sq": ["x", "xbar", "ubar", "k", "K", "alpha", "p", "dt", "x_ref", "P", "R", "u_ref"] + _AL +
                   ["u_min", "u_max"] + _G,
    "knot_hess": ["x", "u", "p", "dt", "lam"],
    "knot_hess_sq": ["x", "v", "p", "dt", "lam", "u_min", "u_max"],
    "terminal": ["x", "x_ref", "P_N"] + _AL + _H + ["p"],
}
OUTPUTS = {
    "knot": ["x_next", "F_x", "F_u", "l", "l_x", "l_u", "l_xx", "l_uu", "l_ux"],
    "fwd_step": ["x_next", "u", "l"],
    "fwd_step_sq": ["x_next", "v", "u", "l"],
    "knot_hess": ["H_xx", "H_uu", "H_ux"],
    "terminal": ["l_f", "l_f_x", "l_f_xx"],
}
OUTPUTS["knot_sq"] = OUTPUTS["knot"]
OUTPUTS["knot_hess_sq"] = OUTPUTS["knot_hess"]


class _Bound:
    """One generated function for the C solve: a fresh CompiledFunction (own work arrays) whose port
    names are checked, and the ddp_fn struct pointing at its pointer and work arrays."""

    def __init__(self, library, name: str, ffi, fn_struct):
        self.fn = library.function(name)
        ins = [p.name for p in self.fn.inputs]
        outs = [p.name for p in self.fn.outputs]
        if ins != PORTS[name] or outs != OUTPUTS[name]:
            raise StaleLibraryError(f"{name} has ports {ins} -> {outs}, the compiled solve passes {PORTS[name]} -> "
                                    f"{OUTPUTS[name]}; {HINT}")
        nat = self.fn.native()
        self.arg = ffi.new("const double*[]", max(nat.n_arg, len(ins)))
        self.res = ffi.new("double*[]", max(nat.n_res, len(outs)))
        fn_struct.fn = ffi.cast("ddp_casadi_fn", nat.fn)
        fn_struct.arg = self.arg
        fn_struct.res = self.res
        fn_struct.iw = ffi.cast("long long*", nat.iw.ctypes.data)
        fn_struct.w = ffi.cast("double*", nat.w.ctypes.data)
        self.native = nat  # keeps the work arrays alive


def _contiguous(a, shape) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"expected shape {shape}, got {out.shape}")
    return out


class CompiledSolve:
    """The compiled DDPSolver.solve for one problem and SolverOptions (backend compiled)."""

    def __init__(self, problem: Problem, options: SolverOptions, generated_dir=None):
        self.options = options
        mode = options.input_mode
        self.squash = mode is InputMode.SQUASH
        self.N, self.nu, self.nx = N, nu, NX = problem.N, problem.nu, problem.nx
        ng, nh = problem.model.ng, problem.model.nh
        self._sl = sl = load_sweep_library(NX, nu, generated_dir)
        ffi, lib = sl.ffi, sl.lib
        self._ffi, self._lib = ffi, lib
        err = ffi.new("char[256]")
        h = lib.ddp_solver_create(nu, float(options.qp_eps_abs), 1000, err, 256)
        if h == ffi.NULL:
            raise RuntimeError(ffi.string(err).decode())
        self._handle = ffi.gc(h, lib.ddp_solver_destroy)
        s = ffi.new("ddp_solve_args*")
        self._s = s
        library = problem.model.library
        sq = "_sq" if self.squash else ""
        self._fns = [_Bound(library, f"knot{sq}", ffi, s.knot), _Bound(library, f"fwd_step{sq}", ffi, s.fwd),
                     _Bound(library, "terminal", ffi, s.term)]
        # knot_hess bound in either case: a solve may take the other method (__call__'s second_order)
        self._fns.append(_Bound(library, f"knot_hess{sq}", ffi, s.hess))
        b = problem.bounds
        if mode is InputMode.NONE:
            lo, hi = np.full(nu, -np.inf), np.full(nu, np.inf)
        else:
            lo, hi = b.u_min, b.u_max
        self._arrays = {
            "u_min": _contiguous(np.broadcast_to(b.u_min, (nu,)), (nu,)),
            "u_max": _contiguous(np.broadcast_to(b.u_max, (nu,)), (nu,)),
            "roll_min": _contiguous(lo, (nu,)), "roll_max": _contiguous(hi, (nu,)),
            "p": np.array(problem.params.vector(), dtype=np.float64),
            "x_ref": _contiguous(problem.weights.x_ref, (NX,)),
            "u_ref": _contiguous(problem.control_reference(self.squash), (nu,)),
            "x_min": _contiguous(problem.state_bounds.x_min, (NX,)),
            "x_max": _contiguous(problem.state_bounds.x_max, (NX,)),
            "mult_lo": np.zeros((N + 1, NX)), "mult_hi": np.zeros((N + 1, NX)),
            "mult_g": np.zeros((N, max(ng, 1))), "g_on": np.zeros(max(ng, 1)),  # >= 1 entry: a valid buffer
            "mult_h": np.zeros(max(nh, 1)), "h_on": np.zeros(max(nh, 1)),
            "P_seq": _contiguous(problem.stage_weights().transpose(0, 2, 1), (N, NX, NX)).copy(),  # column-major per knot
            "R": _contiguous(problem.weights.R.T, (nu, nu)),  # column-major = the transpose, row-major
            "P_N": _contiguous(problem.weights.P_N.T, (NX, NX)),
            "x0": np.zeros(NX), "U_init": np.zeros((N, nu)),
            "X": np.zeros((N + 1, NX)), "U": np.zeros((N, nu)), "V": np.zeros((N, nu)),
            "k": np.zeros((N, nu)), "K": np.zeros((N, nu, NX)),
            "X_init": np.zeros((N + 1, NX)), "U_applied_init": np.zeros((N, nu)),
        }
        self._history_arrays(options.max_iterations)
        self._views = {name: ffi.from_buffer("double[]", arr) for name, arr in self._arrays.items()}
        for name, view in self._views.items():
            setattr(s, name, view)
        s.X_init = ffi.NULL  # set per call (__call__'s initial)
        g_on, h_on = problem.switches
        self._arrays["g_on"][:ng] = g_on
        self._arrays["h_on"][:nh] = h_on
        s.N, s.nu, s.mode = N, nu, sl.mode_code[mode]
        s.ng, s.nh = ng, nh
        s.second_order = int(options.second_order)
        s.qp_route = sl.route_code[options.qp_route.value]
        s.dt = float(problem.dt)
        s.rho = 1.0
        o = options
        s.mu_factor, s.mu_min, s.mu_max, s.alpha_min = o.mu_factor, o.mu_min, o.mu_max, o.alpha_min
        s.line_search = (lib.DDP_LS_DECREASE if o.line_search is LineSearchRule.DECREASE
                         else lib.DDP_LS_EXPECTED_REDUCTION)
        s.accept_ratio, s.cost_rtol, s.feedforward_tol = o.accept_ratio, o.cost_rtol, o.feedforward_tol
        s.stop_on_line_search_failure = int(o.stop_on_line_search_failure)
        s.final_gains = int(o.final_gains)
        s.max_iterations = int(o.max_iterations)
        self._stop = {getattr(lib, f"DDP_STOP_{r.name}"): r for r in StopReason}
        # rollout inputs and outputs (ddp_rollout), separate from the solve's; their cffi views made once
        self._roll_in = [np.zeros(NX), np.zeros((N + 1, NX)), np.zeros((N, nu)), np.zeros((N, nu)),
                         np.zeros((N, nu, NX))]
        self._roll = {"X": np.zeros((N + 1, NX)), "U": np.zeros((N, nu)), "V": np.zeros((N, nu))}
        self._roll_bufs = [ffi.from_buffer("double[]", a) for a in self._roll_in] + \
            [ffi.from_buffer("double[]", self._roll[k]) for k in ("X", "U", "V")]
        self._roll_J = ffi.new("double*")

    def _history_arrays(self, n: int) -> None:
        ffi, s = self._ffi, self._s
        self._h_float = {f: np.zeros(n) for f in ("cost", "mu", "alpha", "expected", "actual", "backward_s",
                                                   "forward_s")}
        self._h_int = {f: np.zeros(n, dtype=np.intc) for f in ("accepted", "failures", "clamped")}
        for f, arr in self._h_float.items():
            setattr(s, f"h_{f}", ffi.from_buffer("double[]", arr))
        for f, arr in self._h_int.items():
            setattr(s, f"h_{f}", ffi.from_buffer("int[]", arr))
        self._h_size = n

    @property
    def library_path(self):
        return self._sl.path

    def set_params(self, problem: Problem) -> None:
        """Adopt problem.params (read by the C solve through its pointer)."""
        self._arrays["p"][:] = problem.params.vector()

    def set_multipliers(self, Y_lo: np.ndarray, Y_hi: np.ndarray, rho: float, Y_g: np.ndarray,
                        y_h: np.ndarray) -> None:
        """The state bounds' multipliers (N+1, nx), the model's inequalities' Y_g (N, ng), y_h (nh,)
        and the penalty (validated by DDPSolver.set_multipliers)."""
        self._arrays["mult_lo"][:] = Y_lo
        self._arrays["mult_hi"][:] = Y_hi
        self._arrays["mult_g"][:, :Y_g.shape[1]] = Y_g
        self._arrays["mult_h"][:y_h.size] = y_h
        self._s.rho = float(rho)

    def set_stage_weights(self, problem: Problem) -> None:
        """Adopt problem.stage_weights() (N, nx, nx)."""
        self._arrays["P_seq"][:] = problem.stage_weights().transpose(0, 2, 1)

    def __call__(self, x0: np.ndarray, U_init: np.ndarray, mu: float, mu_factor: float, max_iterations: int,
                 time_budget_s: float | None, second_order: bool | None = None,
                 initial: RolloutResult | None = None) -> SolveResult:
        """One solve from x0 (nx,), U_init (N, nu) (V in squash mode), starting regularization mu and
        factor mu_factor; time_budget_s None: no budget; second_order None: the options' method
        (True: full DDP, False: iLQR); initial: the rollout of U_init from x0, already computed
        (DDPSolver.solve checks it), taken as the initial trajectory instead of rolling out again.
        Raises NonFiniteRolloutError; the sweep's failures raise mu inside (as ddp.py), an aborting
        one raises as compiled.py does."""
        a, s = self._arrays, self._s
        s.second_order = int(self.options.second_order if second_order is None else bool(second_order))
        a["x0"][:] = x0
        a["U_init"][:] = U_init
        if initial is None:
            s.X_init = self._ffi.NULL
        else:
            a["X_init"][:] = initial.X
            a["U_applied_init"][:] = initial.U
            s.X_init, s.U_applied_init, s.J_init = self._views["X_init"], self._views["U_applied_init"], initial.J
        if max_iterations > self._h_size:
            self._history_arrays(max_iterations)
        s.max_iterations = int(max_iterations)
        s.mu_init, s.mu_factor_init = float(mu), float(mu_factor)
        s.time_budget_s = -1.0 if time_budget_s is None else float(time_budget_s)
        rc = self._lib.ddp_solve(self._handle, s)
        if rc != self._lib.DDP_OK:
            self._raise(rc)
        h_f, h_i = self._h_float, self._h_int
        history = tuple(IterationRecord(i + 1, float(h_f["cost"][i]), float(h_f["mu"][i]), float(h_f["alpha"][i]),
                                        float(h_f["expected"][i]), float(h_f["actual"][i]), bool(h_i["accepted"][i]),
                                        int(h_i["failures"][i]), int(h_i["clamped"][i]), float(h_f["backward_s"][i]),
                                        float(h_f["forward_s"][i])) for i in range(s.n_history))
        return SolveResult(a["X"].copy(), a["U"].copy(), a["V"].copy() if self.squash else None,
                           Gains(a["k"].copy(), a["K"].copy()), s.cost, s.initial_cost, s.iterations,
                           self._stop[s.stop], s.mu, s.mu_factor_out, history, s.total_s, s.backward_s, s.forward_s)

    def rollout(self, x0, Xbar, Ubar, k, K, alpha: float) -> RolloutResult:
        """forward.Rollout.__call__ in C: x0 (nx,), Xbar (N+1, nx), Ubar (N, nu) (V in squash mode),
        k (N, nu), K (N, nu, nx)."""
        for buf, v in zip(self._roll_in, (x0, Xbar, Ubar, k, K)):
            v = np.asarray(v)
            if v.shape != buf.shape:
                raise ValueError(f"expected shape {buf.shape}, got {v.shape}")
            buf[...] = v
        r, b = self._roll, self._roll_bufs
        rc = self._lib.ddp_rollout(self._handle, self._s, *b[:5], float(alpha), *b[5:], self._roll_J)
        if rc != self._lib.DDP_OK:
            self._raise(rc)
        return RolloutResult(r["X"].copy(), r["U"].copy(), r["V"].copy() if self.squash else None,
                             float(self._roll_J[0]))

    def _raise(self, rc: int):
        lib = self._lib
        msg = self._ffi.string(self._s.message).decode(errors="replace")
        if rc == lib.DDP_SOLVE_NONFINITE_ROLLOUT:
            raise NonFiniteRolloutError(msg)
        if rc in (lib.DDP_FAIL_INVALID_INPUT,):
            raise_sweep_failure(self._ffi, lib, self._s.fail, self.nu, rc)
        raise RuntimeError(f"compiled solve failed (code {rc}): {msg}")
