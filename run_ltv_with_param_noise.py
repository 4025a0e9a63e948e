"""Regret and per-step error of online MPC over prediction-error strength and horizon (T = 100).

The grid of the paper (docs/spec.md): noise setting x strength x horizon x noise seed, every episode
on the same system (system seed 100). The gains of every episode sharing a horizon come from one
batched Riccati sweep, so the default 800-episode grid takes about a second.

    python run_ltv_with_param_noise.py
    python run_ltv_with_param_noise.py --noise_types=disturbance --noise_strengths=0.1 --horizons=50 --seeds=200 --backend=cvxpy --out_dir=/tmp/x

Writes into OUT_DIR: results.csv (one row per episode), trajectories.npz (x [rows, T+1, n],
u [rows, T, m] in row order; n, m of the system), settings.json. While it runs, finished horizons are kept in
OUT_DIR/chunks/: an interrupted run resumes where it stopped when rerun with the same settings.

The horizons are independent tasks: ``--workers=2`` computes them on a local Dask cluster of two
processes, ``--scheduler=tcp://host:port`` on a running one, with the same files (harness/parallel.py).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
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
NOISE_STRENGTHS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)  # eps: errors are eps * U(-1, 1)
HORIZONS = tuple(range(10, 101, 10))  # prediction horizons k, in steps (1 <= k <= EPISODE_LENGTH; 0, no
# predictions, with TERMINAL_COST "dare": the LQR law)
SEEDS = (200, 201, 202, 203, 204)  # noise seeds, one generator per episode
EPISODE_LENGTH = 100  # T, steps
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
OUT_DIR = "data/param_noise"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
WORKERS = 0  # processes computing the horizons: 1 (this one), N > 1 (a local Dask cluster), 0 (auto: one per
# core for the cvxpy, dpp, ipopt and batched backends, 1 for riccati); the files are the same bytes (see harness/parallel.py)
SCHEDULER = ""  # address of a running Dask scheduler whose workers compute the horizons, tcp://host:port ("": none)
# -----------------------------------------------------------------------------------------------


def validate(s):
    experiment.check_shared(s)
    experiment.check_system(s)
    shortest = 0 if s["TERMINAL_COST"] == "dare" else 1  # horizon 0 needs a terminal cost of its own
    config.check_numbers("HORIZONS", s["HORIZONS"], shortest, s["EPISODE_LENGTH"], integer=True)
    width = experiment.error_width(s, s["SEEDS"])  # the system's, once: the budget bisects on the estimate
    experiment.check_budget(s, lambda s: estimate(s, width), [("EPISODE_LENGTH", "steps", False),
                                                               ("SEEDS", "seeds", True)], globals())
    # the predictor tried at the least and largest horizon once the sizes fit (it builds the system of T steps)
    experiment.check_predictor(s, s["EPISODE_LENGTH"], s["HORIZONS"], "SEEDS")


def estimate(s, width):
    """``(peak bytes, seconds)`` of the sweep: one chunk per horizon, then the assembled trajectories."""
    T = s["EPISODE_LENGTH"]
    chunks = [experiment.chunk_estimate(s, T, k, s["SEEDS"], width) for k in s["HORIZONS"]]
    rows = predictions.batch_size(experiment.prediction_axes(s), s["SEEDS"]) * len(s["HORIZONS"])
    workers = 1 if s["SCHEDULER"] else parallel.local_workers(s, len(chunks), s["BACKEND"] != "riccati")
    return experiment.sweep_estimate(chunks, experiment.trajectory_bytes(rows, T, width[1]), workers)


def horizon_chunk(s, k, progress):
    """The rows and arrays (x, u) of horizon ``k``: every entry of the predictions' batch (noise setting, strength, seed).

    ``progress``: a tqdm bar advanced per solve, or False.
    """
    system, opt = experiment.system_and_opt(s, s["EPISODE_LENGTH"])
    n, m = experiment.dimensions(s)
    predictions = experiment.predict(s, system, k, s["SEEDS"])
    rollout = experiment.run_online(s, system, predictions, progress)
    axes = experiment.prediction_axes(s)
    table = store.grid_table(mpc.evaluate(system, opt, rollout), **axes, seed=s["SEEDS"])
    table.insert(len(axes), "horizon", k)
    table = store.add_columns(table, episode_length=system.T, **experiment.system_columns(s),
                                   system_seed=s["SYSTEM_SEED"],
                                   variant=s["VARIANT"], backend=s["BACKEND"],
                                   terminal_cost=s["TERMINAL_COST"])
    return table, {"x": rollout.x.reshape(-1, system.T + 1, n), "u": rollout.u.reshape(-1, system.T, m)}


def tables(s):
    """The row grid of results.csv: one episode per entry of the predictions' axes (noise type, strength), horizon and seed."""
    grid = {**experiment.prediction_axes(s), "horizon": s["HORIZONS"], "seed": s["SEEDS"]}
    return {"results.csv": store.table_record(grid)}


def main(argv=None):
    s = config.configure(globals(), argv, validate, experiment.system_defaults, experiment.plug_in_parameters)
    started = store.now()
    chunks = {f"horizon_{k:04d}": k for k in s["HORIZONS"]}  # one chunk per horizon
    n_episodes = predictions.batch_size(experiment.prediction_axes(s), s["SEEDS"])
    with parallel.connect(s, experiment.plug_ins) as cluster, sweeps.open_sweep(
            __file__, s, chunks, extra=experiment.prediction_kept(s), tables=tables(s),
            inputs=experiment.run_inputs(s)) as sweep:
        cluster.run(sweep, horizon_chunk, chunks, solves={key: n_episodes * s["EPISODE_LENGTH"] for key in chunks},
                    desc=f"{s['BACKEND']} solves", slow=s["BACKEND"] != "riccati",
                    bar=s["BACKEND"] != "riccati" or s["TERMINAL_COST"] == "dare")  # a DARE per window: seconds
        table = sweep.finish()
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
