"""Where a run's predictions come from: the registry of predictors and their interface.

``--predictions=<name>`` names a predictor of :data:`REGISTRY` or, for one's own, the import path
``package.module:Name`` of a predictor class or of a forecaster function (``examples/forecasters.py``
has one of each). The systems say what is true (``systems``); a predictor says what a controller
is told about it.

A **predictor** is a class, made once per run with the script's settings ``s`` (its UPPER_CASE
constants after the overrides)::

    PARAMETERS                       optional: its own settings, name -> default (the scripts take them
                                     as --name=value when they run it, and record them)
    Predictor(s)                     reads and checks its settings; refuses one with a ValueError
                                     that names it
    axes                             the columns that label its predictions in a results table and their
                                     values (a dict, in order): the batch of ``predict`` before the seed;
                                     values distinct strings, booleans or numbers (not NaN), names none
                                     of the results' columns (``experiment.RESULT_COLUMNS``)
    seeded                           True if its predictions depend on the noise seed; a run with a
                                     predictor that is not seeded takes exactly one seed
    predict(truth, k, seeds)         the predictions of horizon k >= 1 (:class:`Truth`), batch shape
                                     [*axes' lengths, len(seeds)]: an ``ltv_system.Predictions``, or for a
                                     system with a coefficient a :class:`NonlinearPredictions`
    inputs                           optional: the names of its settings that name files or folders it
                                     reads ("": not used); their checksums are part of the study's
                                     fingerprint (``experiment.run_inputs``, as a controller's)
    episode_length                   optional: the one episode length T its predictions are made for (a
                                     file's), None or absent for any; a script that sweeps several refuses
                                     it unless it is the one
    fields(truth, k)                 optional, for a predictor that is not seeded: the predicted fields of
                                     every entry of its axes, ``{label: {"w": [T, k, n], ...}}`` (what
                                     ``predict`` is made of: ``from_fields``); run_export_predictions.py
                                     writes them as predictions files

Horizon 0 (no predictions) is the same for every predictor (:func:`horizon_zero`). A
**forecaster** is a function ``forecast(system, k)`` of the true data (an ``ltv_system.LTVSystem``)
and a horizon that returns predicted fields: ``{"w": [T, k, n], ...}``, entry ``[t, j]`` the value
for step ``t + j`` predicted at step t (fields of ``ltv_system.FIELDS``; the ones left out are
known exactly). Its module and name label the rows. It is wrapped in :class:`Forecaster`, as the
fields of a file are (``from_file``).

The built-in predictors:

- ``noise`` (``noise_models.NoisePredictor``): the truth plus the errors of NOISE_MODEL, for every
  noise type of NOISE_TYPES and strength of NOISE_STRENGTHS (the paper's);
- ``file`` (``from_file.FilePredictor``): the predicted fields of a ``.npz`` file, PREDICTIONS_FILE;
- ``network`` (``network.NetworkPredictor``): the predicted data of a network that
  run_ltv_with_nn_predictions.py trained (NETWORK_DIR), one entry per checkpoint;
- ``weather`` (``weather.WeatherPredictor``): forecasts of a system's weather (FORECASTERS: perfect,
  persistence, seasonal-naive, climatology, Holt-Winters, SARIMAX, clear-sky), one entry each, the
  predicted disturbance made from them by the system's model (``systems/building.py``);
- ``step-errors`` (``untrusted.StepErrors``): one Gaussian error per predicted step of w, the same in
  every solve, for every sigma of ERROR_STDS (Li et al., SIGMETRICS 2022, self-tuning lambda-confident control);
- ``attack`` (``untrusted.MidEpisodeAttack``): exact predictions of w but on two solves in five of the
  middle third of the episode, corrupted by errors of norm ATTACK_NORMS (Li, LAC, 2025);
- ``random-instance`` (``random_instance.RandomInstancePredictor``): for SYSTEM "random-instance",
  predictions of a kind (noise models, biased, revised, persistence, attack) drawn from its INSTANCE.

Adding a built-in predictor is one module in this folder and one line below.
"""

import math
from dataclasses import dataclass

import numpy as np

import ltv_system

REGISTRY = {  # name -> import path of its class
    "noise": "predictions.noise_models:NoisePredictor",
    "file": "predictions.from_file:FilePredictor",
    "network": "predictions.network:NetworkPredictor",
    "weather": "predictions.weather:WeatherPredictor",
    "step-errors": "predictions.untrusted:StepErrors",
    "attack": "predictions.untrusted:MidEpisodeAttack",
    "random-instance": "predictions.random_instance:RandomInstancePredictor",
}


@dataclass(frozen=True)
class Truth:
    """What a predictor predicts: a system's true data and, for a nonlinear one, its coefficient.

    ``coefficient``: None for an LQ system; else the true coefficient of the nonlinearity, a number
    (constant over time) or ``[T]`` (a system's ``coefficient(s, T)``, e.g. the strength GAMMA of
    ``nonlinear_system``, the gravity term of ``pendulum``). ``draw_entries``: the entries that the
    noise models perturb (a system's ``DRAW_ENTRIES``; None: every entry of each noise type).
    ``weather``: None, or the weather of a system driven by it (a system's ``weather(s, T)``, a
    ``predictions.weather.Weather``): its record and its map to the disturbance, for the forecasters.
    """

    system: ltv_system.LTVSystem
    coefficient: object = None
    draw_entries: dict = None
    weather: object = None


@dataclass(frozen=True)
class NonlinearPredictions:
    """The predictions of a system with a coefficient: its linear data and the predicted coefficient."""

    linear: ltv_system.Predictions  # batch B
    gamma_hat: np.ndarray  # [*B, T, k] predicted coefficient of every solve and step (k = 1 for horizon 0)


def horizon_zero(truth, batch_shape):
    """Horizon 0: the window of the current step alone, the disturbance unknown (predicted 0), no errors.

    With the "dare" terminal cost it is the LQR law. A nonlinear system's coefficient is that of
    the current step.
    """
    system = truth.system
    base = ltv_system.step_data(system)
    base[:, system.layout.slices["w"]] = 0.0
    linear = ltv_system.Predictions(base=np.broadcast_to(base, tuple(batch_shape) + base.shape), k=1,
                                    layout=system.layout)
    if truth.coefficient is None:
        return linear
    current = np.broadcast_to(truth.coefficient, (system.T,)).astype(float)
    return NonlinearPredictions(linear, np.broadcast_to(current[:, None], tuple(batch_shape) + (system.T, 1)).copy())


def from_fields(truth, k, fields, where):
    """The predictions of horizon k of predicted ``fields`` (name -> ``[T, K, ...]``, K >= k), batch [].

    Each field is checked against the system's shapes; a wrong one is a ValueError naming ``where``
    (the file or the forecaster) and the field. Fields left out are known exactly. ``coefficient``
    ``[T, K]`` is the predicted coefficient of a nonlinear system (required there, refused on an LQ one).
    """
    system = truth.system
    layout, T = system.layout, system.T
    unknown = sorted(set(fields) - set(ltv_system.FIELDS) - {"coefficient"})
    if unknown:
        raise ValueError(f"{where}: {', '.join(unknown)} are not fields of the data ({', '.join(ltv_system.FIELDS)}, "
                         "coefficient)")
    if (truth.coefficient is None) == ("coefficient" in fields):
        raise ValueError(f"{where}: the field 'coefficient' [T, k] is needed for a system with a coefficient "
                         "(nonlinear, pendulum) and only there")
    base = ltv_system.step_data(system)
    steps = np.minimum(np.arange(T)[:, None] + np.arange(k)[None, :], T - 1)  # [T, k]: the step t + j predicts
    inside = np.arange(T)[:, None] + np.arange(k)[None, :] < T  # a window ends at T
    errors = np.zeros((T, k, layout.size))
    for name, value in fields.items():
        if name == "coefficient":
            continue
        value = _checked(where, name, value, T, k, (T, k) + layout.shapes[name])
        truth_value = layout.fields(base[steps])[name]
        errors[..., layout.slices[name]] = np.where(inside.reshape(T, k, *([1] * (value.ndim - 2))),
                                                    value - truth_value, 0.0).reshape(T, k, -1)
    linear = ltv_system.Predictions(base=base, k=k, layout=layout, errors=errors, scale=1.0)
    if truth.coefficient is None:
        return linear
    gamma_hat = _checked(where, "coefficient", fields["coefficient"], T, k, (T, k))
    true = np.broadcast_to(truth.coefficient, (T,))[steps]
    return NonlinearPredictions(linear, np.where(inside, gamma_hat, true))


def _checked(where, name, value, T, k, shape):
    """Field ``name`` cut to horizon k, ``shape`` = (T, k, ...), finite: or a ValueError naming it."""
    value = np.asarray(value)
    if value.dtype.kind not in "fiu":
        raise ValueError(f"{where}: field {name!r} holds {value.dtype}, not numbers")
    if value.ndim != len(shape) or value.shape[0] != T or value.shape[1] < k or value.shape[2:] != shape[2:]:
        raise ValueError(f"{where}: field {name!r} has shape {value.shape}; this system and horizon need "
                         f"[{T}, >= {k}{''.join(f', {d}' for d in shape[2:])}] ([T, k, ...]: solve t, lookahead j)")
    value = value[:, :k].astype(float)
    inside = (np.arange(T)[:, None] + np.arange(k)[None, :] < T).reshape((T, k) + (1,) * (len(shape) - 2))
    if not np.all(np.isfinite(value) | ~inside):
        raise ValueError(f"{where}: field {name!r} is not finite inside the episode (steps t + j < T)")
    return value


class Forecaster:
    """A predictor of predicted fields: ``forecast(system, k)`` (module docstring), deterministic.

    ``label`` names it in the ``predictions`` column of a results table.
    """

    seeded = False

    def __init__(self, forecast, label):
        self.forecast, self.label = forecast, label
        self.axes = {"predictions": (label,)}

    def fields(self, truth, k):
        fields = self.forecast(truth.system, k)
        if not isinstance(fields, dict):
            raise ValueError(f"{self.label}: a forecaster returns a dict of predicted fields, got {type(fields).__name__}")
        return {self.label: fields}

    def predict(self, truth, k, seeds):
        one = from_fields(truth, k, self.fields(truth, k)[self.label], self.label)
        return broadcast(one, (1, len(seeds)))


def broadcast(predictions, batch_shape):
    """Predictions of batch [] given the batch shape ``batch_shape`` (the same in every entry)."""
    if isinstance(predictions, NonlinearPredictions):
        return NonlinearPredictions(broadcast(predictions.linear, batch_shape),
                                    np.broadcast_to(predictions.gamma_hat, tuple(batch_shape)
                                                    + predictions.gamma_hat.shape).copy())
    p = predictions
    return ltv_system.Predictions(base=np.broadcast_to(p.base, tuple(batch_shape) + p.base.shape), k=p.k,
                                  layout=p.layout, errors=p.errors, scale=p.scale)


def batch_size(axes, seeds):
    """The number of episodes of a predictor's batch: the product of its axes' lengths and the seeds'."""
    return math.prod(len(values) for values in axes.values()) * len(seeds)


def stack(entries, seeds):
    """Predictions of :func:`from_fields` (batch []) stacked into batch ``[len(entries), seeds]``.

    Entry ``[a, s]`` is ``entries[a]`` for every seed s: a deterministic predictor's axis.
    """
    linear = [p.linear if isinstance(p, NonlinearPredictions) else p for p in entries]
    first = linear[0]
    stacked = ltv_system.Predictions(base=np.broadcast_to(first.base, (1, seeds) + first.base.shape), k=first.k,
                                     layout=first.layout, errors=np.stack([p.errors for p in linear])[:, None],
                                     scale=1.0)
    if not isinstance(entries[0], NonlinearPredictions):
        return stacked
    gamma_hat = np.stack([p.gamma_hat for p in entries])[:, None]
    return NonlinearPredictions(stacked, np.broadcast_to(gamma_hat, (len(entries), seeds) + gamma_hat.shape[2:]).copy())


def take(predictions, index, shape):
    """Entry ``index`` of the leading batch axes of ``predictions``, given the batch shape ``shape``.

    ``predictions`` of batch ``[*A, S]`` with errors as an array (or none) and ``index`` a tuple of
    ``len(A)`` indices: the predictions of batch ``shape`` (which holds ``S`` entries, e.g.
    ``(1, 1, S)``). A ValueError for errors drawn on demand (the noise models' own, which their
    scripts select by their settings instead).
    """
    if isinstance(predictions, NonlinearPredictions):
        linear = take(predictions.linear, index, shape)
        gamma_hat = np.broadcast_to(predictions.gamma_hat, predictions.linear.batch_shape
                                    + predictions.gamma_hat.shape[-2:])[index]
        return NonlinearPredictions(linear, gamma_hat.reshape(tuple(shape) + gamma_hat.shape[-2:]).copy())
    p = predictions
    if p.errors is not None and not isinstance(p.errors, np.ndarray):
        raise ValueError("an entry of predictions drawn on demand cannot be taken: give errors as an array")
    batch = p.batch_shape

    def entry(a, tail):
        return np.broadcast_to(a, batch + tail)[index].reshape(tuple(shape) + tail)

    errors = None if p.errors is None else entry(p.errors, p.errors.shape[-3:])
    return ltv_system.Predictions(base=entry(p.base, p.base.shape[-2:]), k=p.k, layout=p.layout, errors=errors,
                                  scale=entry(p.scale, ()))
