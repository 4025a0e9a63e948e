"""Figures of the measured theory quantities, from run_perturbation_analysis.py's data.

- ``perturbation_decay``: q2_w, q2_xbar, q3 against the lag tau, the truncation term against k
  and the finite-difference responses q1 at every scale (log scale), each with its fitted
  ``C * lam**tau``;
- ``step2_tightness``: the per-step error over its Step-2 bound (median and maximum over the steps
  of each episode, worst seed), against k, one line per eps; the bound holds where it is <= 1;
- ``step3_implied_constants``: the implied Step-3 constant of every non-diverged episode against
  T, eps and k (log scale);
- ``growth_exponents``: the fitted exponent alpha of regret ~ c T**alpha with its standard
  error, per setting, horizon ratio, eps and terminal cost (sublinear: alpha < 1);
  ``growth_exponents_systems`` the same for every system's curves (``make systems``), myopic
  terminal cost.

    python plot_perturbation_analysis.py
    python plot_perturbation_analysis.py --perturbation_dir=/tmp/pa --figure_dir=/tmp/fig
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import TwoSlopeNorm

from harness import store
import plotting

# -----------------------------------------------------------------------------------------------
PERTURBATION_DIR = "data/perturbation"  # written by run_perturbation_analysis.py
FIGURE_DIR = "figures"  # output folder for the figures
# -----------------------------------------------------------------------------------------------

_PRODUCER = "run_perturbation_analysis.py"
LABELS = {"q2_w": "q2_w(tau): ||du_0/dw_{t+tau}||", "q2_xbar": "q2_xbar(tau): ||du_0/dxbar_{t+tau}||",
          "q3": "q3(tau): ||d(x_tau, u_tau)/dz||", "truncation": "truncation(k): max_t ||u^k_t - u^T_t||",
          "q1": "q1(tau): ||du_0/d(Q, R, A, B)_{t+tau}|| (finite differences)"}
_COLUMNS = {"decay": ("lag", *LABELS), "decay_fits": ("quantity", "C", "lam", "r2"),  # the columns each file needs
            "step2": ("noise_strength", "horizon", "seed", "median_ratio", "max_ratio"),
            "step3": ("sweep", "noise_type", "noise_strength", "horizon", "episode_length", "implied_constant"),
            "exponents": ("noise_type", "noise_strength", "horizon_ratio", "terminal_cost", "alpha", "alpha_se")}


def plot_decay(decay, fits, figure_dir):
    fits = fits.set_index("quantity")
    fig, axes = plt.subplots(2, 3, figsize=(17, 8.5), constrained_layout=True)
    axes.flat[-1].set_visible(False)
    for ax, name in zip(axes.flat, LABELS):
        lag = decay["lag"].to_numpy()
        if name == "q2_xbar":  # zero at tau = 0 by construction: u_0 does not depend on xbar_t
            decay_name = decay[lag >= 1]
            plotting.log_curve(ax, lag[lag >= 1], decay_name[name], label="measured (worst case; 0 at tau = 0)")
        elif name == "q1":
            for column in [c for c in decay.columns if c.startswith("q1_scale_")]:
                keep = decay[column].notna()
                plotting.log_curve(ax, lag[keep], decay.loc[keep, column], label=f"delta = {column[9:]}")
            lag = lag[decay["q1"].notna()]
        else:
            plotting.log_curve(ax, lag, decay[name], label="measured (worst case)")
        C, lam, r2 = fits.loc[name, ["C", "lam", "r2"]]
        ax.plot(lag, C * lam ** lag, "--", color="black", label=f"fit {C:.3g} x {lam:.3f}^tau (R2 = {r2:.3f})")
        ax.set_title(LABELS[name], fontsize=10)
        ax.set_xlabel("horizon k" if name == "truncation" else "lag tau")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Step 1: perturbation responses of the window solutions (true system, myopic terminal cost)")
    plotting.save(fig, figure_dir, "perturbation_decay")


def plot_step2(table, figure_dir):
    worst = table.groupby(["noise_strength", "horizon"])[["median_ratio", "max_ratio"]].max().reset_index()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True, constrained_layout=True)
    for ax, column in zip(axes, ("max_ratio", "median_ratio")):
        for eps, rows in worst.groupby("noise_strength"):
            ax.plot(rows["horizon"], rows[column], marker="o", markersize=3, label=f"eps = {eps}")
        ax.axhline(1.0, color="red", linestyle="--", label="bound")
        ax.set_xlabel("prediction horizon k")
        ax.set_title(f"{column.replace('_', ' ')} of e_t / bound_t per episode (worst seed)")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("e_t / (sum q2_w(tau) rho + truncation)")
    axes[1].legend(fontsize=8, ncol=2)
    fig.suptitle(f"Step 2: the per-step error bound on {len(table)} disturbance-only episodes "
                 f"(largest ratio {table['max_ratio'].max():.10f})")
    plotting.save(fig, figure_dir, "step2_tightness")


def plot_step3(table, figure_dir):
    table = table[np.isfinite(table["implied_constant"]) & (table["implied_constant"] > 0)]
    grid, curve = table[table["sweep"] == "grid"], table[table["sweep"] == "curve"]
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.5), sharey=True, constrained_layout=True)
    for ax, data, x, label in [(axes[0], curve, "episode_length", "episode length T (curve sweep)"),
                               (axes[1], grid, "noise_strength", "noise strength eps (grid sweep, symlog)"),
                               (axes[2], grid, "horizon", "horizon k (grid sweep)")]:
        for offset, (noise_type, rows) in zip((-0.15, 0.15), data.groupby("noise_type")):
            jitter = offset * (np.abs(rows[x]).max() / 40 if x != "noise_strength" else 0.0)
            ax.plot(rows[x] + jitter, rows["implied_constant"], ".", alpha=0.5, label=noise_type)
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[1].set_xscale("symlog", linthresh=0.01)
    axes[0].set_ylabel("regret / (sqrt(cost(OPT) sum e^2) + sum e^2)")
    fig.suptitle("Step 3: the constant implied by the regret bound, every non-diverged episode")
    plotting.save(fig, figure_dir, "step3_implied_constants")


def plot_exponents(table, figure_dir):
    if "system" not in table:  # written before the system column existed
        table["system"] = "ltv"
    ratio = ", k = " + table["horizon_ratio"].astype(str) + " T"
    ltv = table["system"] == "ltv"
    _exponent_figure(table[ltv].assign(column=table["noise_type"] + ratio + "\n" + table["terminal_cost"],
                                       panel="the paper's LTV system, every terminal cost"),
                     figure_dir, "growth_exponents")
    if not ltv.all():  # curves of the other systems: one panel each, beside the LTV system's published controller
        systems = table[table["terminal_cost"] == "myopic"]
        _exponent_figure(systems.assign(column=systems["noise_type"] + ratio, panel=systems["system"]),
                         figure_dir, "growth_exponents_systems")


def _exponent_figure(table, figure_dir, name):
    """One annotated alpha heatmap (eps by ``column``) per ``panel``, on one colour scale."""
    panels = list(table.groupby("panel", sort=False))
    finite = table["alpha"][np.isfinite(table["alpha"])].to_numpy()
    span = max(1.0, np.abs(finite - 1).max()) if finite.size else 1.0
    norm = TwoSlopeNorm(vcenter=1.0, vmin=1.0 - span, vmax=1.0 + span)
    n_columns = max(rows["column"].nunique() for _, rows in panels)
    n_eps = table["noise_strength"].nunique()
    fig, axes = plt.subplots(len(panels), 1, figsize=(1.6 * n_columns + 2.5, (0.5 * n_eps + 1.6) * len(panels) + 0.6),
                             squeeze=False, constrained_layout=True)
    for ax, (title, rows) in zip(axes[:, 0], panels):
        alpha = rows.pivot(index="noise_strength", columns="column", values="alpha")
        se = rows.pivot(index="noise_strength", columns="column", values="alpha_se").reindex_like(alpha)
        values = alpha.to_numpy()
        mapped = ax.imshow(np.ma.masked_invalid(values), cmap="coolwarm", aspect="auto", norm=norm)
        for i in range(values.shape[0]):
            for j in range(values.shape[1]):
                a, e = values[i, j], se.to_numpy()[i, j]
                text = "no fit\n(regret <= 0)" if not np.isfinite(a) else f"{a:.2f}\n+/- {e:.2f}"
                ax.text(j, i, text, ha="center", va="center", fontsize=7)
        ax.set_xticks(range(values.shape[1]), alpha.columns, fontsize=7)
        ax.set_yticks(range(values.shape[0]), [str(v) for v in alpha.index])
        ax.set_ylabel("noise strength eps")
        ax.set_title(title)
        fig.colorbar(mapped, ax=ax, label="alpha (blue: sublinear, alpha < 1)")
    fig.suptitle("Growth exponent alpha of regret ~ c T^alpha (curve sweeps, mean over noise seeds)")
    plotting.save(fig, figure_dir, name)


def main(argv=None):
    s = plotting.configure(globals(), argv)
    tables = {name: store.read_table(Path(s["PERTURBATION_DIR"]) / f"{name}.csv", columns, _PRODUCER)
              for name, columns in _COLUMNS.items()}  # every table is read and checked before the first figure
    plot_decay(tables["decay"], tables["decay_fits"], s["FIGURE_DIR"])
    plot_step2(tables["step2"], s["FIGURE_DIR"])
    plot_step3(tables["step3"], s["FIGURE_DIR"])
    plot_exponents(tables["exponents"], s["FIGURE_DIR"])


if __name__ == "__main__":
    main()
