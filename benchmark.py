"""Speed of the batched Riccati backend against the CVXPY backend, measured in one run.

1. The default 800-episode grid of run_ltv_with_param_noise.py, end to end (system, OPT, all
   solves, metrics, results files), best wall time of REPEATS runs; and the same with
   ``mpc.ENTRY_PATH_2X2`` off, the general n-dimensional recursion instead of the 2x2 entries.
2. CVXPY on a sample of the same episodes: one episode per horizon of the grid (noise settings
   alternating, eps = 0.1, seed 200). Its time per episode at each horizon, times the number of
   grid episodes with that horizon, estimates the CVXPY time of the whole grid. The sampled
   episodes are also solved by the Riccati backend and their applied inputs compared.
3. The constrained system (|u| <= CONSTRAINED_U_MAX): solves per second of the DPP-compiled
   backend against the same problem built anew at every solve (the published code's approach),
   one episode each at every horizon of CONSTRAINED_HORIZONS, and their largest input difference.
   The batched backend (``qp_batched``: the windows of all episodes at a time step solved at once)
   against DPP on the same episodes: every noise setting and strength of the grid with the noise
   seeds BATCHED_SEEDS, at every horizon of CONSTRAINED_HORIZONS; solves per second of each, their
   ratio and largest input difference (DPP at Clarabel's default tolerance, which is off by up to
   ~1e-4 in the inputs of windows whose predicted R is clipped to 1e-6; tests/test_batched.py
   compares the two at tight tolerance). With BATCHED_GRID, the default constrained grid
   (``--system=ltv-constrained --backend=batched``) end to end for every WORKERS of
   BATCHED_GRID_WORKERS, beside the DPP time of that grid estimated from the DPP rates (the rate
   of the nearest sampled horizon for the others; on one core); with BATCHED_CURVE, the default
   curve study of the system (``run_ltv_dynamic_regret_curve_analysis.py``, T = 20..200, k = T/10,
   T/2, T) end to end too.
4. The nonlinear backend (CasADi + IPOPT, one program per horizon re-solved with warm starts):
   solves per second on the nonlinear system (GAMMA = NONLINEAR_GAMMA) and on the pendulum, with
   the same bound, one episode each at every horizon of CONSTRAINED_HORIZONS. The batched backend
   against IPOPT on both, as against DPP in 3 (same episodes, rates, ratio, input difference, and
   with BATCHED_GRID the default grid end to end beside the estimated IPOPT grid, with
   BATCHED_CURVE the default curve study). IPOPT runs at
   its tolerance 1e-10, whose inputs are off by up to 1.5e-5 from those at 1e-13 on the pendulum
   at k = 50, where the batched backend's are within 3e-6.
5. With NN_RUN, the default run of run_ltv_with_nn_predictions.py end to end (50,000 training
   steps, 14 checkpoints, 10 horizons), once.
6. With THREAD_RUN, training steps per second of that network for every torch thread count of
   THREAD_COUNTS, alone and beside a busy process (a Python busy loop started here and stopped
   after): torch's intra-op threads spin against another process on a shared core. The training
   errors of every thread count are compared with the first's (they should be identical).
7. A long episode in bounded memory: run_ltv_dynamic_regret_curve_analysis.py with k = T =
   LONG_EPISODE_LENGTH, disturbance errors, eps = 0.1, for LONG_SEEDS noise seeds, in a child
   process: its wall time and peak resident memory, beside the memory that holding every solve's
   window data at once (``[episodes, T, k, 20]`` floats, the code before solves were taken in
   blocks) would need.
8. With PARALLEL_RUN, a DPP sweep on Dask workers: run_ltv_with_param_noise.py on the constrained
   system (|u| <= CONSTRAINED_U_MAX, both noise settings, eps = 0.1, the horizons PARALLEL_HORIZONS
   and noise seeds PARALLEL_SEEDS), end to end with WORKERS = 1 and with WORKERS =
   PARALLEL_WORKERS (a local cluster, its start included); the ratio of the wall times, and
   whether the two wrote the same bytes.
9. With ADAPTIVE_LENGTH, the controllers of run_adaptive_horizon.py on its benchmark (the double
   integrator, cumulative errors, eps = 0.025, seed 0) at T = ADAPTIVE_LENGTH: the script end to
   end with every controller (data, predictions, OPT, results files), beside one fixed-horizon run
   (horizon 3 on the same episode: its closed loop alone), and each controller's own time on an
   episode whose fixed-horizon runs are done (they are shared: BAPS, GAPS and best-fixed use them),
   and hedge's own time over those runs (its learner and closed loop, the candidates' runs excluded).
10. With STUDY_RUN, the studies that issue #24 made faster, before and after it, alternating, in
   this process, on the same inputs: the default DARE curves (``--terminal_cost=dare``) with scipy's
   OpenBLAS in its own threads (before) and in one (``mpc.one_blas_thread``), beside the myopic
   curves (unchanged); the best-horizon map at T = BEST_HORIZON_LENGTH with each Riccati sweep in
   one block of all solves (before) and in blocks of ``ltv_system.SWEEP_PAIRS`` episode-solves; the
   U_MAX study with DPP (before, here in this process) and with the batched backend. Best wall
   time of STUDY_REPEATS runs of each, the ratio, and whether the files are the same bytes (for
   U_MAX: the largest regret difference, DPP's tolerance).

    python benchmark.py
    python benchmark.py --cvxpy_horizons=10,50 --repeats=1
    python benchmark.py --nn_run=False --thread_run=False --long_episode_length=0   # without 5-7
    python benchmark.py --adaptive_length=10000   # the adaptive controllers at T = 10^4
    python benchmark.py --repeats=1 --cvxpy_horizons=10 --constrained_horizons=10 --batched_grid=False \
        --batched_curve=False --nn_run=False --thread_run=False --long_episode_length=0 --parallel_run=False \
        --adaptive_length=0 --study_repeats=3   # mostly section 10

Writes OUT_DIR/results.csv (one row per measurement: its name with its unit, the episodes it covers,
its value; times in seconds) and settings.json; prints the summary.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import contextlib
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pandas as pd

import experiment
from harness import config, store
import ltv_system
from predictions import noise_models
import mpc
import run_ltv_dynamic_regret_curve_analysis as curve
import run_ltv_with_param_noise as grid

# -----------------------------------------------------------------------------------------------
REPEATS = 3  # end-to-end runs of the Riccati grid; the best wall time is reported
CVXPY_HORIZONS = grid.HORIZONS  # horizons at which one CVXPY episode is timed
CVXPY_NOISE_STRENGTH = 0.1  # eps of the sampled CVXPY episodes
CONSTRAINED_HORIZONS = (10, 50)  # horizons of the timed constrained episodes
CONSTRAINED_U_MAX = 0.5  # input bound of the constrained, nonlinear and pendulum episodes
BATCHED_SEEDS = (200,)  # noise seeds of the episodes solved by both the batched and the DPP backend
BATCHED_GRID = True  # also time the default constrained, nonlinear and pendulum grids with the batched backend
BATCHED_GRID_WORKERS = (0,)  # WORKERS of those grid runs (0: the default, one Dask worker per core; 1: in process)
BATCHED_CURVE = True  # also time the default curve studies of those systems with the batched backend
NONLINEAR_GAMMA = 0.5  # strength of the nonlinearity of the timed nonlinear episodes
NN_RUN = True  # also time the default network experiment (about a minute and a half)
THREAD_RUN = True  # also time network training for every thread count of THREAD_COUNTS (up to 2 minutes)
THREAD_COUNTS = (1, 2, 0)  # torch intra-op thread counts timed (0: torch's default, one per core)
THREAD_STEPS = 1000  # Adam updates timed for each thread count, alone and beside a busy process
LONG_EPISODE_LENGTH = 3200  # T = k of the long episodes timed in bounded memory (0: skip them)
LONG_SEEDS = 10  # number of long episodes (noise seeds 200, 201, ...)
PARALLEL_RUN = True  # also time a DPP sweep in one process and on PARALLEL_WORKERS Dask workers (2-3 minutes)
PARALLEL_WORKERS = 2  # worker processes of the local cluster of that sweep
PARALLEL_HORIZONS = (10, 20, 30, 40, 50, 60, 70, 80)  # its horizons k, one chunk (a task) each
PARALLEL_SEEDS = (200, 201, 202, 203, 204)  # its noise seeds: 10 episodes, 1000 solves a chunk
ADAPTIVE_LENGTH = 1_000_000  # T of the timed adaptive-horizon benchmark (0: skip it; about a minute)
STUDY_RUN = True  # also time the studies of issue #24 before and after it (section 10; a few minutes)
STUDY_REPEATS = 1  # runs of each, before and after alternating; the best wall time is reported
BEST_HORIZON_LENGTH = 50  # T of the timed best-horizon maps (k = 1..T; make figures runs T = 100, 8x the work)
OUT_DIR = "data/benchmark"  # output folder
# -----------------------------------------------------------------------------------------------


def validate(s):
    config.check_numbers("REPEATS", s["REPEATS"], 1, integer=True)
    config.check_numbers("CVXPY_HORIZONS", s["CVXPY_HORIZONS"], 1, grid.EPISODE_LENGTH, integer=True)
    config.check_numbers("CVXPY_NOISE_STRENGTH", s["CVXPY_NOISE_STRENGTH"], 0.0)
    config.check_numbers("CONSTRAINED_HORIZONS", s["CONSTRAINED_HORIZONS"], 1, grid.EPISODE_LENGTH, integer=True)
    config.check_numbers("CONSTRAINED_U_MAX", s["CONSTRAINED_U_MAX"], 1e-9)
    config.check_numbers("BATCHED_SEEDS", s["BATCHED_SEEDS"], 0, integer=True)
    config.check_numbers("BATCHED_GRID_WORKERS", s["BATCHED_GRID_WORKERS"], 0, integer=True)
    config.check_numbers("NONLINEAR_GAMMA", s["NONLINEAR_GAMMA"], -math.inf)
    config.check_numbers("THREAD_COUNTS", s["THREAD_COUNTS"], 0, integer=True)
    config.check_numbers("THREAD_STEPS", s["THREAD_STEPS"], 1, 10**6, integer=True)
    config.check_numbers("LONG_EPISODE_LENGTH", s["LONG_EPISODE_LENGTH"], 0, integer=True)
    config.check_numbers("LONG_SEEDS", s["LONG_SEEDS"], 1, integer=True)
    config.check_numbers("PARALLEL_WORKERS", s["PARALLEL_WORKERS"], 2, integer=True)
    config.check_numbers("PARALLEL_HORIZONS", s["PARALLEL_HORIZONS"], 1, grid.EPISODE_LENGTH, integer=True)
    config.check_numbers("PARALLEL_SEEDS", s["PARALLEL_SEEDS"], 0, integer=True)
    config.check_numbers("ADAPTIVE_LENGTH", s["ADAPTIVE_LENGTH"], 0, integer=True)
    config.check_numbers("STUDY_REPEATS", s["STUDY_REPEATS"], 1, integer=True)
    config.check_numbers("BEST_HORIZON_LENGTH", s["BEST_HORIZON_LENGTH"], 1, integer=True)


def training_rates(s):
    """Rows of training steps per second of the network experiment's default network for every
    thread count of THREAD_COUNTS, alone and beside a busy process; the largest difference of the
    training errors from those of the first thread count."""
    import torch  # only when asked

    import nn_prediction
    import run_ltv_with_nn_predictions as nn

    system = ltv_system.make_system(nn.EPISODE_LENGTH, nn.SYSTEM_SEED, nn.VARIANT)
    targets = ltv_system.packed_data(system)
    default = torch.get_num_threads()
    rows, errors = [], []
    for where in ("alone", "beside a busy process"):
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if where != "alone" else None
        try:
            for n in s["THREAD_COUNTS"]:
                threads = n or default
                with nn_prediction.torch_threads(threads):
                    list(nn_prediction.train(nn_prediction.make_network(nn.HIDDEN), targets, nn.LEARNING_RATE, (50,)))
                    network = nn_prediction.make_network(nn.HIDDEN, nn.TORCH_SEED)  # the warm-up above is not timed
                    t0 = time.perf_counter()
                    *_, (_, _, mse, _) = nn_prediction.train(network, targets, nn.LEARNING_RATE, (s["THREAD_STEPS"],))
                    rate = s["THREAD_STEPS"] / (time.perf_counter() - t0)
                errors.append(mse)
                name = f"{threads} torch thread(s){' (default)' if not n else ''}, {where}"
                rows.append({"measurement": f"training steps per second, {name}", "value": rate})
                print(f"training, {name}: {rate:.0f} steps/s")
        finally:
            if busy is not None:
                busy.terminate()
                busy.wait()
    difference = max(float(np.abs(mse - errors[0]).max()) for mse in errors)
    rows.append({"measurement": "training, max |mse difference| across thread counts", "value": difference})
    print(f"training errors across thread counts: largest difference {difference:.1e}")
    return rows


def long_episodes(T, n_seeds):
    """Wall time [s] and peak resident memory [bytes] of the curve script with k = T, in a child."""
    with tempfile.TemporaryDirectory() as tmp:
        seeds = ",".join(str(200 + i) for i in range(n_seeds))
        t0 = time.perf_counter()
        child = subprocess.Popen([sys.executable, "run_ltv_dynamic_regret_curve_analysis.py", "--noise_types=disturbance",
                                  "--noise_strengths=0.1", "--horizon_ratios=1.0", f"--episode_lengths={T}",
                                  f"--noise_seeds={seeds}", f"--out_dir={tmp}"], stdout=subprocess.DEVNULL)
        _, status, usage = os.wait4(child.pid, 0)
        seconds = time.perf_counter() - t0
    if status != 0:
        raise RuntimeError(f"the long-episode run failed (wait status {status})")
    return seconds, usage.ru_maxrss * 1024  # ru_maxrss is in KiB on Linux


def _batched_run(script, name, s, workers):
    """Wall time [s] of a run script's default sweep of SYSTEM ``name`` with the batched backend, end to end."""
    with tempfile.TemporaryDirectory() as tmp:
        values = {"U_MAX": s["CONSTRAINED_U_MAX"], "GAMMA": s["NONLINEAR_GAMMA"]}  # of the systems that have them
        own = experiment.plug_in_parameters({"SYSTEM": name})[0]
        t0 = time.perf_counter()
        script.main([f"--system={name}", "--backend=batched", *(f"--{k.lower()}={v}" for k, v in values.items() if k in own),
                     f"--workers={workers}", f"--out_dir={tmp}"])
        return time.perf_counter() - t0


def batched_against(s, name):
    """Rows of the batched backend against the current solver of SYSTEM ``name`` on the same episodes
    (sections 3 and 4): its rates, their ratio and largest input difference at every horizon of
    CONSTRAINED_HORIZONS; with BATCHED_GRID, the estimated grid time of the reference and the
    batched grid end to end."""
    reference = {"ltv-constrained": "dpp", "nonlinear": "ipopt", "pendulum": "ipopt"}[name]  # the current solver
    settings = {"SYSTEM": name, "GAMMA": s["NONLINEAR_GAMMA"], "U_MAX": s["CONSTRAINED_U_MAX"], "X_MAX": math.inf,
                "NOISE_TYPES": grid.NOISE_TYPES, "NOISE_STRENGTHS": grid.NOISE_STRENGTHS, "SEEDS": s["BATCHED_SEEDS"],
                "SYSTEM_SEED": grid.SYSTEM_SEED, "VARIANT": grid.VARIANT, "TERMINAL_COST": "myopic"}
    system = experiment.make_system(settings, grid.EPISODE_LENGTH)
    rows, reference_rates = [], {}
    n_episodes = len(grid.NOISE_TYPES) * len(grid.NOISE_STRENGTHS) * len(s["BATCHED_SEEDS"])
    for k in s["CONSTRAINED_HORIZONS"]:
        predictions = experiment.predict(settings, system, k, settings["SEEDS"])
        inputs, rates, counts = {}, {}, {}
        for backend in ("batched", reference):
            t0 = time.perf_counter()
            rollout = experiment.run_online({**settings, "BACKEND": backend}, system, predictions, False)
            rates[backend] = n_episodes * system.T / (time.perf_counter() - t0)
            inputs[backend] = rollout.u
            counts[backend] = int(rollout.failed_solves.sum()), int(rollout.inaccurate_solves.sum())
            rows.append({"measurement": f"{name} {backend} solves per second, {n_episodes} episodes at once, k = {k}",
                         "episodes": n_episodes, "value": rates[backend]})
        reference_rates[k] = rates[reference]
        ratio = rates["batched"] / rates[reference]
        difference = float(np.abs(inputs["batched"] - inputs[reference]).max())
        rows += [{"measurement": f"{name} speed-up (batched / {reference}), k = {k}", "episodes": n_episodes,
                  "value": ratio},
                 {"measurement": f"{name} max |u_batched - u_{reference}|, k = {k}", "episodes": n_episodes,
                  "value": difference}]
        print(f"{name}, batched against {reference} on {n_episodes} episodes, k = {k:3d}: {rates['batched']:.0f} "
              f"against {rates[reference]:.0f} solves/s, {ratio:.1f}x; max |du| = {difference:.1e}; failed/inaccurate "
              f"solves batched {counts['batched']}, {reference} {counts[reference]}")
    if s["BATCHED_GRID"]:
        sampled = sorted(reference_rates)
        nearest = [reference_rates[min(sampled, key=lambda h: abs(h - k))] for k in grid.HORIZONS]
        grid_episodes = len(grid.NOISE_TYPES) * len(grid.NOISE_STRENGTHS) * len(grid.SEEDS)
        estimate = float(sum(grid_episodes * grid.EPISODE_LENGTH / rate for rate in nearest))
        rows.append({"measurement": f"{name} {reference} grid, estimated from the {reference} rates, one core [s]",
                     "episodes": grid_episodes * len(grid.HORIZONS), "value": estimate})
        print(f"{name} {reference} grid: estimated at {estimate:.0f} s on one core")
        for workers in s["BATCHED_GRID_WORKERS"]:
            seconds = _batched_run(grid, name, s, workers)
            rows += [{"measurement": f"{name} batched grid, WORKERS = {workers}, end to end [s]",
                      "episodes": grid_episodes * len(grid.HORIZONS), "value": seconds},
                     {"measurement": f"{name} speed-up (estimated {reference} grid / batched grid, "
                                     f"WORKERS = {workers})", "value": estimate / seconds}]
            print(f"{name} batched grid, WORKERS = {workers}: {seconds:.1f} s end to end, "
                  f"{estimate / seconds:.0f}x the estimated {reference} grid")
    if s["BATCHED_CURVE"]:
        for workers in s["BATCHED_GRID_WORKERS"]:
            seconds = _batched_run(curve, name, s, workers)
            episodes = len(curve.NOISE_TYPES) * len(curve.NOISE_STRENGTHS) * len(curve.NOISE_SEEDS) * len(
                curve.EPISODE_LENGTHS) * len(curve.HORIZON_RATIOS)
            rows.append({"measurement": f"{name} batched curve study, WORKERS = {workers}, end to end [s]",
                         "episodes": episodes, "value": seconds})
            print(f"{name} batched curve study, WORKERS = {workers}: {seconds:.1f} s end to end")
    return rows


def parallel_sweep(s):
    """Rows of the wall times of a DPP sweep with WORKERS = 1 and PARALLEL_WORKERS, their ratio and
    whether both wrote the same results.csv and trajectories.npz."""
    args = ["--system=ltv-constrained", "--backend=dpp", f"--u_max={s['CONSTRAINED_U_MAX']}",
            f"--noise_strengths={s['CVXPY_NOISE_STRENGTH']}", f"--horizons={','.join(map(str, s['PARALLEL_HORIZONS']))}",
            f"--seeds={','.join(map(str, s['PARALLEL_SEEDS']))}"]
    n_episodes = len(grid.NOISE_TYPES) * len(s["PARALLEL_SEEDS"]) * len(s["PARALLEL_HORIZONS"])
    seconds, files = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, s["PARALLEL_WORKERS"]):
            t0 = time.perf_counter()
            grid.main(args + [f"--workers={workers}", f"--out_dir={tmp}/{workers}"])
            seconds[workers] = time.perf_counter() - t0
            files[workers] = [store.file_digest(f"{tmp}/{workers}/{name}") for name in ("results.csv", "trajectories.npz")]
    n = s["PARALLEL_WORKERS"]
    ratio = seconds[1] / seconds[n]
    same = files[1] == files[n]
    print(f"dpp sweep ({n_episodes} episodes): {seconds[1]:.1f} s in one process, {seconds[n]:.1f} s on {n} workers: "
          f"{ratio:.2f}x; {'the same' if same else 'DIFFERENT'} bytes")
    return [{"measurement": "dpp sweep, 1 process, end to end [s]", "episodes": n_episodes, "value": seconds[1]},
            {"measurement": f"dpp sweep, {n} Dask workers, end to end [s]", "episodes": n_episodes, "value": seconds[n]},
            {"measurement": f"speed-up ({n} Dask workers / 1 process)", "value": ratio},
            {"measurement": f"dpp sweep, {n} Dask workers, same bytes as 1 process (1 = yes)", "value": float(same)}]


def adaptive_controllers(T):
    """Rows of the adaptive-horizon benchmark at T: the script end to end, one fixed horizon, each controller."""
    from controllers import adaptive_hedge, hedge, own, plant, published
    from predictions import noise_models
    import run_adaptive_horizon
    from systems import double_integrator

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_adaptive_horizon.main([f"--episode_length={T}", f"--out_dir={tmp}"])
        script = time.perf_counter() - t0
    system = double_integrator.make_system({"SYSTEM_SEED": 0}, T)
    K = max(run_adaptive_horizon.HORIZONS)
    draws = noise_models.draws("cumulative", system, K, ("disturbance",), (0,))
    episode = plant.Episode(plant.Plant.of(system), system.w, plant.predicted_disturbances(system, draws, 0.025))
    t0 = time.perf_counter()
    episode.fixed_run(3)
    fixed = time.perf_counter() - t0
    for k in run_adaptive_horizon.HORIZONS:
        episode.fixed_run(k)
    statistics = (double_integrator.disturbance_covariance({}),
                  0.025 ** 2 * noise_models.Cumulative.error_covariance(K, system.w.shape[1]))
    alone = {"baps": published.Baps, "gaps": published.Gaps, "self-tuning-lambda": published.SelfTuningLambda,
             "oracle-statistics": own.OracleStatistics, "plugin-horizon": own.PluginHorizon,
             "least-squares": own.LeastSquares}  # the controllers of the plant, each with its mathematics
    rows = [{"measurement": f"adaptive benchmark T = {T}, every controller, end to end [s]", "episodes": 1,
             "value": script},
            {"measurement": f"adaptive benchmark T = {T}, one fixed-horizon run (k = 3) [s]", "episodes": 1,
             "value": fixed},
            {"measurement": f"adaptive benchmark T = {T}, every controller / one fixed-horizon run",
             "value": script / fixed}]
    print(f"adaptive benchmark, T = {T}: every controller end to end {script:.1f} s; one fixed horizon {fixed:.2f} s")
    outcomes = {}
    for name, controller in alone.items():
        t0 = time.perf_counter()
        outcomes[name] = controller(K, {"covariance": statistics}).run(episode)
        seconds = time.perf_counter() - t0
        rows.append({"measurement": f"adaptive benchmark T = {T}, {name} alone [s]", "episodes": 1, "value": seconds})
        print(f"  {name}: {seconds:.2f} s")
    # hedge's own overhead: its learner and closed loop over the candidates' runs above (not the candidates')
    f = np.stack([episode.fixed_run(k)[2] for k in run_adaptive_horizon.HORIZONS]
                 + [hedge.plant_feedforward(episode, outcomes[name]) for name in alone if name != "oracle-statistics"])
    t0 = time.perf_counter()
    hedge.hedge_plant(episode, f, np.zeros(len(f) + hedge.STATE))
    seconds = time.perf_counter() - t0
    rows.append({"measurement": f"adaptive benchmark T = {T}, hedge over {len(f)} candidates' runs, its own [s]",
                 "episodes": 1, "value": seconds})
    print(f"  hedge over the {len(f)} candidates' runs (its own overhead): {seconds:.2f} s")
    t0 = time.perf_counter()
    adaptive_hedge.run_plant(episode, f, adaptive_hedge.Learner(1, len(f)))
    seconds = time.perf_counter() - t0
    rows.append({"measurement": f"adaptive benchmark T = {T}, adaptive-hedge over {len(f)} candidates' runs, its own [s]",
                 "episodes": 1, "value": seconds})
    print(f"  adaptive-hedge over the same runs (its own overhead): {seconds:.2f} s")
    return rows


def _digests(folder):
    """The digests of a study's files but settings.json, by name."""
    return {p.name: store.file_digest(p) for p in sorted(Path(folder).iterdir()) if p.is_file() and p.name != "settings.json"}


def studies_before_after(s):
    """Rows of section 10: each study that issue #24 made faster, before and after it, alternating."""
    import run_best_horizon
    import run_regret_vs_system

    def scipy_threads():  # before: the DARE loop in scipy's own OpenBLAS threads
        return mock.patch.object(mpc, "one_blas_thread", contextlib.nullcontext)

    def one_block():  # before: each Riccati sweep over all solves of the (drawn) block at once
        return mock.patch.object(ltv_system, "SWEEP_PAIRS", None)

    def dpp():  # before: the U_MAX sweep with DPP
        return mock.patch.dict(run_regret_vs_system.SYSTEMS, {"U_MAX": ("ltv-constrained", "dpp")})

    studies = [("DARE curves", curve, ["--terminal_cost=dare"], scipy_threads),
               ("myopic curves (unchanged)", curve, [], contextlib.nullcontext),
               (f"best-horizon map, T = {s['BEST_HORIZON_LENGTH']}", run_best_horizon,
                [f"--episode_lengths={s['BEST_HORIZON_LENGTH']}"], one_block),
               ("U_MAX study", run_regret_vs_system, ["--workers=1"], dpp)]
    rows = []
    for name, script, args, before in studies:
        seconds = {"before": [], "after": []}
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(s["STUDY_REPEATS"]):
                for when in ("before", "after"):
                    with before() if when == "before" else contextlib.nullcontext():
                        t0 = time.perf_counter()
                        script.main(args + [f"--out_dir={tmp}/{when}_{i}"])
                        seconds[when].append(time.perf_counter() - t0)
            if script is run_regret_vs_system:
                tables = [pd.read_csv(f"{tmp}/{when}_0/results.csv") for when in ("before", "after")]
                difference = float((tables[0]["regret"] - tables[1]["regret"]).abs().max())
                same = f"max |regret difference| {difference:.1e}"
                rows.append({"measurement": f"{name}, max |regret after - regret before|", "value": difference})
            else:
                identical = _digests(f"{tmp}/before_0") == _digests(f"{tmp}/after_0")
                same = "the same bytes" if identical else "DIFFERENT bytes"
                rows.append({"measurement": f"{name}, same bytes before and after (1 = yes)", "value": float(identical)})
        best = {when: min(times) for when, times in seconds.items()}
        rows += [{"measurement": f"{name}, before issue #24 (best of {s['STUDY_REPEATS']}) [s]", "value": best["before"]},
                 {"measurement": f"{name}, after issue #24 (best of {s['STUDY_REPEATS']}) [s]", "value": best["after"]},
                 {"measurement": f"{name}, speed-up (before / after)", "value": best["before"] / best["after"]}]
        print(f"{name}: {best['before']:.1f} s before, {best['after']:.1f} s after "
              f"({best['before'] / best['after']:.1f}x; best of {s['STUDY_REPEATS']}); {same}")
    return rows


def main(argv=None):
    s = config.configure(globals(), argv, validate)
    started = store.now()
    riccati, general = [], []
    for _ in range(s["REPEATS"]):
        for entry_path, times in ((True, riccati), (False, general)):  # the 2x2 entry path, then the general one
            mpc.ENTRY_PATH_2X2 = entry_path
            with tempfile.TemporaryDirectory() as tmp:  # a new folder each time: nothing to resume
                t0 = time.perf_counter()
                grid.main([f"--out_dir={tmp}"])
                times.append(time.perf_counter() - t0)
    mpc.ENTRY_PATH_2X2 = True
    n_episodes = len(grid.NOISE_TYPES) * len(grid.NOISE_STRENGTHS) * len(grid.SEEDS)
    system = ltv_system.make_system(grid.EPISODE_LENGTH, grid.SYSTEM_SEED, grid.VARIANT)
    rows, max_du = [], 0.0
    for i, k in enumerate(s["CVXPY_HORIZONS"]):
        noise_type = grid.NOISE_TYPES[i % len(grid.NOISE_TYPES)]
        predictions = noise_models.noisy_predictions(system, k, (noise_type,), (s["CVXPY_NOISE_STRENGTH"],),
                                                   (grid.SEEDS[0],))
        t0 = time.perf_counter()
        slow = mpc.run_mpc(system, predictions, "cvxpy")
        seconds = time.perf_counter() - t0
        max_du = max(max_du, float(np.abs(slow.u - mpc.run_mpc(system, predictions).u).max()))
        rows.append({"measurement": f"cvxpy episode, k = {k}, {noise_type} [s]", "horizon": k, "episodes": 1,
                     "value": seconds})
        print(f"cvxpy, k = {k:3d}: {seconds:.2f} s per episode")
    for k in s["CONSTRAINED_HORIZONS"]:
        predictions = noise_models.noisy_predictions(system, k, ("full",), (s["CVXPY_NOISE_STRENGTH"],),
                                                   (grid.SEEDS[0],))
        inputs = {}
        for backend in ("dpp", "cvxpy"):
            t0 = time.perf_counter()
            inputs[backend] = mpc.run_mpc(system, predictions, backend, u_max=s["CONSTRAINED_U_MAX"]).u
            rate = system.T / (time.perf_counter() - t0)
            rows.append({"measurement": f"constrained {backend} solves per second, k = {k}", "value": rate})
            print(f"constrained, {backend:5s}, k = {k:3d}: {rate:.0f} solves/s")
        difference = float(np.abs(inputs["dpp"] - inputs["cvxpy"]).max())
        rows.append({"measurement": f"constrained max |u_dpp - u_cvxpy|, k = {k}", "value": difference})
    rows += batched_against(s, "ltv-constrained")
    for name in ("nonlinear", "pendulum"):  # the settings of a grid script's --system=<name> --backend=ipopt
        settings = {"SYSTEM": name, "BACKEND": "ipopt", "GAMMA": s["NONLINEAR_GAMMA"], "U_MAX": s["CONSTRAINED_U_MAX"],
                    "X_MAX": float("inf"), "NOISE_TYPES": ("full",), "NOISE_STRENGTHS": (s["CVXPY_NOISE_STRENGTH"],),
                    "SEEDS": grid.SEEDS[:1], "SYSTEM_SEED": grid.SYSTEM_SEED, "VARIANT": grid.VARIANT,
                    "TERMINAL_COST": "myopic"}
        timed = experiment.make_system(settings, grid.EPISODE_LENGTH)
        for k in s["CONSTRAINED_HORIZONS"]:
            predictions = experiment.predict(settings, timed, k, settings["SEEDS"])
            t0 = time.perf_counter()
            rollout = experiment.run_online(settings, timed, predictions, False)
            rate = grid.EPISODE_LENGTH / (time.perf_counter() - t0)
            rows.append({"measurement": f"{name} ipopt solves per second, k = {k}", "value": rate})
            print(f"{name}, ipopt, k = {k:3d}: {rate:.0f} solves/s "
                  f"({int(rollout.failed_solves.sum())} failed, {int(rollout.inaccurate_solves.sum())} inaccurate)")
    for name in ("nonlinear", "pendulum"):
        rows += batched_against(s, name)
    if s["NN_RUN"]:
        import run_ltv_with_nn_predictions  # imports torch: only when asked

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_ltv_with_nn_predictions.main([f"--out_dir={tmp}"])
            nn_seconds = time.perf_counter() - t0
        rows.append({"measurement": "network experiment, end to end [s]", "value": nn_seconds})
        print(f"network experiment: {nn_seconds:.1f} s")
    if s["THREAD_RUN"]:
        rows += training_rates(s)
    if s["LONG_EPISODE_LENGTH"]:
        T, n = s["LONG_EPISODE_LENGTH"], s["LONG_SEEDS"]
        seconds, peak = long_episodes(T, n)
        held = n * T * T * ltv_system.N_PACKED * 8  # the [T, k, 20] errors of every episode, as before
        rows += [{"measurement": f"long episodes k = T = {T}, wall time [s]", "episodes": n, "value": seconds},
                 {"measurement": f"long episodes k = T = {T}, peak memory [GB]", "episodes": n, "value": peak / 1e9},
                 {"measurement": f"long episodes k = T = {T}, all windows held at once [GB]", "episodes": n,
                  "value": held / 1e9}]
        print(f"long episodes, k = T = {T}, {n} episodes: {seconds:.1f} s, peak memory {peak / 1e9:.2f} GB "
              f"(all windows at once: {held / 1e9:.1f} GB)")
    if s["PARALLEL_RUN"]:
        rows += parallel_sweep(s)
    if s["ADAPTIVE_LENGTH"]:
        rows += adaptive_controllers(s["ADAPTIVE_LENGTH"])
    if s["STUDY_RUN"]:
        rows += studies_before_after(s)
    sampled = pd.DataFrame(rows)
    # Grid horizons without a sample take the time of the nearest sampled horizon.
    timed = sampled.dropna(subset=["horizon"])
    per_episode = np.interp(grid.HORIZONS, timed["horizon"], timed["value"])
    cvxpy_grid = float(per_episode.sum() * n_episodes)
    best = min(riccati)
    table = pd.concat([pd.DataFrame([
        {"measurement": "riccati grid, end to end (best of repeats) [s]", "episodes": n_episodes * len(grid.HORIZONS),
         "value": best},
        {"measurement": "riccati grid, general n-dimensional path instead of the 2x2 entries (best of repeats) [s]",
         "episodes": n_episodes * len(grid.HORIZONS), "value": min(general)},
        {"measurement": "cvxpy grid, estimated from the sample [s]", "episodes": n_episodes * len(grid.HORIZONS),
         "value": cvxpy_grid},
        {"measurement": "speed-up (cvxpy / riccati)", "value": cvxpy_grid / best},
        {"measurement": "max |u_riccati - u_cvxpy| on the sample", "value": max_du},
    ]), sampled], ignore_index=True)
    store.write_table(table, f"{s['OUT_DIR']}/results.csv")
    store.write_settings(s["OUT_DIR"], __file__, s, started, store.now())
    print(f"riccati: default grid ({n_episodes * len(grid.HORIZONS)} episodes) in {best:.2f} s wall "
          f"(best of {s['REPEATS']}: {', '.join(f'{r:.2f}' for r in riccati)} s); on the general path instead of "
          f"the 2x2 entries {min(general):.2f} s")
    print(f"cvxpy:   the same grid estimated at {cvxpy_grid:.0f} s ({cvxpy_grid / 3600:.2f} h)")
    print(f"speed-up {cvxpy_grid / best:.0f}x; max |u_riccati - u_cvxpy| = {max_du:.1e}")


if __name__ == "__main__":
    main()
