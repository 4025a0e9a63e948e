"""The best prediction horizon against the prediction error: measured, with its seed spread, and predicted.

From run_best_horizon.py's k_star.csv, one panel per noise setting:

- ``best_horizon_map``: the best horizon k* of the seed-mean regret against eps (log axis), one
  line per episode length T, the 10-90% band of the per-seed best horizons, and (dashed) the
  horizon at which Lin et al.'s bound is smallest with the measured responses;
- ``best_horizon_gain``: regret at k* over regret at k = T (what choosing the horizon gains), and
  the regret at the bound's horizon over the regret at k*, against eps.

    python plot_best_horizon.py
    python plot_best_horizon.py --best_horizon_dir=/tmp/best --figure_dir=/tmp/fig

Writes figures/best_horizon_map.png, best_horizon_gain.png (and .pdf).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
from pathlib import Path

import matplotlib.pyplot as plt

from harness import store
import plotting

# -----------------------------------------------------------------------------------------------
BEST_HORIZON_DIR = "data/best_horizon"  # written by run_best_horizon.py
FIGURE_DIR = "figures"  # output folder for the figures
# -----------------------------------------------------------------------------------------------

_COLUMNS = ("episode_length", "noise_type", "noise_strength", "k_star", "k_star_p10", "k_star_p90", "k_star_theory",
            "regret_at_k_star", "regret_at_full_horizon", "regret_at_k_star_theory", "gain")


def plot_map(table, figure_dir):
    settings = sorted(table["noise_type"].unique())
    fig, axes = plt.subplots(1, len(settings), figsize=(6 * len(settings), 4.5), squeeze=False, sharey=True)
    for ax, setting in zip(axes[0], settings):
        for i, (T, rows) in enumerate(table[table["noise_type"] == setting].groupby("episode_length")):
            rows = rows.sort_values("noise_strength")
            colour = f"C{i}"
            ax.plot(rows["noise_strength"], rows["k_star"], "o-", color=colour, label=f"measured, T = {T}")
            ax.fill_between(rows["noise_strength"], rows["k_star_p10"], rows["k_star_p90"], color=colour, alpha=0.2,
                            label=f"10-90% of the per-seed best, T = {T}")
            ax.plot(rows["noise_strength"], rows["k_star_theory"], "s--", color=colour, markerfacecolor="none",
                    label=f"where the bound is smallest, T = {T}")
        ax.set_yscale("log")
        plotting.setting_panel(ax, setting)
    axes[0, 0].set_ylabel("best horizon k* (steps)")
    axes[0, -1].legend(fontsize=7, loc="lower left")
    fig.suptitle("Best prediction horizon against prediction error (min of the seed-mean regret over k = 1..T)")
    fig.tight_layout()
    plotting.save(fig, figure_dir, "best_horizon_map")


def plot_gain(table, figure_dir):
    settings = sorted(table["noise_type"].unique())
    fig, axes = plt.subplots(1, len(settings), figsize=(6 * len(settings), 4.5), squeeze=False, sharey=True)
    for ax, setting in zip(axes[0], settings):
        for i, (T, rows) in enumerate(table[table["noise_type"] == setting].groupby("episode_length")):
            rows = rows.sort_values("noise_strength")
            plotting.log_curve(ax, rows["noise_strength"], rows["gain"], label=f"regret(k*) / regret(k = T), T = {T}",
                               color=f"C{i}")
            plotting.log_curve(ax, rows["noise_strength"], rows["regret_at_k_star_theory"] / rows["regret_at_k_star"],
                               label=f"regret(bound's k) / regret(k*), T = {T}", color=f"C{i}", linestyle="--")
        ax.axhline(1.0, color="grey", lw=0.8)
        plotting.setting_panel(ax, setting)
    axes[0, 0].set_ylabel("ratio of mean regrets")
    axes[0, -1].legend(fontsize=7)
    fig.suptitle("What choosing the horizon gains, and what the bound's choice loses")
    fig.tight_layout()
    plotting.save(fig, figure_dir, "best_horizon_gain")


def main(argv=None):
    s = plotting.configure(globals(), argv)
    table = store.read_table(Path(s["BEST_HORIZON_DIR"]) / "k_star.csv", _COLUMNS, "run_best_horizon.py")
    plot_map(table, s["FIGURE_DIR"])
    plot_gain(table, s["FIGURE_DIR"])


if __name__ == "__main__":
    main()
