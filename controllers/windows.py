"""Controllers on a time-varying system (the paper's): the system's own MPC windows, every seed of an episode batched.

An episode here is one episode of every noise seed of SEEDS at once, the batch ``[1, 1, S]`` of
``ltv_system.Predictions``. :class:`Episode` runs the fixed horizons of HORIZONS on it once:

- with the system's own online MPC (its backend and TERMINAL_COST), or,
- when a controller plays the gains of linear MPC (``PLAYS_GAINS``: the published ones of
  ``adaptive_varying``), with the first-input gains of every horizon's windows
  (``mpc.window_gains``), kept for those controllers, and their true closed loops.

The predictions of the longest horizon, the window quantities of the published rules
(``adaptive_varying.sensitivities``) and their per-seed episodes are computed when first asked
for. Every controller's :class:`Outcome` holds the closed loops it played, every seed's states and
inputs; the bench checks that the states follow from the inputs under the true dynamics and
measures them (:meth:`Bench.metrics`): the true cost, the regret, the divergence flag and, when the
settings' COST_PERIOD is a number of steps, the true cost of every period of that many steps
(``period_cost``), written per row into the traces.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np

import controllers
from controllers import adaptive_varying
from controllers.plant import trace_times
import ltv_system
import mpc


@dataclass
class Outcome:
    """One episode of every seed of a controller on a time-varying system: the closed loops it played."""

    x: np.ndarray  # [S, T+1, n] the true states of every seed, from x_0 = 0
    u: np.ndarray  # [S, T, m] the applied inputs
    horizon: object  # the horizon in force: [S, T], or one number for every seed and step; NaN: none picked
    final: list = None  # per seed, the trusts the controller ends the episode with (GAPS)
    law: tuple = None  # (K [S, T, m, n], kff [S, T, m]): the applied law u_t = -K_t x_t - kff_t, if asked (READS_LAWS)
    extra: list = None  # per seed, further columns of the controller's row (hedge: its guarantee, checked)


class Episode:
    """One episode of every seed: the fixed horizons' runs, and what the controllers read (module docstring)."""

    def __init__(self, bench, seeds, episode):
        self.bench, self.seeds, self.episode = bench, seeds, episode
        context, system, opt = bench.context, bench.system, bench.opt
        self.system, self.opt = system, opt
        # horizon -> the closed loops (x [S, T+1, n], u [S, T, m]) and their metrics; per horizon, the gains
        # (K [S, T, m, n], kff [S, T, m])
        self.runs, self.fixed, self.gains = {}, {}, []
        for k in context.horizons:
            predictions = ltv_system.read_only(context.predictions(system, k, seeds, episode))
            if bench.plays_gains:  # the gains the published controllers play (riccati: the system's MPC), run once
                K_k, kff_k = mpc.window_gains(predictions, system.variant, context.settings["TERMINAL_COST"], opt)
                self.gains.append(ltv_system.read_only((K_k[0, 0], kff_k[0, 0])))
                with np.errstate(over="ignore", invalid="ignore"):
                    x, u = mpc.rollout_gains(system, K_k, kff_k)
            else:
                rollout = context.run_online(system, predictions)
                x, u = rollout.x, rollout.u
            self.runs[k] = ltv_system.read_only((x[0, 0], u[0, 0]))
            self.fixed[k] = ltv_system.read_only(bench.metrics(*self.runs[k]))

    @property
    def T(self):
        return self.system.T

    @cached_property
    def longest(self):
        """The predictions of the longest horizon of HORIZONS, ``ltv_system.Predictions`` of batch [1, 1, S]."""
        context = self.bench.context
        return ltv_system.read_only(context.predictions(self.system, max(context.horizons), self.seeds, self.episode))

    @cached_property
    def published(self):
        """Per seed, the ``adaptive_varying.Episode`` the published controllers play (the arms: HORIZONS)."""
        K = np.stack([g[0] for g in self.gains], axis=1)  # [S, arms, T, m, n]
        kff = np.stack([g[1] for g in self.gains], axis=1)
        cost = np.array([self.fixed[k]["cost"][0, 0] for k in self.bench.context.horizons])  # [arms, seeds]
        what = adaptive_varying.predicted_disturbances(self.longest)[0, 0]
        return ltv_system.read_only([adaptive_varying.Episode(system=self.system, K=K[i], kff=kff[i], cost=cost[:, i],
                                                              window=self.bench.window, what=what[i])
                                     for i in range(K.shape[0])])


class Bench:
    """The episodes of a time-varying system for ``controllers.play`` (every seed at once), and their rows."""

    @staticmethod
    def refuse(context):
        return None  # each controller says what it needs of the system (its backend, the errors)

    def __init__(self, context, classes):
        self.context = context
        self.system, self.opt = context.system, context.opt
        self.plays_gains = any(getattr(cls, "PLAYS_GAINS", False) for cls in classes.values())
        self.keeps_laws = any(getattr(cls, "READS_LAWS", False) for cls in classes.values())
        self.period = context.settings.get("COST_PERIOD", 0)  # steps per period_cost (0: none)

    @cached_property
    def window(self):
        """``adaptive_varying.sensitivities`` of the longest horizon on the true data."""
        return ltv_system.read_only(adaptive_varying.sensitivities(self.system, max(self.context.horizons),
                                                                   self.context.settings["TERMINAL_COST"], self.opt))

    def metrics(self, x, u):
        """The true cost, OPT's, the regret and the divergence flag (``mpc.evaluate``'s) of the closed loops
        ``x [S, T+1, n]``, ``u [S, T, m]``, batch [1, 1, S], and with COST_PERIOD ``period_cost [1, 1, S, periods]``."""
        x, u = x[None, None], u[None, None]
        with np.errstate(over="ignore", invalid="ignore"):
            cost = ltv_system.trajectory_cost(self.system, x, u)
            metrics = {"cost": cost, "opt_cost": np.full(cost.shape, self.opt.cost), "regret": cost - self.opt.cost,
                       "diverged": mpc.diverged_costs(cost, self.opt.cost)}
            if self.period:
                metrics["period_cost"] = ltv_system.period_costs(self.system, x, u, self.period)
        return metrics

    def batches(self):
        """One batch: every seed of SEEDS, its episodes run one after another."""
        return [tuple(self.context.settings["SEEDS"])]

    def episodes(self, batch):
        for e in range(self.context.settings["EPISODES"]):
            yield Episode(self, batch, e)

    def rows(self, name, batch, outcomes):
        """``(rows, traces)`` of one controller's :class:`Outcome` of every episode, seed by seed."""
        times = trace_times(self.system.T)
        rows, traces = [], []
        S, (T, n, m) = len(batch), (self.system.T, self.system.layout.n, self.system.layout.m)
        for e, outcome in enumerate(outcomes):
            x, u = controllers.applied(name, outcome, ((S, T + 1, n), (S, T, m)),
                                       lambda x, u: self.context.next_states(self.system, x, u))
            metrics = self.metrics(x, u)
            horizon = np.broadcast_to(outcome.horizon, (S, T))
            for i, seed in enumerate(batch):
                rows.append(controllers.row(name, {
                    "controller": name, **self.context.labels, "seed": seed, "episode": e,
                    "cost": metrics["cost"][0, 0, i], "cost_vs_lqr": np.nan, "opt_cost": metrics["opt_cost"][0, 0, i],
                    "regret": metrics["regret"][0, 0, i], "diverged": bool(metrics["diverged"][0, 0, i])},
                    outcome.extra[i] if outcome.extra else None))
                traces.append({"time": times,
                               "horizon": np.broadcast_to(np.asarray(horizon[i][times], float), times.shape).copy()})
                if self.period:
                    traces[-1]["period_cost"] = metrics["period_cost"][0, 0, i]
        return rows, traces
