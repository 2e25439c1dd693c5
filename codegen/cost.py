"""Stage and terminal costs of section 4.3.2, weights and target as runtime inputs.

    l(x, u)  = e' P e + (u - u_ref)' R (u - u_ref)
    l_f(x)   = e' P_N e

(u_ref: the control reference, a runtime input; zero gives the paper's u' R u bit for bit, since
u - 0 = u exactly in floating point),

with the error e = x - x* (the paper's quadratic form, ``CostForm.QUADRATIC``), or, for a model of
``CostForm.PERIODIC``, the error of every angle state i replaced by its chord on the unit circle,

    e_i = 2 sin((x_i - x*_i) / 2),   so that   P_ii e_i^2 = 2 P_ii (1 - cos(x_i - x*_i)),

which agrees with the quadratic form to second order at the target (same gradient 0 and Hessian
2 P_ii there) and is 2 pi periodic in each angle for a diagonal P: a whole turn costs nothing, so
a plan heads for the nearest upright instead of unwinding turns. Far from the target its Hessian
2 P_ii cos(x_i - x*_i) is indefinite (|x_i - x*_i| > pi / 2): the solver's regularization (2.19)
handles it as it handles the dynamics' second-order terms.

State bounds x_min <= x <= x_max (per state; +-inf: none) enter every stage and the terminal cost
as the augmented-Lagrangian (Powell-Hestenes-Rockafellar) term of the inequalities
g = (x_min - x, x - x_max) <= 0 with multipliers y = (y_lo, y_hi) >= 0 and penalty rho > 0,

    phi(x; y, rho) = sum_j (max(0, y_j + rho g_j)^2 - y_j^2) / (2 rho),

whose gradient (max(0, y + rho g)) g_x is the multiplier estimate's (ddp_runtime/constrained.py
updates y between solves). An infinite bound and y = 0 give exactly 0 (value and derivatives), so
a problem without state bounds computes what it computed before, bit for bit.

A model's own inequalities c <= 0 (path_g(x, u, p) at every knot, terminal_h(x, p) at knot N;
codegen.spec) enter the same way, each with its multiplier and a switch on_j in {0, 1}:
sum_j on_j (max(0, y_j + rho c_j)^2 - y_j^2) / (2 rho); on_j = 0 (or no constraint) adds exactly 0.

P, R, P_N enter as dense matrices, x_ref and u_ref as vectors (column-major), so a time-varying P^i (remark under 4.3.2) is a
per-knot input of the horizon-wide functions.
"""
from __future__ import annotations

import casadi as ca


def state_error(x, x_ref, periodic: tuple | None = None):
    """e (nx,): x - x_ref; with ``periodic`` (nx booleans: the angle states of a PERIODIC model),
    those entries are the chords 2 sin((x_i - x_ref_i) / 2)."""
    dx = x - x_ref
    if periodic is None or not any(periodic):
        return dx
    return ca.vertcat(*[2 * ca.sin(dx[i] / 2) if a else dx[i] for i, a in enumerate(periodic)])


def stage_cost(x, u, x_ref, P, R, u_ref, periodic: tuple | None = None):
    dx = state_error(x, x_ref, periodic)
    du = u - u_ref
    return ca.dot(dx, P @ dx) + ca.dot(du, R @ du)


def terminal_cost(x, x_ref, P_N, periodic: tuple | None = None):
    dx = state_error(x, x_ref, periodic)
    return ca.dot(dx, P_N @ dx)


def state_bound_penalty(x, x_min, x_max, y_lo, y_hi, rho):
    """The augmented-Lagrangian term of x_min <= x <= x_max (see the module docstring); (nx,) each,
    rho a scalar > 0."""
    a_lo = ca.fmax(0, y_lo + rho * (x_min - x))
    a_hi = ca.fmax(0, y_hi + rho * (x - x_max))
    return (ca.sumsqr(a_lo) - ca.sumsqr(y_lo) + ca.sumsqr(a_hi) - ca.sumsqr(y_hi)) / (2 * rho)


def inequality_penalty(c, y, on, rho):
    """The augmented-Lagrangian term of c <= 0 (n,), multipliers y (n,) >= 0, switches on (n,) in
    {0, 1}, penalty rho > 0 (see the module docstring); 0 for n = 0."""
    if c.numel() == 0:
        return ca.SX(0)
    a = on * ca.fmax(0, y + rho * c)
    return (ca.sumsqr(a) - ca.sumsqr(on * y)) / (2 * rho)
