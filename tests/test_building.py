"""The building on real weather (systems/building.py) and the weather forecasters (predictions/weather.py)."""

import json
import socket
import warnings

import numpy as np
import pandas as pd
import pytest
from statsmodels.tsa.holtwinters import ExponentialSmoothing

import experiment
import mpc
import predictions
from predictions import weather as pw
import run_ltv_with_param_noise
from systems import building

START_DAY = 20  # a January week: heating, low sun
SETTINGS = {"SYSTEM": "building", "START_DAY": START_DAY, "SYSTEM_SEED": 100, "BACKEND": "riccati", "U_MAX": np.inf,
            "TERMINAL_COST": "myopic", "PREDICTIONS": "weather", "FORECASTERS": tuple(pw.FORECASTERS),
            "HISTORY_DAYS": 14, "MAX_LOOKAHEAD": 30, "FORECAST_CACHE_DIR": ""}
T_SHORT = 120  # five days of forecasts for the relations below


@pytest.fixture(scope="module")
def year_weather():
    return building.weather(SETTINGS, T_SHORT)


@pytest.fixture(scope="module")
def made(year_weather):
    """Every forecaster's forecasts ``[T_SHORT, 30, 2]`` from day START_DAY (no disk cache)."""
    return {name: pw.forecasts(name, year_weather, T_SHORT, 30, 14) for name in pw.FORECASTERS}


def test_the_weather_is_the_tmy3_year_read_offline(monkeypatch):
    def no_network(*args, **kwargs):
        raise AssertionError("the weather was fetched from the network")

    monkeypatch.setattr(socket, "socket", no_network)
    building._record.cache_clear()
    record, times, location, sun = building._record()
    assert building.WEATHER_FILE.name == "723170TYA.CSV" and building.WEATHER_FILE.parent.name == "data"
    assert record.shape == (8760, 2) and len(times) == 8760 and np.all(np.isfinite(record))
    temperature, ghi = record.T
    assert -25 < temperature.min() < -5 and 30 < temperature.max() < 42 and 10 < temperature.mean() < 20
    assert ghi.min() == 0.0 and 800 < ghi.max() < 1200
    assert np.all(ghi[sun["zenith"] > 96] == 0.0)  # no sun (at the middle of the hour), no irradiance
    assert temperature[:31 * 24].mean() < temperature[181 * 24:212 * 24].mean() - 15  # January against July
    assert (location.latitude, location.longitude) == (36.1, -79.95)


def test_the_conductances_are_the_derivation_of_the_docstring():
    h = building.conductances()
    assert h["H_w"] == 36.0 and h["H_ve"] == pytest.approx(21.6) and h["H_is"] == pytest.approx(745.2)
    assert h["H_ms"] == pytest.approx(1092.0) and h["H_em"] == pytest.approx(52.2086, abs=1e-4)
    H_op = 0.514 * 63.6 + 0.318 * 48 + 0.039 * 48
    assert 1 / (1 / H_op - 1 / h["H_ms"]) == pytest.approx(h["H_em"])


def test_the_data_of_a_week_have_the_interfaces_shapes():
    system = building.make_system(SETTINGS, 168)
    assert (system.layout.n, system.layout.m, system.T, system.variant) == (2, 1, 168, "paper-text")
    assert system.A.shape == (168, 2, 2) and system.B.shape == (168, 2, 1) and system.w.shape == (168, 2)
    assert system.Q.shape == (169, 2, 2) and system.R.shape == (168, 1, 1)
    hours = 24 * START_DAY + np.arange(169)
    occupied, peak = building.schedule(hours)
    np.testing.assert_array_equal(system.Q[:, 0, 0], np.where(occupied, 1.0, building.SETBACK_WEIGHT))
    assert system.Q[:, 1, 1].max() == 0.0 and np.all(system.xbar[:, 0] == 1.0)
    assert set(np.unique(system.R)) == {building.ENERGY_WEIGHT, building.ENERGY_WEIGHT * building.PEAK_PRICE}
    assert occupied.sum() == 50 and peak.sum() == 30  # day 20 a Sunday (day 0 a Monday): 5 weekdays
    prefix = building.make_system(SETTINGS, 24)
    np.testing.assert_array_equal(prefix.w, system.w[:24])


def _hand_step(x, u, theta_e, phi_sol, substeps=36000):
    """One hour of the 5R1C network with the air's capacity, by forward Euler in 0.1 s steps, from the docstring."""
    h = building.conductances()
    C_a, C_m = 1.2 * 1005.0 * 129.6, 165000.0 * 48
    phi_int = 200.0
    phi_ia = 0.5 * phi_int
    phi_m = h["A_m"] / h["A_t"] * (0.5 * phi_int + phi_sol)
    phi_st = (1 - h["A_m"] / h["A_t"] - h["H_w"] / (9.1 * h["A_t"])) * (0.5 * phi_int + phi_sol)
    theta_a, theta_m = x[0] + 20.0, x[1] + 20.0
    dt = 3600.0 / substeps
    for _ in range(substeps):
        theta_s = ((h["H_is"] * theta_a + h["H_ms"] * theta_m + h["H_w"] * theta_e + phi_st)
                   / (h["H_is"] + h["H_ms"] + h["H_w"]))
        da = (h["H_ve"] * (theta_e - theta_a) + h["H_is"] * (theta_s - theta_a) + phi_ia + 1000.0 * u) / C_a
        dm = (h["H_em"] * (theta_e - theta_m) + h["H_ms"] * (theta_s - theta_m) + phi_m) / C_m
        theta_a, theta_m = theta_a + dt * da, theta_m + dt * dm
    return np.array([theta_a - 20.0, theta_m - 20.0])


def test_one_hour_of_the_model_is_the_network_integrated_by_hand():
    hour = 24 * START_DAY + 12  # noon: the sun on the window
    theta_e, ghi = building._record()[0][hour]
    phi_sol = float(building.solar_gain(ghi, np.array(hour)))
    assert 500.0 < phi_sol < 8000.0
    system = building.make_system(SETTINGS, 13)
    x, u = np.array([0.5, -1.0]), 1.5
    exact = system.A[12] @ x + system.B[12, :, 0] * u + system.w[12]
    np.testing.assert_allclose(exact, _hand_step(x, u, theta_e, phi_sol), atol=2e-3)


def test_the_steady_state_is_that_of_the_iso_13790_network():
    """Constant weather and power: the fixed point of the hourly model solves the network without capacities."""
    A, B, E, _, _, _ = building.matrices()
    h = building.conductances()
    theta_e, phi_sol, u = -5.0, 1000.0, 2.0
    x_star = np.linalg.solve(np.eye(2) - A, B[:, 0] * u + E @ [theta_e - 20.0, phi_sol, 200.0])
    # ISO 13790 C.2 at rest: the nodes (air, surface, mass), every heat flow balanced.
    to_m, to_s = h["A_m"] / h["A_t"], 1 - h["A_m"] / h["A_t"] - h["H_w"] / (9.1 * h["A_t"])
    M = np.array([[h["H_ve"] + h["H_is"], -h["H_is"], 0.0],
                  [-h["H_is"], h["H_is"] + h["H_ms"] + h["H_w"], -h["H_ms"]],
                  [0.0, -h["H_ms"], h["H_ms"] + h["H_em"]]])
    q = np.array([h["H_ve"] * theta_e + 100.0 + 1000.0 * u, h["H_w"] * theta_e + to_s * (100.0 + phi_sol),
                  h["H_em"] * theta_e + to_m * (100.0 + phi_sol)])
    theta_air, _, theta_m = np.linalg.solve(M, q)
    np.testing.assert_allclose(x_star + 20.0, [theta_air, theta_m], rtol=1e-12)


def test_bounded_power_is_respected_and_costs_more():
    s = dict(SETTINGS, U_MAX=1.0, BACKEND="batched")
    system = building.make_system(s, 48)
    bounded, free = building.solve_opt(s, system), mpc.solve_opt(system)
    assert np.abs(free.u).max() > 1.5 and np.abs(bounded.u).max() <= 1.0 + 1e-6
    assert bounded.cost > free.cost


def test_the_perfect_forecast_is_the_truth_and_the_others_err_as_they_must(made, year_weather):
    rmse = {name: pw.errors(year_weather, forecast)[0] for name, forecast in made.items()}  # [k, 2] each
    assert rmse["perfect"].max() == 0.0
    temperature = {name: r[:, 0] for name, r in rmse.items()}
    assert temperature["persistence"][0] < 0.5 * temperature["persistence"][23]  # 1 h ahead against 24 h
    assert temperature["persistence"][0] < temperature["seasonal-naive"][0]  # an hour old beats a day old
    for fitted in ("holt-winters", "sarimax"):
        assert temperature[fitted][0] < temperature["climatology"][0]  # they follow the last hours
    ghi = {name: r[:, 1] for name, r in rmse.items()}
    assert ghi["seasonal-naive"][11] < ghi["persistence"][11]  # 12 h ahead, day and night swap
    assert ghi["clearsky"][11] < ghi["persistence"][11]
    night = building._record()[3]["zenith"][pw._steps(year_weather.start, T_SHORT, 30, 8760)] > 95
    assert np.all(made["clearsky"][..., 1][night] == 0.0)


def test_no_forecast_sees_the_weather_after_it_is_made(made, year_weather):
    """The weather changed from hour t0 on: no forecast made at or before t0 moves (the perfect one aside)."""
    t0 = year_weather.start + 30  # hour 6 of the second day, inside a day's fit
    record = year_weather.record.copy()
    record[t0:] += np.array([7.0, 100.0])
    changed = pw.Weather(record, year_weather.start, year_weather.times, year_weather.location,
                         year_weather.disturbance)
    for name in pw.FORECASTERS:
        if name == "perfect":
            continue
        again = pw.forecasts(name, changed, 48, 30, 14)
        np.testing.assert_array_equal(again[:31], made[name][:31], err_msg=name)  # made at hours start .. t0
        assert not np.array_equal(again[31:48], made[name][31:48]), name


def test_holt_winters_updates_hour_by_hour_as_statsmodels_filters():
    """The hourly update with the day's weights equals statsmodels' one-step predictions with those weights."""
    y = building._record()[0][:, 0]
    day_start, history = 24 * START_DAY, 14
    origins = day_start + np.array([0, 7, 23])
    mine = pw._holt_winters_day(y, history, day_start, origins, 1)[:, 0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = ExponentialSmoothing(y[day_start - 24 * history:day_start], seasonal="add", seasonal_periods=24,
                                   initialization_method="estimated").fit()
        known = ExponentialSmoothing(y[day_start - 24 * history:origins[-1] + 1], seasonal="add", seasonal_periods=24,
                                     initialization_method="known", initial_level=fit.params["initial_level"],
                                     initial_seasonal=fit.params["initial_seasons"]).fit(
            smoothing_level=fit.params["smoothing_level"], smoothing_seasonal=fit.params["smoothing_seasonal"],
            optimized=False)
    np.testing.assert_allclose(mine, known.fittedvalues[origins - (day_start - 24 * history)], rtol=1e-10)


def test_the_fitted_forecasts_are_kept_on_disk_and_a_damaged_file_is_remade(tmp_path, year_weather):
    first = pw.forecasts("holt-winters", year_weather, 24, 6, 14, tmp_path)
    (path,) = tmp_path.glob("holt-winters-*.npz")
    pw._MADE.clear()
    seconds = pw.FIT_SECONDS["holt-winters"]
    np.testing.assert_array_equal(pw.forecasts("holt-winters", year_weather, 24, 6, 14, tmp_path), first)
    assert pw.FIT_SECONDS["holt-winters"] == seconds  # read, not fitted
    with np.load(path, allow_pickle=False) as data:
        arrays = dict(data)
    np.savez(path, **{**arrays, "forecast": arrays["forecast"] + 1.0})  # a changed array, its old checksum
    pw._MADE.clear()
    np.testing.assert_array_equal(pw.forecasts("holt-winters", year_weather, 24, 6, 14, tmp_path), first)
    assert pw.FIT_SECONDS["holt-winters"] > seconds


def test_the_predicted_disturbance_comes_from_the_forecast_weather(made, year_weather):
    s = dict(SETTINGS, FORECASTERS=("perfect", "persistence"))
    system = experiment.make_system(s, T_SHORT)
    got = experiment.predict(s, system, 6, (0,))
    assert experiment.prediction_axes(s) == {"forecaster": ("perfect", "persistence")}
    w = got.dense()["w"]  # [forecasters, seeds, T, k, n]
    inside = np.arange(T_SHORT)[:, None] + np.arange(6)[None, :] < T_SHORT
    steps = np.minimum(np.arange(T_SHORT)[:, None] + np.arange(6), T_SHORT - 1)
    np.testing.assert_allclose(w[0, 0][inside], system.w[steps][inside], rtol=1e-12, atol=1e-12)
    hours = year_weather.start + steps
    expected = building.disturbance(made["persistence"][:, :6], hours)
    np.testing.assert_allclose(w[1, 0][inside], expected[inside], rtol=1e-12, atol=1e-12)


def test_a_week_runs_through_the_grid_script_with_every_forecaster(tmp_path, capsys):
    argv = ["--system=building", "--predictions=weather", "--seeds=200", "--horizons=1,24", f"--start_day={START_DAY}",
            f"--out_dir={tmp_path}/out"]
    run_ltv_with_param_noise.main(argv)
    kept = sorted((tmp_path / "out/forecasts").glob("*.npz"))  # the fitted forecasts are the study's own
    assert [p.name.split("-")[0] for p in kept] == ["holt", "sarimax"]
    files = json.loads((tmp_path / "out/settings.json").read_text())["results"]["files"]
    assert {f"forecasts/{p.name}" for p in kept} <= set(files)
    kept[1].write_bytes(kept[0].read_bytes())  # one forecaster's file copied over another's
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        run_ltv_with_param_noise.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and f"{kept[1]} does not match its recorded checksum" in err
    table = pd.read_csv(tmp_path / "out/results.csv")
    assert list(table.columns[:3]) == ["forecaster", "horizon", "seed"] and len(table) == 2 * len(pw.FORECASTERS)
    assert (table["episode_length"] == 168).all() and (table["start_day"] == START_DAY).all()
    assert not table["diverged"].any() and (table["regret"] > -1e-9).all()
    regret = table.pivot(index="forecaster", columns="horizon", values="regret")
    assert regret.loc["perfect", 24] < regret.loc["perfect", 1] and regret.loc["perfect", 24] < 1e-2
    assert (regret.drop("perfect") > regret.loc["perfect"]).all().all()


def test_a_forecast_file_of_another_key_or_damaged_is_refitted_and_a_stale_one_is_not_read(tmp_path, monkeypatch,
                                                                                         capsys, year_weather):
    calls = []

    def counted(weather, T, k, history):  # a fitted forecaster that costs nothing, counting its fits
        calls.append(weather.start)
        return pw.persistence(weather, T, k, history) + weather.start

    monkeypatch.setattr(pw, "_MADE", {})
    monkeypatch.setitem(pw.FORECASTERS, "sarimax", counted)
    later = pw.Weather(**{**vars(year_weather), "start": year_weather.start + 24})
    one = pw.forecasts("sarimax", year_weather, 48, 6, 14, tmp_path)
    other = pw.forecasts("sarimax", later, 48, 6, 14, tmp_path)
    paths = sorted(tmp_path.glob("sarimax-*.npz"), key=lambda p: p.stat().st_mtime_ns)
    assert len(calls) == 2 and len(paths) == 2
    paths[1].write_bytes(paths[0].read_bytes())  # the first episode's file copied over the second's
    pw._MADE.clear()
    np.testing.assert_array_equal(pw.forecasts("sarimax", later, 48, 6, 14, tmp_path), other)
    assert len(calls) == 3 and f"{paths[1]} fails its check" in capsys.readouterr().err
    np.testing.assert_array_equal(pw.forecasts("sarimax", year_weather, 48, 6, 14, tmp_path), one)
    assert len(calls) == 3  # the first episode's own file is read
    pw._MADE.clear()
    paths[0].write_bytes(paths[0].read_bytes()[:-40])  # truncated
    np.testing.assert_array_equal(pw.forecasts("sarimax", year_weather, 48, 6, 14, tmp_path), one)
    assert len(calls) == 4
    pw._MADE.clear()
    monkeypatch.setattr(pw, "_code", lambda: {"source": "edited"})  # the forecasters' code changed: another key
    pw.forecasts("sarimax", year_weather, 48, 6, 14, tmp_path)
    assert len(calls) == 5 and len(list(tmp_path.glob("sarimax-*.npz"))) == 3


def test_the_studies_of_a_week_fit_once_reading_the_first_ones_forecasts(tmp_path, monkeypatch, capsys):
    """FORECASTS_FROM: the grid study fits and keeps its forecasts; the online run and the export read them there,
    writing nothing of theirs, with the bytes of fitting their own; a damaged file there is said and fitted here."""
    import run_adaptive_horizon
    import run_export_predictions

    calls = []

    def counted(weather, T, k, history):  # a fitted forecaster that costs nothing, counting its fits
        calls.append(weather.start)
        return pw.persistence(weather, T, k, history) + 0.5

    monkeypatch.setattr(pw, "_MADE", {})
    monkeypatch.setattr(pw, "_BORROWED", set())
    monkeypatch.setitem(pw.FORECASTERS, "sarimax", counted)
    common = ["--system=building", "--predictions=weather", "--forecasters=perfect,sarimax", f"--start_day={START_DAY}"]
    grid = tmp_path / "grid"
    run_ltv_with_param_noise.main([*common, "--seeds=200", "--horizons=1,24", f"--out_dir={grid}"])
    (kept,) = (grid / "forecasts").glob("sarimax-*.npz")
    assert len(calls) == 1

    def online(name, *more):
        pw._MADE.clear(), pw._BORROWED.clear()  # as in a process of its own
        run_adaptive_horizon.main([*common, "--terminal_cost=myopic", "--controllers=fixed,corrected", "--horizons=1,24",
                                   *more, f"--out_dir={tmp_path / name}"])
        return (tmp_path / name / "results.csv").read_bytes()

    own = online("own")
    assert len(calls) == 2 and (tmp_path / "own/forecasts").is_dir()
    assert online("borrowed", f"--forecasts_from={grid}") == own and len(calls) == 2
    assert not (tmp_path / "borrowed/forecasts").exists()
    recorded = json.loads((tmp_path / "borrowed/settings.json").read_text())
    assert recorded["settings"]["FORECASTS_FROM"] == str(grid) and "FORECASTS_FROM" in recorded["inputs"]
    pw._MADE.clear()
    run_export_predictions.main([*common[2:], "--lookahead=24", f"--forecasts_from={grid}",
                                 f"--out_dir={tmp_path}/export"])
    assert len(calls) == 2 and not (tmp_path / "export/forecasts").exists()
    kept.write_bytes(kept.read_bytes()[:-40])  # damaged after its study recorded it
    capsys.readouterr()
    assert online("damaged", f"--forecasts_from={grid}") == own and len(calls) == 3
    assert f"{kept} fails its check" in capsys.readouterr().err
    assert len(list((tmp_path / "damaged/forecasts").glob("sarimax-*.npz"))) == 1  # fitted here, kept here


def _refused(capsys, argv):
    with pytest.raises(SystemExit) as exit_:
        run_ltv_with_param_noise.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("argv, match", [
    (["--start_day=364"], "START_DAY: day 364 plus 168 h runs past the weather's end (hour 8760); the last start "
                          "for 168 h is day 358"),
    (["--start_day=365"], "START_DAY: 365 is outside the allowed range [0, 364]"),
    (["--start_day=3"], "START_DAY: the forecasters fit on the HISTORY_DAYS = 14 days before each day; the episode "
                        "starts on day 3"),
    (["--horizons=169"], "HORIZONS: 169 is outside the allowed range [1, 168]"),
    (["--horizons=24,120"], "HORIZONS: horizon 120 h is past MAX_LOOKAHEAD = 100 h of the weather forecasts"),
    (["--forecasters=persistence,tomorrow"], "FORECASTERS: 'tomorrow' is not a forecaster; choose distinct ones of "
                                             "perfect, persistence"),
    (["--forecasters=()"], "FORECASTERS: must not be empty; choose distinct ones of perfect, persistence"),
    (["--u_max=2"], "BACKEND: the riccati backend solves the unbounded building only (U_MAX = inf)"),
    (["--forecasts_from=/nonexistent/week"], "FORECASTS_FROM: /nonexistent/week is not a finished study with "
                                             "forecasts"),
])
def test_bad_input_is_refused_in_one_line_before_any_work(tmp_path, capsys, argv, match):
    out = tmp_path / "out"
    err = _refused(capsys, ["--system=building", "--predictions=weather", "--seeds=200", *argv,
                            f"--forecast_cache_dir={tmp_path}/cache", f"--out_dir={out}"])
    assert match in err
    assert not out.exists() and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("under", ["", "/sub"], ids=["the folder", "a parent"])
def test_a_file_named_as_the_forecast_cache_folder_is_one_line_before_any_work(tmp_path, capsys, under):
    (tmp_path / "file").write_text("not a folder")
    err = _refused(capsys, ["--system=building", "--predictions=weather", "--seeds=200", "--forecasters=holt-winters",
                            f"--forecast_cache_dir={tmp_path}/file{under}", f"--out_dir={tmp_path}/out"])
    assert f"FORECAST_CACHE_DIR: {tmp_path}/file{f' (of {tmp_path}/file/sub)' if under else ''} is a file, not a " \
           "folder to keep the forecasts in; give a folder, or --forecast_cache_dir= to keep them in memory only" in err
    assert not (tmp_path / "out").exists()


def test_an_empty_forecast_cache_folder_keeps_the_fitted_forecasts_in_memory_only(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_ltv_with_param_noise.main(["--system=building", "--predictions=weather", "--seeds=200", "--horizons=1,6",
                                   "--episode_length=24", "--forecasters=holt-winters", "--forecast_cache_dir=",
                                   "--out_dir=out"])
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["out", "results.csv", "settings.json", "trajectories.npz"]


def test_a_system_without_weather_is_refused_by_the_weather_forecasts(tmp_path, capsys):
    err = _refused(capsys, ["--predictions=weather", "--seeds=200", "--horizons=5", "--episode_length=20",
                            f"--out_dir={tmp_path}/out"])
    assert "PREDICTIONS 'weather' forecasts the weather of a system that has one" in err


def test_the_truth_of_a_system_without_weather_has_none():
    s = {"SYSTEM": "ltv", "SYSTEM_SEED": 100, "VARIANT": "published"}
    assert experiment.truth(s, experiment.make_system(s, 5)).weather is None
    assert isinstance(experiment.truth(SETTINGS, building.make_system(SETTINGS, 5)), predictions.Truth)


def test_the_forecasts_written_as_predictions_files_run_to_the_same_bytes(tmp_path, capsys):
    """run_export_predictions.py, then --predictions=file: the weather run's rows, but for the label column."""
    import run_export_predictions

    common = [f"--start_day={START_DAY}", f"--forecast_cache_dir={tmp_path}/cache"]
    names = ("persistence", "climatology")
    run_export_predictions.main([*common, f"--forecasters={','.join(names)}", "--lookahead=24",
                                 f"--out_dir={tmp_path}/files"])
    listed = pd.read_csv(tmp_path / "files/predictions.csv")
    assert list(listed["forecaster"]) == list(names) and (listed["lookahead"] == 24).all()
    grid = ["--system=building", f"--start_day={START_DAY}", "--seeds=200", "--horizons=1,6,24"]
    run_ltv_with_param_noise.main([*grid, "--predictions=weather", *common[1:], f"--forecasters={','.join(names)}",
                                   f"--out_dir={tmp_path}/weather"])
    weather = pd.read_csv(tmp_path / "weather/results.csv")
    for name in names:
        run_ltv_with_param_noise.main([*grid, "--predictions=file", f"--predictions_file={tmp_path}/files/{name}.npz",
                                       f"--out_dir={tmp_path}/{name}"])
        read = pd.read_csv(tmp_path / name / "results.csv").drop(columns="predictions")
        own = weather[weather["forecaster"] == name].drop(columns="forecaster").reset_index(drop=True)
        assert read.to_csv(index=False) == own.to_csv(index=False)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        run_export_predictions.main(["--predictions=noise", f"--out_dir={tmp_path}/refused"])
    assert "PREDICTIONS: 'noise' has no predicted fields to write" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()


def _hours(T, k):
    return np.arange(T)[:, None] + np.arange(k)[None, :]


def test_the_building_figures_are_drawn_from_the_runs_and_the_best_horizons_printed(tmp_path, capsys):
    """A winter week of three forecasters (no fitting), its forecast errors, then plot_building.py on them."""
    import plot_building
    import run_export_predictions

    names = "perfect,persistence,climatology"
    run_ltv_with_param_noise.main(["--system=building", "--predictions=weather", f"--forecasters={names}",
                                   f"--start_day={START_DAY}", "--seeds=200", "--horizons=1,6,24",
                                   f"--forecast_cache_dir={tmp_path}/cache", f"--out_dir={tmp_path}/run"])
    run_export_predictions.main([f"--forecasters={names}", f"--start_day={START_DAY}", "--lookahead=24",
                                 f"--forecast_cache_dir={tmp_path}/cache", f"--out_dir={tmp_path}/forecasts"])
    import run_adaptive_horizon

    run_adaptive_horizon.main(["--system=building", "--predictions=weather", f"--forecasters={names}",
                               "--terminal_cost=myopic", f"--start_day={START_DAY}", "--episode_length=168",
                               "--controllers=fixed,best-fixed,corrected,baps,self-tuning-lambda", "--horizons=1,6,24",
                               f"--forecast_cache_dir={tmp_path}/cache", f"--out_dir={tmp_path}/online"])
    online = pd.read_csv(tmp_path / "online/results.csv").set_index(["controller", "forecaster"])["regret"]
    grid = pd.read_csv(tmp_path / "run/results.csv").set_index(["forecaster", "horizon"])["regret"]
    for forecaster in names.split(","):  # the fixed horizons are the grid's episodes
        for k in (1, 6, 24):
            assert online[f"fixed-{k}", forecaster] == pytest.approx(grid[forecaster, k], rel=1e-12)
    with np.load(tmp_path / "forecasts/weather.npz", allow_pickle=False) as drawn:  # what building_week draws
        assert drawn["forecast"].shape == (3, 168, 24, 2) and drawn["observed"].shape == (168 + 24, 2)
        np.testing.assert_array_equal(drawn["forecast"][0], drawn["observed"][_hours(168, 24)])  # perfect: the truth
        assert set(drawn["weight"]) == {1.0, building.SETBACK_WEIGHT}
    errors = pd.read_csv(tmp_path / "forecasts/forecast_errors.csv")
    assert len(errors) == 3 * 2 * 24 and (errors[errors["forecaster"] == "perfect"]["rmse"] == 0).all()
    capsys.readouterr()
    plot_building.main(["--seasons=winter", f"--building_dirs={tmp_path}/run", f"--forecast_dirs={tmp_path}/forecasts",
                        f"--online_dirs={tmp_path}/online",
                        f"--week_dir={tmp_path}/run", "--week_forecasters=perfect,persistence",
                        f"--week_forecast_dir={tmp_path}/forecasts", f"--week_online_dir={tmp_path}/online",
                        "--fan_forecaster=persistence", f"--figure_dir={tmp_path}/fig"])
    out = capsys.readouterr().out
    for name in ("building_regret", "building_forecast_errors", "building_online", "building_week"):
        assert (tmp_path / "fig" / f"{name}.png").is_file() and (tmp_path / "fig" / f"{name}.pdf").is_file()
    assert "k_star" in out and "cost_vs_perfect" in out
    table = pd.read_csv(tmp_path / "run/results.csv")
    best = plot_building.best_horizons({"winter": table}).set_index("forecaster")
    regret = table.pivot(index="forecaster", columns="horizon", values="regret")
    cost = table.pivot(index="forecaster", columns="horizon", values="cost")
    for forecaster in names.split(","):
        k = regret.loc[forecaster].idxmin()
        assert best.loc[forecaster, "k_star"] == k
        assert best.loc[forecaster, "cost_vs_perfect"] == cost.loc[forecaster, k] / cost.loc["perfect"].min()
    assert best.loc["perfect", "cost_vs_perfect"] == 1.0 and (best["cost_vs_perfect"] >= 1.0).all()


def _file(tmp_path, name, w):
    from predictions import from_file

    from_file.write(tmp_path / name, w=w)
    return f"--predictions_file={tmp_path / name}"


@pytest.mark.parametrize("script", ["run_ltv_with_param_noise", "run_adaptive_horizon", "run_export_predictions"])
@pytest.mark.parametrize("argv, match", [
    (["--start_day=364"], "START_DAY: day 364 plus 168 h runs past the weather's end (hour 8760)"),
    (["--start_day=-1"], "START_DAY: -1 is outside the allowed range [0, 364]"),
    (["--horizons=169", "--lookahead=169"], "outside the allowed range [1, 168]"),
    (["--episode_length=8760"], "runs past the weather's end (hour 8760)"),
])
def test_a_start_or_a_horizon_outside_the_weather_is_refused_by_every_script(tmp_path, capsys, script, argv, match):
    import importlib

    main = importlib.import_module(script).main
    own = {"run_ltv_with_param_noise": ["--system=building", "--predictions=weather", "--seeds=200"],
           "run_adaptive_horizon": ["--system=building", "--predictions=weather", "--terminal_cost=myopic",
                                    "--episode_length=168", "--horizons=1,24", "--controllers=fixed,corrected"],
           "run_export_predictions": []}[script]
    argv = [a for a in argv if not a.startswith("--horizons" if script == "run_export_predictions" else "--lookahead")]
    with pytest.raises(SystemExit) as exit_:
        main([*own, *argv, f"--out_dir={tmp_path}/out"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and match in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("script", ["run_ltv_with_param_noise", "run_adaptive_horizon"])
@pytest.mark.parametrize("w, match", [
    (np.zeros((100, 24, 2)), "field 'w' has shape (100, 24, 2); this system and horizon need [168, >= 24, 2]"),
    (np.zeros((168, 24, 3)), "field 'w' has shape (168, 24, 3)"),
    (np.zeros((168, 6, 2)), "need [168, >= 24, 2]"),
    (np.where(np.arange(168)[:, None, None] == 100, np.nan, np.zeros((168, 24, 2))), "field 'w' is not finite inside"),
])
def test_a_building_predictions_file_of_the_wrong_shape_or_with_nan_is_refused(tmp_path, capsys, script, w, match):
    import importlib

    main = importlib.import_module(script).main
    own = {"run_ltv_with_param_noise": ["--seeds=200"],
           "run_adaptive_horizon": ["--terminal_cost=myopic", "--episode_length=168", "--controllers=fixed,corrected"]}
    with pytest.raises(SystemExit) as exit_:
        main(["--system=building", "--predictions=file", _file(tmp_path, "w.npz", w), "--horizons=1,24",
              *own[script], f"--out_dir={tmp_path}/out"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and match in err, err
    assert not (tmp_path / "out").exists()


def test_the_online_controllers_estimate_bounds_what_a_chunk_allocates_and_the_year_fits(tmp_path):
    """run_adaptive_horizon.estimate against tracemalloc's peak of one chunk (every controller, two forecasters)."""
    import tracemalloc

    import run_adaptive_horizon as online
    from harness import config

    argv = ["--system=building", "--predictions=weather", "--terminal_cost=myopic", f"--start_day={START_DAY}",
            "--forecasters=perfect,persistence", "--horizons=1,6,24", "--episode_length=600",
            "--controllers=fixed,best-fixed,averaged,corrected,baps,gaps,gaps-final,self-tuning-lambda",
            f"--out_dir={tmp_path}/out"]
    s = config.configure(vars(online), argv, lambda s: None, experiment.system_defaults, experiment.plug_in_parameters)
    width = experiment.error_width(online.system_settings(s), s["SEEDS"])
    estimated, _ = online.estimate(s, width)
    tracemalloc.start()
    try:
        online.chunk(s, 1)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < estimated - experiment.PROCESS_BYTES < 4 * peak
    year = dict(s, EPISODE_LENGTH=8400, START_DAY=14, HORIZONS=(1, 2, 3, 4, 6, 8, 12, 16, 24, 36, 48), WORKERS=1)
    assert online.estimate(year, width)[0] < 2 * 2**30  # T x k arrays, not T x T: a year of hours in 2 GiB
    two = online.estimate(dict(year, WORKERS=2), width)  # each worker holds a chunk, and makes the sensitivities
    assert two[0] > online.estimate(year, width)[0] and two[1] < online.estimate(year, width)[1]


def test_the_year_table_is_each_cost_over_perfect_forecast_mpc_with_the_years_weeks_as_spread():
    import plot_building

    rows = [("fixed-48", "perfect"), ("fixed-48", "sarimax"), ("baps", "sarimax")]
    year = pd.DataFrame([{"controller": c, "forecaster": f, "seed": 200, "episode": 0, "cost": cost, "regret": cost,
                          "diverged": False} for (c, f), cost in zip(rows, (10.0, 15.0, 20.0))])
    weekly = np.array([[2.0, 1.0, 4.0, 3.0],  # the rows' costs in each of four weeks, adding up to the year's
                       [5.0, 1.5, 4.0, 4.5],
                       [3.0, 4.0, 4.0, 9.0]])
    table = plot_building.year_table(year, weekly, "fixed-48").set_index(["controller", "forecaster"])
    ratios = weekly / weekly[0]  # each week over fixed-48 on perfect forecasts in that week
    assert table.loc[("fixed-48", "perfect")].tolist() == [1.0] * 6
    for i, row in enumerate(rows):
        expected = [year["cost"][i] / 10.0, *np.quantile(ratios[i], [0.0, 0.25, 0.5, 0.75, 1.0])]
        np.testing.assert_allclose(table.loc[row].to_numpy(float), expected, rtol=1e-15)
    assert table.loc[("baps", "sarimax"), "weeks_max"] == 4.0  # its worst week, the second: 4.0 against 1.0
    assert plot_building.year_table(year, weekly, "fixed-24").empty
