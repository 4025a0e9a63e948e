"""OPT, the clairvoyant controller, on the true system for several system seeds (the paper's, or SYSTEM).

The reference runs of the paper (docs/spec.md): the offline optimum for system seeds 100..104; seed
100 is the system of every other experiment (OPT's cost 51.2205 at T = 100).

    python run_ltv_ground_truth_parameters.py
    python run_ltv_ground_truth_parameters.py --system_seeds=100 --episode_length=20 --out_dir=/tmp/offline

Writes into OUT_DIR: results.csv (one row per system seed), trajectories.npz (x [seeds, T+1, n],
u [seeds, T, m] and w [seeds, T, n] in row order; n = m = 2 for the paper's system), settings.json.

The seeds are independent tasks: ``--workers=2`` computes them on a local Dask cluster of two
processes, ``--scheduler=tcp://host:port`` on a running one, with the same files (harness/parallel.py).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import pandas as pd

import experiment
from harness import config, parallel, store, sweeps

# -----------------------------------------------------------------------------------------------
SYSTEM = "ltv"  # "ltv" (the paper's) or any system of systems/ or of one's own (import path); OPT is the system's
# own (with its first backend's solver for a bounded or nonlinear one)
SYSTEM_SEEDS = (100, 101, 102, 103, 104)  # seeds of the disturbance w of the true system
EPISODE_LENGTH = 100  # T, steps
VARIANT = "published"  # "published" (the published figures), "paper-text" (the paper's equations) or
# "bounded" (the published system, the growing weight of Q_t stopped at T = 200: ltv_system)
OUT_DIR = "data/offline"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
WORKERS = 0  # processes computing the seeds: 1 (this one), N > 1 (a local Dask cluster), 0 (auto: 1, since OPT is
# one Riccati sweep a seed); the files are the same bytes (see harness/parallel.py)
SCHEDULER = ""  # address of a running Dask scheduler whose workers compute the seeds, tcp://host:port ("": none)
# -----------------------------------------------------------------------------------------------


def system_settings(s, seed=None):
    """The settings a system module reads: its first backend, the published terminal cost, a system seed."""
    module = experiment.system_module(s)
    return dict(s, BACKEND=module.BACKENDS[0], TERMINAL_COST="myopic",
                SYSTEM_SEED=s["SYSTEM_SEEDS"][0] if seed is None else seed)


def validate(s):
    experiment.check_shared(s)
    experiment.check_system(system_settings(s))
    layout = experiment.make_system(system_settings(s), 2).layout
    experiment.check_budget(s, lambda s: estimate(s, layout), [("EPISODE_LENGTH", "steps", False),
                                                                ("SYSTEM_SEEDS", "seeds", True)], globals())


def estimate(s, layout):
    """``(peak bytes, seconds)``: OPT of one seed at a time, then every seed's x, u and w assembled."""
    T, seeds, n, m = s["EPISODE_LENGTH"], len(s["SYSTEM_SEEDS"]), layout.n, layout.m
    rows = 8 * seeds * ((T + 1) * n + T * m + T * n)
    return experiment.PROCESS_BYTES + max(experiment.SYSTEM_STEP_BYTES * T, 2 * rows), experiment.OPT_STEP_SECONDS * T * seeds


def seed_chunk(s, seed):
    """The row and arrays (x, u, w) of OPT on the system of ``seed``."""
    settings = system_settings(s, seed)
    system = experiment.make_system(settings, s["EPISODE_LENGTH"])
    opt = experiment.solve_opt(settings, system)
    table = pd.DataFrame({"system_seed": [seed], "episode_length": [system.T],
                          "opt_cost": [opt.cost], "variant": [s["VARIANT"]]})
    return table, {"x": opt.x[None], "u": opt.u[None], "w": system.w[None]}


def main(argv=None):
    s = config.configure(globals(), argv, validate, experiment.system_defaults, experiment.plug_in_parameters)
    started = store.now()
    chunks = {f"system_seed_{seed}": seed for seed in s["SYSTEM_SEEDS"]}
    with parallel.connect(s, experiment.system_module) as cluster, sweeps.open_sweep(
            __file__, s, chunks, tables={"results.csv": store.table_record({"system_seed": s["SYSTEM_SEEDS"]})},
            inputs=experiment.run_inputs(s)) as sweep:
        cluster.run(sweep, seed_chunk, chunks, desc="OPT solves", slow=False)  # one Riccati solve a chunk
        table = sweep.finish()
    print(table.to_string(index=False))
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
