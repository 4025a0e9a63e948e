"""Random instances that judge hedge: its cost and adaptive-hedge's over the best single online candidate.

Every instance is a seed I of INSTANCES: a random plant and disturbance (``systems/random_instance.py``:
n = 1..6 states, m = 1..3 inputs, open-loop spectral radius 0.5 to 2.5, time-invariant or drifting;
disturbances iid, AR(1) or sinusoidal, with regime changes or not) and predictions of a random kind
(``predictions/random_instance.py``: noise models, biased, revised, persistence, LAC's attack), and
here, from ``default_rng([I, _LENGTH_SEED])``: the ratio ``T / D`` log-uniform in LENGTH_RATIOS (D =
``controllers.hedge.delay`` of the mean plant's LQR closed loop, hedge's delay of the losses there;
``T = max(2, round(ratio D))``), then the episodes, 1 with probability 1/2, else uniform on
2..MAX_EPISODES. run_adaptive_horizon.py's chunk runs each instance: every online controller that runs
on it (the plant bench of ``controllers.plant`` for a time-invariant plant, the MPC windows of
``controllers.windows`` for a drifting one), hedge and adaptive-hedge, HORIZONS up to T (0, the LQR
law, on a time-invariant plant only).

The generator is developed on the DEV seeds 0..49; the claim seeds 1000..1199 (the default, ``make
instances``) are run once, nothing tuned to them:

    python run_instances.py --instances=0..49 --out_dir=data/instances_dev
    python run_instances.py --workers=2
    python run_instances.py --instances=0,1 --length_ratios=2,3 --out_dir=/tmp/instances

Writes into OUT_DIR: results.csv (one row per instance, controller and episode, run_adaptive_horizon.py's
columns with the instance's: ``instance``, ``states``, ``inputs``, ``open_loop_radius``,
``time_varying``, ``disturbance``, ``delay``, ``length_ratio``, ``episodes``), summary.csv (per rule:
the distribution over the instances of its cost over the best single online candidate's,
``metrics.suite.ratios``: median, 90th percentile, worst, the shares within 1.05 and 1.2, the median
of the instances with T >= 10 D, the instances where it diverged and the candidates' diverged
episodes), above.csv (every instance where a rule costs more than 1.05 x the best, with its cause:
T / D, the delay price ``hedge_delay_price`` and the gaps ``hedge_gaps`` over its episodes (its last
episode's row, which sums them), each also as a share of its regret summed over them, and the best
candidate), settings.json. One
chunk per instance; an interrupted run resumes; ``--workers=2`` computes the chunks on a local Dask
cluster of two processes (harness/parallel.py), with the same files.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)

from pathlib import Path

import numpy as np
import pandas as pd

import controllers
from controllers import hedge
import experiment
from harness import config, parallel, store, sweeps
from metrics import suite
from predictions import random_instance as random_predictions
import run_adaptive_horizon
from systems import random_instance

# -----------------------------------------------------------------------------------------------
INSTANCES = tuple(range(1000, 1200))  # the instances' seeds: the claim seeds 1000..1199 (the DEV seeds: 0..49)
LENGTH_RATIOS = (2.0, 100.0)  # T / D of an instance drawn log-uniformly between these (D: hedge's delay)
MAX_EPISODES = 3  # an instance plays 1 episode with probability 1/2, else 2..MAX_EPISODES (uniform)
HORIZONS = (0, 1, 2, 3, 4, 6, 8, 12, 16)  # the fixed horizons, those up to T (0: the LQR law, time-invariant only)
CONTROLLERS = ("all",)  # "all": every controller that runs on an instance; or names (see controllers), run on each
OUT_DIR = "data/instances"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
WORKERS = 0  # processes computing the chunks: 1 (this one), N > 1 (a local Dask cluster), 0 (one per core)
SCHEDULER = ""  # address of a running Dask scheduler whose workers compute the chunks, tcp://host:port ("": none)
# -----------------------------------------------------------------------------------------------

_LENGTH_SEED = 3405  # T / D and the episodes of instance I: default_rng([I, _LENGTH_SEED])
_WITHIN = (1.05, 1.2)  # the summary's shares of instances within these multiples of the best candidate
_LONG = 10.0  # the summary's median of the instances with T >= _LONG D
_RULES = tuple(suite.RULES)  # hedge, adaptive-hedge


def validate(s):
    experiment.check_seeds("INSTANCES", s["INSTANCES"])
    config.check_unique("INSTANCES", s["INSTANCES"])
    config.check_numbers("LENGTH_RATIOS", s["LENGTH_RATIOS"], 1.0, 10_000.0)
    if len(s["LENGTH_RATIOS"]) != 2 or s["LENGTH_RATIOS"][0] > s["LENGTH_RATIOS"][1]:
        raise config.ConfigError(f"LENGTH_RATIOS: two numbers low <= high (--length_ratios=2,100), got "
                                 f"{s['LENGTH_RATIOS']!r}")
    config.check_numbers("MAX_EPISODES", s["MAX_EPISODES"], 1, 100, integer=True)
    config.check_numbers("HORIZONS", s["HORIZONS"], 0, experiment.MAX_EPISODE_LENGTH, integer=True)
    if max(s["HORIZONS"]) < 1:
        raise config.ConfigError("HORIZONS: the largest horizon must be >= 1 (it is how far the predictions reach)")
    missing = [name for name in _RULES if name not in s["CONTROLLERS"] and "all" not in s["CONTROLLERS"]]
    if missing:
        raise config.ConfigError(f"CONTROLLERS: the instances judge {' and '.join(_RULES)}; add {', '.join(missing)}")
    parallel.check(s)
    run_adaptive_horizon.validate(instance_settings(s, s["INSTANCES"][0]))  # the names, once, before any work


def lengths(s, instance):
    """``(D, T / D, T, episodes)`` of ``instance`` (module docstring)."""
    D = hedge.delay(random_instance.draw(instance).F)
    rng = np.random.default_rng([int(instance), _LENGTH_SEED])
    low, high = s["LENGTH_RATIOS"]
    ratio = float(np.exp(rng.uniform(np.log(low), np.log(high))))
    episodes = 1 if rng.random() < 0.5 or s["MAX_EPISODES"] == 1 else int(rng.integers(2, s["MAX_EPISODES"] + 1))
    return D, ratio, max(2, round(ratio * D)), episodes


def instance_settings(s, instance):
    """The settings of run_adaptive_horizon.py that run ``instance``: its system, predictions, T, episodes, horizons,
    terminal cost, and CONTROLLERS with "all" expanded (``run_adaptive_horizon.with_controllers``)."""
    plant = random_instance.draw(instance)
    _, _, T, episodes = lengths(s, instance)
    shortest = 1 if plant.varying else 0
    horizons = tuple(k for k in s["HORIZONS"] if shortest <= k <= T) or (1,)
    run = dict(config.constants(vars(run_adaptive_horizon)), SYSTEM="random-instance", INSTANCE=int(instance),
               PREDICTIONS="random-instance", HORIZONS=horizons, EPISODE_LENGTH=T, EPISODES=episodes,
               TERMINAL_COST=random_instance.terminal_cost(plant), CONTROLLERS=s["CONTROLLERS"], WORKERS=1,
               OUT_DIR=s["OUT_DIR"])
    run = run_adaptive_horizon.with_controllers(dict(experiment.plug_in_parameters(run)[0], **run))
    return dict(experiment.plug_in_parameters(run)[0], **run)  # the named controllers' own settings too


def compute(s, instance):
    """The rows of every controller and episode of ``instance`` (its settings checked first), with its columns."""
    run = instance_settings(s, instance)
    run_adaptive_horizon.validate(run)
    table, _ = run_adaptive_horizon.chunk(run, 0)
    plant = random_instance.draw(instance)
    model, _ = random_instance.disturbance(instance, plant.B.shape[0], 1)
    D, ratio, _, episodes = lengths(s, instance)
    table = store.add_columns(table, instance=int(instance), states=plant.B.shape[0], inputs=plant.B.shape[1],
                              open_loop_radius=plant.rho, time_varying=plant.varying,
                              disturbance=model.kind + ("+regimes" if model.regimes else ""), delay=D,
                              length_ratio=ratio, episodes=episodes)
    return table[["instance"] + [c for c in table.columns if c != "instance"]], {}


def ratios(table):
    """``metrics.suite.ratios`` of every instance of ``table`` (results.csv), one row per instance and controller."""
    return pd.concat([suite.ratios(group.drop(columns="instance"), instance)
                      for instance, group in table.groupby("instance", sort=False)], ignore_index=True)


def causes(table, rule):
    """One row per instance of ``rule``: its cost ratio and what explains it (module docstring)."""
    rows = table[table["controller"] == rule].sort_values(["instance", "episode"], kind="stable")
    last = rows.groupby("instance", sort=False).last()
    regret = rows.groupby("instance", sort=False)["regret"].sum()
    out = pd.DataFrame({"rule": rule, "T_over_D": last["episode_length"] / last["hedge_delay"],
                        "hedge_delay": last["hedge_delay"], "episode_length": last["episode_length"],
                        "episodes": last["episodes"], "time_varying": last["time_varying"],
                        "prediction_kind": last["prediction_kind"], "disturbance": last["disturbance"],
                        "regret": regret, "hedge_delay_price": last["hedge_delay_price"],
                        "delay_share": last["hedge_delay_price"] / regret, "hedge_gaps": last["hedge_gaps"],
                        "gaps_share": last["hedge_gaps"] / regret})
    return out.reset_index()


def summary(table):
    """summary.csv: per rule, the distribution of its cost ratio over the instances (module docstring)."""
    measured = ratios(table)
    rows = []
    for rule in _RULES:
        one = measured[measured["controller"] == rule].set_index("instance")["cost_ratio"]
        long = causes(table, rule).set_index("instance")["T_over_D"] >= _LONG
        diverged = table[table["controller"] == rule].groupby("instance")["diverged"].any()
        rows.append({"rule": rule, "instances": len(one), "median": one.median(), "p90": one.quantile(0.9),
                     "worst": one.max(), "worst_instance": int(one.idxmax()),
                     **{f"within_{w:g}": float((one <= w).mean()) for w in _WITHIN},
                     "long_instances": int(long.sum()), "median_long": one[long.reindex(one.index)].median(),
                     "diverged_instances": int(diverged.sum()),
                     "diverged_candidate_episodes": int(table.loc[~table["controller"].isin(_RULES), "diverged"].sum())})
    return pd.DataFrame(rows)


def above(table):
    """above.csv: every instance where a rule costs more than _WITHIN[0] x the best candidate, with its cause."""
    measured = ratios(table)
    rows = []
    for rule in _RULES:
        mine = measured[measured["controller"] == rule].set_index("instance")[["cost_ratio", "regret_ratio", "best"]]
        cause = causes(table, rule).set_index("instance").join(mine)
        rows.append(cause[cause["cost_ratio"] > _WITHIN[0]].reset_index())
    out = pd.concat(rows, ignore_index=True)
    first = ["rule", "instance", "cost_ratio", "regret_ratio", "best"]
    return out[first + [c for c in out.columns if c not in first]]


def plug_ins(s):
    """What a Dask worker checks it can import: the first instance's system module and predictor."""
    experiment.plug_ins(instance_settings(s, s["INSTANCES"][0]))


def tables(s):
    """results.csv: no grid (an instance's controllers are those that run on it), never an empty key."""
    return {"results.csv": store.table_record(keys=("instance", "controller", "episode"))}


def main(argv=None):
    s = config.configure(globals(), argv, validate)
    started = store.now()
    chunks = {f"instance_{instance:06d}": instance for instance in s["INSTANCES"]}
    with parallel.connect(s, plug_ins) as cluster, sweeps.open_sweep(
            __file__, s, chunks, tables=tables(s),
            inputs=experiment.run_inputs(instance_settings(s, s["INSTANCES"][0]))) as sweep:
        cluster.run(sweep, compute, chunks, desc="instances", slow=True, bar=True)
        table = sweep.finish(derived={"summary.csv": summary, "above.csv": above})
    out = Path(s["OUT_DIR"])
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(pd.read_csv(out / "summary.csv").to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        shown = pd.read_csv(out / "above.csv")
        print(f"\n{len(shown)} (rule, instance) pairs above {_WITHIN[0]} x the best single online candidate"
              + (":" if len(shown) else ""))
        if len(shown):
            print(shown.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
