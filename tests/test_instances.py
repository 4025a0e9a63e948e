"""The random instances that judge hedge: their draws, their validity for the script, and run_instances.py."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.linalg import solve_discrete_are

import experiment
import predictions
import run_adaptive_horizon
import run_instances
from harness import config
from metrics import suite
from predictions import random_instance as random_predictions
from systems import random_instance

ROOT = Path(__file__).resolve().parents[1]
FIRST = range(20)  # the first seeds, whose draws the tests check
VALIDATED = range(10)  # the first seeds, whose settings the test hands run_adaptive_horizon.py's checks


def _settings(instance):
    return {"SYSTEM": "random-instance", "INSTANCE": instance, "SYSTEM_SEED": 0, "TERMINAL_COST":
            random_instance.terminal_cost(random_instance.draw(instance))}


@pytest.mark.parametrize("instance", FIRST)
def test_a_drawn_plant_is_the_same_from_its_seed_and_within_its_stated_ranges(instance):
    plant, again = random_instance.draw(instance), random_instance.draw(instance)
    n, m = plant.B.shape
    assert 1 <= n <= 6 and 1 <= m <= 3 and 0.5 <= plant.rho <= 2.5
    assert np.isclose(np.abs(np.linalg.eigvals(plant.A)).max(), plant.rho)
    assert all(np.array_equal(getattr(plant, f), getattr(again, f)) for f in ("A", "B", "Q", "R", "E"))
    assert np.linalg.eigvalsh(plant.Q)[0] > 0 and np.linalg.eigvalsh(plant.R)[0] > 0
    assert random_instance.stabilizable(plant.A, plant.B)
    assert np.abs(np.linalg.eigvals(plant.F)).max() <= random_instance.CLOSED_LOOP_RADIUS
    system = random_instance.make_system(_settings(instance), 300)
    assert np.array_equal(system.w, random_instance.make_system(_settings(instance), 300).w)
    assert np.allclose(system.Q[-1], solve_discrete_are(system.A[-1], plant.B, plant.Q, plant.R))
    drift = np.linalg.norm(system.A - plant.A, 2, axis=(1, 2)).max()
    assert drift <= plant.delta * plant.rho * (1 + 1e-12) and (drift > 0) == plant.varying


def test_the_first_seeds_draw_both_kinds_of_plant_every_disturbance_and_every_kind_of_predictions():
    plants = [random_instance.draw(i) for i in range(40)]
    disturbances = {random_instance.disturbance(i, 1, 1)[0].kind for i in range(40)}
    kinds = {random_predictions.draw(i).kind for i in range(40)}
    assert {p.varying for p in plants} == {True, False} and {p.B.shape[0] for p in plants} == set(range(1, 7))
    assert disturbances == set(random_instance.DISTURBANCE_KINDS) and kinds == set(random_predictions.KINDS)


def test_an_instance_refuses_the_terminal_cost_its_windows_do_not_read():
    varying = next(i for i in FIRST if random_instance.draw(i).varying)
    with pytest.raises(ValueError, match=f"TERMINAL_COST: instance {varying} is time-varying: .*--terminal_cost=myopic"):
        random_instance.check(dict(_settings(varying), TERMINAL_COST="dare"))


def _truth(instance, T):
    return predictions.Truth(random_instance.make_system(_settings(instance), T))


def _errors(instance, T, k, seed=0):
    """The predictor's errors of w ``[T, k, n]`` for ``instance`` (its predictions less the truth)."""
    truth = _truth(instance, T)
    made = random_predictions.RandomInstancePredictor(_settings(instance))
    w = made.predict(truth, k, (seed,)).dense()["w"][0, 0]
    steps = np.minimum(np.arange(T)[:, None] + np.arange(k)[None, :], T - 1)
    return (w - truth.system.w[steps])[:T - k]  # the solves whose windows end inside the episode


def test_the_predictions_are_the_same_from_their_seed_and_a_horizons_are_the_first_leads_of_a_longer_ones():
    for kind in random_predictions.KINDS:
        instance = next(i for i in range(100) if random_predictions.draw(i).kind == kind)
        long, short = _errors(instance, 60, 8), _errors(instance, 60, 3)
        assert np.array_equal(long, _errors(instance, 60, 8)), kind
        # the noise models draw each solve's window in the published order, of its own length
        assert kind == "noise" or np.allclose(short[:len(long)], long[:, :3]), kind
        assert kind == "persistence" or not np.array_equal(long, _errors(instance, 60, 8, seed=1)), kind


def test_revised_forecasts_improve_as_their_step_approaches_and_persistence_repeats_the_last_disturbance():
    revised = next(i for i in range(100) if random_predictions.draw(i).kind == "revised")
    e = _errors(revised, 4000, 6)
    spread = e.var(axis=(0, 2))
    assert np.allclose(spread / spread[0], np.arange(1, 7), rtol=0.1)  # c^2 (j + 1)
    persistence = next(i for i in range(100) if random_predictions.draw(i).kind == "persistence")
    truth = _truth(persistence, 50)
    w = random_predictions.RandomInstancePredictor(_settings(persistence)).predict(truth, 4, (0,)).dense()["w"][0, 0]
    assert np.allclose(w[1:40], np.repeat(truth.system.w[:39, None], 4, axis=1), rtol=0, atol=1e-12)
    assert np.allclose(w[0], 0.0, rtol=0, atol=1e-12)


def test_every_instance_of_the_first_seeds_is_valid_for_run_adaptive_horizon():
    s = config.constants(vars(run_instances))
    for instance in VALIDATED:
        run = run_instances.instance_settings(s, instance)
        run_adaptive_horizon.validate(run)  # a ConfigError names what is not
        D, ratio, T, episodes = run_instances.lengths(s, instance)
        assert 2 <= ratio <= 100 and T == max(2, round(ratio * D)) and 1 <= episodes <= run_instances.MAX_EPISODES
        assert run["EPISODE_LENGTH"] == T and {"hedge", "adaptive-hedge"} <= set(run["CONTROLLERS"])
        assert run_adaptive_horizon.kind(run) == ("windows" if random_instance.draw(instance).varying else "plant")


def _script(*args, cwd=ROOT):
    return subprocess.run([sys.executable, str(ROOT / "run_instances.py"), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.script
def test_the_script_runs_tiny_instances_and_its_summary_is_that_of_results_csv(tmp_path):
    out = tmp_path / "out"
    done = _script("--instances=0,2,4", "--length_ratios=2,5", "--horizons=0,1,2,4", "--workers=1", f"--out_dir={out}")
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(out / "results.csv")
    assert sorted(table["instance"].unique()) == [0, 2, 4]
    ratios = {}  # a plain recomputation: per instance, every controller's mean cost over the best online candidate's
    for instance, group in table.groupby("instance"):
        means = group.groupby("controller")["cost"].mean()
        diverged = group.groupby("controller")["diverged"].any()
        means[diverged] = np.inf
        online = means.drop(index=[n for n in means.index if n in suite.HINDSIGHT or n in suite.RULES])
        ratios[instance] = means / online.min()
    summary = pd.read_csv(out / "summary.csv").set_index("rule")
    above = pd.read_csv(out / "above.csv")
    for rule in suite.RULES:
        one = pd.Series({instance: r[rule] for instance, r in ratios.items()})
        row = summary.loc[rule]
        assert np.isclose(row["median"], np.median(one)) and np.isclose(row["worst"], one.max())
        assert np.isclose(row["p90"], np.quantile(one, 0.9)) and row["instances"] == 3
        assert np.isclose(row["within_1.05"], np.mean(one <= 1.05)) and np.isclose(row["within_1.2"], np.mean(one <= 1.2))
        assert sorted(above.loc[above["rule"] == rule, "instance"]) == sorted(one.index[one > 1.05])
    assert "hedge" in done.stdout and "above 1.05 x the best single online candidate" in done.stdout


@pytest.mark.script
def test_bad_length_ratios_are_refused_in_one_line_before_any_work(tmp_path):
    done = _script("--length_ratios=5,2", f"--out_dir={tmp_path / 'no'}")
    assert done.returncode == 2 and done.stderr.strip() == ("error: LENGTH_RATIOS: two numbers low <= high "
                                                            "(--length_ratios=2,100), got (5.0, 2.0)")
    assert not (tmp_path / "no").exists()
