"""The published online controllers on a time-varying system: BAPS, GAPS and self-tuning lambda on MPC windows.

``published`` implements BAPS, GAPS and self-tuning lambda-confident control as their papers and
code state them, for a time-invariant plant: the LQR closed loop ``F``, the feedforward gains
``M_i = S^-1 B' (F')^i P`` and the contraction ``||F^j|| <= C rho^j``. Here each is written on the
first-input gains of the system's own MPC windows instead (``mpc.window_gains``), so that they run
on the paper's time-varying system with its terminal cost:

- the closed loop ``F_t = Ad_t - Bd_t K_t`` of MPC of the longest horizon on the true data, and
  ``(rho, C)`` with ``||F_{t+j-1} ... F_t|| <= C rho^j`` over the episode's steps t and lags
  j < 100, rho the decay rate of these products (:func:`contraction`);
- that window's feedforward with every predicted disturbance 0, ``kff0_t``, its sensitivity to the
  predicted disturbance of lookahead j, ``G_{t,j} = d kff_t / d w_{t+j}`` (exact: the feedforward
  is affine in the disturbances), and the Hessian ``H_t`` of its cost in the first input
  (:func:`sensitivities`). The input that trusts lookahead j by ``theta_j`` is
  ``u_t = -K_t x_t - kff0_t - sum_j theta_j G_{t,j} what[t, j]``.

The rules, as ``published`` states them, with these in place of their time-invariant counterparts:

- ``baps`` (:class:`Baps`): EXP3 over the arms HORIZONS, each a fixed-horizon MPC (its gains from
  that horizon's predictions), in batches of ``2 (C/(1-rho))^(2/3) (T/(N log N))^(1/3)`` steps,
  rate ``(C/(1-rho) N T^2)^(-1/3) (log N)^(2/3)``, loss of a batch its stage costs times
  ``T / max_k (cost of fixed-k)`` (the published code's scale, from the fixed horizons' costs of
  the same episode: hindsight), arms drawn by ``numpy.random.default_rng(1).choice``.
- ``gaps`` (:class:`Gaps`): the trusts ``theta`` from 0, online gradient descent on the scaled
  stage cost with the gradient through the last ``L = int(log T / (2 log(1/rho)) + 1)`` inputs,
  rate ``(1-rho)^(5/2) / sqrt(T)``, projected on [0, 1]; ``gaps-final`` replays the final trusts.
- ``self-tuning-lambda`` (:class:`SelfTuningLambda`): ``theta_j = lambda_t`` for every j,
  ``lambda_t = clip(sum_s a_s' H_s ahat_s / sum_s ahat_s' H_s ahat_s, 0, 1)`` with
  ``a_s = sum_j G_{s,j} w_{s+j}`` over the lookaheads of solve s revealed by t (``ahat_s`` with
  its predictions), 1 until two steps are revealed; the sums are kept between episodes.

On a time-invariant system with the DARE terminal cost these quantities are ``plant``'s:
``K_t = K_lqr``, ``F_t = F``, ``G_{t,j} = M_j``, ``H_t = R + B'PB`` and ``a_s' H_s ahat_s =
eta_s' B S^-1 B' etahat_s``, so the controllers here reproduce ``published``'s to round-off on the
GAPS benchmark (tested). GAPS and self-tuning lambda trust predicted disturbances only: they run
with disturbance errors, not with errors in all data; BAPS runs with either.

A controller is one object per seed that runs that seed's episodes one after another and keeps
what it learned (:meth:`run`, on an :class:`Episode`); each returns the applied ``x, u``.
"""

from dataclasses import dataclass
import hashlib

import numpy as np

from controllers import published
import ltv_system
import mpc

CONTRACTION_LAGS = 100  # lags j of ||F_{t+j-1} ... F_t|| over which C is taken (plant: 100 powers of F)
UNIT_BATCH = 16  # unit disturbances whose windows are solved together (sensitivities)
# CPU seconds per step and seed of each rule here, its closed loop and its contraction included (the building's
# year, n = 2, m = 1, on this project's 2-core machine): what run_adaptive_horizon.py's estimate adds per chunk
RULE_STEP_SECONDS = {"baps": 1.5e-4, "gaps": 2.5e-4, "gaps-final": 3e-5, "self-tuning-lambda": 1e-4}


@dataclass(frozen=True)
class Sensitivities:
    """MPC of one horizon on a system's true data, as the trust-based rules read it (module docstring)."""

    K: np.ndarray  # [T, m, n] first-input feedback
    kff0: np.ndarray  # [T, m] feedforward with every predicted disturbance 0
    G: np.ndarray  # [T, k, m, n] d kff_t / d w_{t+j} (0 where t + j >= T)
    H: np.ndarray  # [T, m, m] Hessian of the window cost in its first input
    F: np.ndarray  # [T, n, n] closed loop Ad_t - Bd_t K_t
    Bd: np.ndarray  # [T, n, m] discrete input matrices


_LAST = {}  # the last sensitivities made in this process, by the digest of what they are made from


def sensitivities(system, k, terminal_cost="myopic", opt=None):
    """:class:`Sensitivities` of MPC of horizon k on ``system``'s true data with ``terminal_cost``.

    They depend on the true data alone, not on the predictions: the last ones made are kept for
    the process, so that the chunks of one system (one per forecaster or noise setting) make them once.
    """
    base = ltv_system.step_data(system)
    key = _key(system, base, k, terminal_cost, opt)
    if key not in _LAST:
        _LAST.clear()
        _LAST[key] = _sensitivities(system, base, k, terminal_cost, opt)
    return _LAST[key]


def _key(system, base, k, terminal_cost, opt):
    """What MPC of horizon k on ``system``'s true data ``base`` is made from, as a key of this process's memos."""
    digest = hashlib.sha256(np.ascontiguousarray(base).tobytes())
    for part in (system.A, system.B, system.w) + ((opt.P, opt.p) if terminal_cost == "oracle" else ()):
        digest.update(np.ascontiguousarray(part, dtype=float).tobytes())
    return digest.hexdigest(), str(system.variant), int(k), terminal_cost


def _sensitivities(system, base, k, terminal_cost, opt):
    layout, T = system.layout, system.T
    base = base.copy()
    base[:, layout.slices["w"]] = 0.0
    K, kff0, H = mpc.window_gains(ltv_system.Predictions(base=base, k=k, layout=layout), system.variant,
                                  terminal_cost, opt, hessians=True)
    n = layout.n
    units = [(j, e) for j in range(k) for e in range(n)]
    G = np.zeros((T, k, layout.m, n))
    for first in range(0, len(units), UNIT_BATCH):
        batch = units[first: first + UNIT_BATCH]
        errors = _UnitDisturbances(batch, T, k, layout.slices["w"])
        _, kff = mpc.window_gains(ltv_system.Predictions(base=base, k=k, layout=layout, errors=errors, scale=1.0),
                                  system.variant, terminal_cost, opt)
        for b, (j, e) in enumerate(batch):
            G[:, j, :, e] = kff[b] - kff0  # rows t >= T - j stay 0: no step t + j in their window
    Ad, Bd, _ = ltv_system.discretize(system.A, system.B, system.w, system.variant)
    return Sensitivities(K=K, kff0=kff0, G=G, H=H, F=Ad - Bd @ K, Bd=Bd)


def sensitivities_cost(T, k, n, m, size):
    """``(peak bytes, seconds)`` of :func:`sensitivities` for T steps at horizon k (n states, m inputs, ``size``
    entries of a step's data), made once per system in a process: the windows of its k n unit disturbances."""
    batches = -(-k * n // UNIT_BATCH)
    _, seconds = mpc.run_estimate(UNIT_BATCH, 0, T, k, 0, size)
    return sensitivities_bytes(T, k, n, m, size), (batches + 1) * seconds


def sensitivities_bytes(T, k, n, m, size):
    """Bytes :func:`sensitivities` holds for T steps at horizon k (n states, m inputs, ``size`` entries of a step's
    data): its arrays, the window gains of a batch of UNIT_BATCH unit disturbances (``mpc.window_gains``: the
    feedforward of every solve) and a block of their errors (at most ``ltv_system.BLOCK_BYTES``)."""
    arrays = 8 * T * (k * m * n + 2 * m * n + 2 * m * m + n * n + n * m)
    gains = 8 * (UNIT_BATCH + 2) * T * (m * n + m) + 8 * T * size * 3
    return arrays + gains + min(8 * UNIT_BATCH * T * k * n, ltv_system.BLOCK_BYTES)


@dataclass(frozen=True)
class _UnitDisturbances:
    """The errors of a batch of unit disturbances, ``(lookahead j, entry e)`` each: 1 at lookahead j, entry e of w of
    every solve; an error source of ``ltv_system.Predictions`` (a block of solves at a time, only w's columns)."""

    units: list
    T: int
    k: int
    columns: slice

    @property
    def batch_shape(self):
        return (len(self.units),)

    def solves(self, t0, t1):
        out = np.zeros((len(self.units), t1 - t0, self.k, self.columns.stop - self.columns.start))
        for b, (j, e) in enumerate(self.units):
            out[b, :, j, e] = 1.0
        return out


def closed_loop(system, k, terminal_cost="myopic", opt=None):
    """``F [T, n, n]``: the closed loop ``Ad_t - Bd_t K_t`` of MPC of horizon k on ``system``'s true data.

    The last one made is kept for the process: each published controller's check, and hedge's for
    each of its candidates, asks for the same one (with the "dare" terminal cost a DARE per step).
    """
    base = ltv_system.step_data(system)
    key = _key(system, base, k, terminal_cost, opt)
    if key not in _LOOPS:
        _LOOPS.clear()
        predictions = ltv_system.Predictions(base=base, k=k, layout=system.layout)
        K, _ = mpc.window_gains(predictions, system.variant, terminal_cost, opt)
        Ad, Bd, _ = ltv_system.discretize(system.A, system.B, system.w, system.variant)
        _LOOPS[key] = Ad - Bd @ K
        _LOOPS[key].setflags(write=False)  # shared by every caller in the process
    return _LOOPS[key]


_LOOPS = {}  # the last closed loop made in this process, by the digest of what it is made from
_CONTRACTIONS = {}  # (digest of F, lags) -> (rho, C), in this process: the same closed loop in every chunk and check


def contraction(F, lags=CONTRACTION_LAGS):
    """``(rho, C)`` with ``||F_{t+j-1} ... F_t||_2 <= C rho^j`` over the steps t and lags ``j < lags`` of the episode.

    Made once per closed loop and process (the norms of T products per lag: half a second at T = 8400),
    as every chunk of a system and each controller's check asks for the same one.

    ``rho`` is the decay rate ``lim_j max_t ||F_{t+j-1} ... F_t||^(1/j)``: for a constant closed loop
    its spectral radius (Gelfand's formula: ``plant.Plant.contraction``'s rho), else estimated at
    the longest lag the episode holds; C is the largest ratio. The closed loop of a time-varying
    system may contract although single F_t do not (the paper's published variant: spectral radii
    up to 1.03, products decaying at 0.92 per step over 99 lags). Raises ValueError when rho >= 1.
    """
    key = (hashlib.sha256(np.ascontiguousarray(F, dtype=float).tobytes()).hexdigest(), F.shape, int(lags))
    if key not in _CONTRACTIONS:
        if len(_CONTRACTIONS) >= 8:
            _CONTRACTIONS.clear()
        _CONTRACTIONS[key] = _contraction(F, lags)
    return _CONTRACTIONS[key]


def _contraction(F, lags):
    T, n = F.shape[0], F.shape[-1]
    product, norms = np.broadcast_to(np.eye(n), (T, n, n)), [1.0]
    for j in range(1, min(lags, T + 1)):
        product = F[j - 1:] @ product[: T - j + 1]  # F_{t+j-1} ... F_t for the steps t <= T - j
        norms.append(float(np.linalg.norm(product, 2, axis=(-2, -1)).max()))
    norms = np.array(norms)
    if np.allclose(F, F[0], rtol=1e-12, atol=1e-14 * np.abs(F[0]).max()):  # constant to round-off
        rho = float(np.abs(np.linalg.eigvals(F[0])).max())
    else:
        rho = float(norms[-1] ** (1.0 / (norms.size - 1))) if norms.size > 1 else 0.0
    if not rho < 1.0:
        raise ValueError(f"the closed loop of the longest horizon does not contract (decay rate rho = {rho:.4g} "
                         ">= 1): BAPS and GAPS need rho < 1")
    rho = max(rho, np.finfo(float).eps)  # a closed loop that reaches 0 (deadbeat): the bound still holds
    return rho, float(np.max(norms / rho ** np.arange(norms.size)))


@dataclass(frozen=True)
class Episode:
    """One episode of one seed as the controllers here see it."""

    system: object  # the true system (ltv_system.LTVSystem), stepped by ltv_system.step
    K: np.ndarray  # [arms, T, m, n] first-input gains of each arm's fixed-horizon MPC (u = -K x - kff)
    kff: np.ndarray  # [arms, T, m]
    cost: np.ndarray  # [arms] the true cost of each arm's fixed-horizon episode
    window: Sensitivities  # the longest horizon's, on the true data
    what: np.ndarray = None  # [T, k, n] the predicted disturbances of the longest horizon (GAPS, lambda)

    @property
    def T(self):
        return self.system.T

    def scale(self):
        """The published code's scale of stage costs: ``T / max_k (cost of fixed-k)``."""
        return self.T / self.cost.max()

    def stage_cost(self, t, x, u):
        e = x - self.system.xbar[t]
        return float(e @ self.system.Q[t] @ e + u @ self.system.R[t] @ u)

    def step(self, t, x, u):
        return ltv_system.step(self.system, t, x, u)

    def feedforward(self, theta):
        """``[T, m]``: ``kff0_t + sum_j theta[t, j] G_{t,j} what[t, j]`` for trusts ``theta [T, k]``."""
        return self.window.kff0 + np.einsum("tjmn,tjn,tj->tm", self.window.G, self.what, theta)

    def closed_loop(self, kff):
        """States ``[T + 1, n]`` and inputs ``[T, m]`` of ``u_t = -K_t x_t - kff_t`` (the longest window's K)."""
        return mpc.rollout_gains(self.system, self.window.K, kff)


class Baps:
    """EXP3 over the arms in batches (module docstring)."""

    def __init__(self, arms):
        self.arms = arms
        self.rng = np.random.default_rng(1)
        self.y = np.ones(arms)  # EXP3 weights, kept between episodes

    def run(self, episode):
        T, arms = episode.T, self.arms
        batch, rate = published.baps_schedule(*contraction(episode.window.F), arms, T)
        scale = episode.scale()
        n, m = episode.K.shape[-1], episode.K.shape[-2]
        x, u, arm_at = np.zeros((T + 1, n)), np.zeros((T, m)), np.zeros(T, int)
        t = 0
        while t < T:
            self.y /= self.y.sum()
            arm = self.rng.choice(arms, p=self.y)
            end = min(t + batch, T)
            loss = 0.0
            for s in range(t, end):
                u[s] = -episode.K[arm, s] @ x[s] - episode.kff[arm, s]
                x[s + 1] = episode.step(s, x[s], u[s])
                loss += episode.stage_cost(s, x[s], u[s])
            arm_at[t:end] = arm
            if not np.isfinite(loss):  # diverged: the rest of the episode is lost (mpc.evaluate flags it)
                x[end + 1:], u[end:], arm_at[end:] = np.nan, np.nan, arm
                break
            if end - t == batch and end < T:  # a full batch is fed back; the last partial one is not
                self.y[arm] *= np.exp(-rate * scale * loss / self.y[arm])
            t = end
        return x, u, arm_at


class Gaps:
    """Online gradient descent on per-lookahead trusts (module docstring)."""

    def __init__(self, k):
        self.theta = np.zeros(k)  # kept between episodes
        self.final = None

    def run(self, episode):
        T, w = episode.T, episode.window
        rho, _ = contraction(w.F)
        rate = (1.0 - rho) ** 2.5 / np.sqrt(T)
        L = int(np.log(T) / (2.0 * np.log(1.0 / rho)) + 1)
        scale = 2.0 * episode.scale()
        Phi = -np.einsum("tjmn,tjn->tmj", w.G, episode.what)  # du_t / dtheta [T, m, k]
        system = episode.system
        n = w.F.shape[-1]
        x, u = np.zeros((T + 1, n)), np.zeros((T, Phi.shape[1]))
        thetas = np.zeros((T, self.theta.size))
        theta = self.theta.copy()
        recent = []  # dx_t / dtheta through each of the last L inputs, [n, k] each
        for t in range(T):
            S = sum(recent) if recent else np.zeros((n, theta.size))
            thetas[t] = theta
            u[t] = -w.K[t] @ x[t] - w.kff0[t] + Phi[t] @ theta
            e = x[t] - system.xbar[t]
            gradient = scale * (S.T @ (system.Q[t] @ e) + (Phi[t] - w.K[t] @ S).T @ (system.R[t] @ u[t]))
            x[t + 1] = episode.step(t, x[t], u[t])
            recent = ([w.F[t] @ c for c in recent] + [w.Bd[t] @ Phi[t]])[-L:]
            theta = np.clip(theta - rate * gradient, 0.0, 1.0)
        self.theta = self.final = theta
        return x, u, thetas


class SelfTuningLambda:
    """One trust for all predictions, follow-the-leader (module docstring)."""

    def __init__(self, k):
        self.kept = (0.0, 0.0)  # the sums of the episodes before (published.leader_trusts)

    def run(self, episode):
        T, w = episode.T, episode.window
        k = w.G.shape[1]
        steps = np.arange(T)[:, None] + np.arange(k)[None, :]
        truth = np.where((steps < T)[..., None], episode.system.w[np.minimum(steps, T - 1)], 0.0)  # [T, k, n]
        a = np.cumsum(np.einsum("tjmn,tjn->jtm", w.G, truth), axis=0)  # [d - 1, T, m]: lookaheads < d
        ahat = np.cumsum(np.einsum("tjmn,tjn->jtm", w.G, episode.what), axis=0)
        inner = np.einsum("dtm,tmq,dtq->dt", a, w.H, ahat)  # [k, T]
        square = np.einsum("dtm,tmq,dtq->dt", ahat, w.H, ahat)
        lam, self.kept = published.leader_trusts(inner, square, self.kept)
        x, u = episode.closed_loop(episode.feedforward(np.broadcast_to(lam[:, None], (T, k))))
        return x, u, lam


def predicted_disturbances(predictions):
    """``[..., T, k, n]``: the disturbance every solve of ``predictions`` predicts at each lookahead, 0 past T."""
    T, k, columns = predictions.T, predictions.k, predictions.layout.slices["w"]
    block = predictions.block(0, T)
    out = np.zeros(predictions.batch_shape + (T, k, predictions.layout.n))
    for j in range(k):
        active = block.active(j)
        out[..., :active, j, :] = block.flat_offset(j)[..., columns]
    return out
