"""The run scripts' shared view of an experiment: the settings' system, its predictor and OPT.

The harness (``harness/``) knows no system; this module is where the scripts' settings meet the
study's mathematics. ``--system=<name>`` names a module of ``systems`` (its registry or an import
path): :func:`system_module` finds and checks it, :func:`check_system` checks the settings
against it before any work, and the functions below it pass the settings to its interface.
``--predictions=<name>`` names a predictor of ``predictions`` (its registry or an import path
``package.module:Name``): :func:`predictor` makes it, :func:`check_predictor` tries it on the
run's first chunk before any work, and :func:`predict` gives the predictions of a horizon.
:func:`check_shared` checks the settings that several scripts share (noise types and models,
seeds, episode lengths, variants, terminal costs, workers).
"""

import inspect
import json
import math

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
    try:
        module = config.load(systems.REGISTRY.get(name, name))
    except Exception as error:  # any failure to import the user's module is the user's input
        why = f"{type(error).__name__}: {' '.join(str(error).split())}"
        raise config.ConfigError(f"SYSTEM: {name!r} is neither a built-in system ({', '.join(systems.REGISTRY)}) nor an "
                          f"importable system module ({why})") from None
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
    if hasattr(module, "check"):
        try:  # a plug-in refuses a setting with a ValueError naming it
            module.check(s)
        except ValueError as error:
            raise config.ConfigError(str(error)) from None
        except Exception as error:  # anything else is a defect of the user's module: named, not a traceback
            raise config.ConfigError(_failed(s, module, "check", error)) from None
    try:  # the data's shapes and cost matrices, on an episode of two steps
        system = module.make_system(s, 2)
    except ValueError as error:
        raise config.ConfigError(f"SYSTEM {s['SYSTEM']!r}: its data are inconsistent: {error}") from None
    except Exception as error:
        raise config.ConfigError(_failed(s, module, "make_system", error)) from None
    if not isinstance(system, ltv_system.LTVSystem):
        raise config.ConfigError(f"SYSTEM {s['SYSTEM']!r}: make_system must return an ltv_system.LTVSystem, "
                          f"got {type(system).__name__}")


def _failed(s, module, part, error):
    """The one line for an exception other than ValueError raised by ``part`` of a system module."""
    return (f"SYSTEM {s['SYSTEM']!r}: {part} of its module {module.__name__} raised {type(error).__name__}: "
            f"{' '.join(str(error).split())[:160]} (a system refuses settings with ValueError)")


def make_system(s, T):
    """The true data of the settings' SYSTEM for an episode of ``T`` steps, read-only (``ltv_system.read_only``):
    every plug-in that reads them (a predictor, a controller) reads these arrays, and none can write into them."""
    return ltv_system.read_only(system_module(s).make_system(s, T))


def dimensions(s):
    """The state and input dimensions ``(n, m)`` of the settings' SYSTEM, from its data."""
    layout = make_system(s, 2).layout
    return layout.n, layout.m


def system_columns(s):
    """The columns that name the settings' system in a results table."""
    return {"system": s["SYSTEM"], **system_module(s).columns(s)}


def solve_opt(s, system):
    """OPT of the settings' SYSTEM on the true data of ``system``, read-only as the data are."""
    return ltv_system.read_only(system_module(s).solve_opt(s, system))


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
    return system_module(s).run_online(s, system, predictions, progress)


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

_PARTS = ("axes", "seeded", "predict")  # what a predictor has (predictions/__init__.py)
_PREDICTORS = {}  # settings -> the predictor made for them, in this process


def predictor_class(name):
    """The class (or wrapped forecaster) that PREDICTIONS ``name`` names, or a ConfigError saying why not."""
    path = predictions.REGISTRY.get(name, name)
    module_path, _, attribute = path.partition(":")
    if not attribute:
        raise config.ConfigError(f"PREDICTIONS: {name!r} is neither a built-in predictor ({', '.join(predictions.REGISTRY)}) "
                                 "nor an import path package.module:Name of a predictor class or forecaster function")
    try:
        module = config.load(module_path)
    except Exception as error:  # any failure to import the user's module is the user's input
        why = f"{type(error).__name__}: {' '.join(str(error).split())}"
        raise config.ConfigError(f"PREDICTIONS: cannot import {module_path!r} of {name!r} ({why})") from None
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
        try:
            made = predictor_class(name)(s)
        except config.ConfigError:
            raise
        except ValueError as error:  # a predictor refuses a setting with a ValueError naming it
            raise config.ConfigError(str(error)) from None
        except Exception as error:
            raise config.ConfigError(_predictor_failed(name, "making it", error)) from None
        missing = [part for part in _PARTS if not hasattr(made, part)]
        if missing:
            raise config.ConfigError(f"PREDICTIONS {name!r}: the predictor lacks {', '.join(missing)} "
                                     "(see predictions/__init__.py)")
        axes = made.axes
        if not (isinstance(axes, dict) and axes and all(isinstance(v, tuple) and v for v in axes.values())):
            raise config.ConfigError(f"PREDICTIONS {name!r}: its axes must be a dict of column names to non-empty "
                                     f"tuples of values, got {axes!r}")
        if len(_PREDICTORS) >= 8:
            _PREDICTORS.clear()
        _PREDICTORS[key] = made
    return _PREDICTORS[key]


def _predictor_failed(name, part, error):
    """The one line for an exception other than ValueError raised by a predictor."""
    return (f"PREDICTIONS {name!r}: {part} raised {type(error).__name__}: {' '.join(str(error).split())[:160]} "
            "(a predictor refuses settings with ValueError)")


def truth(s, system):
    """What the settings' predictor predicts of ``system``: its data and, if it has them, its coefficient and weather."""
    module = system_module(s)
    coefficient = module.coefficient(s, system.T) if hasattr(module, "coefficient") else None
    weather = module.weather(s, system.T) if hasattr(module, "weather") else None
    return ltv_system.read_only(predictions.Truth(system, coefficient, getattr(module, "DRAW_ENTRIES", None), weather))


def read_only_truth(s, call, *arguments):
    """``call(*arguments)`` of the settings' predictor; its write into the read-only truth it is handed (numpy's
    ValueError "... is read-only") is a ValueError naming PREDICTIONS and the way out."""
    try:
        return call(*arguments)
    except ValueError as error:
        if "read-only" not in str(error):
            raise
        raise ValueError(f"PREDICTIONS {s.get('PREDICTIONS', 'noise')!r}: writes into the true data it is handed, which "
                         f"are read-only ({error}); copy what it changes (np.array(system.w), say)") from None


def prediction_axes(s):
    """The columns (and values) that label the predictions' batch in a results table, before the seed."""
    return predictor(s).axes


def prediction_inputs(s):
    """The settings that name files or folders the predictor reads (its ``inputs``; :func:`run_inputs` takes them)."""
    return tuple(getattr(predictor(s), "inputs", ()))


def run_inputs(s):
    """The settings that name the files and finished folders a run reads: its sweep's ``inputs``, whose fingerprints
    are part of its own (``harness.sweeps.Sweep``).

    The one place they are collected, for every sweep: the ``inputs`` of the settings' predictor
    (PREDICTIONS) and of the class of each controller of CONTROLLERS, each once; a setting set to
    "" (not used) is none. Where the scripts' path-valued settings are classified: tests/test_fingerprints.py.
    """
    names = list(prediction_inputs(s)) if "PREDICTIONS" in s else []
    for name in dict.fromkeys(s.get("CONTROLLERS", ())):
        names += getattr(controllers.find(name), "inputs", ())
    return tuple(name for name in dict.fromkeys(names) if s[name] != "")


def prediction_kept(s):
    """The files of OUT_DIR the settings' predictor keeps there (glob patterns, e.g. the weather's fitted forecasts):
    recorded with the results in settings.json and removed with them (``harness.sweeps.Sweep``'s ``extra``)."""
    kept = getattr(predictor_class(s.get("PREDICTIONS", "noise")), "kept", None)
    return tuple(kept(s)) if kept else ()


def predict(s, system, k, seeds):
    """The predictions of horizon ``k`` of the settings' predictor, batch [*axes, len(seeds)]."""
    made = predictor(s)
    shape = tuple(len(values) for values in made.axes.values()) + (len(seeds),)
    if k == 0:
        return predictions.horizon_zero(truth(s, system), shape)
    got = read_only_truth(s, made.predict, truth(s, system), k, tuple(seeds))
    linear = got.linear if isinstance(got, predictions.NonlinearPredictions) else got
    if not isinstance(linear, ltv_system.Predictions) or linear.batch_shape != shape or linear.k != k:
        what = (f"batch {linear.batch_shape}, horizon {linear.k}" if isinstance(linear, ltv_system.Predictions)
                else type(linear).__name__)
        raise ValueError(f"PREDICTIONS {s.get('PREDICTIONS', 'noise')!r}: predict gave {what}; expected "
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
        label, fields = list(read_only_truth(s, made.fields, known, k).items())[i]
        one = predictions.from_fields(known, k, fields, f"PREDICTIONS {s.get('PREDICTIONS')!r}, entry {label!r}")
        return predictions.take(predictions.stack([one], len(seeds)), (0,), shape)
    lengths = tuple(len(values) for values in made.axes.values())
    return predictions.take(predict(s, system, k, seeds), _unravel(i, lengths), shape)


def predictor_fields(s, system, k):
    """The predicted fields of every entry of the settings' predictor at horizon ``k`` (its ``fields``), each checked
    as ``--predictions=file`` reads a file of them back (``from_file.check_fields``, then ``predictions.from_fields``
    against ``system`` at ``k``): a ConfigError naming the predictor, the entry and the field if not."""
    name = s.get("PREDICTIONS", "noise")
    known = truth(s, system)
    try:
        made = read_only_truth(s, predictor(s).fields, known, k)
    except config.ConfigError:
        raise
    except ValueError as error:  # a predictor refuses with a ValueError naming what is off
        raise config.ConfigError(str(error)) from None
    except Exception as error:
        raise config.ConfigError(_predictor_failed(name, "fields", error)) from None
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


def check_predictor(s, T, k, seeds="SEEDS"):
    """The settings' predictor made and tried on ``T`` steps at horizon ``k`` before any work: a ConfigError if not
    (the noise models, whose settings check_shared checks, are made only).

    ``seeds``: the name of the setting of noise seeds; a predictor that is not seeded takes exactly one.
    """
    name, values = seeds, s[seeds]
    made = predictor(s)
    if not made.seeded and len(s[name]) != 1:
        raise config.ConfigError(f"{name}: the predictions of PREDICTIONS {s.get('PREDICTIONS')!r} do not depend on "
                                 f"the noise seed; give one (--{name.lower()}={s[name][0]})")
    if isinstance(made, noise_models.NoisePredictor):  # the noise models' settings are checked by check_shared
        return
    system = make_system(s, T)
    try:
        got = predict(s, system, k, values[:1] if made.seeded else values)
    except config.ConfigError:
        raise
    except ValueError as error:
        raise config.ConfigError(str(error)) from None
    except Exception as error:
        raise config.ConfigError(_predictor_failed(s.get("PREDICTIONS", "noise"), "predict", error)) from None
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
