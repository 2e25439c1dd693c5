"""The linear-quadratic problem as one QP (the known answers of tests/test_constrained.py and
tests/test_path_constraints.py): x^{i+1} = A x^i + B u^i + c from x^0 = x0, cost
sum_{i=1}^{N-1} (x^i - x_ref)'P(x^i - x_ref) + (x^N - x_ref)'P_N(x^N - x_ref) + sum_{i<N} u^i'R u^i
(x^0's term is a constant), over z = (x^1..x^N, u^0..u^{N-1})."""
from __future__ import annotations

import numpy as np


def lq_blocks(A, B, c, x0, N, P, R, P_N, x_ref):
    """(H, g, C, d): min 1/2 z'Hz + g'z subject to C z = d (the dynamics)."""
    nx, nu = B.shape
    nX, nU = N * nx, N * nu
    n = nX + nU
    H, g = np.zeros((n, n)), np.zeros(n)
    for i in range(N):
        W = P_N if i == N - 1 else P
        sl = slice(i * nx, (i + 1) * nx)
        H[sl, sl] += 2 * W
        g[sl] += -2 * W @ x_ref
        su = slice(nX + i * nu, nX + (i + 1) * nu)
        H[su, su] += 2 * R
    C, d = np.zeros((nX, n)), np.zeros(nX)
    for i in range(N):
        rows = slice(i * nx, (i + 1) * nx)
        C[rows, i * nx:(i + 1) * nx] = np.eye(nx)
        C[rows, nX + i * nu:nX + (i + 1) * nu] = -B
        if i > 0:
            C[rows, (i - 1) * nx:i * nx] = -A
            d[rows] = c
        else:
            d[rows] = A @ x0 + c
    return H, g, C, d
