"""The best prediction horizon for every prediction error: the map k*(eps), measured and predicted.

The paper's open question ("what is the optimal prediction horizon for a specific level of
prediction error?"), answered exactly for its system (or any unconstrained LQ system, SYSTEM: the
bound's terms are its Riccati window solutions): for every episode length, noise setting and
strength on a fine log grid, online MPC with every horizon k = 1..T over many noise seeds
(batched Riccati, the grid script's path), the best horizon with its seed spread and what it gains
over k = T, beside the horizon Lin et al.'s bound predicts from the measured responses
(``best_horizon`` module docstring).

    python run_best_horizon.py
    python run_best_horizon.py --episode_lengths=30 --noise_strengths=0.01,1 --seeds=200,201 --out_dir=/tmp/best

Writes into OUT_DIR: results.csv (one row per episode: no trajectories, there are 200,000
episodes), k_star.csv (one row per T, setting and eps: measured and predicted best horizons),
settings.json. Chunks (one per T and horizon) resume as in every sweep.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

import experiment
import mpc
from harness import config, store, sweeps
from metrics import best_horizon

# -----------------------------------------------------------------------------------------------
NOISE_TYPES = ("disturbance", "full")  # which data is predicted with error: see ltv_system.NOISE_TYPES
NOISE_STRENGTHS = tuple(float(f"{e:.3g}") for e in np.geomspace(1e-3, 1.0, 25))  # eps, 1e-3..1 (log grid)
EPISODE_LENGTHS = (100,)  # T, steps; every horizon k = 1..T is run (T = 200 takes 8 times as long)
SEEDS = tuple(range(200, 220))  # noise seeds, one generator per episode
SYSTEM = "ltv"  # an unconstrained LQ system (its BACKENDS include "riccati"): "ltv", "double-integrator", or the
# import path of a system module of one's own (see systems/__init__.py)
SYSTEM_SEED = 100  # seed of the disturbance w of the true system
VARIANT = "published"  # "published" (the published figures) or "paper-text" (the paper's equations)
Q1_WINDOW = 30  # lags at which the matrix responses q1 are measured (beyond: their fitted decay)
OUT_DIR = "data/best_horizon"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
# -----------------------------------------------------------------------------------------------


def validate(s):
    experiment.check_shared(s)
    config.check_choices("NOISE_TYPES", s["NOISE_TYPES"], ("disturbance", "full"))
    config.check_numbers("Q1_WINDOW", s["Q1_WINDOW"], 2, experiment.MAX_EPISODE_LENGTH, integer=True)
    experiment.check_unconstrained(s, "the bound's terms are")
    experiment.check_system(system_settings(s))
    width = experiment.error_width(system_settings(s), s["SEEDS"])  # once: the budget bisects on the estimate
    experiment.check_budget(s, lambda s: estimate(s, width), [("EPISODE_LENGTHS", "steps", False),
                                                               ("SEEDS", "seeds", True)], globals())


def system_settings(s):
    """The settings a system module reads: the Riccati backend, the published terminal cost, the noise models."""
    return dict(experiment.riccati_settings(s), PREDICTIONS="noise")


_ROW_BYTES = 300  # a row of results.csv read back and concatenated (8 columns; pandas' objects for the names)


def estimate(s, width):
    """``(peak bytes, seconds)``: the chunks of every T and k = 1..T (time linear in k: the mean of k = 1 and
    k = T times T), then every row of results.csv assembled. ``width``: ``experiment.error_width``."""
    (columns, layout), episodes = width, len(s["NOISE_TYPES"]) * len(s["NOISE_STRENGTHS"]) * len(s["SEEDS"])
    draws, peak, seconds = len(s["NOISE_TYPES"]) * len(s["SEEDS"]), 0.0, 0.0
    for T in s["EPISODE_LENGTHS"]:
        ends = [mpc.run_estimate(episodes, draws, T, k, columns, layout.size, "riccati") for k in (1, T)]
        peak = max(peak, max(nbytes for nbytes, _ in ends) + experiment.SYSTEM_STEP_BYTES * T)
        seconds += T * (ends[0][1] + ends[1][1]) / 2 + T * experiment.OPT_STEP_SECONDS * T
    rows = episodes * sum(s["EPISODE_LENGTHS"])
    return experiment.PROCESS_BYTES + max(peak, 2 * _ROW_BYTES * rows), seconds


def system_and_opt(s, T):
    """The true system of T steps and its OPT: the same for every horizon, computed once per process."""
    return experiment.system_and_opt(system_settings(s), T)


def chunk(s, T, k):
    """Rows of every episode of horizon k at episode length T."""
    system, opt = system_and_opt(s, T)
    predictions = experiment.predict(system_settings(s), system, k, s["SEEDS"])  # the noise models' ("iid")
    metrics = mpc.evaluate(system, opt, mpc.run_mpc(system, predictions))
    metrics = {name: metrics[name] for name in ("regret", "opt_cost", "sum_e2", "diverged")}
    table = store.grid_table(metrics, noise_type=s["NOISE_TYPES"], noise_strength=s["NOISE_STRENGTHS"],
                                  seed=s["SEEDS"])
    table.insert(0, "episode_length", T)
    table.insert(3, "horizon", k)
    return table


def predicted(s, table):
    """k_star.csv: the measured best horizons with the bound's prediction beside them."""
    best = best_horizon.best_horizons(table)
    for T in s["EPISODE_LENGTHS"]:
        terms = best_horizon.bound_terms(*system_and_opt(s, T), q1_window=s["Q1_WINDOW"])
        for i in best.index[best["episode_length"] == T]:
            best.loc[i, "k_star_theory"] = best_horizon.theory_best(terms, best.loc[i, "noise_type"],
                                                                     best.loc[i, "noise_strength"])
    best["k_star_theory"] = best["k_star_theory"].astype(int)
    mean = table.groupby(best_horizon.KEYS + ["horizon"])["regret"].mean()
    at_theory = [mean.get((T, n, e, k), np.nan) for T, n, e, k in
                 best[best_horizon.KEYS + ["k_star_theory"]].itertuples(index=False)]
    best["regret_at_k_star_theory"] = at_theory
    return best


def tables(s):
    """The row grid of k_star.csv: one row per episode length, noise type and strength."""
    grid = {"episode_length": s["EPISODE_LENGTHS"], "noise_type": s["NOISE_TYPES"], "noise_strength": s["NOISE_STRENGTHS"]}
    return {"results.csv": store.table_record(), "k_star.csv": store.table_record(grid)}


def main(argv=None):
    s = config.configure(globals(), argv, validate, experiment.system_defaults, experiment.plug_in_parameters)
    started = store.now()
    chunks = {f"T_{T:04d}_horizon_{k:04d}": (T, k) for T in s["EPISODE_LENGTHS"] for k in range(1, T + 1)}
    with sweeps.open_sweep(__file__, s, chunks, extra=("k_star.csv",), tables=tables(s),
                           inputs=experiment.run_inputs(s)) as sweep:
        pending = sweep.pending()
        # A horizon's sweep takes about k steps of all its episodes: the bar counts those, so its ETA holds.
        with tqdm(total=sum(k for T, k in map(chunks.get, pending)), desc="horizons", unit="sweep step") as bar:
            for key in pending:
                T, k = chunks[key]
                bar.set_postfix_str(f"T = {T}, k = {k}", refresh=False)
                sweep.save(key, chunk(s, T, k))
                bar.update(k)
        table = sweep.finish(derived={"k_star.csv": lambda finished: predicted(s, finished)})  # checksummed with it
    best = pd.read_csv(Path(s["OUT_DIR"]) / "k_star.csv")
    columns = best_horizon.KEYS + ["k_star", "k_star_p10", "k_star_p90", "k_star_theory", "gain"]
    print(best[columns].to_string(index=False))
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
