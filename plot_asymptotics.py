"""Figure of regret growth up to long episodes: local exponents with seed bands (asymptotics.py).

From the curve folders of CURVE_DIRS (one per variant, ``make asymptotics``), one column each:

- top: the local exponent of regret between consecutive T, against the geometric middle of the
  pair, one line per horizon ratio (the exponent of the seed mean) with the band of the seeds' own
  exponents (min to max), and the local exponent of cost(OPT) (dashed); 1 is linear growth;
- bottom: regret / cost(OPT) against T, the seed mean with the min-to-max band of the seeds.

It prints the exponents between every consecutive T and over SPAN, and how much regret /
cost(OPT) varies over SPAN. From the folders of DECAYING_DIRS (errors that shrink,
``NOISE_MODEL=decaying:BETA``; a missing folder is skipped), ``asymptotics_decaying``: regret
against T for every BETA (seed mean, min-to-max band) with the slopes the theory predicts, the
bound's ``max(1 - BETA, 1/2)`` and the LQ problem's ``max(1 - 2 BETA, 0)``, and it prints the
measured exponent over SPAN beside both.

    python plot_asymptotics.py
    python plot_asymptotics.py --curve_dirs=/tmp/asy_published,/tmp/asy_bounded --figure_dir=/tmp/fig
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import LogLocator, NullLocator, ScalarFormatter

from metrics import asymptotics
from harness import config, store
import plotting

# -----------------------------------------------------------------------------------------------
CURVE_DIRS = ("data/asymptotics_published", "data/asymptotics_bounded")  # curve folders, one per variant
DECAYING_DIRS = ("data/asymptotics_decaying_0.25", "data/asymptotics_decaying_0.5", "data/asymptotics_decaying_0.75")
# curve folders of NOISE_MODEL=decaying:BETA, one per BETA (`make asymptotics`)
SPAN = (800, 3200)  # (T_a, T_b): the range whose exponent and ratio variation are printed
EXPONENT_RANGE = (0.5, 1.7)  # y-range of the exponent panels; points outside are drawn on its edge with their value
FIGURE_DIR = "figures"  # output folder for the figures
# -----------------------------------------------------------------------------------------------

_COLUMNS = ("noise_type", "noise_strength", "horizon_ratio", "episode_length", "seed", "regret", "opt_cost",
            "sum_e2", "diverged", "variant")


def validate(s):
    if not s["CURVE_DIRS"]:
        raise config.ConfigError("CURVE_DIRS must not be empty")
    config.check_numbers("SPAN", s["SPAN"], 1, integer=True)
    if len(s["EXPONENT_RANGE"]) != 2 or not s["EXPONENT_RANGE"][0] < s["EXPONENT_RANGE"][1]:
        raise config.ConfigError(f"EXPONENT_RANGE must be two increasing numbers, got {s['EXPONENT_RANGE']}")
    if len(s["SPAN"]) != 2 or s["SPAN"][0] >= s["SPAN"][1]:
        raise config.ConfigError(f"SPAN must be two increasing lengths (T_a, T_b), got {s['SPAN']}")


def _producer(folder):
    return store.makefile_command("run_ltv_dynamic_regret_curve_analysis.py", folder, "asymptotics")


def _clipped(ax, x, y, colour, label):
    """``y`` against ``x`` within EXPONENT_RANGE; points outside are drawn on its edge with their value."""
    low, high = EXPONENT_RANGE
    inside = (y >= low) & (y <= high)
    ax.plot(x, np.clip(y, low, high), marker="o", markersize=3, color=colour, label=label)
    for xi, yi in zip(x[~inside], y[~inside]):
        ax.plot(xi, np.clip(yi, low, high), marker="v" if yi < low else "^", color=colour, markersize=7)
        ax.annotate(f"{yi:.2f}", (xi, np.clip(yi, low, high)), textcoords="offset points", xytext=(6, 6),
                    fontsize=7, color=colour)


def plot(tables, figure_dir):
    fig, axes = plt.subplots(2, len(tables), figsize=(6.5 * len(tables), 8.5), squeeze=False, sharey="row",
                             constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (top, bottom), table in zip(axes.T, tables):
        exponents = asymptotics.local_exponents(table)
        settings = list(exponents.groupby(["noise_type", "noise_strength", "horizon_ratio"]))
        for ((noise_type, eps, ratio), rows), colour in zip(settings, colours):
            label = f"k = {ratio} T" + (f", {noise_type}, eps = {eps}" if table["noise_strength"].nunique() > 1
                                        or table["noise_type"].nunique() > 1 else "")
            regret = rows[rows["quantity"] == "regret"]
            middle = np.sqrt(regret["T_from"] * regret["T_to"]).to_numpy()
            _clipped(top, middle, regret["exponent"].to_numpy(), colour, label)
            top.fill_between(middle, np.clip(regret["seed_min"], *EXPONENT_RANGE),
                             np.clip(regret["seed_max"], *EXPONENT_RANGE), color=colour, alpha=0.2)
            per_T = table[(table["horizon_ratio"] == ratio) & (table["noise_strength"] == eps)
                          & (table["noise_type"] == noise_type) & ~table["diverged"]]
            ratio_stats = (per_T["regret"] / per_T["opt_cost"]).groupby(per_T["episode_length"]).agg(
                ["mean", "min", "max"])
            plotting.log_curve(bottom, ratio_stats.index, ratio_stats["mean"], label=label, color=colour)
            bottom.fill_between(ratio_stats.index, ratio_stats["min"], ratio_stats["max"], color=colour, alpha=0.2)
        opt = exponents[(exponents["quantity"] == "opt_cost") & (exponents["horizon_ratio"] == ratio)]  # any ratio's
        top.plot(np.sqrt(opt["T_from"] * opt["T_to"]), opt["exponent"], "--", color="black", label="cost(OPT)")
        top.axhline(1.0, color="grey", linewidth=0.8)
        top.set_ylim(EXPONENT_RANGE[0] - 0.05, EXPONENT_RANGE[1] + 0.05)
        top.set_title(f"variant {', '.join(table['variant'].unique())}: {noise_type} errors, eps = {eps}, "
                      f"{table['seed'].nunique()} seeds (bands: min to max)", fontsize=10)
        top.set_ylabel("local exponent of regret, d log y / d log T")
        bottom.set_ylabel("regret / cost(OPT) (seed mean, band min to max)")
        lengths = np.sort(table["episode_length"].unique())
        for ax, ticks, name in ((top, np.sqrt(lengths[:-1] * lengths[1:]), "between consecutive T"),
                                (bottom, lengths, "T")):
            ax.set_xscale("log")
            ax.xaxis.set_minor_locator(NullLocator())
            ax.set_xticks(ticks, [f"{tick:.0f}" for tick in ticks], fontsize=7)
            ax.set_xlabel(f"episode length {name}" + (" (geometric middle)" if ax is top else ""))
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        bottom.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 3.0, 5.0)))  # ratios span less than two decades
        bottom.yaxis.set_major_formatter(ScalarFormatter())
    fig.suptitle("Regret growth with episode length: local exponents of regret (top) and regret / cost(OPT) (bottom)")
    plotting.save(fig, figure_dir, "asymptotics")


def _beta(folder):
    """BETA of a folder's NOISE_MODEL "decaying:BETA" (its settings.json)."""
    model = store.read_settings(folder)["settings"].get("NOISE_MODEL", "iid")
    name, _, value = model.partition(":")
    if name != "decaying":
        raise config.ConfigError(f"DECAYING_DIRS: {folder} holds NOISE_MODEL {model!r}, not decaying:BETA")
    return float(value)


def plot_decaying(tables, span, figure_dir):
    """Regret against T for every BETA, with the two predicted slopes; prints measured against predicted."""
    fig, ax = plt.subplots(figsize=(7, 5))
    print(f"decaying errors: exponent of the seed-mean regret on T = {span[0]}..{span[1]} [seed min, max]")
    for i, (beta, table) in enumerate(sorted(tables)):
        for _, T, arrays in asymptotics.curves(table):
            y = arrays["regret"]
            colour = f"C{i}"
            ax.plot(T, np.nanmean(y, axis=0), "o-", color=colour, label=f"beta = {beta:g}, measured")
            ax.fill_between(T, np.nanmin(y, axis=0), np.nanmax(y, axis=0), color=colour, alpha=0.2)
            for quantity, style in (("bound", "--"), ("E", ":")):
                slope = float(asymptotics.predicted_exponent(beta, quantity))
                ax.plot(T, np.nanmean(y[:, 0]) * (T / T[0]) ** slope, style, color=colour, lw=1,
                        label=f"beta = {beta:g}: slope {slope:g} ({'bound' if quantity == 'bound' else 'LQ, O(E)'})")
        row = asymptotics.local_exponents(table, [tuple(span)]).query("quantity == 'regret'").iloc[0]
        print(f"  beta = {beta:g}: measured {row.exponent:.2f} [{row.seed_min:.2f}, {row.seed_max:.2f}], "
              f"bound {float(asymptotics.predicted_exponent(beta)):g}, "
              f"LQ {float(asymptotics.predicted_exponent(beta, 'E')):g}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("episode length T")
    ax.set_ylabel("regret (mean over noise seeds, band: min to max)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Errors eps (1 + t)^-beta: regret against T, measured and predicted slopes")
    fig.tight_layout()
    plotting.save(fig, figure_dir, "asymptotics_decaying")


def main(argv=None):
    s = plotting.configure(globals(), argv, validate)
    tables = [store.read_table(Path(folder) / "results.csv", _COLUMNS, _producer(folder))
              for folder in s["CURVE_DIRS"]]  # every table is read and checked before the figure
    decaying = [(folder, store.read_table_if_present(Path(folder) / "results.csv", _COLUMNS, _producer(folder)))
                for folder in s["DECAYING_DIRS"]]
    try:
        decaying = [(_beta(folder), table) for folder, table in decaying if table is not None]
    except config.ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    for table in tables:
        variant = table["variant"].iloc[0]
        exponents = pd.concat([asymptotics.local_exponents(table), asymptotics.local_exponents(table, [s["SPAN"]])])
        exponents["pair"] = exponents["T_from"].astype(str) + "-" + exponents["T_to"].astype(str)
        exponents["text"] = exponents.apply(lambda r: f"{r.exponent:.2f} [{r.seed_min:.2f}, {r.seed_max:.2f}]", axis=1)
        print(f"variant {variant}: local exponents of the seed mean [seed min, max]")
        print(exponents.pivot_table(index=["horizon_ratio", "quantity"], columns="pair", values="text", aggfunc="first",
                                    sort=False).to_string())
        variation = asymptotics.ratio_variation(table, *s["SPAN"])
        print("\n".join(f"  regret / cost(OPT), k = {r.horizon_ratio} T: {r.min:.4g} to {r.max:.4g} on T = "
                         f"{r.T_from}..{r.T_to}, variation {r.variation:.1%}" for r in variation.itertuples()))
    plot(tables, s["FIGURE_DIR"])
    if decaying:
        plot_decaying(decaying, s["SPAN"], s["FIGURE_DIR"])


if __name__ == "__main__":
    main()
