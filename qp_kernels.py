"""The inner loops of ``qp_batched``, compiled: the Riccati sweep of a Newton step, its solve, the rollouts.

Every interior-point iteration of the batched solver walks each window step by step three to
five times (the factorisation, two or three solves, the rollouts of the line search), and a step
is a handful of products of matrices of two to four rows. As numpy calls over the batch each
costs microseconds of call overhead for nanoseconds of arithmetic, so the solver's time grew with
the window length, not with the work. These loops are compiled by numba (``cache=True``: the
machine code is kept in ``__pycache__`` for the next process) and run over the batch inside one
call. ``benchmark.py`` measures the batched grids and curves with them; the solver's results are
tested against DPP/CVXPY and IPOPT (tests/test_batched.py) and the rollout against the numpy
one of a general drift.

Shapes as in ``qp_batched`` (time leading): window steps n, batch B, states nx, inputs m,
``w = nx + m``. All arrays are float64 and C-contiguous; outputs are written in place.
"""

import numpy as np
from numba import njit


@njit(cache=True)
def _invert(H, out, work):
    """``out = H^-1`` for a small ``H [m, m]`` by Gauss-Jordan elimination with partial pivoting
    (``work [m, m]`` is overwritten)."""
    m = H.shape[0]
    for i in range(m):
        for c in range(m):
            work[i, c] = H[i, c]
            out[i, c] = 1.0 if i == c else 0.0
    for col in range(m):
        pivot, best = col, abs(work[col, col])
        for i in range(col + 1, m):
            if abs(work[i, col]) > best:
                pivot, best = i, abs(work[i, col])
        if pivot != col:
            for c in range(m):
                work[col, c], work[pivot, c] = work[pivot, c], work[col, c]
                out[col, c], out[pivot, c] = out[pivot, c], out[col, c]
        d = work[col, col]
        for c in range(m):
            work[col, c] /= d
            out[col, c] /= d
        for i in range(m):
            f = work[i, col]
            if i != col and f != 0.0:
                for c in range(m):
                    work[i, c] -= f * work[col, c]
                    out[i, c] -= f * out[col, c]


@njit(cache=True)
def factor(AB, R, Q, P_end, Hinv, K, Acl):
    """Backward Riccati sweep of every window: ``H_j^-1``, ``K_j = H_j^-1 Bd_j' P_{j+1} Ad_j`` and
    ``Acl_j = Ad_j - Bd_j K_j``.

    ``AB [n, B, nx, w]``: ``[Ad Bd]`` of every step; ``R [n, B, m, m]``, ``Q [n-1, B, nx, nx]``
    (of ``x_1..x_{n-1}``) and ``P_end [B, nx, nx]`` the quadratic terms, barrier Hessians included.
    With ``M = [Ad Bd]' P [Ad Bd]``: ``H = R + M_uu``, ``P_j = Q_j + M_xx - M_xu K_j``. Writes
    ``Hinv [n, B, m, m]``, ``K [n, B, m, nx]``, ``Acl [n, B, nx, nx]``.
    """
    n, B, nx, w = AB.shape
    m = w - nx
    P = np.empty((nx, nx))
    PG = np.empty((nx, w))
    M = np.empty((w, w))
    H = np.empty((m, m))
    Hi = np.empty((m, m))
    work = np.empty((m, m))
    for b in range(B):
        for i in range(nx):
            for c in range(nx):
                P[i, c] = P_end[b, i, c]
        for j in range(n - 1, -1, -1):
            G = AB[j, b]
            for i in range(nx):
                for c in range(w):
                    s = 0.0
                    for l in range(nx):
                        s += P[i, l] * G[l, c]
                    PG[i, c] = s
            for a in range(w):
                for c in range(w):
                    s = 0.0
                    for l in range(nx):
                        s += G[l, a] * PG[l, c]
                    M[a, c] = s
            for a in range(m):
                for c in range(m):
                    H[a, c] = R[j, b, a, c] + M[nx + a, nx + c]
            _invert(H, Hi, work)
            for a in range(m):
                for c in range(m):
                    Hinv[j, b, a, c] = Hi[a, c]
                for c in range(nx):
                    s = 0.0
                    for l in range(m):
                        s += Hi[a, l] * M[nx + l, c]
                    K[j, b, a, c] = s
            for i in range(nx):
                for c in range(nx):
                    s = G[i, c]
                    for l in range(m):
                        s -= G[i, nx + l] * K[j, b, l, c]
                    Acl[j, b, i, c] = s
            if j > 0:
                for i in range(nx):
                    for c in range(nx):
                        s = Q[j - 1, b, i, c] + M[i, c]
                        for l in range(m):
                            s -= M[i, nx + l] * K[j, b, l, c]
                        P[i, c] = s


@njit(cache=True)
def solve(Hinv, K, Acl, Bd, q, r, dx, du):
    """The Newton step of every window for linear terms ``q [n+1, B, nx]`` (``q[0]`` unused) and
    ``r [n, B, m]``, with the factors of :func:`factor`.

    Backward: the value function's affine term ``p_n = q_n``, ``p_j = q_j - K_j' r_j + Acl_j'
    p_{j+1}`` and the feedforward ``kff_j = H_j^-1 (r_j + Bd_j' p_{j+1})``; forward from
    ``dx_0 = 0``: ``du_j = -K_j dx_j - kff_j``, ``dx_{j+1} = Acl_j dx_j - Bd_j kff_j``. Writes
    ``dx [n+1, B, nx]``, ``du [n, B, m]``.
    """
    n, B, m, nx = K.shape
    p = np.empty(nx)
    p_next = np.empty(nx)
    v = np.empty(m)
    kff = np.empty((n, m))
    for b in range(B):
        for i in range(nx):
            p[i] = q[n, b, i]
        for j in range(n - 1, -1, -1):
            for a in range(m):
                s = r[j, b, a]
                for l in range(nx):
                    s += Bd[j, b, l, a] * p[l]
                v[a] = s
            for a in range(m):
                s = 0.0
                for l in range(m):
                    s += Hinv[j, b, a, l] * v[l]
                kff[j, a] = s
            if j > 0:
                for i in range(nx):
                    s = q[j, b, i]
                    for a in range(m):
                        s -= K[j, b, a, i] * r[j, b, a]
                    for l in range(nx):
                        s += Acl[j, b, l, i] * p[l]
                    p_next[i] = s
                for i in range(nx):
                    p[i] = p_next[i]
        for i in range(nx):
            dx[0, b, i] = 0.0
        for j in range(n):
            for a in range(m):
                s = -kff[j, a]
                for c in range(nx):
                    s -= K[j, b, a, c] * dx[j, b, c]
                du[j, b, a] = s
            for i in range(nx):
                s = 0.0
                for c in range(nx):
                    s += Acl[j, b, i, c] * dx[j, b, c]
                for a in range(m):
                    s -= Bd[j, b, i, a] * kff[j, a]
                dx[j + 1, b, i] = s


@njit(cache=True)
def rollout(Ad, Bd, c, x0, u, g, source, mask, x):
    """States of the inputs ``u [n, B, m]`` from ``x0 [B, nx]``: ``x_{j+1} = Ad_j x_j + Bd_j u_j + c_j
    + g_j phi(x_j)`` with the sine drift ``phi(x)_i = mask_i sin(x_{source_i})`` (gains ``g [n, B]``;
    ``mask`` all zero: linear dynamics). Writes ``x [n+1, B, nx]``."""
    n, B, nx, m = Bd.shape
    for b in range(B):
        for i in range(nx):
            x[0, b, i] = x0[b, i]
        for j in range(n):
            for i in range(nx):
                s = c[j, b, i]
                for l in range(nx):
                    s += Ad[j, b, i, l] * x[j, b, l]
                for a in range(m):
                    s += Bd[j, b, i, a] * u[j, b, a]
                if mask[i] != 0.0:
                    s += g[j, b] * mask[i] * np.sin(x[j, b, source[i]])
                x[j + 1, b, i] = s
