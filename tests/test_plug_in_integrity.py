"""Results a plug-in cannot corrupt: the truth it is handed is read-only, and the bench measures every cost itself.

Each class of corruption is a parametrized test: a forecaster or predictor that writes into the
true data, a controller that writes into its episode, one that reports a cost, states that do not
follow from its inputs, or extra columns named like the bench's. The plug-ins are the classes and
functions of this module, named by their import path ``test_plug_in_integrity:<Name>``.
"""

import numpy as np
import pytest

import controllers
from controllers import plant
import experiment
from harness import config
import ltv_system
import run_adaptive_horizon
from systems import double_integrator as di

THIS = __name__  # the import path of the plug-ins below


def settings(*args):
    """run_adaptive_horizon.py's settings for ``args``, checked as the script checks them."""
    return config.configure(vars(run_adaptive_horizon), list(args), run_adaptive_horizon.validate,
                            experiment.system_defaults, experiment.plug_in_parameters)


def chunk(s):
    """The table of the run's first chunk, computed in this process."""
    key = next(iter({(t, eps) for t in s["NOISE_TYPES"] for eps in s["NOISE_STRENGTHS"]})) \
        if s["PREDICTIONS"] == "noise" else (0,)
    return run_adaptive_horizon.chunk(s, *key)[0]


# --- the data a plug-in is handed cannot be written through -------------------------------------


def test_every_array_reached_is_read_only_and_cannot_be_made_writeable_again():
    system = ltv_system.read_only(ltv_system.make_system(20))
    view = system.w[3:]
    with pytest.raises(ValueError, match="read-only"):
        view[0, 0] = 1.0
    with pytest.raises(ValueError, match="cannot set WRITEABLE flag"):
        view.flags.writeable = True
    derived = ltv_system.read_only(plant.Plant.of(di.make_system({"SYSTEM_SEED": 0}, 4)))
    assert not derived.P.flags.writeable and not derived.K.flags.writeable  # what __post_init__ derived too


def demeaned_w(system, k):
    """A forecaster that demeans the true disturbance in place (a plug-in that corrupts the truth)."""
    system.w -= system.w.mean(axis=0)
    return {"w": np.broadcast_to(system.w[:, None, :], (system.T, k, system.w.shape[1]))}


def zeroed_w(system, k):
    """A forecaster that writes into the truth through a view."""
    view = system.w[:]
    view[:] = 0.0
    return {}


class WritesTruth:
    """A predictor class that writes into the true data in ``predict``."""

    seeded = False

    def __init__(self, s):
        self.axes = {"predictions": ("writes",)}

    def predict(self, truth, k, seeds):
        truth.system.Q[0, 0, 0] = 0.0
        return None


@pytest.mark.parametrize("name", ["demeaned_w", "zeroed_w", "WritesTruth"])
def test_a_predictor_that_writes_into_the_truth_is_refused_in_one_line_naming_it(name, capsys):
    with pytest.raises(SystemExit) as stop:
        settings(f"--predictions={THIS}:{name}", "--controllers=fixed", "--episode_length=100", "--out_dir=unused")
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"PREDICTIONS '{THIS}:{name}': " in err
    assert "writes into the data it is handed, which are read-only" in err


class _Corrupting:
    """A controller of one kind of system (``KIND``, ``WHERE``) that plays its longest horizon, then ``corrupt``s."""

    @classmethod
    def refuse(cls, name, context):
        return None if context.kind == cls.KIND else f"runs on {cls.WHERE} only"

    def __init__(self, name, context):
        self.K = max(context.horizons)


class _Plant(_Corrupting):
    """On the time-invariant plant: MPC of its longest horizon."""

    KIND, WHERE = "plant", "a time-invariant plant"

    def run(self, episode, played):
        x, u, f, _ = episode.fixed_run(self.K)
        times = plant.trace_times(episode.T)
        outcome = plant.Outcome(x.copy(), u.copy(), np.full(times.size, np.nan), np.full((times.size, episode.K), 1.0))
        return self.corrupt(episode, outcome)


class ZeroesW(_Plant):
    def corrupt(self, episode, outcome):
        episode.w[:] = 0.0
        return outcome


class ScalesPredictions(_Plant):
    def corrupt(self, episode, outcome):
        episode.what *= 0.0
        return outcome


class ChangesTheGains(_Plant):
    def corrupt(self, episode, outcome):
        episode.plant.K[...] = 0.0
        return outcome


class ChangesTheFixedRuns(_Plant):
    def corrupt(self, episode, outcome):
        episode.fixed_run(0)[1][:] = 0.0
        return outcome


@pytest.mark.parametrize("name", ["ZeroesW", "ScalesPredictions", "ChangesTheGains", "ChangesTheFixedRuns"])
def test_a_controller_that_writes_into_its_episode_is_refused_naming_it(name):
    s = settings(f"--controllers=fixed-7,{THIS}:{name}", "--episode_length=200", "--out_dir=unused")
    with pytest.raises(ValueError, match=rf"CONTROLLERS '{THIS}:{name}': run writes into the data it is handed, "
                                         "which are read-only"):
        chunk(s)


class _Windows(_Corrupting):
    """On a time-varying system: the longest fixed horizon."""

    KIND, WHERE = "windows", "a time-varying system"

    def run(self, episode, played):
        x, u = episode.runs[self.K]
        return self.corrupt(episode, controllers.windows.Outcome(x.copy(), u.copy(), self.K))


class ZeroesTheSystem(_Windows):
    def corrupt(self, episode, outcome):
        episode.system.w[...] = 0.0
        return outcome


class ChangesThePredictions(_Windows):
    def corrupt(self, episode, outcome):
        episode.longest.base[...] = 0.0
        return outcome


class ChangesOpt(_Windows):
    def corrupt(self, episode, outcome):
        episode.opt.x[...] = 0.0
        return outcome


LTV = ("--system=ltv", "--terminal_cost=myopic", "--horizons=1,5", "--episode_length=60", "--seeds=0,1",
       "--out_dir=unused")


@pytest.mark.parametrize("name", ["ZeroesTheSystem", "ChangesThePredictions", "ChangesOpt"])
def test_a_controller_that_writes_into_a_time_varying_episode_is_refused_naming_it(name):
    s = settings(f"--controllers=fixed,{THIS}:{name}", *LTV)
    with pytest.raises(ValueError, match=rf"CONTROLLERS '{THIS}:{name}': run writes into the data it is handed"):
        chunk(s)


# --- the bench measures every cost ----------------------------------------------------------------


class ReportsACost(_Plant):
    def corrupt(self, episode, outcome):
        outcome.extra = {"cost": 0.0}
        return outcome


class ReportsNotDiverged(_Plant):
    def corrupt(self, episode, outcome):
        outcome.x[5:] = np.nan
        outcome.extra = {"diverged": False, "note": 1.0}
        return outcome


class ClaimsTheReference(_Plant):
    """States of zero cost that its inputs do not give."""

    def corrupt(self, episode, outcome):
        outcome.x[1:] = 0.0
        return outcome


class ShiftsOneState(_Plant):
    def corrupt(self, episode, outcome):
        outcome.x[50] += 1e-3 * np.abs(outcome.x).max()
        return outcome


class StartsElsewhere(_Plant):
    def corrupt(self, episode, outcome):
        outcome.x[0] = 1.0
        return outcome


class WrongShape(_Plant):
    def corrupt(self, episode, outcome):
        outcome.x = outcome.x[:-1]
        return outcome


class NoArrays(_Plant):
    def corrupt(self, episode, outcome):
        outcome.u = None
        return outcome


@pytest.mark.parametrize("name, message", [
    ("ReportsACost", "its extra columns 'cost' are the bench's own"),
    ("ReportsNotDiverged", "its extra columns 'diverged' are the bench's own"),
    ("ClaimsTheReference", "its states do not follow from its inputs under the true dynamics"),
    ("ShiftsOneState", "its states do not follow from its inputs under the true dynamics"),
    ("StartsElsewhere", "its states do not start at x_0 = 0"),
    ("WrongShape", r"its outcome has x of shape \(200, 4\) and u \(200, 2\); the episode.s are x \(201, 4\)"),
    ("NoArrays", "its outcome has x of shape"),
])
def test_what_a_controller_reports_is_checked_before_the_bench_measures_it(name, message):
    s = settings(f"--controllers=fixed-7,{THIS}:{name}", "--episode_length=200", "--out_dir=unused")
    with pytest.raises(ValueError, match=rf"CONTROLLERS '{THIS}:{name}': {message}"):
        chunk(s)


class Honest(_Plant):
    """MPC of the longest horizon, with a column of its own."""

    def corrupt(self, episode, outcome):
        outcome.extra = {"note": 1.0}
        return outcome


def test_the_bench_measures_an_honest_controllers_cost_from_its_states_and_inputs():
    s = settings(f"--controllers=fixed-7,{THIS}:Honest", "--episode_length=200", "--out_dir=unused")
    table = chunk(s).set_index("controller")
    assert table.loc[f"{THIS}:Honest", "cost"] == table.loc["fixed-7", "cost"]
    assert table.loc[f"{THIS}:Honest", "note"] == 1.0 and np.isnan(table.loc["fixed-7", "note"])


class DivergesWithNaN(_Plant):
    def corrupt(self, episode, outcome):
        outcome.x[5:] = np.nan
        return outcome


def test_a_controller_whose_states_are_not_finite_is_flagged_diverged():
    s = settings(f"--controllers=fixed-7,{THIS}:DivergesWithNaN", "--episode_length=200", "--out_dir=unused")
    row = chunk(s).set_index("controller").loc[f"{THIS}:DivergesWithNaN"]
    assert row["diverged"] and np.isnan(row["cost"])


class WindowsClaimsTheReference(_Windows):
    def corrupt(self, episode, outcome):
        outcome.x[:, 1:] = episode.system.xbar[1:]
        return outcome


class WindowsReportsRegret(_Windows):
    def corrupt(self, episode, outcome):
        outcome.extra = [{"regret": 0.0}] * len(episode.seeds)
        return outcome


@pytest.mark.parametrize("name, message", [
    ("WindowsClaimsTheReference", "its states do not follow from its inputs"),
    ("WindowsReportsRegret", "its extra columns 'regret' are the bench's own"),
])
def test_a_time_varying_benchs_costs_are_its_own(name, message):
    s = settings(f"--controllers=fixed,{THIS}:{name}", *LTV)
    with pytest.raises(ValueError, match=rf"CONTROLLERS '{THIS}:{name}': {message}"):
        chunk(s)


def test_the_pendulums_bench_checks_states_with_its_own_nonlinear_dynamics():
    s = settings(f"--controllers=fixed,{THIS}:WindowsClaimsTheReference", "--system=pendulum", "--terminal_cost=myopic",
                 "--horizons=1,2", "--episode_length=20", "--out_dir=unused")
    with pytest.raises(ValueError, match="its states do not follow from its inputs"):
        chunk(s)
    table = chunk(settings("--controllers=fixed", "--system=pendulum", "--terminal_cost=myopic", "--horizons=1,2",
                           "--episode_length=20", "--out_dir=unused"))
    assert not table["diverged"].any() and (table["regret"] > 0).all()
