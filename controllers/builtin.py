"""The built-in controllers as plug-ins: each name of ``controllers.REGISTRY`` is one class here.

A class here is written per kind of episode (``controllers.KINDS``): a method ``plant``,
``windows`` or ``network`` for each kind it runs, which plays one episode and returns that kind's
outcome; :class:`ByKind` dispatches to it and refuses the kinds it lacks. The mathematics is in
the modules of each kind: ``plant`` (fixed horizons), ``published`` and ``own`` on the
time-invariant plant, ``adaptive_varying`` and ``own_varying`` on a time-varying system's windows,
``network`` on a network's predictions.
"""

import numpy as np

from controllers import (adaptive_hedge, adaptive_varying, find, hedge, network, own, own_varying, plant, published,
                         refused, windows)
import mpc

# What a controller says on a kind of episode it lacks: the kind it needs.
_NEEDS = {
    "plant": "needs a time-invariant system with the DARE terminal cost (SYSTEM {system!r}: {why})",
    "windows": ("runs on time-varying systems (--system=ltv); a time-invariant one has least-squares, which also "
                "uses every prediction"),
    "network": "runs on a network's predictions (--predictions=network --system=ltv)",
}


class ByKind:
    """A controller with one method per kind of episode it runs (module docstring)."""

    USES = ()  # controllers whose outcome of the same episode this one reads (``played``)
    PLAYS_GAINS = False  # on a time-varying system: plays the fixed horizons' MPC gains (windows.Episode)

    @classmethod
    def refuse(cls, name, context):
        """None if ``name`` runs on ``context``, else why not (one line)."""
        if not hasattr(cls, context.kind):
            if context.kind == "network":
                return "does not run on a network's predictions"
            need = "network" if hasattr(cls, "network") else "plant" if context.kind == "windows" else "windows"
            return _NEEDS[need].format(system=context.settings["SYSTEM"], why=context.time_invariant)
        return cls.check(name, context)

    @classmethod
    def check(cls, name, context):
        """The refusals of a kind it runs (none here)."""
        return None

    def __init__(self, name, context):
        self.name, self.context = name, context
        self.K = max(context.horizons)
        self.seeds = len(context.settings["SEEDS"])

    def run(self, episode, played):
        return getattr(self, self.context.kind)(episode, played)


def _published(name, context, trusting=False, contracting=False):
    """The refusals of a published controller on a time-varying system (its windows), or None."""
    s = context.settings
    if s["BACKEND"] != "riccati":
        return (f"on a time-varying system plays the gains of linear MPC (the riccati backend); SYSTEM "
                f"{s['SYSTEM']!r} runs {s['BACKEND']!r}")
    if trusting and "full" in s["NOISE_TYPES"]:
        return ("trusts predicted disturbances only, and NOISE_TYPES 'full' puts errors in all data: run it with "
                "--noise_types=disturbance")
    if contracting:
        F = adaptive_varying.closed_loop(context.system, max(context.horizons), s["TERMINAL_COST"], context.opt)
        try:
            adaptive_varying.contraction(F)
        except ValueError as error:
            return f"on SYSTEM {s['SYSTEM']!r}: {error}"
    return None


def _stacked(runs):
    """``x [S, T+1, n]``, ``u [S, T, m]`` (and the rest) of per-seed ``(x, u, ...)`` runs."""
    return tuple(np.array(part) for part in zip(*runs))


def _law(episode, K, x, u):
    """The law ``(K, kff)`` of inputs ``u [S, T, m]`` applied at ``x [S, T+1, n]`` with the feedback ``K [S, T, m, n]``,
    if the episode's bench keeps laws (``windows.Outcome.law``), else None."""
    if not episode.bench.keeps_laws:
        return None
    K = np.broadcast_to(K, u.shape[:2] + K.shape[-2:])
    return K, -u - (K @ x[:, :-1, :, None])[..., 0]


class Fixed(ByKind):
    """``fixed-<k>``: MPC of horizon k of HORIZONS (the name "fixed" stands for every k)."""

    def __init__(self, name, context):
        super().__init__(name, context)
        self.k = int(name[len("fixed-"):])
        if context.kind == "plant":
            self.player = plant.Fixed(self.k, self.K, None)

    def plant(self, episode, played):
        return self.player.run(episode)

    def windows(self, episode, played):
        law = episode.gains[self.context.horizons.index(self.k)] if episode.bench.keeps_laws else None
        return windows.Outcome(*episode.runs[self.k], self.k, law=law)

    def network(self, episode, played):
        return episode.fixed_outcome(episode.horizons.index(self.k))


class BestFixed(ByKind):
    """``best-fixed``: per seed, the fixed horizon of HORIZONS with the least total cost over the episodes, in hindsight."""

    def plant(self, episode, played):
        return episode.T, [episode.fixed_run(k) for k in self.context.horizons]  # (x, u, f, cost) of every horizon

    def windows(self, episode, played):
        return episode.fixed, episode.runs

    def network(self, episode, played):
        return episode

    def finish(self, runs):
        """The outcomes of every episode, from what :meth:`run` kept of each."""
        horizons = self.context.horizons
        if self.context.kind == "network":
            (episode,) = runs
            cost = np.where(np.isfinite(episode.fixed["cost"]), episode.fixed["cost"], np.inf)
            return [episode.fixed_outcome(int(np.argmin(cost)))]
        if self.context.kind == "windows":
            totals = np.array([sum(fixed[k]["cost"][0, 0] for fixed, _ in runs) for k in horizons])  # [horizons, seeds]
            best = [horizons[i] for i in np.argmin(np.where(np.isfinite(totals), totals, np.inf), axis=0)]
            return [windows.Outcome(*(np.array([closed[k][j][i] for i, k in enumerate(best)]) for j in (0, 1)),
                                    np.array(best, float)[:, None]) for _, closed in runs]
        costs = np.array([[run[3] for run in fixed] for _, fixed in runs])  # [episodes, horizons]
        best = int(np.argmin(costs.sum(axis=0)))
        k = horizons[best]
        out = []
        for T, fixed in runs:
            times = plant.trace_times(T)
            x, u = fixed[best][:2]
            out.append(plant.Outcome(x, u, np.full(times.size, float(k)), np.tile(plant.masked(self.K, k), (times.size, 1))))
        return out


class Baps(ByKind):
    """``baps``: EXP3 over the horizons (``published.Baps``; on a time-varying system ``adaptive_varying.Baps``)."""

    PLAYS_GAINS = True

    @classmethod
    def check(cls, name, context):
        if context.kind != "windows":
            return None
        if context.settings["BACKEND"] == "riccati" and len(context.horizons) < 2:
            return "chooses among the HORIZONS and needs at least two"
        return _published(name, context, contracting=True)

    def __init__(self, name, context):
        super().__init__(name, context)
        if context.kind == "plant":
            self.player = published.Baps(self.K)
        else:
            self.players = [adaptive_varying.Baps(len(context.horizons)) for _ in range(self.seeds)]

    def plant(self, episode, played):
        return self.player.run(episode)

    def windows(self, episode, played):
        with np.errstate(over="ignore", invalid="ignore"):
            x, u, arm = _stacked(p.run(one) for p, one in zip(self.players, episode.published))
        law = None
        if episode.bench.keeps_laws:  # the arm's gains at every step
            seeds, steps = np.arange(arm.shape[0])[:, None], np.arange(arm.shape[1])[None, :]
            law = (np.stack([one.K for one in episode.published])[seeds, arm, steps],
                   np.stack([one.kff for one in episode.published])[seeds, arm, steps])
        return windows.Outcome(x, u, np.asarray(self.context.horizons, float)[arm], law=law)


class Gaps(ByKind):
    """``gaps``: online gradient descent on per-lookahead trusts (``published.Gaps``, ``adaptive_varying.Gaps``)."""

    PLAYS_GAINS = True

    @classmethod
    def check(cls, name, context):
        return _published(name, context, trusting=True, contracting=True) if context.kind == "windows" else None

    def __init__(self, name, context):
        super().__init__(name, context)
        if context.kind == "plant":
            self.player = published.Gaps(self.K)
        else:
            self.players = [adaptive_varying.Gaps(self.K) for _ in range(self.seeds)]

    def plant(self, episode, played):
        return self.player.run(episode)

    def windows(self, episode, played):
        with np.errstate(over="ignore", invalid="ignore"):
            x, u, _ = _stacked(p.run(one) for p, one in zip(self.players, episode.published))
            law = _law(episode, episode.published[0].window.K, x, u)
        return windows.Outcome(x, u, np.nan, final=[p.final for p in self.players], law=law)


class GapsFinal(Gaps):
    """``gaps-final``: the trusts GAPS ends each episode with, replayed over that episode (the code's "GAPS rerun")."""

    USES = ("gaps",)
    PLAYS_GAINS = True

    def __init__(self, name, context):
        ByKind.__init__(self, name, context)

    def plant(self, episode, played):
        theta = played["gaps"].final
        times = plant.trace_times(episode.T)
        x, u, _ = plant.closed_loop(episode, plant.feedforward(episode, episode.what * theta[None, :, None]))
        return plant.Outcome(x, u, np.full(times.size, np.nan), np.tile(theta, (times.size, 1)))

    def windows(self, episode, played):
        runs = []
        with np.errstate(over="ignore", invalid="ignore"):
            for theta, one in zip(played["gaps"].final, episode.published):
                final = np.broadcast_to(theta, (episode.T, one.window.G.shape[1]))
                runs.append(one.closed_loop(one.feedforward(final)))
        return windows.Outcome(*_stacked(runs), np.nan)


class SelfTuningLambda(ByKind):
    """``self-tuning-lambda``: one trust, follow-the-leader (``published``, ``adaptive_varying.SelfTuningLambda``)."""

    PLAYS_GAINS = True

    @classmethod
    def check(cls, name, context):
        return _published(name, context, trusting=True) if context.kind == "windows" else None

    def __init__(self, name, context):
        super().__init__(name, context)
        if context.kind == "plant":
            self.player = published.SelfTuningLambda(self.K)
        else:
            self.players = [adaptive_varying.SelfTuningLambda(self.K) for _ in range(self.seeds)]

    def plant(self, episode, played):
        return self.player.run(episode)

    def windows(self, episode, played):
        with np.errstate(over="ignore", invalid="ignore"):
            x, u, _ = _stacked(p.run(one) for p, one in zip(self.players, episode.published))
            law = _law(episode, episode.published[0].window.K, x, u)
        return windows.Outcome(x, u, np.nan, law=law)


class OracleStatistics(ByKind):
    """``oracle-statistics``: the best linear estimate with the exact second moments (``own.OracleStatistics``)."""

    @classmethod
    def check(cls, name, context):
        try:
            context.predictions.check_statistics()
        except ValueError as error:
            return f"{error}; leave it out"
        return None

    def __init__(self, name, context):
        super().__init__(name, context)
        statistics = context.predictions.statistics(self.K, context.system.w.shape[1])
        self.player = own.OracleStatistics(self.K, {"covariance": statistics})

    def plant(self, episode, played):
        return self.player.run(episode)


class PluginHorizon(ByKind):
    """``plugin-horizon``: own rule (a), the horizon of least estimated regret (``own.PluginHorizon``)."""

    def __init__(self, name, context):
        super().__init__(name, context)
        self.player = own.PluginHorizon(self.K)

    def plant(self, episode, played):
        return self.player.run(episode)


class LeastSquares(PluginHorizon):
    """``least-squares``: own rule (b), online least squares of the windows on the predictions (``own.LeastSquares``)."""

    def __init__(self, name, context):
        ByKind.__init__(self, name, context)
        self.player = own.LeastSquares(self.K)


class Averaged(ByKind):
    """``averaged``: MPC of the longest horizon on ``own_varying.averaged_predictions``."""

    RULE = staticmethod(own_varying.averaged_predictions)

    def windows(self, episode, played):
        predictions = self.RULE(episode.longest, episode.system)
        law = None
        if episode.bench.keeps_laws and self.context.settings["BACKEND"] == "riccati":  # the MPC gains it plays
            K, kff = mpc.window_gains(predictions, episode.system.variant, self.context.settings["TERMINAL_COST"],
                                      episode.opt)
            law = (K[0, 0], kff[0, 0])
        rollout = self.context.run_online(episode.system, predictions)
        return windows.Outcome(rollout.x[0, 0], rollout.u[0, 0], self.K, law=law)


class Corrected(Averaged):
    """``corrected``: MPC of the longest horizon on ``own_varying.corrected_predictions``."""

    RULE = staticmethod(own_varying.corrected_predictions)


class BootstrapHorizon(ByKind):
    """``bootstrap-horizon``: the horizon of least regret on surrogate episodes (``network.bootstrap_horizons``)."""

    def network(self, episode, played):
        horizon = network.bootstrap_horizons(episode.base, episode.system, episode.horizons, episode.K, episode.kff)
        gains = network.scheduled_gains(episode.horizons, episode.K, episode.kff, horizon)
        return network.Outcome(*network.gains_rollout(episode.system, *gains), horizon, law=gains)


class Hedge(ByKind):
    """``hedge``: FlipFlop over the candidates' exact counterfactual losses, playing the mean of their inputs (``hedge``).

    Its candidates (``hedge.CANDIDATES``): every fixed horizon of HORIZONS and every online rule that
    runs on the episode's kind and system; on a time-varying system, with the laws of linear MPC
    (the riccati backend). A controller of one's own named in CONTROLLERS by its import path is
    one too: on the plant from its inputs, elsewhere if its class says ``GIVES_LAW = True`` (its
    outcome's ``law``, the affine law it applied). With COMPUTE_PRICE > 0 only the fixed horizons, each loss raised by the
    price times the horizon's seconds per step (COMPUTE_SECONDS: run_compute_front.py's folder).
    """

    PLAYS_GAINS = True
    READS_LAWS = True
    PARAMETERS = {
        "COMPUTE_PRICE": 0.0,  # regret per second of solve time per step added to a horizon's loss (0: none)
        "COMPUTE_SECONDS": "",  # run_compute_front.py's folder: the seconds per step of every horizon
        "COMPUTE_BACKEND": "",  # whose seconds are the price's ("": the run's own backend)
    }
    inputs = ("COMPUTE_SECONDS",)  # the settings that name folders it reads: the study's fingerprint holds theirs

    @classmethod
    def uses(cls, context):
        names = []
        priced = _price(context) > 0
        for name in ("fixed",) if priced else hedge.CANDIDATES:
            if name == "fixed":
                names += [f"fixed-{k}" for k in context.horizons]
            elif _runs(name, context):
                names.append(name)
        for name in () if priced else context.settings.get("CONTROLLERS", ()):  # one's own, by import path
            if ":" in name and _runs(name, context) and (context.kind == "plant" or getattr(find(name), "GIVES_LAW", False)):
                names.append(name)
        return tuple(names)

    @classmethod
    def check(cls, name, context):
        if context.kind == "windows" and context.settings["BACKEND"] != "riccati":
            return (f"on a time-varying system proposes the candidates' affine laws (the riccati backend); SYSTEM "
                    f"{context.settings['SYSTEM']!r} runs {context.settings['BACKEND']!r}")
        price = _price(context)
        if not (np.isfinite(price) and price >= 0):
            return f"needs COMPUTE_PRICE >= 0 and finite, got {price!r}"
        if price > 0:
            try:
                cls.prices(context)
            except ValueError as error:
                return str(error)
        return None

    @classmethod
    def prices(cls, context):
        """``[horizons]``: COMPUTE_PRICE times every fixed horizon's seconds per step, or ValueError naming the setting."""
        s = context.settings
        folder, backend = s.get("COMPUTE_SECONDS", ""), s.get("COMPUTE_BACKEND", "") or s["BACKEND"]
        if not folder:
            raise ValueError("with COMPUTE_PRICE > 0 needs COMPUTE_SECONDS, the folder of run_compute_front.py's "
                             "seconds per step of every horizon (`make compute`)")
        seconds = hedge.compute_seconds(folder)
        missing = [k for k in context.horizons if (s["SYSTEM"], backend, k) not in seconds]
        if missing:
            raise ValueError(f"COMPUTE_SECONDS: {folder} has no seconds per step of SYSTEM {s['SYSTEM']!r}, backend "
                             f"{backend!r} and horizons {missing}; run run_compute_front.py with them")
        return _price(context) * np.array([seconds[(s["SYSTEM"], backend, k)] for k in context.horizons])

    def __init__(self, name, context):
        super().__init__(name, context)
        self.candidates = self.uses(context)
        self.price = self.prices(context) if _price(context) > 0 else None
        self.steps = 0  # the steps of the episodes played so far (the guarantee's T)
        self.state = np.zeros(len(self.candidates) + hedge.STATE)  # plant: the learner of the seed (hedge._plant)
        self.learner = hedge.Learner(1 if context.kind == "network" else self.seeds, len(self.candidates))
        # a time-varying system's runs: the candidates' own regrets, path terms and exact losses along hedge's path
        # [runs, 3, C] (hedge.path_terms), and hedge's truncation [runs], summed over the episodes so far
        self.paths, self.truncated = None, None

    def _columns(self, b, D):
        """The guarantee's columns of run b (``hedge.guarantee``)."""
        state = self.state if self.context.kind == "plant" else self.learner.state[b]
        return hedge.guarantee(state, len(self.candidates), D, self.steps)

    def _extra(self, b, D, truncation, weights):
        """Run b's columns: the guarantee, the truncation, the mean horizon of the weights (and their seconds)."""
        extra = dict(self._columns(b, D), hedge_truncation=float(truncation))
        fixed = [i for i, name in enumerate(self.candidates) if name.startswith("fixed-")]
        k = np.array([int(self.candidates[i][len("fixed-"):]) for i in fixed], float)
        share = weights[:, fixed].sum(axis=1)
        with np.errstate(invalid="ignore"):
            # NaN where no step weighs a fixed horizon (every weight on the online rules)
            extra["hedge_mean_horizon"] = (float(np.nanmean((weights[:, fixed] @ k) / share)) if fixed and (share > 0).any()
                                           else np.nan)
        if self.price is not None:
            extra["hedge_seconds_per_step"] = float(np.mean(weights @ (self.price / _price(self.context))))
        if self.paths is not None and fixed:
            extra["hedge_fixed_bound"] = self._fixed_bound(b, fixed, extra)
        return extra

    def _fixed_bound(self, b, fixed, extra):
        """Run b's bound on its regret through the fixed horizons' own regrets (so far): ``regret <= truncation +
        (hedge_bound - L*) + min_i ((sqrt(own_i) + sqrt(path_i))^2 - (along_i - L_i))`` over the fixed horizons i,
        L_i a horizon's learned losses along hedge's path (hedge.path_terms: ``along_i <= (sqrt(own_i) +
        sqrt(path_i))^2``; the learned and exact losses differ by the truncation at the delay)."""
        own, path, along = self.paths[b][:, fixed]
        with np.errstate(invalid="ignore"):
            each = (np.sqrt(own) + np.sqrt(path)) ** 2 - (along - self.learner.state[b, fixed])
        each = each[np.isfinite(each)]
        if not each.size:
            return np.inf
        return float(self.truncated[b] + extra["hedge_bound"] - extra["hedge_best_loss"] + each.min())

    def _feedforwards(self, episode, played):
        """``f [C, T, m]``: every candidate's feedforward on the plant (``u = -K_lqr x + f``)."""
        return np.stack([episode.fixed_run(int(name[len("fixed-"):]))[2] if name.startswith("fixed-")
                         else hedge.plant_feedforward(episode, played[name]) for name in self.candidates])

    def _plant_outcome(self, episode, played, x, u, chosen, truncation):
        """The plant's outcome: the horizon of the heaviest candidate at every trace time, the columns."""
        horizons = np.stack([played[name].horizon for name in self.candidates])  # [C, points]
        leader = np.argmax(chosen, axis=1)
        return plant.Outcome(x, u, horizons[leader, np.arange(leader.size)], np.full((leader.size, self.K), np.nan),
                             extra=self._extra(0, hedge.delay(episode.plant.F), truncation, chosen))

    def plant(self, episode, played):
        x, u, _, chosen, truncation = hedge.hedge_plant(episode, self._feedforwards(episode, played), self.state,
                                                        self.price)
        self.steps += episode.T
        return self._plant_outcome(episode, played, x, u, chosen, truncation)

    def _laws(self, episode, played):
        """``(x, u, weights [S, T, C], D, truncation)`` of hedge over the laws the candidates applied."""
        axis = 0 if self.context.kind == "network" else 1
        K = np.stack([played[name].law[0] for name in self.candidates], axis=axis)
        kff = np.stack([played[name].law[1] for name in self.candidates], axis=axis)
        if axis == 0:
            K, kff = K[None], kff[None]
        out = hedge.hedge_laws(episode.system, episode.opt, K, kff, self.learner, self.context.settings["TERMINAL_COST"],
                               self.price)
        self.steps += episode.T
        if self.price is None and isinstance(self.learner, hedge.Learner):  # hedge's own learner, no compute price
            x, truncation = out[0], out[4]
            terms = np.stack(hedge.path_terms(episode.system, episode.opt, K, kff, x), axis=1)
            self.paths = terms if self.paths is None else self.paths + terms
            self.truncated = truncation if self.truncated is None else self.truncated + truncation
        return out

    def windows(self, episode, played):
        S, T = len(episode.seeds), episode.T
        x, u, weights, D, truncation = self._laws(episode, played)
        extra = [self._extra(i, D, truncation[i], weights[i]) for i in range(S)]
        horizons = np.stack([np.broadcast_to(np.asarray(played[name].horizon, float), (S, T))
                             for name in self.candidates], axis=1)  # [S, C, T]
        chosen = np.take_along_axis(horizons, np.argmax(weights, axis=2)[:, None, :], axis=1)[:, 0]
        return windows.Outcome(x, u, chosen, extra=extra)

    def network(self, episode, played):
        x, u, weights, D, truncation = self._laws(episode, played)
        horizons = np.stack([np.asarray(played[name].horizon, float) for name in self.candidates])  # [C, T]
        chosen = horizons[np.argmax(weights[0], axis=1), np.arange(episode.T)]
        return network.Outcome(x[0], u[0], chosen, extra=self._extra(0, D, truncation[0], weights[0]))



class AdaptiveHedge(Hedge):
    """``adaptive-hedge``: hedge's candidates and exact losses, its learner restarted on a geometric cover of time and
    the restarts mixed as specialists (``adaptive_hedge``): it competes with the best sequence of candidates.
    """

    def __init__(self, name, context):
        super().__init__(name, context)
        self.learner = adaptive_hedge.Learner(self.seeds if context.kind == "windows" else 1, len(self.candidates))

    def _columns(self, b, D):
        return self.learner.columns(b, D)

    def plant(self, episode, played):
        x, u, _, weights, truncation = adaptive_hedge.run_plant(episode, self._feedforwards(episode, played),
                                                                self.learner, self.price)
        self.steps += episode.T
        return self._plant_outcome(episode, played, x, u, weights[plant.trace_times(episode.T)], truncation)


def _price(context):
    return float(context.settings.get("COMPUTE_PRICE", 0.0))


def _runs(name, context):
    """True if the controller ``name`` runs on ``context`` (its own refusal is None)."""
    return refused(name, context) is None
