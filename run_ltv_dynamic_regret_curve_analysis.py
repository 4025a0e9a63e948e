"""Regret of online MPC against episode length T, for horizons that are a fixed share of T.

The regret-curve study of the paper (docs/spec.md): for every T, a system of T steps (the disturbance
draw is prefix-consistent, so shorter episodes see the first rows of a longer one's), OPT, and
online MPC with ``k = int(ratio * T)`` for every noise setting and strength. Sublinear regret
means regret / T -> 0.

    python run_ltv_dynamic_regret_curve_analysis.py
    python run_ltv_dynamic_regret_curve_analysis.py --episode_lengths=20,40 --noise_strengths=0,0.1 --out_dir=/tmp/curve

Writes into OUT_DIR: results.csv (one row per episode), trajectories.npz (x [rows, Tmax+1, n],
u [rows, Tmax, m] in row order, n, m of the system, NaN past each episode's T), settings.json. While it runs,
finished (T, ratio) chunks are kept in OUT_DIR/chunks/: an interrupted run resumes where it
stopped when rerun with the same settings.

The (T, ratio) chunks are independent tasks: ``--workers=2`` computes them on a local Dask cluster of two
processes, ``--scheduler=tcp://host:port`` on a running one, with the same files (harness/parallel.py).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import numpy as np

import experiment
from harness import config, parallel, store, sweeps
import mpc
import predictions

# -----------------------------------------------------------------------------------------------
PREDICTIONS = "noise"  # where predictions come from: "noise" (the truth plus NOISE_MODEL's errors, below), "file"
# (--predictions_file=PATH.npz), "network" (--network_dir=a folder of run_ltv_with_nn_predictions.py), or the import
# path package.module:Name of a predictor or forecaster of one's own (predictions/__init__.py)
NOISE_TYPES = ("disturbance", "full")  # which data is predicted with error: see ltv_system.NOISE_TYPES
NOISE_MODEL = "iid"  # how errors depend on lookahead and time: "iid" (the paper's), "cumulative", "decaying:BETA",
# "growing:P", "regime"; see noise_models
NOISE_STRENGTHS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.5, 1.0)  # eps: errors are eps * U(-1, 1)
HORIZON_RATIOS = (0.1, 0.5, 1.0)  # horizon k = int(ratio * T), ratio in (0, 1]
EPISODE_LENGTHS = tuple(range(20, 201, 20))  # T, steps
NOISE_SEEDS = (200,)  # noise seeds, one generator per episode (the paper used one)
SYSTEM_SEED = 100  # seed of the disturbance w of the true system
SYSTEM = "ltv"  # "ltv" (the paper's), "ltv-constrained" (--u_max, --x_max), "nonlinear" (--u_max, --gamma),
# "pendulum" (--u_max), or the import path of a system module of one's own (mypackage.mysystem; see
# systems/__init__.py); a system's own parameters are settings of the runs on it (systems/<name>.py, PARAMETERS)
VARIANT = "published"  # "published" (the published figures), "paper-text" (the paper's equations) or
# "bounded" (the published system, the growing weight of Q_t stopped at T = 200: ltv_system)
BACKEND = "riccati"  # ltv: "riccati" (exact, batched), "cvxpy" (reference), "dpp" (compiled CVXPY);
# ltv-constrained: "dpp", "cvxpy" or "batched" (interior point, all episodes' windows at once: qp_batched);
# nonlinear, pendulum: "ipopt" (CasADi) or "batched" (Gauss-Newton interior point); other systems: their BACKENDS
TERMINAL_COST = "myopic"  # "myopic" (published), "zero", "dare" or "oracle": see mpc.terminal_values
OUT_DIR = "data/regret_curve"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
WORKERS = 0  # processes computing the (T, ratio) chunks: 1 (this one), N > 1 (a local Dask cluster), 0 (auto: one
# per core for the cvxpy, dpp, ipopt and batched backends, 1 for riccati); the files are the same bytes
# (see harness/parallel.py)
SCHEDULER = ""  # address of a running Dask scheduler whose workers compute the chunks, tcp://host:port ("": none)
# -----------------------------------------------------------------------------------------------


def validate(s):
    experiment.check_shared(s)
    experiment.check_system(s)
    one = getattr(experiment.predictor(s), "episode_length", None)  # a predictor of one T (a file's) or of any
    if one is not None and tuple(s["EPISODE_LENGTHS"]) != (one,):
        raise config.ConfigError(f"PREDICTIONS: {s['PREDICTIONS']!r} predicts episodes of T = {one} steps only and "
                                 f"EPISODE_LENGTHS sweeps {s['EPISODE_LENGTHS']}: give --episode_lengths={one} (its "
                                 "horizons int(ratio * T) within the predictions' lookahead), or run the grid script "
                                 "run_ltv_with_param_noise.py")
    config.check_numbers("HORIZON_RATIOS", s["HORIZON_RATIOS"], 0.0, 1.0)
    T = min(s["EPISODE_LENGTHS"])
    for ratio in s["HORIZON_RATIOS"]:
        if int(ratio * T) < 1:
            raise config.ConfigError(f"HORIZON_RATIOS: {ratio} gives horizon int({ratio} * {T}) = 0 "
                                         f"for T = {T}; the horizon must be >= 1")
    width = experiment.error_width(s, s["NOISE_SEEDS"])  # the system's, once: the budget bisects on the estimate
    experiment.check_budget(s, lambda s: estimate(s, width), [("EPISODE_LENGTHS", "steps", False),
                                                               ("NOISE_SEEDS", "seeds", True)], globals())
    # the predictor tried at the least and largest horizon once the sizes fit (it builds the system of T steps)
    horizons = [int(ratio * T) for T in s["EPISODE_LENGTHS"] for ratio in s["HORIZON_RATIOS"]]
    experiment.check_predictor(s, max(s["EPISODE_LENGTHS"]), horizons, "NOISE_SEEDS")


def estimate(s, width):
    """``(peak bytes, seconds)`` of the sweep: one chunk per (T, ratio), its arrays padded to the longest T."""
    longest, layout = max(s["EPISODE_LENGTHS"]), width[1]
    per_T = predictions.batch_size(experiment.prediction_axes(s), s["NOISE_SEEDS"])
    chunks = []
    for T in s["EPISODE_LENGTHS"]:
        for ratio in s["HORIZON_RATIOS"]:
            nbytes, seconds = experiment.chunk_estimate(s, T, int(ratio * T), s["NOISE_SEEDS"], width)
            chunks.append((nbytes + experiment.trajectory_bytes(per_T, longest, layout), seconds))
    workers = 1 if s["SCHEDULER"] else parallel.local_workers(s, len(chunks), s["BACKEND"] != "riccati")
    return experiment.sweep_estimate(chunks, experiment.trajectory_bytes(per_T * len(chunks), longest, layout), workers)


def length_chunk(s, chunk, progress):
    """The rows and arrays (x, u, NaN-padded to the longest T) of one ``(T, ratio)`` chunk.

    ``progress``: a tqdm bar advanced per solve, or False.
    """
    T, ratio = chunk
    n, m = experiment.dimensions(s)
    lengths = s["EPISODE_LENGTHS"]
    system = experiment.make_system(s, T)
    k = int(ratio * T)  # as published
    predictions = experiment.predict(s, system, k, s["NOISE_SEEDS"])
    rollout = experiment.run_online(s, system, predictions, progress)
    axes = experiment.prediction_axes(s)
    table = store.grid_table(mpc.evaluate(system, experiment.solve_opt(s, system), rollout), **axes,
                             seed=s["NOISE_SEEDS"])
    for position, (name, value) in enumerate([("horizon_ratio", ratio), ("episode_length", T),
                                              ("horizon", k)]):
        table.insert(len(axes) + position, name, value)
    table = store.add_columns(table, **experiment.system_columns(s),
                                   system_seed=s["SYSTEM_SEED"], variant=s["VARIANT"],
                                   backend=s["BACKEND"], terminal_cost=s["TERMINAL_COST"])
    return table, {"x": _pad(rollout.x.reshape(-1, T + 1, n), max(lengths) + 1),
                   "u": _pad(rollout.u.reshape(-1, T, m), max(lengths))}


def tables(s):
    """The row grid of results.csv: one episode per entry of the predictions' axes (noise type, strength), ratio,
    length and seed."""
    grid = {**experiment.prediction_axes(s), "horizon_ratio": s["HORIZON_RATIOS"],
            "episode_length": s["EPISODE_LENGTHS"], "seed": s["NOISE_SEEDS"]}
    return {"results.csv": store.table_record(grid)}


def main(argv=None):
    s = config.configure(globals(), argv, validate, experiment.system_defaults, experiment.plug_in_parameters)
    started = store.now()
    lengths = s["EPISODE_LENGTHS"]
    # repr: the shortest text that reads back as the same float, so distinct ratios never share a chunk
    chunks = {f"T_{T:04d}_ratio_{ratio!r}": (T, ratio) for T in lengths for ratio in s["HORIZON_RATIOS"]}
    per_T = predictions.batch_size(experiment.prediction_axes(s), s["NOISE_SEEDS"])
    with parallel.connect(s, experiment.plug_ins) as cluster, sweeps.open_sweep(
            __file__, s, chunks, tables=tables(s), inputs=experiment.run_inputs(s)) as sweep:
        cluster.run(sweep, length_chunk, chunks, solves={key: per_T * T for key, (T, _) in chunks.items()},
                    desc=f"{s['BACKEND']} solves", slow=s["BACKEND"] != "riccati",
                    bar=s["BACKEND"] != "riccati" or s["TERMINAL_COST"] == "dare")  # a DARE per window: seconds
        table = sweep.finish()
    print(sweeps.summary(sweep, table, started))


def _pad(a, length):
    """Pad the time axis (axis 1) of ``a`` with NaN to ``length``."""
    out = np.full((a.shape[0], length) + a.shape[2:], np.nan)
    out[:, : a.shape[1]] = a
    return out


if __name__ == "__main__":
    main()
