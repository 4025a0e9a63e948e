"""Systems as plug-ins: the registry, the interface check, and a user's own system run by import path."""

import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import experiment
from harness import config
import ltv_system
import mpc
import systems
from examples import two_rooms

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "run_ltv_with_param_noise.py"
TINY = ["--noise_strengths=0,0.1", "--horizons=3,12", "--seeds=200", "--episode_length=12"]


def run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_registry_lists_every_built_in_system_and_each_has_the_interface():
    assert list(systems.REGISTRY) == ["ltv", "ltv-constrained", "nonlinear", "pendulum", "double-integrator",
                                      "building", "robot-tracking", "ev-charging", "lac-tracking", "slow-target",
                                      "random-instance"]
    dimensions = {"ltv": (2, 2), "ltv-constrained": (2, 2), "nonlinear": (2, 2), "pendulum": (2, 1),
                  "double-integrator": (4, 2), "building": (2, 1), "robot-tracking": (4, 2), "ev-charging": (10, 10),
                  "lac-tracking": (4, 2), "slow-target": (4, 2), "random-instance": (4, 3)}
    for name in systems.REGISTRY:
        module = experiment.system_module({"SYSTEM": name})
        assert module.__name__ == systems.REGISTRY[name]
        s = {"SYSTEM": name, "SYSTEM_SEED": 100, "VARIANT": "published", "START_DAY": 14, "DRIFT": 0.5,
             "INSTANCE": 0}
        assert experiment.dimensions(s) == dimensions[name]  # from the data
    assert experiment.system_module({"SYSTEM": "examples.two_rooms"}) is two_rooms


def test_a_system_module_in_the_current_folder_is_found_and_sys_path_left_alone(tmp_path, monkeypatch):
    (tmp_path / "rooms_here.py").write_text("from examples.two_rooms import BACKENDS, columns, "
                                            "make_system, run_online, solve_opt\n")
    monkeypatch.chdir(tmp_path)
    path = list(sys.path)
    try:
        module = experiment.system_module({"SYSTEM": "rooms_here"})
    finally:
        sys.modules.pop("rooms_here", None)
    assert module.make_system is two_rooms.make_system and module.__file__ == str(tmp_path / "rooms_here.py")
    assert sys.path == path  # the current folder was searched, not added for good


@pytest.mark.parametrize("part, value, match", [
    ("run_online", None, r"SYSTEM 'fake_system': its module fake_system lacks run_online of the system interface"),
    ("BACKENDS", "riccati", r"SYSTEM 'fake_system': BACKENDS of its module fake_system must be a non-empty tuple"),
    ("BACKENDS", (), r"BACKENDS of its module fake_system must be a non-empty tuple"),
    ("solve_opt", 1.0, r"SYSTEM 'fake_system': solve_opt of its module fake_system must be a function"),
    ("check", "strict", r"check of its module fake_system must be a function"),
])
def test_a_module_with_a_bad_part_is_refused_naming_the_part(monkeypatch, part, value, match):
    module = types.ModuleType("fake_system")
    for name in systems.INTERFACE:
        setattr(module, name, getattr(two_rooms, name))
    if value is None:
        delattr(module, part)
    else:
        setattr(module, part, value)
    monkeypatch.setitem(sys.modules, "fake_system", module)
    with pytest.raises(config.ConfigError, match=match):
        experiment.system_module({"SYSTEM": "fake_system"})


class _Unsayable(Exception):
    def __str__(self):
        raise RuntimeError("no message")


class _Base(BaseException):
    pass


@pytest.mark.parametrize("error, shown", [(SystemExit(0), "SystemExit: 0"), (_Base("odd"), "_Base: odd"),
                                          (_Unsayable(), r"_Unsayable: \(its message cannot be shown\)")],
                         ids=["SystemExit(0)", "a BaseException", "an unsayable exception"])
@pytest.mark.parametrize("part", ["check", "make_system", "solve_opt"])
def test_anything_a_system_module_raises_is_one_line_naming_the_part(monkeypatch, part, error, shown):
    def fail(*arguments):
        raise error

    module = types.ModuleType("raising_system")
    for name in systems.INTERFACE:
        setattr(module, name, getattr(two_rooms, name))
    setattr(module, part, fail)
    monkeypatch.setitem(sys.modules, "raising_system", module)
    s = {"SYSTEM": "raising_system", "BACKEND": "riccati", "SYSTEM_SEED": 0}
    with pytest.raises(config.ConfigError, match=rf"^SYSTEM 'raising_system': {part} of its module raising_system "
                                                 rf"raised {shown}"):
        experiment.check_system(s)
        experiment.solve_opt(s, experiment.make_system(s, 2))


def test_a_system_module_that_exits_as_it_is_imported_is_named(tmp_path, monkeypatch):
    (tmp_path / "exits_here.py").write_text("raise SystemExit(0)\n")
    monkeypatch.chdir(tmp_path)
    try:
        with pytest.raises(config.ConfigError, match=r"^SYSTEM: 'exits_here' is neither a built-in system .* nor an "
                                                     r"importable system module: importing 'exits_here' raised "
                                                     r"SystemExit: 0$"):
            experiment.system_module({"SYSTEM": "exits_here"})
    finally:
        sys.modules.pop("exits_here", None)


@pytest.mark.script
def test_a_system_module_without_run_online_is_refused_before_any_work(tmp_path):
    """A module in the current folder, run from there: refused with one line naming system and part."""
    (tmp_path / "half_rooms.py").write_text(
        '"""The two rooms without their online loop."""\n\n'
        "from examples.two_rooms import BACKENDS, columns, make_system, solve_opt\n")
    result = run(GRID, "--system=half_rooms", f"--out_dir={tmp_path}/out", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("error: SYSTEM 'half_rooms'")
    assert "lacks run_online" in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name, why", [
    ("no_such_system", "No module named 'no_such_system'"),
    ("examples.no_such_system", "No module named 'examples.no_such_system'"),
    ("broken_syntax", "SyntaxError"),
    ("ltv_constrained", "No module named 'ltv_constrained'"),
])
@pytest.mark.script
def test_an_unknown_or_unimportable_system_is_refused_with_one_line(tmp_path, name, why):
    (tmp_path / "broken_syntax.py").write_text("def make_system(s, T)\n    return None\n")
    result = run(GRID, f"--system={name}", f"--out_dir={tmp_path}/out", cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"error: SYSTEM: {name!r} is neither a built-in system (ltv, ltv-constrained,")
    assert why in result.stderr and not (tmp_path / "out").exists()


@pytest.mark.script
def test_the_example_system_runs_end_to_end_through_the_grid_script(tmp_path):
    result = run(GRID, "--system=examples.two_rooms", *TINY, f"--out_dir={tmp_path}/rooms")
    assert result.returncode == 0, result.stderr
    table = pd.read_csv(tmp_path / "rooms/results.csv")
    assert len(table) == 2 * 2 * 2  # noise types x strengths x horizons
    assert list(table.columns[-8:]) == ["episode_length", "system", "loss", "coupling", "system_seed", "variant",
                                        "backend", "terminal_cost"]
    assert (table["system"] == "examples.two_rooms").all() and (table["coupling"] == two_rooms.COUPLING).all()
    arrays = np.load(tmp_path / "rooms/trajectories.npz", allow_pickle=False)
    assert arrays["x"].shape == (8, 13, 2) and arrays["u"].shape == (8, 12, 2)
    system = two_rooms.make_system({"SYSTEM_SEED": 100}, 12)
    np.testing.assert_allclose(ltv_system.trajectory_cost(system, arrays["x"], arrays["u"]), table["cost"], rtol=1e-12)
    opt_cost = two_rooms.solve_opt({}, system).cost
    np.testing.assert_allclose(table["opt_cost"], opt_cost, rtol=1e-12)
    assert (table["regret"] > -1e-9).all() and not table["diverged"].any()
    exact = table[(table["noise_strength"] == 0.0) & (table["horizon"] == 12)]
    np.testing.assert_allclose(exact["regret"], 0.0, atol=1e-9)  # full horizon, no error: MPC is OPT
    assert (table[table["horizon"] == 3]["regret"] > 1e-3).all()


@pytest.mark.parametrize("change, message", [
    ("Q[:, 0, 1] = 0.5", "error: SYSTEM 'bad_rooms': its data are inconsistent: Q must be symmetric, but Q[0] is not"),
    ("Q[:, 1, 1] = -1.0", "error: SYSTEM 'bad_rooms': its data are inconsistent: Q must be positive semidefinite"),
    ("R[:] = np.diag([1.0, -1.0])", "error: SYSTEM 'bad_rooms': its data are inconsistent: R must be positive definite"),
    ("B = B[..., :1]", "error: SYSTEM 'bad_rooms': its data are inconsistent: R must have shape [2, 1, 1] (T = 2, n = 2 "
                       "from w, m = 1 from B), got [2, 2, 2]"),
    ("Q = np.zeros((T + 1, 3, 3))", "error: SYSTEM 'bad_rooms': its data are inconsistent: Q must have shape [3, 2, 2]"),
    ("raise KeyError('SEED')", "error: SYSTEM 'bad_rooms': make_system of its module bad_rooms raised KeyError: 'SEED' "
                               "(a system refuses settings with ValueError)"),
])
@pytest.mark.script
def test_data_of_inconsistent_shapes_are_refused_before_any_work(tmp_path, change, message):
    """A user's system whose data do not fit: one line naming the system and the field."""
    source = (ROOT / "examples/two_rooms.py").read_text().replace(
        "    w = np.random.default_rng", f"    Q, R, B = np.array(Q), np.array(R), np.array(B)\n    {change}\n"
                                        "    w = np.random.default_rng")
    (tmp_path / "bad_rooms.py").write_text(source)
    result = run(GRID, "--system=bad_rooms", f"--out_dir={tmp_path}/out", cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(message), result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.script
def test_the_example_system_refuses_what_it_does_not_define(tmp_path):
    result = run(GRID, "--system=examples.two_rooms", "--variant=paper-text", f"--out_dir={tmp_path}/out")
    assert result.returncode == 2 and result.stderr.startswith("error: VARIANT:") and result.stderr.count("\n") == 1
    result = run(GRID, "--system=examples.two_rooms", "--backend=ipopt", f"--out_dir={tmp_path}/out")
    assert result.returncode == 2 and "it needs --backend=riccati or --backend=cvxpy or --backend=dpp" in result.stderr
    assert not (tmp_path / "out").exists()


def test_a_system_declares_its_own_parameters_and_the_scripts_take_them(tmp_path, monkeypatch, capsys):
    """A user's system with a parameter of its own, in another folder: taken, checked, recorded, in its columns."""
    (tmp_path / "warm_rooms.py").write_text(
        "import systems\n"
        "from examples.two_rooms import BACKENDS, make_system, run_online, solve_opt  # noqa: F401\n\n"
        "PARAMETERS = {'SETPOINT': systems.Parameter(1.0, 'the comfort offset', -5.0, 5.0)}\n\n\n"
        "def columns(s):\n"
        "    return {'setpoint': s['SETPOINT']}\n")
    monkeypatch.chdir(tmp_path)
    import run_ltv_with_param_noise as grid

    try:
        grid.main([*TINY, "--system=warm_rooms", "--setpoint=2.5", "--out_dir=out"])
        with pytest.raises(SystemExit):
            grid.main([*TINY, "--system=warm_rooms", "--setpoint=9", "--out_dir=bad"])
        assert "error: SETPOINT: 9.0 is outside the allowed range [-5.0, 5.0]" in capsys.readouterr().err
        with pytest.raises(SystemExit):
            grid.main([*TINY, "--setpoint=2.5", "--out_dir=bad"])
        assert "--setpoint: unknown setting of the script or of SYSTEM ltv" in capsys.readouterr().err
    finally:
        sys.modules.pop("warm_rooms", None)
    table = pd.read_csv(tmp_path / "out/results.csv")
    assert (table["setpoint"] == 2.5).all()
    assert json.loads((tmp_path / "out/settings.json").read_text())["settings"]["SETPOINT"] == 2.5
    assert not (tmp_path / "bad").exists()


def test_the_built_in_parameters_are_those_each_system_uses():
    declared = {name: tuple(getattr(experiment.system_module({"SYSTEM": name}), "PARAMETERS", {}))
                for name in systems.REGISTRY}
    assert declared == {"ltv": (), "ltv-constrained": ("U_MAX", "X_MAX"), "nonlinear": ("U_MAX", "GAMMA"),
                        "pendulum": ("U_MAX",), "double-integrator": (), "building": ("U_MAX", "START_DAY"),
                        "robot-tracking": (), "ev-charging": (), "lac-tracking": (), "slow-target": ("DRIFT",),
                        "random-instance": ("INSTANCE",)}


def test_opt_of_a_system_of_ones_own_through_the_offline_script(tmp_path):
    import run_ltv_ground_truth_parameters as offline

    offline.main(["--system=examples.two_rooms", "--system_seeds=3,4", "--episode_length=24", f"--out_dir={tmp_path}"])
    table = pd.read_csv(tmp_path / "results.csv")
    arrays = np.load(tmp_path / "trajectories.npz", allow_pickle=False)
    for i, seed in enumerate((3, 4)):
        system = two_rooms.make_system({"SYSTEM_SEED": seed}, 24)
        opt = mpc.solve_opt(system)
        assert table["opt_cost"][i] == opt.cost
        np.testing.assert_array_equal(arrays["u"][i], opt.u)
        np.testing.assert_array_equal(arrays["w"][i], system.w)
