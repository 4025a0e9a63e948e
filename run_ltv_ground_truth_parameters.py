"""OPT, the clairvoyant controller, on the true system for several system seeds.

The reference runs of the paper (SPEC.md): the offline optimum for system seeds 100..104; seed
100 is the system of every other experiment (OPT's cost 51.2205 at T = 100).

    python run_ltv_ground_truth_parameters.py
    python run_ltv_ground_truth_parameters.py --system_seeds=100 --episode_length=20 --out_dir=/tmp/offline

Writes into OUT_DIR: results.csv (one row per system seed), trajectories.npz (x [seeds, T+1, 2],
u [seeds, T, 2], xbar [T+1, 2] and w [seeds, T, 2] in row order), settings.json.
"""

import numpy as np
import pandas as pd

import experiment
import ltv_system
import mpc

# -----------------------------------------------------------------------------------------------
SYSTEM_SEEDS = (100, 101, 102, 103, 104)  # seeds of the disturbance w of the true system
EPISODE_LENGTH = 100  # T, steps
VARIANT = "published"  # "published" (the published figures) or "paper-text" (the paper's equations)
OUT_DIR = "data/offline"  # output folder
# -----------------------------------------------------------------------------------------------


def validate(s):
    experiment.check_shared(s)


def main(argv=None):
    s = experiment.configure(globals(), argv, validate)
    started = experiment.now()
    systems = [ltv_system.make_system(s["EPISODE_LENGTH"], seed, s["VARIANT"]) for seed in s["SYSTEM_SEEDS"]]
    opts = [mpc.solve_opt(system) for system in systems]
    table = pd.DataFrame({"system_seed": s["SYSTEM_SEEDS"], "episode_length": s["EPISODE_LENGTH"],
                          "opt_cost": [opt.cost for opt in opts], "variant": s["VARIANT"]})
    experiment.write_table(table, f"{s['OUT_DIR']}/results.csv")
    experiment.write_arrays(f"{s['OUT_DIR']}/trajectories.npz", x=np.stack([o.x for o in opts]),
                            u=np.stack([o.u for o in opts]), xbar=systems[0].xbar,
                            w=np.stack([system.w for system in systems]))
    finished = experiment.now()
    experiment.write_settings(s["OUT_DIR"], __file__, s, started, finished)
    print(table.to_string(index=False))
    print(f"{len(table)} OPT runs, {(finished - started).total_seconds():.2f} s wall -> {s['OUT_DIR']}/")


if __name__ == "__main__":
    main()
