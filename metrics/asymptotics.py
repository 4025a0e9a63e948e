"""Growth of regret with the episode length T: local exponents with seed bands, and what the bound predicts.

Local exponent. For a quantity ``y(T)`` measured at lengths ``T_1 < T_2 < ...`` (regret, cost(OPT),
their ratio, ``E = sum_t e_t^2``), the exponent between ``T_a`` and ``T_b`` is

    alpha(T_a, T_b) = log(y(T_b) / y(T_a)) / log(T_b / T_a),

the slope of the chord on log-log axes: ``y ~ c T^alpha`` has ``alpha(T_a, T_b) = alpha`` for every
pair, so local exponents that settle as T grows are the exponent; a drift means no power law holds
on that range. Each noise seed's curve gives one exponent per pair (their spread is the seed band);
the exponent of the mean over seeds is the curve's.

Prediction of the bound. Lin et al.'s bound reads ``regret = O(sqrt(E cost(OPT)) + E)``. With
disturbance-only errors of size ``eps_t`` and exponentially decaying perturbation responses, the
per-step error is ``e_t = O(eps_t)`` (Step 2; the truncation term is ``O(lambda^k)``, negligible for
``k = Omega(T)``), so for ``eps_t = eps (1 + t)^(-beta)``::

    E(T) = sum_{t<T} e_t^2 ~ eps^2 sum_{t<T} (1 + t)^(-2 beta) ~ T^(1 - 2 beta)    (beta < 1/2)
                                                                 log T              (beta = 1/2)
                                                                 O(1)               (beta > 1/2)

and with ``cost(OPT) ~ T`` (uniformly bounded costs) the bound grows like
``sqrt(T^(2 - 2 beta)) + T^(1 - 2 beta)``: exponent ``1 - beta`` for ``beta <= 1/2``
(``sqrt(T log T)`` at 1/2) and ``1/2`` beyond. The unconstrained LQ problem is tighter: its cost
is quadratic in the input sequence with a Hessian ``H`` whose eigenvalues are bounded under the
assumptions, and OPT is its minimum, so ``regret = (u - u*)' H (u - u*) = O(E)`` exactly
(:func:`predicted_exponent`, "E"): exponent ``max(1 - 2 beta, 0)``. For constant errors (``beta = 0``)
both give 1: linear regret.
"""

import numpy as np
import pandas as pd

QUANTITIES = ("regret", "opt_cost", "regret_over_opt", "sum_e2")  # the curves whose exponents are measured
_SETTING = ["noise_type", "noise_strength", "horizon_ratio"]


def chord_exponents(T, y):
    """``log(y_b / y_a) / log(T_b / T_a)`` for consecutive entries of ``T [n]``; ``y [..., n]`` -> ``[..., n-1]``.

    NaN where a value is not finite and positive.
    """
    T, y = np.asarray(T, dtype=float), np.asarray(y, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_y = np.where(np.isfinite(y) & (y > 0), np.log(np.where(y > 0, y, 1.0)), np.nan)
    return np.diff(log_y, axis=-1) / np.diff(np.log(T))


def curves(table):
    """Per noise setting and horizon ratio, the seed-by-T arrays of :data:`QUANTITIES` of a curve table.

    ``table`` has the columns of the curve script's results.csv; diverged episodes are NaN.
    Yields ``(setting, T [n], {quantity: [seeds, n]})``, T increasing.
    """
    table = table.assign(regret_over_opt=table["regret"] / table["opt_cost"])
    table.loc[table["diverged"], list(QUANTITIES)] = np.nan
    for setting, rows in table.groupby(_SETTING):
        arrays = {q: rows.pivot(index="seed", columns="episode_length", values=q).sort_index(axis=1)
                  for q in QUANTITIES}
        yield setting, arrays["regret"].columns.to_numpy(), {q: a.to_numpy() for q, a in arrays.items()}


def local_exponents(table, pairs=None):
    """Exponents of every quantity between consecutive T (or the given ``(T_a, T_b)`` pairs) with seed bands.

    Returns a DataFrame, one row per setting, quantity and pair: ``T_from, T_to``, ``exponent`` (of
    the mean over seeds), ``seed_min, seed_max, seed_std`` (ddof=0) of the seeds' own exponents and
    ``n_seeds`` (seeds with a finite exponent).
    """
    rows = []
    for setting, T, arrays in curves(table):
        chosen = list(zip(T[:-1], T[1:])) if pairs is None else [p for p in pairs if set(p) <= set(T)]
        index = {length: i for i, length in enumerate(T)}
        for quantity, y in arrays.items():
            for a, b in chosen:
                ends = [index[a], index[b]]
                per_seed = chord_exponents([a, b], y[:, ends])[:, 0]
                mean = chord_exponents([a, b], np.nanmean(y[:, ends], axis=0))[0]
                finite = per_seed[np.isfinite(per_seed)]
                band = (finite.min(), finite.max(), finite.std()) if finite.size else (np.nan,) * 3
                rows.append((*setting, quantity, a, b, mean, *band, finite.size))
    return pd.DataFrame(rows, columns=_SETTING + ["quantity", "T_from", "T_to", "exponent", "seed_min", "seed_max",
                                                  "seed_std", "n_seeds"])


def ratio_variation(table, T_from, T_to):
    """How much the seed mean of regret / cost(OPT) varies over the lengths in ``[T_from, T_to]``.

    Returns a DataFrame per setting: ``min, max`` of the mean ratio and ``variation = max / min - 1``.
    """
    rows = []
    for setting, T, arrays in curves(table):
        inside = (T >= T_from) & (T <= T_to)
        mean = np.nanmean(arrays["regret_over_opt"][:, inside], axis=0)
        rows.append((*setting, T_from, T_to, mean.min(), mean.max(), mean.max() / mean.min() - 1.0))
    return pd.DataFrame(rows, columns=_SETTING + ["T_from", "T_to", "min", "max", "variation"])


def predicted_exponent(beta, quantity="bound"):
    """Growth exponent in T for errors ``eps (1 + t)^(-beta)`` and ``cost(OPT) ~ T`` (module docstring).

    ``quantity`` "bound": of ``sqrt(E cost(OPT)) + E``, ``max(1 - beta, 1/2)``; "E": of
    ``E = sum e_t^2`` and of the LQ regret, ``max(1 - 2 beta, 0)`` (at ``beta = 1/2`` the growth is
    ``log T``, exponent 0, and ``sqrt(T log T)`` for the bound).
    """
    beta = np.asarray(beta, dtype=float)
    if np.any(beta < 0) or not np.all(np.isfinite(beta)):
        raise ValueError(f"beta must be finite and >= 0, got {beta}")
    if quantity == "bound":
        return np.maximum(1.0 - beta, 0.5)
    if quantity == "E":
        return np.maximum(1.0 - 2.0 * beta, 0.0)
    raise ValueError(f"quantity must be 'bound' or 'E', got {quantity!r}")
