"""The published controllers on MPC windows (adaptive_varying.py) and on the paper's system (run_adaptive_horizon.py).

On a time-invariant system with the DARE terminal cost every window quantity is adaptive's, so
the controllers here must reproduce adaptive's, which test_adaptive.py checks against the GAPS
code's numbers. The window quantities are checked against slow paths of their own.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from controllers import adaptive_varying as av
from controllers import plant as pl, published
import ltv_system as ls
import mpc
from predictions import noise_models
from systems import double_integrator as di

ROOT = Path(__file__).resolve().parents[1]
WINDOWS = {"baps": av.Baps, "gaps": av.Gaps, "self-tuning-lambda": av.SelfTuningLambda}  # on the windows


def _benchmark(T, K, episodes, eps=0.025):
    """The GAPS benchmark's episodes as adaptive and as adaptive_varying see them (horizons 0..K)."""
    system = di.make_system({"SYSTEM_SEED": 0}, T)
    plant = pl.Plant.of(system)
    window = av.sensitivities(system, K, "dare")
    for e in range(episodes):
        draws = noise_models.draws("cumulative", system, K, ("disturbance",), (e,))
        episode = pl.Episode(plant, system.w, pl.predicted_disturbances(system, draws, eps))
        gains = [(np.broadcast_to(plant.K, (T,) + plant.K.shape), np.zeros((T, plant.K.shape[0])))]  # k = 0: LQR
        for k in range(1, K + 1):
            predictions = ls.Predictions(base=ls.step_data(system), k=k, layout=system.layout, scale=np.full((1,), eps),
                                         errors=noise_models.draws("cumulative", system, k, ("disturbance",), (e,)))
            gains.append(tuple(g[0, 0, 0] for g in mpc.window_gains(predictions, system.variant, "dare")))
        cost = np.array([episode.fixed_cost(k) for k in range(K + 1)])
        yield system, episode, av.Episode(system=system, K=np.array([g[0] for g in gains]),
                                          kff=np.array([g[1] for g in gains]), cost=cost, window=window,
                                          what=episode.what)


def test_the_window_quantities_of_a_time_invariant_system_are_adaptive_s():
    T, K = 60, 5
    system = di.make_system({"SYSTEM_SEED": 0}, T)
    plant = pl.Plant.of(system)
    window = av.sensitivities(system, K, "dare")
    np.testing.assert_allclose(window.K, np.broadcast_to(plant.K, window.K.shape), atol=1e-12)
    np.testing.assert_allclose(window.H, np.broadcast_to(plant.S, window.H.shape), rtol=1e-12)
    np.testing.assert_allclose(window.G[: T - K + 1], np.broadcast_to(plant.gains(K), (T - K + 1, K) + plant.B.T.shape),
                               atol=1e-12)
    assert np.all(window.G[T - 1, 1:] == 0)  # the last solve's window holds one step
    np.testing.assert_allclose(av.contraction(window.F), plant.contraction(), rtol=1e-12)


@pytest.mark.parametrize("name", ["baps", "gaps", "self-tuning-lambda"])
def test_on_the_gaps_benchmark_the_window_controllers_are_adaptive_s(name):
    T, K = 1500, 7
    ti = {"baps": published.Baps, "gaps": published.Gaps, "self-tuning-lambda": published.SelfTuningLambda}[name](K)
    tv = WINDOWS[name](K + 1 if name == "baps" else K)
    for system, episode, window_episode in _benchmark(T, K, episodes=2):  # the second episode starts from what was learned
        expected = ti.run(episode)
        x, u, _ = tv.run(window_episode)
        assert ls.trajectory_cost(system, x, u) == pytest.approx(pl.trajectory_cost(episode.plant, expected.x, expected.u), rel=1e-10)
        np.testing.assert_allclose(u, expected.u, atol=1e-9)
    if name == "gaps":
        np.testing.assert_allclose(tv.final, ti.final, atol=1e-12)


def test_the_feedforward_of_trusted_predictions_is_the_window_s_own():
    T, k = 30, 8
    system = ls.make_system(T, 100, "published")
    predictions = noise_models.noisy_predictions(system, k, ("disturbance",), (0.3,), (200,))
    K, kff = mpc.window_gains(predictions, system.variant)
    window = av.sensitivities(system, k)
    episode = av.Episode(system=system, K=K[0, 0], kff=kff[0, 0], cost=np.ones(1), window=window,
                         what=av.predicted_disturbances(predictions)[0, 0, 0])
    np.testing.assert_allclose(window.K, K[0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(episode.feedforward(np.ones((T, k))), kff[0, 0, 0], atol=1e-10)  # trust 1: MPC itself
    x, u = episode.closed_loop(episode.feedforward(np.ones((T, k))))
    np.testing.assert_allclose(u, mpc.run_mpc(system, predictions).u[0, 0, 0], atol=1e-10)


def test_the_window_hessian_is_that_of_the_condensed_window():
    """H_t against the Schur complement of the window's condensed Hessian in its first input (k = 4)."""
    T, k = 12, 4
    system = ls.make_system(T, 100, "paper-text")
    window = av.sensitivities(system, k)
    Ad, Bd, _ = ls.discretize(system.A, system.B, system.w, system.variant)
    n, m = Bd.shape[-2:]
    for t in (0, 5, T - k):
        # x_i = Phi_i x_0 + sum_{l < i} Gamma[i, l] u_l; cost sum_{i<k} x_i'Q x_i + u_i'R u_i + x_k'Qf x_k
        Gamma = np.zeros((k + 1, k, n, m))
        for i in range(1, k + 1):
            for l in range(i):
                M = Bd[t + l]
                for r in range(l + 1, i):
                    M = Ad[t + r] @ M
                Gamma[i, l] = M
        Qs = [system.Q[t + i] for i in range(k)] + [system.Q[t + k]]  # myopic: the last predicted step's Q
        hessian = np.zeros((k * m, k * m))
        for i in range(k + 1):
            G = Gamma[i].transpose(1, 0, 2).reshape(n, k * m)
            hessian += G.T @ Qs[i] @ G
        for i in range(k):
            hessian[i * m:(i + 1) * m, i * m:(i + 1) * m] += system.R[t + i]
        first, rest = hessian[:m, :m], hessian[m:, m:]
        schur = first - hessian[:m, m:] @ np.linalg.solve(rest, hessian[m:, :m])
        np.testing.assert_allclose(window.H[t], schur, rtol=1e-10)


def test_the_contraction_bounds_every_product_and_refuses_growth():
    system = ls.make_system(100, 100, "published")
    F = av.closed_loop(system, 100)
    assert np.abs(np.linalg.eigvals(F)).max() > 1  # single steps do not contract
    rho, C = av.contraction(F)
    assert rho < 1
    product = np.eye(2)
    for j in range(1, 60):
        product = F[j - 1] @ product
        assert np.linalg.norm(product, 2) <= C * rho ** j * (1 + 1e-12)
    with pytest.raises(ValueError, match="does not contract"):
        av.contraction(np.broadcast_to(1.1 * np.eye(2), (10, 2, 2)))
    rho, C = av.contraction(np.zeros((10, 2, 2)))  # deadbeat: every product of two or more steps is 0
    assert 0 < rho < 1e-15 and C == 1.0


def _run(tmp_path, *args):
    return subprocess.run([sys.executable, "run_adaptive_horizon.py", f"--out_dir={tmp_path}", "--system=ltv", *args],
                          cwd=ROOT, capture_output=True, text=True)


@pytest.mark.script
def test_the_script_runs_the_published_controllers_on_the_paper_system(tmp_path):
    done = _run(tmp_path, "--terminal_cost=myopic", "--noise_model=iid", "--noise_types=disturbance",
                "--controllers=fixed,baps,gaps,gaps-final,self-tuning-lambda", "--horizons=2,10,20",
                "--episode_length=20", "--noise_strengths=0.1", "--seeds=200,201", "--episodes=2", "--system_seed=100")
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "results.csv")
    assert len(table) == 7 * 2 * 2 and not table["diverged"].any()
    system = ls.make_system(20, 100, "published")
    opt = mpc.solve_opt(system)
    window = av.sensitivities(system, 20)
    made = [(av.Baps(3), av.Gaps(20), av.SelfTuningLambda(20)) for _ in range(2)]  # per seed, kept between episodes
    for e in range(2):
        seeds = (200 + 1_000_003 * e, 201 + 1_000_003 * e)
        runs = [noise_models.noisy_predictions(system, k, ("disturbance",), (0.1,), seeds) for k in (2, 10, 20)]
        gains = [tuple(g[0, 0] for g in mpc.window_gains(p, system.variant)) for p in runs]
        cost = np.array([mpc.evaluate(system, opt, mpc.run_mpc(system, p))["cost"][0, 0] for p in runs])
        what = av.predicted_disturbances(runs[-1])[0, 0]
        for i, players in enumerate(made):
            episode = av.Episode(system=system, K=np.array([g[0][i] for g in gains]),
                                 kff=np.array([g[1][i] for g in gains]), cost=cost[:, i], window=window, what=what[i])
            outcomes = dict(zip(("baps", "gaps", "self-tuning-lambda"), (p.run(episode)[:2] for p in players)))
            final = np.broadcast_to(players[1].final, (20, 20))
            outcomes["gaps-final"] = episode.closed_loop(episode.feedforward(final))
            for name, (x, u) in outcomes.items():
                row = table[(table["controller"] == name) & (table["episode"] == e) & (table["seed"] == 200 + i)]
                np.testing.assert_allclose(row["cost"].to_numpy(), ls.trajectory_cost(system, x, u), rtol=1e-12,
                                           err_msg=f"{name}, episode {e}")
    played = np.load(tmp_path / "trajectories.npz", allow_pickle=False)["horizon"][table["controller"] == "baps"]
    assert set(np.unique(played)) <= {2.0, 10.0, 20.0}
    benchmark, absent = tmp_path / "benchmark", tmp_path / "absent"  # the figures of the benchmark come first
    done = subprocess.run([sys.executable, "run_adaptive_horizon.py", f"--out_dir={benchmark}", "--episode_length=300"],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    plot = subprocess.run([sys.executable, "plot_adaptive_horizon.py", f"--adaptive_dirs={benchmark}",
                           f"--paper_system_dirs={absent}", f"--network_dir={absent}", f"--published_dirs={tmp_path}",
                           f"--figure_dir={tmp_path / 'fig'}"], cwd=ROOT, capture_output=True, text=True)
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "fig" / "adaptive_horizon_paper_published.png").is_file()


@pytest.mark.parametrize("args, message", [
    (("--controllers=gaps", "--terminal_cost=myopic", "--noise_types=full"), "CONTROLLERS: 'gaps' trusts predicted disturbances only"),
    (("--controllers=baps", "--terminal_cost=myopic", "--horizons=10"), "CONTROLLERS: 'baps' chooses among the HORIZONS and needs at least two"),
    (("--controllers=baps", "--terminal_cost=myopic", "--system=ltv-constrained"), "plays the gains of linear MPC"),
    (("--controllers=gaps", "--horizons=1", "--terminal_cost=zero", "--variant=paper-text"),
     "CONTROLLERS: 'gaps' on SYSTEM 'ltv': the closed loop of the longest horizon does not contract"),
])
@pytest.mark.script
def test_bad_settings_of_the_published_controllers_are_refused_in_one_line(tmp_path, args, message):
    done = _run(tmp_path, "--noise_model=iid", "--noise_types=disturbance", "--horizons=1,2", "--noise_strengths=0.1",
                "--seeds=200", *args)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
