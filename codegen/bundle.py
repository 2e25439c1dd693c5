"""The named CasADi Functions the DDP sweeps need, for one (model specification, integrator) pair.

Per knot (SX, dense outputs, column-major):
  step        (x, u, p, dt)                         -> x_next
  knot        (x, u, p, dt, x_ref, P, R)            -> x_next, F_x, F_u, l, l_x, l_u, l_xx, l_uu, l_ux
  step_jac    (x, u, p, dt)                         -> x_next, F_x, F_u, F_p (no cost; F_p (nx, np))
  knot_hess   (x, u, p, dt, lam)                    -> H_xx, H_uu, H_ux   (Hessians of lam'F: the
                                                        second-order terms of eqs. 2.9-2.11)
  knot_sq     (x, v, p, dt, x_ref, P, R, u_min, u_max) -> as knot, for u = S(v) (eq. 3.2), cost on v
  knot_hess_sq(x, v, p, dt, lam, u_min, u_max)      -> as knot_hess, through S (chain rule)
  terminal    (x, x_ref, P_N, AL, mult_h, h_on, p)   -> l_f, l_f_x, l_f_xx
  path_g      (x, u, p) -> g (ng)   terminal_h (x, p) -> h (nh)   (the model's inequalities, <= 0)
  (every stage function above takes the path inequalities' mult_g, g_on (ng) as its last inputs)
  fwd_step    (x, xbar, ubar, k, K, alpha, p, dt, x_ref, P, R, u_min, u_max) -> x_next, u, l
              one forward-sweep knot, u = NC(ubar + alpha k + K (x - xbar)) (eqs. 2.20, 3.1)
  fwd_step_sq (same inputs) -> x_next, v, u = S(v), l   (eq. 3.2, cost on v)
  dynamics    (x, u, p)                             -> xdot  (the specification's continuous f)
  energy      (x, p)                                -> E (J)            (when the spec has energy)
  kinematics  (x, p)                                -> points (2, k)    (when the spec has kinematics)
Horizon-wide, for each compiled horizon N (MX map / mapaccum, loops not unrolled):
  horizon_N      (X (nx,N), U (nu,N), p, dt, x_ref, P (nx,nx*N), R) -> knot outputs side by side
  horizon_sq_N   (X, V, p, dt, x_ref, P, R, u_min, u_max)        -> knot_sq outputs side by side
  horizon_hess_N (X, U, p, dt, LAM (nx,N))                        -> knot_hess outputs side by side
  rollout_N      (x0, Xbar (nx,N+1), Ubar (nu,N), k (nu,N), K (nu*nx,N), alpha, p, dt, x_ref, P, R,
                  P_N, u_min, u_max) -> X (nx,N+1), U (nu,N), J
       forward sweep u = NC(ubar + alpha k + K (x - xbar)) (eqs. 2.20, 3.1); +-inf bounds = no clamp
  rollout_sq_N   (same inputs) -> X, V (nu,N), U = S(V) (nu,N), J   (eq. 3.2, cost on V)
K at a knot is the (nu, nx) gain flattened column-major.
"""
from __future__ import annotations

from enum import Enum

import casadi as ca

from .cost import inequality_penalty, stage_cost, state_bound_penalty, terminal_cost
from .spec import ModelSpec, StiffForce, StiffScheme


class Integrator(str, Enum):
    EULER = "euler"  # x+ = x + T f(x, u)  (eq. 2.1, the paper's)
    RK4 = "rk4"  # classical Runge-Kutta 4, control held over the step


def discrete_step(f, x, u, p, dt, integrator: Integrator, substeps: int = 1):
    """x+ = F(x, u): one step of length dt (s) of xdot = f(x, u, p) with u held constant, made of
    ``substeps`` integrator steps of dt / substeps (unrolled; 1: the plain step, eq. 2.1 for Euler)."""
    h = dt if substeps == 1 else dt / substeps
    for _ in range(substeps):
        x = _one_step(f, x, u, p, h, integrator)
    return x


def _one_step(f, x, u, p, h, integrator: Integrator):
    if integrator is Integrator.EULER:
        return x + h * f(x, u, p)
    k1 = f(x, u, p)
    k2 = f(x + h / 2 * k1, u, p)
    k3 = f(x + h / 2 * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def linearly_implicit_step(stiff: StiffForce, x, u, p, dt, integrator: Integrator, substeps: int = 1):
    """x+ of a model with a stiff generalised force F (codegen.spec.StiffForce): each of the
    ``substeps`` steps of h = dt / substeps is the integrator's explicit step of ``stiff.rest`` (the
    dynamics without F) to x* = [q*; v*], then F's velocity impulse over h by one linearised
    backward-Euler step, M(x*) being frozen:

        M (v+ - v*) = -h F(v+) ~ -h (F(x*) + D (v+ - v*)),   D = dF/dqd at x*
        (M + h D) delta = -h F(x*),   v+ = v* + delta,   q+ = q* + h delta

    (q+ = q* + h delta makes it exactly the linearised backward-Euler step of q' = v, M v' = -F
    when ``rest`` is absent). Solved by Gaussian elimination without pivoting: M + h D is positive
    definite when M is and D's symmetric part is >= 0 (a dissipative F). The step's Jacobian stays
    bounded as D grows: the impulse tends to -v* (the joint stops) instead of overshooting."""
    nx = x.numel()
    nq = nx // 2
    xs_ = ca.SX.sym("xs", nx)
    ps_ = ca.SX.sym("ps", p.numel())
    Fs = ca.reshape(stiff.force(xs_, ps_), nq, 1)
    parts = ca.Function("stiff_parts", [xs_, ps_],
                        [Fs, ca.jacobian(Fs, xs_[nq:]), ca.reshape(stiff.mass(xs_, ps_), nq, nq)])

    def rest(xx, uu, pp):
        return ca.reshape(stiff.rest(xx, uu, pp), nx, 1)

    h = dt if substeps == 1 else dt / substeps
    for _ in range(substeps):
        xs = _one_step(rest, x, u, p, h, integrator)
        F, D, M = parts(xs, p)
        delta = _solve_no_pivot(M + h * D, -h * F)
        x = ca.vertcat(xs[:nq] + h * delta, xs[nq:] + delta)
    return x


def _solve_no_pivot(A, b):
    """A^-1 b for a small (n, n) SX matrix A with nonzero leading principal minors (e.g. one with
    a positive definite symmetric part), by unrolled Gaussian elimination without pivoting."""
    n = A.size1()
    A = [[A[i, j] for j in range(n)] for i in range(n)]
    b = [b[i] for i in range(n)]
    for k in range(n):
        for i in range(k + 1, n):
            m = A[i][k] / A[k][k]
            for j in range(k + 1, n):
                A[i][j] = A[i][j] - m * A[k][j]
            b[i] = b[i] - m * b[k]
    xs = [None] * n
    for i in reversed(range(n)):
        acc = b[i]
        for j in range(i + 1, n):
            acc = acc - A[i][j] * xs[j]
        xs[i] = acc / A[i][i]
    return ca.vertcat(*xs)


def model_step(spec: ModelSpec, f, x, u, p, dt, integrator: Integrator):
    """The discrete step of a specification: its stiff scheme when it declares a stiff force,
    otherwise ``substeps`` explicit steps of f (discrete_step)."""
    if spec.stiff is None:
        return discrete_step(f, x, u, p, dt, integrator, spec.substeps)
    if StiffScheme(spec.stiff.scheme) is StiffScheme.LINEARLY_IMPLICIT:
        return linearly_implicit_step(spec.stiff, x, u, p, dt, integrator, spec.substeps)
    raise ValueError(f"unknown stiff scheme {spec.stiff.scheme!r}")


def squash(v, u_min, u_max):
    """S(v) of eq. 3.2, componentwise, mapping R onto (u_min, u_max)."""
    half = (u_max - u_min) / 2
    return half * ca.tanh(v / half) + (u_max + u_min) / 2


def _dense(e):
    return ca.densify(e)


def build_functions(spec: ModelSpec, integrator: Integrator, horizons: tuple[int, ...]) -> list[ca.Function]:
    """All functions of one library. Sizes come from the specification: X (nx, N), K (nu*nx, N), ..."""
    NX, nu, NP = spec.nx, spec.nu, spec.np
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", NP)

    def f(xx, uu, pp):
        return ca.reshape(spec.dynamics(xx, uu, pp), NX, 1)

    def F(xx, uu):
        return model_step(spec, f, xx, uu, p, dt, integrator)

    per = spec.periodic_states  # None for the quadratic cost (the expressions of before)

    dt = ca.SX.sym("dt")
    x_ref = ca.SX.sym("x_ref", NX)
    P = ca.SX.sym("P", NX, NX)
    R = ca.SX.sym("R", nu, nu)
    u_ref = ca.SX.sym("u_ref", nu)
    P_N = ca.SX.sym("P_N", NX, NX)
    lam = ca.SX.sym("lam", NX)
    u_min = ca.SX.sym("u_min", nu)
    u_max = ca.SX.sym("u_max", nu)
    # state bounds and their augmented-Lagrangian multipliers and penalty (codegen/cost.py)
    AL = [ca.SX.sym("x_min", NX), ca.SX.sym("x_max", NX), ca.SX.sym("mult_lo", NX), ca.SX.sym("mult_hi", NX),
          ca.SX.sym("rho")]
    AL_names = ["x_min", "x_max", "mult_lo", "mult_hi", "rho"]
    # the model's own inequalities (codegen.spec path_g / terminal_h), their multipliers and switches:
    # appended after every other input (GA to the stage functions, HA to the terminal cost)
    ng, nh = spec.ng, spec.nh
    GA = [ca.SX.sym("mult_g", ng), ca.SX.sym("g_on", ng)]
    HA = [ca.SX.sym("mult_h", nh), ca.SX.sym("h_on", nh)]
    GA_names, HA_names = ["mult_g", "g_on"], ["mult_h", "h_on"]

    def g_of(xx, uu):
        return ca.reshape(spec.path_g(xx, uu, p), ng, 1) if ng else ca.SX(0, 1)

    def h_of(xx):
        return ca.reshape(spec.terminal_h(xx, p), nh, 1) if nh else ca.SX(0, 1)

    def l_stage(xx, cc, uu):
        """stage cost of the decision cc (v in squash mode) with the control applied uu"""
        return (stage_cost(xx, cc, x_ref, P, R, u_ref, per) + state_bound_penalty(xx, *AL)
                + inequality_penalty(g_of(xx, uu), GA[0], GA[1], AL[4]))

    fns: list[ca.Function] = []

    def knot_exprs(u_applied, ctrl):
        xn = F(x, u_applied)
        l = l_stage(x, ctrl, u_applied)
        out = [xn, ca.jacobian(xn, x), ca.jacobian(xn, ctrl), l, ca.gradient(l, x), ca.gradient(l, ctrl)]
        l_xx, _ = ca.hessian(l, x)
        l_uu, _ = ca.hessian(l, ctrl)
        l_ux = ca.jacobian(ca.gradient(l, ctrl), x)
        return [_dense(e) for e in out + [l_xx, l_uu, l_ux]], xn

    def hess_exprs(xn, ctrl):
        s = ca.dot(lam, xn)
        H_xx, _ = ca.hessian(s, x)
        H_uu, _ = ca.hessian(s, ctrl)
        H_ux = ca.jacobian(ca.gradient(s, ctrl), x)
        return [_dense(H_xx), _dense(H_uu), _dense(H_ux)]

    knot_out_names = ["x_next", "F_x", "F_u", "l", "l_x", "l_u", "l_xx", "l_uu", "l_ux"]
    hess_out_names = ["H_xx", "H_uu", "H_ux"]

    step = ca.Function("step", [x, u, p, dt], [F(x, u)],
                       ["x", "u", "p", "dt"], ["x_next"])
    outs, xn = knot_exprs(u, u)
    knot = ca.Function("knot", [x, u, p, dt, x_ref, P, R, u_ref] + AL + GA, outs,
                       ["x", "u", "p", "dt", "x_ref", "P", "R", "u_ref"] + AL_names + GA_names, knot_out_names)
    knot_hess = ca.Function("knot_hess", [x, u, p, dt, lam], hess_exprs(xn, u),
                            ["x", "u", "p", "dt", "lam"], hess_out_names)
    v = u  # in the squashed functions the decision variable is the unsquashed v
    outs_sq, xn_sq = knot_exprs(squash(v, u_min, u_max), v)
    knot_sq = ca.Function("knot_sq", [x, v, p, dt, x_ref, P, R, u_ref] + AL + [u_min, u_max] + GA, outs_sq,
                          ["x", "v", "p", "dt", "x_ref", "P", "R", "u_ref"] + AL_names + ["u_min", "u_max"] + GA_names,
                          knot_out_names)
    knot_hess_sq = ca.Function("knot_hess_sq", [x, v, p, dt, lam, u_min, u_max], hess_exprs(xn_sq, v),
                               ["x", "v", "p", "dt", "lam", "u_min", "u_max"], hess_out_names)
    lf = terminal_cost(x, x_ref, P_N, per) + state_bound_penalty(x, *AL) + inequality_penalty(h_of(x), *HA, AL[4])
    lf_xx, lf_x = ca.hessian(lf, x)
    terminal = ca.Function("terminal", [x, x_ref, P_N] + AL + HA + [p], [lf, _dense(lf_x), _dense(lf_xx)],
                           ["x", "x_ref", "P_N"] + AL_names + HA_names + ["p"], ["l_f", "l_f_x", "l_f_xx"])
    # the inequalities themselves (the multiplier updates and the violation reports)
    path_g = ca.Function("path_g", [x, u, p], [_dense(g_of(x, u))], ["x", "u", "p"], ["g"])
    terminal_h = ca.Function("terminal_h", [x, p], [_dense(h_of(x))], ["x", "p"], ["h"])
    dynamics = ca.Function("dynamics", [x, u, p], [f(x, u, p)], ["x", "u", "p"], ["xdot"])
    # the step's Jacobians without a cost expansion, with respect to the named parameters too (state
    # filters and online identification for any model: ddp_runtime/model_estimation.py)
    xs = F(x, u)
    step_jac = ca.Function("step_jac", [x, u, p, dt],
                           [xs, _dense(ca.jacobian(xs, x)), _dense(ca.jacobian(xs, u)), _dense(ca.jacobian(xs, p))],
                           ["x", "u", "p", "dt"], ["x_next", "F_x", "F_u", "F_p"])
    fns += [step, knot, knot_hess, knot_sq, knot_hess_sq, terminal, dynamics, step_jac, path_g, terminal_h]
    if spec.energy is not None:
        fns.append(ca.Function("energy", [x, p], [ca.reshape(spec.energy(x, p), 1, 1)], ["x", "p"], ["E"]))
    if spec.kinematics is not None:
        fns.append(ca.Function("kinematics", [x, p], [ca.densify(spec.kinematics(x, p))], ["x", "p"], ["points"]))

    # One forward-sweep step (eqs. 2.20 + 3.1 or 3.2): carried x; per knot xbar, ubar, k, K.
    xbar = ca.SX.sym("xbar", NX)
    ubar = ca.SX.sym("ubar", nu)
    kff = ca.SX.sym("k", nu)
    Kfb = ca.SX.sym("K", nu * NX)
    alpha = ca.SX.sym("alpha")
    ctrl = ubar + alpha * kff + ca.reshape(Kfb, nu, NX) @ (x - xbar)
    clamped = ca.fmin(ca.fmax(ctrl, u_min), u_max)
    fwd_in = [x, xbar, ubar, kff, Kfb, alpha, p, dt, x_ref, P, R, u_ref] + AL + [u_min, u_max] + GA
    fwd_names = ["x", "xbar", "ubar", "k", "K", "alpha", "p", "dt", "x_ref", "P", "R", "u_ref"] + AL_names + \
        ["u_min", "u_max"] + GA_names
    fwd_clamp = ca.Function("fwd_step", fwd_in,
                            [F(x, clamped), clamped,
                             l_stage(x, clamped, clamped)], fwd_names, ["x_next", "u", "l"])
    applied = squash(ctrl, u_min, u_max)
    fwd_sq = ca.Function("fwd_step_sq", fwd_in,
                         [F(x, applied), ctrl, applied,
                          l_stage(x, ctrl, applied)], fwd_names, ["x_next", "v", "u", "l"])
    fns += [fwd_clamp, fwd_sq]

    for N in horizons:
        fns += _horizon_functions(N, NX, nu, NP, ng, nh, knot, knot_sq, knot_hess, fwd_clamp, fwd_sq, terminal)
    return fns


def _horizon_functions(N, NX, nu, NP, ng, nh, knot, knot_sq, knot_hess, fwd_clamp, fwd_sq, terminal):
    X = ca.MX.sym("X", NX, N)
    U = ca.MX.sym("U", nu, N)
    p = ca.MX.sym("p", NP)
    dt = ca.MX.sym("dt")
    x_ref = ca.MX.sym("x_ref", NX)
    P = ca.MX.sym("P", NX, NX * N)
    R = ca.MX.sym("R", nu, nu)
    u_ref = ca.MX.sym("u_ref", nu)
    P_N = ca.MX.sym("P_N", NX, NX)
    LAM = ca.MX.sym("LAM", NX, N)
    x_min, x_max, rho = ca.MX.sym("x_min", NX), ca.MX.sym("x_max", NX), ca.MX.sym("rho")
    M_LO, M_HI = ca.MX.sym("MULT_LO", NX, N + 1), ca.MX.sym("MULT_HI", NX, N + 1)  # knots 0..N (N: terminal)
    u_min = ca.MX.sym("u_min", nu)
    u_max = ca.MX.sym("u_max", nu)
    M_G, g_on = ca.MX.sym("MULT_G", ng, N), ca.MX.sym("g_on", ng)  # the path inequalities' (knots 0..N-1)
    m_h, h_on = ca.MX.sym("mult_h", nh), ca.MX.sym("h_on", nh)
    rep = lambda e: ca.repmat(e, 1, N)  # noqa: E731

    out = []
    hm = knot.map(N)
    al = [rep(x_min), rep(x_max), M_LO[:, :N], M_HI[:, :N], rep(rho)]
    al_in, al_names = [x_min, x_max, M_LO, M_HI, rho], ["x_min", "x_max", "MULT_LO", "MULT_HI", "rho"]
    res = hm(X, U, rep(p), rep(dt), rep(x_ref), P, ca.repmat(R, 1, N), rep(u_ref), *al, M_G, rep(g_on))
    out.append(ca.Function(f"horizon_{N}", [X, U, p, dt, x_ref, P, R, u_ref] + al_in + [M_G, g_on], res,
                           ["X", "U", "p", "dt", "x_ref", "P", "R", "u_ref"] + al_names + ["MULT_G", "g_on"],
                           knot.name_out()))
    hm = knot_sq.map(N)
    res = hm(X, U, rep(p), rep(dt), rep(x_ref), P, ca.repmat(R, 1, N), rep(u_ref), *al, rep(u_min), rep(u_max),
             M_G, rep(g_on))
    out.append(ca.Function(f"horizon_sq_{N}", [X, U, p, dt, x_ref, P, R, u_ref] + al_in + [u_min, u_max, M_G, g_on],
                           res, ["X", "V", "p", "dt", "x_ref", "P", "R", "u_ref"] + al_names +
                           ["u_min", "u_max", "MULT_G", "g_on"], knot_sq.name_out()))
    hm = knot_hess.map(N)
    res = hm(X, U, rep(p), rep(dt), LAM)
    out.append(ca.Function(f"horizon_hess_{N}", [X, U, p, dt, LAM], res,
                           ["X", "U", "p", "dt", "LAM"], knot_hess.name_out()))

    x0 = ca.MX.sym("x0", NX)
    Xbar = ca.MX.sym("Xbar", NX, N + 1)
    kff = ca.MX.sym("k", nu, N)
    Kfb = ca.MX.sym("K", nu * NX, N)
    alpha = ca.MX.sym("alpha")
    ins = [x0, Xbar, U, kff, Kfb, alpha, p, dt, x_ref, P, R, u_ref] + al_in + [P_N, u_min, u_max, M_G, g_on, m_h, h_on]
    names = ["x0", "Xbar", "Ubar", "k", "K", "alpha", "p", "dt", "x_ref", "P", "R", "u_ref"] + al_names + \
        ["P_N", "u_min", "u_max", "MULT_G", "g_on", "mult_h", "h_on"]
    Rs = [ca.reshape(P, NX * NX, N)]  # per-knot P as columns of 16
    # fwd_* take P as (4,4); mapaccum needs one column per knot: wrap with a reshape.
    for fwd, tag in ((fwd_clamp, "rollout"), (fwd_sq, "rollout_sq")):
        xs = ca.MX.sym("x", NX)
        xb = ca.MX.sym("xb", NX)
        ub = ca.MX.sym("ub", nu)
        kk = ca.MX.sym("kk", nu)
        KK = ca.MX.sym("KK", nu * NX)
        a1 = ca.MX.sym("al")
        pp = ca.MX.sym("pp", NP)
        dd = ca.MX.sym("dd")
        xr = ca.MX.sym("xr", NX)
        Pc = ca.MX.sym("Pc", NX * NX)
        RR = ca.MX.sym("RR", nu * nu)
        ur = ca.MX.sym("ur", nu)
        xl, xh, ml, mh = (ca.MX.sym(n, NX) for n in ("xl", "xh", "ml", "mh"))
        rr = ca.MX.sym("rr")
        lo = ca.MX.sym("lo", nu)
        hi = ca.MX.sym("hi", nu)
        mg, gn = ca.MX.sym("mg", ng), ca.MX.sym("gn", ng)
        step_res = fwd(xs, xb, ub, kk, KK, a1, pp, dd, xr, ca.reshape(Pc, NX, NX), ca.reshape(RR, nu, nu), ur,
                       xl, xh, ml, mh, rr, lo, hi, mg, gn)
        col = ca.Function(f"{tag}_col", [xs, xb, ub, kk, KK, a1, pp, dd, xr, Pc, RR, ur, xl, xh, ml, mh, rr, lo, hi,
                                         mg, gn], step_res)
        acc = col.mapaccum(f"{tag}_acc_{N}", N)
        res = acc(x0, Xbar[:, :N], U, kff, Kfb, rep(alpha), rep(p), rep(dt), rep(x_ref), Rs[0],
                  rep(ca.reshape(R, nu * nu, 1)), rep(u_ref), *al, rep(u_min), rep(u_max), M_G, rep(g_on))
        Xn = ca.horzcat(x0, res[0])
        J = ca.sum2(res[-1]) + terminal(Xn[:, N], x_ref, P_N, x_min, x_max, M_LO[:, N], M_HI[:, N], rho, m_h, h_on, p)[0]
        if tag == "rollout":
            out.append(ca.Function(f"rollout_{N}", ins, [Xn, res[1], J], names, ["X", "U", "J"]))
        else:
            out.append(ca.Function(f"rollout_sq_{N}", ins, [Xn, res[1], res[2], J], names, ["X", "V", "U", "J"]))
    return out
