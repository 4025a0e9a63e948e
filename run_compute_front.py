"""Compute as a cost: regret and seconds per step of every horizon, their Pareto front, k* and k*_1%.

The paper asks which prediction horizon k to use, also for resource-constrained systems, where a
longer horizon costs compute. For the fixed horizons of HORIZONS on SYSTEM this measures both sides:

- **regret**: online MPC with every horizon for every entry of the predictor's batch (noise type
  and eps of NOISE_STRENGTHS; or a forecaster, ``--predictions=weather``) and every noise seed,
  solved by REGRET_BACKEND (the exact Riccati sweep where the system is unconstrained, else the
  batched interior point: the other backends solve the same window programs, to their solver's
  tolerance); its mean over the seeds, std, min and max;
- **seconds per step** of every backend of BACKENDS that runs on the system: the wall time of
  ``experiment.run_online`` (online MPC of the episodes, its solves and rollout) divided by the
  steps and by the episodes of the batch, on TIMING_SEEDS episodes at one error level (the first
  noise type at eps = TIMING_STRENGTH; the first entry of any other axis), best of up to REPEATS
  runs (fewer once the runs of a horizon have taken TIMING_SECONDS), measured with
  ``time.perf_counter``, the garbage collector off during a run (as ``timeit``), scipy's OpenBLAS in
  one thread (``mpc.one_blas_thread``), after one untimed warm-up run per backend in the process
  (imports, numba's compilation, CVXPY's first canonicalization). The predictions are made, and
  errors drawn on demand are drawn, before the clock starts; the evaluation is not timed. What is
  inside: "riccati" sweeps all T solves of the batch at once (its predictions are known up front:
  an amortised figure, not one window's latency); "batched" solves the windows of all episodes at a
  step together; "dpp" compiles its horizon's CVXPY problem once per run (in the time) and re-solves
  it; "cvxpy" builds every window anew.

From the two, per system, backend and error level (``metrics/compute_front.py``): the horizons on
the Pareto front of regret against seconds per step (no other horizon has both less regret and less
time), k* (the least regret) and k*_tol, the cheapest horizon within TOLERANCE (1%) of the least
regret.

    python run_compute_front.py
    python run_compute_front.py --system=ltv-constrained --out_dir=data/compute_front_constrained
    python run_compute_front.py --system=building --predictions=weather --seeds=200 --out_dir=data/compute_front_building
    python run_compute_front.py --noise_strengths=0.1 --horizons=5,20 --seeds=200,201 --backends=riccati --out_dir=/tmp/cf

Writes into OUT_DIR: results.csv (one row per backend, entry of the predictor's axes and horizon:
regret_mean, regret_std, regret_min, regret_max, n_seeds, n_diverged, seconds_per_step (wall),
cpu_seconds_per_step (the process's CPU time of the same runs, best of them: less moved by other work on a
shared machine; the front is the wall time's), timing_runs,
timing_episodes, and timing_regret_gap, the largest |regret| difference of the timed episodes from
REGRET_BACKEND's on the same predictions), k_star.csv (one row per backend and entry: k_star,
k_star_tol, the regret and seconds at each, the front's horizons; and k_star_tol, the seconds and the front of
the CPU seconds, columns ending in _cpu), settings.json. One chunk per
horizon, resumed as every sweep (a resumed run keeps the timings of the chunks already done).
``metrics.compute_front.load_seconds(OUT_DIR)`` reads the seconds as {(system, backend, horizon): s}.
Timings are the machine's and its load's: two runs give the same regrets, not the same seconds.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import dataclasses
import gc
import time
from pathlib import Path

import numpy as np
import pandas as pd

import experiment
import ltv_system
import mpc
import predictions
from harness import config, store, sweeps
from metrics import compute_front

# -----------------------------------------------------------------------------------------------
SYSTEM = "ltv"  # "ltv" (the paper's), "ltv-constrained" (--u_max), "building" (--predictions=weather), or another
# system of systems/ or one's own (its import path)
PREDICTIONS = "noise"  # "noise" (the truth plus NOISE_MODEL's errors), "weather" (the building's forecasters), ...:
# see run_ltv_with_param_noise.py
NOISE_TYPES = ("disturbance",)  # which data is predicted with error: see ltv_system.NOISE_TYPES
NOISE_MODEL = "iid"  # how errors depend on lookahead and time: see noise_models
NOISE_STRENGTHS = (0.001, 0.01, 0.1, 0.316, 1.0)  # eps: errors are eps * U(-1, 1)
HORIZONS = (1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 96, 100)  # the fixed horizons k compared, in steps
SEEDS = tuple(range(200, 220))  # noise seeds of the regret, one generator per episode
EPISODE_LENGTH = 100  # T, steps
SYSTEM_SEED = 100  # seed of the disturbance w of the true system
VARIANT = "published"  # "published", "paper-text" or "bounded": see ltv_system
TERMINAL_COST = "myopic"  # "myopic" (published), "zero", "dare" or "oracle": see mpc.terminal_values
BACKENDS = ()  # the backends timed; () for those that run on the system: riccati, dpp, cvxpy where it is
# unconstrained, batched, dpp where it is bounded
REGRET_BACKEND = ""  # the backend of the regret grid; "" for riccati where the system is unconstrained, else batched
TIMING_STRENGTH = 0.1  # eps of the timed episodes (the first noise type's; predictions other than "noise": unused)
TIMING_SEEDS = 1  # the timed episodes per horizon and backend: the first TIMING_SEEDS seeds of SEEDS
REPEATS = 5  # timed runs per horizon and backend (after one warm-up per backend): the best is kept
TIMING_SECONDS = 15.0  # no further repeat once a horizon's timed runs of a backend have taken this long
TOLERANCE = 0.01  # k*_tol is the cheapest horizon with regret <= (1 + TOLERANCE) x the least (k*_1%)
OUT_DIR = "data/compute_front"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
# -----------------------------------------------------------------------------------------------

TIMED = {"unconstrained": ("riccati", "dpp", "cvxpy"), "bounded": ("batched", "dpp")}  # BACKENDS = ()
_WARM = set()  # the backends warmed up in this process


def runs_riccati(s):
    """True if the riccati backend solves the settings' system (unconstrained LQ, its own checks passed)."""
    try:
        experiment.check_system(dict(s, BACKEND="riccati"))
    except config.ConfigError:
        return False
    return True


def timed_backends(s):
    """The backends timed: BACKENDS, or for () those of :data:`TIMED` that the system has."""
    if s["BACKENDS"]:
        return s["BACKENDS"]
    module = experiment.system_module(s)
    return tuple(b for b in TIMED["unconstrained" if runs_riccati(s) else "bounded"] if b in module.BACKENDS)


def regret_backend(s):
    """REGRET_BACKEND, or for "" riccati where it runs, else batched (else the system's first backend)."""
    if s["REGRET_BACKEND"]:
        return s["REGRET_BACKEND"]
    if runs_riccati(s):
        return "riccati"
    backends = experiment.system_module(s).BACKENDS
    return "batched" if "batched" in backends else backends[0]


def timing_settings(s):
    """The settings of the timed episodes: the first TIMING_SEEDS seeds and one entry of the predictor's batch
    (noise: the first noise type at TIMING_STRENGTH; any other axis its first value, where a setting of its
    name in the plural holds its values, e.g. FORECASTERS)."""
    timed = dict(s, SEEDS=s["SEEDS"][: s["TIMING_SEEDS"]])
    if s["PREDICTIONS"] == "noise":
        return dict(timed, NOISE_TYPES=s["NOISE_TYPES"][:1], NOISE_STRENGTHS=(s["TIMING_STRENGTH"],))
    for axis in experiment.prediction_axes(s):
        name = axis.upper() + "S"
        if isinstance(s.get(name), tuple) and s[name]:
            timed[name] = s[name][:1]
    return timed


def validate(s):
    experiment.check_shared(s)
    config.check_numbers("HORIZONS", s["HORIZONS"], 1, s["EPISODE_LENGTH"], integer=True)
    config.check_numbers("TIMING_SEEDS", s["TIMING_SEEDS"], 1, len(s["SEEDS"]), integer=True)
    config.check_numbers("TIMING_STRENGTH", s["TIMING_STRENGTH"], 0.0, experiment.MAX_NOISE_STRENGTH)
    config.check_numbers("REPEATS", s["REPEATS"], 1, 1000, integer=True)
    config.check_numbers("TIMING_SECONDS", s["TIMING_SECONDS"], 0.0, 1e6)
    config.check_numbers("TOLERANCE", s["TOLERANCE"], 0.0, 1e6)
    if s["BACKENDS"]:
        config.check_choices("BACKENDS", s["BACKENDS"], mpc.BACKENDS + ("ipopt",))
    if s["REGRET_BACKEND"]:
        config.check_choices("REGRET_BACKEND", s["REGRET_BACKEND"], mpc.BACKENDS + ("ipopt",))
    try:
        experiment.check_system(dict(s, BACKEND=regret_backend(s)))
    except config.ConfigError as error:
        raise config.ConfigError(f"REGRET_BACKEND: {error}" if s["REGRET_BACKEND"] else str(error)) from None
    backends = timed_backends(s)
    if not backends:
        raise config.ConfigError(f"BACKENDS: none of {', '.join(TIMED['bounded'])} runs on SYSTEM {s['SYSTEM']!r}; "
                                 "name its backends with --backends=...")
    for backend in backends:
        try:
            experiment.check_system(dict(s, BACKEND=backend))
        except config.ConfigError as error:
            raise config.ConfigError(f"BACKENDS: {error}") from None
    width = experiment.error_width(dict(s, BACKEND=regret_backend(s)), s["SEEDS"])
    experiment.check_budget(s, lambda s: estimate(s, width), [("EPISODE_LENGTH", "steps", False),
                                                               ("SEEDS", "seeds", True)], globals())
    experiment.check_predictor(dict(s, BACKEND=regret_backend(s)), s["EPISODE_LENGTH"], s["HORIZONS"], "SEEDS")


def estimate(s, width):
    """``(peak bytes, seconds)``: the regret grid of every horizon, then each backend's timed runs
    (a warm-up and REPEATS runs, at most about TIMING_SECONDS each horizon)."""
    T, regret = s["EPISODE_LENGTH"], dict(s, BACKEND=regret_backend(s))
    chunks = [experiment.chunk_estimate(regret, T, k, s["SEEDS"], width) for k in s["HORIZONS"]]
    timed, seeds = timing_settings(s), s["SEEDS"][: s["TIMING_SEEDS"]]
    for backend in timed_backends(s):
        for k in s["HORIZONS"]:
            nbytes, seconds = experiment.chunk_estimate(dict(timed, BACKEND=backend), T, k, seeds, width)
            chunks.append((nbytes, min(s["REPEATS"] * seconds, s["TIMING_SECONDS"] + seconds)))
    return experiment.sweep_estimate(chunks, 0)


def drawn_now(made):
    """``made`` (predictions) with errors drawn on demand drawn into an array, so that timing leaves drawing out
    (the same numbers: the unit errors at every entry, zero outside the drawn columns)."""
    if isinstance(made, predictions.NonlinearPredictions):
        return dataclasses.replace(made, linear=drawn_now(made.linear))
    if made.errors is None or isinstance(made.errors, np.ndarray):
        return made
    columns = made.errors.columns
    errors = np.zeros(made.batch_shape + (made.T, made.k, made.layout.size))
    errors[..., columns] = made.errors.solves(0, made.T)
    return ltv_system.Predictions(made.base, made.k, made.layout, errors, made.scale)


def timed_run(s, system, made):
    """``(best wall seconds, best CPU seconds, runs, rollout)`` of online MPC of ``made`` with BACKEND s["BACKEND"]
    (module docstring; the CPU seconds are this process's, ``time.process_time``)."""
    times, cpu, rollout = [], [], None
    with mpc.one_blas_thread():
        if s["BACKEND"] not in _WARM:
            experiment.run_online(s, system, made, False)
            _WARM.add(s["BACKEND"])
        for _ in range(s["REPEATS"]):
            gc.collect()
            gc.disable()
            try:
                started, started_cpu = time.perf_counter(), time.process_time()
                rollout = experiment.run_online(s, system, made, False)
                times.append(time.perf_counter() - started)
                cpu.append(time.process_time() - started_cpu)
            finally:
                gc.enable()
            if sum(times) >= s["TIMING_SECONDS"]:
                break
    return min(times), min(cpu), len(times), rollout


def horizon_chunk(s, k):
    """The rows of horizon ``k``: every timed backend x every entry of the predictor's batch."""
    T, reference = s["EPISODE_LENGTH"], dict(s, BACKEND=regret_backend(s))
    system, opt = experiment.system_and_opt(reference, T)
    axes = experiment.prediction_axes(s)
    grid = mpc.evaluate(system, opt, experiment.run_online(reference, system, experiment.predict(reference, system, k,
                                                                                              s["SEEDS"]), False))
    episodes = store.grid_table({"regret": grid["regret"], "diverged": grid["diverged"]}, **axes, seed=s["SEEDS"])
    by = episodes.groupby(list(axes), sort=False)
    regret = pd.DataFrame({"regret_mean": by["regret"].mean(), "regret_std": by["regret"].std(ddof=0),
                           "regret_min": by["regret"].min(), "regret_max": by["regret"].max(),
                           "n_seeds": by["regret"].size(), "n_diverged": by["diverged"].sum().astype(int)}).reset_index()
    timed = timing_settings(s)
    seeds = timed["SEEDS"]
    made = drawn_now(experiment.predict(timed, system, k, seeds))
    references = mpc.evaluate(system, opt, experiment.run_online(dict(timed, BACKEND=reference["BACKEND"]), system,
                                                                 made, False))["regret"]
    tables = []
    for backend in timed_backends(s):
        seconds, cpu, runs, rollout = timed_run(dict(timed, BACKEND=backend), system, made)
        gap = np.abs(mpc.evaluate(system, opt, rollout)["regret"] - references)
        table = regret.copy()
        table.insert(0, "backend", backend)
        table.insert(0, "system", s["SYSTEM"])
        table.insert(2 + len(axes), "horizon", k)
        tables.append(store.add_columns(
            table, seconds_per_step=seconds / (T * int(np.prod(made_batch(made)))),
            cpu_seconds_per_step=cpu / (T * int(np.prod(made_batch(made)))), timing_runs=runs,
            timing_episodes=int(np.prod(made_batch(made))), timing_regret_gap=float(np.nanmax(gap)),
            regret_backend=reference["BACKEND"], episode_length=T, **experiment.system_columns(s),
            system_seed=s["SYSTEM_SEED"], variant=s["VARIANT"], terminal_cost=s["TERMINAL_COST"]))
    return store.concat(tables)


def made_batch(made):
    """The batch shape of predictions (linear or nonlinear)."""
    return getattr(made, "linear", made).batch_shape


def tables(s):
    """The row grids: results.csv one row per backend, entry of the predictor's axes and horizon; k_star.csv per
    backend and entry."""
    axes = experiment.prediction_axes(s)
    backends = timed_backends(s)
    return {"results.csv": store.table_record({"backend": backends, **axes, "horizon": s["HORIZONS"]}),
            "k_star.csv": store.table_record({"backend": backends, **axes})}


def main(argv=None):
    s = config.configure(globals(), argv, validate, experiment.system_defaults, experiment.plug_in_parameters)
    started = store.now()
    print(f"timed: {', '.join(timed_backends(s))}; regret by {regret_backend(s)}")
    chunks = {f"horizon_{k:04d}": k for k in s["HORIZONS"]}
    axes = tuple(experiment.prediction_axes(s))
    with sweeps.open_sweep(__file__, s, chunks, extra=("k_star.csv",), tables=tables(s),
                           inputs=experiment.run_inputs(s)) as sweep:
        for key in sweep.pending():
            print(f"horizon {chunks[key]}", flush=True)
            sweep.save(key, horizon_chunk(s, chunks[key]))
        table = sweep.finish(derived={"k_star.csv": lambda finished: compute_front.with_cpu(finished, axes,
                                                                                          s["TOLERANCE"])})
    best = pd.read_csv(Path(s["OUT_DIR"]) / "k_star.csv")
    print(best[["backend", *axes, "k_star", "k_star_tol", "seconds_at_k_star", "seconds_at_k_star_tol",
                "front"]].to_string(index=False))
    if sweep.complete:
        print(sweeps.summary(sweep, table, started))
    else:
        diverged = int(table.drop_duplicates(["horizon", *axes])["n_diverged"].sum())
        print(f"{len(table)} rows, {diverged} diverged episodes of the regret grid, "
              f"{(store.now() - started).total_seconds():.2f} s wall -> {s['OUT_DIR']}/")


if __name__ == "__main__":
    main()
