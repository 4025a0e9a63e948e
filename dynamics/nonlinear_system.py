"""The paper's system with a smooth nonlinearity, and its online MPC solved by CasADi and IPOPT.

Model. With the data of ``ltv_system``, a strength ``gamma`` (a number, or one per step ``[T]``)
and a nonlinearity ``phi``::

    x_{t+1} = x_t + dt (A_t x_t + B_t u_t + w_t + gamma_t phi(x_t))

(variant "paper-text": ``x_{t+1} = A_t x_t + B_t u_t + w_t + gamma_t phi(x_t)``). Two ``phi`` of n
states, both bounded and smooth with Jacobian norm at most 1 (``gamma = 0`` is exactly the LTV
system):

- "coupled" (the study's nonlinear system): ``phi(x)_i = sin x_{n+1-i}``, ``(sin x_2, sin x_1)``
  for two states;
- "pendulum" (``pendulum.py``): ``phi(x) = (0, ..., 0, sin x_1)``, gravity on the angular velocity.

The cost is the LTV cost (``ltv_system.trajectory_cost``).

The window program has the n states and m inputs of the data (diagonal Q and R). Prediction errors: those of the linear data (``ltv_system``, drawn in the published order)
plus an error on gamma at every predicted step, ``gamma_hat = gamma + eps U(-1, 1)``, drawn from a
second generator ``default_rng([seed, 1])`` so that the draws of the linear data are unchanged.

Solver. Every window is a nonlinear program; :class:`NlpWindow` builds one CasADi ``Opti`` problem
per horizon k with the initial state and all predicted data as parameters (shorter end windows are
padded with ``x+ = x`` steps, as in ``qp_cvxpy.DppWindow``), and re-solves it with IPOPT, warm-started
from the previous solve's plan shifted by one step. OPT is the full-horizon program with the true
data, started from the optimum of the system linearized at x = 0. The status of every solve is
counted. Backend "batched" (:func:`run_nmpc`) solves the windows of all episodes at a time step at
once instead (``qp_batched``: interior-point iterations whose Newton steps take the dynamics
linearized along the current plan, on the batched Riccati sweep, with a line search).
"""

from dataclasses import replace

import numpy as np

import ltv_system
import mpc
from solvers import qp_batched, receding
from ltv_system import discretize

IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "tol": 1e-10, "acceptable_tol": 1e-8}
NONLINEARITIES = ("coupled", "pendulum")


def _check_nonlinearity(nonlinearity):
    if nonlinearity not in NONLINEARITIES:
        raise ValueError(f"nonlinearity must be one of {NONLINEARITIES}, got {nonlinearity!r}")


def sine_form(n, nonlinearity="coupled"):
    """``(source [n] int, mask [n])`` with ``phi(x)_i = mask_i sin(x_{source_i})``: both nonlinearities
    are entrywise sines of reordered states (what ``qp_batched``'s compiled rollouts take)."""
    _check_nonlinearity(nonlinearity)
    if nonlinearity == "pendulum":
        return np.zeros(n, dtype=np.int64), np.eye(n)[n - 1]
    return np.arange(n - 1, -1, -1, dtype=np.int64), np.ones(n)


def phi(x, nonlinearity="coupled"):
    """The nonlinearity of states ``[..., n]``: ``(sin x_n, ..., sin x_1)`` or ``(0, ..., 0, sin x_1)``."""
    source, mask = sine_form(x.shape[-1], nonlinearity)
    return mask * np.sin(x[..., source])


def phi_jacobian(x, nonlinearity="coupled"):
    """``d phi / dx`` at the states ``x [..., n]``, ``[..., n, n]``."""
    n = x.shape[-1]
    source, mask = sine_form(n, nonlinearity)
    J = np.zeros(x.shape + (n,))
    J[..., np.arange(n), source] = mask * np.cos(x[..., source])
    return J


def jacobian(n, nonlinearity="coupled"):
    """``d phi / dx`` at x = 0, ``[n, n]``."""
    return phi_jacobian(np.zeros(n), nonlinearity)


def _casadi_phi(x, nonlinearity):
    """``phi`` of one CasADi state column."""
    import casadi as ca

    source, mask = sine_form(x.shape[0], nonlinearity)
    return ca.vertcat(*[mask[i] * ca.sin(x[int(source[i])]) if mask[i] else 0 for i in range(x.shape[0])])


def _gain(variant):
    """How the continuous-time term enters the discrete step: dt for forward Euler, else 1."""
    return ltv_system.DT if variant in ltv_system.EULER_VARIANTS else 1.0


def per_step(gamma, T):
    """``gamma`` as one value per step, ``[T]``; a number is the same at every step."""
    gamma = np.asarray(gamma, dtype=float)
    if gamma.ndim > 1 or (gamma.ndim == 1 and gamma.shape[0] != T):
        raise ValueError(f"gamma must be a number or have shape [{T}], got shape {gamma.shape}")
    ltv_system.check_finite("gamma", gamma)
    return np.broadcast_to(gamma, (T,))


def step(system, gamma, t, x, u, nonlinearity="coupled"):
    """True next state of the nonlinear system."""
    g = per_step(gamma, system.T)[t]
    return ltv_system.step(system, t, x, u) + _gain(system.variant) * g * phi(x, nonlinearity)


def next_states(system, gamma, x, u, nonlinearity="coupled"):
    """True next states of every step, ``[..., T, n]``, of trajectories ``x [..., T+1, n]``, ``u [..., T, m]``
    (:func:`step` of every t at once)."""
    g = per_step(gamma, system.T)[:, None]
    return ltv_system.next_states(system, x, u) + _gain(system.variant) * g * phi(x[..., :-1, :], nonlinearity)


def linearized(system, gamma, nonlinearity="coupled"):
    """The LTV system of the linearization at x = 0: ``A_t + gamma_t dphi/dx(0)``."""
    J = jacobian(system.layout.n, nonlinearity)
    return replace(system, A=system.A + per_step(gamma, system.T)[:, None, None] * J)


class NlpWindow:
    """The window program of horizon k in CasADi, built once and re-solved with IPOPT."""

    def __init__(self, k, variant, u_max=np.inf, nonlinearity="coupled", n=2, m=2):
        import casadi as ca

        _check_nonlinearity(nonlinearity)
        self.k, self.variant, self.n, self.m = k, variant, n, m
        opti = ca.Opti()
        self.x = opti.variable(n, k + 1)
        self.u = opti.variable(m, k)
        self.x0 = opti.parameter(n)
        self.A = opti.parameter(n * n, k)  # Ad row-major
        self.B = opti.parameter(n * m, k)  # Bd row-major
        self.c = opti.parameter(n, k)
        self.q = opti.parameter(n, k)  # Q diagonal
        self.r = opti.parameter(m, k)  # R diagonal
        self.xbar = opti.parameter(n, k)
        self.g = opti.parameter(1, k)  # gain * predicted gamma
        self.P = opti.parameter(n, n)
        self.p = opti.parameter(n)
        x, u = self.x, self.u
        opti.subject_to(x[:, 0] == self.x0)
        cost = 0
        for j in range(k):
            A = ca.reshape(self.A[:, j], n, n).T
            B = ca.reshape(self.B[:, j], m, n).T
            nonlinear = _casadi_phi(x[:, j], nonlinearity)
            opti.subject_to(x[:, j + 1] == A @ x[:, j] + B @ u[:, j] + self.c[:, j] + self.g[j] * nonlinear)
            e = x[:, j] - self.xbar[:, j]
            cost += ca.sum1(self.q[:, j] * e ** 2) + ca.sum1(self.r[:, j] * u[:, j] ** 2)
        cost += ca.bilin(self.P, x[:, k], x[:, k]) + 2 * ca.dot(self.p, x[:, k])
        if np.isfinite(u_max):
            opti.subject_to(opti.bounded(-u_max, ca.vec(u), u_max))
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False}, IPOPT_OPTIONS)
        self.opti = opti
        self.plan = None

    def solve(self, data, gamma_hat, x0, terminal, initial=None):
        """Plan ``(x [n+1, n_x], u [n, m])`` and IPOPT's status for the named fields ``data`` of n
        steps and the predicted gamma ``[n]``; warm-started from ``initial`` or the previous plan
        shifted. Q and R must be diagonal (the program takes their diagonals)."""
        d = data
        if not (receding.is_diagonal(d["Q"]) and receding.is_diagonal(d["R"])):
            raise ValueError("the IPOPT window takes diagonal Q and R; these are not")
        n, nx, m = d["w"].shape[0], self.n, self.m
        Ad, Bd, c = discretize(d["A"], d["B"], d["w"], self.variant)
        pad = self.k - n
        opti = self.opti
        opti.set_value(self.x0, x0)
        opti.set_value(self.A, np.concatenate([Ad.reshape(n, nx * nx), np.tile(np.eye(nx).ravel(), (pad, 1))]).T)
        opti.set_value(self.B, np.concatenate([Bd.reshape(n, nx * m), np.zeros((pad, nx * m))]).T)
        opti.set_value(self.c, np.concatenate([c, np.zeros((pad, nx))]).T)
        opti.set_value(self.q, np.concatenate([np.diagonal(d["Q"], axis1=1, axis2=2), np.zeros((pad, nx))]).T)
        opti.set_value(self.r, np.concatenate([np.diagonal(d["R"], axis1=1, axis2=2), np.ones((pad, m))]).T)
        opti.set_value(self.xbar, np.concatenate([d["xbar"], np.zeros((pad, nx))]).T)
        opti.set_value(self.g, np.concatenate([_gain(self.variant) * np.asarray(gamma_hat), np.zeros(pad)])[None, :])
        opti.set_value(self.P, 0.5 * (terminal[0] + terminal[0].T))
        opti.set_value(self.p, terminal[1])
        if initial is None and self.plan is not None:  # shift the previous plan by one step
            px, pu = self.plan
            initial = (np.concatenate([px[1:], px[-1:]]), np.concatenate([pu[1:], pu[-1:]]))
        if initial is not None:
            opti.set_initial(self.x, initial[0].T)
            opti.set_initial(self.u, initial[1].T)
        try:
            solution = opti.solve()
            x = np.reshape(solution.value(self.x), (nx, self.k + 1)).T  # CasADi returns a row as a vector
            u = np.reshape(solution.value(self.u), (m, self.k)).T
        except RuntimeError:  # IPOPT did not converge: no plan
            x, u = np.full((self.k + 1, nx), np.nan), np.full((self.k, m), np.nan)
        status = opti.stats()["return_status"]
        self.plan = (x, u) if np.all(np.isfinite(u)) else None
        return x[: n + 1], u[:n], status


def solve_opt(system, gamma, u_max=np.inf, nonlinearity="coupled"):
    """OPT of the nonlinear system: the full-horizon program with the true data, started from the
    optimum of the system linearized at x = 0 (the Riccati solution, or the constrained one with
    ``u_max``, by ``qp_batched``: a start, so the faster solver; IPOPT's optimum is the same), or from
    zero where the linearized problem has no finite solution."""
    linear = mpc.solve_opt(linearized(system, gamma, nonlinearity), u_max=u_max, solver="batched")
    start = (linear.x, linear.u) if np.all(np.isfinite(linear.x)) and np.all(np.isfinite(linear.u)) else None
    n, m = system.layout.n, system.layout.m
    window = NlpWindow(system.T, system.variant, u_max, nonlinearity, n, m)
    end = (system.Q[-1], -system.Q[-1] @ system.xbar[-1])
    _, u, status = window.solve(system.layout.fields(ltv_system.step_data(system)), per_step(gamma, system.T),
                                np.zeros(n), end, initial=start)
    x = np.zeros((system.T + 1, n))
    for t in range(system.T):
        x[t + 1] = step(system, gamma, t, x[t], u[t], nonlinearity)
    return mpc.Opt(K=None, kff=None, P=None, p=None, x=x, u=u,
                   cost=float(ltv_system.trajectory_cost(system, x, u)), status=status)


BACKENDS = ("ipopt", "batched")


def run_nmpc(system, gamma, predictions, gamma_hat, terminal_cost="myopic", u_max=np.inf, progress=False,
             nonlinearity="coupled", backend="ipopt"):
    """Online nonlinear MPC on the true nonlinear system, one episode per batch index.

    ``predictions`` (``ltv_system.Predictions``) and ``gamma_hat [..., T, k]`` share the batch
    shape. ``backend``: "ipopt" (:class:`NlpWindow`, one window at a time) or "batched" (the
    windows of all episodes at a time step at once: ``qp_batched``, an interior-point method with
    Gauss-Newton steps on the batched Riccati sweep and a line search). A solve without a plan
    applies u = 0 and counts in ``failed_solves``; one that IPOPT reports as only acceptable (or
    the batched solver as inaccurate) counts in ``inaccurate_solves``.
    """
    if terminal_cost == "oracle":
        raise ValueError("terminal_cost 'oracle' is defined for the LTV system only")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    T, k, nx, m = predictions.T, predictions.k, predictions.layout.n, predictions.layout.m
    batch = predictions.batch_shape
    gamma_hat = np.broadcast_to(gamma_hat, batch + (T, k)).reshape(-1, T, k)
    terminal = mpc.terminal_values(predictions, system.variant, terminal_cost)
    if backend == "batched":
        drift = qp_batched.Drift(_gain(system.variant) * gamma_hat.reshape(batch + (T, k)),
                                 lambda x: phi(x, nonlinearity), lambda x: phi_jacobian(x, nonlinearity),
                                 sine_form(nx, nonlinearity))
        x, u, inaccurate, failed = qp_batched.rollout(
            system, predictions, terminal, u_max, np.inf, progress, drift,
            lambda t, x_t, u_t: step(system, gamma, t, x_t, u_t, nonlinearity))
        return _nmpc_rollout(system, predictions, gamma_hat, nonlinearity, x, u, inaccurate, failed)
    fields, P_end, p_end = receding.dense_episodes(predictions, terminal)
    n = ltv_system.window_lengths(T, k)
    window = NlpWindow(k, system.variant, u_max, nonlinearity, nx, m)

    def plan(b, t, x_t):
        if t == 0:
            window.plan = None  # a new episode: nothing to warm-start from
        data = {f: v[b, t, : n[t]] for f, v in fields.items()}
        _, u_plan, status = window.solve(data, gamma_hat[b, t, : n[t]], x_t, (P_end[b, t], p_end[b, t]))
        return u_plan, status == "Solved_To_Acceptable_Level"

    x, u, inaccurate, failed = receding.receding_horizon(
        P_end.shape[0], T, nx, m, plan, lambda t, x_t, u_t: step(system, gamma, t, x_t, u_t, nonlinearity), progress,
        "ipopt solves")
    return _nmpc_rollout(system, predictions, gamma_hat, nonlinearity, x, u, inaccurate, failed)


def _nmpc_rollout(system, predictions, gamma_hat, nonlinearity, x, u, inaccurate, failed):
    """The :class:`mpc.Rollout` of flattened trajectories ``x [B, T+1, n]``, ``u [B, T, m]`` and counts ``[B]``,
    with the published terminal cost of the last solve on the nonlinear predicted model."""
    T, nx, m, batch = predictions.T, predictions.layout.n, predictions.layout.m, predictions.batch_shape
    with np.errstate(over="ignore", invalid="ignore"):
        x, u = x.reshape(batch + (T + 1, nx)), u.reshape(batch + (T, m))
        drift = _gain(system.variant) * gamma_hat[:, -1, 0].reshape(batch)[..., None] * phi(x[..., -2, :], nonlinearity)
        terminal = mpc.published_terminal(system, predictions, x, u, drift)
    return mpc.Rollout(x=x, u=u, terminal_published=terminal,
                       inaccurate_solves=inaccurate.reshape(batch), failed_solves=failed.reshape(batch))
