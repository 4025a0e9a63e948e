"""``hedge``: one online rule over every candidate controller, from their exact counterfactual losses.

**The identity.** On an LQ system ``x_{t+1} = A_t x_t + B_t u_t + c_t`` with stage cost
``(x - xbar_t)' Q_t (x - xbar_t) + u' R_t u`` and terminal cost ``V_T``, OPT's value function is
``V_t(x) = x' P_t x + 2 p_t' x + r_t`` and its law ``u*_t(x) = -K_t x - k_t`` (``mpc.Opt``, the
clairvoyant full-horizon solution). Completing the square in u, for any input u at any state x,

    stage_t(x, u) + V_{t+1}(A_t x + B_t u + c_t) - V_t(x) = (u - u*_t(x))' S_t (u - u*_t(x)),
    S_t = R_t + B_t' P_{t+1} B_t,

and summed along any trajectory from the common x_0 the values telescope:

    cost(ALG) - cost(OPT) = sum_t (u_t - u*_t(x_t))' S_t (u_t - u*_t(x_t))          (exact).

So every candidate controller i has an exact loss at every step: ``l[t, i]``, the form above at
its own proposed input ``u_{t,i}(x_t)`` at the *applied* state ``x_t``; the applied inputs' losses
sum to the regret. A candidate here is one whose input at any state is an affine law
``u_{t,i}(x) = -G_{t,i} x - g_{t,i}`` (every MPC of the project, and the published rules, which play
MPC gains): it runs as its own learner on the same truth and predictions (its learning, e.g.
GAPS's gradient, is that of its own closed loop), and its law is proposed at hedge's state.

**Revealed with a delay.** ``u*_t`` and ``S_t`` depend on the data of every later step, the step
t + j through the closed loop's products ``F_{t+j-1} ... F_t`` (``F_s = A_s - B_s K_s``). The loss
of step t as the rule learns it is that of the first input and Hessian of the D-step window on the
true data (the whole rest of the episode where that is shorter), known once ``w_{t+D-1}`` is, at
step t + D. ``D`` (:func:`delay`) is the least d >= 1 with ``max_t ||F_{t+d-1} ... F_t||_2 <=
TOLERANCE``; what the truncation changes is reported (``hedge_truncation``: the exact regret minus
the learned losses of the applied inputs).

**The learner.** FlipFlop (de Rooij, van Erven, Grunwald, Koolen, JMLR 15, 2014), run on the
revealed losses in the order of their steps: at step t the rule plays the weights FlipFlop has
after the steps <= t - D, on every candidate,

    p_t ~ exp(-eta Lambda),    eta = inf (follow the leader) in a flip regime, ln C / Delta_flop in a flop one,

Lambda the revealed sums (uniform over the minimisers of Lambda at eta = inf). Each revealed step s
is learnt at the weights ``p~_s`` FlipFlop has then (every step before s revealed): its mixability
gap ``delta_s = p~_s . l_s - (Phi(eta, Lambda + l_s) - Phi(eta, Lambda)) >= 0``, ``Phi(eta, Lambda) =
-ln(mean_i exp(-eta Lambda_i)) / eta`` (``min Lambda`` at eta = inf), is added to the regime's
Delta (``Delta_flip`` or ``Delta_flop``); then a flip regime turns flop once ``Delta_flip > (PHI /
ALPHA) Delta_flop`` and a flop regime flip once ``Delta_flop > ALPHA Delta_flip`` (PHI = 2.37,
ALPHA = 1.243, the paper's). In a flop regime this is AdaHedge with the flop steps' gaps. FlipFlop
follows the leader where the leader is stable (its gaps small) and hedges where it is not. It needs
no T, no scale of the losses, no eps: its weights are the same for losses in other units and
shifted by a constant; it keeps what it learned from one episode to the next. Learning each step at
the weights of every earlier step, rather than those it was decided with D steps before, keeps the
learning rate from being set by the steps decided before any loss was known: with AdaHedge's gaps
at the decisions' weights, an episode as short as its delay (every step played at the uniform
mean) makes Delta the uniform mean's whole excess, and the rate stays small in the next episodes.

**What it plays:** the weighted mean of the candidates' inputs, ``u_t = sum_i p_{t,i} u_{t,i}(x_t)``.
The loss is a convex quadratic of u (``S_t`` is positive semi-definite), so by Jensen
``l_t(u_t) <= p_t . l_t`` on every run, where drawing one candidate by its weight would give this
only in expectation; and the mean can beat every candidate.

**The guarantee.** Write ``H = sum_t p_t . l_t`` (the weights played), ``H~ = sum_s p~_s . l_s`` (the
weights learnt at) and ``L*`` the least candidate's sum. Since ``p~_s . l_s = delta_s + Phi(eta_s,
Lambda_s + l_s) - Phi(eta_s, Lambda_s)``, the sum telescopes (``Phi(., 0) = 0``):

    H~ = Delta_flip + Delta_flop + Phi(eta_end, L) + W,   W = sum_s Phi(eta_s, Lambda_(s+1)) - Phi(eta_(s+1), Lambda_(s+1)),

and ``Phi(eta_end, L) <= L* + ln C / eta_end``, so

    regret(hedge) <= H <= L* + Delta_flip + Delta_flop + ln C / eta_end + W + E,     E = H - H~,

E the price of the delay (0 with every loss revealed at once), measured. Each term of W is <= 0
(eta falls, or stays) except at a turn from flop to flip, where it is at most ``ln C / eta =
Delta_flop`` then; these grow by more than PHI from one turn to the next, so ``W <= PHI / (PHI - 1)
Delta_flop``. With ``Delta_flip <= (PHI / ALPHA) Delta_flop + S`` (S the largest range of one
step's losses, which bounds a gap) and AdaHedge's ``Delta_flop <= S sqrt(T (1 + ln C / 4))`` (a gap
is at most ``eta S^2 / 8``, Hoeffding), ``H~ - L* <= (PHI / ALPHA + 2 + PHI / (PHI - 1)) S sqrt(T (1
+ ln C / 4)) + S``: within a constant of AdaHedge's worst case, and while the leader is stable
FlipFlop is follow-the-leader, whose regret is the flip gaps. The rows of hedge carry, over the
episodes of its seed so far, ``hedge_mixed`` (H), ``hedge_best_loss`` (L*), ``hedge_gaps``
(``Delta_flip + Delta_flop``), ``hedge_delay_price`` (E), ``hedge_bound`` (the bound above, which H
never exceeds), ``hedge_worst_case`` (the a-priori bound on ``H~ - L*``), ``hedge_delay`` (D) and
``hedge_truncation``. On the time-invariant plant with the DARE terminal cost every candidate is
``-K_lqr x + f_t`` with OPT's own gain, its loss does not depend on the state, and L* is the best
candidate's own regret.

**Compute.** ``prices [C]`` (a price times each candidate's solve time per step) are added to every
step's losses: the rule then trades regret against compute.
"""

from pathlib import Path

import numpy as np
import pandas as pd
from numba import njit

from controllers import plant as plant_module
from harness import store
import ltv_system
import mpc

PHI, ALPHA = 2.37, 1.243  # FlipFlop's regime thresholds (de Rooij et al. 2014)
# a seed's learner ``state [C + STATE]``: the revealed sums Lambda, then these
FLIP, FLOP, REGIME, MIXED, LEARNT, SWITCHES, RANGE = range(7)  # Delta_flip, Delta_flop, 0 flip / 1 flop, H, H~, W, S
STATE = 7
TOLERANCE = 1e-6  # the delay D: the least d with ||F_{t+d-1} ... F_t||_2 <= TOLERANCE for every t
CANDIDATES = ("fixed", "baps", "gaps", "self-tuning-lambda", "plugin-horizon", "least-squares", "averaged",
              "corrected", "bootstrap-horizon")  # those that run on the episode's kind and system take part ("fixed": every horizon)


def delay(F, tolerance=TOLERANCE):
    """The delay D of the losses: the least d >= 1 with ``max_t ||F_{t+d-1} ... F_t||_2 <= tolerance``.

    ``F``: ``[n, n]`` (time-invariant) or ``[T, n, n]``; at most T (the whole episode) for a closed
    loop that contracts too slowly.
    """
    if F.ndim == 2:
        product, d = F.copy(), 1
        while np.linalg.norm(product, 2) > tolerance and d < 10_000:
            product, d = F @ product, d + 1
        return d
    T = F.shape[0]
    product = F.copy()  # product[t] = F_{t+d-1} ... F_t for t + d <= T
    for d in range(1, T + 1):
        if product.shape[0] == 0 or np.linalg.norm(product, 2, axis=(1, 2)).max() <= tolerance:
            return d
        product = F[d:] @ product[:-1]
    return T


@njit(cache=True, error_model="numpy")
def phi(eta, Lam):
    """``Phi(eta, Lambda) = -ln(mean_i exp(-eta Lambda_i)) / eta``: ``min Lambda`` at eta = inf, the mean at 0."""
    low = np.inf
    for i in range(Lam.shape[0]):
        low = min(low, Lam[i])
    if eta == np.inf or not np.isfinite(low):
        return low
    if eta == 0.0:  # (one candidate: ln C = 0) the limit, the mean
        return np.mean(Lam)
    total = 0.0
    for i in range(Lam.shape[0]):
        total += np.exp(-eta * (Lam[i] - low))
    return low - np.log(total / Lam.shape[0]) / eta


@njit(cache=True, error_model="numpy")
def decide_weights(Lam, Delta, logC, p):
    """The weights ``p ~ exp(-eta Lambda)`` into ``p [C]``, uniform on the minimisers while Delta = 0; returns eta."""
    C = Lam.shape[0]
    low = np.inf
    for i in range(C):
        low = min(low, Lam[i])
    eta = np.inf if Delta == 0.0 else logC / Delta
    total = 0.0
    for i in range(C):
        if not np.isfinite(Lam[i]):
            p[i] = 0.0
        elif eta == np.inf:
            p[i] = 1.0 if Lam[i] == low else 0.0
        else:
            p[i] = np.exp(-eta * (Lam[i] - low))
        total += p[i]
    for i in range(C):
        p[i] /= total
    return eta


@njit(cache=True, error_model="numpy")
def mixed_loss(p, loss):
    """``p . l`` over the candidates of positive weight."""
    h = 0.0
    for i in range(p.shape[0]):
        if p[i] > 0.0:
            h += p[i] * loss[i]
    return h


@njit(cache=True, error_model="numpy")
def learning_rate(state, C, logC):
    """FlipFlop's eta in ``state [C + STATE]``: inf in a flip regime (and before any flop gap), ``ln C / Delta_flop``."""
    flop = state[C + FLOP]
    return np.inf if state[C + REGIME] == 0.0 or flop == 0.0 else logC / flop


@njit(cache=True, error_model="numpy")
def flipflop_weights(state, C, logC, p):
    """FlipFlop's weights at the revealed sums of ``state`` into ``p [C]``; returns their eta."""
    eta = learning_rate(state, C, logC)
    decide_weights(state[:C], 0.0 if eta == np.inf else state[C + FLOP], logC, p)
    return eta


@njit(cache=True, error_model="numpy")
def learn(state, C, logC, loss, played, scratch):
    """One revealed step's losses ``loss [C]`` (+inf: failed) into ``state``, every earlier step learnt: the gap at
    FlipFlop's weights now (``scratch [C]``), the regime's Delta, H (``played``: the weights the step was decided
    with), H~, the regime's turn and its term of W, the range S."""
    eta = flipflop_weights(state, C, logC, scratch)
    learnt = mixed_loss(scratch, loss)
    before = phi(eta, state[:C])
    low, high = np.inf, -np.inf
    for i in range(C):
        state[i] += loss[i]
        if np.isfinite(loss[i]):
            low, high = min(low, loss[i]), max(high, loss[i])
    after = phi(eta, state[:C])
    if np.isfinite(learnt):
        state[C + int(state[C + REGIME])] += max(learnt - (after - before), 0.0)
    state[C + MIXED] += mixed_loss(played, loss)
    state[C + LEARNT] += learnt
    if state[C + REGIME] == 0.0 and state[C + FLIP] > PHI / ALPHA * state[C + FLOP]:
        state[C + REGIME] = 1.0
    elif state[C + REGIME] == 1.0 and state[C + FLOP] > ALPHA * state[C + FLIP]:
        state[C + REGIME] = 0.0
    turned = phi(learning_rate(state, C, logC), state[:C])
    if np.isfinite(after) and np.isfinite(turned):
        state[C + SWITCHES] += after - turned
    state[C + RANGE] = max(state[C + RANGE], high - low)


@njit(cache=True, error_model="numpy")
def _add_disturbance(v, G, w, t, first, D):
    """``w_{t-1}``, now known: its term ``G_{t-1-s} w_{t-1}`` of every pending step s in [first, t) into ``v [D, m]``
    (slot s % D)."""
    m, n = G.shape[1], G.shape[2]
    for s in range(first, t):
        for a in range(m):
            acc = 0.0
            for b in range(n):
                acc += G[t - 1 - s, a, b] * w[t - 1, b]
            v[s % D, a] += acc


@njit(cache=True, error_model="numpy")
def _step_losses(f_s, v_s, S, prices, e, loss):
    """One step's losses ``(f_{s,i} + v_s)' S (f_{s,i} + v_s) + prices_i`` into ``loss [C]`` (+inf: not finite);
    ``f_s [C, m]``, ``e [m]`` scratch."""
    C, m = f_s.shape
    for i in range(C):
        for a in range(m):
            e[a] = f_s[i, a] + v_s[a]
        q = 0.0
        for a in range(m):
            for b in range(m):
                q += e[a] * S[a, b] * e[b]
        loss[i] = q + prices[i] if np.isfinite(q) else np.inf


@njit(cache=True, error_model="numpy")
def _plant_losses(f, w, G, S, prices, D, out):
    """Every step's learned losses into ``out [T, C]``, in the arithmetic of :func:`_plant` (the same bits)."""
    T, C, m = f.shape
    v = np.zeros((D, m))
    e = np.empty(m)
    revealed = 0
    for t in range(T + 1):
        if t > 0:
            _add_disturbance(v, G, w, t, max(revealed, t - D), D)
        last = t - D if t < T else T - 1
        while revealed <= last:
            _step_losses(f[revealed], v[revealed % D], S, prices, e, out[revealed])
            v[revealed % D] = 0.0
            revealed += 1


@njit(cache=True, error_model="numpy")
def _plant(f, w, G, S, prices, D, state, f_h, times, chosen):
    """Hedge on a time-invariant plant (module docstring), one episode; ``state [C + STATE]`` carried from the
    episodes before.

    ``f [T, C, m]`` the candidates' feedforwards, ``w [T, n]``, ``G [D, m, n]`` OPT's feedforward gains
    (``f*_t = -sum_{j<D} G_j w_{t+j}``), ``S [m, m]``, ``prices [C]``. Writes ``f_h [T, m]`` (the mean of the
    candidates' feedforwards) and ``chosen [len(times), C]`` (the weights at ``times``).
    """
    T, C, m = f.shape
    logC = np.log(C)
    ring = D + 1  # the weights of the last D + 1 decisions
    P = np.zeros((ring, C))
    v = np.zeros((D, m))  # per pending step s (slot s % D): sum_{j < t - s} G_j w_{s+j}, the truth known by t
    loss = np.empty(C)
    scratch = np.empty(C)
    e = np.empty(m)
    k = 0  # index into times
    revealed = 0  # steps < revealed are revealed

    for t in range(T + 1):  # t = T: the episode's end, every pending step revealed
        if t > 0:
            _add_disturbance(v, G, w, t, max(revealed, t - D), D)
        last = t - D if t < T else T - 1  # reveal every step s <= last
        while revealed <= last:
            s = revealed
            _step_losses(f[s], v[s % D], S, prices, e, loss)
            learn(state, C, logC, loss, P[s % ring], scratch)
            v[s % D] = 0.0
            revealed += 1
        if t == T:
            break
        # the decision of step t: FlipFlop's weights on the revealed losses
        r = t % ring
        flipflop_weights(state, C, logC, P[r])
        for a in range(m):
            acc = 0.0
            for i in range(C):
                if P[r, i] > 0.0:
                    acc += P[r, i] * f[t, i, a]
            f_h[t, a] = acc
        if k < times.shape[0] and times[k] == t:
            chosen[k] = P[r]
            k += 1


class Learner:
    """The same rule step by step for a batch [S] of episodes whose losses depend on the weights played (the slow path).

    Per step t: :meth:`reveal` of every step whose loss is now known, then :meth:`decide`.
    ``state [S, C + STATE]`` as in :func:`_plant`, carried between episodes.
    """

    def __init__(self, S, C):
        self.state = np.zeros((S, C + STATE))
        self.C, self.logC = C, np.log(C)

    def start(self, D):
        """A new episode, of delay D (which this rule does not need; ``adaptive_hedge.Learner``'s cover does): no decision kept."""
        self.decisions = {}  # step -> the weights it was decided with [S, C]

    def decide(self, t):
        """``p [S, C]`` of step t from the revealed losses."""
        p = np.empty((self.state.shape[0], self.C))
        for b in range(p.shape[0]):
            flipflop_weights(self.state[b], self.C, self.logC, p[b])
        self.decisions[t] = p
        return p

    def reveal(self, s, loss):
        """Step s's losses ``[S, C]`` (non-finite: +inf), every earlier step revealed."""
        loss = np.where(np.isfinite(loss), loss, np.inf)
        played, scratch = self.decisions.pop(s), np.empty(self.C)
        for b in range(loss.shape[0]):
            learn(self.state[b], self.C, self.logC, loss[b], played[b], scratch)


def compute_seconds(folder, column="seconds_per_step"):
    """``{(system, backend, horizon): seconds per step}`` of a finished ``run_compute_front.py`` folder
    (``column``: the wall time, or ``cpu_seconds_per_step``, the process's CPU time).

    The seconds are measured once per system, backend and horizon (at one error level), so every
    error level's row carries the same value; a table where they differ, or where one is not a
    finite number > 0, is refused (ValueError naming COMPUTE_SECONDS, the file and the way out). A
    missing or damaged table exits with status 2 and one line naming it (``harness.store.read_table``).
    """
    path = Path(folder) / "results.csv"
    table = store.read_table(path, ["system", "backend", "horizon", column], "run_compute_front.py")
    values = pd.to_numeric(table[column], errors="coerce").to_numpy(float)
    bad = np.flatnonzero(~(np.isfinite(values) & (values > 0)))
    if bad.size:
        row = table.iloc[bad[0]]
        raise ValueError(f"COMPUTE_SECONDS: {path} gives {column} {row[column]} for system {row['system']!r}, "
                         f"backend {row['backend']!r}, horizon {row['horizon']}, not a finite number of seconds > 0; "
                         f"remake it with `python run_compute_front.py <its settings> --out_dir={folder} --fresh=True`")
    seconds = table.groupby(["system", "backend", "horizon"])[column]
    if (seconds.nunique() > 1).any():
        raise ValueError(f"{path}: {column} differs between the rows of one system, backend and horizon")
    return {(system, backend, int(k)): float(value) for (system, backend, k), value in seconds.first().items()}


def guarantee(state, C, D, T):
    """The columns of a hedge row from a seed's ``state [C + STATE]`` after its episodes so far (``T`` steps in all)."""
    L = state[:C]
    flip, flop, H, learnt, W, S = (float(state[C + j]) for j in (FLIP, FLOP, MIXED, LEARNT, SWITCHES, RANGE))
    best = float(np.min(np.where(np.isfinite(L), L, np.inf)))
    eta = learning_rate(state, C, np.log(C))
    rest = 0.0 if eta == np.inf else np.log(C) / eta  # Phi(eta_end, L) <= L* + ln C / eta_end
    E = H - learnt
    constant = PHI / ALPHA + 2 + PHI / (PHI - 1)
    return {"hedge_mixed": H, "hedge_best_loss": best, "hedge_gaps": flip + flop, "hedge_delay_price": E,
            "hedge_bound": best + flip + flop + rest + W + E,
            "hedge_worst_case": float(constant * S * np.sqrt(T * (1 + np.log(C) / 4)) + S), "hedge_delay": D}


# --- the time-invariant plant (controllers.plant) ------------------------------------------------


def plant_feedforward(episode, outcome):
    """``f [T, m]`` with ``u_t = -K_lqr x_t + f_t`` of a plant controller's ``outcome`` (``plant.Outcome``): from the
    states and inputs of its own closed loop, never from its inputs replayed through the open loop (whose round-off
    grows as A's powers: on an open-loop unstable plant, as 2^t at spectral radius 2)."""
    return outcome.u + outcome.x[:-1] @ episode.plant.K.T


def opt_feedforward(episode, D):
    """OPT's ``f*_t = -S^-1 B' sum_i (F')^i P w_{t+i}`` over every lookahead i < T - t, and truncated to i < D: ``[T, m]`` each."""
    p = episode.plant
    v = plant_module.cost_to_go_inputs(p, episode.w)  # v_t = sum_{i >= 0} (F')^i P w_{t+i}
    truncated = v.copy()
    if D < episode.T:  # the D-term sum: v_t - (F')^D v_{t+D} (v_{t+D} holds the terms i >= D)
        truncated[:-D] -= v[D:] @ np.linalg.matrix_power(p.F, D)
    gain = np.linalg.solve(p.S, p.B.T).T
    return -v @ gain, -truncated @ gain


def plant_losses(episode, f, D, prices=None):
    """``[T, C]``: the learned losses of the candidates' feedforwards ``f [C, T, m]`` on a plant episode (OPT's
    feedforward truncated to D lookaheads, ``prices [C]`` added), the same bits as :func:`hedge_plant` learns."""
    p = episode.plant
    C, T, _ = f.shape
    out = np.empty((T, C))
    prices = np.zeros(C) if prices is None else np.asarray(prices, float)
    _plant_losses(np.ascontiguousarray(f.transpose(1, 0, 2)), np.ascontiguousarray(episode.w), p.gains(D), p.S, prices,
                  D, out)
    return out


def hedge_plant(episode, f, state, prices=None):
    """Hedge over the candidates' feedforwards ``f [C, T, m]`` on one plant episode, from the seed's ``state [C + STATE]``.

    ``prices [C]``: a cost per step added to each candidate's loss. Returns ``(x, u, cost, chosen,
    truncation)``: the closed loop, the weights at ``plant.trace_times`` and the exact regret
    (``(f_h - f*)' S (f_h - f*)`` summed, the module docstring's identity) minus the learned losses of
    the applied inputs; ``state`` is updated in place.
    """
    p = episode.plant
    C, T, m = f.shape
    if state.shape != (C + STATE,):  # the compiled loop does not check its bounds
        raise ValueError(f"state must have shape ({C + STATE},) for {C} candidates, got {state.shape}")
    D = delay(p.F)
    times = plant_module.trace_times(T)
    f_h, chosen = np.zeros((T, m)), np.zeros((times.size, C))
    prices = np.zeros(C) if prices is None else np.asarray(prices, float)
    G = p.gains(D)  # f*_t = -sum_{j < D} G_j w_{t+j}
    _plant(np.ascontiguousarray(f.transpose(1, 0, 2)), np.ascontiguousarray(episode.w), G, p.S, prices, D, state,
           f_h, times, chosen)
    x, u, cost = plant_module.closed_loop(episode, f_h)
    exact, truncated = (f_h - f_star for f_star in opt_feedforward(episode, D))
    truncation = float(np.einsum("tm,mq,tq->", exact, p.S, exact) - np.einsum("tm,mq,tq->", truncated, p.S, truncated))
    return x, u, cost, chosen, truncation


# --- a time-varying system's windows (controllers.windows) ----------------------------------------


def opt_hessians(system, opt):
    """``S_t = R_t + B_t' P_{t+1} B_t [T, m, m]``: the Hessian in u of OPT's cost to go (the module docstring)."""
    _, Bd, _ = ltv_system.discretize(system.A, system.B, system.w, system.variant)
    return system.R + np.swapaxes(Bd, -1, -2) @ opt.P[1:] @ Bd


def regret_terms(system, opt, x, u):
    """``[..., T]``: ``(u_t - u*_t(x_t))' S_t (u_t - u*_t(x_t))`` along ``x [..., T+1, n]``, ``u [..., T, m]``; they sum to the regret."""
    S = opt_hessians(system, opt)
    e = u + (opt.K @ x[..., :-1, :, None])[..., 0] + opt.kff
    return np.einsum("...tm,tmq,...tq->...t", e, S, e)


def path_terms(system, opt, K, kff, x):
    """Each candidate's law ``u = -K x - kff`` (``K [S, C, T, m, n]``, ``kff [S, C, T, m]``) against the rule's closed
    loop ``x [S, T+1, n]``, exactly (OPT's law and ``S_t``): ``(own, path, along)``, each ``[S, C]``.

    ``own``: the candidate's regret on its own closed loop from x_0 = 0 (its loss summed there, the module
    docstring's identity); ``along``: its exact loss summed along x; ``path``: ``sum_t ||(K_t - K*_t)(x_t -
    x^own_t)||^2_{S_t}``. Since ``pi(x) - u*(x) = pi(x^own) - u*(x^own) - (K - K*)(x - x^own)``, Minkowski's
    inequality gives ``along <= (sqrt(own) + sqrt(path))^2``: how much worse a candidate's loss along the rule's path
    can be than its own regret, through its gain's error where the two paths part (0 with OPT's own gain).
    """
    H = opt_hessians(system, opt)
    S, C, T, m, n = K.shape
    own_x = np.zeros((S, C, T + 1, n))
    with np.errstate(invalid="ignore", over="ignore"):
        for t in range(T):
            u = -(K[:, :, t] @ own_x[:, :, t, :, None])[..., 0] - kff[:, :, t]
            own_x[:, :, t + 1] = ltv_system.step(system, t, own_x[:, :, t], u)

        def gap(states):  # pi(x) - u*(x) at states [S, C, T, n]
            return (-(K @ states[..., None])[..., 0] - kff + (opt.K @ states[..., None])[..., 0] + opt.kff)

        def summed(e):
            return np.einsum("sctm,tmq,sctq->sc", e, H, e)

        rule_x = np.broadcast_to(x[:, None, :-1], own_x[:, :, :-1].shape)  # the rule's states, for every candidate
        drift = ((K - opt.K) @ (rule_x - own_x[:, :, :-1])[..., None])[..., 0]
        return summed(gap(own_x[:, :, :-1])), summed(drift), summed(gap(rule_x))


def truncated_opt(system, D, terminal_cost="myopic"):
    """``(K [T, m, n], kff [T, m], S [T, m, m])``: the first input's law and Hessian of the D-step window on the true
    data at every solve (the rest of the episode where that is shorter), ``mpc.window_gains``."""
    perfect = ltv_system.Predictions(base=ltv_system.step_data(system), k=min(D, system.T), layout=system.layout)
    K, kff, S = mpc.window_gains(perfect, system.variant, terminal_cost, hessians=True)
    return K, kff, S


def closed_loop_delay(system, opt):
    """The delay D of OPT's closed loop ``F_t = A_t - B_t K_t`` on ``system``."""
    Ad, Bd, _ = ltv_system.discretize(system.A, system.B, system.w, system.variant)
    return delay(Ad - Bd @ opt.K)


def hedge_laws(system, opt, K, kff, learner, terminal_cost="myopic", prices=None):
    """Hedge over the candidates' affine laws ``u = -K x - kff`` (``K [S, C, T, m, n]``, ``kff [S, C, T, m]``), one episode.

    The closed loop of the weighted mean of the laws from x_0 = 0, every episode of the batch [S] at
    once; ``learner`` (a :class:`Learner` of the batch) carries what was learned between episodes.
    Returns ``(x [S, T+1, n], u [S, T, m], weights [S, T, C], D, truncation [S])``.
    """
    S, C, T, m, n = K.shape
    D = closed_loop_delay(system, opt)
    Kd, kffd, Hd = truncated_opt(system, D, terminal_cost)
    prices = np.zeros(C) if prices is None else np.asarray(prices, float)
    x, u = np.zeros((S, T + 1, n)), np.zeros((S, T, m))
    proposed, weights = np.zeros((S, T, C, m)), np.zeros((S, T, C))

    def loss(s):
        """``[S, C]``: the learned losses of step s (the D-step window's first input and Hessian)."""
        e = proposed[:, s] + (Kd[s] @ x[:, s, :, None])[:, None, :, 0] + kffd[s]
        out = np.einsum("scm,mq,scq->sc", e, Hd[s], e) + prices
        return np.where(np.isfinite(out), out, np.inf)

    learner.start(D)
    with np.errstate(invalid="ignore", over="ignore"):
        for t in range(T):
            if t >= D:
                learner.reveal(t - D, loss(t - D))
            p = learner.decide(t)
            proposed[:, t] = -(K[:, :, t] @ x[:, t, None, :, None])[..., 0] - kff[:, :, t]
            u[:, t] = np.where(p[..., None] > 0, p[..., None] * proposed[:, t], 0.0).sum(axis=1)
            weights[:, t] = p
            x[:, t + 1] = ltv_system.step(system, t, x[:, t], u[:, t])
        for s in range(max(T - D, 0), T):  # the episode's end: every window complete
            learner.reveal(s, loss(s))
        e = u + (Kd @ x[:, :-1, :, None])[..., 0] + kffd
        truncation = regret_terms(system, opt, x, u).sum(axis=-1) - np.einsum("stm,tmq,stq->s", e, Hd, e)
    return x, u, weights, D, truncation
