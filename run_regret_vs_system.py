"""Regret against a constant of the system: the input bound U_MAX or the nonlinearity GAMMA.

For every value of the swept constant, online MPC on the corresponding system (ltv-constrained
with the batched interior-point backend for U_MAX, nonlinear with IPOPT for GAMMA; U_MAX = inf is the paper's LTV
system through the same solver, GAMMA = 0 likewise) for every noise setting, strength, horizon
and seed, with OPT of the same system.

    python run_regret_vs_system.py                       # U_MAX
    python run_regret_vs_system.py --swept=GAMMA --values=0,0.25,0.5,1,2 --out_dir=data/regret_vs_gamma
    python run_regret_vs_system.py --values=0.5,inf --horizons=10 --noise_strengths=0.1 --out_dir=/tmp/vs

Writes into OUT_DIR: results.csv (one row per episode, with ``swept, value``), trajectories.npz,
settings.json; resumable per value like the other sweeps.

The values are independent tasks: ``--workers=2`` computes them on a local Dask cluster of two
processes, ``--scheduler=tcp://host:port`` on a running one, with the same files (harness/parallel.py).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import numpy as np

import experiment
from harness import config, parallel, store, sweeps
import ltv_system
import mpc

# -----------------------------------------------------------------------------------------------
SWEPT = "U_MAX"  # the constant swept: "U_MAX" (ltv-constrained, batched) or "GAMMA" (nonlinear, ipopt)
VALUES = (0.25, 0.5, 1.0, 2.0, float("inf"))  # its values (U_MAX > 0, inf allowed; GAMMA finite)
NOISE_TYPES = ("disturbance", "full")  # which data is predicted with error: see ltv_system.NOISE_TYPES
NOISE_STRENGTHS = (0.0, 0.1)  # eps: errors are eps * U(-1, 1)
HORIZONS = (10, 30)  # prediction horizons k, in steps
SEEDS = (200,)  # noise seeds, one generator per episode
U_MAX = float("inf")  # the input bound of the GAMMA sweep (inf: none)
EPISODE_LENGTH = 100  # T, steps
SYSTEM_SEED = 100  # seed of the disturbance w of the true system
VARIANT = "published"  # "published" (the published figures), "paper-text" (the paper's equations) or
# "bounded" (the published system, the growing weight of Q_t stopped at T = 200: ltv_system)
TERMINAL_COST = "myopic"  # "myopic" (published), "zero" or "dare": see mpc.terminal_values
OUT_DIR = "data/regret_vs_u_max"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
WORKERS = 0  # processes computing the values: 1 (this one), N > 1 (a local Dask cluster), 0 (auto: one per core for
# ipopt, 1 for batched, whose values take under a second each: less than a cluster's start);
# the files are the same bytes (see harness/parallel.py)
SCHEDULER = ""  # address of a running Dask scheduler whose workers compute the values, tcp://host:port ("": none)
# -----------------------------------------------------------------------------------------------

# U_MAX: the batched backend is within 2e-7 of DPP at tight tolerance in every regret of the default sweep, where DPP
# at Clarabel's default tolerance is off by up to 5e-4 (docs/speed.md)
SYSTEMS = {"U_MAX": ("ltv-constrained", "batched"), "GAMMA": ("nonlinear", "ipopt")}


def settings_for(s, value):
    """The system settings (as the grid script takes them) of one value of the swept constant."""
    system, backend = SYSTEMS[s["SWEPT"]]
    return {**s, "SYSTEM": system, "BACKEND": backend, "X_MAX": float("inf"),
            "U_MAX": value if s["SWEPT"] == "U_MAX" else s["U_MAX"],
            "GAMMA": value if s["SWEPT"] == "GAMMA" else 0.0}


def validate(s):
    config.check_choices("SWEPT", s["SWEPT"], tuple(SYSTEMS))
    experiment.check_shared(s)
    config.check_numbers("HORIZONS", s["HORIZONS"], 1, s["EPISODE_LENGTH"], integer=True)
    config.check_choices("TERMINAL_COST", s["TERMINAL_COST"], ("myopic", "zero", "dare"))
    if s["SWEPT"] == "U_MAX":
        config.check_numbers("VALUES", s["VALUES"], 1e-9, allow_inf=True)
    else:
        config.check_numbers("VALUES", s["VALUES"], -float("inf"))
        if not all(np.isfinite(s["VALUES"])):
            raise config.ConfigError(f"VALUES: GAMMA values must be finite, got {s['VALUES']}")
    for value in s["VALUES"]:
        experiment.check_system(settings_for(s, value))
    width = experiment.error_width(settings_for(s, s["VALUES"][0]), s["SEEDS"])  # once: the budget bisects
    experiment.check_budget(s, lambda s: estimate(s, width), [("EPISODE_LENGTH", "steps", False),
                                                               ("SEEDS", "seeds", True)], globals())


def estimate(s, width):
    """``(peak bytes, seconds)`` of the sweep: one chunk per value, every horizon in it, its arrays kept."""
    T, per_value = s["EPISODE_LENGTH"], len(s["NOISE_TYPES"]) * len(s["NOISE_STRENGTHS"]) * len(s["SEEDS"])
    kept = experiment.trajectory_bytes(per_value * len(s["HORIZONS"]), T, width[1])
    chunks = []
    for value in s["VALUES"]:
        costs = [experiment.chunk_estimate(settings_for(s, value), T, k, s["SEEDS"], width) for k in s["HORIZONS"]]
        chunks.append((max(nbytes for nbytes, _ in costs) + kept, sum(seconds for _, seconds in costs)))
    workers = 1 if s["SCHEDULER"] else parallel.local_workers(s, len(chunks), True)
    return experiment.sweep_estimate(chunks, kept * len(chunks), workers)


def value_chunk(s, value, progress):
    """The rows and arrays (x, u) of one value of the swept constant: every horizon, setting, strength, seed.

    ``progress``: a tqdm bar advanced per solve, or False.
    """
    system = ltv_system.make_system(s["EPISODE_LENGTH"], s["SYSTEM_SEED"], s["VARIANT"])  # both systems' data
    value_settings = settings_for(s, value)
    opt = experiment.solve_opt(value_settings, system)
    n, m = experiment.dimensions(value_settings)
    tables, xs, us = [], [], []
    for k in s["HORIZONS"]:
        predictions = experiment.predict(value_settings, system, k, s["SEEDS"])
        rollout = experiment.run_online(value_settings, system, predictions, progress)
        table = store.grid_table(mpc.evaluate(system, opt, rollout), noise_type=s["NOISE_TYPES"],
                                      noise_strength=s["NOISE_STRENGTHS"], seed=s["SEEDS"])
        table.insert(0, "value", value)
        table.insert(0, "swept", s["SWEPT"])
        table.insert(4, "horizon", k)
        tables.append(table)
        xs.append(rollout.x.reshape(-1, system.T + 1, n))
        us.append(rollout.u.reshape(-1, system.T, m))
    table = store.add_columns(store.concat(tables), episode_length=system.T,
                                   **experiment.system_columns(value_settings),
                                   system_seed=s["SYSTEM_SEED"], variant=s["VARIANT"],
                                   terminal_cost=s["TERMINAL_COST"])
    return table, {"x": np.concatenate(xs), "u": np.concatenate(us)}


def tables(s):
    """The row grid of results.csv: one episode per value, noise type, strength, horizon and seed."""
    grid = {"swept": (s["SWEPT"],), "value": s["VALUES"], "noise_type": s["NOISE_TYPES"],
            "noise_strength": s["NOISE_STRENGTHS"], "horizon": s["HORIZONS"], "seed": s["SEEDS"]}
    return {"results.csv": store.table_record(grid)}


def main(argv=None):
    s = config.configure(globals(), argv, validate)
    started = store.now()
    chunks = {f"value_{i:03d}": value for i, value in enumerate(s["VALUES"])}
    per_value = len(s["NOISE_TYPES"]) * len(s["NOISE_STRENGTHS"]) * len(s["SEEDS"]) * len(s["HORIZONS"])
    with parallel.connect(s) as cluster, sweeps.open_sweep(__file__, s, chunks, tables=tables(s),
                                                           inputs=experiment.run_inputs(s)) as sweep:
        cluster.run(sweep, value_chunk, chunks, solves={key: per_value * s["EPISODE_LENGTH"] for key in chunks},
                    desc="solves", slow=SYSTEMS[s["SWEPT"]][1] != "batched")
        table = sweep.finish()
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
