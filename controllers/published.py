"""BAPS, GAPS and self-tuning lambda-confident control on the time-invariant plant (``plant``), as published.

The plant, its closed loop ``F``, the gains ``M_i`` and the contraction ``||F^j|| <= C rho^j`` are
``plant``'s; the cost scale below is the published code's.

- ``baps``: EXP3 over the horizons 0..K in batches, as the published code runs it: batch
  ``2 (C/(1-rho))^(2/3) (T/(N log N))^(1/3)`` and rate ``(C/(1-rho) N T^2)^(-1/3) (log N)^(2/3)``
  (N = K + 1 arms, ``||F^j|| <= C rho^j``), loss of a batch its summed stage cost scaled by
  ``1 / max_k (cost of fixed-k / T)`` (a scale that code takes from the fixed horizons' costs in
  hindsight), arms drawn by ``numpy.random.default_rng(1).choice``.
- ``gaps``: a trust ``theta_i in [0, 1]`` per lookahead (``wtilde = theta * what``), from 0, by
  online gradient descent on the stage cost (the same scale) with the gradient through the last
  ``L = int(log T / (2 log(1/rho)) + 1)`` inputs, rate ``(1-rho)^(5/2) / sqrt(T)``, projected on
  [0, 1]. ``gaps-final``: its final trusts replayed from the start (the code's "GAPS rerun").
- ``self-tuning-lambda`` (Li et al., SIGMETRICS 2022): one trust lambda_t for all predictions,
  follow-the-leader ``clip(sum_s eta_s' H etahat_s / sum_s etahat_s' H etahat_s, 0, 1)`` with
  ``eta_s = sum_i (F')^i P w_{s+i}`` (and ``etahat_s`` with the predictions of solve s) over the
  steps revealed by t; lambda = 1 until two steps are revealed.
A controller is one object per seed that runs episodes one after another and keeps what it
learned between them (:meth:`run`); GAPS steps once per step, its sensitivities computed ahead.
"""

import numpy as np

from controllers.plant import Outcome, closed_loop, cost_scale, feedforward, rollout, stage_costs, trace_times, windows

GAPS_BLOCK = 2**16  # steps whose GAPS matrices are formed at once


def baps_schedule(rho, C, arms, T):
    """BAPS's batch length and EXP3 rate for ``||F^j|| <= C rho^j``, ``arms`` horizons and T steps (module docstring).

    The batch is at least one step (the formula can round to 0 for a closed loop that contracts fast).
    """
    growth = C / (1.0 - rho)
    batch = max(1, int(2 * growth ** (2 / 3) * (T / (arms * np.log(arms))) ** (1 / 3)))
    return batch, (growth * arms * T ** 2) ** (-1 / 3) * np.log(arms) ** (2 / 3)


class Baps:
    """EXP3 over the horizons 0..K in batches (module docstring)."""

    def __init__(self, K, context=None):
        self.arms = K + 1
        self.rng = np.random.default_rng(1)
        self.y = np.ones(self.arms)  # EXP3 weights, kept between episodes

    def run(self, episode):
        p, T, arms = episode.plant, episode.T, self.arms
        batch, rate = baps_schedule(*p.contraction(), arms, T)
        scale = cost_scale(episode)
        # Within a batch the state is that of the arm's fixed horizon run from 0, y_t, plus the
        # response to the difference at the batch's start: x_t = y_t + F^(t - t0) (x_t0 - y_t0).
        runs = [episode.fixed_run(k) for k in range(arms)]
        n = p.A.shape[0]
        powers = [np.eye(n)]
        for _ in range(batch):
            powers.append(p.F @ powers[-1])
        powers = np.array(powers).reshape(-1, n)  # [(batch + 1) n, n]
        x, u = np.zeros((T + 1, n)), np.zeros((T, p.B.shape[1]))
        arm_at = np.zeros(T, int)
        t = 0
        while t < T:
            self.y /= self.y.sum()
            arm = self.rng.choice(arms, p=self.y)
            end = min(t + batch, T)
            y, _, f, _ = runs[arm]
            x[t: end + 1] = y[t: end + 1] + (powers[: (end - t + 1) * n] @ (x[t] - y[t])).reshape(-1, n)
            u[t:end] = f[t:end] - x[t:end] @ p.K.T
            arm_at[t:end] = arm
            if end - t == batch and end < T:  # a full batch is fed back; the last partial one is not
                loss = scale * stage_costs(p, x[t: end + 1], u[t:end]).sum()
                self.y[arm] *= np.exp(-rate * loss / self.y[arm])
            t = end
        times = trace_times(T)
        horizon = arm_at[times].astype(float)
        return Outcome(x, u, horizon, (np.arange(episode.K)[None, :] < horizon[:, None]).astype(float))


class Gaps:
    """Online gradient descent on per-lookahead trusts (module docstring)."""

    def __init__(self, K, context=None):
        self.theta = np.zeros(K)  # kept between episodes
        self.final = None

    def run(self, episode):
        p, T, K = episode.plant, episode.T, episode.K
        rho, _ = p.contraction()
        rate = (1.0 - rho) ** 2.5 / np.sqrt(T)
        L = int(np.log(T) / (2.0 * np.log(1.0 / rho)) + 1)
        scale = cost_scale(episode)
        M = p.gains(K)
        Phi = -np.einsum("imn,tin->tmi", M, episode.what)  # du_t / dtheta [T, m, K]
        BPhi = np.einsum("am,tmi->tai", p.B, Phi)  # [T, n, K]
        # dx_t/dtheta through the last L inputs: S_t = sum_{j=1..L} F^(j-1) B Phi_{t-j}.
        full = rollout(p.F, BPhi)  # [T+1, n, K], all inputs
        FL = np.linalg.matrix_power(p.F, L)
        Qs, Rs = 2 * scale * p.Q, 2 * scale * p.R
        RK = Rs @ p.K
        n = p.A.shape[0]
        zs = np.zeros((T + 1, n + K))
        zs[0, n:] = self.theta
        w, dot, low, high = episode.w, np.dot, np.maximum, np.minimum
        for t0 in range(0, T, GAPS_BLOCK):  # the step's matrices a block of steps at a time (memory)
            t1 = min(t0 + GAPS_BLOCK, T)
            S = full[t0:t1].copy()
            late = np.arange(t0, t1) >= L
            S[late] -= FL @ full[np.arange(t0, t1)[late] - L]
            Phi_b, BPhi_b = Phi[t0:t1], BPhi[t0:t1]
            # The gradient of the scaled stage cost, G_t = x_t' Gx_t + theta_t' Gth_t (u_t = Phi_t theta - K x_t).
            Gx = (Qs + p.K.T @ RK) @ S - RK.T @ Phi_b  # [steps, n, K]
            Gth = Phi_b.transpose(0, 2, 1) @ (Rs @ Phi_b - RK @ S)  # [steps, K, K]
            # One step on z = (x_t, theta_t): theta_{t+1} = clip(theta_t - z' Gz_t), x_{t+1} = Z_t z + w_t.
            Gz = rate * np.concatenate([Gx, Gth], axis=1)  # [steps, n + K, K]
            Z = np.concatenate([np.broadcast_to(p.F, (t1 - t0, n, n)), BPhi_b], axis=2)  # [steps, n, n + K]
            for i, t in enumerate(range(t0, t1)):
                z, z_next = zs[t], zs[t + 1]
                z_next[n:] = high(low(z[n:] - dot(z, Gz[i]), 0.0), 1.0)
                z_next[:n] = dot(Z[i], z) + w[t]
        xs, thetas, theta = zs[:, :n], zs[:-1, n:], zs[-1, n:]
        times = trace_times(T)
        u = np.einsum("tmi,ti->tm", Phi, thetas) - xs[:-1] @ p.K.T
        self.theta = self.final = theta
        return Outcome(xs, u, np.full(times.size, np.nan), thetas[times], final=theta)


def _impacts(plant, values):
    """``sum_{i<d} (F')^i P values[t, i]`` for every d = 1..K: ``[K, T, n]`` (prefix sums over lookaheads)."""
    G, total, out = plant.P, 0.0, []
    for i in range(values.shape[1]):
        total = total + values[:, i] @ G.T
        out.append(total)
        G = plant.F.T @ G
    return np.array(out)


def leader_trusts(inner, square, kept):
    """Self-tuning lambda's follow-the-leader trust ``lambda [T]`` of every step of one episode.

    ``inner, square [K, T]``: row d - 1 holds, per solve s, ``eta' H etahat`` and ``etahat' H
    etahat`` over its first d lookaheads; ``kept``: ``(numerator, denominator)`` summed over the
    episodes before. At step t (w_0..w_{t-1} revealed) solve s < t is known to ``min(K, t - s)``
    lookaheads; lambda = 1 until two steps are revealed. Returns lambda and ``kept`` with this
    episode's whole windows added.
    """
    K, T = inner.shape
    full_num = np.concatenate([[0.0], np.cumsum(inner[K - 1])])
    full_den = np.concatenate([[0.0], np.cumsum(square[K - 1])])
    t = np.arange(T)
    complete = np.maximum(t - K + 1, 0)  # the solves s <= t - K
    num, den = kept[0] + full_num[complete], kept[1] + full_den[complete]
    for d in range(1, K):  # the solve s = t - d, known to d lookaheads
        num[d:] += inner[d - 1, : T - d]
        den[d:] += square[d - 1, : T - d]
    learned = (t >= 2) | (kept[1] > 0)
    lam = np.ones(T)
    np.divide(num, den, out=lam, where=learned & (den > 0))
    return np.clip(lam, 0.0, 1.0), (kept[0] + full_num[-1], kept[1] + full_den[-1])


class SelfTuningLambda:
    """One trust for all predictions, follow-the-leader (module docstring)."""

    def __init__(self, K, context=None):
        self.kept = (0.0, 0.0)  # the sums of the episodes before

    def run(self, episode):
        p, T, K = episode.plant, episode.T, episode.K
        eta, etahat = _impacts(p, windows(episode)), _impacts(p, episode.what)  # [K, T, n]
        inner = ((eta @ p.H) * etahat).sum(axis=-1)  # [K, T]
        square = ((etahat @ p.H) * etahat).sum(axis=-1)
        lam, self.kept = leader_trusts(inner, square, self.kept)
        x, u, _ = closed_loop(episode, feedforward(episode, episode.what * lam[:, None, None]))
        times = trace_times(T)
        return Outcome(x, u, np.full(times.size, np.nan), np.tile(lam[times, None], (1, K)))

