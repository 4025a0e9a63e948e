"""Controllers as plug-ins: the registry, the interface check, and a user's own controller run by import path."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import controllers
from controllers import plant
from predictions import noise_models
from systems import double_integrator as di

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "run_adaptive_horizon.py"

# A controller of one's own: it trusts every prediction by one half, on a time-invariant plant only.
HALF_TRUST = '''
import numpy as np

from controllers import plant


class HalfTrust:
    """Every predicted disturbance trusted by one half."""

    @classmethod
    def refuse(cls, name, context):
        return None if context.kind == "plant" else "runs on a time-invariant plant only"

    def __init__(self, name, context):
        pass

    def run(self, episode, played):
        times = plant.trace_times(episode.T)
        x, u, _ = plant.closed_loop(episode, plant.feedforward(episode, 0.5 * episode.what))
        return plant.Outcome(x, u, np.full(times.size, np.nan), np.full((times.size, episode.K), 0.5))
'''


def test_every_registered_controller_loads_with_the_interface():
    for name in controllers.REGISTRY:
        cls = controllers.find(name)
        assert callable(cls.refuse) and callable(cls.run), name
    assert controllers.find("fixed-3") is controllers.find("fixed")
    assert controllers.expand(("fixed", "baps", "fixed-2"), (0, 2)) == ["fixed-0", "fixed-2", "baps"]


@pytest.mark.parametrize("name, message", [
    ("nowhere_at_all:Thing", "is not an importable controller class (ModuleNotFoundError"),
    ("controllers.plant:NoSuchClass", "is not an importable controller class (AttributeError"),
    ("controllers.plant:Plant", "lacks refuse, run of the controller interface"),
    ("exp3", "is not one of fixed, best-fixed"),
])
def test_a_name_that_is_no_controller_is_refused_naming_it(name, message):
    with pytest.raises(ValueError, match=rf"CONTROLLERS: {name!r} .*{message[:20]}"):
        controllers.check([name], (0, 1))


def _run(cwd, *args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.script
def test_a_controller_of_ones_own_runs_by_import_path_from_its_folder(tmp_path):
    """The class lives in a folder outside the repository; the script runs from there and names it by import path."""
    (tmp_path / "half_trust.py").write_text(HALF_TRUST)
    done = _run(tmp_path, "--controllers=fixed-7,half_trust:HalfTrust", "--episode_length=300", "--out_dir=out")
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "out" / "results.csv")
    assert list(table["controller"]) == ["fixed-7", "half_trust:HalfTrust"]
    system = di.make_system({"SYSTEM_SEED": 0}, 300)
    draws = noise_models.draws("cumulative", system, 7, ("disturbance",), (0,))
    episode = plant.Episode(plant.Plant.of(system), system.w, plant.predicted_disturbances(system, draws, 0.025))
    _, _, cost = plant.closed_loop(episode, plant.feedforward(episode, 0.5 * episode.what))
    assert table["cost"].iloc[1] == pytest.approx(cost, rel=1e-12)
    trust = np.load(tmp_path / "out" / "trajectories.npz", allow_pickle=False)["trust"]
    assert (trust[1] == 0.5).all()


@pytest.mark.script
def test_a_controller_of_ones_own_is_one_of_hedges_candidates(tmp_path):
    (tmp_path / "half_trust.py").write_text(HALF_TRUST)
    done = _run(tmp_path, "--controllers=fixed-0,fixed-7,half_trust:HalfTrust,hedge", "--horizons=0,7",
                "--episode_length=300", "--out_dir=out")
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "out" / "results.csv").set_index("controller")
    # its learned losses' least sum is the best candidate's regret (to the truncation), and half trust is best here
    assert table.loc["half_trust:HalfTrust", "regret"] < table.loc[["fixed-0", "fixed-7"], "regret"].min()
    assert table.loc["hedge", "hedge_best_loss"] == pytest.approx(table.loc["half_trust:HalfTrust", "regret"], rel=1e-6)


@pytest.mark.script
def test_a_controller_that_cannot_run_is_refused_in_one_line_before_any_work(tmp_path):
    (tmp_path / "half_trust.py").write_text(HALF_TRUST)
    done = _run(tmp_path, "--system=ltv", "--terminal_cost=myopic", "--horizons=1,2",
                "--controllers=fixed,half_trust:HalfTrust", "--out_dir=out")
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "CONTROLLERS: 'half_trust:HalfTrust' runs on a time-invariant plant only; these run here: fixed, " \
           "best-fixed, self-tuning-lambda, averaged, corrected" in done.stderr  # baps and gaps: no contraction
    assert "Traceback" not in done.stderr and not (tmp_path / "out").exists()
    done = _run(tmp_path, "--controllers=half_trust:Missing", "--out_dir=out")
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert ("CONTROLLERS: 'half_trust:Missing' is not an importable controller class: loading 'half_trust:Missing' "
            "raised AttributeError") in done.stderr


class _Unsayable(Exception):
    def __str__(self):
        raise RuntimeError("no message")


def _raise(error):
    def method(*arguments):
        raise error
    return method


def _controller(**members):
    """A controller class that runs everywhere and plays nothing (``run`` is never reached), with ``members``."""
    return type("Mine", (), {"refuse": classmethod(lambda cls, name, context: None),
                             "__init__": lambda self, name, context: None, "run": _raise(AssertionError("not played")),
                             **members})


def _stopped(tmp_path, capsys, monkeypatch, cls):
    """The exit status and the last line of stderr of run_adaptive_horizon.py with the controller ``cls``."""
    import run_adaptive_horizon

    module = type(sys)("my_controller")
    module.Mine = cls
    monkeypatch.setitem(sys.modules, "my_controller", module)
    with pytest.raises(SystemExit) as stop:
        run_adaptive_horizon.main(["--controllers=fixed-1,my_controller:Mine", "--horizons=0,1", "--episode_length=50",
                                   f"--out_dir={tmp_path}/out"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return stop.value.code, err.splitlines()[-1]  # after the chunks' progress bar, if any


@pytest.mark.parametrize("members, message", [
    ({"refuse": classmethod(_raise(KeyError("SYSTEM")))}, "refuse raised KeyError: 'SYSTEM'"),
    ({"refuse": classmethod(_raise(SystemExit(0)))}, "refuse raised SystemExit: 0"),
    ({"refuse": classmethod(_raise(_Unsayable()))}, "refuse raised _Unsayable: (its message cannot be shown)"),
    ({"refuse": classmethod(lambda cls, name, context: 3)}, "refuse gave 3; it gives None (the controller runs here) "
                                                            "or why not, a str"),
    ({"refuse": classmethod(lambda cls, name, context: "")}, "refuse gave ''"),
    ({"USES": ("nope",)}, "its USES names 'nope', which is not one of fixed, best-fixed"),
    ({"USES": ("fixed-9",)}, "its USES names 'fixed-9', which is not fixed-<k> with k one of HORIZONS (0, 1)"),
    ({"USES": "gaps"}, "its USES must be a tuple of controller names, got 'gaps'"),
    ({"uses": classmethod(_raise(RuntimeError("no candidates")))}, "uses raised RuntimeError: no candidates"),
])
def test_a_controller_whose_refuse_or_uses_is_broken_is_refused_in_one_line_naming_it(tmp_path, capsys, monkeypatch,
                                                                                      members, message):
    code, err = _stopped(tmp_path, capsys, monkeypatch, _controller(**members))
    assert code == 2 and err.startswith(f"error: CONTROLLERS 'my_controller:Mine': {message}"), err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("members, message", [
    ({"__init__": _raise(KeyError("HORIZONS"))}, "__init__ raised KeyError: 'HORIZONS'"),
    ({"run": _raise(ZeroDivisionError("division by zero"))}, "run raised ZeroDivisionError: division by zero"),
    ({"run": _raise(SystemExit(0))}, "run raised SystemExit: 0"),
    ({"run": _raise(_Unsayable())}, "run raised _Unsayable: (its message cannot be shown)"),
    ({"run": lambda self, episode, played: None}, "run gave None; it gives the outcome of the episode"),
])
def test_a_controller_that_fails_as_it_plays_is_one_line_naming_it(tmp_path, capsys, monkeypatch, members, message):
    code, err = _stopped(tmp_path, capsys, monkeypatch, _controller(**members))
    assert code == 2 and err.startswith(f"error: CONTROLLERS 'my_controller:Mine': {message}"), err
    assert err.endswith(f"0 of 1 chunks are saved in {tmp_path}/out/chunks/"), err
