"""The run scripts' shared view of an experiment: the settings' system, its predictor and OPT.

The harness (``harness/``) knows no system; this module is where the scripts' settings meet the
study's mathematics. ``--system=<name>`` names a module of ``systems`` (its registry or an import
path): :func:`system_module` finds and checks it, :func:`check_system` checks the settings
against it before any work, and the functions below it pass the settings to its interface.
``--predictions=<name>`` names a predictor of ``predictions`` (its registry or an import path
``package.module:Name``): :func:`predictor` makes it and checks its axes, :func:`check_predictor`
tries it at the run's smallest and largest horizons before any work, and :func:`predict` gives the
predictions of a horizon. Every call of a plug-in's code goes through ``config.plug_in``: whatever it
raises is one line naming the plug-in (and the horizon), before the sweep or during it.
:func:`check_shared` checks the settings that several scripts share (noise types and models,
seeds, episode lengths, variants, terminal costs, workers).
"""

import inspect
import io
import json
import math
import numbers

import pandas as pd

import controllers
import ltv_system
import mpc
import predictions
from predictions import from_file, noise_models
import systems
from harness import budget, config, parallel, store

# Upper bounds of the size settings: generous (far beyond any study here) but finite, so that a typo
# (--seeds=0..1000000000) is refused at once; what fits the machine is checked by the budget below.
MAX_EPISODE_LENGTH = 10**9  # T: a billion steps (the system's data alone are then 200 GB)
MAX_SEEDS = 10**6  # entries of SEEDS, NOISE_SEEDS, SYSTEM_SEEDS
MAX_SEED = 2**63 - 1  # numpy's generators take seeds below 2**64; the episodes' seeds S + 1,000,003 e stay below
# The process itself: the interpreter with numpy, pandas, scipy and the study's modules (77 MB measured for a
# tiny grid run, /usr/bin/time -v), and per step of an episode's true system and its OPT (data, gains, values)
# and the time of OPT per step: run_ltv_ground_truth_parameters.py --episode_length=1000000 --system_seeds=100,101
# peaked at 520 MB in 229 s here (estimates).
PROCESS_BYTES = 100 * 2**20
SYSTEM_STEP_BYTES = 500
OPT_STEP_SECONDS = 1.2e-4

# Errors of this size are a thousand times the data (every episode diverges from eps = 1e3 on);
# beyond it the costs overflow double precision.
MAX_NOISE_STRENGTH = 1e6


def check_shared(s):
    """Checks of the constants that several run scripts share, for those that ``s`` has."""
    checks = {
        "NOISE_MODEL": lambda v: noise_models.check(v, s.get("NOISE_TYPES", ())),
        "NOISE_TYPES": lambda v: config.check_choices("NOISE_TYPES", v, ltv_system.NOISE_TYPES),
        "NOISE_STRENGTHS": lambda v: config.check_numbers("NOISE_STRENGTHS", v, 0.0, MAX_NOISE_STRENGTH),
        "SEEDS": lambda v: check_seeds("SEEDS", v),
        "NOISE_SEEDS": lambda v: check_seeds("NOISE_SEEDS", v),
        "SYSTEM_SEED": lambda v: config.check_numbers("SYSTEM_SEED", v, 0, MAX_SEED, integer=True),
        "SYSTEM_SEEDS": lambda v: check_seeds("SYSTEM_SEEDS", v),
        "EPISODE_LENGTH": lambda v: config.check_numbers("EPISODE_LENGTH", v, 1, MAX_EPISODE_LENGTH, integer=True),
        "EPISODE_LENGTHS": lambda v: config.check_numbers("EPISODE_LENGTHS", v, 1, MAX_EPISODE_LENGTH, integer=True),
        "VARIANT": lambda v: config.check_choices("VARIANT", v, ltv_system.VARIANTS),
        "TERMINAL_COST": lambda v: config.check_choices("TERMINAL_COST", v, mpc.TERMINAL_COSTS),
    }
    for name, check in checks.items():
        if name in s:
            check(s[name])
    if "WORKERS" in s:
        parallel.check(s)


def check_seeds(name, seeds):
    """A tuple of seeds: each in [0, MAX_SEED], at most MAX_SEEDS of them."""
    seeds = seeds if isinstance(seeds, tuple) else (seeds,)
    if len(seeds) > MAX_SEEDS:
        raise config.ConfigError(f"{name}: {len(seeds):,} seeds is more than the {MAX_SEEDS:,} allowed")
    config.check_numbers(name, seeds, 0, MAX_SEED, integer=True)


# The systems a grid or curve script can run are modules with one interface (``systems``): the
# built-in ones of systems.REGISTRY, or a user's module named by its import path.


def system_module(s):
    """The module of the settings' SYSTEM, checked for every part of the interface of ``systems``."""
    name = s["SYSTEM"]
    path = systems.REGISTRY.get(name, name)
    module = config.plug_in(f"SYSTEM: {name!r} is neither a built-in system ({', '.join(systems.REGISTRY)}) nor an "
                            f"importable system module: importing {path!r}", config.load, path)
    missing = [part for part in systems.INTERFACE if not hasattr(module, part)]
    if missing:
        raise config.ConfigError(f"SYSTEM {name!r}: its module {module.__name__} lacks {', '.join(missing)} "
                          "of the system interface (see systems/__init__.py)")
    not_callable = [part for part in systems.FUNCTIONS + ("check",)
                    if hasattr(module, part) and not callable(getattr(module, part))]
    if not_callable:
        raise config.ConfigError(f"SYSTEM {name!r}: {', '.join(not_callable)} of its module {module.__name__} "
                          "must be a function (see systems/__init__.py)")
    backends = module.BACKENDS
    if not (isinstance(backends, tuple) and backends and all(isinstance(b, str) for b in backends)):
        raise config.ConfigError(f"SYSTEM {name!r}: BACKENDS of its module {module.__name__} must be a non-empty tuple "
                          f"of backend names, got {backends!r}")
    parameters = getattr(module, "PARAMETERS", {})
    if not (isinstance(parameters, dict) and all(isinstance(p, systems.Parameter) and n.isupper()
                                                 for n, p in parameters.items())):
        raise config.ConfigError(f"SYSTEM {name!r}: PARAMETERS of its module {module.__name__} must be a dict of "
                                 f"UPPER_CASE names to systems.Parameter, got {parameters!r}")
    return module


def check_system(s):
    """SYSTEM, its own parameters, a BACKEND that can solve it, and the system's own checks."""
    module = system_module(s)
    for name, parameter in getattr(module, "PARAMETERS", {}).items():
        config.check_numbers(name, s[name], parameter.low, parameter.high, allow_inf=parameter.allow_inf)
    if s["BACKEND"] not in module.BACKENDS:
        why = " (the riccati backend solves unconstrained problems only)" if s["BACKEND"] == "riccati" else ""
        raise config.ConfigError(f"BACKEND: {s['BACKEND']!r} cannot solve SYSTEM {s['SYSTEM']!r}{why}; it needs "
                          + " or ".join(f"--backend={b}" for b in module.BACKENDS))
    if hasattr(module, "check"):  # a plug-in refuses a setting with a ValueError naming it
        _system_call(s, module, "check", s, refusal="")
    # the data's shapes and cost matrices, on an episode of two steps
    system = _system_call(s, module, "make_system", s, 2,
                          refusal=f"SYSTEM {s['SYSTEM']!r}: its data are inconsistent: ")
    if not isinstance(system, ltv_system.LTVSystem):
        raise config.ConfigError(f"SYSTEM {s['SYSTEM']!r}: make_system must return an ltv_system.LTVSystem, "
                          f"got {type(system).__name__}")


def _system_call(s, module, part, *arguments, refusal=None):
    """``part`` of the settings' system module called with ``arguments``: what it returns, or a ConfigError in one
    line naming it (``config.plug_in``; with ``refusal``, a ValueError is its refusal of a setting)."""
    hint = "" if refusal is None else " (a system refuses settings with ValueError)"
    return config.plug_in(f"SYSTEM {s['SYSTEM']!r}: {part} of its module {module.__name__}", getattr(module, part),
                          *arguments, refusal=refusal, hint=hint)


def make_system(s, T):
    """The true data of the settings' SYSTEM for an episode of ``T`` steps, read-only (``ltv_system.read_only``):
    every plug-in that reads them (a predictor, a controller) reads these arrays, and none can write into them."""
    return ltv_system.read_only(_system_call(s, system_module(s), "make_system", s, T))


def dimensions(s):
    """The state and input dimensions ``(n, m)`` of the settings' SYSTEM, from its data."""
    layout = make_system(s, 2).layout
    return layout.n, layout.m


def system_columns(s):
    """The columns that name the settings' system in a results table."""
    return {"system": s["SYSTEM"], **_system_call(s, system_module(s), "columns", s)}


def solve_opt(s, system):
    """OPT of the settings' SYSTEM on the true data of ``system``, read-only as the data are."""
    return ltv_system.read_only(_system_call(s, system_module(s), "solve_opt", s, system))


_SOLVED = {}  # (settings, T) -> (system, OPT) in this process: see system_and_opt


def system_and_opt(s, T):
    """The settings' true system of ``T`` steps and its OPT, computed once per process.

    Every chunk of a grid asks for the same pair; a chunk computed on a worker computes it there
    once. (OPT of the constrained and nonlinear systems is a solve of the whole episode.)
    """
    key = (json.dumps(store.jsonable(s), sort_keys=True), T)
    if key not in _SOLVED:
        if len(_SOLVED) >= 8:
            _SOLVED.clear()
        system = make_system(s, T)
        _SOLVED[key] = system, solve_opt(s, system)
    return _SOLVED[key]


def run_online(s, system, predictions, progress):
    """Online MPC of the settings' SYSTEM and BACKEND for ``predict(s, system, k, <seeds>)``."""
    return _system_call(s, system_module(s), "run_online", s, system, predictions, progress)


def next_states(s):
    """``(system, x, u) -> [..., T, n]``: the true next state of every step of the settings' SYSTEM, its own
    ``next_states`` if it has a coefficient (a ConfigError if it lacks it), else that of its LQ data."""
    module = system_module(s)
    if not hasattr(module, "coefficient"):
        return ltv_system.next_states
    if not callable(getattr(module, "next_states", None)):
        raise config.ConfigError(f"SYSTEM {s['SYSTEM']!r}: its module {module.__name__} has a coefficient and no "
                                 "next_states(s, system, x, u), which the controllers' bench checks their states with "
                                 "(see systems/__init__.py)")
    return lambda system, x, u: module.next_states(s, system, x, u)


def check_unconstrained(s, what):
    """SYSTEM is solved by the Riccati backend (unconstrained LQ), as ``what`` needs: else a ConfigError saying so."""
    module = system_module(s)
    if "riccati" not in module.BACKENDS:
        raise config.ConfigError(f"SYSTEM: {what} those of the unconstrained LQ problem (the riccati backend); SYSTEM "
                                 f"{s['SYSTEM']!r} is solved by {', '.join(module.BACKENDS)}: run ltv, double-integrator "
                                 "or an unconstrained system of one's own")


def riccati_settings(s):
    """The settings a system module reads for the Riccati window solutions: the riccati backend, the myopic cost."""
    return dict(s, BACKEND="riccati", TERMINAL_COST="myopic")


def plug_in_parameters(s):
    """``configure``'s ``parameters`` for a script with a SYSTEM (and PREDICTIONS): the settings of their own.

    A system's ``PARAMETERS`` (``systems.Parameter``, checked by :func:`check_system`) and a
    predictor class's ``PARAMETERS`` (name -> default, checked by the predictor).
    """
    module = system_module(s)
    added = {name: p.default for name, p in getattr(module, "PARAMETERS", {}).items()}
    what = f"SYSTEM {s['SYSTEM']}"
    if "PREDICTIONS" in s:
        made = predictor_class(s["PREDICTIONS"])
        own = getattr(made, "PARAMETERS", {})
        clash = sorted(set(own) & set(added))
        if clash:
            raise config.ConfigError(f"PREDICTIONS {s['PREDICTIONS']!r} and SYSTEM {s['SYSTEM']!r} both declare "
                                     f"{', '.join(clash)}")
        added.update(own)
        what += f" or PREDICTIONS {s['PREDICTIONS']}"
    if "CONTROLLERS" in s:  # a controller's own settings (hedge's compute price), only when it is named
        declared = []  # the PARAMETERS read so far: a subclass's inherited ones are the same settings
        for name in dict.fromkeys(s["CONTROLLERS"]):
            try:
                cls = controllers.find(name)
            except (KeyError, ValueError):
                continue  # not a controller: refused by the script's check, naming it
            parameters = getattr(cls, "PARAMETERS", {})
            if any(parameters is one for one in declared):
                continue
            declared.append(parameters)
            own = {key: getattr(value, "default", value) for key, value in parameters.items()}
            clash = sorted(set(own) & set(added))
            if clash:
                raise config.ConfigError(f"CONTROLLERS {name!r} declares {', '.join(clash)}, which another plug-in has")
            added.update(own)
            if own:
                what += f" or CONTROLLERS {name}"
    return added, what


def system_defaults(s):
    """``configure``'s ``defaults`` for a script with a SYSTEM: the system's own ``DEFAULTS``."""
    return getattr(system_module(s), "DEFAULTS", {}), f"SYSTEM {s['SYSTEM']}"


# What a controller is told comes from a predictor (``predictions``): the built-in ones of
# predictions.REGISTRY, or a user's class or forecaster function named by its import path.

# The columns of the scripts' results beside a predictor's axes and the system's own (``columns(s)``): no axis may
# take one of these names (check_axes). A test runs the scripts' chunks and checks that each of their columns is here.
RESULT_COLUMNS = (
    # mpc.evaluate: the metrics of an episode
    "cost", "opt_cost", "regret", "regret_published", "per_step_error", "sum_e2", "per_step_error_published",
    "diverged", "inaccurate_solves", "failed_solves", "opt_status", "opt_failed", "opt_suspect",
    # the grids and the constant columns of run_ltv_with_param_noise.py and run_ltv_dynamic_regret_curve_analysis.py
    "horizon", "seed", "horizon_ratio", "episode_length", "system", "system_seed", "variant", "backend",
    "terminal_cost",
    # run_adaptive_horizon.py: a controller's row (controllers' benches), hedge's and adaptive-hedge's own columns
    "controller", "episode", "cost_vs_lqr", "median_horizon", "noise_model", "hedge_best_loss", "hedge_bound",
    "hedge_delay", "hedge_delay_price", "hedge_fixed_bound", "hedge_gaps", "hedge_mean_horizon", "hedge_mixed",
    "hedge_seconds_per_step", "hedge_truncation", "hedge_worst_case", "adaptive_bound", "adaptive_excess",
    "adaptive_interval_regret", "adaptive_static",
    # run_compute_front.py: results.csv and k_star.csv (metrics.compute_front)
    "regret_mean", "regret_std", "regret_min", "regret_max", "n_seeds", "n_diverged", "seconds_per_step",
    "cpu_seconds_per_step", "timing_runs", "timing_episodes", "timing_regret_gap", "regret_backend", "tolerance",
    "k_star", "k_star_tol", "k_star_tol_cpu", "regret_at_k_star", "regret_at_k_star_tol", "seconds_at_k_star",
    "seconds_at_k_star_cpu", "seconds_at_k_star_tol", "seconds_at_k_star_tol_cpu", "front", "front_cpu",
)

_PARTS = ("axes", "seeded", "predict")  # what a predictor has (predictions/__init__.py)
_PREDICTORS = {}  # settings -> the predictor made for them, in this process


def predictor_class(name):
    """The class (or wrapped forecaster) that PREDICTIONS ``name`` names, or a ConfigError saying why not."""
    path = predictions.REGISTRY.get(name, name)
    module_path, _, attribute = path.partition(":")
    if not attribute:
        raise config.ConfigError(f"PREDICTIONS: {name!r} is neither a built-in predictor ({', '.join(predictions.REGISTRY)}) "
                                 "nor an import path package.module:Name of a predictor class or forecaster function")
    module = config.plug_in(f"PREDICTIONS: cannot import {module_path!r} of {name!r}: importing it", config.load,
                            module_path)
    if not hasattr(module, attribute):
        raise config.ConfigError(f"PREDICTIONS: the module {module.__name__} has no {attribute!r}")
    made = getattr(module, attribute)
    if inspect.isclass(made):
        parameters = getattr(made, "PARAMETERS", {})
        if not (isinstance(parameters, dict) and all(isinstance(n, str) and n.isupper() for n in parameters)):
            raise config.ConfigError(f"PREDICTIONS {name!r}: PARAMETERS must be a dict of UPPER_CASE names to "
                                     f"defaults, got {parameters!r}")
        return made
    if callable(made):  # a forecaster function
        return lambda s: predictions.Forecaster(made, name)
    raise config.ConfigError(f"PREDICTIONS: {name!r} is a {type(made).__name__}, not a predictor class or a "
                             "forecaster function (see predictions/__init__.py)")


def predictor(s):
    """The settings' predictor (PREDICTIONS), made once per settings in this process, checked."""
    key = json.dumps(store.jsonable(s), sort_keys=True)
    if key not in _PREDICTORS:
        name = s.get("PREDICTIONS", "noise")
        made = config.plug_in(f"PREDICTIONS {name!r}: making it", predictor_class(name), s, refusal="",
                              hint=" (a predictor refuses settings with ValueError)")
        parts = config.plug_in(f"PREDICTIONS {name!r}: reading its parts", lambda: {
            part: getattr(made, part) for part in _PARTS + ("inputs",) if hasattr(made, part)})
        missing = [part for part in _PARTS if part not in parts]
        if missing:
            raise config.ConfigError(f"PREDICTIONS {name!r}: the predictor lacks {', '.join(missing)} "
                                     "(see predictions/__init__.py)")
        check_axes(f"PREDICTIONS {name!r}", parts["axes"], s)
        inputs = parts.get("inputs", ())
        if not (isinstance(inputs, (tuple, list)) and all(isinstance(one, str) for one in inputs)):
            raise config.ConfigError(f"PREDICTIONS {name!r}: its inputs must be a tuple of names of settings, "
                                     f"got {inputs!r}")
        unknown = [one for one in inputs if one not in s and one not in getattr(made, "PARAMETERS", {})]
        if unknown:
            raise config.ConfigError(f"PREDICTIONS {name!r}: its inputs name {', '.join(map(repr, unknown))}, which is "
                                     "not a setting of this run (a predictor's own settings are its PARAMETERS)")
        if len(_PREDICTORS) >= 8:
            _PREDICTORS.clear()
        _PREDICTORS[key] = made
    return _PREDICTORS[key]


def check_axes(what, axes, s):
    """A ConfigError naming ``what`` (the predictor) unless ``axes`` are a predictor's axes: a dict of column names
    to non-empty tuples of distinct values, the values of an axis all strings, all booleans or all numbers (not
    NaN), written to a table and read back as they are, no name a column of the scripts' results
    (:data:`RESULT_COLUMNS`, the system's own columns)."""
    if not (isinstance(axes, dict) and axes and all(isinstance(v, tuple) and v for v in axes.values())):
        raise config.ConfigError(f"{what}: its axes must be a dict of column names to non-empty tuples of values, "
                                 f"got {axes!r}")
    taken = set(RESULT_COLUMNS) | set(system_columns(s))
    for name, values in axes.items():
        if not isinstance(name, str) or not name or name in taken:
            why = "a column of the scripts' results" if name in taken else "not a column name"
            raise config.ConfigError(f"{what}: its axis {name!r} is {why}; name it otherwise")
        kinds = {next((kind for kind in (bool, str, numbers.Real) if isinstance(value, kind)), None)
                 for value in values}
        if len(kinds) != 1 or None in kinds:
            raise config.ConfigError(f"{what}: the values of its axis {name!r} must be all strings, all booleans or "
                                     f"all numbers, got {values!r}")
        if any(isinstance(value, numbers.Real) and math.isnan(value) for value in values):
            raise config.ConfigError(f"{what}: its axis {name!r} holds NaN, got {values!r}")
        if len(set(values)) != len(values):
            raise config.ConfigError(f"{what}: its axis {name!r} has duplicated values: {values!r}")
        read = tuple(pd.read_csv(io.StringIO(pd.DataFrame({name: values}).to_csv(index=False)))[name].tolist())
        if str in kinds and read != values:  # a table's reader makes numbers, booleans or NaN of some strings
            raise config.ConfigError(f"{what}: the strings of its axis {name!r} read back from a results table as "
                                     f"{read!r}, not as {values!r}; give numbers as numbers, no empty string")


def truth(s, system):
    """What the settings' predictor predicts of ``system``: its data and, if it has them, its coefficient and weather."""
    module = system_module(s)
    coefficient = _system_call(s, module, "coefficient", s, system.T) if hasattr(module, "coefficient") else None
    weather = _system_call(s, module, "weather", s, system.T) if hasattr(module, "weather") else None
    return ltv_system.read_only(predictions.Truth(system, coefficient, getattr(module, "DRAW_ENTRIES", None), weather))


def prediction_axes(s):
    """The columns (and values) that label the predictions' batch in a results table, before the seed."""
    return predictor(s).axes


def run_inputs(s):
    """The settings that name the files and finished folders a run reads: its sweep's ``inputs``, whose fingerprints
    are part of its own (``harness.sweeps.Sweep``).

    The one place they are collected, for every sweep: the ``inputs`` of the settings' predictor
    (PREDICTIONS) and of the class of each controller of CONTROLLERS, each once; a setting set to
    "" (not used) is none. Where the scripts' path-valued settings are classified: tests/test_fingerprints.py.
    """
    plug_ins = [predictor(s)] if "PREDICTIONS" in s else []
    plug_ins += [controllers.find(name) for name in dict.fromkeys(s.get("CONTROLLERS", ()))]
    values = {}  # input -> the file or folder it names: the setting, else its plug-in's default (its PARAMETERS)
    for plug_in in plug_ins:
        for name in getattr(plug_in, "inputs", ()):
            default = getattr(plug_in, "PARAMETERS", {}).get(name, "")
            values.setdefault(name, s.get(name, getattr(default, "default", default)))
    return tuple(name for name, value in values.items() if value != "")


def prediction_kept(s):
    """The files of OUT_DIR the settings' predictor keeps there (glob patterns, e.g. the weather's fitted forecasts):
    recorded with the results in settings.json and removed with them (``harness.sweeps.Sweep``'s ``extra``)."""
    kept = getattr(predictor_class(s.get("PREDICTIONS", "noise")), "kept", None)
    return tuple(kept(s)) if kept else ()


def _predictor_call(s, part, k, call, *arguments):
    """``call(*arguments)``, ``part`` of the settings' predictor at horizon ``k``: what it returns, or a ConfigError
    in one line naming the predictor and the horizon (``config.plug_in``; a ValueError names what it refuses)."""
    name = s.get("PREDICTIONS", "noise")
    return config.plug_in(f"PREDICTIONS {name!r}: {part} at horizon {k}", call, *arguments,
                          refusal=f"PREDICTIONS {name!r} at horizon {k}: ")


def predict(s, system, k, seeds):
    """The predictions of horizon ``k`` of the settings' predictor, batch [*axes, len(seeds)]: or a ConfigError in
    one line naming the predictor and the horizon."""
    made = predictor(s)
    shape = tuple(len(values) for values in made.axes.values()) + (len(seeds),)
    if k == 0:
        return predictions.horizon_zero(truth(s, system), shape)
    got = _predictor_call(s, "predict", k, made.predict, truth(s, system), k, tuple(seeds))
    linear = got.linear if isinstance(got, predictions.NonlinearPredictions) else got
    if not isinstance(linear, ltv_system.Predictions) or linear.batch_shape != shape or linear.k != k:
        what = (f"batch {linear.batch_shape}, horizon {linear.k}" if isinstance(linear, ltv_system.Predictions)
                else type(linear).__name__)
        raise config.ConfigError(f"PREDICTIONS {s.get('PREDICTIONS', 'noise')!r}: predict gave {what}; expected "
                                 f"ltv_system.Predictions of batch {shape} (its axes, then the seeds) and horizon {k}")
    return got


def entry_alone(s):
    """Whether the settings' predictor gives one entry of its axes without the others (:func:`predict_entry`)."""
    made = predictor(s)
    return not made.seeded and hasattr(made, "fields")


def predict_entry(s, system, k, seeds, i):
    """Entry ``i`` of :func:`predict`'s axes (flat, in the order of their product), batch [1, 1, len(seeds)].

    A predictor that is not seeded and has ``fields`` (predictions/__init__.py: what its ``predict``
    is made of) gives it from that entry's fields alone: the values :func:`predict` holds there,
    without making every other entry's (a chunk per entry would make them all once each).
    """
    made, shape = predictor(s), (1, 1, len(seeds))
    if k > 0 and entry_alone(s):
        known = truth(s, system)

        def entry():
            label, fields = list(made.fields(known, k).items())[i]
            return predictions.from_fields(known, k, fields, f"PREDICTIONS {s.get('PREDICTIONS')!r}, entry {label!r}")

        one = _predictor_call(s, "fields", k, entry)
        return predictions.take(predictions.stack([one], len(seeds)), (0,), shape)
    lengths = tuple(len(values) for values in made.axes.values())
    return predictions.take(predict(s, system, k, seeds), _unravel(i, lengths), shape)


def predictor_fields(s, system, k):
    """The predicted fields of every entry of the settings' predictor at horizon ``k`` (its ``fields``), each checked
    as ``--predictions=file`` reads a file of them back (``from_file.check_fields``, then ``predictions.from_fields``
    against ``system`` at ``k``): a ConfigError naming the predictor, the entry and the field if not."""
    name = s.get("PREDICTIONS", "noise")
    known = truth(s, system)
    made = _predictor_call(s, "fields", k, predictor(s).fields, known, k)
    if not isinstance(made, dict) or not made:
        raise config.ConfigError(f"PREDICTIONS {name!r}: fields gave {type(made).__name__}; expected a dict of "
                                 "entries' labels to their predicted fields (predictions/__init__.py)")
    for label, fields in made.items():
        where = f"PREDICTIONS {name!r}" + ("" if label == name else f", entry {label!r}")
        try:
            from_file.check_fields(fields, where)
            predictions.from_fields(known, k, fields, where)
        except ValueError as error:
            raise config.ConfigError(str(error)) from None
    return made


def _unravel(i, lengths):
    """The indices of flat entry ``i`` of axes of ``lengths`` (numpy's unravel_index, C order)."""
    out = []
    for length in reversed(lengths):
        i, j = divmod(i, length)
        out.append(j)
    return tuple(reversed(out))


def check_predictor(s, T, horizons, seeds="SEEDS"):
    """The settings' predictor made and tried on ``T`` steps at the smallest and the largest of the run's
    ``horizons`` (those >= 1; horizon 0 is every predictor's) before any work: a ConfigError if not (the noise
    models, whose settings check_shared checks, are made only).

    ``seeds``: the name of the setting of noise seeds; a predictor that is not seeded takes exactly one.
    """
    name, values = seeds, s[seeds]
    made = predictor(s)
    if not made.seeded and len(s[name]) != 1:
        raise config.ConfigError(f"{name}: the predictions of PREDICTIONS {s.get('PREDICTIONS')!r} do not depend on "
                                 f"the noise seed; give one (--{name.lower()}={s[name][0]})")
    if isinstance(made, noise_models.NoisePredictor):  # the noise models' settings are checked by check_shared
        return
    tried = [k for k in horizons if k >= 1]
    if not tried:
        return
    system = make_system(s, T)
    for k in sorted({min(tried), max(tried)}, reverse=True):  # the largest first: the one most often refused
        got = predict(s, system, k, values[:1] if made.seeded else values)
    if isinstance(got, predictions.NonlinearPredictions) != hasattr(system_module(s), "coefficient"):
        raise config.ConfigError(f"PREDICTIONS {s.get('PREDICTIONS')!r}: SYSTEM {s['SYSTEM']!r} "
                                 + ("has a coefficient; its predictions must be predictions.NonlinearPredictions"
                                    if hasattr(system_module(s), "coefficient") else
                                    "is LQ; its predictions must be ltv_system.Predictions"))


def plug_ins(s):
    """The settings' system module and predictor, found and made: what a Dask worker checks it can import."""
    system_module(s)
    predictor(s)


# What a sweep will cost (harness/budget.py): the arrays its chunks allocate, sized from the settings.

def error_width(s, seeds):
    """The columns of drawn errors per step of the settings' system and noise types, and its ``Layout``
    (every column if the system's predictions do not say)."""
    system = make_system(s, 2)
    if not isinstance(predictor(s), noise_models.NoisePredictor):  # predictions of one's own: every column
        return system.layout.size, system.layout
    made = predict(s, system, 1, seeds[:1])
    made = getattr(made, "linear", made)  # a nonlinear system's: its linear data's
    columns = getattr(getattr(made, "errors", None), "columns", slice(0, system.layout.size))
    return columns.stop - columns.start, system.layout


def chunk_estimate(s, T, k, seeds, error_width):
    """``(bytes, seconds)`` of one chunk of the grid: every entry of the predictions' batch (noise type and
    strength) for ``seeds`` at horizon k on the settings' system of T steps, its OPT (solved in every
    chunk: an upper bound where a process solves it once) and the evaluation (``mpc.run_estimate``).
    ``error_width``: :func:`error_width` of the settings."""
    width, layout = error_width
    episodes = predictions.batch_size(prediction_axes(s), seeds)
    noise = isinstance(predictor(s), noise_models.NoisePredictor)  # its strengths share the draws
    draws = len(s["NOISE_TYPES"]) * len(seeds) if noise else episodes
    nbytes, seconds = mpc.run_estimate(episodes, draws, T, k, width, layout.size, s["BACKEND"])
    return nbytes + SYSTEM_STEP_BYTES * T, seconds + OPT_STEP_SECONDS * T


def sweep_estimate(chunks, rows_bytes, workers=1):
    """``(peak bytes, seconds)`` of a sweep whose chunks cost ``chunks`` (``(bytes, seconds)`` each), run
    ``workers`` at a time, and whose finished arrays take ``rows_bytes``: assembling them holds the
    chunks' arrays and their concatenation at once."""
    peak = max((nbytes for nbytes, _ in chunks), default=0.0)
    seconds = sum(s for _, s in chunks) / max(workers, 1)
    return PROCESS_BYTES + max(workers * peak, 2 * rows_bytes), seconds


def trajectory_bytes(episodes, T, layout):
    """Bytes of the states and inputs ``x [episodes, T+1, n]``, ``u [episodes, T, m]``."""
    return 8 * episodes * ((T + 1) * layout.n + T * layout.m)


def check_budget(s, estimate, sizes, defaults=None):
    """``harness.budget.check`` of the settings' estimate, ``sizes`` as ``(name, unit, count)`` triples,
    ``defaults`` the script's constants."""
    budget.check(s, estimate, [budget.Size(*size) for size in sizes], defaults=defaults)
