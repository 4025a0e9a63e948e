"""Per-step error against the prediction horizon, one panel per noise strength (log scale).

From run_ltv_with_param_noise.py's results, mean over noise seeds (diverged episodes left out and
marked), one line per noise setting:

- ``per_step_error``: the paper's definition, ``e_t = ||u_t - psi_t^T(x_t, true data)_{v_t}||``,
  the online input minus the clairvoyant optimal input from the same state, averaged over t;
- ``per_step_error_published``: the published proxy, ``|u_t - u*_t|`` along OPT's own trajectory,
  averaged over t and input entries.

    python plot_per_step_error.py
    python plot_per_step_error.py --param_noise_dir=/tmp/x --figure_dir=/tmp/fig

Writes figures/per_step_error.png and per_step_error_published.png (and .pdf). The grids of the
other systems in SYSTEM_GRID_DIRS (``make systems``; a missing folder is skipped) give the same
figures with the system's name as a prefix, for the definitions they have: with constraints or
nonlinear dynamics OPT has no feedback law, so only the published proxy is defined.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import math
from pathlib import Path

import matplotlib.pyplot as plt

from harness import config, store
import plotting

# -----------------------------------------------------------------------------------------------
PARAM_NOISE_DIR = "data/param_noise"  # written by run_ltv_with_param_noise.py
SYSTEM_GRID_DIRS = ("data/param_noise_constrained", "data/param_noise_nonlinear", "data/param_noise_pendulum")
# the other systems' grids (`make systems`)
FIGURE_DIR = "figures"  # output folder for the figures
DEFINITIONS = ("per_step_error", "per_step_error_published")  # which per-step error columns to plot
PANEL_COLUMNS = 4  # panels per row
# -----------------------------------------------------------------------------------------------

TITLES = {"per_step_error": "per-step error, paper definition: ||u_t - u^OPT_t(x_t)||",
          "per_step_error_published": "per-step error, published proxy: mean |u_t - u*_t| along OPT's path"}


def validate(s):
    config.check_choices("DEFINITIONS", s["DEFINITIONS"], tuple(TITLES))
    config.check_numbers("PANEL_COLUMNS", s["PANEL_COLUMNS"], 1, integer=True)


def main(argv=None):
    s = plotting.configure(globals(), argv, validate)
    columns = ("noise_type", "noise_strength", "horizon", "seed", "diverged") + s["DEFINITIONS"]
    tables = [store.read_table(Path(s["PARAM_NOISE_DIR"]) / "results.csv", columns, "run_ltv_with_param_noise.py")]
    for folder in s["SYSTEM_GRID_DIRS"]:  # every table is read and checked before the first figure is drawn
        producer = store.makefile_command("run_ltv_with_param_noise.py", folder, "systems")
        tables.append(store.read_table_if_present(Path(folder) / "results.csv", columns, producer))
    for table in tables:
        if table is not None:
            plot(table, s)


def plot(table, s):
    eps = sorted(table["noise_strength"].unique())
    n_cols = min(s["PANEL_COLUMNS"], len(eps))
    n_rows = math.ceil(len(eps) / n_cols)
    prefix = plotting.system_prefix(table)
    for definition in s["DEFINITIONS"]:
        if table[definition].isna().all():
            print(f"{prefix.rstrip('_')}: {definition} is not defined for this system (no OPT feedback law); no figure")
            continue
        fig, axes = plt.subplots(n_rows, n_cols, figsize=(4 * n_cols, 3.2 * n_rows), sharex=True,
                                 squeeze=False, constrained_layout=True)
        for ax, e in zip(axes.flat, eps):
            for noise_type, rows in table[table["noise_strength"] == e].groupby("noise_type"):
                stats = plotting.seed_stats(rows, "horizon", definition)
                line = plotting.log_curve(ax, stats.index, stats["mean"], label=noise_type)
                diverged = stats[stats["n_diverged"] > 0]
                if len(diverged):
                    ax.plot(diverged.index, diverged["mean"], "x", color=line.get_color(), markersize=8,
                            label=f"{noise_type}: some seeds diverged (mean of the others)")
            ax.set_title(f"eps = {e}", fontsize=10)
            ax.set_xlabel("prediction horizon k")
            ax.set_ylabel(definition)
            ax.grid(True, which="major", alpha=0.3)
            ax.legend(fontsize=7)
        for ax in axes.flat[len(eps):]:
            ax.set_visible(False)
        fig.suptitle(f"{prefix.replace('_', ': ')}{TITLES[definition]} (mean over noise seeds)")
        plotting.save(fig, s["FIGURE_DIR"], f"{prefix}{definition}")


if __name__ == "__main__":
    main()
