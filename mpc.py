"""Online MPC on the LTV tracking problem: exact solvers, the receding-horizon loop, regret.

Each solve of online MPC with horizon k, at step t with state x_t, is the finite-horizon problem
over ``n = min(t + k, T) - t`` steps with predicted data (``ltv_system`` packed layout)::

    min  sum_{j<n} (x_j - xbar_j)' Q_j (x_j - xbar_j) + u_j' R_j u_j + (x_n - xbarf)' Qf (x_n - xbarf)
    s.t. x_{j+1} = Ad_j x_j + Bd_j u_j + c_j,   x_0 = x_t,

where ``Qf, xbarf`` are the terminal entries of the last predicted step (the paper's "myopic"
terminal cost: a predicted stage-cost matrix). Its first input is applied to the TRUE dynamics.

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

Backend "cvxpy": every solve written and solved in CVXPY, the independent slow path.

OPT (clairvoyant) is the full-horizon recursion with the true data; its gains give the
clairvoyant optimal action from any state, which defines the paper's per-step error.

Shapes: predicted windows ``[..., T, k, 20]`` (``ltv_system.Predictions``); gains ``K [..., T, 2, 2]``, ``kff [..., T, 2]``;
trajectories ``x [..., T+1, 2]``, ``u [..., T, 2]``.
"""

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

import ltv_system
from ltv_system import discretize, unpack

BACKENDS = ("riccati", "cvxpy")
TERMINAL_COSTS = ("myopic", "zero", "dare", "oracle")
DIVERGENCE_FACTOR = 1e6  # an episode whose cost exceeds this multiple of OPT's is diverged


@dataclass(frozen=True)
class Opt:
    """The clairvoyant controller: gains of the full-horizon problem and its trajectory."""

    K: np.ndarray  # [T, 2, 2]
    kff: np.ndarray  # [T, 2]
    P: np.ndarray  # [T+1, 2, 2] true cost-to-go V_t(x) = x' P_t x + 2 p_t' x + const
    p: np.ndarray  # [T+1, 2]
    x: np.ndarray  # [T+1, 2]
    u: np.ndarray  # [T, 2]
    cost: float


@dataclass(frozen=True)
class Rollout:
    """Closed-loop trajectories of a batch of online episodes."""

    x: np.ndarray  # [..., T+1, 2] true states
    u: np.ndarray  # [..., T, 2] applied inputs
    terminal_published: np.ndarray  # [...] predicted terminal cost of the last solve (published accounting)


# 2x2 algebra on entries (also used by perturbation_analysis). A matrix is the tuple of its entries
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
    return tuple(x + y for x, y in zip(X, Y))


def mat_sub(X, Y):
    return tuple(x - y for x, y in zip(X, Y))


def mat_inv(X):
    a, b, c, d = X
    det = a * d - b * c
    return (d / det, -b / det, -c / det, a / det)


def mat_entries(M):
    """Entries of matrices ``[..., 2, 2]`` as a tuple of views."""
    return (M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1])


def _stage_entries(z, variant):
    """Entries of the stage data in packed data ``[..., 20]``: Q, R, xbar, Ad, Bd, c (discrete model)."""
    lead = z.shape[:-1]
    Ad, Bd, c = discretize(z[..., ltv_system.A_FLAT].reshape(lead + (2, 2)),
                           z[..., ltv_system.B_FLAT].reshape(lead + (2, 2)), z[..., ltv_system.W], variant)
    zero = np.zeros_like(z[..., 0])
    return ((z[..., 0], zero, zero, z[..., 1]), (z[..., 2], zero, zero, z[..., 3]), (z[..., 4], z[..., 5]),
            mat_entries(Ad), mat_entries(Bd), (c[..., 0], c[..., 1]))


def riccati_step(P, p, Q, R, xbar, Ad, Bd, c):
    """One backward step of the affine Riccati recursion (module docstring), on entry tuples.

    ``P, p`` describe the value function of step j + 1. Returns ``K, kff, P_j, p_j``.
    """
    BtP = mat_mul(mat_t(Bd), P)
    H_inv = mat_inv(mat_add(R, mat_mul(BtP, Bd)))
    g = mat_add(mat_vec(P, c), p)
    K = mat_mul(H_inv, mat_mul(BtP, Ad))
    kff = mat_vec(H_inv, mat_vec(mat_t(Bd), g))
    Acl = mat_sub(Ad, mat_mul(Bd, K))
    P_new = mat_add(Q, mat_mul(mat_mul(mat_t(Ad), P), Acl))
    off_diagonal = 0.5 * (P_new[1] + P_new[2])  # keep P symmetric against round-off
    P_new = (P_new[0], off_diagonal, off_diagonal, P_new[3])
    p_new = mat_sub(mat_vec(mat_t(Acl), g), mat_vec(Q, xbar))
    return K, kff, P_new, p_new


def mat_stack(entries):
    return np.stack([np.stack(entries[:2], -1), np.stack(entries[2:], -1)], -2)


def window_gains(predictions, variant, terminal=None):
    """First-input gains of every solve, ``K [..., T, 2, 2]`` and ``kff [..., T, 2]``.

    ``terminal``: the terminal value function of every solve, ``(P [..., T, 2, 2], p [..., T, 2])``
    with ``V(x) = x' P x + 2 p' x``; by default the myopic one of the predictions
    (:func:`terminal_values`). One backward sweep over the window offset j = k-1..0, vectorised
    over the batch and the solves. At offset j only the solves t < T - j are inside their window
    (``j < n_t``); the solves with ``n_t = j + 1`` start their recursion there from the terminal
    value: every solve t <= T - k at j = k - 1, and the one solve t = T - 1 - j at each smaller j.
    """
    T, k = predictions.T, predictions.k
    P_end, p_end = terminal_values(predictions, variant) if terminal is None else terminal
    P_end, p_end = mat_entries(np.broadcast_to(P_end, predictions.batch_shape + (T, 2, 2))), \
        tuple(np.broadcast_to(p_end, predictions.batch_shape + (T, 2))[..., i] for i in range(2))
    P = [np.zeros(predictions.batch_shape + (T,)) for _ in range(4)]
    p = [np.zeros(predictions.batch_shape + (T,)) for _ in range(2)]
    for j in range(k - 1, -1, -1):
        active = T - j
        starting = slice(0, active) if j == k - 1 else slice(active - 1, active)
        for old, new in zip(P + p, P_end + p_end):
            old[..., starting] = new[..., starting]
        Q, R, xbar, Ad, Bd, c = _stage_entries(predictions.offset(j), variant)
        K, kff, P_new, p_new = riccati_step(tuple(m[..., :active] for m in P),
                                            tuple(v[..., :active] for v in p), Q, R, xbar, Ad, Bd, c)
        for old, new in zip(P + p, P_new + p_new):
            old[..., :active] = new
    return mat_stack(K), np.stack(kff, -1)


def terminal_values(predictions, variant, terminal_cost="myopic", opt=None):
    """The terminal value function ``(P [..., T, 2, 2], p [..., T, 2])`` of every solve.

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
        end = np.arange(T) + ltv_system.window_lengths(T, k)
        return opt.P[end], opt.p[end]
    d = unpack(predictions.last_step())
    if terminal_cost == "myopic":
        return d["Qf"], -(d["Qf"] @ d["xbarf"][..., None])[..., 0]
    if terminal_cost == "zero":
        return np.zeros_like(d["Qf"]), np.zeros_like(d["xbarf"])
    from scipy.linalg import solve_discrete_are

    Ad, Bd, _ = discretize(d["A"], d["B"], d["w"], variant)
    P = np.empty_like(d["Qf"])
    for index in np.ndindex(P.shape[:-2]):
        P[index] = solve_discrete_are(Ad[index], Bd[index], d["Qf"][index], d["R"][index])
    return P, -(P @ d["xbarf"][..., None])[..., 0]


def solve_opt(system):
    """OPT: the full-horizon recursion with the true data, rolled out on the true dynamics."""
    T = system.T
    K, kff = np.zeros((T, 2, 2)), np.zeros((T, 2))
    P_all, p_all = np.zeros((T + 1, 2, 2)), np.zeros((T + 1, 2))
    P_all[T], p_all[T] = system.Q[T], -system.Q[T] @ system.xbar[T]
    Ad, Bd, c = discretize(system.A[:T], system.B[:T], system.w, system.variant)
    for t in range(T - 1, -1, -1):
        K_t, kff_t, P, p = riccati_step(mat_entries(P_all[t + 1]), tuple(p_all[t + 1]), mat_entries(system.Q[t]),
                                        mat_entries(system.R[t]), tuple(system.xbar[t]), mat_entries(Ad[t]),
                                        mat_entries(Bd[t]), tuple(c[t]))
        K[t], kff[t], P_all[t], p_all[t] = mat_stack(K_t), kff_t, mat_stack(P), p
    x, u = _rollout_gains(system, K, kff)
    return Opt(K=K, kff=kff, P=P_all, p=p_all, x=x, u=u, cost=float(ltv_system.trajectory_cost(system, x, u)))


def _rollout_gains(system, K, kff):
    """True closed loop of ``u_t = -K_t x_t - kff_t`` from ``x_0 = 0`` (batched over leading axes)."""
    T = system.T
    lead = kff.shape[:-2]
    x = np.zeros(lead + (T + 1, 2))
    u = np.zeros(lead + (T, 2))
    for t in range(T):
        u[..., t, :] = -(K[..., t, :, :] @ x[..., t, :, None])[..., 0] - kff[..., t, :]
        x[..., t + 1, :] = ltv_system.step(system, t, x[..., t, :], u[..., t, :])
    return x, u


def _published_terminal(system, predictions, x, u):
    """Predicted terminal cost of the last solve at its predicted state x_{T|T-1}."""
    d = unpack(predictions.offset(0)[..., -1, :])  # the solve at t = T - 1
    Ad, Bd, c = discretize(d["A"], d["B"], d["w"], system.variant)
    x_T = (Ad @ x[..., -2, :, None])[..., 0] + (Bd @ u[..., -1, :, None])[..., 0] + c
    e = x_T - d["xbarf"]
    return np.einsum("...i,...ij,...j->...", e, d["Qf"], e)


def run_mpc(system, predictions, backend="riccati", progress=False, terminal_cost="myopic"):
    """Online MPC episodes, one per batch index of ``predictions`` (``ltv_system.Predictions``).

    ``progress``: with the cvxpy backend, True shows a progress bar over solves; a tqdm bar passed
    here is advanced instead (one bar for a whole sweep). ``terminal_cost``: see
    :func:`terminal_values` (the published controller is "myopic").
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if predictions.T != system.T:
        raise ValueError(f"predictions are for T={predictions.T} steps, the system has T={system.T}")
    opt = solve_opt(system) if terminal_cost == "oracle" else None
    terminal = terminal_values(predictions, system.variant, terminal_cost, opt)
    with np.errstate(over="ignore", invalid="ignore"):
        if backend == "riccati":
            x, u = _rollout_gains(system, *window_gains(predictions, system.variant, terminal))
        else:
            x, u = _cvxpy_rollout(system, predictions.dense(), terminal, progress)
        terminal = _published_terminal(system, predictions, x, u)
    return Rollout(x=x, u=u, terminal_published=terminal)


def evaluate(system, opt, rollout):
    """Costs, both regrets, both per-step errors and the divergence flag (arrays of batch shape).

    ``regret`` is the true cost minus OPT's. ``regret_published`` replaces the true terminal term
    by the predicted terminal cost of the last solve, as the published code did. ``per_step_error``
    is the mean over t of ``e_t = ||u_t - u^OPT_t(x_t)||`` (the clairvoyant action from the same
    state), ``sum_e2`` the sum over t of ``e_t^2``;
    ``per_step_error_published`` the mean over t and entries of ``|u_t - u*_t|`` along OPT's path.
    """
    x, u = rollout.x, rollout.u
    with np.errstate(over="ignore", invalid="ignore"):
        cost = ltv_system.trajectory_cost(system, x, u)
        e_T = x[..., -1, :] - system.xbar[-1]
        true_terminal = np.einsum("...i,ij,...j->...", e_T, system.Q[-1], e_T)
        cost_published = cost - true_terminal + rollout.terminal_published
        u_clairvoyant = -(opt.K @ x[..., :-1, :, None])[..., 0] - opt.kff
        e = np.linalg.norm(u - u_clairvoyant, axis=-1)
        diverged = ~np.isfinite(cost) | (cost > DIVERGENCE_FACTOR * opt.cost)
        return {
            "cost": cost,
            "opt_cost": np.full(cost.shape, opt.cost),
            "regret": cost - opt.cost,
            "regret_published": cost_published - opt.cost,
            "per_step_error": e.mean(axis=-1),
            "sum_e2": np.square(e).sum(axis=-1),  # sum_t e_t^2, the quantity of the regret bound (Step 3)
            "per_step_error_published": np.abs(u - opt.u).mean(axis=(-2, -1)),
            "diverged": diverged,
        }


# --- the CVXPY slow path ---------------------------------------------------------------------


def cvxpy_window(data, x0, variant, terminal=None):
    """Solve one finite-horizon problem in CVXPY; ``data`` is packed ``[n, 20]``.

    ``terminal``: ``(P, p)`` of the terminal value ``x' P x + 2 p' x``; by default the myopic
    ``(x - xbarf)' Qf (x - xbarf)`` of the last step's entries. Returns the optimal states
    ``[n+1, 2]`` and inputs ``[n, 2]`` (NaN if the solver fails).
    """
    import cvxpy as cp

    n = data.shape[0]
    d = unpack(data)
    Ad, Bd, c = discretize(d["A"], d["B"], d["w"], variant)
    x = cp.Variable((n + 1, 2))
    u = cp.Variable((n, 2))
    constraints = [x[0] == x0]
    cost = 0
    for j in range(n):
        constraints.append(x[j + 1] == Ad[j] @ x[j] + Bd[j] @ u[j] + c[j])
        cost += cp.quad_form(x[j] - d["xbar"][j], d["Q"][j]) + cp.quad_form(u[j], d["R"][j])
    if terminal is None:
        cost += cp.quad_form(x[n] - d["xbarf"][-1], d["Qf"][-1])
    else:
        P, p = terminal
        cost += cp.quad_form(x[n], cp.psd_wrap(0.5 * (P + P.T))) + 2 * p @ x[n]
    problem = cp.Problem(cp.Minimize(cost), constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        pass
    if problem.status != cp.OPTIMAL:
        return np.full((n + 1, 2), np.nan), np.full((n, 2), np.nan)
    return x.value, u.value


def _cvxpy_rollout(system, predicted, terminal, progress):
    T, k = predicted.shape[-3], predicted.shape[-2]
    n = ltv_system.window_lengths(T, k)
    lead = predicted.shape[:-3]
    flat = predicted.reshape((-1, T, k, ltv_system.N_PACKED))
    P_end = np.broadcast_to(terminal[0], lead + (T, 2, 2)).reshape(-1, T, 2, 2)
    p_end = np.broadcast_to(terminal[1], lead + (T, 2)).reshape(-1, T, 2)
    x = np.zeros((flat.shape[0], T + 1, 2))
    u = np.zeros((flat.shape[0], T, 2))
    own_bar = not hasattr(progress, "update")
    bar = tqdm(total=flat.shape[0] * T, desc="cvxpy solves", unit="solve", disable=not progress) if own_bar else progress
    try:
        for b in range(flat.shape[0]):
            for t in range(T):
                if np.all(np.isfinite(x[b, t])):
                    u[b, t] = cvxpy_window(flat[b, t, :n[t]], x[b, t], system.variant,
                                           (P_end[b, t], p_end[b, t]))[1][0]
                else:
                    u[b, t] = np.nan
                x[b, t + 1] = ltv_system.step(system, t, x[b, t], u[b, t])
                bar.update()
    finally:
        if own_bar:
            bar.close()
    return x.reshape(lead + (T + 1, 2)), u.reshape(lead + (T, 2))
