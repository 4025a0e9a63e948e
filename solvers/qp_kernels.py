"""The inner loops of ``qp_batched``, compiled: the Riccati sweep of a Newton step, its solve, the rollouts.

Every interior-point iteration of the batched solver walks each window step by step three to
five times (the factorisation, two or three solves, the rollouts of the line search), and a step
is a handful of products of matrices of two to four rows. As numpy calls over the batch each
costs microseconds of call overhead for nanoseconds of arithmetic, so the solver's time grew with
the window length, not with the work. These loops are compiled by numba (``cache=True``: the
machine code is kept in ``__pycache__`` for the next process) and run over the batch inside one
call; with numpy's error model, so that a zero pivot gives inf or NaN (a failed window, counted)
as numpy would, not Python's ZeroDivisionError. ``benchmark.py`` measures the batched grids and curves with them; the solver's results are
tested against DPP/CVXPY and IPOPT (tests/test_batched.py) and the rollout against the numpy
one of a general drift.

Shapes as in ``qp_batched`` (time leading): window steps n, batch B, states nx, inputs m,
``w = nx + m``. All arrays are float64 and C-contiguous; outputs are written in place.
"""

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


# --- the bounds |v| <= b of one group of entries v [n, B, d] (qp_batched._Box) ----------------------
# Entries without a bound have mask 0 (s = 1, z = 0) and take no part; per-window values are [B].


@njit(cache=True, error_model="numpy")
def box_linear(v, b, mask, s_up, s_lo, z_up, z_lo, target, corr_up, corr_lo, out):
    """The bounds' term of the Newton step's linear cost, with the slack residuals ``r+ = v + s+ - b``,
    ``r- = -v + s- - b``: ``(t - corr+ + z+ r+) / s+ - (t - corr- + z- r-) / s-``, ``t = target`` of the
    window where bounded. Writes ``out [n, B, d]``."""
    n, B, d = v.shape
    for j in range(n):
        for w in range(B):
            for i in range(d):
                k = mask[j, w, i]
                r_up = (v[j, w, i] + s_up[j, w, i] - b[j, w, i]) * k
                r_lo = (-v[j, w, i] + s_lo[j, w, i] - b[j, w, i]) * k
                t = target[w] * k
                out[j, w, i] = ((t - corr_up[j, w, i] + z_up[j, w, i] * r_up) / s_up[j, w, i]
                                - (t - corr_lo[j, w, i] + z_lo[j, w, i] * r_lo) / s_lo[j, w, i])


@njit(cache=True, error_model="numpy")
def box_directions(v, dv, b, mask, s_up, s_lo, z_up, z_lo, target, corr_up, corr_lo,
                   ds_up, ds_lo, dz_up, dz_lo, alpha):
    """Slack and multiplier steps for the primal step ``dv`` (``ds+ = -r+ - dv``, ``ds- = -r- + dv``,
    ``dz = (t - corr - s z - z ds) / s``), written into ``ds_up .. dz_lo``, and in ``alpha [B]`` the
    largest step of each window that keeps every slack and multiplier positive (inf: any)."""
    n, B, d = v.shape
    for w in range(B):
        alpha[w] = np.inf
    for j in range(n):
        for w in range(B):
            for i in range(d):
                k = mask[j, w, i]
                r_up = (v[j, w, i] + s_up[j, w, i] - b[j, w, i]) * k
                r_lo = (-v[j, w, i] + s_lo[j, w, i] - b[j, w, i]) * k
                t = target[w] * k
                a_up = (-r_up - dv[j, w, i]) * k
                a_lo = (-r_lo + dv[j, w, i]) * k
                c_up = (t - corr_up[j, w, i] - s_up[j, w, i] * z_up[j, w, i] - z_up[j, w, i] * a_up) / s_up[j, w, i] * k
                c_lo = (t - corr_lo[j, w, i] - s_lo[j, w, i] * z_lo[j, w, i] - z_lo[j, w, i] * a_lo) / s_lo[j, w, i] * k
                ds_up[j, w, i], ds_lo[j, w, i], dz_up[j, w, i], dz_lo[j, w, i] = a_up, a_lo, c_up, c_lo
                if a_up < 0.0:
                    alpha[w] = min(alpha[w], -s_up[j, w, i] / a_up)
                if a_lo < 0.0:
                    alpha[w] = min(alpha[w], -s_lo[j, w, i] / a_lo)
                if c_up < 0.0:
                    alpha[w] = min(alpha[w], -z_up[j, w, i] / c_up)
                if c_lo < 0.0:
                    alpha[w] = min(alpha[w], -z_lo[j, w, i] / c_lo)


@njit(cache=True, error_model="numpy")
def box_measures(v, b, mask, s_up, s_lo, z_up, z_lo, complementarity, primal):
    """Adds each window's sum of ``s z`` to ``complementarity [B]``; raises ``primal [B]`` to its
    largest slack residual."""
    n, B, d = v.shape
    for j in range(n):
        for w in range(B):
            for i in range(d):
                k = mask[j, w, i]
                complementarity[w] += (s_up[j, w, i] * z_up[j, w, i] + s_lo[j, w, i] * z_lo[j, w, i]) * k
                r_up = abs((v[j, w, i] + s_up[j, w, i] - b[j, w, i]) * k)
                r_lo = abs((-v[j, w, i] + s_lo[j, w, i] - b[j, w, i]) * k)
                primal[w] = max(primal[w], r_up, r_lo)


@njit(cache=True, error_model="numpy")
def box_complementarity_after(mask, s_up, s_lo, z_up, z_lo, ds_up, ds_lo, dz_up, dz_lo, alpha, out):
    """Adds each window's sum of ``s z`` after a step of length ``alpha [B]`` to ``out [B]``."""
    n, B, d = mask.shape
    for j in range(n):
        for w in range(B):
            a = alpha[w]
            for i in range(d):
                out[w] += ((s_up[j, w, i] + a * ds_up[j, w, i]) * (z_up[j, w, i] + a * dz_up[j, w, i])
                           + (s_lo[j, w, i] + a * ds_lo[j, w, i]) * (z_lo[j, w, i] + a * dz_lo[j, w, i])) * mask[j, w, i]


@njit(cache=True, error_model="numpy")
def box_advance(s_up, s_lo, z_up, z_lo, ds_up, ds_lo, dz_up, dz_lo, alpha):
    """The slacks and multipliers after a step of length ``alpha [B]``, in place."""
    n, B, d = s_up.shape
    for j in range(n):
        for w in range(B):
            a = alpha[w]
            for i in range(d):
                s_up[j, w, i] += a * ds_up[j, w, i]
                s_lo[j, w, i] += a * ds_lo[j, w, i]
                z_up[j, w, i] += a * dz_up[j, w, i]
                z_lo[j, w, i] += a * dz_lo[j, w, i]


@njit(cache=True, error_model="numpy")
def box_log_slacks(mask, s_up, s_lo, ds_up, ds_lo, alpha, out):
    """Adds each window's ``sum log s`` after a step of length ``alpha [B]`` to ``out [B]``."""
    n, B, d = mask.shape
    for j in range(n):
        for w in range(B):
            a = alpha[w]
            for i in range(d):
                if mask[j, w, i] != 0.0:
                    out[w] += (np.log(s_up[j, w, i] + a * ds_up[j, w, i])
                               + np.log(s_lo[j, w, i] + a * ds_lo[j, w, i])) * mask[j, w, i]


@njit(cache=True, error_model="numpy")
def box_log_slope(mask, s_up, s_lo, ds_up, ds_lo, out):
    """Adds each window's derivative of ``sum log s`` along the slack steps, ``sum ds / s``, to ``out [B]``."""
    n, B, d = mask.shape
    for j in range(n):
        for w in range(B):
            for i in range(d):
                out[w] += (ds_up[j, w, i] / s_up[j, w, i] + ds_lo[j, w, i] / s_lo[j, w, i]) * mask[j, w, i]


# --- window costs ----------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def window_cost(x, u, Q, R, xbar, P, p, out):
    """Each window's cost ``1/2 sum_{1<=j<n} e_j' Q_j e_j + 1/2 sum_j u_j' R_j u_j + 1/2 x_n' P x_n + p' x_n``
    (``e = x - xbar``; without the constant term of ``x_0``), written into ``out [B]``."""
    n, B, m = u.shape
    nx = x.shape[2]
    for w in range(B):
        total = 0.0
        for j in range(1, n):
            for i in range(nx):
                e_i = x[j, w, i] - xbar[j, w, i]
                s = 0.0
                for l in range(nx):
                    s += Q[j, w, i, l] * (x[j, w, l] - xbar[j, w, l])
                total += e_i * s
        for j in range(n):
            for a in range(m):
                s = 0.0
                for l in range(m):
                    s += R[j, w, a, l] * u[j, w, l]
                total += u[j, w, a] * s
        end = 0.0
        for i in range(nx):
            s = 0.0
            for l in range(nx):
                s += P[w, i, l] * x[n, w, l]
            end += x[n, w, i] * (0.5 * s + p[w, i])
        out[w] = 0.5 * total + end


@njit(cache=True, error_model="numpy")
def window_gradients(x, u, Q, R, xbar, P, p, q, r):
    """The cost's gradient in the states, ``q [n+1, B, nx]`` (``q_j = Q_j (x_j - xbar_j)`` for
    ``1 <= j < n``, ``q_n = P x_n + p``, row 0 zero), and in the inputs, ``r = R u [n, B, m]``."""
    n, B, m = u.shape
    nx = x.shape[2]
    for w in range(B):
        for i in range(nx):
            q[0, w, i] = 0.0
        for j in range(1, n):
            for i in range(nx):
                s = 0.0
                for l in range(nx):
                    s += Q[j, w, i, l] * (x[j, w, l] - xbar[j, w, l])
                q[j, w, i] = s
        for i in range(nx):
            s = p[w, i]
            for l in range(nx):
                s += P[w, i, l] * x[n, w, l]
            q[n, w, i] = s
        for j in range(n):
            for a in range(m):
                s = 0.0
                for l in range(m):
                    s += R[j, w, a, l] * u[j, w, l]
                r[j, w, a] = s


@njit(cache=True, error_model="numpy")
def window_dot(a, b, start, out):
    """Writes each window's ``sum_{j >= start} a_j . b_j`` of ``a, b [n, B, d]`` into ``out [B]``."""
    n, B, d = a.shape
    for w in range(B):
        s = 0.0
        for j in range(start, n):
            for i in range(d):
                s += a[j, w, i] * b[j, w, i]
        out[w] = s
