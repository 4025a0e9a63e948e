"""Which prediction horizon for which prediction error: measured, and as Lin et al.'s bound predicts.

Measured. For every episode length T, noise setting and strength eps, the regret of online MPC
with every horizon k = 1..T over S noise seeds; the best horizon k*: the fewest diverged seeds,
then the smallest mean regret of the others (with no divergence, ``argmin_k mean_s regret``); the
spread of the per-seed best horizons (a diverged episode counts as infinite regret); and
``regret(k*) / regret(T)``, what choosing the horizon gains over the longest one.

Predicted. Lin et al.'s pipeline bounds the regret by ``C (sqrt(cost(OPT) E) + E)`` with
``E = sum_t e_t^2`` and, per step (Step 2, ``perturbation_analysis``),

    e_t <= b_t(k) = sum_{tau < n_t} q(tau) rho_tau + truncation_t(k),     n_t = min(k, T - t),

so with the measured responses the bound is smallest where ``E(k) = sum_t b_t(k)^2`` is, and the
theory's best horizon is ``argmin_k E(k)``: a horizon trades the error it reads (every extra
lookahead adds its response times the error size) against the truncation it removes. Error sizes
are the expectations under the published uniform draws: a 2-vector of ``eps U(-1, 1)`` entries
has mean norm ``eps M2`` (:data:`M2`), ``m`` entries a mean absolute sum ``m eps / 2``. The
responses, worst case over starts and window lengths:

- "disturbance": ``q(tau) rho_tau = q2_w(tau) eps M2`` (exact decomposition of Step 2);
- "full": also the reference, ``q2_xbar(tau + 1) eps M2``, and the ten perturbed matrix entries
  (Q, R and B diagonals, A), ``q1(tau) 5 eps`` to first order (q1 measured by finite differences
  over a window of ``q1_window`` lags and extrapolated beyond by its fitted decay). A bound, not an
  identity: it adds worst cases with no cancellation.

``truncation_t(k)`` is measured along OPT's path (``perturbation_analysis.truncation``).
"""

import numpy as np
import pandas as pd

import mpc
from metrics import perturbation_analysis as pa
M2 = (np.sqrt(2.0) + np.log1p(np.sqrt(2.0))) / 3.0  # E ||U|| for U uniform on [-1, 1]^2: 0.7652
MATRIX_ENTRIES = 10  # Q, R and B diagonals and A: the matrix entries the "full" setting perturbs
KEYS = ["episode_length", "noise_type", "noise_strength"]


def best_horizons(table):
    """The measured best horizon of every (T, setting, eps) of a grid table, one row each.

    ``table`` has one row per episode: ``episode_length, noise_type, noise_strength, horizon,
    seed, regret, diverged``. Columns of the result: ``k_star`` (module docstring),
    ``k_star_p10, k_star_median, k_star_p90`` (of the per-seed best horizons),
    ``regret_at_k_star`` and ``regret_at_full_horizon`` (k = T; means over the seeds that did not
    diverge), their ratio ``gain``, ``diverged_at_k_star``, ``diverged_at_full_horizon`` (seeds),
    ``n_seeds``.
    """
    ok = table.assign(regret=table["regret"].where(~table["diverged"]))
    by_k = ok.groupby(KEYS + ["horizon"]).agg(mean=("regret", "mean"), diverged=("diverged", "sum")).reset_index()
    best = by_k.sort_values(KEYS + ["diverged", "mean", "horizon"]).groupby(KEYS).head(1).set_index(KEYS)
    full = by_k[by_k["horizon"] == by_k["episode_length"]].set_index(KEYS)
    scored = table.assign(score=table["regret"].where(~table["diverged"], np.inf))
    per_seed = scored.loc[scored.groupby(KEYS + ["seed"])["score"].idxmin()].groupby(KEYS)["horizon"]
    out = pd.DataFrame({
        "k_star": best["horizon"],
        "k_star_p10": per_seed.quantile(0.1),
        "k_star_median": per_seed.median(),
        "k_star_p90": per_seed.quantile(0.9),
        "regret_at_k_star": best["mean"],
        "regret_at_full_horizon": full["mean"],
        "diverged_at_k_star": best["diverged"],
        "diverged_at_full_horizon": full["diverged"],
        "n_seeds": table.groupby(KEYS)["seed"].nunique(),
    })
    out["gain"] = out["regret_at_k_star"] / out["regret_at_full_horizon"]
    return out.reset_index()


def bound_terms(system, opt=None, q1_window=30):
    """The measured responses of the bound: ``q2_w, q2_xbar, q1 [T + 1]`` (by lag) and
    ``truncation [T, T]`` (horizon k = 1..T by step t)."""
    opt = mpc.solve_opt(system) if opt is None else opt
    T = system.T
    worst = pa.worst_case_sensitivities(system)
    q1 = pa.matrix_sensitivities(system, min(q1_window, T), (1e-6,), opt)[0]
    C, lam = pa.fit_decay(np.arange(q1.size), q1)[:2]
    lags = np.arange(T + 1)
    q1_all = np.where(lags < q1.size, np.pad(q1, (0, T + 1 - q1.size)), C * lam**lags)
    truncation = np.stack([pa.truncation(system, k, opt.x, opt) for k in range(1, T + 1)])
    return {"q2_w": worst["q2_w"][: T + 1], "q2_xbar": worst["q2_xbar"][: T + 1], "q1": q1_all,
            "truncation": truncation}


def error_bound(terms, noise_type, eps):
    """``E(k) = sum_t b_t(k)^2`` of the bound for k = 1..T (module docstring), ``[T]``."""
    T = terms["truncation"].shape[0]
    per_lag = terms["q2_w"][:T] * M2
    if noise_type == "full":
        per_lag = per_lag + terms["q2_xbar"][1: T + 1] * M2 + terms["q1"][:T] * MATRIX_ENTRIES / 2
    elif noise_type != "disturbance":
        raise ValueError(f"noise_type must be 'disturbance' or 'full', got {noise_type!r}")
    reach = np.concatenate([[0.0], np.cumsum(per_lag)])  # reach[n] = sum_{tau < n} per_lag(tau)
    k = np.arange(1, T + 1)[:, None]
    n = np.minimum(k, T - np.arange(T)[None, :])  # [k, t] window lengths
    b = eps * reach[n] + terms["truncation"]
    return np.square(b).sum(axis=1)


def theory_best(terms, noise_type, eps):
    """The horizon k = 1..T at which the bound's ``E(k)`` is smallest."""
    return int(np.argmin(error_bound(terms, noise_type, eps))) + 1
