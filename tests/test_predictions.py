"""Predictors as plug-ins: the noise models, a file of predictions, a forecaster and a predictor class of one's own."""

import io
import os
import re
import sys
import zipfile

import numpy as np
import pandas as pd
import pytest

import controllers
import experiment
from harness import config
import ltv_system
import mpc
import predictions
from metrics import compute_front
from predictions import from_file, noise_models
import run_adaptive_horizon
import run_compute_front
import run_ltv_dynamic_regret_curve_analysis
import run_ltv_with_param_noise
from examples import forecasters

T = 20
TINY = ["--horizons=3,8", "--episode_length=20", "--seeds=200"]


def settings(**changes):
    s = {"SYSTEM": "ltv", "SYSTEM_SEED": 100, "VARIANT": "published", "BACKEND": "riccati", "TERMINAL_COST": "myopic",
         "U_MAX": np.inf, "X_MAX": np.inf, "GAMMA": 0.0, "PREDICTIONS": "noise", "PREDICTIONS_FILE": "",
         "NOISE_TYPES": ("full",), "NOISE_STRENGTHS": (0.3,), "NOISE_MODEL": "iid", "SEEDS": (7,)}
    return dict(s, **changes)


def test_the_noise_predictor_is_the_error_models_predictions_bit_for_bit():
    s = settings(NOISE_TYPES=("disturbance", "full"), NOISE_STRENGTHS=(0.0, 0.1), SEEDS=(200, 201))
    system = experiment.make_system(s, T)
    for k in (0, 1, 6):
        got = experiment.predict(s, system, k, s["SEEDS"])
        expected = noise_models.noisy_predictions(system, k, s["NOISE_TYPES"], s["NOISE_STRENGTHS"], s["SEEDS"])
        for name, value in expected.dense().items():
            np.testing.assert_array_equal(got.dense()[name], value)
    assert experiment.prediction_axes(s) == {"noise_type": ("disturbance", "full"), "noise_strength": (0.0, 0.1)}


def test_a_file_of_the_noise_models_predictions_runs_the_same_episode(tmp_path):
    """Every field predicted with error ("full"), written to a file and read back: the same closed loop."""
    s = settings()
    system = experiment.make_system(s, T)
    noisy = experiment.predict(s, system, 6, s["SEEDS"])
    fields = {name: value[0, 0, 0] for name, value in noisy.dense().items()}  # NaN past the episode
    from_file.write(tmp_path / "p.npz", **fields)
    s_file = settings(PREDICTIONS="file", PREDICTIONS_FILE=str(tmp_path / "p.npz"))
    read = experiment.predict(s_file, system, 6, s["SEEDS"])
    for name, value in noisy.dense().items():
        np.testing.assert_allclose(read.dense()[name][0, 0], value[0, 0, 0], rtol=1e-14, atol=1e-14)
    opt = mpc.solve_opt(system)
    a = mpc.evaluate(system, opt, mpc.run_mpc(system, noisy))["regret"]
    b = mpc.evaluate(system, opt, mpc.run_mpc(system, read))["regret"]
    np.testing.assert_allclose(b.ravel(), a.ravel(), rtol=1e-12)
    assert experiment.prediction_axes(s_file) == {"predictions": ("file:p.npz",)}


def test_a_shorter_horizon_reads_the_first_lookaheads_of_the_file(tmp_path):
    s = settings(NOISE_TYPES=("disturbance",))
    system = experiment.make_system(s, T)
    w = experiment.predict(s, system, 9, s["SEEDS"]).dense()["w"][0, 0, 0]
    from_file.write(tmp_path / "w.npz", w=w)
    s_file = settings(PREDICTIONS="file", PREDICTIONS_FILE=str(tmp_path / "w.npz"))
    short = experiment.predict(s_file, system, 4, s["SEEDS"]).dense()["w"][0, 0]
    np.testing.assert_allclose(short, np.where(np.isnan(short), np.nan, w[:, :4]), rtol=1e-15)


def test_persistence_uses_no_future_disturbance():
    """Changing w from step 12 on moves no forecast of a solve made before step 13."""
    system = ltv_system.make_system(T, 100)
    changed = ltv_system.LTVSystem(**{**system.__dict__, "w": np.where(np.arange(T)[:, None] >= 12, 5.0, system.w)})
    a, b = forecasters.persistence(system, 5)["w"], forecasters.persistence(changed, 5)["w"]
    np.testing.assert_array_equal(a[:13], b[:13])
    assert not np.array_equal(a[13:], b[13:])


@pytest.mark.parametrize("fields, match", [
    ({"w": np.zeros((T, 3, 3))}, r"field 'w' has shape \(20, 3, 3\); this system and horizon need \[20, >= 3, 2\]"),
    ({"w": np.zeros((T + 1, 3, 2))}, r"field 'w' has shape \(21, 3, 2\)"),
    ({"w": np.zeros((T, 2, 2))}, r"need \[20, >= 3, 2\]"),
    ({"v": np.zeros((T, 3, 2))}, r"v are not fields of the data"),
    ({"w": np.full((T, 3, 2), np.nan)}, r"field 'w' is not finite inside the episode"),
    ({"w": np.zeros((T, 3, 2)), "coefficient": np.zeros((T, 3))}, r"'coefficient' \[T, k\] is needed for a system "
                                                                    "with a coefficient"),
])
def test_predicted_fields_of_the_wrong_shape_are_refused_naming_the_field(fields, match):
    with pytest.raises(ValueError, match=match):
        predictions.from_fields(predictions.Truth(ltv_system.make_system(T, 100)), 3, fields, "here")


def test_a_nonlinear_system_needs_its_coefficient_and_gets_it_from_the_file():
    truth = predictions.Truth(ltv_system.make_system(T, 100), coefficient=0.5)
    with pytest.raises(ValueError, match="'coefficient'"):
        predictions.from_fields(truth, 3, {"w": np.zeros((T, 3, 2))}, "here")
    got = predictions.from_fields(truth, 3, {"coefficient": np.full((T, 3), 0.7)}, "here")
    assert got.gamma_hat[0, 0] == 0.7 and got.gamma_hat[T - 1, 1] == 0.5  # past the episode: the truth's


def test_the_blend_predictor_spans_the_truth_and_persistence():
    s = settings(PREDICTIONS="examples.forecasters:Blend")
    system = experiment.make_system(s, T)
    blend = experiment.predict(s, system, 4, (0,)).dense()["w"]  # [weights, seeds, T, k, n]
    exact = experiment.predict(settings(NOISE_STRENGTHS=(0.0,)), system, 4, (0,)).dense()["w"][0, 0, 0]
    persistence = experiment.predict(settings(PREDICTIONS="examples.forecasters:persistence"), system, 4,
                                     (0,)).dense()["w"][0, 0]
    np.testing.assert_allclose(blend[0, 0], exact, rtol=1e-15)
    np.testing.assert_allclose(blend[2, 0], persistence, rtol=1e-15, atol=1e-17)
    np.testing.assert_allclose(blend[1, 0], (exact + persistence) / 2, rtol=1e-14, atol=1e-16)


def _refused(capsys, main, argv):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("argv, match", [
    (["--predictions=file"], "error: PREDICTIONS_FILE: PREDICTIONS 'file' reads a .npz file"),
    (["--predictions=file", "--predictions_file=nothing_here.npz"], "PREDICTIONS_FILE: nothing_here.npz does not exist"),
    (["--predictions=no_such_module:f"], "PREDICTIONS: cannot import 'no_such_module' of 'no_such_module:f': importing "
                                         "it raised ModuleNotFoundError"),
    (["--predictions=persistence"], "PREDICTIONS: 'persistence' is neither a built-in predictor "
                                    "(noise, file, network, weather, step-errors, attack, random-instance)"),
    (["--predictions=examples.forecasters:WEIGHTS"], "is a tuple, not a predictor class or a forecaster function"),
    (["--predictions=examples.forecasters:nothing"], "the module examples.forecasters has no 'nothing'"),
    (["--predictions=examples.forecasters:persistence", "--seeds=200,201"],
     "SEEDS: the predictions of PREDICTIONS 'examples.forecasters:persistence' do not depend on the noise seed; "
     "give one (--seeds=200)"),
])
def test_bad_predictions_are_refused_in_one_line_before_any_work(tmp_path, capsys, argv, match):
    out = tmp_path / "out"
    err = _refused(capsys, run_ltv_with_param_noise.main, [*TINY, *argv, f"--out_dir={out}"])
    assert match in err
    assert not out.exists()


def test_a_file_for_another_episode_length_is_refused_naming_the_field(tmp_path, capsys):
    from_file.write(tmp_path / "w.npz", w=np.zeros((50, 8, 2)))
    err = _refused(capsys, run_ltv_with_param_noise.main,
                   [*TINY, "--predictions=file", f"--predictions_file={tmp_path / 'w.npz'}", f"--out_dir={tmp_path}/o"])
    assert "at horizon 8: PREDICTIONS_FILE" in err
    assert "field 'w' has shape (50, 8, 2); this system and horizon need [20, >= 8, 2]" in err


def _huge_member(path):
    """A .npz whose member w claims, in its .npy header, an array of 437 TiB (and holds 64 bytes)."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (2**40, 60, 1)})
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("w.npy", header.getvalue() + bytes(64))


def _npy_bytes(array):
    out = io.BytesIO()
    np.save(out, array)
    return out.getvalue()


def _text_member(path):
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("w.txt", "0.5")


BAD_FILES = {  # name -> (what makes it at a path, what the one line says)
    "fifo": (os.mkfifo, "is a FIFO, not a .npz file of predicted fields"),
    "directory": (os.mkdir, "is a directory, not a .npz file of predicted fields"),
    "npy": (lambda path: path.write_bytes(_npy_bytes(np.zeros((T, 8, 2)))),
            "is a .npy file of one array; a predictions file is a .npz of named fields"),
    "objects": (lambda path: np.savez(path, w=np.array([None, 1.0], dtype=object)),
                "field 'w' holds Python objects, not numbers: a predictions file is read without unpickling"),
    "huge": (_huge_member, "field 'w' is an array of shape (1099511627776, 60, 1) (491,520.0 GiB), more than the"),
    "text": (_text_member, "member 'w.txt' is not an array"),
}


@pytest.mark.parametrize("bad", BAD_FILES)
def test_a_predictions_file_that_is_no_npz_of_numbers_is_one_line_before_it_is_read(tmp_path, capsys, bad):
    make, match = BAD_FILES[bad]
    path = tmp_path / "p.npz"
    make(path)
    err = _refused(capsys, run_ltv_with_param_noise.main,
                   [*TINY, "--predictions=file", f"--predictions_file={path}", f"--out_dir={tmp_path}/o"])
    assert f"error: PREDICTIONS_FILE: {path}" in err and match in err, err
    assert not (tmp_path / "o").exists()


def _nan_inside(system, k):
    w = np.zeros((system.T, k, system.layout.n))
    w[3, 1] = np.nan
    return {"w": w}


def _raises(system, k):
    raise RuntimeError("no forecast today")


BAD_FORECASTERS = {  # name -> (the forecaster, what the one line says after its name)
    "none": (lambda system, k: {"w": None}, "field 'w' holds Python objects, not numbers"),
    "nan": (_nan_inside, "field 'w' is not finite inside the episode"),
    "shape": (lambda system, k: {"w": np.zeros((system.T, k))}, "field 'w' has shape (20, 5); this system and "
                                                                 "horizon need [20, >= 5, 2]"),
    "short": (lambda system, k: {"w": np.zeros((system.T, k - 1, 2))}, "field 'w' has shape (20, 4, 2)"),
    "unknown": (lambda system, k: {"v": np.zeros((system.T, k, 2))}, "v are not fields of the data"),
    "ragged": (lambda system, k: {"w": [[0.0], [0.0, 1.0]]}, "field 'w' is not an array"),
    "empty": (lambda system, k: {}, "gives no predicted field"),
    "raises": (_raises, "fields at horizon 5 raised RuntimeError: no forecast today"),
}


@pytest.mark.parametrize("bad", BAD_FORECASTERS)
def test_a_forecaster_whose_fields_a_file_would_refuse_is_one_line_before_any_is_written(tmp_path, capsys,
                                                                                       monkeypatch, bad):
    import run_export_predictions

    forecaster, match = BAD_FORECASTERS[bad]
    module = type(sys)("bad_forecasters")
    module.forecast = forecaster
    monkeypatch.setitem(sys.modules, "bad_forecasters", module)
    err = _refused(capsys, run_export_predictions.main, ["--system=ltv", "--episode_length=20", "--lookahead=5",
                                                         "--predictions=bad_forecasters:forecast",
                                                         f"--out_dir={tmp_path}/o"])
    assert f"error: PREDICTIONS 'bad_forecasters:forecast': {match}" in err, err
    assert not (tmp_path / "o").exists()


def test_a_forecaster_of_ones_own_in_another_folder_and_its_file_give_the_same_grid(tmp_path, monkeypatch):
    """A forecaster module outside the repository, found from the current folder; its forecasts as a file."""
    (tmp_path / "my_forecasts.py").write_text(
        "import numpy as np\n\n\n"
        "def yesterday(system, k):\n"
        "    last = np.vstack([np.zeros((1, system.layout.n)), system.w[:-1]])\n"
        "    return {'w': np.repeat(last[:, None, :], k, axis=1)}\n")
    monkeypatch.chdir(tmp_path)
    try:
        run_ltv_with_param_noise.main([*TINY, "--predictions=my_forecasts:yesterday", "--out_dir=own"])
    finally:
        sys.modules.pop("my_forecasts", None)
    system = ltv_system.make_system(T, 100)
    from_file.write(tmp_path / "yesterday.npz", **forecasters.persistence(system, 8))
    run_ltv_with_param_noise.main([*TINY, "--predictions=file", "--predictions_file=yesterday.npz",
                                   "--out_dir=file"])
    own, read = pd.read_csv(tmp_path / "own/results.csv"), pd.read_csv(tmp_path / "file/results.csv")
    assert list(own.columns[:3]) == ["predictions", "horizon", "seed"]
    assert list(own["predictions"]) == ["my_forecasts:yesterday"] * 2 and list(own["horizon"]) == [3, 8]
    assert list(read["predictions"]) == ["file:yesterday.npz"] * 2
    np.testing.assert_allclose(read["regret"], own["regret"], rtol=1e-12)
    assert (own["regret"] > 0).all()


def test_a_changed_predictions_file_makes_the_folder_stale(tmp_path, capsys):
    system = ltv_system.make_system(T, 100)
    path = tmp_path / "p.npz"
    from_file.write(path, **forecasters.persistence(system, 8))
    argv = [*TINY, "--predictions=file", f"--predictions_file={path}", f"--out_dir={tmp_path}/out"]
    run_ltv_with_param_noise.main(argv)
    capsys.readouterr()
    from_file.write(path, w=0.5 * forecasters.persistence(system, 8)["w"])
    with pytest.raises(SystemExit):
        run_ltv_with_param_noise.main(argv)
    assert f"made from other inputs (PREDICTIONS_FILE {path} changed since)" in capsys.readouterr().err


def test_a_predictor_class_of_ones_own_runs_the_curve_script_with_its_own_axis(tmp_path):
    run_ltv_dynamic_regret_curve_analysis.main(["--predictions=examples.forecasters:Blend", "--noise_seeds=200",
                                                "--episode_lengths=20,40", "--horizon_ratios=1.0",
                                                f"--out_dir={tmp_path}"])
    table = pd.read_csv(tmp_path / "results.csv")
    assert list(table.columns[:5]) == ["blend", "horizon_ratio", "episode_length", "horizon", "seed"]
    assert len(table) == 2 * len(forecasters.WEIGHTS)
    truth = table[table["blend"] == 0.0]
    assert np.all(np.abs(truth["regret"]) < 1e-9 * truth["opt_cost"])  # the whole episode predicted exactly: OPT
    assert (table[table["blend"] == 1.0]["regret"] > truth["regret"].max()).all()


@pytest.mark.parametrize("lengths, swept", [("20,40", "(20, 40)"), ("40", "(40,)")])
def test_the_curve_script_refuses_a_predictions_file_for_other_episode_lengths_naming_the_way_out(tmp_path, capsys,
                                                                                                  lengths, swept):
    from_file.write(tmp_path / "w.npz", w=np.zeros((20, 20, 2)))
    argv = ["--predictions=file", f"--predictions_file={tmp_path / 'w.npz'}", "--noise_seeds=200",
            "--horizon_ratios=0.5,1.0", f"--out_dir={tmp_path}/o"]
    err = _refused(capsys, run_ltv_dynamic_regret_curve_analysis.main, [*argv, f"--episode_lengths={lengths}"])
    assert "error: PREDICTIONS: 'file' predicts episodes of T = 20 steps only and EPISODE_LENGTHS sweeps " \
           f"{swept}: give --episode_lengths=20" in err, err
    assert "or run the grid script run_ltv_with_param_noise.py" in err and not (tmp_path / "o").exists()
    run_ltv_dynamic_regret_curve_analysis.main([*argv, "--episode_lengths=20"])  # the way out
    assert list(pd.read_csv(tmp_path / "o/results.csv")["horizon"]) == [10, 20]


def test_a_predictor_that_gives_the_wrong_batch_is_named(monkeypatch):
    class Wrong:
        seeded, axes = True, {"level": (1, 2)}

        def __init__(self, s):
            pass

        def predict(self, truth, k, seeds):
            return noise_models.noisy_predictions(truth.system, k, ("full",), (0.1,), seeds)

    module = type(sys)("wrong_predictor")
    module.Wrong = Wrong
    monkeypatch.setitem(sys.modules, "wrong_predictor", module)
    s = settings(PREDICTIONS="wrong_predictor:Wrong")
    with pytest.raises(config.ConfigError, match=r"predict gave batch \(1, 1, 1\), horizon 3; expected "
                                                  r"ltv_system.Predictions of batch \(2, 1\)"):
        experiment.check_predictor(s, T, (3,))


def test_the_adaptive_controllers_run_on_a_predictor_of_ones_own(tmp_path, capsys):
    """Persistence on the GAPS benchmark (a plant) and the blend on the paper's system (windows), by import path."""
    import run_adaptive_horizon

    run_adaptive_horizon.main(["--predictions=examples.forecasters:persistence", "--episode_length=2000",
                               "--controllers=fixed,best-fixed,gaps,least-squares", f"--out_dir={tmp_path}/plant"])
    plant = pd.read_csv(tmp_path / "plant/results.csv").set_index("controller")
    assert list(plant.columns[:3]) == ["predictions", "seed", "episode"]
    assert (plant["predictions"] == "examples.forecasters:persistence").all()
    assert plant.loc["best-fixed", "regret"] == plant.filter(like="fixed-", axis=0)["regret"].min()
    run_adaptive_horizon.main(["--predictions=examples.forecasters:Blend", "--system=ltv", "--terminal_cost=myopic",
                               "--controllers=fixed,averaged,corrected,gaps", "--horizons=1,5,10",
                               "--episode_length=100", "--system_seed=100", f"--out_dir={tmp_path}/windows"])
    windows = pd.read_csv(tmp_path / "windows/results.csv")
    exact = windows[windows["blend"] == 0.0].set_index("controller")["regret"]
    grid = experiment.predict(settings(NOISE_TYPES=("disturbance",), NOISE_STRENGTHS=(0.0,)),
                              ltv_system.make_system(100, 100), 10, (0,))
    fixed10 = mpc.evaluate(ltv_system.make_system(100, 100), mpc.solve_opt(ltv_system.make_system(100, 100)),
                           mpc.run_mpc(ltv_system.make_system(100, 100), grid))["regret"].item()
    assert exact["fixed-10"] == pytest.approx(fixed10, rel=1e-12)  # exact predictions: the noise models' eps = 0
    for rule in ("averaged", "corrected"):  # nothing to correct: the exact predictions (averaged was NaN before)
        assert exact[rule] == pytest.approx(fixed10, rel=1e-12)
    capsys.readouterr()
    for argv, match in [(["--noise_strengths=0.1"], "NOISE_STRENGTHS: does not apply with PREDICTIONS "
                                                     "'examples.forecasters:persistence'"),
                        (["--controllers=oracle-statistics"], "'oracle-statistics' needs the second moments of the "
                                                              "errors, which PREDICTIONS")]:
        with pytest.raises(SystemExit):
            run_adaptive_horizon.main(["--predictions=examples.forecasters:persistence", *argv,
                                       f"--out_dir={tmp_path}/refused"])
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and match in err, err
    assert not (tmp_path / "refused").exists()


def test_a_predictor_that_raises_anything_is_one_line_naming_it(monkeypatch):
    class Broken:
        seeded, axes = True, {"level": (1,)}

        def __init__(self, s):
            raise KeyError("SETTING")

        def predict(self, truth, k, seeds):
            raise AssertionError("never called")

    module = type(sys)("broken_predictor")
    module.Broken = Broken
    monkeypatch.setitem(sys.modules, "broken_predictor", module)
    with pytest.raises(config.ConfigError, match=r"PREDICTIONS 'broken_predictor:Broken': making it raised KeyError: "
                                                  r"'SETTING' \(a predictor refuses settings with ValueError\)"):
        experiment.check_predictor(settings(PREDICTIONS="broken_predictor:Broken"), T, (3,))


def _install(monkeypatch, name, **members):
    """A plug-in module ``name`` holding ``members``, importable for the test's duration; its first member's path."""
    monkeypatch.setattr(experiment, "_PREDICTORS", {})  # none made of another test's module of this name
    module = type(sys)(name)
    vars(module).update(members)
    monkeypatch.setitem(sys.modules, name, module)
    return f"{name}:{next(iter(members))}"


def _exact(truth, k, seeds):
    """Exact predictions of horizon k, batch [1, len(seeds)]."""
    return predictions.broadcast(predictions.from_fields(truth, k, {}, "exact"), (1, len(seeds)))


def _failing(failure, horizons):
    """A predictor of one axis that fails at ``horizons`` (``failure``: how) and predicts exactly elsewhere."""

    def predict(self, truth, k, seeds):
        if k not in horizons:
            return _exact(truth, k, seeds)
        if failure == "raises":
            raise KeyError("LEVEL")
        if failure == "refuses":
            raise ValueError("LEVEL: no forecast this short")
        return _exact(truth, k, seeds + seeds)  # a batch of twice the seeds

    return type("Failing", (), {"seeded": False, "axes": {"level": (1,)}, "__init__": lambda self, s: None,
                                "predict": predict})


SCRIPTS = {  # a run whose horizons are 3 and 8, on 20 steps of the paper's system
    "grid": (run_ltv_with_param_noise.main, TINY),
    "curve": (run_ltv_dynamic_regret_curve_analysis.main, ["--episode_lengths=20", "--horizon_ratios=0.15,0.4",
                                                            "--noise_seeds=200"]),
    "adaptive": (run_adaptive_horizon.main, ["--system=ltv", "--terminal_cost=myopic", "--system_seed=100",
                                             "--controllers=fixed", "--horizons=3,8", "--episode_length=20"]),
    "compute front": (run_compute_front.main, [*TINY, "--repeats=1"]),
}
FAILURES = {"raises": r"predict at horizon 3 raised KeyError: 'LEVEL'",
            "refuses": r"at horizon 3: LEVEL: no forecast this short",
            "gives the wrong batch": r"predict gave batch \(1, 2\), horizon 3; expected .* batch \(1, 1\) .* horizon 3"}


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("failure", FAILURES)
def test_a_predictor_that_fails_at_the_smallest_horizon_is_refused_before_any_work(tmp_path, capsys, monkeypatch,
                                                                                    script, failure):
    path = _install(monkeypatch, "failing_predictor", Failing=_failing(failure, (3,)))
    main, argv = SCRIPTS[script]
    err = _refused(capsys, main, [*argv, f"--predictions={path}", f"--out_dir={tmp_path}/out"])
    assert re.search(rf"^error: PREDICTIONS 'failing_predictor:Failing'.*{FAILURES[failure]}", err), err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("main, argv, done", [
    (run_ltv_with_param_noise.main, [*TINY[1:], "--horizons=3,5,8"], "horizon_0003"),
    (run_ltv_dynamic_regret_curve_analysis.main, ["--episode_lengths=20", "--horizon_ratios=0.15,0.25,0.4",
                                                  "--noise_seeds=200"], "T_0020_ratio_0.15"),
], ids=["grid", "curve"])
def test_a_predictor_that_fails_during_the_sweep_is_one_line_naming_the_horizon_and_keeps_the_chunks(
        tmp_path, capsys, monkeypatch, main, argv, done):
    """Tried at horizons 3 and 8, it fails at 5, after the chunk of horizon 3 is saved."""
    path = _install(monkeypatch, "failing_predictor", Failing=_failing("raises", (5,)))
    err = _refused(capsys, main, [*argv, f"--predictions={path}", f"--out_dir={tmp_path}/out"])
    assert err.startswith("error: PREDICTIONS 'failing_predictor:Failing': predict at horizon 5 raised KeyError: "
                          f"'LEVEL'; 1 of 3 chunks are saved in {tmp_path}/out/chunks/"), err
    assert (tmp_path / "out" / "chunks" / f"{done}.json").is_file()


def test_a_forecaster_that_fails_in_a_chunk_of_the_adaptive_sweep_is_one_line_naming_the_horizon(
        tmp_path, capsys, monkeypatch):
    """A forecaster gives each chunk its entry alone (experiment.predict_entry): it fails at horizon 5 there."""

    def forecast(system, k):
        if k == 5:
            raise ZeroDivisionError("no forecast")
        return {"w": np.repeat(system.w[:, None, :], k, axis=1)}

    path = _install(monkeypatch, "failing_forecaster", forecast=forecast)
    with pytest.raises(SystemExit) as exit_:
        run_adaptive_horizon.main([*SCRIPTS["adaptive"][1], "--horizons=3,5,8", f"--predictions={path}",
                                   f"--out_dir={tmp_path}/out"])
    err = capsys.readouterr().err.splitlines()[-1]  # after the chunks' progress bar
    assert exit_.value.code == 2, err
    assert err.startswith("error: PREDICTIONS 'failing_forecaster:forecast': fields at horizon 5 raised "
                          "ZeroDivisionError: no forecast; 0 of 1 chunks are saved"), err


@pytest.mark.parametrize("axes, match", [
    *[({column: (1.0, 2.0)}, rf"its axis '{column}' is a column of the scripts' results")
      for column in ("horizon", "seed", "cost", "controller", "regret", "u_max")],  # u_max: the system's own column
    ({"level": ("0.1", "0.2")}, r"the strings of its axis 'level' read back from a results table as \(0.1, 0.2\)"),
    ({"level": ("NA",)}, r"the strings of its axis 'level' read back .* \(nan,\)"),
    ({"level": (1, "a")}, r"the values of its axis 'level' must be all strings, all booleans or all numbers"),
    ({"level": ((1, 2),)}, r"the values of its axis 'level' must be all strings"),
    ({"level": (0.1, 0.1)}, r"its axis 'level' has duplicated values: \(0.1, 0.1\)"),
    ({"level": (0.1, float("nan"))}, r"its axis 'level' holds NaN"),
    ({"level": [0.1]}, r"its axes must be a dict of column names to non-empty tuples"),
])
def test_predictor_axes_that_a_results_table_cannot_hold_are_refused_naming_the_axis(monkeypatch, axes, match):
    predictor = type("Axes", (), {"seeded": True, "axes": axes, "__init__": lambda self, s: None, "predict": _exact})
    path = _install(monkeypatch, "axes_predictor", Axes=predictor)
    with pytest.raises(config.ConfigError, match=rf"^PREDICTIONS 'axes_predictor:Axes': {match}"):
        experiment.predictor(settings(PREDICTIONS=path))


def test_the_columns_of_every_scripts_results_are_declared(tmp_path):
    """Each script's chunk, with every controller on a plant: its columns beside the axes are RESULT_COLUMNS or the
    system's own."""
    s = settings(EPISODE_LENGTH=20, OUT_DIR=str(tmp_path), HORIZONS=(3,), TOLERANCE=0.05)
    axes, own = set(experiment.prediction_axes(s)), set(experiment.system_columns(s))
    tables = [run_ltv_with_param_noise.horizon_chunk(s, 3, False)[0],
              run_ltv_dynamic_regret_curve_analysis.length_chunk(dict(s, EPISODE_LENGTHS=(20,), NOISE_SEEDS=(7,)),
                                                                (20, 0.2), False)[0]]
    front = run_compute_front.horizon_chunk(dict(s, BACKENDS=("riccati",), REGRET_BACKEND="", TIMING_SEEDS=1,
                                                 TIMING_STRENGTH=0.3, REPEATS=1, TIMING_SECONDS=0.0), 3)
    tables += [front, compute_front.with_cpu(front, tuple(axes), 0.05)]
    plant = config.configure(vars(run_adaptive_horizon), ["--episode_length=100", "--horizons=0,2",
                                                          f"--out_dir={tmp_path}/a"], None, experiment.system_defaults,
                             experiment.plug_in_parameters)
    every = tuple(name for name in controllers.REGISTRY
                  if controllers.refused("fixed-0" if name == "fixed" else name, run_adaptive_horizon.context(plant))
                  is None)
    assert "hedge" in every and "adaptive-hedge" in every
    table, _ = run_adaptive_horizon.chunk(dict(plant, CONTROLLERS=every), "disturbance", 0.025)
    tables.append(table)
    for table in tables:
        assert set(table.columns) - axes - own <= set(experiment.RESULT_COLUMNS), set(table.columns)


@pytest.mark.parametrize("inputs, match", [
    (("PREDICTIONS_FILE", "LEVEL_FILE"), r"its inputs name 'LEVEL_FILE', which is not a setting of this run"),
    ("PREDICTIONS_FILE", r"its inputs must be a tuple of names of settings, got 'PREDICTIONS_FILE'"),
])
def test_a_predictor_whose_inputs_name_no_setting_is_refused_naming_it(monkeypatch, inputs, match):
    predictor = type("Reads", (), {"seeded": True, "axes": {"level": (1,)}, "inputs": inputs,
                                   "__init__": lambda self, s: None, "predict": _exact})
    path = _install(monkeypatch, "reading_predictor", Reads=predictor)
    with pytest.raises(config.ConfigError, match=rf"^PREDICTIONS 'reading_predictor:Reads': {match}"):
        experiment.predictor(settings(PREDICTIONS=path))


class _Unsayable(Exception):
    def __str__(self):
        raise RuntimeError("no message")


class _Base(BaseException):
    pass


RAISED = {"SystemExit(0)": (SystemExit(0), "SystemExit: 0"), "a BaseException": (_Base("odd"), "_Base: odd"),
          "an unsayable exception": (_Unsayable(), r"_Unsayable: \(its message cannot be shown\)")}


@pytest.mark.parametrize("raised", RAISED)
@pytest.mark.parametrize("part", ["making it", "predict at horizon 3"])
def test_anything_a_predictor_raises_is_one_line_naming_it(monkeypatch, part, raised):
    error, shown = RAISED[raised]

    def fail(*arguments):
        raise error

    members = {"seeded": True, "axes": {"level": (1,)}, "__init__": lambda self, s: None, "predict": _exact}
    members["__init__" if part == "making it" else "predict"] = fail
    path = _install(monkeypatch, "raising_predictor", Raising=type("Raising", (), members))
    with pytest.raises(config.ConfigError, match=rf"^PREDICTIONS 'raising_predictor:Raising': {part} raised {shown}"):
        experiment.check_predictor(settings(PREDICTIONS=path), T, (3,))


def test_ctrl_c_in_a_plug_in_stays_an_interrupt():
    def interrupted():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        config.plug_in("PREDICTIONS 'mine'", interrupted)
