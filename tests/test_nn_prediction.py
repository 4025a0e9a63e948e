"""The network experiment: data layout, hand-built exact network, training, weights, bad settings."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from harness import config, store
import ltv_system as ls
from predictions import noise_models
import mpc
import nn_prediction as nnp

ROOT = Path(__file__).resolve().parents[1]


def _exact_network(targets):
    """The published MLP with hand-set float64 weights: the piecewise-linear interpolant of
    ``targets [T, 20]`` through the scaled inputs, exact at every training input."""
    T = targets.shape[0]
    knots = nnp.scaled_inputs(T).double()[:, 0]
    network = nnp.make_network(256).double()
    first, _, second, _, last = network
    slopes = np.diff(targets, axis=0) / np.diff(knots.numpy())[:, None]  # [T-1, 20]
    kinks = np.concatenate([slopes[:1], np.diff(slopes, axis=0)])  # slope change at each knot
    with torch.no_grad():
        for layer in (first, second, last):
            layer.weight.zero_()
            layer.bias.zero_()
        first.weight[: T - 1, 0] = 1.0  # unit i: relu(x - knot_i)
        first.bias[: T - 1] = -knots[: T - 1]
        second.weight[: T - 1, : T - 1] = torch.eye(T - 1, dtype=torch.float64)
        last.weight[:, : T - 1] = torch.as_tensor(kinks.T)
        last.bias[:] = torch.as_tensor(targets[0])
    return network


def test_targets_are_the_packed_data_of_spec_layout():
    system = ls.make_system(30)
    z = ls.packed_data(system)
    np.testing.assert_array_equal(z[:, 10:14].reshape(-1, 2, 2), system.B)  # B, all entries
    np.testing.assert_array_equal(z[:, 16:18], np.diagonal(system.Q[1:], axis1=1, axis2=2))  # terminal from t+1
    np.testing.assert_array_equal(ls.pack(**ls.unpack(z)), z)


def test_scaled_inputs_span_minus_one_to_one():
    x = nnp.scaled_inputs(100)[:, 0]
    assert x[0] == -1.0 and x[-1] == 1.0 and torch.all(torch.diff(x) > 0)


def test_network_with_the_true_data_gives_the_true_data_regret():
    system = ls.make_system(100)
    opt = mpc.solve_opt(system)
    targets = ls.packed_data(system)
    outputs = nnp.predicted_data(_exact_network(targets), 100)
    np.testing.assert_allclose(outputs, targets, rtol=0, atol=1e-12)
    for k in (10, 40, 100):
        predictions = ls.Predictions(base=ls.from_packed(outputs), k=k, layout=system.layout)
        from_network = mpc.evaluate(system, opt, mpc.run_mpc(system, predictions))
        from_truth = mpc.evaluate(system, opt, mpc.run_mpc(system, noise_models.noisy_predictions(system, k, ("none",), (0.0,), (0,))))
        assert from_network["regret"].item() == pytest.approx(from_truth["regret"].item(), rel=1e-9, abs=1e-9)


def test_network_initialisation_is_seeded_and_leaves_the_global_generator_alone():
    state = torch.random.get_rng_state()
    a, b = nnp.make_network(8, seed=0), nnp.make_network(8, seed=0)
    assert torch.equal(torch.random.get_rng_state(), state)
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)
    assert not torch.equal(nnp.make_network(8, seed=1)[0].weight, a[0].weight)


def test_training_reports_every_step_and_reduces_the_error():
    targets = ls.packed_data(ls.make_system(20))
    results = list(nnp.train(nnp.make_network(16), targets, 1e-2, (5, 30)))
    assert [r[0] for r in results] == [5, 30]
    steps, network, mse, mae = results[-1]
    assert mse.shape == mae.shape == (31,)
    out = nnp.predicted_data(network, 20)
    assert mse[-1] == pytest.approx(np.mean((out - targets) ** 2), rel=1e-5)
    assert mae[-1] == pytest.approx(np.mean(np.abs(out - targets)), rel=1e-5)
    assert mse[-1] < mse[0]


def test_weights_round_trip_with_weights_only(tmp_path):
    network = nnp.make_network(16, seed=3)
    nnp.save_weights(network, tmp_path / "w.pt")
    loaded = nnp.load_network(tmp_path / "w.pt", hidden=16)
    for p, q in zip(network.parameters(), loaded.parameters()):
        assert torch.equal(p, q)
    assert list(tmp_path.iterdir()) == [tmp_path / "w.pt"]


@pytest.mark.parametrize("call, match", [
    (lambda: list(nnp.train(nnp.make_network(4), np.zeros((5, 20)), 1e-3, (20, 10))), "checkpoints must be strictly increasing"),
    (lambda: list(nnp.train(nnp.make_network(4), np.zeros((5, 20)), -1.0, (10,))), "learning_rate must be finite and > 0"),
    (lambda: nnp.check_device("tpu9"), "device must be a torch device name"),
    (lambda: nnp.make_network(0), "hidden must be an integer >= 1"),
    (lambda: nnp.scaled_inputs(1), "T must be >= 2"),
])
def test_bad_input_raises_naming_the_parameter(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def _run(*args, check=True):
    return subprocess.run([sys.executable, str(ROOT / "run_ltv_with_nn_predictions.py"), *args], cwd=ROOT,
                          capture_output=True, text=True, check=check, timeout=300)


@pytest.mark.script
def test_short_run_end_to_end_is_deterministic_and_plots(tmp_path):
    args = ["--train_checkpoints=5,30", "--horizons=5,20", "--hidden=32", "--episode_length=20"]
    _run(*args, f"--out_dir={tmp_path}/a")
    _run(*args, f"--out_dir={tmp_path}/b")
    a = tmp_path / "a"
    assert (a / "results.csv").read_bytes() == (tmp_path / "b/results.csv").read_bytes()
    table = pd.read_csv(a / "results.csv")
    assert {"train_steps", "horizon", "regret", "regret_published", "mae", "mse", "diverged"} <= set(table.columns)
    assert len(table) == 4
    training = pd.read_csv(a / "training.csv")
    assert training["step"].tolist() == list(range(31))
    assert table.set_index("train_steps")["mae"].loc[30].iloc[0] == training["mae"][30]
    network = nnp.load_network(a / "checkpoints/step_000030.pt", hidden=32)
    assert network[0].weight.shape == (32, 1)
    assert store.read_settings(a)["settings"]["TRAIN_CHECKPOINTS"] == (5, 30)
    assert store.read_settings(a)["settings"]["TORCH_THREADS"] == 1  # the thread count used is recorded
    subprocess.run([sys.executable, str(ROOT / "plot_dynamic_regret.py"), f"--nn_prediction_dir={a}",
                    f"--param_noise_dir={tmp_path}/none", f"--regret_curve_dir={tmp_path}/none",
                    f"--figure_dir={tmp_path}/fig"], cwd=ROOT, check=True, capture_output=True)
    names = {p.name for p in (tmp_path / "fig").iterdir()}
    assert {"nn_training_error.png", "nn_regret_heatmap_regret.pdf", "nn_regret_heatmap_regret_published.png"} <= names


@pytest.mark.parametrize("arg, constant", [
    ("--train_checkpoints=50,10", "TRAIN_CHECKPOINTS"),
    ("--train_checkpoints=0,10", "TRAIN_CHECKPOINTS"),
    ("--horizons=0", "HORIZONS"),
    ("--device=quantum", "DEVICE"),
    ("--learning_rate=0", "LEARNING_RATE"),
    ("--hidden=0", "HIDDEN"),
    ("--episode_length=1", "EPISODE_LENGTH"),
    ("--train_checkpoints=1000000000000", "TRAIN_CHECKPOINTS"),
    ("--torch_threads=0", "TORCH_THREADS"),
])
@pytest.mark.script
def test_bad_settings_exit_with_a_message_and_write_nothing(tmp_path, arg, constant):
    result = _run(arg, f"--out_dir={tmp_path}/out", check=False)
    assert result.returncode == 2 and constant in result.stderr and result.stderr.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.script
def test_ltv_sweeps_do_not_import_torch():
    code = ("import sys, run_ltv_with_param_noise, run_ltv_dynamic_regret_curve_analysis, "
            "run_ltv_ground_truth_parameters, plot_dynamic_regret, plot_per_step_error; "
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


def _cut_in_half(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize("name, damage", [
    ("checkpoints/step_000005.pt", lambda path: path.write_bytes(b"not a checkpoint")),
    ("checkpoints/step_000030.pt", _cut_in_half),
    ("training.csv", lambda path: path.write_bytes(bytes(range(256)))),
    ("training.csv", _cut_in_half),
])
def test_an_unreadable_saved_file_is_reported_and_made_again(tmp_path, capsys, name, damage):
    import run_ltv_with_nn_predictions as script

    s = config.parse_overrides(config.constants(vars(script)),
                                   ["--train_checkpoints=5,30", "--hidden=16", "--episode_length=20"])
    system = ls.make_system(20)
    outputs, training = script.checkpoint_outputs(s, system, tmp_path)
    saved = {p: p.read_bytes() for p in [tmp_path / "training.csv", *tmp_path.glob("checkpoints/*.pt")]}
    damage(tmp_path / name)
    capsys.readouterr()
    again, training_again = script.checkpoint_outputs(s, system, tmp_path)
    err = capsys.readouterr().err
    assert err.startswith(f"warning: {tmp_path / name}") and "training again from scratch" in err
    np.testing.assert_array_equal(again, outputs)
    pd.testing.assert_frame_equal(training_again, training)
    assert {p: p.read_bytes() for p in saved} == saved  # training is deterministic: the same files again
    script.checkpoint_outputs(s, system, tmp_path)
    assert capsys.readouterr().err == ""  # restored: the next run reads them


def test_a_checkpoint_of_another_width_names_the_file(tmp_path):
    nnp.save_weights(nnp.make_network(8), tmp_path / "w.pt")
    with pytest.raises(ValueError, match=r"w.pt holds no state_dict of this network \(RuntimeError"):
        nnp.load_network(tmp_path / "w.pt", hidden=16)


def test_training_threads_are_set_for_the_block_only():
    before = torch.get_num_threads()
    with nnp.torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        with nnp.torch_threads(0):
            pass


def test_adam_update_is_torchs_adam():
    """nn_prediction.adam_update against torch.optim.Adam: the same update, rounded differently only."""
    targets = ls.packed_data(ls.make_system(20))
    ours, theirs = nnp.make_network(16, seed=2).double(), nnp.make_network(16, seed=2).double()
    x, y = nnp.scaled_inputs(20).double(), torch.as_tensor(targets)
    parameters = list(ours.parameters())
    moments = [(torch.zeros_like(p), torch.zeros_like(p)) for p in parameters]
    optimiser = torch.optim.Adam(theirs.parameters(), lr=1e-2)
    for step in range(1, 21):
        for network in (ours, theirs):
            network.zero_grad()
            (network(x) - y).square().mean().backward()
        nnp.adam_update(parameters, moments, step, 1e-2)
        optimiser.step()
    moved = [(p - q).abs().max().item() for p, q in zip(ours.parameters(), nnp.make_network(16, seed=2).double().parameters())]
    assert min(moved) > 1e-3  # 20 steps of size about 1e-2 moved every parameter
    for p, q in zip(ours.parameters(), theirs.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-12, atol=1e-14)


def test_mkl_is_on_its_compatible_code_path_once_imported():
    if nnp.mkl_service() is None:
        pytest.skip("this torch build has no MKL")
    assert nnp.mkl_code_path() == nnp.MKL_CBWR_COMPATIBLE


@pytest.mark.script
def test_training_after_mkl_ran_on_its_own_path_stops_naming_the_way_out():
    if nnp.mkl_service() is None:
        pytest.skip("this torch build has no MKL")
    code = ("import torch; torch.ones(8, 8) @ torch.ones(8, 8); import nn_prediction as nnp, numpy as np; "
            "list(nnp.train(nnp.make_network(4), np.zeros((5, 20)), 1e-3, (1,)))")
    env = {name: value for name, value in os.environ.items() if name != "MKL_CBWR"}
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env)
    assert result.returncode != 0 and "import nn_prediction before any torch computation" in result.stderr


# Two machines in one: torch's default kernels with MKL limited to SSE4.2, and its AVX2 kernels with MKL's AVX2
# path (AVX-512 here otherwise); an AMD EPYC of the issue (#27) runs the second.
_DISPATCH = {"default": {"ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
             "avx2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}}


def _dispatch_levels(env):
    """The torch kernel level and MKL's own choice of code path (mkl_service.h values) in a process with ``env``."""
    code = ("import nn_prediction as nnp, torch; "
            "print(torch.backends.cpu.get_cpu_capability(), nnp.mkl_service().mkl_serv_cbwr_get_auto_branch())")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                         env={**os.environ, **env}).stdout.split()
    return out[0], int(out[1])


@pytest.mark.script
def test_training_gives_the_same_bytes_at_two_kernel_dispatch_levels(tmp_path):
    if nnp.mkl_service() is None:
        pytest.skip("this torch build has no MKL")
    levels = {name: _dispatch_levels(env) for name, env in _DISPATCH.items()}
    if levels["avx2"][0] != "AVX2":
        pytest.skip(f"this CPU has no AVX2 kernels (torch reports {levels['avx2'][0]})")
    if not (levels["default"][0] == "DEFAULT" and levels["default"][1] < levels["avx2"][1]):
        pytest.skip(f"this CPU gives one MKL code path at both levels (torch and MKL report {levels}): no two paths "
                    "to compare")
    args = ["--train_checkpoints=50,300", "--horizons=5,20", "--hidden=64", "--episode_length=20"]
    for name, env in _DISPATCH.items():
        subprocess.run([sys.executable, str(ROOT / "run_ltv_with_nn_predictions.py"), *args,
                        f"--out_dir={tmp_path / name}"], cwd=ROOT, capture_output=True, text=True, check=True,
                       timeout=300, env={**os.environ, **env})
    a, b = tmp_path / "default", tmp_path / "avx2"
    for steps in (50, 300):
        first = torch.load(nnp.checkpoint_path(a, steps), weights_only=True)
        second = torch.load(nnp.checkpoint_path(b, steps), weights_only=True)
        assert first.keys() == second.keys()
        for key in first:
            assert first[key].numpy().tobytes() == second[key].numpy().tobytes(), (steps, key)
        predictions = [nnp.predicted_data(nnp.load_network(nnp.checkpoint_path(d, steps), 64), 20) for d in (a, b)]
        assert predictions[0].tobytes() == predictions[1].tobytes()
    assert (a / "training.csv").read_bytes() == (b / "training.csv").read_bytes()
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()
