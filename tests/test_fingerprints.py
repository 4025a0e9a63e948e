"""Every setting that names a file or folder is classified, and every input is in its sweep's fingerprint.

A setting holding text (a str, or a tuple of them) of a script, a predictor, a controller or a
system is one of: an **input**, declared where it is read, in the ``inputs`` of its predictor or
controller class (``experiment.run_inputs`` collects them for every sweep, whose fingerprint then
holds theirs: a rerun after one changed is refused as stale); an **output**; a **cache** kept
outside the fingerprints on purpose; a file or folder **read by a script without a sweep** (it
keeps no results between runs, so nothing of it can go stale); or **not a path**. The tables below
are the one place of that classification: a new text setting fails here until it is classified,
and an entry that names no setting fails too.
"""

import ast
import importlib
import re
from pathlib import Path

import pytest

import controllers
import experiment
import predictions
import systems
from harness import config, sweeps

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.name for p in ROOT.glob("*.py") if p.name.startswith(("run_", "plot_"))
                 or p.name in ("make_docs.py", "benchmark.py"))

OUTPUTS = {  # setting -> what its owner writes there
    "OUT_DIR": "a script's results folder (its settings.json records the fingerprint of its inputs)",
    "FIGURE_DIR": "a plot script's figures",
    "DOCS_DIR": "make_docs.py's pages, whose tables it checks, and their figures",
}
CACHES = {  # setting -> why it is outside the fingerprints
    "FORECAST_CACHE_DIR": "predictions/weather.py: a fitted forecast there is used only if it passes the check of its "
                          "key, so the cache changes how long a run fits, never what it computes",
}
READ_WITHOUT_A_SWEEP = {  # script -> the settings that name what it reads; it recomputes all of its output every run
    "make_docs.py": ("FIGURE_DIR", "PARAM_NOISE_DIR", "NN_DIR", "BEST_HORIZON_DIR", "ADAPTIVE_DIRS", "PAPER_SYSTEM_DIRS",
                     "PUBLISHED_DIRS", "NETWORK_ADAPTIVE_DIR", "SUITE_DIRS", "BUILDING_YEAR_CSV"),
    "plot_adaptive_horizon.py": ("ADAPTIVE_DIRS", "PAPER_SYSTEM_DIRS", "PUBLISHED_DIRS", "NETWORK_DIR"),
    "plot_asymptotics.py": ("CURVE_DIRS", "DECAYING_DIRS"),
    "plot_best_horizon.py": ("BEST_HORIZON_DIR",),
    "plot_building.py": ("BUILDING_DIRS", "FORECAST_DIRS", "ONLINE_DIRS", "YEAR_DIR", "WEEK_DIR", "WEEK_FORECAST_DIR",
                         "WEEK_ONLINE_DIR"),
    "plot_compute_front.py": ("COMPUTE_FRONT_DIRS", "HEDGE_DIRS"),
    "plot_dynamic_regret.py": ("PARAM_NOISE_DIR", "REGRET_CURVE_DIR", "NN_PREDICTION_DIR", "SYSTEM_SWEEP_DIRS",
                               "SYSTEM_GRID_DIRS", "SYSTEM_CURVE_DIRS"),
    "plot_per_step_error.py": ("PARAM_NOISE_DIR", "SYSTEM_GRID_DIRS"),
    "plot_perturbation_analysis.py": ("PERTURBATION_DIR",),
    "plot_suite.py": ("SUITE_DIRS",),
    "run_perturbation_analysis.py": ("PARAM_NOISE_DIR", "REGRET_CURVE_DIRS", "SYSTEM_CURVE_DIRS"),
}
NOT_PATHS = {  # text settings that name no file or folder
    "PREDICTIONS", "SYSTEM", "SYSTEMS", "VARIANT", "VARIANTS", "NOISE_TYPES", "NOISE_MODEL", "TERMINAL_COST",
    "BACKEND", "REGRET_BACKEND", "COMPUTE_BACKEND", "CONTROLLERS", "FORECASTERS", "DEVICE", "SWEPT",
    "SCHEDULER",  # a Dask scheduler's network address
    "FIGURES", "SEASONS", "REFERENCE", "WEEK_FORECASTERS", "WEEK_CONTROLLER", "FAN_FORECASTER", "SECONDS",
    "ACCOUNTINGS", "DEFINITIONS", "BUILDING_YEAR_CONTROLLERS", "BUILDING_YEAR_FORECASTERS",
}


def _text(value):
    return isinstance(value, str) or (isinstance(value, tuple) and bool(value) and all(isinstance(v, str) for v in value))


def _defaults(parameters):
    """A plug-in's ``PARAMETERS`` as name -> default (a system's are ``systems.Parameter``)."""
    return {name: getattr(value, "default", value) for name, value in parameters.items()}


def _plug_ins():
    """``(owner, class or module, its settings)`` of every built-in predictor, controller and system."""
    out = [(f"PREDICTIONS {name}", cls, _defaults(getattr(cls, "PARAMETERS", {})))
           for name in predictions.REGISTRY for cls in [experiment.predictor_class(name)]]
    out += [(f"CONTROLLERS {name}", cls, _defaults(getattr(cls, "PARAMETERS", {})))
            for name in controllers.REGISTRY for cls in [controllers.find(name)]]
    out += [(f"SYSTEM {name}", module, {**_defaults(getattr(module, "PARAMETERS", {})),
                                         **getattr(module, "DEFAULTS", {})})
            for name, path in systems.REGISTRY.items() for module in [importlib.import_module(path)]]
    return out


def _owners():
    """``(owner, its declared inputs, its settings)`` of every script and built-in plug-in."""
    scripts = [(script, (), config.constants(vars(importlib.import_module(script[:-3])))) for script in SCRIPTS]
    return scripts + [(owner, tuple(getattr(made, "inputs", ())), settings) for owner, made, settings in _plug_ins()]


def _kinds(owner, name, inputs):
    """Every class the tables give setting ``name`` of ``owner`` (exactly one when it is classified)."""
    tables = (("input", inputs), ("read without a sweep", READ_WITHOUT_A_SWEEP.get(owner, ())), ("output", OUTPUTS),
              ("cache", CACHES), ("not a path", NOT_PATHS))
    return [kind for kind, names in tables if name in names]


def test_every_text_setting_of_every_script_predictor_controller_and_system_is_classified_once():
    owners = _owners()
    unclassified = [f"{owner}: {name} = {value!r}" for owner, inputs, settings in owners
                    for name, value in settings.items() if _text(value) and not _kinds(owner, name, inputs)]
    assert not unclassified, ("classify in tests/test_fingerprints.py (a file or folder that a predictor or controller "
                              "reads: in the inputs of its class, which experiment.run_inputs collects for the sweeps; one "
                              "that a sweep script reads itself: collected there too): " + "; ".join(unclassified))
    # a script's reads override its outputs (make_docs.py reads the plots' FIGURE_DIR); nothing else is in two classes
    twice = [f"{owner}: {name} ({', '.join(kinds)})" for owner, inputs, settings in owners for name in settings
             if len(kinds := _kinds(owner, name, inputs)) > 1 and kinds != ["read without a sweep", "output"]]
    assert not twice, "; ".join(twice)


def test_every_entry_of_the_classification_is_a_text_setting_of_its_owner():
    owners = _owners()
    text = {name for _, _, settings in owners for name, value in settings.items() if _text(value)}
    assert sorted((set(OUTPUTS) | set(CACHES) | NOT_PATHS) - text) == []
    settings_of = {owner: settings for owner, _, settings in owners}
    for owner, names in READ_WITHOUT_A_SWEEP.items():
        assert [name for name in names if not _text(settings_of[owner].get(name))] == [], owner
    for owner, inputs, settings in owners:  # a declared input is a text setting of its owner's own
        assert [name for name in inputs if not isinstance(settings.get(name), str)] == [], owner


def _sweeps(script):
    """The calls of ``sweeps.open_sweep`` (or ``Sweep``) in a script's source."""
    calls = [node for node in ast.walk(ast.parse((ROOT / script).read_text())) if isinstance(node, ast.Call)]
    return [call for call in calls
            if getattr(call.func, "attr", getattr(call.func, "id", None)) in ("open_sweep", "Sweep")]


@pytest.mark.parametrize("script", [script for script in SCRIPTS if _sweeps(script)])
def test_every_sweep_fingerprints_the_inputs_that_run_inputs_collects(script):
    for call in _sweeps(script):
        given = {keyword.arg: keyword.value for keyword in call.keywords}.get("inputs")
        assert isinstance(given, ast.Call) and ast.unparse(given.func) == "experiment.run_inputs", (
            f"{script}: its sweep's inputs= is not experiment.run_inputs(...)")


def test_a_script_that_reads_a_folder_named_by_its_own_settings_has_no_sweep():
    assert [script for script in READ_WITHOUT_A_SWEEP if _sweeps(script)] == []


def test_run_inputs_collects_every_declared_input_that_is_set_and_none_set_to_empty(monkeypatch):
    # the inputs of the predictor's class, without making it (which reads them)
    monkeypatch.setattr(experiment, "predictor", lambda s: experiment.predictor_class(s["PREDICTIONS"]))
    declared = [(owner, made, settings) for owner, made, settings in _plug_ins() if getattr(made, "inputs", ())]
    assert {owner for owner, _, _ in declared} >= {"PREDICTIONS file", "PREDICTIONS network", "PREDICTIONS weather",
                                                   "CONTROLLERS hedge", "CONTROLLERS adaptive-hedge"}
    for owner, made, settings in declared:
        kind, name = owner.split(" ", 1)
        base = {"PREDICTIONS": name if kind == "PREDICTIONS" else "noise",
                "CONTROLLERS": ("fixed",) + ((name,) if kind == "CONTROLLERS" else ())}
        for setting in made.inputs:
            s = {**base, **settings, setting: "some/folder"}
            assert setting in experiment.run_inputs(s), owner
            assert setting not in experiment.run_inputs({**s, setting: ""}), owner


def test_an_input_that_is_not_a_finished_folder_is_refused_naming_its_setting(tmp_path):
    with pytest.raises(config.ConfigError, match=rf"^COMPUTE_SECONDS: {re.escape(str(tmp_path / 'none'))} is not a "
                                                 r"finished results folder \(.*\); make it first$"):
        sweeps.Sweep("run_x.py", {"OUT_DIR": str(tmp_path / "out"), "COMPUTE_SECONDS": str(tmp_path / "none")},
                     ["a"], inputs=("COMPUTE_SECONDS",))
    assert not (tmp_path / "out").exists()
