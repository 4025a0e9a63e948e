"""PREDICTIONS = "weather": forecasts of the weather, turned into predicted disturbances by the system.

A system with weather (``systems/building.py``) gives a :class:`Weather`: the hourly record
``y [H, p]`` of its site (outdoor dry-bulb temperature [C] and global horizontal irradiance GHI
[W/m^2]), the hour of the record at step 0 (``start``) and the map ``disturbance(y, hours) -> w``
of weather to the disturbance of its model. The solve at step t (hour ``h = start + t``) has
observed the weather of the hours before h and forecasts the hours ``h .. h + k - 1``::

    yhat[t, j] = F(y[:h])[j]          j = 0..k-1,    predicted w[t, j] = disturbance(yhat[t, j], h + j)

so the forecast errors reach the controller through the system's own model (predicted fields
``{"w": [T, k, n]}``, ``predictions.from_fields``). The forecasters F, one entry of the batch
each (column ``forecaster``; FORECASTERS chooses them):

- ``perfect``: the truth, ``y[h + j]``;
- ``persistence``: the last hour observed, ``y[h - 1]``;
- ``seasonal-naive``: the same hour of the last day observed, ``y[h + j - 24 (j // 24 + 1)]``;
- ``climatology``: the mean over the last HISTORY_DAYS days observed at that hour of the day;
- ``holt-winters``: additive Holt-Winters with a 24 h season (statsmodels ``ExponentialSmoothing``),
  refitted at the start of every day on the HISTORY_DAYS days before it; within the day its level
  and seasons are updated hour by hour with the day's fitted weights (the recursion of the fit);
- ``sarimax``: the hour-of-day profile of the HISTORY_DAYS days before the day (climatology) plus an
  ARMA(2, 1) of the anomaly (statsmodels ``SARIMAX``), refitted every day on those days; within
  the day the Kalman filter takes each new hour with the day's parameters;
- ``clearsky``: GHI of pvlib's clear-sky model (Ineichen, with pvlib's Linke turbidity climatology)
  times the clear-sky index of the last 24 h observed; the temperature as seasonal-naive.

Fitted GHI forecasts are clipped at 0. Every forecaster is deterministic (``seeded`` False: a run
takes one noise seed) and uses no weather of hour h or later: tests/test_building.py changes the
weather after an hour and checks that no forecast made up to it moves. Forecasts are made once
per record, episode and lookahead MAX_LOOKAHEAD, and kept for the process; the fitted ones
(holt-winters, sarimax: a year takes a minute) also on disk, one ``.npz`` per forecaster and
episode, written atomically, read with ``allow_pickle=False`` and checked against its key (the
record's SHA-256, the forecaster, the episode, the lookahead, HISTORY_DAYS, the SHA-256 of this
module's source and the versions of statsmodels and pvlib: a change of the forecasters' code is
a stale file) and the SHA-256 of its array. A file that fails the check is refitted, and says so.
By default they are the study's own (FORECAST_CACHE_DIR "OUT_DIR/forecasts"), written once the
run's sweep has opened the folder (its ``chunks/`` exists: a run refused before writes nothing),
checksummed in its settings.json with its results and removed with them by ``--fresh=True``. A
FORECAST_CACHE_DIR of one's own is a cache shared between studies, deliberately outside their
fingerprints: a file there is used only if it passes the check of its key above, so what the
cache holds changes how long a run fits, never what it computes; "" keeps the forecasts in memory
only. FORECASTS_FROM names a finished study on the same weather whose own fitted forecasts are
read first and never written (the studies of one week fit once, ``make building``): a file is used
if its SHA-256 is the one that study's settings.json records and it passes the check above. It is
an input (the predictor's ``inputs``): the study's fingerprint holds that folder's. The predicted
disturbances of every forecaster are mapped once per forecasts at the longest lookahead and kept
for the process: every horizon cuts them.
"""

import functools
import hashlib
import json
import os
import sys
import time
import uuid
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pvlib
import statsmodels
from statsmodels.tools.sm_exceptions import ConvergenceWarning
from statsmodels.tsa.holtwinters import ExponentialSmoothing
from statsmodels.tsa.statespace.sarimax import SARIMAX

import predictions

DAY = 24  # hours of a day: the season of every forecaster
NAMES = ("temperature", "ghi")  # the weather variables, the columns of a record
GHI = 1  # the column of the irradiance
SARIMAX_ORDER = (2, 0, 1)  # ARMA order of the anomaly from the hour-of-day profile
FITTED = ("holt-winters", "sarimax")  # the forecasters kept on disk
VERSION = 1  # of the forecasts' computation: part of every cache key
STUDY = "OUT_DIR/"  # FORECAST_CACHE_DIR starting so: a folder of the study's own OUT_DIR


@dataclass(frozen=True)
class Weather:
    """A system's weather: its record, the episode's first hour in it, the map of weather to w."""

    record: np.ndarray  # [H, 2] hourly outdoor temperature [C] and GHI [W/m^2] (NAMES), the whole record
    start: int  # the hour of the record at step 0 of the episode
    times: pd.DatetimeIndex  # [H] the middle of every hour of the record, local standard time
    location: pvlib.location.Location  # the site (clear-sky model)
    disturbance: object  # (weather [..., 2], hours [...]) -> w [..., n]: the system's model


def _steps(start, T, k, H):
    """Hours ``start + t + j`` of every solve t and lookahead j, ``[T, k]``, the last hour where past the record."""
    return np.minimum(start + np.arange(T)[:, None] + np.arange(k)[None, :], H - 1)


def _same_hour_seen(start, T, k, back=0):
    """The hour of the same hour of the day as ``h + j``, observed before h, ``back`` days earlier: ``[T, k]``."""
    h, j = start + np.arange(T)[:, None], np.arange(k)[None, :]
    return h + j - DAY * (j // DAY + 1) - DAY * back


def perfect(weather, T, k, history):
    return weather.record[_steps(weather.start, T, k, len(weather.record))]


def persistence(weather, T, k, history):
    last = weather.record[weather.start - 1 + np.arange(T)]  # [T, 2]
    return np.broadcast_to(last[:, None, :], (T, k, last.shape[-1])).copy()


def seasonal_naive(weather, T, k, history):
    return weather.record[_same_hour_seen(weather.start, T, k)]


def climatology(weather, T, k, history):
    y, first = weather.record, DAY * (history - 1)
    # mean[i]: the mean of hour i and the history - 1 same hours before it (hours i >= first)
    mean = np.zeros_like(y)
    mean[first:] = np.mean([y[first - DAY * d:len(y) - DAY * d] for d in range(history)], axis=0)
    return mean[_same_hour_seen(weather.start, T, k)]


def clearsky(weather, T, k, history):
    """Clear-sky GHI times the clear-sky index of the last 24 h; the temperature as seasonal-naive."""
    sky = weather.location.get_clearsky(weather.times, model="ineichen")["ghi"].to_numpy()
    observed = np.concatenate([[0.0], np.cumsum(weather.record[:, GHI])])  # sums of the hours before h
    possible = np.concatenate([[0.0], np.cumsum(sky)])
    h = weather.start + np.arange(T)
    index = (observed[h] - observed[h - DAY]) / np.maximum(possible[h] - possible[h - DAY], 1.0)
    out = seasonal_naive(weather, T, k, history)
    out[..., GHI] = np.clip(index, 0.0, 1.5)[:, None] * sky[_steps(weather.start, T, k, len(sky))]
    return out


def _days(weather, T):
    """The days of the episode: ``(first hour of the day, first and last solve in it)``."""
    start, end = weather.start, weather.start + T
    for day_start in range(start - start % DAY, end, DAY):
        yield day_start, max(day_start, start) - start, min(day_start + DAY, end) - start


def _holt_winters_day(y, history, day_start, origins, k):
    """Forecasts ``[len(origins), k]`` of one variable from the origins (hours) of a day, fitted on the days before."""
    past = y[day_start - DAY * history:day_start]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        fit = ExponentialSmoothing(past, seasonal="add", seasonal_periods=DAY,
                                   initialization_method="estimated").fit()
    alpha, gamma = fit.params["smoothing_level"], fit.params["smoothing_seasonal"]
    level, season = fit.level[-1], list(fit.season[-DAY:])  # season[-DAY] is the season of the next hour
    out, hour = [], day_start
    for origin in origins:
        for value in y[hour:origin]:  # the hours observed since the last origin: the fit's recursion
            s = season[-DAY]
            # both from the previous level, as statsmodels' recursion (tests/test_building.py)
            level, season = (alpha * (value - s) + (1 - alpha) * level,
                             season + [gamma * (value - level) + (1 - gamma) * s])
        hour = origin
        out.append([level + season[len(season) - DAY + j % DAY] for j in range(k)])
    return np.array(out)


def _sarimax_day(y, history, day_start, origins, k):
    """As :func:`_holt_winters_day` for the profile plus ARMA anomaly (module docstring)."""
    past = y[day_start - DAY * history:day_start]
    profile = past.reshape(history, DAY).mean(axis=0)  # the hour of the day of hour i is i % DAY
    of = lambda hours: profile[np.asarray(hours) % DAY]  # noqa: E731
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starting values and convergence notes of statsmodels, one per fit
        fit = SARIMAX(past - of(np.arange(day_start - len(past), day_start)), order=SARIMAX_ORDER, trend="n",
                      concentrate_scale=True).fit(disp=False, cov_type="none")
    last = origins[-1]
    seen = y[day_start:last] - of(np.arange(day_start, last))
    state = fit.extend(seen).predicted_state if len(seen) else fit.predicted_state[:, -1:]
    # predicted_state[:, i] of the extension is a_{h|h-1} for h = day_start + i: the state of origin h
    a = state[:, np.asarray(origins) - day_start]  # [states, origins]
    Z, transition = fit.model.ssm["design"][0], fit.model.ssm["transition"]
    powers = [Z]
    for _ in range(k - 1):
        powers.append(powers[-1] @ transition)
    anomaly = (np.array(powers) @ a).T  # [origins, k]
    return anomaly + of(np.asarray(origins)[:, None] + np.arange(k)[None, :])


def _fitted(day_forecast):
    """A forecaster of every variable from a per-day fit (:func:`_holt_winters_day`, :func:`_sarimax_day`)."""
    def forecast(weather, T, k, history):
        out = np.empty((T, k, weather.record.shape[1]))
        for day_start, first, last in _days(weather, T):
            origins = weather.start + np.arange(first, last)
            for i in range(weather.record.shape[1]):
                out[first:last, :, i] = day_forecast(weather.record[:, i], history, day_start, origins, k)
        out[..., GHI] = np.maximum(out[..., GHI], 0.0)
        return out
    return forecast


FORECASTERS = {"perfect": perfect, "persistence": persistence, "seasonal-naive": seasonal_naive,
               "climatology": climatology, "holt-winters": _fitted(_holt_winters_day),
               "sarimax": _fitted(_sarimax_day), "clearsky": clearsky}  # name -> F(weather, T, k, history)

_MADE = {}  # cache key -> forecasts [T, K, 2], in this process
_BORROWED = set()  # the keys of forecasts read from another study (FORECASTS_FROM), in this process
FIT_SECONDS = {}  # forecaster -> seconds spent making its forecasts in this process (not read from a cache)


@functools.cache
def _code():
    """What the forecasts are computed by: this module's source and the libraries' versions (part of every key)."""
    return {"source": hashlib.sha256(Path(__file__).read_bytes()).hexdigest(),
            "statsmodels": statsmodels.__version__, "pvlib": pvlib.__version__, "version": VERSION}


def cache_key(name, weather, T, k, history):
    """The key of forecaster ``name``'s forecasts ``[T, k, 2]`` of the episode (module docstring): a SHA-256."""
    identity = {"forecaster": name, "record": hashlib.sha256(np.ascontiguousarray(weather.record)).hexdigest(),
                "start": int(weather.start), "T": int(T), "k": int(k), "history": int(history), **_code()}
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def file_name(name, key):
    """The cache file of forecaster ``name``'s forecasts of ``key``."""
    return f"{name}-{key[:16]}.npz"


def forecasts(name, weather, T, k, history, cache_dir=None, write=True, sources=()):
    """The weather forecasts ``[T, k, 2]`` of forecaster ``name``, kept per process and, if fitted, in ``cache_dir``
    (written there only if ``write``; forecasts made while it was False are written by a later call).

    ``sources``: :class:`Source` folders of other studies, read first (never written) for fitted forecasts.
    """
    key = cache_key(name, weather, T, k, history)
    path = Path(cache_dir) / file_name(name, key) if cache_dir and name in FITTED else None
    source = next((one for one in sources if one.holds(name, key)), None) if name in FITTED else None
    made = _MADE.get(key)
    if source is not None and made is None:
        made = source.read(name, key)
        if made is not None:
            _BORROWED.add(key)
    if key in _BORROWED:
        path = None  # another study's forecasts: read there, not copied here
    if made is None and path is not None and path.exists():
        made = _read(path, key)
        if made is None:
            print(f"{path} fails its check (another key, or damaged): refitting {name}", file=sys.stderr)
            path.unlink()
    if made is None:
        began = time.perf_counter()
        made = FORECASTERS[name](weather, T, k, history)
        FIT_SECONDS[name] = FIT_SECONDS.get(name, 0.0) + time.perf_counter() - began
    if path is not None and write and not path.exists():
        _write(path, key, made)
    if len(_MADE) >= 32:
        _MADE.clear()
    _MADE[key] = made
    return made


def _digest(array):
    return hashlib.sha256(np.ascontiguousarray(array, dtype=float)).hexdigest()


def _read(path, key):
    """The forecasts of a cache file, or None if it is missing, of another key or damaged."""
    try:
        with np.load(path, allow_pickle=False) as data:
            made, stored, digest = data["forecast"], str(data["key"]), str(data["sha256"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    return made if stored == key and digest == _digest(made) else None


def _write(path, key, made):
    """The cache file of ``made``, written to a temporary file beside it and renamed into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, forecast=made, key=np.str_(key), sha256=np.str_(_digest(made)))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class Source:
    """A finished study's own fitted forecasts (FORECASTS_FROM), read and never written.

    A file counts if its SHA-256 is the one the study's settings.json records for it and it holds
    its key and array intact (:func:`_read`); else it is not used, and says so.
    """

    def __init__(self, folder):
        record = Path(folder) / "settings.json"
        try:
            ran = json.loads(record.read_text())
            cache, files = ran["settings"]["FORECAST_CACHE_DIR"], ran["results"]["files"]
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValueError(f"FORECASTS_FROM: {folder} is not a finished study with forecasts ({type(error).__name__}: "
                             f"{error}); make it first, or give --forecasts_from= to fit here") from None
        if not (isinstance(cache, str) and cache.startswith(STUDY)):
            raise ValueError(f"FORECASTS_FROM: {folder} keeps no fitted forecasts of its own (its FORECAST_CACHE_DIR "
                             f"is {cache!r}); give a study run with FORECAST_CACHE_DIR {STUDY}..., or "
                             "--forecasts_from= to fit here")
        self.folder, self.cache, self.files = Path(folder), cache[len(STUDY):].strip("/"), files

    def _relative(self, name, key):
        return f"{self.cache}/{file_name(name, key)}" if self.cache else file_name(name, key)

    def holds(self, name, key):
        """Whether the study's settings.json records forecasts of ``name`` and ``key``."""
        return self._relative(name, key) in self.files

    def read(self, name, key):
        """The forecasts of ``name`` and ``key`` that the study holds, or None if they fail the check (said on stderr)."""
        relative = self._relative(name, key)
        path = self.folder / relative
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:
            digest = None
        made = _read(path, key) if digest == self.files[relative] else None
        if made is None:
            print(f"{path} fails its check (not the file {self.folder}/settings.json records, another key, or "
                  f"damaged): fitting {name} here", file=sys.stderr)
        return made


def errors(weather, forecast):
    """RMSE and mean error (bias) per lookahead of ``forecast [T, k, 2]`` made from ``weather.start``: ``[k, 2]``."""
    T, k = forecast.shape[:2]
    inside = (np.arange(T)[:, None] + np.arange(k)[None, :] < T)[..., None]
    e = np.where(inside, forecast - perfect(weather, T, k, 0), np.nan)
    return np.sqrt(np.nanmean(e ** 2, axis=0)), np.nanmean(e, axis=0)


def _check_folder(folder):
    """A ValueError naming FORECAST_CACHE_DIR if ``folder``, or the first of its parents that exists, is a file."""
    there = Path(folder)
    while not there.exists() and there != there.parent:
        there = there.parent
    if there.exists() and not there.is_dir():
        under = "" if there == Path(folder) else f" (of {folder})"
        raise ValueError(f"FORECAST_CACHE_DIR: {there}{under} is a file, not a folder to keep the forecasts in; give "
                         "a folder, or --forecast_cache_dir= to keep them in memory only")


class WeatherPredictor:
    """Each forecaster of FORECASTERS, one entry of the batch (column ``forecaster``), for a system with weather."""

    PARAMETERS = {  # its settings (name -> default): the scripts take --forecasters=..., --history_days=...
        "FORECASTERS": tuple(FORECASTERS),  # the forecasters, module docstring
        "HISTORY_DAYS": 14,  # days of weather before each day that the forecasters fit on (climatology: average)
        "MAX_LOOKAHEAD": 100,  # hours ahead every forecast is made for: the longest horizon
        "FORECAST_CACHE_DIR": "OUT_DIR/forecasts",  # where the fitted forecasts are kept: OUT_DIR/...: in the
        # study's own folder, checked with its results; any other folder: a cache shared between studies; "": in
        # memory only
        "FORECASTS_FROM": "",  # a finished study's folder on the same weather whose own fitted forecasts are read
        # first, never written (module docstring; its fingerprint is part of this study's); "": none
    }
    seeded = False
    inputs = ("FORECASTS_FROM",)  # the settings that name folders it reads (FORECASTS_FROM "": none); the study's
    # fingerprint holds theirs (experiment.run_inputs). FORECAST_CACHE_DIR is not one: a cache outside it

    def __init__(self, s):
        self.names = s["FORECASTERS"]
        unknown = [name for name in self.names if name not in FORECASTERS]
        if unknown or not self.names or len(set(self.names)) != len(self.names):
            what = (f"{', '.join(map(repr, unknown))} is not a forecaster" if unknown else "must not be empty"
                    if not self.names else f"{self.names!r} repeats one")
            raise ValueError(f"FORECASTERS: {what}; choose distinct ones of {', '.join(FORECASTERS)}")
        self.history, self.lookahead = s["HISTORY_DAYS"], s["MAX_LOOKAHEAD"]
        for name, value in (("HISTORY_DAYS", self.history), ("MAX_LOOKAHEAD", self.lookahead)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
        folder = s["FORECAST_CACHE_DIR"]
        self.shared = bool(folder) and not folder.startswith(STUDY)
        if self.shared or not folder:
            self.cache_dir = folder or None  # "": kept in memory only
        else:
            self.cache_dir = str(Path(s["OUT_DIR"]) / folder[len(STUDY):]) if s.get("OUT_DIR") else None
        if self.cache_dir is not None:
            _check_folder(self.cache_dir)
        self.axes = {"forecaster": tuple(self.names)}
        folder = s.get("FORECASTS_FROM", "")
        self.sources = (Source(folder),) if folder else ()
        self._mapped = {}  # (forecasts' key, disturbance map) -> predicted w [T, lookahead, n], in this process

    @staticmethod
    def kept(s):
        """The files of OUT_DIR this predictor writes, as glob patterns: the study's fitted forecasts."""
        folder = s.get("FORECAST_CACHE_DIR", "")
        return (f"{folder[len(STUDY):].strip('/')}/*.npz",) if folder.startswith(STUDY) else ()

    def writable(self):
        """Whether the forecasts may be written now: to a shared cache always, to the study's once its sweep is open."""
        return self.shared or (self.cache_dir is not None and (Path(self.cache_dir).parent / "chunks").is_dir())

    def check(self, weather, T, k):
        """Raise a ValueError naming the setting when the weather cannot give these forecasts."""
        if weather is None:
            raise ValueError("PREDICTIONS 'weather' forecasts the weather of a system that has one (weather(s, T), "
                             "e.g. --system=building); this system has none")
        if weather.start < DAY * self.history:
            raise ValueError(f"START_DAY: the forecasters fit on the HISTORY_DAYS = {self.history} days before "
                             f"each day; the episode starts on day {weather.start // DAY} of the record")
        if k > self.lookahead:
            raise ValueError(f"HORIZONS: horizon {k} h is past MAX_LOOKAHEAD = {self.lookahead} h of the weather "
                             "forecasts (--max_lookahead)")

    def weather_forecasts(self, weather, T, k):
        """``{name: [T, k, 2]}``: every forecaster's forecasts of the episode."""
        self.check(weather, T, k)
        lookahead = min(self.lookahead, T)  # made once at the longest lookahead, cut to each horizon
        write = self.writable()
        return {name: forecasts(name, weather, T, lookahead, self.history, self.cache_dir, write, self.sources)[:, :k]
                for name in self.names}

    def fields(self, truth, k):
        """``{forecaster: {"w": [T, k, n]}}``: every forecaster's predicted disturbances, the fields its entry is made of.

        They are mapped at the longest lookahead and cut to k (numpy's vector loops round an array's
        tail apart from its body, so a map per horizon would differ in the last bits between horizons,
        and from a file written at another lookahead: run_export_predictions.py), once per forecasts.
        """
        weather, T = truth.weather, truth.system.T
        self.check(weather, T, k)
        lookahead = min(self.lookahead, T)
        made = self.weather_forecasts(weather, T, lookahead)
        hours = weather.start + _steps(0, T, lookahead, T)  # the hour each forecast is for (the last step's past T)
        out = {}
        for name, y in made.items():
            key = (cache_key(name, weather, T, lookahead, self.history), weather.disturbance)
            if key not in self._mapped:
                if len(self._mapped) >= 4 * len(self.names):
                    self._mapped.clear()
                self._mapped[key] = weather.disturbance(y, hours)
            out[name] = {"w": self._mapped[key][:, :k]}
        return out

    def forecast_errors(self, truth, k):
        """The forecasters' own error table: RMSE and bias (mean error) of each weather variable per lookahead
        1..k, over the episode's solves (``errors``), one row per forecaster, variable and lookahead."""
        weather, T = truth.weather, truth.system.T
        self.check(weather, T, k)
        rows = []
        for name, forecast in self.weather_forecasts(weather, T, min(self.lookahead, T)).items():
            rmse, bias = errors(weather, forecast[:, :k])
            rows += [{"forecaster": name, "variable": variable, "lookahead": j + 1, "rmse": rmse[j, v],
                      "bias": bias[j, v]} for v, variable in enumerate(NAMES) for j in range(k)]
        return pd.DataFrame(rows)

    def predict(self, truth, k, seeds):
        entries = [predictions.from_fields(truth, k, fields, f"forecaster {name}")
                   for name, fields in self.fields(truth, k).items()]
        return predictions.stack(entries, len(seeds))
