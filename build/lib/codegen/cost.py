"""Quadratic stage and terminal costs of section 4.3.2, weights and target as runtime inputs.

    l(x, u)  = (x - x*)' P (x - x*) + u' R u
    l_f(x)   = (x - x*)' P_N (x - x*)

P, R, P_N enter as dense matrices (column-major), so a time-varying P^i (remark under 4.3.2) is a
per-knot input of the horizon-wide functions.
"""
from __future__ import annotations

import casadi as ca


def stage_cost(x, u, x_ref, P, R):
    dx = x - x_ref
    return ca.dot(dx, P @ dx) + ca.dot(u, R @ u)


def terminal_cost(x, x_ref, P_N):
    dx = x - x_ref
    return ca.dot(dx, P_N @ dx)
