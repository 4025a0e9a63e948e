"""Regret figures from the sweeps' data: eps-by-k heatmaps and regret-versus-T grids.

For each noise setting and each accounting (``regret``: true cost; ``regret_published``: the
published terminal-cost accounting):

- ``regret_heatmap_<setting>_<accounting>``: mean and std over noise seeds (ddof=0) of the regret
  of run_ltv_with_param_noise.py, noise strength by horizon, log colour scale, every cell
  annotated, cells with diverged episodes hatched and counted;
- ``regret_curve_<setting>_<accounting>``: regret against episode length T from
  run_ltv_dynamic_regret_curve_analysis.py, one panel per (eps, horizon ratio), log axes shared
  along each row, the line y = T for reference, values <= 0 drawn as marked magnitudes.

    python plot_dynamic_regret.py
    python plot_dynamic_regret.py --param_noise_dir=/tmp/x --regret_curve_dir=/tmp/curve --figure_dir=/tmp/fig

Writes PNG and PDF files into FIGURE_DIR. Reads only the data folders; a missing folder is skipped
with a message saying which run script makes it.
"""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import experiment
import plotting

# -----------------------------------------------------------------------------------------------
PARAM_NOISE_DIR = "data/param_noise"  # written by run_ltv_with_param_noise.py
REGRET_CURVE_DIR = "data/regret_curve"  # written by run_ltv_dynamic_regret_curve_analysis.py
FIGURE_DIR = "figures"  # output folder for the figures
ACCOUNTINGS = ("regret", "regret_published")  # which regret columns to plot
# -----------------------------------------------------------------------------------------------

GRID_COLUMNS = ("noise_type", "noise_strength", "horizon", "seed", "diverged")
CURVE_COLUMNS = ("noise_type", "noise_strength", "horizon_ratio", "episode_length", "seed", "diverged")
TITLES = {"regret": "regret (true cost)", "regret_published": "regret_published (published terminal accounting)"}


def validate(s):
    experiment.check_choices("ACCOUNTINGS", s["ACCOUNTINGS"], tuple(TITLES))


def plot_heatmaps(table, accounting, figure_dir):
    for noise_type, rows in table.groupby("noise_type"):
        stats = plotting.seed_stats(rows, ["noise_strength", "horizon"], accounting)
        eps = sorted(rows["noise_strength"].unique())
        ks = sorted(rows["horizon"].unique())
        grid = {c: stats[c].unstack("horizon").reindex(index=eps, columns=ks).to_numpy()
                for c in ("mean", "std", "n_diverged", "n_total")}
        fig, axes = plt.subplots(1, 2, figsize=(16, 0.6 * len(eps) + 2.4), constrained_layout=True)
        for ax, what in zip(axes, ("mean", "std")):
            mapped = plotting.annotated_heatmap(ax, grid[what], grid["n_diverged"], grid["n_total"], eps, ks)
            ax.set_xlabel("prediction horizon k")
            ax.set_ylabel("noise strength eps")
            ax.set_title(f"{what} over {int(grid['n_total'].max())} seeds")
            fig.colorbar(mapped, ax=ax, label=f"{what} of {accounting} (log scale)")
        fig.suptitle(f"{TITLES[accounting]}, prediction errors: {noise_type}\n"
                     f"white: no log colour (0 = |value| < {plotting.ROUND_OFF:g}, zero to round-off); "
                     "hatched: some episodes diverged, the value is the mean of the others")
        plotting.save(fig, figure_dir, f"regret_heatmap_{noise_type}_{accounting}")


def plot_curves(table, accounting, figure_dir):
    for noise_type, rows in table.groupby("noise_type"):
        stats = plotting.seed_stats(rows, ["noise_strength", "horizon_ratio", "episode_length"], accounting)
        eps = sorted(rows["noise_strength"].unique())
        ratios = sorted(rows["horizon_ratio"].unique())
        height = 2.4 * len(eps) + 1.2
        fig, axes = plt.subplots(len(eps), len(ratios), figsize=(4.2 * len(ratios), height),
                                 sharex=True, sharey="row", squeeze=False)
        fig.subplots_adjust(left=0.09, right=0.98, top=1 - 0.9 / height, bottom=1.1 / height,
                            hspace=0.35, wspace=0.2)
        for i, e in enumerate(eps):
            for j, ratio in enumerate(ratios):
                ax = axes[i, j]
                cell = stats.loc[(e, ratio)]
                T = cell.index.to_numpy()
                plotting.log_curve(ax, T, cell["mean"], label=accounting, color="tab:blue")
                ax.plot(T, T, linestyle="--", color="grey", label="y = T")
                diverged = cell["n_diverged"].to_numpy() > 0
                if diverged.any():
                    ax.plot(T[diverged], T[diverged], "x", color="red", markersize=8,
                            label="diverged episodes (marked on y = T)")
                ax.set_title(f"eps = {e}, k = int({ratio} T)", fontsize=9)
                ax.grid(True, which="major", alpha=0.3)
                ax.tick_params(labelleft=True)
                if j == 0:
                    ax.set_ylabel(accounting)
                if i == len(eps) - 1:
                    ax.set_xlabel("episode length T")
        handles = {}
        for ax in axes.flat:
            for handle, label in zip(*ax.get_legend_handles_labels()):
                handles.setdefault(label, handle)
        fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=len(handles),
                   bbox_to_anchor=(0.5, 0.05 / height))
        fig.suptitle(f"{TITLES[accounting]} against T, prediction errors: {noise_type} "
                     f"(mean over {int(stats['n_total'].max())} seed(s); y-axes shared along each row)",
                     y=1 - 0.3 / height)
        plotting.save(fig, figure_dir, f"regret_curve_{noise_type}_{accounting}")


def main(argv=None):
    s = experiment.configure(globals(), argv, validate)
    sources = [(s["PARAM_NOISE_DIR"], "run_ltv_with_param_noise.py", GRID_COLUMNS, plot_heatmaps),
               (s["REGRET_CURVE_DIR"], "run_ltv_dynamic_regret_curve_analysis.py", CURVE_COLUMNS, plot_curves)]
    plotted = 0
    for folder, producer, columns, plot in sources:
        path = Path(folder) / "results.csv"
        if not path.is_file():
            print(f"skipping {path}: it does not exist (run `python {producer}` to make it)")
            continue
        table = experiment.read_table(path, columns + s["ACCOUNTINGS"], producer)
        for accounting in s["ACCOUNTINGS"]:
            plot(table, accounting, s["FIGURE_DIR"])
        plotted += 1
    if not plotted:
        raise SystemExit("error: no data to plot; run the run_ltv_*.py scripts first")


if __name__ == "__main__":
    main()
