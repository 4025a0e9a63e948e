"""Write a predictor's predictions as predictions files: forecasts made here, to be read back elsewhere.

One ``.npz`` per entry of the predictor's axes (one per forecaster of ``--predictions=weather``), in
the format of predictions/from_file.py: the predicted fields ``[T, LOOKAHEAD, ...]`` of SYSTEM's
episode of EPISODE_LENGTH steps. Read back with ``--predictions=file --predictions_file=<file>``, a
run gives the same numbers to the last bit as the predictor's own run (tests/test_building.py):
the file holds the fields the predictions are made of. A predictor that draws errors per seed (the
noise models) has no such fields and is refused; the weather, a file and forecasters of one's own
have them. Fields that ``--predictions=file`` would refuse read back at LOOKAHEAD (``from_file.read``'s
checks, then ``predictions.from_fields``: ``experiment.predictor_fields``) are one line naming the
predictor, the entry and the field, before anything is written.

    python run_export_predictions.py
    python run_export_predictions.py --start_day=180 --lookahead=48 --forecasters=persistence,sarimax --out_dir=/tmp/july

Writes into OUT_DIR: one ``<entry>.npz`` per entry, predictions.csv (one row per entry: its axes'
values, the file, T and the lookahead), for the weather forecast_errors.csv (the forecasters' own
errors: RMSE and bias of the temperature [C] and the irradiance [W/m^2] per lookahead 1..LOOKAHEAD h
over the episode's solves) and weather.npz (what plot_building.py draws of the week: ``observed
[T + LOOKAHEAD, 2]`` the record's temperature and irradiance from the first hour, ``forecast
[entries, T, LOOKAHEAD, 2]`` each forecaster's forecasts of them, in predictions.csv's order, and
``weight [T + 1]`` the comfort weight q_t of each hour, 1 when occupied), settings.json with the
files' checksums.
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import experiment
from harness import config, lock, store

# -----------------------------------------------------------------------------------------------
PREDICTIONS = "weather"  # a predictor with predicted fields: "weather", "file", or package.module:Name (predictions/)
SYSTEM = "building"  # the system whose episode is predicted (systems/__init__.py)
EPISODE_LENGTH = 168  # T, steps (the building's: hours)
LOOKAHEAD = 24  # K: every solve's predictions of the next K steps (a run reads any horizon k <= K)
SYSTEM_SEED = 100  # seed of the system's disturbance, for systems that draw one
VARIANT = "published"  # the system's variant (see ltv_system)
OUT_DIR = "data/predictions_weather"  # output folder
# -----------------------------------------------------------------------------------------------

_FIELD_BYTES = 3  # copies of an entry's fields held at once: the forecasts, the fields, the file's buffer


def system_settings(s):
    """The settings a system module reads: its first backend, the published terminal cost."""
    return dict(s, BACKEND=experiment.system_module(s).BACKENDS[0], TERMINAL_COST="myopic")


def validate(s):
    experiment.check_shared(s)
    experiment.check_system(system_settings(s))
    config.check_numbers("LOOKAHEAD", s["LOOKAHEAD"], 1, s["EPISODE_LENGTH"], integer=True)
    if getattr(experiment.predictor_class(s["PREDICTIONS"]), "seeded", False):  # before it is made: no settings for it
        made = None
    else:
        made = experiment.predictor(system_settings(s))
    if made is None or made.seeded or not hasattr(made, "fields") or len(made.axes) != 1:
        raise config.ConfigError(f"PREDICTIONS: {s['PREDICTIONS']!r} has no predicted fields to write (its errors are "
                                 "drawn per noise seed, or it gives no fields of one axis of entries): export "
                                 "weather, a file or a forecaster")
    layout = experiment.make_system(system_settings(s), 2).layout
    experiment.check_budget(s, lambda s: estimate(s, layout), [("EPISODE_LENGTH", "steps", False)], globals())


def estimate(s, layout):
    """``(peak bytes, seconds)``: every entry's fields of T steps and K lookaheads, one entry at a time."""
    entries = len(next(iter(experiment.prediction_axes(system_settings(s)).values())))
    nbytes = _FIELD_BYTES * 8 * s["EPISODE_LENGTH"] * s["LOOKAHEAD"] * layout.size
    return experiment.PROCESS_BYTES + entries * nbytes, experiment.OPT_STEP_SECONDS * s["EPISODE_LENGTH"]


def file_name(label):
    """The file of an entry: its label with every character but letters, digits, '.', '-' and '_' as '_'."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(label)) + ".npz"


def main(argv=None):
    s = config.configure(globals(), argv, validate, experiment.system_defaults, experiment.plug_in_parameters)
    started = store.now()
    out = Path(s["OUT_DIR"])
    sys_s = system_settings(s)
    system = experiment.make_system(sys_s, s["EPISODE_LENGTH"])
    try:  # before anything is written: what --predictions=file would refuse of them
        fields = experiment.predictor_fields(sys_s, system, s["LOOKAHEAD"])
    except config.ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    with lock.lock_folder(__file__, out):
        (axis,) = experiment.prediction_axes(sys_s)  # the predictors with fields have one axis: their entries
        rows, files = [], {}
        for label, predicted in fields.items():
            name = file_name(label)
            store.write_arrays(out / name, **{field: value for field, value in predicted.items()})
            files[name] = store.file_digest(out / name)
            rows.append({axis: label, "file": name, "episode_length": system.T, "lookahead": s["LOOKAHEAD"]})
        tables = {"predictions.csv": (pd.DataFrame(rows), store.table_record({axis: tuple(fields)}))}
        if hasattr(made := experiment.predictor(sys_s), "forecast_errors"):  # a forecaster of the weather's own errors
            table = made.forecast_errors(experiment.truth(sys_s, system), s["LOOKAHEAD"])
            grid = {axis: tuple(fields), "variable": tuple(dict.fromkeys(table["variable"])),
                    "lookahead": range(1, s["LOOKAHEAD"] + 1)}
            tables["forecast_errors.csv"] = (table, store.table_record(grid))
            weather = experiment.truth(sys_s, system).weather
            made_weather = made.weather_forecasts(weather, system.T, s["LOOKAHEAD"])
            hours = np.minimum(weather.start + np.arange(system.T + s["LOOKAHEAD"]), len(weather.record) - 1)
            store.write_arrays(out / "weather.npz", observed=weather.record[hours],
                               forecast=np.stack([made_weather[label] for label in fields]),
                               weight=system.Q[:, 0, 0])
            files["weather.npz"] = store.file_digest(out / "weather.npz")
        for name, (table, _) in tables.items():
            store.write_table(table, out / name)
            files[name] = store.file_digest(out / name)
        store.write_settings(out, __file__, s, started, store.now(), results={"rows": len(rows), "files": files},
                             tables={name: record for name, (_, record) in tables.items()})
    print(pd.DataFrame(rows).to_string(index=False))
    print(f"{len(rows)} predictions files, {(store.now() - started).total_seconds():.2f} s wall -> {out}/")


if __name__ == "__main__":
    main()
