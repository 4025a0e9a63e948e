"""Regret figures from the sweeps' data: eps-by-k heatmaps and regret-versus-T grids.

For each noise setting and each accounting (``regret``: true cost; ``regret_published``: the
published terminal-cost accounting):

- ``regret_heatmap_<setting>_<accounting>``: mean and std over noise seeds (ddof=0) of the regret
  of run_ltv_with_param_noise.py, noise strength by horizon, log colour scale, every cell
  annotated, cells with diverged episodes hatched and counted;
- ``regret_curve_<setting>_<accounting>``: regret against episode length T from
  run_ltv_dynamic_regret_curve_analysis.py, one panel per (eps, horizon ratio), log axes shared
  along each row, the line y = T for reference, values <= 0 drawn as marked magnitudes;
- ``regret_vs_u_max_<accounting>``, ``regret_vs_gamma_<accounting>``: regret against the input
  bound and the nonlinearity from run_regret_vs_system.py, one line per (eps, k);
- ``nn_regret_heatmap_<accounting>``: regret of MPC with the network's predictions from
  run_ltv_with_nn_predictions.py, training steps by horizon, diverged episodes hatched;
  ``nn_training_error``: MAE and MSE of the network against training steps (log-log).

    python plot_dynamic_regret.py
    python plot_dynamic_regret.py --param_noise_dir=/tmp/x --regret_curve_dir=/tmp/curve --figure_dir=/tmp/fig

Figures of a system other than the paper's LTV system (the SYSTEM column of the results, e.g.
ltv-constrained) carry its name as a prefix; the folders of SYSTEM_GRID_DIRS and SYSTEM_CURVE_DIRS
(``make systems``) give those systems the heatmap and curve figures. Writes PNG and PDF files into
FIGURE_DIR. Reads only the data folders; a missing folder is skipped with a message saying which
run script makes it.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from harness import config, store
import plotting

# -----------------------------------------------------------------------------------------------
PARAM_NOISE_DIR = "data/param_noise"  # written by run_ltv_with_param_noise.py
REGRET_CURVE_DIR = "data/regret_curve"  # written by run_ltv_dynamic_regret_curve_analysis.py
NN_PREDICTION_DIR = "data/nn_prediction"  # written by run_ltv_with_nn_predictions.py
SYSTEM_SWEEP_DIRS = ("data/regret_vs_u_max", "data/regret_vs_gamma")  # written by run_regret_vs_system.py
# The grid and curve studies of the other systems, written by `make systems` (commands in the Makefile).
SYSTEM_GRID_DIRS = ("data/param_noise_constrained", "data/param_noise_nonlinear", "data/param_noise_pendulum")
SYSTEM_CURVE_DIRS = ("data/regret_curve_constrained", "data/regret_curve_nonlinear", "data/regret_curve_pendulum")
FIGURE_DIR = "figures"  # output folder for the figures
ACCOUNTINGS = ("regret", "regret_published")  # which regret columns to plot
# -----------------------------------------------------------------------------------------------

_GRID_COLUMNS = ("noise_type", "noise_strength", "horizon", "seed", "diverged")
_CURVE_COLUMNS = ("noise_type", "noise_strength", "horizon_ratio", "episode_length", "seed", "diverged")
_NN_COLUMNS = ("train_steps", "horizon", "mae", "mse", "diverged")
_SWEEP_COLUMNS = ("swept", "value", "noise_type", "noise_strength", "horizon", "seed", "diverged")
TITLES = {"regret": "regret (true cost)", "regret_published": "regret_published (published terminal accounting)"}


def validate(s):
    config.check_choices("ACCOUNTINGS", s["ACCOUNTINGS"], tuple(TITLES))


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
        prefix = plotting.system_prefix(table)
        fig.suptitle(f"{prefix.replace('_', ': ')}{TITLES[accounting]}, prediction errors: {noise_type}\n"
                     f"white: no log colour (0 = |value| < {plotting.ROUND_OFF:g}, zero to round-off); "
                     "hatched: some episodes diverged, the value is the mean of the others")
        plotting.save(fig, figure_dir, f"{prefix}regret_heatmap_{noise_type}_{accounting}")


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
        prefix = plotting.system_prefix(table)
        fig.suptitle(f"{prefix.replace('_', ': ')}{TITLES[accounting]} against T, prediction errors: {noise_type} "
                     f"(mean over {int(stats['n_total'].max())} seed(s); y-axes shared along each row)",
                     y=1 - 0.3 / height)
        plotting.save(fig, figure_dir, f"{prefix}regret_curve_{noise_type}_{accounting}")


def plot_nn(table, accounting, figure_dir):
    steps = sorted(table["train_steps"].unique())
    ks = sorted(table["horizon"].unique())
    grid = {c: table.pivot(index="train_steps", columns="horizon", values=c).reindex(index=steps, columns=ks)
            for c in (accounting, "diverged")}
    n_diverged = grid["diverged"].to_numpy(dtype=float)
    fig, ax = plt.subplots(figsize=(12, 0.45 * len(steps) + 2), constrained_layout=True)
    mapped = plotting.annotated_heatmap(ax, grid[accounting].to_numpy(), n_diverged, np.ones_like(n_diverged),
                                        steps, ks)
    ax.set_xlabel("prediction horizon k")
    ax.set_ylabel("training steps (Adam updates)")
    fig.colorbar(mapped, ax=ax, label=f"{accounting} (log scale)")
    fig.suptitle(f"{TITLES[accounting]}, predictions from the network\n"
                 "one episode per cell; hatched: it diverged (cost > 1e6 x OPT or not finite), its regret shown")
    plotting.save(fig, figure_dir, f"nn_regret_heatmap_{accounting}")


def read_nn_training(folder):
    """The training table of a network run and its checkpoints (the steps it saved)."""
    training = store.read_table(Path(folder) / "training.csv", ("step", "mse", "mae"),
                                     "run_ltv_with_nn_predictions.py")
    return training, store.read_settings(folder)["settings"]["TRAIN_CHECKPOINTS"]


def plot_nn_training(training, checkpoints, figure_dir):
    after = training[training["step"] >= 1]
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for column in ("mae", "mse"):
        ax.plot(after["step"], after[column], label=column.upper())
    marked = training.set_index("step").loc[list(checkpoints)]
    ax.plot(marked.index, marked["mae"], "o", color="black", markersize=4, label="checkpoints (MAE)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training steps (Adam updates)")
    ax.set_ylabel("error over all 20 outputs and T steps")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend()
    ax.set_title("prediction error of the network during training")
    plotting.save(fig, figure_dir, "nn_training_error")


def plot_system_sweep(table, accounting, figure_dir):
    swept = table["swept"].iloc[0]
    values = sorted(table["value"].unique())
    position = {v: i for i, v in enumerate(values)}  # categorical axis: inf is a value like the others
    stats = plotting.seed_stats(table, ["noise_type", "noise_strength", "horizon", "value"], accounting)
    noise_types = sorted(table["noise_type"].unique())
    fig, axes = plt.subplots(1, len(noise_types), figsize=(6.5 * len(noise_types), 4.8), sharey=True,
                             squeeze=False, constrained_layout=True)
    for ax, noise_type in zip(axes[0], noise_types):
        for (eps, k), rows in stats.loc[noise_type].groupby(level=["noise_strength", "horizon"]):
            x = [position[v] for v in rows.index.get_level_values("value")]
            plotting.log_curve(ax, x, rows["mean"], label=f"eps = {eps}, k = {k}")
        ax.set_xticks(range(len(values)), [f"{v:g}" for v in values])
        ax.set_xlabel(swept)
        ax.set_title(f"prediction errors: {noise_type}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_ylabel(f"{accounting} (mean over seeds)")
    system = "ltv-constrained (|u| <= U_MAX)" if swept == "U_MAX" else "nonlinear (GAMMA phi(x))"
    fig.suptitle(f"{TITLES[accounting]} against {swept}: {system}; OPT of the same system")
    plotting.save(fig, figure_dir, f"regret_vs_{swept.lower()}_{accounting}")


def main(argv=None):
    s = plotting.configure(globals(), argv, validate)
    sources = [(s["PARAM_NOISE_DIR"], "run_ltv_with_param_noise.py", _GRID_COLUMNS, plot_heatmaps),
               (s["REGRET_CURVE_DIR"], "run_ltv_dynamic_regret_curve_analysis.py", _CURVE_COLUMNS, plot_curves),
               (s["NN_PREDICTION_DIR"], "run_ltv_with_nn_predictions.py", _NN_COLUMNS, plot_nn)]
    # A producer is the command after `python `; the ones below close it and name the Makefile target.
    sources += [(folder, store.makefile_command("run_regret_vs_system.py", folder, "data"),
                 _SWEEP_COLUMNS, plot_system_sweep) for folder in s["SYSTEM_SWEEP_DIRS"]]
    sources += [(folder, store.makefile_command("run_ltv_with_param_noise.py", folder, "systems"),
                 _GRID_COLUMNS, plot_heatmaps) for folder in s["SYSTEM_GRID_DIRS"]]
    sources += [(folder, store.makefile_command("run_ltv_dynamic_regret_curve_analysis.py", folder, "systems"),
                 _CURVE_COLUMNS, plot_curves) for folder in s["SYSTEM_CURVE_DIRS"]]
    found = []  # every table is read and checked before the first figure is drawn
    for folder, producer, columns, plot in sources:
        table = store.read_table_if_present(Path(folder) / "results.csv", columns + s["ACCOUNTINGS"], producer)
        if table is not None:
            found.append((table, plot, read_nn_training(folder) if plot is plot_nn else None))
    if not found:
        print("error: none of the data folders holds results: run the run_*.py scripts first (`make data`)",
              file=sys.stderr)
        raise SystemExit(2)
    for table, plot, training in found:
        for accounting in s["ACCOUNTINGS"]:
            plot(table, accounting, s["FIGURE_DIR"])
        if training is not None:
            plot_nn_training(*training, s["FIGURE_DIR"])


if __name__ == "__main__":
    main()
