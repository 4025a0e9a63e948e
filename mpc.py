"""Online MPC on the LTV tracking problem: the exact Riccati solver, the backends' registry, OPT, regret.

Each solve of online MPC with horizon k, at step t with state x_t, is the finite-horizon problem
over ``n = min(t + k, T) - t`` steps with predicted data (the named fields of ``ltv_system``),
for n_x states and m inputs of any dimension::

    min  sum_{j<n} (x_j - xbar_j)' Q_j (x_j - xbar_j) + u_j' R_j u_j + (x_n - xbarf)' Qf (x_n - xbarf)
    s.t. x_{j+1} = Ad_j x_j + Bd_j u_j + c_j,   x_0 = x_t,

where ``Qf, xbarf`` are the terminal entries of the last predicted step (the paper's "myopic"
terminal cost: a predicted stage-cost matrix; :func:`terminal_values` also gives none, an LQR
cost and the true cost-to-go). Its first input is applied to the TRUE dynamics.

Backend "riccati" (default). The problem is an unconstrained strictly convex LQ problem, so its
minimiser is affine in the state, ``u_0 = -K x_t - kff``, from the backward recursion with the
value function ``V_j(x) = x' P_j x + 2 p_j' x + const``::

    P_n = Qf,                    p_n = -Qf xbarf
    H   = R_j + Bd' P Bd,        g   = P c_j + p            (P, p of step j + 1)
    K   = H^{-1} Bd' P Ad,       kff = H^{-1} Bd' g
    P_j = Q_j + Ad' P (Ad - Bd K),
    p_j = -Q_j xbar_j + (Ad - Bd K)' g                      (the affine terms: reference, disturbance)

The gains depend on the predicted data only, never on the state, and all predicted data of an
episode is known before it runs. So the gains of all T solves of all episodes in a batch come from
one backward sweep of k steps vectorised over (batch, solve); then the true dynamics are rolled out.

The other backends are solver modules of a registry (:data:`SOLVERS`): "cvxpy", every solve
written and solved in CVXPY, the independent slow path; "dpp", the same problem compiled once per
horizon (CVXPY parameters) and re-solved (both ``solvers/qp_cvxpy.py``); "batched", the interior
point of ``solvers/qp_batched.py``. They also take box constraints on the inputs and states (the
constrained LTV system). Adding a backend is one module and one line of the registry.

OPT (clairvoyant) is the full-horizon recursion with the true data; its gains give the
clairvoyant optimal action from any state, which defines the paper's per-step error.

For two states and two inputs the recursion runs on the entries of the 2x2 matrices (about 10x
faster than numpy's batched products of tiny matrices; :func:`riccati_step` chooses it), otherwise
on batched matrices.

Shapes (n states, m inputs): predicted windows, fields ``[..., T, k, ...]``
(``ltv_system.Predictions``); gains ``K [..., T, m, n]``, ``kff [..., T, m]``; trajectories
``x [..., T+1, n]``, ``u [..., T, m]``.
"""

import contextlib
import ctypes
import importlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import ltv_system
from ltv_system import discretize

# The backends other than "riccati" (this module's own), each a function of a solver module that rolls out
# every episode given the terminal values: rollout(system, predictions, terminal, u_max, x_max, progress)
# -> x, u, inaccurate solves, failed solves. Imported when first used (numba compiles qp_batched, 0.5 s).
SOLVERS = {
    "cvxpy": "solvers.qp_cvxpy:rollout",  # every window built anew in CVXPY: the reference
    "dpp": "solvers.qp_cvxpy:rollout_compiled",  # one CVXPY problem per horizon, compiled once
    "batched": "solvers.qp_batched:rollout",  # the windows of all episodes at a step by one interior point
}
BACKENDS = ("riccati",) + tuple(SOLVERS)
TERMINAL_COSTS = ("myopic", "zero", "dare", "oracle")
DIVERGENCE_FACTOR = 1e6  # an episode whose cost exceeds this multiple of OPT's is diverged (diverged)
OPT_TOLERANCE = 1e-6  # an episode cheaper than OPT by more than this times (1 + |cost(OPT)|) makes OPT suspect
ENTRY_PATH_2X2 = True  # riccati_step runs on 2x2 entries for n = m = 2 (benchmark.py times it against the general path)


@dataclass(frozen=True)
class Opt:
    """The clairvoyant controller: gains of the full-horizon problem and its trajectory."""

    K: np.ndarray  # [T, m, n]
    kff: np.ndarray  # [T, m]
    P: np.ndarray  # [T+1, n, n] true cost-to-go V_t(x) = x' P_t x + 2 p_t' x + const
    p: np.ndarray  # [T+1, n]
    x: np.ndarray  # [T+1, n]
    u: np.ndarray  # [T, m]
    cost: float
    status: str = "optimal"  # solver status of a constrained OPT (NaN trajectory and cost if it failed)


@dataclass(frozen=True)
class Rollout:
    """Closed-loop trajectories of a batch of online episodes."""

    x: np.ndarray  # [..., T+1, n] true states
    u: np.ndarray  # [..., T, m] applied inputs
    terminal_published: np.ndarray  # [...] predicted terminal cost of the last solve (published accounting)
    inaccurate_solves: np.ndarray = 0  # [...] solves the solver reported optimal_inaccurate (CVXPY backends)
    failed_solves: np.ndarray = 0  # [...] solves with no solution (infeasible, solver error): u = 0 applied


# 2x2 algebra on entries (the fast path of riccati_step). A matrix is the tuple of its entries
# (m00, m01, m10, m11), a vector the tuple (v0, v1), each entry an array over the batch (or a
# scalar). numpy's batched matmul spends about 25 ns per 2x2 product; elementwise operations on
# contiguous entry arrays are ~10x faster.


def mat_mul(X, Y):
    a, b, c, d = X
    e, f, g, h = Y
    return (a * e + b * g, a * f + b * h, c * e + d * g, c * f + d * h)


def mat_vec(X, v):
    return (X[0] * v[0] + X[1] * v[1], X[2] * v[0] + X[3] * v[1])


def mat_t(X):
    return (X[0], X[2], X[1], X[3])


def mat_add(X, Y):
    return (X[0] + Y[0], X[1] + Y[1], X[2] + Y[2], X[3] + Y[3])


def mat_sub(X, Y):
    return (X[0] - Y[0], X[1] - Y[1], X[2] - Y[2], X[3] - Y[3])


def vec_add(x, y):
    return (x[0] + y[0], x[1] + y[1])


def vec_sub(x, y):
    return (x[0] - y[0], x[1] - y[1])


def mat_inv(X):
    a, b, c, d = X
    det = a * d - b * c
    return (d / det, -b / det, -c / det, a / det)


def mat_entries(M):
    """Entries of matrices ``[..., 2, 2]`` as a tuple of views."""
    return (M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1])


def entry_major(shape):
    """A zero array of ``shape`` whose memory holds each entry of the last two axes contiguously.

    The returned ``[..., r, c]`` array is a view of an ``[r, c, ...]`` block: the entry views of
    :func:`mat_entries` are then contiguous, which the entry algebra needs to be fast.
    """
    lead, tail = shape[:-2], shape[-2:]
    return np.moveaxis(np.zeros(tail + lead), (0, 1), (-2, -1))


def mat_stack(entries):
    """Matrices ``[..., 2, 2]`` from their entry tuple (entry-major memory, :func:`entry_major`)."""
    M = entry_major(np.broadcast_shapes(*(np.shape(e) for e in entries)) + (2, 2))
    M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1] = entries
    return M


def _riccati_step_2x2(P, p, Q, R, xbar, Ad, Bd, c, out=None, gains=True):
    """:func:`riccati_step` on the entries of 2x2 matrices (n = m = 2)."""
    P, Q, R, Ad, Bd = (mat_entries(M) for M in (P, Q, R, Ad, Bd))
    p, xbar, c = ((v[..., 0], v[..., 1]) for v in (p, xbar, c))
    BtP = mat_mul(mat_t(Bd), P)
    H_inv = mat_inv(mat_add(R, mat_mul(BtP, Bd)))
    g = vec_add(mat_vec(P, c), p)
    K = mat_mul(H_inv, mat_mul(BtP, Ad))
    kff = mat_vec(H_inv, mat_vec(mat_t(Bd), g))
    Acl = mat_sub(Ad, mat_mul(Bd, K))
    P_new = mat_add(Q, mat_mul(mat_mul(mat_t(Ad), P), Acl))
    off_diagonal = 0.5 * (P_new[1] + P_new[2])  # keep P symmetric against round-off
    P_new = (P_new[0], off_diagonal, off_diagonal, P_new[3])
    p_new = vec_sub(mat_vec(mat_t(Acl), g), mat_vec(Q, xbar))
    if out is None:
        out = entry_major(np.shape(P_new[0]) + (2, 2)), np.moveaxis(np.empty((2,) + np.shape(p_new[0])), 0, -1)
    out[0][..., 0, 0], out[0][..., 0, 1], out[0][..., 1, 0], out[0][..., 1, 1] = P_new
    out[1][..., 0], out[1][..., 1] = p_new
    if not gains:
        return None, None, out[0], out[1]
    return mat_stack(K), _vec_stack(kff), out[0], out[1]


def _vec_stack(entries):
    v = np.moveaxis(np.empty((2,) + np.shape(entries[0])), 0, -1)
    v[..., 0], v[..., 1] = entries
    return v


def _t(M):
    return np.swapaxes(M, -1, -2)


def _mv(M, v):
    return (M @ v[..., None])[..., 0]


def riccati_step(P, p, Q, R, xbar, Ad, Bd, c, out=None, gains=True):
    """One backward step of the affine Riccati recursion (module docstring), batched over leading axes.

    ``P [..., n, n], p [..., n]`` describe the value function of step j + 1; ``Q [..., n, n]``,
    ``R [..., m, m]``, ``xbar [..., n]``, ``Ad [..., n, n]``, ``Bd [..., n, m]``, ``c [..., n]`` the
    stage. Returns ``K [..., m, n], kff [..., m], P_j, p_j``; ``P_j, p_j`` are written into the
    arrays ``out`` if given (which may be ``P`` and ``p`` themselves), and with ``gains`` False the
    2x2 path returns None for ``K, kff`` (a sweep needs them at its first step only).
    """
    if ENTRY_PATH_2X2 and Bd.shape[-2:] == (2, 2):
        return _riccati_step_2x2(P, p, Q, R, xbar, Ad, Bd, c, out, gains)
    BtP = _t(Bd) @ P
    H = R + BtP @ Bd
    g = _mv(P, c) + p
    K = np.linalg.solve(H, BtP @ Ad)
    kff = np.linalg.solve(H, _mv(_t(Bd), g)[..., None])[..., 0]
    Acl = Ad - Bd @ K
    P_new = Q + _t(Ad) @ P @ Acl
    P_new = 0.5 * (P_new + _t(P_new))  # keep P symmetric against round-off
    p_new = _mv(_t(Acl), g) - _mv(Q, xbar)
    if out is not None:
        out[0][...], out[1][...] = P_new, p_new
        P_new, p_new = out
    return K, kff, P_new, p_new


def window_gains(predictions, variant, terminal_cost="myopic", opt=None, hessians=False):
    """First-input gains of every solve, ``K [..., T, m, n]`` and ``kff [..., T, m]``.

    With ``hessians`` also ``H [..., T, m, m]``, the Hessian of each window's cost in its first
    input, ``R_0 + Bd_0' P_1 Bd_0`` (the gains solve ``H K = Bd_0' P_1 Ad_0``).

    ``terminal_cost``, ``opt``: the terminal value function of every solve (:func:`terminal_values`;
    the published one is "myopic"). The solves are taken a block at a time
    (``ltv_system.Predictions.blocks``: memory bounded by the block, not by T * k), and in a block
    one backward sweep over the window offset j = k-1..0 is vectorised over the batch and the
    block's solves (at most ``ltv_system.SWEEP_PAIRS`` episode-solves a block, so that the sweep's
    arrays stay in the cache). At offset j only the solves t < T - j are inside their window (``j < n_t``):
    the block's first ones. The solves with ``n_t = j + 1`` start their recursion there from the
    terminal value: every solve t <= T - k at j = k - 1, and the one solve t = T - 1 - j at each
    smaller j.
    """
    T, k, n, m = predictions.T, predictions.k, predictions.layout.n, predictions.layout.m
    K = np.zeros(predictions.batch_shape + (T, m, n))
    kff = np.zeros(predictions.batch_shape + (T, m))
    H = np.zeros(predictions.batch_shape + (T, m, m)) if hessians else None
    for block in predictions.blocks(max_pairs=ltv_system.SWEEP_PAIRS):
        P_end, p_end = terminal_values(block, variant, terminal_cost, opt)
        size = block.t1 - block.t0
        P_end = np.broadcast_to(P_end, block.batch_shape + (size, n, n))
        p_end = np.broadcast_to(p_end, block.batch_shape + (size, n))
        P = entry_major(block.batch_shape + (size, n, n))  # the 2x2 entry algebra reads contiguous entries
        p = np.moveaxis(np.zeros((n,) + block.batch_shape + (size,)), 0, -1)
        for j in range(k - 1, -1, -1):
            active = block.active(j)
            if active == 0:
                continue
            if j == k - 1:
                starting = slice(0, active)
            elif block.t0 <= T - 1 - j < block.t1:
                starting = slice(active - 1, active)
            else:  # the solve that starts at this offset is in a later block
                starting = slice(0, 0)
            P[..., starting, :, :], p[..., starting, :] = P_end[..., starting, :, :], p_end[..., starting, :]
            d = block.offset(j)
            Ad, Bd, c = discretize(d["A"], d["B"], d["w"], variant)
            if hessians and j == 0:  # P is the value of offset 1 until the step below overwrites it
                H[..., block.t0: block.t1, :, :] = d["R"] + _t(Bd) @ np.asarray(P[..., :active, :, :]) @ Bd
            K_j, kff_j, _, _ = riccati_step(P[..., :active, :, :], p[..., :active, :], d["Q"], d["R"], d["xbar"], Ad,
                                            Bd, c, out=(P[..., :active, :, :], p[..., :active, :]), gains=j == 0)
        K[..., block.t0: block.t1, :, :], kff[..., block.t0: block.t1, :] = K_j, kff_j
    return (K, kff, H) if hessians else (K, kff)


def terminal_values(predictions, variant, terminal_cost="myopic", opt=None):
    """The terminal value function ``(P [..., s, n, n], p [..., s, n])`` of every solve s.

    ``predictions``: ``ltv_system.Predictions`` (all T solves) or one of its blocks (its solves).

    - "myopic" (published): the predicted terminal entries of the last predicted step,
      ``P = Qf``, ``p = -Qf xbarf``;
    - "zero": no terminal cost;
    - "dare": the infinite-horizon LQR cost of the predicted system frozen at the window's last
      step (``Ad, Bd, R`` of that step, state cost ``Qf``), centred on ``xbarf``:
      ``P = solve_discrete_are(Ad, Bd, Qf, R)``, ``p = -P xbarf``;
    - "oracle": the true cost-to-go at step ``t + n_t`` from OPT's full-horizon backward pass, with
      its affine term (``opt`` required). With no prediction error MPC then equals OPT for every k.
    """
    if terminal_cost not in TERMINAL_COSTS:
        raise ValueError(f"terminal_cost must be one of {TERMINAL_COSTS}, got {terminal_cost!r}")
    T, k = predictions.T, predictions.k
    if terminal_cost == "oracle":
        if opt is None:
            raise ValueError("terminal_cost 'oracle' needs opt, the true full-horizon solution")
        end = predictions.solves + ltv_system.window_lengths(T, k)[predictions.solves]
        return opt.P[end], opt.p[end]
    d = predictions.last_step()
    if terminal_cost == "myopic":
        return d["Qf"], -(d["Qf"] @ d["xbarf"][..., None])[..., 0]
    if terminal_cost == "zero":
        return np.zeros_like(d["Qf"]), np.zeros_like(d["xbarf"])
    from scipy.linalg import solve_discrete_are

    Ad, Bd, _ = discretize(d["A"], d["B"], d["w"], variant)
    # One solve per distinct (Ad, Bd, Qf, R): time-invariant data, or errors on w only, need one.
    lead = d["Qf"].shape[:-2]
    data = np.concatenate([M.reshape(lead + (-1,)) for M in (Ad, Bd, d["Qf"], d["R"])], axis=-1)
    distinct, inverse = np.unique(data.reshape(-1, data.shape[-1]), axis=0, return_inverse=True)
    P = np.empty((distinct.shape[0],) + d["Qf"].shape[-2:])
    with one_blas_thread():
        for i, index in enumerate(np.unique(inverse.ravel(), return_index=True)[1]):
            flat = np.unravel_index(index, lead)
            P[i] = solve_discrete_are(Ad[flat], Bd[flat], d["Qf"][flat], d["R"][flat])
    P = P[inverse.ravel()].reshape(d["Qf"].shape)
    return P, -(P @ d["xbarf"][..., None])[..., 0]


@contextlib.contextmanager
def one_blas_thread():
    """Run the block with scipy's bundled OpenBLAS in one thread, its previous count restored after.

    A DARE of 2x2 matrices makes a dozen LAPACK calls of microseconds each, and OpenBLAS wakes its
    other threads for some of them (the triangular solves): with them the DARE terminal cost took
    most of its study's time, many times more beside busy processes (docs/speed.md). One thread
    computes the same bits (tested): the matrices are far too small for OpenBLAS to split. With a
    scipy built on another BLAS (no bundled OpenBLAS found) nothing changes.
    """
    import scipy  # only where a DARE is solved

    library = sorted((Path(scipy.__file__).parent.parent / "scipy.libs").glob("libscipy_openblas*.so*"))
    if not library:
        yield
        return
    openblas = ctypes.CDLL(str(library[0]))  # the instance scipy loaded: the same file
    previous = openblas.scipy_openblas_get_num_threads()
    openblas.scipy_openblas_set_num_threads(1)
    try:
        yield
    finally:
        openblas.scipy_openblas_set_num_threads(previous)


# solve_opt with bounds: the episode as one program, solve_episode(system, u_max, x_max) -> x, u, status
OPT_SOLVERS = {"cvxpy": "solvers.qp_cvxpy:solve_episode",  # CVXPY (Clarabel)
               "batched": "solvers.qp_batched:solve_episode"}  # qp_batched's interior point


def solver_function(path):
    """The function of a solver module named by ``module:function`` (:data:`SOLVERS`, :data:`OPT_SOLVERS`)."""
    module, _, function = path.partition(":")
    return getattr(importlib.import_module(module), function)


def solve_opt(system, u_max=np.inf, x_max=np.inf, solver="cvxpy"):
    """OPT: the full-horizon problem with the true data, rolled out on the true dynamics.

    Unconstrained: the Riccati recursion, whose gains give the clairvoyant input from any state.
    With finite bounds ``|u| <= u_max`` or ``|x| <= x_max``: one solve of the whole episode by
    ``solver`` (:data:`OPT_SOLVERS`; its gains are then None, and the paper's per-step error is
    not defined); if that problem has no solution, the returned OPT has NaN trajectory and cost
    and says why in ``status``.
    """
    T = system.T
    if np.isfinite(u_max) or np.isfinite(x_max):
        if solver not in OPT_SOLVERS:
            raise ValueError(f"solver must be one of {tuple(OPT_SOLVERS)}, got {solver!r}")
        x, u, status = solver_function(OPT_SOLVERS[solver])(system, u_max, x_max)
        if np.all(np.isfinite(u)):
            x, u = _rollout_inputs(system, u)
        cost = float(ltv_system.trajectory_cost(system, x, u))  # NaN when the problem has no solution
        return Opt(K=None, kff=None, P=None, p=None, x=x, u=u, cost=cost, status=status)
    n, m = system.layout.n, system.layout.m
    K, kff = np.zeros((T, m, n)), np.zeros((T, m))
    P_all, p_all = np.zeros((T + 1, n, n)), np.zeros((T + 1, n))
    P_all[T], p_all[T] = system.Q[T], -system.Q[T] @ system.xbar[T]
    Ad, Bd, c = discretize(system.A, system.B, system.w, system.variant)
    for t in range(T - 1, -1, -1):
        K[t], kff[t], P_all[t], p_all[t] = riccati_step(P_all[t + 1], p_all[t + 1], system.Q[t], system.R[t],
                                                        system.xbar[t], Ad[t], Bd[t], c[t])
    x, u = rollout_gains(system, K, kff)
    return Opt(K=K, kff=kff, P=P_all, p=p_all, x=x, u=u, cost=float(ltv_system.trajectory_cost(system, x, u)))


def rollout_gains(system, K, kff):
    """True closed loop of ``u_t = -K_t x_t - kff_t`` from ``x_0 = 0`` (batched over leading axes)."""
    T, n, m = system.T, system.layout.n, system.layout.m
    lead = kff.shape[:-2]
    x = np.zeros(lead + (T + 1, n))
    u = np.zeros(lead + (T, m))
    for t in range(T):
        u[..., t, :] = -(K[..., t, :, :] @ x[..., t, :, None])[..., 0] - kff[..., t, :]
        x[..., t + 1, :] = ltv_system.step(system, t, x[..., t, :], u[..., t, :])
    return x, u


def _rollout_inputs(system, u):
    """True states under the open-loop inputs ``u [T, m]`` from ``x_0 = 0``."""
    x = np.zeros((system.T + 1, system.layout.n))
    for t in range(system.T):
        x[t + 1] = ltv_system.step(system, t, x[t], u[t])
    return x, u


def published_terminal(system, predictions, x, u, drift=0.0):
    """Predicted terminal cost of the last solve at its predicted state x_{T|T-1}.

    ``drift [..., n]``: a further term of the predicted last step (a nonlinear model's).
    """
    last = predictions.block(predictions.T - 1, predictions.T)  # the solve at t = T - 1
    d = predictions.layout.fields(last.flat_offset(0)[..., 0, :])
    Ad, Bd, c = discretize(d["A"], d["B"], d["w"], system.variant)
    x_T = (Ad @ x[..., -2, :, None])[..., 0] + (Bd @ u[..., -1, :, None])[..., 0] + c + drift
    e = x_T - d["xbarf"]
    return np.einsum("...i,...ij,...j->...", e, d["Qf"], e)


def run_mpc(system, predictions, backend="riccati", progress=False, terminal_cost="myopic", u_max=np.inf,
            x_max=np.inf):
    """Online MPC episodes, one per batch index of ``predictions`` (``ltv_system.Predictions``).

    ``backend``: "riccati" (exact, batched, unconstrained only), or a solver of :data:`SOLVERS`:
    "cvxpy" (every window built anew in CVXPY, the reference), "dpp" (one CVXPY problem per horizon
    compiled once and re-solved, ``qp_cvxpy.DppWindow``) or "batched" (the windows of all episodes
    at a time step solved together by an interior-point method on the Riccati sweep,
    ``qp_batched``). ``progress``: with the solver
    backends, True shows a progress bar over solves; a tqdm bar passed here is advanced instead (one
    bar for a whole sweep).
    ``terminal_cost``: see :func:`terminal_values` (the published controller is "myopic").
    ``u_max``, ``x_max``: entrywise bounds on the inputs and predicted states of every window.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    for name, bound in (("u_max", u_max), ("x_max", x_max)):
        if not bound > 0:
            raise ValueError(f"{name} must be > 0 (inf for no bound), got {bound!r}")
    constrained = np.isfinite(u_max) or np.isfinite(x_max)
    if constrained and backend == "riccati":
        raise ValueError("the riccati backend solves unconstrained problems only; "
                         "with u_max or x_max use backend 'dpp', 'batched' (or 'cvxpy')")
    if predictions.T != system.T:
        raise ValueError(f"predictions are for T={predictions.T} steps, the system has T={system.T}")
    if terminal_cost not in TERMINAL_COSTS:
        raise ValueError(f"terminal_cost must be one of {TERMINAL_COSTS}, got {terminal_cost!r}")
    opt = solve_opt(system) if terminal_cost == "oracle" else None
    inaccurate = failed = np.zeros(predictions.batch_shape, dtype=int)
    with np.errstate(over="ignore", invalid="ignore"):
        if backend == "riccati":
            x, u = rollout_gains(system, *window_gains(predictions, system.variant, terminal_cost, opt))
        else:
            terminal = terminal_values(predictions, system.variant, terminal_cost, opt)
            x, u, inaccurate, failed = solver_function(SOLVERS[backend])(system, predictions, terminal, u_max, x_max, progress)
        terminal = published_terminal(system, predictions, x, u)
    return Rollout(x=x, u=u, terminal_published=terminal, inaccurate_solves=inaccurate, failed_solves=failed)


def diverged_costs(cost, opt_cost):
    """Whether episodes of true ``cost`` (any shape) diverged: a cost that is not finite or above
    :data:`DIVERGENCE_FACTOR` times OPT's. The one definition of every bench's ``diverged`` flag."""
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(cost) | (cost > DIVERGENCE_FACTOR * opt_cost)


def evaluate(system, opt, rollout):
    """Costs, both regrets, both per-step errors and the divergence flag (arrays of batch shape).

    ``regret`` is the true cost minus OPT's. ``regret_published`` replaces the true terminal term
    by the predicted terminal cost of the last solve, as the published code did. ``per_step_error``
    is the mean over t of ``e_t = ||u_t - u^OPT_t(x_t)||`` (the clairvoyant action from the same
    state), ``sum_e2`` the sum over t of ``e_t^2``;
    ``per_step_error_published`` the mean over t and entries of ``|u_t - u*_t|`` along OPT's path.
    ``diverged``: the cost is not finite or above ``DIVERGENCE_FACTOR`` times OPT's; ``opt_failed``:
    OPT has no finite cost (its solver failed), so the regrets are NaN; ``opt_suspect``: the regret
    is below ``-OPT_TOLERANCE (1 + |cost(OPT)|)``, beyond any solver's tolerance, so OPT is not the
    optimum (a local one of a nonconvex program, say) and the regret is not a regret.
    """
    x, u = rollout.x, rollout.u
    with np.errstate(over="ignore", invalid="ignore"):
        cost = ltv_system.trajectory_cost(system, x, u)
        e_T = x[..., -1, :] - system.xbar[-1]
        true_terminal = np.einsum("...i,ij,...j->...", e_T, system.Q[-1], e_T)
        cost_published = cost - true_terminal + rollout.terminal_published
        if opt.K is None:  # constrained OPT: no clairvoyant feedback law to compare with
            e = np.full(u.shape[:-1], np.nan)
        else:
            e = np.linalg.norm(u - (-(opt.K @ x[..., :-1, :, None])[..., 0] - opt.kff), axis=-1)
        diverged = diverged_costs(cost, opt.cost)
        opt_failed = not np.isfinite(opt.cost)  # OPT has no solution: regret is undefined (NaN)
        return {
            "cost": cost,
            "opt_cost": np.full(cost.shape, opt.cost),
            "regret": cost - opt.cost,
            "regret_published": cost_published - opt.cost,
            "per_step_error": e.mean(axis=-1),
            "sum_e2": np.square(e).sum(axis=-1),  # sum_t e_t^2, the quantity of the regret bound (Step 3)
            "per_step_error_published": np.abs(u - opt.u).mean(axis=(-2, -1)),
            "diverged": diverged,
            "inaccurate_solves": np.broadcast_to(rollout.inaccurate_solves, cost.shape),
            "failed_solves": np.broadcast_to(rollout.failed_solves, cost.shape),
            "opt_status": np.full(cost.shape, opt.status),
            "opt_failed": np.full(cost.shape, opt_failed),
            "opt_suspect": cost - opt.cost < -OPT_TOLERANCE * (1.0 + abs(opt.cost)),
        }


# What run_mpc and evaluate hold and take, for the budget check of a script (harness/budget.py). Estimates,
# measured on this project's 2-core machine (issue 25): /usr/bin/time -v of run_ltv_with_param_noise.py at
# T = 2e4 and 1e5, k = 10 and 100, 1 to 40 episodes, both noise types (peaks 0.63 to 3.6 GB, within a factor
# 1.5 of these sizes); the solver backends' rates are those of docs/speed.md (solves per second, this machine).
BLOCK_EPISODE_BYTES = 880  # per episode and solve of a block: one window offset's fields, their discretization
# and the Riccati step's temporaries (riccati, batched)
EPISODE_STEP_BYTES = 160  # per episode and step: the gains, the trajectories and the evaluation
DRAWN_COPIES = 3  # a block of drawn errors, one seed's draws and the generator's output on their way into it
RICCATI_SECONDS = (8e-6, 7e-7, 6e-8, 2e-5)  # per episode step, per episode step and window offset, per drawn
# number, per step of the rollout's loop (python run_ltv_with_param_noise.py, the runs above)
DARE_SECONDS = 1.4e-3  # per DARE of the "dare" terminal cost (terminal_values: one per distinct data of a window's last
# step, T in a run of the paper's system): window_gains of ltv_system.make_system(4000, 100, "published") at k = 7
SOLVE_SECONDS = {"cvxpy": (2.7e-2, 1.1e-3), "dpp": (3.4e-3, 2.6e-4), "ipopt": (3.8e-3, 2.1e-4),
                 "batched": (2.8e-4, 0.0)}  # seconds per window solve, a + b k (docs/speed.md's rates)
DENSE_BACKENDS = ("cvxpy", "dpp", "ipopt")  # backends that read every window's data at once (receding.dense_episodes)


def run_estimate(episodes, draws, T, k, width, size, backend="riccati"):
    """``(peak bytes, seconds)`` of :func:`run_mpc` and :func:`evaluate` for ``episodes`` episodes of T
    steps with horizon k: ``draws`` episodes' worth of drawn errors (noise types x seeds: strengths
    share them) of ``width`` columns, ``size`` entries of a step's data (``Layout.size``).

    Riccati: the solves are taken a block at a time (``ltv_system.Predictions.blocks``), so a block
    holds at most ``ltv_system.BLOCK_BYTES`` of errors; the solver backends of :data:`DENSE_BACKENDS`
    hold every window (``receding.dense_episodes``). A backend not named here is estimated as riccati.
    """
    per_solve = 8 * k * width * draws
    block = T if per_solve == 0 else min(max(ltv_system.BLOCK_BYTES // per_solve, 1), T)
    nbytes = DRAWN_COPIES * per_solve * block + BLOCK_EPISODE_BYTES * episodes * block + EPISODE_STEP_BYTES * episodes * T
    if backend in DENSE_BACKENDS:
        nbytes += 8 * episodes * T * k * size + DRAWN_COPIES * per_solve * T
    if backend in SOLVE_SECONDS:
        a, b = SOLVE_SECONDS[backend]
        return nbytes, episodes * T * (a + b * k)
    step, offset, drawn, loop = RICCATI_SECONDS
    return nbytes, episodes * T * (step + offset * k) + drawn * draws * T * k * width + loop * T
