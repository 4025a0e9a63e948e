"""Horizons and trusts chosen online: the published methods, the project's own rules and their limits.

Every controller of ``controllers`` (BAPS, GAPS, self-tuning lambda-confident control, fixed horizons,
the best fixed horizon in hindsight, the oracle that knows the error statistics, and the own
rules that know neither eps nor the error model) on the same episodes. On a time-varying system
(the paper's) the published three run on its MPC windows (``adaptive_varying``) beside the fixed
horizons and the own rules "averaged" and "corrected". The default is the
benchmark of the GAPS/BAPS code: the double integrator, errors accumulating along the window
("cumulative"), eps = 0.025, horizons 0..7, seed 0, T = 10^4.

    python run_adaptive_horizon.py
    python run_adaptive_horizon.py --episode_length=1000000 --out_dir=data/adaptive_horizon_1e6
    python run_adaptive_horizon.py --noise_model=iid --noise_strengths=0.01,0.025,0.1 --seeds=0,1,2 --out_dir=/tmp/a

With ``PREDICTIONS = "network"`` the predictions are those of the network that
run_ltv_with_nn_predictions.py trained (NETWORK_DIR), one episode per checkpoint, on the paper's
system it learned (SYSTEM "ltv" with that folder's EPISODE_LENGTH, SYSTEM_SEED and VARIANT, the
published "myopic" terminal cost): fixed-<k>, best-fixed and the own rule "bootstrap-horizon"
(``controllers.network.bootstrap_horizons``); the noise settings, SEEDS and EPISODES do not apply and are
refused unless left at their defaults:

    python run_adaptive_horizon.py --predictions=network --system=ltv --terminal_cost=myopic \
        --controllers=fixed,best-fixed,bootstrap-horizon --horizons=1..100 --episode_length=100 \
        --system_seed=100 --out_dir=data/adaptive_horizon_network

Any other predictor (``--predictions=file``, a forecaster or predictor class of one's own by import
path: predictions/__init__.py) runs every controller its predictions allow, one chunk per entry of
its axes (its columns replace noise_type and noise_strength; a predictor that is not seeded takes
one seed), the noise settings left at their defaults; on a time-invariant plant the controllers
read its predicted disturbances:

    python run_adaptive_horizon.py --predictions=examples.forecasters:persistence --out_dir=/tmp/persistence

Writes into OUT_DIR: results.csv (one row per controller, noise setting, strength, seed and
episode: cost, cost relative to the LQR law of the same episode, OPT's cost and the regret;
with a network, one row per controller and checkpoint, ``train_steps``, ``noise_type`` "network",
``noise_strength`` NaN, no seed or episode, and the ``median_horizon`` in force),
trajectories.npz (per row, at TRACE_POINTS steps: ``time``, the ``horizon`` in force and the
``trust`` of every lookahead, NaN where the controller has none; with a network no trust; with
COST_PERIOD, ``period_cost``: the true cost of every period of that many steps), settings.json.
One chunk per noise setting, strength and seed (per checkpoint, per entry of a predictor's axes);
an interrupted run resumes. The chunks are independent tasks: ``--workers=2`` computes them on a
local Dask cluster of two processes, ``--scheduler=tcp://host:port`` on a running one, with the
same files (harness/parallel.py); WORKERS = 0 takes one per core when a chunk is estimated to take
10 s or more (the building's year: ``make building-year``). CONTROLLERS "all" (the default) stands for
every controller of the registry that runs on the system and the predictions, recorded by name in
settings.json. A controller of one's own is named by
the import path of its class (``--controllers=fixed,mymodule:MyController``, the interface in
controllers/__init__.py); every controller says itself what it cannot run on, and the script
refuses it in one line.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)

import itertools

import numpy as np
import pandas as pd

import controllers
from controllers import adaptive_varying, own_varying, plant
import experiment
from harness import config, parallel, store, sweeps
import ltv_system
import mpc
from predictions import noise_models
# -----------------------------------------------------------------------------------------------
PREDICTIONS = "noise"  # "noise": NOISE_MODEL's errors on the true data; "network": a trained network's predictions
# (--network_dir=..., --train_checkpoints=...; --system=ltv; then the noise settings, SEEDS and EPISODES do not apply
# and must stay at their defaults); or any other predictor ("file", package.module:Name; predictions/__init__.py),
# whose axes replace the noise settings (which must stay at their defaults)
SYSTEM = "double-integrator"  # a system of systems/: time-invariant ones run every controller, the paper's "ltv"
# (time-varying) runs fixed-<k>, best-fixed, averaged, corrected, and baps, gaps, gaps-final, self-tuning-lambda
# on its MPC windows (controllers.adaptive_varying)
NOISE_TYPES = ("disturbance",)  # which data is predicted with error: "disturbance", "none"; "full" on time-varying systems
NOISE_MODEL = "cumulative"  # "cumulative" (the GAPS/BAPS code's), "iid" (the paper's), "growing:P", "regime"; see noise_models
NOISE_STRENGTHS = (0.025,)  # eps
CONTROLLERS = ("all",)  # "all": every controller of controllers.REGISTRY that runs on this system and these
# predictions, in its order (settings.json records them by name); "fixed": fixed-<k> for every k of HORIZONS; or
# module:Class; see controllers
HORIZONS = tuple(range(8))  # the fixed horizons; the largest is how far the predictions reach
EPISODE_LENGTH = 10_000  # T, steps
EPISODES = 1  # episodes per seed, one after another; controllers keep what they learned
SEEDS = (0,)  # noise seeds; episode e of seed S draws its errors with noise seed S + 1,000,003 e
SYSTEM_SEED = 0  # seed of the disturbance w (the same in every episode)
VARIANT = "published"  # the paper's system (--system=ltv): "published", "paper-text" or "bounded"; see ltv_system
TERMINAL_COST = "dare"  # "dare" (what the time-invariant controllers assume) or, for the paper's system, "myopic"
COST_PERIOD = 0  # steps: on a time-varying system, the true cost of every period of this many steps of each row
# (trajectories.npz period_cost [rows, periods], the last with the terminal term; the building's year: 168, its
# weeks); 0: none
OUT_DIR = "data/adaptive_horizon"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
WORKERS = 0  # processes computing the chunks: 1 (this one), N > 1 (a local Dask cluster), 0 (auto: one per core when
# a chunk is estimated to take 10 s or more, else 1); the files are the same bytes (see harness/parallel.py)
SCHEDULER = ""  # address of a running Dask scheduler whose workers compute the chunks, tcp://host:port ("": none)
# -----------------------------------------------------------------------------------------------

_PARALLEL_SECONDS = 10.0  # a chunk estimated to take this long is worth a worker process (WORKERS = 0; starting a
# local cluster and its imports take a few seconds)
_EPISODE_SEED_STEP = 1_000_003  # noise seed of episode e of seed S: S + step * e (a prime, far from the seeds)
_NOISE_MODEL_ONLY = ("NOISE_TYPES", "NOISE_MODEL", "NOISE_STRENGTHS")  # read with PREDICTIONS "noise" only
_NOISE_ONLY = _NOISE_MODEL_ONLY + ("SEEDS", "EPISODES")  # not read with a network


def validate(s):
    experiment.check_shared(s)
    # A billion episodes of one step each is beyond any study here; what fits is checked by the budget.
    config.check_numbers("EPISODES", s["EPISODES"], 1, 10**9, integer=True)
    if s["PREDICTIONS"] == "network":
        validate_network(s)
    else:
        experiment.check_system(system_settings(s))
        shortest = 0 if kind(s) == "plant" else 1  # horizon 0, the LQR law, needs the DARE terminal cost
        config.check_numbers("HORIZONS", s["HORIZONS"], shortest, s["EPISODE_LENGTH"], integer=True)
        if max(s["HORIZONS"]) < 1:
            raise config.ConfigError("HORIZONS: the largest horizon must be >= 1 (it is how far the predictions reach)")
        for name in _NOISE_MODEL_ONLY if s["PREDICTIONS"] != "noise" else ():  # a predictor's axes replace them
            if s[name] != globals()[name]:
                raise config.ConfigError(f"{name}: does not apply with PREDICTIONS {s['PREDICTIONS']!r} (its own axes "
                                         f"label the chunks); leave it at {globals()[name]!r}")
    s = with_controllers(s)
    try:  # the names, then what each controller says of this system and these predictions
        controllers.check(s["CONTROLLERS"], s["HORIZONS"])
        reason = controllers.refusal(controllers.expand(s["CONTROLLERS"], s["HORIZONS"]), context(s))
    except ValueError as error:
        raise config.ConfigError(str(error)) from None
    if reason is not None:
        raise config.ConfigError(reason)
    config.check_numbers("COST_PERIOD", s["COST_PERIOD"], 0, s["EPISODE_LENGTH"], integer=True)
    if s["COST_PERIOD"] and kind(s) != "windows":
        raise config.ConfigError(f"COST_PERIOD: the costs per period are written on a time-varying system's MPC "
                                 f"windows (this run plays kind {kind(s)!r}); leave it at 0")
    check_budget(s)
    if s["PREDICTIONS"] not in ("noise", "network"):  # tried at the least and largest horizon once the sizes fit
        experiment.check_predictor(system_settings(s), s["EPISODE_LENGTH"], s["HORIZONS"], "SEEDS")


def check_budget(s):
    """The budget of the run (harness/budget.py), refused before any file is written if it cannot fit."""
    width = experiment.error_width(system_settings(s), s["SEEDS"]) if kind(s) == "windows" else None
    experiment.check_budget(s, lambda s: estimate(s, width), [
        ("EPISODE_LENGTH", "steps", False), ("EPISODES", "episodes", False), ("SEEDS", "seeds", True)], globals())


def estimate(s, width):
    """``(peak bytes, seconds)`` of the run: its chunks (:func:`chunk_costs`), WORKERS at a time, each worker
    holding one and making what is made once per process (the published rules' window sensitivities)."""
    chunks, nbytes, seconds, once, traces = chunk_costs(s, width)
    workers = workers_for(s, chunks, seconds)
    return (experiment.PROCESS_BYTES + nbytes) * workers + 2 * traces, -(-chunks // workers) * seconds + once


def workers_for(s, chunks, seconds):
    """The processes computing ``chunks`` chunks of ``seconds`` each here (a SCHEDULER's workers: not this machine's)."""
    return 1 if s["SCHEDULER"] else parallel.local_workers(s, chunks, seconds >= _PARALLEL_SECONDS)


def chunk_costs(s, width):
    """``(chunks, peak bytes of one, seconds of one, seconds once per process, bytes of every row's traces)``: one
    chunk per noise setting and strength (per checkpoint, per entry of a predictor's axes).

    A time-invariant plant: the episodes of a seed are built one at a time, what each controller keeps
    of them grows with EPISODES. Time-varying: every horizon's MPC on all seeds at once, the own rules'
    windows. Network: every horizon's gains on one episode.
    """
    T, K, here = s["EPISODE_LENGTH"], max(s["HORIZONS"]), kind(s)
    names = controllers.expand(s["CONTROLLERS"], s["HORIZONS"])
    once = 0.0
    if here == "network":
        from predictions import network  # imports torch: only with a network

        chunks = len(network.checkpoints(s))
    else:
        chunks = len(s["NOISE_TYPES"]) * len(s["NOISE_STRENGTHS"]) if s["PREDICTIONS"] == "noise" else len(entries(s))
    rows = len(names) * (1 if here == "network" else len(s["SEEDS"]) * s["EPISODES"])
    # per row: time and horizon at the trace times, the plant's trusts of every lookahead there, the periods' costs
    points = len(plant.trace_times(T))
    periods = -(-T // s["COST_PERIOD"]) if here == "windows" and s["COST_PERIOD"] else 0
    traces = 8 * rows * (points * (2 + (K if here == "plant" else 0)) + periods) * chunks
    if here == "plant":
        nbytes = (plant.STEP_BYTES + plant.KEPT_STEP_BYTES * len(names) * s["EPISODES"]) * T
        seconds = plant.CONTROLLER_STEP_SECONDS * len(names) * T * s["EPISODES"] * len(s["SEEDS"])
    elif here == "network":
        costs = [mpc.run_estimate(1, 0, T, k, 0, ltv_system.Layout(2, 2).size) for k in s["HORIZONS"]]
        nbytes = sum(b for b, _ in costs) + experiment.SYSTEM_STEP_BYTES * T
        seconds = sum(c for _, c in costs) + experiment.OPT_STEP_SECONDS * T
    else:
        seeds, (columns, layout) = len(s["SEEDS"]), width
        # a predictor makes every entry of its axes at once, each chunk then takes its own; one with fields makes
        # only the chunk's (experiment.predict_entry), but every entry once before the chunks (check_predictor)
        every = seeds * (1 if s["PREDICTIONS"] == "noise" else len(entries(s)))
        made = seeds if s["PREDICTIONS"] == "noise" or experiment.entry_alone(system_settings(s)) else every
        costs = [mpc.run_estimate(seeds, made, T, k, columns, layout.size, system_settings(s)["BACKEND"])
                 for k in s["HORIZONS"]]
        rules = sum(own_varying.rules_bytes(name, seeds, T, K, layout.size) for name in names)
        published = [name for name in names if name in adaptive_varying.RULE_STEP_SECONDS]
        window = adaptive_varying.sensitivities_cost(T, K, layout.n, layout.m, layout.size) if published else (0, 0)
        entries_bytes = 0 if s["PREDICTIONS"] == "noise" else 2 * 8 * made * T * K * layout.size  # all and one
        checked = 0 if s["PREDICTIONS"] == "noise" else 2 * 8 * every * T * K * layout.size
        nbytes = max(max(b for b, _ in costs) + rules + window[0] + entries_bytes,
                     checked) + experiment.SYSTEM_STEP_BYTES * T
        seconds = s["EPISODES"] * (sum(c for _, c in costs) + 2 * costs[-1][1] * any(n in own_varying.RULE_SECONDS
                                                                                    for n in names)
                                   + own_varying.rules_seconds(names, seeds, T, K)
                                   + sum(adaptive_varying.RULE_STEP_SECONDS[n] for n in published) * seeds * T)
        seconds += experiment.OPT_STEP_SECONDS * T
        dares, dares_once = dare_solves(s, names, T, K, layout, columns)
        seconds += mpc.DARE_SECONDS * dares
        once = window[1] + mpc.DARE_SECONDS * dares_once  # the sensitivities of the true data: the same for every chunk
    return chunks, nbytes, seconds, once, traces


def dare_solves(s, names, T, K, layout, columns):
    """``(per chunk, once per process)``: the DARE solves of TERMINAL_COST "dare" on a time-varying system's windows
    (``mpc.terminal_values``: one per distinct data of a window's last step, T per run where errors reach w alone,
    T per seed where they reach the rest), none with another terminal cost.

    Per episode: every fixed horizon's run, the own rules' runs (and their laws, which hedge reads), hedge's and
    adaptive-hedge's truncated OPT on the true data. Once: the published rules' sensitivities and the closed loop
    of the longest horizon that their checks read (``adaptive_varying``).
    """
    if s["TERMINAL_COST"] != "dare":
        return 0, 0
    predicted = T * (1 if columns <= layout.n else len(s["SEEDS"]))
    hedges = sum(name in ("hedge", "adaptive-hedge") for name in names)
    runs = len(s["HORIZONS"]) + sum(name in own_varying.RULE_SECONDS for name in names) * (1 + bool(hedges))
    published = hedges or any(name in adaptive_varying.RULE_STEP_SECONDS for name in names)
    once = T * (-(-K * layout.n // adaptive_varying.UNIT_BATCH) + 2) if published else 0
    return s["EPISODES"] * (runs * predicted + hedges * T), once


def validate_network(s):
    """The settings of PREDICTIONS "network": the paper's system of NETWORK_DIR, its checkpoints intact."""
    if s["SYSTEM"] != "ltv":
        raise config.ConfigError(f"SYSTEM: PREDICTIONS 'network' runs on the paper's system the network learned "
                                     f"(--system=ltv), got {s['SYSTEM']!r}")
    if s["TERMINAL_COST"] != "myopic":
        raise config.ConfigError(f"TERMINAL_COST: PREDICTIONS 'network' runs the published controller of "
                                     f"run_ltv_with_nn_predictions.py ('myopic'), got {s['TERMINAL_COST']!r}")
    for name in _NOISE_ONLY:
        if s[name] != globals()[name]:
            raise config.ConfigError(f"{name}: does not apply with PREDICTIONS 'network' (one episode with the "
                                         f"network's own errors); leave it at {globals()[name]!r}")
    config.check_numbers("HORIZONS", s["HORIZONS"], 1, s["EPISODE_LENGTH"], integer=True)
    if s["TRAIN_CHECKPOINTS"]:  # () stands for every checkpoint of NETWORK_DIR
        config.check_numbers("TRAIN_CHECKPOINTS", s["TRAIN_CHECKPOINTS"], 1, integer=True)
    from predictions import network  # imports torch: only with a network

    try:  # the folder's record, the system it learned, its checkpoints there and intact
        network.check(s)
    except ValueError as error:
        raise config.ConfigError(str(error)) from None


def entries(s):
    """The entries of the predictor's axes, one chunk each: ``{column: value}`` dicts, in order."""
    axes = experiment.prediction_axes(system_settings(s))
    return [dict(zip(axes, values)) for values in itertools.product(*axes.values())]


def with_controllers(s):
    """The settings with "all" in CONTROLLERS replaced by the name of every controller that runs on their system and
    predictions (``controllers.with_every``; recorded in settings.json, so that a rerun is the same run)."""
    if "all" not in s["CONTROLLERS"]:
        return s
    return dict(s, CONTROLLERS=controllers.with_every(s["CONTROLLERS"], context(s)))


def with_checkpoints(s):
    """The settings with TRAIN_CHECKPOINTS () replaced by every checkpoint of NETWORK_DIR (recorded in settings.json)."""
    if s["PREDICTIONS"] != "network" or s["TRAIN_CHECKPOINTS"]:
        return s
    from predictions import network  # imports torch: only with a network

    return dict(s, TRAIN_CHECKPOINTS=network.checkpoints(s))


def system_settings(s):
    """The settings a system module reads: no bounds, no nonlinearity, its first backend."""
    module = experiment.system_module(s)
    return dict(s, U_MAX=np.inf, X_MAX=np.inf, GAMMA=0.0, BACKEND=module.BACKENDS[0])


def not_time_invariant(s):
    """None if the settings' system is time-invariant with the DARE terminal cost, else why not."""
    return plant.why_not(experiment.make_system(system_settings(s), 2))


def kind(s):
    """The kind of episode the controllers play (``controllers.KINDS``), from the system and the predictions."""
    if s["PREDICTIONS"] == "network":
        return "network"
    return "plant" if not_time_invariant(s) is None else "windows"


def noise_seed(seed, episode):
    return seed + _EPISODE_SEED_STEP * episode


class NoisePredictions:
    """The predictions of NOISE_MODEL's errors of one noise setting and strength (none: the settings' checks only)."""

    def __init__(self, s, noise_type=None, eps=None):
        self.s, self.noise_type, self.eps = s, noise_type, eps
        self.chunk = dict(system_settings(s), NOISE_TYPES=(noise_type,), NOISE_STRENGTHS=(eps,))

    def __call__(self, system, k, seeds, episode):
        """``ltv_system.Predictions`` of horizon k, batch [1, 1, S], for the noise ``seeds`` in ``episode``."""
        return experiment.predict(self.chunk, system, k, tuple(noise_seed(seed, episode) for seed in seeds))

    def disturbances(self, system, K, seed, episode):
        """``what [T, K, n]`` of one seed's ``episode``."""
        draws = noise_models.draws(self.s["NOISE_MODEL"], system, K, (self.noise_type,), (noise_seed(seed, episode),))
        return plant.predicted_disturbances(system, draws, self.eps)

    def check_statistics(self):
        """ValueError unless the system and the noise model know the second moments of w and of the errors."""
        model, _ = noise_models.parse(self.s["NOISE_MODEL"])
        missing = [what for what, there in (
            ("the system's disturbance_covariance", hasattr(experiment.system_module(self.s), "disturbance_covariance")),
            ("the noise model's error_covariance", hasattr(model, "error_covariance"))) if not there]
        if missing:
            raise ValueError(f"needs {' and '.join(missing)} (SYSTEM {self.s['SYSTEM']!r}, NOISE_MODEL "
                             f"{self.s['NOISE_MODEL']!r})")

    def statistics(self, K, n):
        """``(E[w w'] [n, n], E[e e'] [K, K, n, n])`` at this strength: what oracle-statistics is told."""
        self.check_statistics()
        model, parameter = noise_models.parse(self.s["NOISE_MODEL"])
        Cw = experiment.system_module(self.s).disturbance_covariance(self.s)
        return Cw, self.eps ** 2 * model.error_covariance(K, n, parameter)


class PredictorPredictions:
    """The predictions of a predictor plug-in for one entry (``i``) of its axes, every seed."""

    def __init__(self, s, i=None):
        self.s, self.i = system_settings(s), i

    def __call__(self, system, k, seeds, episode):
        """``ltv_system.Predictions`` of horizon k, batch [1, 1, S] (the predictor's entry ``i``), for ``seeds``."""
        return experiment.predict_entry(self.s, system, k, tuple(noise_seed(seed, episode) for seed in seeds), self.i)

    def disturbances(self, system, K, seed, episode):
        """``what [T, K, n]``: the predicted disturbances of one seed's ``episode``, 0 past the episode's end."""
        w = self(system, K, (seed,), episode).dense()["w"][0, 0, 0]
        return np.where(np.isnan(w), 0.0, w)

    def check_statistics(self):
        raise ValueError(f"needs the second moments of the errors, which PREDICTIONS {self.s['PREDICTIONS']!r} does "
                         "not state (the noise models do)")


class NetworkPredictions:
    """The predictions of the network of NETWORK_DIR after ``steps`` updates: one prediction of every step."""

    def __init__(self, s, steps):
        self.s, self.steps = s, steps

    def base(self, T):
        """``[T, size]``: the predicted data of every step (``ltv_system.from_packed``), the same whichever solve asks."""
        from predictions import network  # imports torch: only with a network

        return ltv_system.from_packed(network.outputs(dict(self.s, TRAIN_CHECKPOINTS=(self.steps,)), T)[0])


def context(s, *key):
    """The ``controllers.Context`` of one chunk (noise setting and strength, or checkpoint); no key: for the checks."""
    if s["PREDICTIONS"] == "network":
        source, labels, sys_s = None, {}, system_settings(s)
        if key:
            source = NetworkPredictions(s, *key)
            labels = {"train_steps": key[0], "noise_type": "network", "noise_strength": np.nan}
    elif s["PREDICTIONS"] != "noise":
        source, sys_s = PredictorPredictions(s, *key), system_settings(s)
        labels = entries(s)[key[0]] if key else {}
    else:
        source = NoisePredictions(s, *key)
        labels = {"noise_type": key[0], "noise_strength": key[1]} if key else {}
        sys_s = source.chunk if key else system_settings(s)
    T, here = s["EPISODE_LENGTH"], kind(s)
    if here == "plant":  # its OPT is the plant's own (controllers.plant)
        make_system, solve_opt = lambda: experiment.make_system(sys_s, T), None
    else:
        make_system, solve_opt = (lambda: experiment.system_and_opt(sys_s, T)[0],
                                  lambda system: experiment.system_and_opt(sys_s, T)[1])
    return controllers.Context(kind=here, settings=sys_s, predictions=source, labels=labels,
                               make_system=make_system, solve_opt=solve_opt,
                               run_online=lambda system, p: experiment.run_online(sys_s, system, p, False),
                               time_invariant=None if here == "network" else not_time_invariant(s),
                               next_states=experiment.next_states(sys_s))


def chunk(s, *key):
    """Rows and arrays of every controller, seed and episode of one noise setting and strength (of one checkpoint)."""
    names = controllers.expand(s["CONTROLLERS"], s["HORIZONS"])
    here = context(s, *key)
    bench = controllers.bench(names, here)
    rows, traces = [], []
    for batch in bench.batches():  # one noise seed (a time-invariant plant), every seed, or the network's episode
        outcomes = controllers.play(names, here, bench, batch)
        for name in names:
            more_rows, more_traces = bench.rows(name, batch, outcomes[name])
            rows += more_rows
            traces += more_traces
    arrays = {name: np.array([trace[name] for trace in traces]) for name in traces[0]}
    table = store.add_columns(pd.DataFrame(rows), episode_length=s["EPISODE_LENGTH"], system=s["SYSTEM"],
                                   noise_model=s["NOISE_MODEL"] if s["PREDICTIONS"] == "noise" else s["PREDICTIONS"],
                                   system_seed=s["SYSTEM_SEED"])
    return table, arrays


def compute(s, key):
    """:func:`chunk` of ``key`` (a tuple) as a task of ``harness.parallel``: ``(table, arrays)``."""
    return chunk(s, *key)


def keep_predictions(s):
    """Make the predictions of the longest horizon once in this process, after the sweep opened its folder, so that
    what a predictor keeps there (the weather's fitted forecasts) is written before the workers read it."""
    if s["PREDICTIONS"] not in ("noise", "network"):
        sys_s = system_settings(s)
        experiment.predict(sys_s, experiment.make_system(sys_s, s["EPISODE_LENGTH"]), max(s["HORIZONS"]),
                           s["SEEDS"][:1])


def tables(s):
    """The row grid of results.csv: one row per controller and episode (per checkpoint with a network)."""
    names = tuple(controllers.expand(s["CONTROLLERS"], s["HORIZONS"]))
    if s["PREDICTIONS"] == "network":
        grid = {"controller": names, "train_steps": s["TRAIN_CHECKPOINTS"]}
    elif s["PREDICTIONS"] != "noise":
        grid = {"controller": names, **experiment.prediction_axes(system_settings(s)), "seed": s["SEEDS"],
                "episode": range(s["EPISODES"])}
    else:
        grid = {"controller": names, "noise_type": s["NOISE_TYPES"], "noise_strength": s["NOISE_STRENGTHS"],
                "seed": s["SEEDS"], "episode": range(s["EPISODES"])}
    return {"results.csv": store.table_record(grid)}


def main(argv=None):
    s = with_controllers(with_checkpoints(config.configure(globals(), argv, validate, experiment.system_defaults,
                                                           experiment.plug_in_parameters)))
    started = store.now()
    if s["PREDICTIONS"] == "network":
        chunks = {f"train_steps_{steps:06d}": (steps,) for steps in s["TRAIN_CHECKPOINTS"]}
    elif s["PREDICTIONS"] != "noise":
        chunks = {f"entry_{i:04d}": (i,) for i in range(len(entries(s)))}
    else:
        chunks = {f"{noise_type}_eps_{eps!r}": (noise_type, eps) for noise_type in s["NOISE_TYPES"]
                  for eps in s["NOISE_STRENGTHS"]}
    width = experiment.error_width(system_settings(s), s["SEEDS"]) if kind(s) == "windows" else None
    _, _, seconds, _, _ = chunk_costs(s, width)
    slow = seconds >= _PARALLEL_SECONDS  # WORKERS = 0: a worker per core
    with parallel.connect(s, experiment.plug_ins) as cluster, sweeps.open_sweep(
            __file__, s, chunks, extra=experiment.prediction_kept(system_settings(s)), tables=tables(s),
            inputs=experiment.run_inputs(system_settings(s))) as sweep:
        if sweep.pending() and (s["SCHEDULER"] or parallel.local_workers(s, len(sweep.pending()), slow) > 1):
            keep_predictions(s)
        cluster.run(sweep, compute, chunks, desc="chunks", slow=slow, bar=True)
        table = sweep.finish()
    means = table.groupby("controller", sort=False)[["cost_vs_lqr", "regret"]].mean()  # over every chunk
    print(means.to_string(float_format=lambda v: f"{v:.6g}"))
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
