"""Command-line overrides, settings files and atomic writes."""

import importlib
import math

import pandas as pd
import pytest

import experiment
from harness import config, store

DEFAULTS = {"NOISE_TYPES": ("disturbance", "full"), "NOISE_STRENGTHS": (0.0, 0.1), "HORIZONS": (10, 20),
            "EPISODE_LENGTH": 100, "BACKEND": "riccati", "OUT_DIR": "data/x", "U_MAX": 0.5, "FRESH": False}


def test_overrides_follow_the_documented_rules(capsys):
    s = config.parse_overrides(DEFAULTS, [
        "--noise-types=disturbance", "--Noise_Strengths=0.1,0.2", "--horizons=50", "--EPISODE_LENGTH=20",
        "--backend=cvxpy", "--out_dir=/tmp/a,b", "--u_max=1", "--fresh=True"])
    assert s == {"NOISE_TYPES": ("disturbance",), "NOISE_STRENGTHS": (0.1, 0.2), "HORIZONS": (50,),
                 "EPISODE_LENGTH": 20, "BACKEND": "cvxpy", "OUT_DIR": "/tmp/a,b", "U_MAX": 1.0, "FRESH": True}
    assert isinstance(s["U_MAX"], float)
    assert "override: NOISE_STRENGTHS = (0.1, 0.2)" in capsys.readouterr().out
    s = config.parse_overrides(DEFAULTS, ["--noise_types=disturbance,full", "--horizons=(5, 6)", "--u_max=inf"])
    assert s["NOISE_TYPES"] == ("disturbance", "full") and s["HORIZONS"] == (5, 6) and math.isinf(s["U_MAX"])
    assert config.parse_overrides(DEFAULTS, []) == DEFAULTS


@pytest.mark.parametrize("arg, match", [
    ("--horizon=10", "--horizon: unknown setting"),
    ("--episode_length=1.5", "--episode_length: expected int, got '1.5'"),
    ("--episode_length=True", "--episode_length: expected int"),
    ("--horizons=10,abc", "--horizons: expected int, got 'abc'"),
    ("--noise_strengths=low", "--noise_strengths: expected float, got 'low'"),
    ("--fresh=1", "--fresh: expected bool"),
    ("horizons=10", "arguments must look like --name=value"),
])
def test_bad_overrides_name_the_setting(arg, match):
    with pytest.raises(config.ConfigError, match=match):
        config.parse_overrides(DEFAULTS, [arg])


@pytest.mark.parametrize("call, match", [
    (lambda: config.check_numbers("HORIZONS", (0, 10), 1, 100, integer=True), r"HORIZONS: 0 is outside .*\[1, 100\]"),
    (lambda: config.check_numbers("HORIZONS", (10, 10), 1, integer=True), "HORIZONS has duplicated values"),
    (lambda: config.check_numbers("HORIZONS", (), 1), "HORIZONS must not be empty"),
    (lambda: config.check_numbers("NOISE_STRENGTHS", (float("nan"),), 0.0), "NOISE_STRENGTHS: nan is outside"),
    (lambda: config.check_numbers("NOISE_STRENGTHS", (-0.1,), 0.0), "NOISE_STRENGTHS: -0.1 is outside"),
    (lambda: config.check_choices("BACKEND", "osqp", ("riccati", "cvxpy")), "BACKEND: 'osqp' is not one of"),
])
def test_checks_name_the_constant_and_the_range(call, match):
    with pytest.raises(config.ConfigError, match=match):
        call()


def test_settings_round_trip(tmp_path):
    started = store.now()
    store.write_settings(tmp_path, "run_x.py", DEFAULTS, started, store.now())
    record = store.read_settings(tmp_path)
    assert record["settings"] == DEFAULTS and record["script"] == "run_x.py"
    assert record["wall_time_s"] >= 0 and record["packages"]["numpy"]
    assert {"git_commit", "git_dirty", "python", "started", "finished"} <= set(record)


def test_writes_leave_only_the_final_files(tmp_path):
    table = pd.DataFrame({"a": [1, 2], "b": ["x", "y"]})
    store.write_table(table, tmp_path / "results.csv")
    store.write_arrays(tmp_path / "arrays.npz", x=pd.Series([1.0]).to_numpy())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz", "results.csv"]
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "results.csv"), table)


def _refusal(capsys, call):
    """The one line ``call()`` writes to stderr as it exits with status 2."""
    with pytest.raises(SystemExit) as stop:
        call()
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1
    return err


def test_read_table_says_which_script_makes_the_data(tmp_path, capsys):
    path = tmp_path / "results.csv"
    assert "run `python run_x.py` first" in _refusal(capsys, lambda: store.read_table(path, ["a"], "run_x.py"))
    pd.DataFrame({"a": [1]}).to_csv(path, index=False)
    assert f"{path} has no settings.json" in _refusal(capsys, lambda: store.read_table(path, ["a"], "run_x.py"))
    store.write_settings(tmp_path, "run_x.py", {}, store.now(), store.now())  # no record of its tables
    assert "written by an older version of this code" in _refusal(capsys, lambda: store.read_table(path, ["a"], "run_x.py"))
    store.write_settings(tmp_path, "run_x.py", {}, store.now(), store.now(), tables={})
    assert store.read_table(path, ["a"], "run_x.py")["a"].tolist() == [1]
    err = _refusal(capsys, lambda: store.read_table(path, ["a", "b"], "run_x.py"))
    assert f"{path} lacks columns ['b']: remake it with `python run_x.py`" in err
    err = _refusal(capsys, lambda: store.read_table(path, ["a"], "run_y.py --out_dir=z"))
    assert "written by run_x.py, not by run_y.py" in err


def test_a_complete_table_holds_every_combination_of_its_settings_once(tmp_path):
    grid = {"noise_type": ("full",), "horizon": (3, 10)}
    table = pd.DataFrame({"noise_type": ["full", "full"], "horizon": [3, 10], "diverged": [False, True]})
    store.check_rows(table, "t.csv", grid)
    for rows, match in [(table.iloc[:1], r"has 1 rows, not one for each of the 2 combinations .* \(1 missing\)"),
                        (pd.concat([table, table.iloc[:1]]), "has 3 rows"),
                        (table.assign(horizon=[3, 11]), r"\(1 missing\)"),
                        (table.assign(horizon=[3, None]), "1 rows have no horizon"),
                        (table.iloc[:0], "has no rows"),
                        (table.assign(diverged=["False", "x"]), "diverged holds values other than True and False")]:
        with pytest.raises(store.DataError, match=match):
            store.check_rows(rows, "t.csv", grid)


def test_the_command_of_a_system_folder_is_the_makefiles():
    """A missing folder of the Makefile is reported with the make command that makes it."""
    command = store.makefile_command("run_ltv_with_param_noise.py", "data/param_noise_pendulum", "systems")
    assert command == ("run_ltv_with_param_noise.py <the settings of its Makefile rule> "
                       "--out_dir=data/param_noise_pendulum` or `make data/param_noise_pendulum/settings.json")
    other = store.makefile_command("run_adaptive_horizon.py", "/tmp/mine", "adaptive")  # names no setting it refuses
    assert other == "run_adaptive_horizon.py <its settings> --out_dir=/tmp/mine` or `make adaptive"
    preset = store.makefile_command("run_adaptive_horizon.py", "data/adaptive_horizon_ltv", "adaptive")
    assert preset.endswith("--out_dir=data/adaptive_horizon_ltv` or `make data/adaptive_horizon_ltv/settings.json")


def test_a_range_stands_for_its_integers():
    settings = config.parse_overrides({"HORIZONS": (10,), "SEEDS": (0,)}, ["--horizons=1..5", "--seeds=200..200"])
    assert settings["HORIZONS"] == (1, 2, 3, 4, 5) and settings["SEEDS"] == (200,)


def test_a_preset_is_its_overrides_and_later_ones_replace_them(tmp_path, capsys):
    defaults = {"HORIZONS": (10,), "SEEDS": (0,), "BACKEND": "riccati"}
    base, nested = tmp_path / "base.txt", tmp_path / "nested.txt"
    base.write_text("# a comment line\n--horizons=1..3  # the first three\n\n--backend=dpp\n")
    nested.write_text(f"--preset={base}\n--seeds=7,8\n")
    settings = config.parse_overrides(defaults, [f"--preset={nested}", "--horizons=4"])
    assert settings == {"HORIZONS": (4,), "SEEDS": (7, 8), "BACKEND": "dpp"}
    assert f"override: BACKEND = 'dpp' (in {base})" in capsys.readouterr().out


@pytest.mark.parametrize("lines, match", [
    ("--horizon=3\n", r"--horizon \(in .*bad.txt\): unknown setting"),
    ("--horizons=x\n", r"--horizons: expected int, got 'x' \(in .*bad.txt\)"),
    ("horizons=3\n", r"must look like --name=value, got 'horizons=3' \(in .*bad.txt\)"),
    ("--preset={path}\n", "names itself"),
])
def test_a_bad_preset_is_named_in_the_refusal(tmp_path, lines, match):
    path = tmp_path / "bad.txt"
    path.write_text(lines.format(path=path))
    with pytest.raises(config.ConfigError, match=match):
        config.parse_overrides({"HORIZONS": (10,)}, [f"--preset={path}"])


def test_a_binary_preset_file_is_one_line_naming_the_file_and_the_preset(tmp_path):
    path = tmp_path / "binary.txt"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(config.ConfigError, match=rf"--preset={path}: {path} is not a readable text file of "
                                                 r"--name=value lines \(UnicodeDecodeError: 'utf-8' codec"):
        config.parse_overrides({"HORIZONS": (10,)}, [f"--preset={path}"])


@pytest.mark.parametrize("in_preset", [False, True], ids=["command line", "preset"])
@pytest.mark.parametrize("value, match", [
    ("0..100000000000000000000", "--seeds: the range 0..100000000000000000000 has more than the 1,000,000 entries"),
    ("0..1000000000", "--seeds: the range 0..1000000000 has more than the 1,000,000 entries a range may have"),
    ("0..10**20", "--seeds: expected int, got '0..10**20' (a range A..B takes two integers, written out)"),
    ("0.." + "9" * 5000, "--seeds: a bound of the range 0..999"),
])
def test_a_range_too_long_or_not_of_integers_is_one_line_before_it_is_made(tmp_path, capsys, in_preset, value, match):
    argv = [f"--seeds={value}"]
    if in_preset:
        (tmp_path / "p.txt").write_text(argv[0] + "\n")
        argv = [f"--preset={tmp_path / 'p.txt'}"]
    err = _refusal(capsys, lambda: config.configure({"SEEDS": (0,)}, argv))
    assert match in err and len(err) < 300, err
    assert err.endswith(f" (in {tmp_path / 'p.txt'})\n") == in_preset


def test_a_string_setting_takes_a_range_like_text_as_it_is():
    assert config.parse_overrides({"OUT_DIR": "x"}, ["--out_dir=a/0..99999999999"])["OUT_DIR"] == "a/0..99999999999"


def test_an_unknown_preset_lists_the_presets():
    with pytest.raises(config.ConfigError, match=r"--preset=nope: .*nope.txt does not exist; the presets are .*paper_adaptive"):
        config.parse_overrides({"HORIZONS": (10,)}, ["--preset=nope"])


def test_every_preset_of_the_repository_is_a_valid_setting_of_its_script():
    """Each preset names its script in its first comment line; its settings parse for that script."""
    for path in sorted(config.PRESETS.glob("*.txt")):
        script = path.read_text().split(":", 1)[0].removeprefix("# ")
        module = importlib.import_module(script.removesuffix(".py"))  # importing a script runs nothing
        own = config.constants(vars(module))  # with the settings of the system and predictor it names
        config.configure(own, [f"--preset={path.stem}"], parameters=experiment.plug_in_parameters if "SYSTEM" in own
                         else None)
