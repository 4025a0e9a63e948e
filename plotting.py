"""Figure helpers shared by the plot scripts: seed averages, annotated log heatmaps, log curves.

Every helper shows what a log scale cannot: values <= 0 are drawn (at their magnitude, marked)
rather than dropped, and diverged episodes are counted and marked rather than averaged in.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen: write files only

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import LogLocator, NullLocator  # noqa: E402

from harness import config, lock  # noqa: E402

FLOOR = 1e-15  # magnitudes below this are drawn at it on log axes
ROUND_OFF = 1e-9  # heatmap cells with |value| below this are zero to round-off (no log colour)


def seed_stats(table, by, value):
    """Mean and std (ddof=0) of ``value`` over the non-diverged rows of each group, with counts.

    Returns a DataFrame indexed by ``by`` with columns ``mean, std, n, n_diverged``.
    """
    ok = table[~table["diverged"]]
    stats = ok.groupby(by)[value].agg(mean="mean", std=lambda v: float(np.std(v)), n="size")
    counts = table.groupby(by)["diverged"].agg(n_diverged="sum", n_total="size")
    return counts.join(stats, how="left").fillna({"n": 0})


def system_prefix(table):
    """Figure-name prefix of a results table's system: "" for the paper's LTV system (or a table
    without a ``system`` column), ``"<system>_"`` otherwise, so figures of systems never collide."""
    systems = table["system"].unique() if "system" in table else ["ltv"]
    if len(systems) != 1:
        raise ValueError(f"a results table must hold one system, found {list(systems)}")
    return "" if systems[0] == "ltv" else f"{systems[0]}_"


def configure(namespace, argv=None, validate=None):
    """A plot script's settings (``harness.config.configure``), with FIGURE_DIR checked writable
    before any table is read: else one line naming it, and exit status 2."""
    s = config.configure(namespace, argv, validate)
    try:
        lock.check_writable(s["FIGURE_DIR"], "FIGURE_DIR")
    except config.ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return s


def save(fig, figure_dir, name):
    """Write ``figure_dir/name.png`` and ``.pdf`` and close the figure."""
    figure_dir = Path(figure_dir)
    figure_dir.mkdir(parents=True, exist_ok=True)
    for suffix in (".png", ".pdf"):
        fig.savefig(figure_dir / f"{name}{suffix}", dpi=150)
    plt.close(fig)
    print(f"wrote {figure_dir / name}.png and .pdf")


def setting_panel(ax, setting):
    """Finish a panel of one noise setting drawn against eps: log x-axis, its label, title and grid."""
    ax.set_xscale("log")
    ax.set_xlabel("noise strength eps")
    ax.set_title(f"{setting} errors")
    ax.grid(True, which="both", alpha=0.3)


def annotated_heatmap(ax, values, n_diverged, n_total, row_labels, col_labels, cmap="viridis"):
    """A log-colour heatmap of ``values [rows, cols]``, every cell annotated.

    Cells that have no log colour are white with their value: "0" when ``|value| < ROUND_OFF``
    (zero to round-off), the value when it is negative. Cells with diverged episodes are hatched
    and say how many of their episodes diverged (the value is the mean of the others). Returns
    the colour mapping for a colour bar.
    """
    values = np.asarray(values, dtype=float)
    values = np.where(np.abs(values) < ROUND_OFF, 0.0, values)
    positive = values[np.isfinite(values) & (values > 0)]
    norm = LogNorm(vmin=positive.min(), vmax=positive.max()) if positive.size else LogNorm(1e-3, 1.0)
    if positive.size and norm.vmin == norm.vmax:
        norm = LogNorm(vmin=norm.vmin / 10, vmax=norm.vmax * 10)
    shown = np.ma.masked_where(~(np.isfinite(values) & (values > 0)), values)
    mapped = ax.imshow(shown, norm=norm, cmap=cmap, aspect="auto")
    colormap = plt.get_cmap(cmap)
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            text = "n/a" if not np.isfinite(v) else "0" if v == 0 else f"{v:.3g}"
            colour = "black"
            if np.isfinite(v) and v > 0:
                r, g, b, _ = colormap(norm(v))
                colour = "white" if 0.299 * r + 0.587 * g + 0.114 * b < 0.5 else "black"
            if n_diverged[i, j]:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///",
                                           edgecolor="red", linewidth=1.2))
                text = f"{text}\n{int(n_diverged[i, j])}/{int(n_total[i, j])} div"
                colour = "red" if not (np.isfinite(v) and v > 0) else colour
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color=colour)
    ax.set_xticks(range(len(col_labels)), [str(c) for c in col_labels])
    ax.set_yticks(range(len(row_labels)), [str(r) for r in row_labels])
    return mapped


def log_curve(ax, x, y, label=None, **style):
    """``y`` against ``x`` on a log y-axis; values <= 0 drawn at ``max(|y|, FLOOR)`` as open red
    triangles (labelled once per axes) instead of vanishing. Returns the line of positive values."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    positive = y > 0
    (line,) = ax.plot(x, np.where(positive, y, np.nan), marker="o", markersize=3, label=label, **style)
    bad = np.isfinite(y) & ~positive
    if bad.any():
        first = not getattr(ax, "_nonpositive_labelled", False)
        ax.plot(x[bad], np.maximum(np.abs(y[bad]), FLOOR), linestyle="none", marker="v", markersize=6,
                markerfacecolor="none", markeredgecolor="red",
                label=f"<= 0: |value| shown (0 at {FLOOR:g})" if first else None)
        ax._nonpositive_labelled = True
    ax.set_yscale("log")
    # Few major decades and no minor ticks: a shared row can span 18 decades, and matplotlib's
    # default minor ticks there make a figure take tens of seconds to lay out.
    ax.yaxis.set_major_locator(LogLocator(numticks=7))
    ax.yaxis.set_minor_locator(NullLocator())
    return line
