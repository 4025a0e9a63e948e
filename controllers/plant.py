"""The time-invariant plant of the GAPS/BAPS benchmark: its episodes, closed loops and costs, and their bench.

The setting (the GAPS/BAPS benchmark of Lin, Preiss, Anand, Li, Yue, Wierman, NeurIPS 2023): a
time-invariant LQ system ``x+ = A x + B u + w_t`` with cost ``sum x'Qx + u'Ru + x_T' P x_T``, P
the DARE matrix, and at every step t predictions ``what[t, i]`` of ``w_{t+i}``, i < K (the largest
horizon of HORIZONS; none past T). Every controller here applies

    u_t = -K_lqr x_t - sum_{i<K} M_i wtilde[t, i],      M_i = (R + B'PB)^-1 B' (F')^i P,

with F = A - B K_lqr and ``wtilde`` its own reading of the predictions: MPC of horizon k with the
terminal cost P is ``wtilde = what`` for i < k and 0 beyond (exact, also where the window is cut
at T), OPT is ``wtilde = w`` for every i < T - t. So the regret has an exact form: with
``delta_t = sum_i (F')^i P (wtilde[t, i] - w_{t+i})`` (i over the whole remaining episode),

    cost - cost(OPT) = sum_t delta_t' H delta_t,      H = B (R + B'PB)^-1 B',

which the project's own rules use as their objective.

The controllers of this plant (``published``, ``own``) read an :class:`Episode`: the plant, the true
``w [T, n]`` and the predictions ``what [T, K, n]``; each returns an :class:`Outcome`. Everything
but GAPS is a closed loop with an input sequence known before the states, computed in blocks
(:func:`rollout`). :class:`Fixed` is MPC of horizon k (k = 0: the LQR law).

:class:`Bench` runs the controllers of ``controllers`` on this plant: per noise seed, its
EPISODES one after another (built one at a time: at T = 10^6 one holds 224 MB of predictions),
every controller on the same episode.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_discrete_are

import controllers
import ltv_system
import mpc

TRACE_POINTS = 200  # times at which a row's chosen horizon and trusts are kept (results' arrays)
# Memory and time of the controllers of a time-invariant system, estimates for the budget check
# (harness/budget.py): run_adaptive_horizon.py --episode_length=100000 (16 controllers, K = 7) peaked at 442 MB
# in 9.4 s here, with --episodes=3 at 530 MB in 34 s (/usr/bin/time -v, issue 25).
STEP_BYTES = 3000  # per step of an episode: its predictions, every controller's working arrays
KEPT_STEP_BYTES = 28  # per step, controller and episode: what a controller keeps of every episode (its inputs)
CONTROLLER_STEP_SECONDS = 7e-6  # per step, controller and episode
NEED = "the controllers need a time-invariant discrete system with target 0 and the DARE terminal cost"


@dataclass(frozen=True)
class Plant:
    """The time-invariant LQ data a controller knows, and what follows from it."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray

    def __post_init__(self):
        P = solve_discrete_are(self.A, self.B, self.Q, self.R)
        S = self.R + self.B.T @ P @ self.B
        K = np.linalg.solve(S, self.B.T @ P @ self.A)
        for name, value in {"P": P, "K": K, "F": self.A - self.B @ K, "S": S,
                            "H": self.B @ np.linalg.solve(S, self.B.T)}.items():
            object.__setattr__(self, name, value)

    @classmethod
    def of(cls, system):
        """The plant of an ``ltv_system.LTVSystem`` that is time-invariant, discrete, regulated to 0, with terminal cost P.

        Otherwise ValueError ``"<NEED>: <why not>"``.
        """
        fields = {"A": system.A, "B": system.B, "Q": system.Q[:-1], "R": system.R}
        varying = [name for name, M in fields.items() if np.ptp(M, axis=0).max() > 0]
        if system.variant != "paper-text":
            why = f"its variant {system.variant!r} is a continuous model (Euler steps)"
        elif varying:
            why = f"its {', '.join(varying)} vary over time"
        elif np.any(system.xbar):
            why = "its target xbar is not 0"
        else:
            plant = cls(*(M[0].copy() for M in fields.values()))
            if np.allclose(system.Q[-1], plant.P, rtol=1e-9, atol=1e-12):
                return plant
            why = "its terminal cost is not the DARE matrix P"
        raise ValueError(f"{NEED}: {why}")

    def gains(self, K):
        """``M [K, m, n]``: ``M_i = S^-1 B' (F')^i P``, the feedforward gain of lookahead i."""
        G, out = self.P, []
        for _ in range(K):
            out.append(np.linalg.solve(self.S, self.B.T @ G))
            G = self.F.T @ G
        return np.array(out).reshape((K,) + self.B.T.shape)

    def contraction(self, powers=100):
        """``(rho, C)`` with ``||F^j|| <= C rho^j``: spectral radius, max of the first ``powers`` ratios."""
        rho = np.abs(np.linalg.eigvals(self.F)).max()
        norms, Fj = [], np.eye(len(self.F))
        for _ in range(powers):
            norms.append(np.linalg.norm(Fj, 2))
            Fj = self.F @ Fj
        return rho, float(np.max(np.array(norms) / rho ** np.arange(powers)))


def rollout(F, d, x0=None, block=32):
    """States of ``x_{t+1} = F x_t + d_t`` from ``x_0 = x0`` (0): ``x [T+1, n, ...]`` for ``d [T, n, ...]``.

    Exact up to round-off and fast: the steps are taken in blocks of ``block``; the response of a
    block to its own d is one product with the block's Toeplitz matrix of F's powers for all
    blocks at once, the recursion runs over the blocks' end states only, and the response to every
    block's start state is again one product.
    """
    T, n, rest = d.shape[0], d.shape[1], d.shape[2:]
    L = max(1, min(block, T))
    r = int(np.prod(rest))
    toeplitz, powers = _block_operators(F, L)
    blocks = -(-T // L)
    padded = np.zeros((blocks * L, n, r))
    padded[:T] = d.reshape(T, n, r)
    flat = padded.reshape(blocks, L * n, r).transpose(1, 0, 2).reshape(L * n, blocks * r)
    forced = (toeplitz @ flat).reshape(L, n, blocks, r)  # response to the block's own d, from 0
    starts = np.empty((blocks, n, r))
    starts[0] = 0.0 if x0 is None else np.asarray(x0, dtype=float).reshape(n, r)
    FL = powers[L - 1]
    for b in range(1, blocks):
        starts[b] = FL @ starts[b - 1] + forced[L - 1, :, b - 1]
    free = (powers.reshape(L * n, n) @ starts.transpose(1, 0, 2).reshape(n, blocks * r)).reshape(L, n, blocks, r)
    states = (free + forced).transpose(2, 0, 1, 3).reshape(blocks * L, n, r)[:T]
    x = np.empty((T + 1, n, r))
    x[0], x[1:] = starts[0], states
    return x.reshape((T + 1, n) + rest)


_OPERATORS = {}  # (F, block) -> the block's Toeplitz matrix and F's powers (rollout), a few kept


def _block_operators(F, L):
    """``(toeplitz [L n, L n], powers [L, n, n])``: ``powers[j] = F^(j+1)``; ``toeplitz`` maps a block's d to its states."""
    key = (F.tobytes(), F.shape, L)
    if key not in _OPERATORS:
        n = F.shape[0]
        powers = [np.eye(n)]
        for _ in range(L):
            powers.append(F @ powers[-1])
        powers = np.array(powers)  # [L + 1, n, n]
        lag = np.arange(L)[:, None] - np.arange(L)[None, :]  # state j + 1 of the block responds to d_i, i <= j
        toeplitz = (powers[np.maximum(lag, 0)] * (lag >= 0)[:, :, None, None]).transpose(0, 2, 1, 3)
        if len(_OPERATORS) >= 16:
            _OPERATORS.clear()
        _OPERATORS[key] = toeplitz.reshape(L * n, L * n), powers[1:]
    return _OPERATORS[key]


def cost_to_go_inputs(plant, w):
    """OPT's feedforward: ``v_t = sum_{i >= 0} (F')^i P w_{t+i}`` over the episode, ``[T, n]``."""
    backward = rollout(plant.F.T, w[::-1] @ plant.P)  # v_t = P w_t + F' v_{t+1}, run from t = T-1 down
    return backward[1:][::-1]


@dataclass
class Episode:
    """One episode: the plant, true disturbances ``w [T, n]`` and predictions ``what [T, K, n]`` (0 past T)."""

    plant: Plant
    w: np.ndarray
    what: np.ndarray
    _fixed: dict = field(default_factory=dict, repr=False)  # horizon -> (x, u, cost, f) of fixed-k, computed once

    def fixed_run(self, k):
        """``(x [T+1, n], u [T, m], f [T, m], cost)`` of MPC with horizon k, computed once per episode."""
        if k not in self._fixed:
            M = self.plant.gains(max(k, 1))
            f = -np.einsum("tin,imn->tm", self.what[:, :k], M[:k]) if k else np.zeros((self.T, M.shape[1]))
            self._fixed[k] = ltv_system.read_only(closed_loop(self, f) + (f,))
        x, u, cost, f = self._fixed[k]
        return x, u, f, cost

    def fixed_cost(self, k):
        return self.fixed_run(k)[3]

    @property
    def T(self):
        return self.w.shape[0]

    @property
    def K(self):
        return self.what.shape[1]


def closed_loop(episode, f):
    """States, inputs and cost of ``u_t = -K_lqr x_t + f_t`` (``f [T, m]``), from x_0 = 0."""
    p = episode.plant
    x = rollout(p.F, f @ p.B.T + episode.w)
    u = f - x[:-1] @ p.K.T
    return x, u, trajectory_cost(p, x, u)


def trajectory_cost(plant, x, u):
    """The true cost ``sum_t x_t'Q x_t + u_t'R u_t + x_T'P x_T`` of states ``x [T+1, n]`` and inputs ``u [T, m]``."""
    return stage_costs(plant, x, u).sum() + x[-1] @ plant.P @ x[-1]


def stage_costs(plant, x, u):
    """``x_t'Q x_t + u_t'R u_t`` for t < T."""
    return ((x[:-1] @ plant.Q) * x[:-1]).sum(axis=1) + ((u @ plant.R) * u).sum(axis=1)


def feedforward(episode, wtilde):
    """``f_t = -sum_i M_i wtilde[t, i]`` for ``wtilde [T, K, n]``."""
    T, K, n = wtilde.shape
    M = episode.plant.gains(K)  # [K, m, n]
    return -(wtilde.reshape(T, K * n) @ M.transpose(0, 2, 1).reshape(K * n, -1))


def opt_cost(episode):
    """Cost of OPT, the offline optimum with the true w."""
    p = episode.plant
    f = -cost_to_go_inputs(p, episode.w) @ np.linalg.solve(p.S, p.B.T).T
    return closed_loop(episode, f)[2]


def trace_times(T):
    """The steps at which a controller's horizon and trusts are kept: TRACE_POINTS, evenly spread."""
    return np.unique(np.linspace(0, T - 1, TRACE_POINTS).round().astype(int))


@dataclass
class Outcome:
    """What one episode of a controller gives: the states and inputs it played, its horizon / trusts at
    :func:`trace_times`. The bench computes the cost from ``x`` and ``u`` (:meth:`Bench.cost`)."""

    x: np.ndarray  # [T+1, n] the states of its closed loop, from x_0 = 0
    u: np.ndarray  # [T, m] the applied inputs
    horizon: np.ndarray  # [points] the horizon in force (NaN: the controller does not pick one)
    trust: np.ndarray  # [points, K] the trust of every lookahead (NaN: not a per-lookahead trust)
    final: np.ndarray = None  # [K] the trusts the controller ends the episode with, if it learns trusts (GAPS)
    extra: dict = None  # further columns of the controller's row (hedge: its guarantee, checked)


def masked(K, k):
    """``[K]``: 1 for the lookaheads < k that horizon k trusts, 0 beyond."""
    return (np.arange(K) < k).astype(float)


class Fixed:
    """MPC of a fixed horizon k (module docstring)."""

    def __init__(self, k, K, context):
        if not 0 <= k <= K:
            raise ValueError(f"fixed-{k}: the horizon must be within 0..{K}, the largest of HORIZONS")
        self.k = k

    def run(self, episode):
        times = trace_times(episode.T)
        x, u, _, _ = episode.fixed_run(self.k)
        return Outcome(x, u, np.full(times.size, float(self.k)), np.tile(masked(episode.K, self.k), (times.size, 1)))


def cost_scale(episode):
    """The published code's scale of stage costs: 1 / max over horizons 0..K of (cost of fixed-k) / T."""
    return episode.T / max(episode.fixed_cost(k) for k in range(episode.K + 1))


def predicted_disturbances(system, draws, eps, block=2**16):
    """``what [T, K, n]``: ``w_{t+i} + eps * errors`` of every solve t and lookahead i < K, 0 past T.

    ``draws``: an error source of ``noise_models`` for one episode of ``system`` (batch
    ``[1, 1, 1]``) with noise type "disturbance" or "none", e.g.
    ``noise_models.draws(model, system, K, ("disturbance",), (seed,))``; taken ``block`` solves at a time.
    """
    w, K = system.w, draws.k
    T, n = w.shape
    if draws.columns not in (system.layout.slices["w"], slice(0, 0)):
        raise ValueError("the adaptive controllers read predictions of w only: errors on other data are not supported")
    lookahead = np.arange(K)[None, :]
    out = np.zeros((T, K, n))
    for t0 in range(0, T, block):
        t1 = min(t0 + block, T)
        steps = np.arange(t0, t1)[:, None] + lookahead
        inside = steps < T
        errors = draws.solves(t0, t1).reshape(t1 - t0, K, -1) if draws.columns.stop else 0.0
        out[t0:t1] = np.where(inside[..., None], w[np.minimum(steps, T - 1)] + eps * errors, 0.0)
    return out


def windows(episode):
    """The true ``w_{t..t+K-1}`` of every solve, ``[T, K, n]`` (0 past T)."""
    T, K = episode.T, episode.K
    lookahead = np.arange(T)[:, None] + np.arange(K)[None, :]
    return np.where((lookahead < T)[..., None], episode.w[np.minimum(lookahead, T - 1)], 0.0)




class Bench:
    """The episodes of a time-invariant plant for ``controllers.play``, one noise seed at a time, and their rows.

    ``context``: a ``controllers.Context`` of kind "plant". OPT and the LQR law's cost are the
    plant's (:func:`opt_cost`, ``fixed_cost(0)``) on the true w, the same in every episode.
    """

    @staticmethod
    def refuse(context):
        """Why these settings cannot run on the plant (naming the setting), or None."""
        s = context.settings
        if s["TERMINAL_COST"] != "dare":
            return f"TERMINAL_COST: the controllers of a time-invariant system assume 'dare', got {s['TERMINAL_COST']!r}"
        other = [name for name in s["NOISE_TYPES"] if name not in ("none", "disturbance")]
        if other:
            return (f"NOISE_TYPES: {other[0]!r} is not one of ('none', 'disturbance'): the controllers of a "
                    "time-invariant system read predictions of w only")
        return None

    def __init__(self, context, classes):
        self.context = context
        self.system = context.system
        self.plant = ltv_system.read_only(Plant.of(self.system))
        T, n = self.system.w.shape
        truth = Episode(self.plant, self.system.w, np.zeros((T, 1, n)))  # the same w in every episode
        self.opt, self.lqr = opt_cost(truth), truth.fixed_cost(0)

    def batches(self):
        """One batch per noise seed: its episodes run one after another."""
        return [(seed,) for seed in self.context.settings["SEEDS"]]

    def episodes(self, batch):
        """The episodes of one seed, built one at a time; what a controller reads of them is read-only."""
        (seed,) = batch
        K = max(self.context.horizons)
        for e in range(self.context.settings["EPISODES"]):
            what = ltv_system.read_only(np.asarray(self.context.predictions.disturbances(self.system, K, seed, e), float))
            yield Episode(self.plant, self.system.w, what)

    def cost(self, name, outcome):
        """The true cost of the states and inputs of controller ``name``'s ``outcome``, checked
        (``controllers.applied``): the bench's own measure, whatever the controller computed."""
        T, n = self.system.w.shape
        p = self.plant
        x, u = controllers.applied(name, outcome, ((T + 1, n), (T, p.B.shape[1])),
                                   lambda x, u: x[:-1] @ p.A.T + u @ p.B.T + self.system.w)
        with np.errstate(over="ignore", invalid="ignore"):
            return float(trajectory_cost(p, x, u))

    def rows(self, name, batch, outcomes):
        """``(rows, traces)`` of one controller's :class:`Outcome` of every episode of one seed."""
        (seed,) = batch
        times = trace_times(self.system.T)
        rows, traces = [], []
        for e, outcome in enumerate(outcomes):
            cost = self.cost(name, outcome)
            rows.append(controllers.row(name, {
                "controller": name, **self.context.labels, "seed": seed, "episode": e, "cost": cost,
                "cost_vs_lqr": cost / self.lqr, "opt_cost": self.opt, "regret": cost - self.opt,
                "diverged": bool(mpc.diverged_costs(cost, self.opt))}, outcome.extra))
            traces.append({"time": times, "horizon": outcome.horizon, "trust": outcome.trust})
        return rows, traces


def why_not(system):
    """None if ``system`` (an ``ltv_system.LTVSystem``) is a plant of :class:`Plant`, else why not (one line)."""
    try:
        Plant.of(system)
    except ValueError as error:
        return str(error).removeprefix(f"{NEED}: ")
    return None
