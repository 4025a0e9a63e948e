"""Controllers on a network's predictions (run_ltv_with_nn_predictions.py): the gains of every horizon known ahead.

Predictions from a network (run_ltv_with_nn_predictions.py): one prediction of every step, the
same whichever solve asks, so the gains of every horizon are known before the episode runs
(:func:`horizon_gains`). The fixed horizons, the best of them in hindsight, and the own rule
``bootstrap-horizon`` (:func:`bootstrap_horizons`): every BOOTSTRAP_REFIT steps, the horizon of
least mean regret on surrogate episodes whose true data is the prediction minus the revealed error
sequence, repeated circularly and shifted; it reads neither the data of the steps to come nor
any error level.

:class:`Bench` runs the controllers of ``controllers`` on these predictions: one episode, the
gains and the true closed loops of every horizon computed once (:class:`Episode`).
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np

import controllers
from controllers.plant import trace_times
import ltv_system
import mpc

BOOTSTRAP_REFIT = 10  # steps between the choices of "bootstrap-horizon"
BOOTSTRAP_SURROGATES = 8  # B, surrogate episodes per choice
BOOTSTRAP_SEED = 0  # seed of the surrogates' circular shifts (drawn anew at every choice, from (seed, t))


def horizon_gains(base, system, horizons, terminal_cost="myopic"):
    """``K [H, T, m, n]``, ``kff [H, T, m]``: the first-input gains of MPC of every horizon of ``horizons``.

    ``base [T, size]``: the predicted data of every step (flat ``system.layout`` vectors), the same
    whichever solve asks (a network's output, ``ltv_system.from_packed``). The gains depend on the
    predictions only, so one set serves every true system (the episode and its surrogates).
    """
    gains = [mpc.window_gains(ltv_system.Predictions(base=base, k=k, layout=system.layout), system.variant,
                              terminal_cost) for k in horizons]
    return np.stack([K for K, _ in gains]), np.stack([kff for _, kff in gains])


def gains_metrics(system, opt, K, kff):
    """``{"cost", "regret", "diverged"}`` (batch ``[...]``) of the true closed loops ``u_t = -K_t x_t - kff_t``.

    As ``mpc.evaluate`` of ``mpc.run_mpc``'s rollout: diverged is a cost that is not finite or
    above ``mpc.DIVERGENCE_FACTOR`` times OPT's.
    """
    return trajectory_metrics(system, opt, *gains_rollout(system, K, kff))


def gains_rollout(system, K, kff):
    """``(x [..., T+1, n], u [..., T, m])``: the true closed loops ``u_t = -K_t x_t - kff_t`` from x_0 = 0."""
    with np.errstate(over="ignore", invalid="ignore"):
        return mpc.rollout_gains(system, K, kff)


def trajectory_metrics(system, opt, x, u):
    """:func:`gains_metrics` of the true closed loop ``x [..., T+1, n]``, ``u [..., T, m]``."""
    with np.errstate(over="ignore", invalid="ignore"):
        cost = ltv_system.trajectory_cost(system, x, u)
        diverged = mpc.diverged_costs(cost, opt.cost)
        return {"cost": cost, "regret": cost - opt.cost, "diverged": diverged}


def gains_regret(system, opt, K, kff):
    """The regret of :func:`gains_metrics`, infinite where the closed loop diverged."""
    metrics = gains_metrics(system, opt, K, kff)
    return np.where(metrics["diverged"], np.inf, metrics["regret"])


def bootstrap_horizons(base, system, horizons, K, kff, refit=None, surrogates=None, seed=None):
    """The own rule "bootstrap-horizon": the horizon in force at every step, ``[T]``, from revealed data only.

    ``base [T, size]``: the predicted data of every step (:func:`horizon_gains`); ``K, kff``: the
    gains of every horizon of ``horizons`` on it. Until the first choice (t < ``refit``) the largest
    horizon. At every ``t = refit, 2 refit, ...`` the data of steps ``< t`` is known, so the
    errors ``e_tau = prediction_tau - truth_tau`` (every entry, the clipped prediction the solvers
    use) of those t steps are; B (``surrogates``) surrogate episodes take as true data

        z_b[tau] = clip(prediction_tau - e[(tau + s_b) mod t]),     tau = 0..T-1,

    the revealed error sequence repeated circularly and shifted by ``s_b`` (uniform on 0..t-1,
    from ``numpy.random.default_rng((seed, t))``; the errors' correlation over time is kept, and
    clipping keeps Q, R and Qf positive). Every horizon's gains run on every surrogate (the gains do
    not depend on the true data), and the horizon of least mean surrogate regret (a diverged
    surrogate counts as infinite; all diverged: the shortest; ties: the first of ``horizons``) is
    in force until the next choice. The rule reads neither the data of steps ``>= t`` nor any
    error level. The horizons do not depend on the state, so the applied gains ``K_{k_t}[t]`` are
    known before the episode runs.
    """
    refit = BOOTSTRAP_REFIT if refit is None else refit
    surrogates = BOOTSTRAP_SURROGATES if surrogates is None else surrogates
    seed = BOOTSTRAP_SEED if seed is None else seed
    layout, T = system.layout, system.T
    prediction = ltv_system.clip(np.array(base, dtype=float), layout)
    errors = prediction - ltv_system.step_data(system)  # row tau is read only once tau < t
    horizons = np.asarray(horizons)
    choice = np.full(T, horizons.max())
    steps = np.arange(T)
    for t in range(refit, T, refit):
        shifts = np.random.default_rng((seed, t)).integers(0, t, surrogates)
        regret = np.zeros(len(horizons))
        for s in shifts:
            truth = ltv_system.clip(prediction - errors[(steps + s) % t], layout)
            surrogate = ltv_system.from_step_data(truth, layout, system.variant, system.system_seed)
            regret += gains_regret(surrogate, mpc.solve_opt(surrogate), K, kff)
        choice[t:] = horizons[np.argmin(regret)] if np.isfinite(regret).any() else horizons.min()
    return choice


def scheduled_gains(horizons, K, kff, horizon):
    """The gains applied when horizon ``horizon[t]`` is in force at step t: ``K_{k_t}[t]``, ``kff_{k_t}[t]``."""
    index = np.array([list(horizons).index(k) for k in horizon])
    steps = np.arange(index.size)
    return K[index, steps], kff[index, steps]


@dataclass
class Outcome:
    """One episode of a controller on a network's predictions: the closed loop it played (the bench measures it)."""

    x: np.ndarray  # [T+1, n] the true states, from x_0 = 0
    u: np.ndarray  # [T, m] the applied inputs
    horizon: np.ndarray  # [T] the horizon in force at every step
    law: tuple = None  # (K [T, m, n], kff [T, m]): the applied law u_t = -K_t x_t - kff_t
    extra: dict = None  # further columns of the controller's row (hedge: its guarantee, checked)


class Episode:
    """The episode of a network's predictions: the predicted data, the true system and the runs of every horizon."""

    def __init__(self, base, system, opt, horizons, terminal_cost):
        self.base, self.system, self.opt, self.horizons = ltv_system.read_only(base), system, opt, tuple(horizons)
        self.K, self.kff = ltv_system.read_only(horizon_gains(base, system, self.horizons, terminal_cost))

    @property
    def T(self):
        return self.system.T

    @cached_property
    def runs(self):
        """``(x [horizons, T+1, n], u [horizons, T, m])``: the true closed loops of the fixed horizons."""
        return ltv_system.read_only(gains_rollout(self.system, self.K, self.kff))

    @cached_property
    def fixed(self):
        """:func:`gains_metrics` of the fixed horizons, ``[horizons]`` each."""
        return ltv_system.read_only(trajectory_metrics(self.system, self.opt, *self.runs))

    def fixed_outcome(self, i):
        """The :class:`Outcome` of the fixed horizon ``horizons[i]``."""
        x, u = self.runs
        return Outcome(x[i], u[i], np.full(self.T, self.horizons[i]), law=(self.K[i], self.kff[i]))


class Bench:
    """The episode of a network's predictions for ``controllers.play``, and its rows (one per controller)."""

    @staticmethod
    def refuse(context):
        return None  # the network's settings are the script's to check (NETWORK_DIR, its system)

    def __init__(self, context, classes):
        self.context = context
        self.system, self.opt = context.system, context.opt

    def batches(self):
        return [()]

    def episodes(self, batch):
        s = self.context.settings
        yield Episode(self.context.predictions.base(self.system.T), self.system, self.opt, self.context.horizons,
                      s["TERMINAL_COST"])

    def rows(self, name, batch, outcomes):
        """``([row], [traces])`` of one controller's :class:`Outcome`: its closed loop checked and measured here."""
        (outcome,) = outcomes
        T, n, m = self.system.T, self.system.layout.n, self.system.layout.m
        x, u = controllers.applied(name, outcome, ((T + 1, n), (T, m)),
                                   lambda x, u: ltv_system.next_states(self.system, x, u))
        metrics, horizon = trajectory_metrics(self.system, self.opt, x, u), outcome.horizon
        row = controllers.row(name, {
            "controller": name, **self.context.labels, "cost": float(metrics["cost"]), "cost_vs_lqr": np.nan,
            "opt_cost": self.opt.cost, "regret": float(metrics["regret"]), "diverged": bool(metrics["diverged"]),
            "median_horizon": float(np.median(horizon))}, outcome.extra)
        times = trace_times(T)
        return [row], [{"time": times, "horizon": horizon[times].astype(float)}]
