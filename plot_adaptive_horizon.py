"""Horizons and trusts chosen online: every controller's cost against T, and what each one chose.

From run_adaptive_horizon.py's folders (one per episode length; each holds one system and noise
model), for the first noise setting and strength of each:

- ``adaptive_horizon_costs``: the cost of every controller relative to the LQR law against the
  episode length T (seed mean, with the per-seed range), the fixed horizons grey, the published
  methods in colour, the own rules bold, oracle-statistics dashed;
- ``adaptive_horizon_choices``: over the longest episode, the horizon BAPS and the plug-in rule
  play, GAPS's trust in every lookahead, and the lambda of self-tuning lambda-confident control
  (first seed, first episode);
- ``adaptive_horizon_paper_system``: from PAPER_SYSTEM_DIRS (the paper's system, every horizon
  1..T), the seed-mean regret of each own rule ("averaged", "corrected") over that of the best
  fixed horizon in hindsight (per seed) against eps, one panel per rule and noise setting, one
  line per folder's noise model.

- ``adaptive_horizon_paper_published``: from PUBLISHED_DIRS (the paper's system over repeated
  episodes), the mean regret over seeds and episodes of the best fixed horizon, the own rules and
  the published methods on the system's MPC windows against eps, one panel per noise model.

- ``adaptive_horizon_network``: from NETWORK_DIR (the paper's system with the predictions of the
  trained network, one episode per checkpoint), the regret of the best fixed horizon in
  hindsight, of k = 10, of the largest horizon and of the rule "bootstrap-horizon" against the
  training steps (diverged episodes drawn as red crosses), and below, the best fixed horizon and
  the rule's median horizon in force (band: the horizons it played between the 10th and 90th
  percentile of the steps).

The best horizon of every error level of the paper's system (k*(eps), measured and predicted by
the bound) is plot_best_horizon.py's.

    python plot_adaptive_horizon.py
    python plot_adaptive_horizon.py --adaptive_dirs=/tmp/a,/tmp/b --figure_dir=/tmp/fig

Writes figures/adaptive_horizon_costs.png, adaptive_horizon_choices.png, adaptive_horizon_paper_system.png,
adaptive_horizon_paper_published.png, adaptive_horizon_network.png (and .pdf).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from harness import store
import mpc
import plotting

# -----------------------------------------------------------------------------------------------
ADAPTIVE_DIRS = ("data/adaptive_horizon", "data/adaptive_horizon_1e6")  # written by run_adaptive_horizon.py
PAPER_SYSTEM_DIRS = ("data/adaptive_horizon_ltv", "data/adaptive_horizon_ltv_regime", "data/adaptive_horizon_ltv_growing",
                     "data/adaptive_horizon_ltv_decaying", "data/adaptive_horizon_ltv_cumulative")  # the same on
# --system=ltv, one noise model each (`make adaptive`); optional
PUBLISHED_DIRS = ("data/adaptive_horizon_ltv_published", "data/adaptive_horizon_ltv_published_cumulative")  # the
# published methods on --system=ltv over repeated episodes, one noise model each (`make adaptive`); optional
NETWORK_DIR = "data/adaptive_horizon_network"  # the same with a network's predictions (`make adaptive`); optional
FIGURE_DIR = "figures"  # output folder for the figures
# -----------------------------------------------------------------------------------------------

_COLUMNS = ("controller", "system", "noise_type", "noise_model", "noise_strength", "seed", "episode",
            "episode_length", "cost", "cost_vs_lqr", "regret", "diverged")
_NETWORK_COLUMNS = ("controller", "train_steps", "regret", "diverged", "median_horizon", "episode_length")
_PUBLISHED = {"baps": "C0", "gaps": "C1", "gaps-final": "C2", "self-tuning-lambda": "C4"}
_OWN = {"plugin-horizon": "C3", "least-squares": "C5"}


def _first_setting(table):
    """The rows of the first noise setting and strength of a table."""
    first = table.iloc[0]
    return table[(table["noise_type"] == first["noise_type"]) & (table["noise_strength"] == first["noise_strength"])]


def _style(name):
    if name.startswith("fixed-"):
        return {"color": "grey", "lw": 0.8, "alpha": 0.6}
    if name == "best-fixed":
        return {"color": "black", "lw": 1.2}
    if name == "oracle-statistics":
        return {"color": "black", "lw": 1.2, "linestyle": "--"}
    if name in _OWN:
        return {"color": _OWN[name], "lw": 2.5}
    return {"color": _PUBLISHED.get(name, "C6"), "lw": 1.5}


def plot_costs(tables, figure_dir):
    """Cost relative to the LQR law of every controller against T (seed mean and range)."""
    first = tables[0][1].iloc[0]
    fig, ax = plt.subplots(figsize=(8, 5.5))
    names = list(dict.fromkeys(name for _, table in tables for name in table["controller"]))
    for name in names:
        points = []
        for _, table in tables:
            rows = table[(table["controller"] == name) & ~table["diverged"]]
            if len(rows):
                points.append((rows["episode_length"].iloc[0], rows["cost_vs_lqr"].mean(),
                               rows["cost_vs_lqr"].min(), rows["cost_vs_lqr"].max()))
        if not points:
            continue
        T, mean, low, high = np.array(sorted(points)).T
        style = _style(name)
        label = None if name.startswith("fixed-") and name != "fixed-0" else name
        label = "fixed-k, k = 0.." + str(max(int(n[6:]) for n in names if n.startswith("fixed-"))) \
            if name == "fixed-0" else label
        ax.plot(T, mean, marker="o", markersize=4, label=label, **style)
        if (high > low).any():
            ax.fill_between(T, low, high, color=style["color"], alpha=0.15)
        if name.startswith("fixed-"):  # the others are in the legend
            ax.annotate(name, (T[-1], mean[-1]), xytext=(4, 0), textcoords="offset points", fontsize=7,
                        va="center", color=style["color"])
    ax.set_xscale("log")
    ax.set_xlabel("episode length T (steps)")
    ax.set_ylabel("cost / cost of the LQR law (fixed-0)")
    ax.set_title(f"{first['system']}, {first['noise_model']} errors, eps = {first['noise_strength']:g}: "
                 "seed mean (band: seed range)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.15, 1.0))
    fig.tight_layout()
    plotting.save(fig, figure_dir, "adaptive_horizon_costs")


def plot_choices(folder_and_table, figure_dir):
    """What BAPS, the plug-in rule, GAPS and self-tuning lambda chose over the longest episode."""
    folder, full, table = folder_and_table
    arrays = store.read_arrays(folder, ("time", "horizon", "trust"), len(full), "run_adaptive_horizon.py")
    first = table.iloc[0]
    pick = {name: full.index[(full["controller"] == name) & (full["noise_type"] == first["noise_type"])
                             & (full["noise_strength"] == first["noise_strength"]) & (full["seed"] == first["seed"])
                             & (full["episode"] == 0)] for name in full["controller"].unique()}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for name in ("baps", "plugin-horizon", "best-fixed"):
        if len(pick.get(name, [])):
            row = pick[name][0]
            top.step(arrays["time"][row], arrays["horizon"][row], where="post", label=name, **_style(name))
    top.set_ylabel("horizon in force (steps)")
    top.legend(fontsize=7)
    top.grid(True, alpha=0.3)
    if len(pick.get("gaps", [])):
        row = pick["gaps"][0]
        trust = arrays["trust"][row]
        for i in range(trust.shape[1]):
            bottom.plot(arrays["time"][row], trust[:, i], color=plt.cm.viridis(i / max(trust.shape[1] - 1, 1)),
                        label=f"GAPS trust, lookahead {i}")
    if len(pick.get("self-tuning-lambda", [])):
        row = pick["self-tuning-lambda"][0]
        bottom.plot(arrays["time"][row], arrays["trust"][row][:, 0], color="C4", lw=2, label="self-tuning lambda")
    bottom.set_xlabel("time step t")
    bottom.set_ylabel("trust in the prediction")
    bottom.set_ylim(-0.05, 1.05)
    bottom.legend(fontsize=6, ncol=2)
    bottom.grid(True, alpha=0.3)
    fig.suptitle(f"Choices over one episode: T = {first['episode_length']}, seed {first['seed']}", fontsize=10)
    fig.tight_layout()
    plotting.save(fig, figure_dir, "adaptive_horizon_choices")


_PAPER_RULES = ("averaged", "corrected")  # the own rules of the paper's system, each drawn over best-fixed
_PAPER_COLOURS = {"averaged": "least-squares", "corrected": "plugin-horizon"}  # drawn in those rules' colours


def plot_paper_system(tables, figure_dir):
    """Each own rule's seed-mean regret over the best fixed horizon's against eps, per rule and noise setting.

    One panel per rule (rows) and noise setting (columns), one line per folder's noise model; the
    ratio is that of docs/results.md's tables (the means over every seed, diverged ones included).
    """
    settings = sorted({setting for table in tables for setting in table["noise_type"].unique()})
    fig, axes = plt.subplots(len(_PAPER_RULES), len(settings), figsize=(6 * len(settings), 3.6 * len(_PAPER_RULES)),
                             squeeze=False, sharex=True, sharey=True)
    for row, rule in zip(axes, _PAPER_RULES):
        for ax, setting in zip(row, settings):
            for colour, table in zip(plt.rcParams["axes.prop_cycle"].by_key()["color"], tables):
                rows = table[table["noise_type"] == setting]
                mean = rows.groupby(["controller", "noise_strength"])["regret"].mean()
                if rule not in mean.index.get_level_values(0):
                    continue
                ratio = mean[rule] / mean["best-fixed"]
                plotting.log_curve(ax, ratio.index, ratio.to_numpy(), label=f"{table['noise_model'].iloc[0]} errors",
                                   color=colour)
            ax.axhline(1.0, color="black", lw=1.0, linestyle="--")
            plotting.setting_panel(ax, setting)
            ax.set_title(f"{rule}, {setting} errors")
            ax.set_ylabel(f"regret of {rule} / best fixed")
    axes[0, 0].legend(fontsize=7)  # the disturbance panel: every noise model has that setting
    fig.suptitle("The paper's system: the own rules' regret over the best fixed horizon in hindsight (per seed); "
                 "below the dashed line is better", fontsize=10)
    fig.tight_layout()
    plotting.save(fig, figure_dir, "adaptive_horizon_paper_system")


_PUBLISHED_LINES = ("best-fixed", "averaged", "corrected", "baps", "gaps", "gaps-final", "self-tuning-lambda")


def plot_published(tables, figure_dir):
    """Mean regret (over seeds and episodes) of the published methods and the own rules against eps, per noise model."""
    fig, axes = plt.subplots(1, len(tables), figsize=(6 * len(tables), 4.5), squeeze=False, sharey=True)
    for ax, table in zip(axes[0], tables):
        for name in _PUBLISHED_LINES:
            rows = table[table["controller"] == name]
            if not len(rows):
                continue
            style = _style(name) if name not in _PAPER_RULES else {"color": _OWN[_PAPER_COLOURS[name]], "lw": 2.5}
            if name == "gaps-final":  # often on top of gaps: dashed, so that both show
                style = dict(style, linestyle="--")
            stats = plotting.seed_stats(rows, "noise_strength", "regret")
            plotting.log_curve(ax, stats.index, stats["mean"], label=name, **style)
        plotting.setting_panel(ax, "disturbance")
        episodes = int(table["episode"].max()) + 1
        ax.set_title(f"{table['noise_model'].iloc[0]} disturbance errors, {episodes} episodes per seed")
    axes[0, 0].set_ylabel("regret, mean over seeds and episodes (diverged left out)")
    axes[0, -1].legend(fontsize=7)
    fig.suptitle("The paper's system: the published methods on its MPC windows and our rules", fontsize=10)
    fig.tight_layout()
    plotting.save(fig, figure_dir, "adaptive_horizon_paper_published")


def plot_network(folder, table, figure_dir):
    """Regret against the training steps of the network: best-fixed, k = 10, the largest k, the rule."""
    arrays = store.read_arrays(folder, ("horizon",), len(table), "run_adaptive_horizon.py")
    largest = max(int(name[len("fixed-"):]) for name in table["controller"] if name.startswith("fixed-"))
    lines = [("best-fixed", "best fixed horizon in hindsight", {"color": "black", "lw": 1.2}),
             ("fixed-10", "k = 10", {"color": "grey", "lw": 0.8}),
             (f"fixed-{largest}", f"k = {largest}", {"color": "grey", "lw": 0.8, "linestyle": "--"}),
             ("bootstrap-horizon", "bootstrap-horizon (own rule)", {"color": _OWN["plugin-horizon"], "lw": 2.5})]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": (3, 2)})
    finite = table.loc[~table["diverged"], "regret"]
    ceiling = 10 ** np.ceil(np.log10(finite.max()) + 0.5)  # diverged episodes are drawn here, not at their regret
    labelled = False
    for name, label, style in lines:
        rows = table[table["controller"] == name].sort_values("train_steps")
        if not len(rows):
            continue
        plotting.log_curve(top, rows["train_steps"], rows["regret"].where(~rows["diverged"]), label=label, **style)
        bad = rows[rows["diverged"]]
        if len(bad):
            top.plot(bad["train_steps"], np.full(len(bad), ceiling), linestyle="none", marker="x", markersize=9,
                     color=style["color"], markeredgewidth=2,
                     label=f"diverged (cost > {mpc.DIVERGENCE_FACTOR:g} x OPT's; its line's colour), "
                           f"drawn at {ceiling:g}"
                     if not labelled else None)
            labelled = True
    top.set_xscale("log")
    top.set_ylabel("regret (one episode, T = {})".format(int(table["episode_length"].iloc[0])))
    top.grid(True, which="both", alpha=0.3)
    top.legend(fontsize=7)
    best = table[table["controller"] == "best-fixed"].sort_values("train_steps")
    bottom.plot(best["train_steps"], best["median_horizon"], color="black", marker="o", markersize=3,
                label="best fixed horizon")
    rule = table.index[table["controller"] == "bootstrap-horizon"]
    if len(rule):
        order = np.argsort(table.loc[rule, "train_steps"].to_numpy())
        steps = table.loc[rule, "train_steps"].to_numpy()[order]
        played = arrays["horizon"][rule][order]
        bottom.plot(steps, np.median(played, axis=1), color=_OWN["plugin-horizon"], lw=2.5, marker="o",
                    markersize=3, label="bootstrap-horizon: median horizon in force")
        bottom.fill_between(steps, np.percentile(played, 10, axis=1), np.percentile(played, 90, axis=1),
                            color=_OWN["plugin-horizon"], alpha=0.2, label="its 10th-90th percentile over the steps")
    bottom.set_xlabel("training steps of the network (Adam updates)")
    bottom.set_ylabel("horizon k (steps)")
    bottom.grid(True, which="both", alpha=0.3)
    bottom.legend(fontsize=7)
    fig.suptitle("The paper's system with the network's predictions: horizons chosen online", fontsize=10)
    fig.tight_layout()
    plotting.save(fig, figure_dir, "adaptive_horizon_network")


def main(argv=None):
    s = plotting.configure(globals(), argv)
    tables = []
    for folder in s["ADAPTIVE_DIRS"]:
        path = Path(folder) / "results.csv"
        table = (store.read_table(path, _COLUMNS, "run_adaptive_horizon.py") if not tables
                 else store.read_table_if_present(path, _COLUMNS, "run_adaptive_horizon.py"))
        if table is not None:
            tables.append((Path(folder), table, _first_setting(table)))
    paper = [store.read_table_if_present(Path(folder) / "results.csv", _COLUMNS,
                                              store.makefile_command("run_adaptive_horizon.py", folder, "adaptive"))
             for folder in s["PAPER_SYSTEM_DIRS"]]
    for folder, table in zip(s["PAPER_SYSTEM_DIRS"], paper):
        if table is not None and "best-fixed" not in set(table["controller"]):
            print(f"error: PAPER_SYSTEM_DIRS: {folder}/results.csv has no best-fixed rows, which the figure divides "
                  "by: run it with best-fixed in CONTROLLERS", file=sys.stderr)
            raise SystemExit(2)
    published = [store.read_table_if_present(Path(folder) / "results.csv", _COLUMNS,
                                                  store.makefile_command("run_adaptive_horizon.py", folder,
                                                                              "adaptive"))
                 for folder in s["PUBLISHED_DIRS"]]
    network = store.read_table_if_present(
        Path(s["NETWORK_DIR"]) / "results.csv", _NETWORK_COLUMNS,
        store.makefile_command("run_adaptive_horizon.py", s["NETWORK_DIR"], "adaptive"))
    plot_costs([(folder, first) for folder, _, first in tables], s["FIGURE_DIR"])
    plot_choices(max(tables, key=lambda item: item[1]["episode_length"].iloc[0]), s["FIGURE_DIR"])
    if any(table is not None for table in paper):
        plot_paper_system([table for table in paper if table is not None], s["FIGURE_DIR"])
    if any(table is not None for table in published):
        plot_published([table for table in published if table is not None], s["FIGURE_DIR"])
    if network is not None:
        plot_network(s["NETWORK_DIR"], network, s["FIGURE_DIR"])


if __name__ == "__main__":
    main()
