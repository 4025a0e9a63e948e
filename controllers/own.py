"""The oracle and the project's own rules on the time-invariant plant (``plant``).

- ``oracle-statistics``: the limit line. It knows the second moments of w and of the errors (the
  system's ``disturbance_covariance``, the noise model's ``error_covariance``) and applies the
  best linear estimate of ``w_{t..t+K-1}`` from the prediction vector of solve t (certainty
  equivalence): the best linear controller with these predictions.
- Own rules, told neither eps nor the error model (they see the predictions and, one step late,
  the true w from the observed transition):
  ``plugin-horizon`` (a): the horizon whose exact regret form (``plant``'s docstring), with the second moments of
  the revealed errors and disturbances estimated online, is least; re-chosen every REFIT steps.
  ``least-squares`` (b): online least squares of each revealed ``w_{s..s+K-1}`` on the prediction
  vector of solve s (ridge towards full trust), refitted every REFIT steps; certainty equivalence
  on the corrected predictions. It converges to ``oracle-statistics``.

Each is one object per seed that runs episodes one after another and keeps what it learned.
"""

import numpy as np

from controllers.plant import Outcome, closed_loop, feedforward, trace_times, windows

REFIT = 100  # steps between refits of the own rules' estimates
RIDGE = 1e-6  # ridge weight of the least-squares correction, relative to the mean squared prediction


class OracleStatistics:
    """The best linear estimate of the window from the prediction vector, with the exact statistics."""

    def __init__(self, K, context=None):
        if context is None or context.get("covariance") is None:
            raise ValueError("oracle-statistics needs the exact second moments of w and of the errors: the "
                             "system's disturbance_covariance and the noise model's error_covariance")
        Cw, Ce = context["covariance"]  # [n, n], [K, K, n, n] (lookahead, lookahead, entry, entry)
        n = Cw.shape[0]
        Cww = np.kron(np.eye(K), Cw)  # w iid over time
        Cee = Ce.transpose(0, 2, 1, 3).reshape(K * n, K * n)
        self.gain = np.linalg.solve(Cww + Cee, Cww).T  # E[window | prediction vector] = gain @ prediction

    def run(self, episode):
        T, K, n = episode.T, episode.K, episode.w.shape[1]
        wtilde = _corrected(episode.what, self.gain, K, n)
        x, u, _ = closed_loop(episode, feedforward(episode, wtilde))
        times = trace_times(T)
        return Outcome(x, u, np.full(times.size, np.nan), np.full((times.size, K), np.nan))


def _corrected(what, gain, K, n):
    """``gain @ prediction vector`` of every solve; lookaheads past T stay 0."""
    T = what.shape[0]
    out = (what.reshape(T, K * n) @ gain.T).reshape(T, K, n)
    out[np.arange(T)[:, None] + np.arange(K)[None, :] >= T] = 0.0
    return out


class LeastSquares:
    """Own rule (b): online least squares of the revealed windows on the prediction vectors."""

    def __init__(self, K, context=None):
        self.gram = self.cross = None  # sums over the solves seen so far, kept between episodes

    def run(self, episode):
        T, K, n = episode.T, episode.K, episode.w.shape[1]
        X = episode.what.reshape(T, K * n)
        Y = windows(episode).reshape(T, K * n)
        if self.gram is None:
            self.gram, self.cross = np.zeros((K * n, K * n)), np.zeros((K * n, K * n))
        wtilde = episode.what.copy()
        gram, cross = self.gram.copy(), self.cross.copy()
        seen = 0  # solves s < seen are in the sums: their windows are revealed (s + K <= t)
        for t0 in range(0, T, REFIT):
            done = max(t0 - K, 0)
            gram += X[seen:done].T @ X[seen:done]
            cross += Y[seen:done].T @ X[seen:done]
            seen = max(seen, done)
            if np.trace(gram) > 0:
                ridge = RIDGE * np.trace(gram) / (K * n)
                gain = np.linalg.solve(gram + ridge * np.eye(K * n), cross.T + ridge * np.eye(K * n)).T
                t1 = min(t0 + REFIT, T)
                wtilde[t0:t1] = (X[t0:t1] @ gain.T).reshape(t1 - t0, K, n)
        wtilde[np.arange(T)[:, None] + np.arange(K)[None, :] >= T] = 0.0
        rest = slice(seen, max(T - K + 1, seen))  # the solves whose whole window is in the episode
        self.gram, self.cross = gram + X[rest].T @ X[rest], cross + Y[rest].T @ X[rest]
        x, u, _ = closed_loop(episode, feedforward(episode, wtilde))
        times = trace_times(T)
        return Outcome(x, u, np.full(times.size, np.nan), np.full((times.size, K), np.nan))


class PluginHorizon:
    """Own rule (a): the horizon of least estimated regret, from the revealed errors' second moments."""

    def __init__(self, K, context=None):
        self.moments, self.count = None, 0  # second moments of (errors, disturbances) of the solves seen

    def run(self, episode):
        p, T, K, n = episode.plant, episode.T, episode.K, episode.w.shape[1]
        truth = windows(episode)
        z = np.concatenate([(episode.what - truth).reshape(T, K * n), truth.reshape(T, K * n)], axis=1)
        impact = np.concatenate([np.linalg.matrix_power(p.F.T, i) @ p.P for i in range(K)], axis=1)  # [n, K n]
        weight = impact.T @ p.H @ impact  # [K n, K n]: delta' H delta = z_lookahead' weight z_lookahead
        forms = _regret_forms(weight, K, n)  # E[regret of horizon k] = sum(forms[k] * E[z z'])
        if self.moments is None:
            self.moments = np.zeros((2 * K * n, 2 * K * n))
        moments, count = self.moments.copy(), self.count
        horizon = np.full(T, K)
        seen = 0
        for t0 in range(0, T, REFIT):
            done = max(t0 - K, 0)
            moments += z[seen:done].T @ z[seen:done]
            count += done - seen
            seen = max(seen, done)
            if count:
                horizon[t0: t0 + REFIT] = np.argmin((forms * moments).sum(axis=(1, 2)))
        rest = slice(seen, max(T - K + 1, seen))
        self.moments, self.count = moments + z[rest].T @ z[rest], count + rest.stop - seen
        mask = (np.arange(K)[None, :] < horizon[:, None]).astype(float)
        x, u, _ = closed_loop(episode, feedforward(episode, episode.what * mask[:, :, None]))
        times = trace_times(T)
        return Outcome(x, u, horizon[times].astype(float), mask[times])


def _regret_forms(weight, K, n):
    """``[K+1, 2Kn, 2Kn]``: the quadratic forms in z = (errors, disturbances) of ``delta_k' H delta_k``.

    ``delta_k`` = the errors of the lookaheads < k minus the disturbances of those >= k (horizon
    k trusts the first k predictions and ignores the others), weighted by ``weight``.
    """
    forms = []
    for k in range(K + 1):
        used = np.repeat(np.arange(K) < k, n)
        L = np.concatenate([np.diag(used.astype(float)), -np.diag((~used).astype(float))], axis=1)  # [K n, 2 K n]
        forms.append(L.T @ weight @ L)
    return np.array(forms)
