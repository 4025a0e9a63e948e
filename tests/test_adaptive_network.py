"""Horizons chosen online on a network's predictions: run_adaptive_horizon.py --predictions=network."""

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from controllers import network as nw, plant
import ltv_system as ls
import mpc
import run_adaptive_horizon

ROOT = Path(__file__).resolve().parent.parent
T, HORIZONS = 20, (3, 10, 20)
# A small network that learns fast: after 10 updates k = 3 is its best horizon, after 300 k = 20.
NETWORK = ("--train_checkpoints=10,300", "--hidden=32", f"--episode_length={T}", "--learning_rate=0.01",
           "--horizons=3,10,20")
ARGS = ("--predictions=network", "--system=ltv", "--terminal_cost=myopic",
        "--controllers=fixed,best-fixed,bootstrap-horizon", "--horizons=3,10,20", f"--episode_length={T}",
        "--system_seed=100")


@pytest.fixture(scope="module")
def network_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("network")
    subprocess.run([sys.executable, "run_ltv_with_nn_predictions.py", *NETWORK, f"--out_dir={folder}"], cwd=ROOT,
                   check=True, capture_output=True)
    return folder


def _run(out, network_dir, *args):
    return subprocess.run([sys.executable, "run_adaptive_horizon.py", *ARGS, f"--network_dir={network_dir}",
                           f"--out_dir={out}", *args], cwd=ROOT, capture_output=True, text=True)


@pytest.mark.script
def test_fixed_horizons_are_the_network_runs_and_best_fixed_is_their_least(tmp_path, network_dir):
    done = _run(tmp_path, network_dir)
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "results.csv")
    assert len(table) == 5 * 2 and (table["noise_type"] == "network").all() and table["noise_strength"].isna().all()
    network = pd.read_csv(network_dir / "results.csv").set_index(["train_steps", "horizon"])["regret"]
    for k in HORIZONS:
        rows = table[table["controller"] == f"fixed-{k}"].set_index("train_steps")["regret"]
        for steps in (10, 300):
            assert rows[steps] == pytest.approx(network[steps, k], rel=1e-9, abs=1e-12)
    fixed = table[table["controller"].str.startswith("fixed-")].groupby("train_steps")["regret"].min()
    best = table[table["controller"] == "best-fixed"].set_index("train_steps")
    np.testing.assert_array_equal(best["regret"], fixed.loc[best.index])
    assert best["median_horizon"].tolist() == [3.0, 20.0]  # the short horizon with little training
    assert (table["regret"] > 0).all() and not table["diverged"].any()
    arrays = np.load(tmp_path / "trajectories.npz", allow_pickle=False)
    rule = np.flatnonzero(table["controller"] == "bootstrap-horizon")
    horizon = arrays["horizon"][rule]
    assert horizon.shape == (2, plant.trace_times(T).size) and set(np.unique(horizon)) <= set(HORIZONS)
    assert (horizon[:, : nw.BOOTSTRAP_REFIT] == max(HORIZONS)).all()  # nothing revealed yet
    np.testing.assert_array_equal(table.loc[rule, "median_horizon"], np.median(horizon, axis=1))
    settings = json.loads((tmp_path / "settings.json").read_text())["settings"]
    assert settings["TRAIN_CHECKPOINTS"] == [10, 300]  # () resolved to the network folder's checkpoints


@pytest.mark.script
def test_hedge_runs_on_the_networks_predictions_over_the_horizons_and_the_rule(tmp_path, network_dir):
    done = _run(tmp_path, network_dir, "--controllers=fixed,bootstrap-horizon,hedge")
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "results.csv")
    rows = table[table["controller"] == "hedge"]
    assert len(rows) == 2 and not rows["diverged"].any()
    assert (rows["regret"] <= rows["hedge_mixed"] * (1 + 1e-9)).all()  # the mean of the inputs (Jensen)
    assert (rows["hedge_mixed"] <= rows["hedge_bound"] * (1 + 1e-12)).all()
    assert (rows["hedge_truncation"].abs() <= 1e-6 * rows["regret"]).all()


@pytest.mark.script
def test_the_figure_is_drawn_from_the_folder(tmp_path, network_dir):
    assert _run(tmp_path / "a", network_dir).returncode == 0
    benchmark = tmp_path / "T300"  # the figures of the GAPS/BAPS benchmark need one folder
    assert subprocess.run([sys.executable, "run_adaptive_horizon.py", "--episode_length=300",
                           f"--out_dir={benchmark}"], cwd=ROOT, capture_output=True).returncode == 0
    plot = [sys.executable, "plot_adaptive_horizon.py", f"--adaptive_dirs={benchmark}",
            f"--paper_system_dirs={tmp_path}/none", f"--network_dir={tmp_path}/a", f"--figure_dir={tmp_path}/fig"]
    done = subprocess.run(plot, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "fig" / "adaptive_horizon_network.png").is_file()
    (tmp_path / "a" / "results.csv").write_text("controller\n")
    done = subprocess.run(plot, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 2 and "results.csv does not match the checksum" in done.stderr, done.stderr


def _docstring_commands():
    """The arguments of every command of run_adaptive_horizon.py's docstring (continued lines joined)."""
    lines = run_adaptive_horizon.__doc__.replace("\\\n", " ").splitlines()
    return [shlex.split(line)[2:] for line in lines if line.strip().startswith("python run_adaptive_horizon.py")]


@pytest.mark.script
def test_the_commands_of_the_scripts_docstring_run_as_written(tmp_path, network_dir):
    """Each with a short episode (the network's: the small one of this module) and a folder of its own."""
    commands = _docstring_commands()
    assert len(commands) == 5
    for i, args in enumerate(commands):
        short = ([f"--network_dir={network_dir}", f"--episode_length={T}", "--horizons=3,10,20"]
                 if "--predictions=network" in args else ["--episode_length=50"])
        done = subprocess.run([sys.executable, "run_adaptive_horizon.py", *args, *short, f"--out_dir={tmp_path / str(i)}"],
                              cwd=ROOT, capture_output=True, text=True)
        assert done.returncode == 0, (args, done.stderr)
        assert (tmp_path / str(i) / "results.csv").is_file()


def _interrupt_after_the_first_chunk(argv, monkeypatch):
    """Run the script in this process and stop it (as Ctrl-C would) when it reaches the second checkpoint."""
    chunk = run_adaptive_horizon.chunk

    def stop_at_the_second(s, *key):
        if key == (300,):
            raise KeyboardInterrupt
        return chunk(s, *key)

    monkeypatch.setattr(run_adaptive_horizon, "chunk", stop_at_the_second)
    with pytest.raises(SystemExit) as stopped:
        run_adaptive_horizon.main(argv)
    return stopped


@pytest.mark.script
def test_an_interrupted_run_resumes_and_writes_the_same_bytes(tmp_path, network_dir, monkeypatch):
    argv = [*ARGS, f"--network_dir={network_dir}", f"--out_dir={tmp_path}/a"]
    assert _run(tmp_path / "b", network_dir).returncode == 0
    chunk = run_adaptive_horizon.chunk
    stopped = _interrupt_after_the_first_chunk(argv, monkeypatch)
    assert stopped.value.code == 130
    assert len(list((tmp_path / "a" / "chunks").glob("*.json"))) == 2  # sweep.json and the first chunk's manifest
    monkeypatch.setattr(run_adaptive_horizon, "chunk", chunk)
    resumed = subprocess.run([sys.executable, "run_adaptive_horizon.py", *argv], cwd=ROOT, capture_output=True,
                             text=True)
    assert resumed.returncode == 0 and "resuming: 1 of 2 chunks" in resumed.stdout, resumed.stderr
    for name in ("results.csv", "trajectories.npz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def _predicted(system, scale=0.3):
    """Predicted data: the truth with a smooth error on every entry the network predicts (and clipped)."""
    truth = ls.step_data(system)
    t = np.arange(system.T)[:, None]
    return truth + scale * np.sin(0.3 * t + np.arange(truth.shape[1])[None, :]) * (truth != 0)


def _horizons(base, system, horizons=(1, 3, 8, 30), refit=5):
    K, kff = nw.horizon_gains(base, system, horizons)
    return nw.bootstrap_horizons(base, system, horizons, K, kff, refit=refit)


def test_the_rule_reads_no_future_data():
    system = ls.make_system(30, 100, "published")
    base = _predicted(system)
    chosen = _horizons(base, system)
    assert len(set(chosen[5:])) > 1 or chosen[5] != 30  # it does choose: the test below can fail
    rng = np.random.default_rng(0)
    for t in (5, 12, 20, 29):
        data = ls.step_data(system)
        data[t:] += 0.5 * rng.standard_normal(data[t:].shape) * (data[t:] != 0)
        changed = ls.from_step_data(ls.clip(data, system.layout), system.layout, system.variant, system.system_seed)
        np.testing.assert_array_equal(_horizons(base, changed)[: t + 1], chosen[: t + 1])
    past = ls.step_data(system)
    past[:10] += 0.5 * rng.standard_normal(past[:10].shape) * (past[:10] != 0)
    changed = ls.from_step_data(ls.clip(past, system.layout), system.layout, system.variant, system.system_seed)
    assert not np.array_equal(_horizons(base, changed), chosen)  # what was revealed does matter


def test_the_rule_is_deterministic_and_with_exact_predictions_keeps_the_longest_horizon():
    system = ls.make_system(30, 100, "published")
    base = _predicted(system)
    np.testing.assert_array_equal(_horizons(base, system), _horizons(base.copy(), system))
    assert (_horizons(ls.step_data(system), system) == 30).all()  # k = T with the truth is OPT: regret 0


def test_the_applied_gains_are_those_of_the_horizon_in_force():
    system = ls.make_system(12, 100, "published")
    opt = mpc.solve_opt(system)
    base, horizons = _predicted(system), (2, 5, 12)
    K, kff = nw.horizon_gains(base, system, horizons)
    horizon = np.array([12] * 4 + [2] * 4 + [5] * 4)
    K_t, kff_t = nw.scheduled_gains(horizons, K, kff, horizon)
    for t, k in enumerate(horizon):
        K_k, kff_k = mpc.window_gains(ls.Predictions(base=base, k=int(k), layout=system.layout), system.variant)
        np.testing.assert_array_equal(K_t[t], K_k[t])
        np.testing.assert_array_equal(kff_t[t], kff_k[t])
    fixed = nw.gains_metrics(system, opt, K, kff)
    for i, k in enumerate(horizons):
        rollout = mpc.run_mpc(system, ls.Predictions(base=base, k=k, layout=system.layout))
        assert fixed["regret"][i] == pytest.approx(mpc.evaluate(system, opt, rollout)["regret"], rel=1e-12)


@pytest.mark.parametrize("args, message", [
    (("--system=double-integrator",), "SYSTEM: PREDICTIONS 'network' runs on the paper's system"),
    ((f"--episode_length={T + 1}",), f"EPISODE_LENGTH: {T + 1} is not the {T} the network"),
    (("--system_seed=3",), "SYSTEM_SEED: 3 is not the 100 the network"),
    (("--variant=paper-text",), "VARIANT: 'paper-text' is not the 'published' the network"),
    (("--terminal_cost=dare",), "TERMINAL_COST: PREDICTIONS 'network' runs the published controller"),
    (("--noise_strengths=0.1",), "NOISE_STRENGTHS: does not apply with PREDICTIONS 'network'"),
    (("--seeds=1,2",), "SEEDS: does not apply with PREDICTIONS 'network'"),
    (("--controllers=averaged",), "CONTROLLERS: 'averaged' does not run on a network's predictions; these run here: fixed, best-fixed, bootstrap-horizon, hedge"),
    (("--train_checkpoints=20",), "TRAIN_CHECKPOINTS: [20] are not checkpoints of"),
    (("--predictions=oracle",), "PREDICTIONS: 'oracle' is neither a built-in predictor "
                                "(noise, file, network, weather, step-errors, attack, random-instance)"),
])
@pytest.mark.script
def test_bad_network_settings_are_refused_in_one_line(tmp_path, network_dir, args, message):
    done = _run(tmp_path, network_dir, *args)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "results.csv").exists()


@pytest.mark.script
def test_a_missing_network_folder_or_checkpoint_is_named_with_the_command_that_makes_it(tmp_path, network_dir):
    done = _run(tmp_path / "a", tmp_path / "none")
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert f"{tmp_path}/none/settings.json does not exist: make it with `python run_ltv_with_nn_predictions.py " \
           f"--episode_length={T} --system_seed=100 --variant=published --out_dir={tmp_path}/none`" in done.stderr
    copy = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(network_dir), str(copy)], check=True)
    (copy / "checkpoints" / "step_000300.pt").unlink()
    done = _run(tmp_path / "b", copy)
    assert done.returncode == 2 and "step_000300.pt does not exist: make it with" in done.stderr, done.stderr
    (copy / "checkpoints" / "step_000010.pt").write_bytes(b"not a network")
    done = _run(tmp_path / "c", copy, "--train_checkpoints=10")
    assert done.returncode == 2 and "step_000010.pt does not match the checksum" in done.stderr, done.stderr


@pytest.mark.script
def test_the_rule_is_refused_on_noisy_predictions(tmp_path):
    done = subprocess.run([sys.executable, "run_adaptive_horizon.py", "--controllers=bootstrap-horizon",
                           f"--out_dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 2 and "CONTROLLERS: 'bootstrap-horizon' runs on a network's predictions" in done.stderr


@pytest.fixture(scope="module")
def retrained_dir(tmp_path_factory):
    """The network of ``network_dir`` trained again with another torch seed."""
    folder = tmp_path_factory.mktemp("retrained")
    subprocess.run([sys.executable, "run_ltv_with_nn_predictions.py", *NETWORK, "--torch_seed=1", f"--out_dir={folder}"],
                   cwd=ROOT, check=True, capture_output=True)
    return folder


def _retrain(network, retrained):
    """``network``'s folder replaced by the retrained one's files, as a retraining into it leaves it."""
    shutil.rmtree(network)
    shutil.copytree(retrained, network)


@pytest.mark.script
def test_results_of_a_retrained_network_are_never_mixed_with_the_old_ones(tmp_path, network_dir, retrained_dir,
                                                                          monkeypatch):
    """Chunks saved from one network, then the network retrained: the resumed run is refused in one
    line, and so is a finished folder; --fresh=True gives the bytes of a clean run on the new one."""
    network = tmp_path / "network"
    shutil.copytree(network_dir, network)
    argv = [*ARGS, f"--network_dir={network}", f"--out_dir={tmp_path}/a"]
    chunk = run_adaptive_horizon.chunk
    _interrupt_after_the_first_chunk(argv, monkeypatch)
    monkeypatch.setattr(run_adaptive_horizon, "chunk", chunk)
    _retrain(network, retrained_dir)
    refused = _run(tmp_path / "a", network)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1, refused.stderr
    assert f"holds partial results made from other inputs (NETWORK_DIR {network} changed since)" in refused.stderr
    fresh = _run(tmp_path / "a", network, "--fresh=True")
    clean = _run(tmp_path / "clean", retrained_dir)
    assert fresh.returncode == 0 and clean.returncode == 0, fresh.stderr
    for name in ("results.csv", "trajectories.npz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "clean" / name).read_bytes()
    _retrain(network, network_dir)  # the finished folder's input changes too
    refused = _run(tmp_path / "a", network)
    assert refused.returncode == 2 and "holds results made from other inputs (NETWORK_DIR" in refused.stderr


@pytest.mark.script
def test_the_grid_and_curve_scripts_run_on_the_network_as_a_predictor(tmp_path, network_dir):
    """--predictions=network: the network script's own rows (to rounding: its batch has no seed axis), and
    a refusal where the network does not apply."""
    grid = subprocess.run([sys.executable, "run_ltv_with_param_noise.py", "--predictions=network",
                           f"--network_dir={network_dir}", "--seeds=200", f"--episode_length={T}", "--horizons=3,10,20",
                           f"--out_dir={tmp_path}/grid"], cwd=ROOT, capture_output=True, text=True)
    assert grid.returncode == 0, grid.stderr
    table = pd.read_csv(tmp_path / "grid/results.csv")
    assert list(table.columns[:3]) == ["train_steps", "horizon", "seed"]
    network = pd.read_csv(network_dir / "results.csv").set_index(["train_steps", "horizon"])
    rows = table.set_index(["train_steps", "horizon"]).loc[network.index]
    # the same closed loops solved in two batch layouts: equal to the rounding of their costs (1e-12 of a cost: the
    # regret, a cost minus OPT's, has that absolute error whatever its size)
    np.testing.assert_allclose(rows["cost"], network["cost"], rtol=1e-12)
    assert (np.abs(rows["regret"] - network["regret"]) <= 1e-12 * network["cost"]).all()
    curve = subprocess.run([sys.executable, "run_ltv_dynamic_regret_curve_analysis.py", "--predictions=network",
                            f"--network_dir={network_dir}", f"--out_dir={tmp_path}/curve"], cwd=ROOT,
                           capture_output=True, text=True)
    assert curve.returncode == 2 and curve.stderr.count("\n") == 1
    assert "PREDICTIONS: 'network' predicts the one episode length its network learned" in curve.stderr
    other = subprocess.run([sys.executable, "run_ltv_with_param_noise.py", "--predictions=network",
                            f"--network_dir={network_dir}", "--seeds=200", "--episode_length=30", "--horizons=3",
                            f"--out_dir={tmp_path}/other"], cwd=ROOT, capture_output=True, text=True)
    assert other.returncode == 2 and "EPISODE_LENGTH: 30 is not the 20 the network of" in other.stderr
    assert not (tmp_path / "other").exists() and not (tmp_path / "curve").exists()
