"""What every run and plot script shares: command-line overrides, settings files, result tables.

A script declares its settings as UPPER_CASE module constants. ``configure(globals(), argv)``
collects them and applies overrides given as ``--name=value``:

- the name in any case, with ``-`` or ``_``; unknown names are an error;
- the value a Python literal (``0.1``, ``(10, 20)``, ``True``), a comma makes a tuple
  (``--horizons=10,20``), a bare word is a string (``--backend=cvxpy``);
- the type must match the constant's: an int may stand for a float, a scalar given for a tuple
  constant becomes a 1-tuple, and a string constant takes the text as it is.

Files are written to a temporary name in the destination folder and renamed into place, so a
reader never sees a partial file. Nothing here uses pickle: tables are CSV, settings JSON, arrays
``.npz`` read back with ``allow_pickle=False``.
"""

import ast
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import uuid
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "cvxpy", "clarabel", "tqdm")


class ConfigError(ValueError):
    """A setting given on the command line, or its value, is not allowed."""


def constants(namespace):
    """The UPPER_CASE settings of a script's namespace, in the order they are defined."""
    allowed = (bool, int, float, str, tuple)
    return {name: value for name, value in namespace.items()
            if name.isupper() and not name.startswith("_") and isinstance(value, allowed)}


def _literal(text):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text  # a bare word is a string


def _parse(text):
    value = _literal(text)
    if isinstance(value, str) and "," in text:
        value = tuple(_literal(item.strip()) for item in text.split(","))
    return value


def _coerce(name, value, default, text):
    """``value`` converted to the type of ``default``, or a ConfigError naming the setting."""
    flag = "--" + name.lower()
    if isinstance(default, tuple):
        items = tuple(value) if isinstance(value, (tuple, list)) else (value,)
        if not default:
            return items
        if isinstance(default[0], str) and not isinstance(value, (tuple, list)):
            items = tuple(item.strip() for item in text.split(","))
        return tuple(_coerce(name, item, default[0], item if isinstance(item, str) else repr(item))
                     for item in items)
    if isinstance(default, str):
        return text
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str) and value.lower() in ("inf", "-inf", "nan"):
            return float(value)
    raise ConfigError(f"{flag}: expected {type(default).__name__}, got {text!r}")


def parse_overrides(defaults, argv):
    """Settings ``defaults`` (name -> value) with the ``--name=value`` overrides of ``argv`` applied."""
    settings = dict(defaults)
    for arg in argv:
        if arg in ("-h", "--help"):
            lines = [f"  --{name.lower()}={value!r}" for name, value in defaults.items()]
            print("settings (override with --name=value):\n" + "\n".join(lines))
            raise SystemExit(0)
        if not arg.startswith("--") or "=" not in arg:
            raise ConfigError(f"arguments must look like --name=value, got {arg!r}")
        key, text = arg[2:].split("=", 1)
        name = key.replace("-", "_").upper()
        if name not in defaults:
            raise ConfigError(f"--{key}: unknown setting; known: {', '.join(n.lower() for n in defaults)}")
        settings[name] = _coerce(name, _parse(text), defaults[name], text)
        print(f"override: {name} = {settings[name]!r}")
    return settings


def configure(namespace, argv=None, validate=None):
    """Settings of a script: its constants with command-line overrides, checked by ``validate``.

    Errors in the command line or the values exit with status 2 and a one-line message, before
    any work starts.
    """
    argv = sys.argv[1:] if argv is None else argv
    try:
        settings = parse_overrides(constants(namespace), argv)
        if validate is not None:
            validate(settings)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return settings


# --- checks of settings ------------------------------------------------------------------------


def check_choices(name, values, allowed):
    values = values if isinstance(values, tuple) else (values,)
    if not values:
        raise ConfigError(f"{name} must not be empty")
    for value in values:
        if value not in allowed:
            raise ConfigError(f"{name}: {value!r} is not one of {allowed}")
    _check_unique(name, values)


def check_numbers(name, values, low, high=math.inf, integer=False):
    """Every value finite (or ``high`` itself) and in ``[low, high]``; no duplicates, not empty."""
    values = values if isinstance(values, tuple) else (values,)
    if not values:
        raise ConfigError(f"{name} must not be empty")
    for value in values:
        if integer and (isinstance(value, bool) or not isinstance(value, int)):
            raise ConfigError(f"{name}: {value!r} is not an integer")
        if not (math.isfinite(value) or value == high) or not low <= value <= high:
            raise ConfigError(f"{name}: {value!r} is outside the allowed range [{low}, {high}]")
    _check_unique(name, values)


def check_shared(s):
    """Checks of the constants that several run scripts share, for those that ``s`` has."""
    import ltv_system
    import mpc

    checks = {
        "NOISE_TYPES": lambda v: check_choices("NOISE_TYPES", v, ltv_system.NOISE_TYPES),
        "NOISE_STRENGTHS": lambda v: check_numbers("NOISE_STRENGTHS", v, 0.0),
        "SEEDS": lambda v: check_numbers("SEEDS", v, 0, integer=True),
        "NOISE_SEEDS": lambda v: check_numbers("NOISE_SEEDS", v, 0, integer=True),
        "SYSTEM_SEED": lambda v: check_numbers("SYSTEM_SEED", v, 0, integer=True),
        "SYSTEM_SEEDS": lambda v: check_numbers("SYSTEM_SEEDS", v, 0, integer=True),
        "EPISODE_LENGTH": lambda v: check_numbers("EPISODE_LENGTH", v, 1, integer=True),
        "EPISODE_LENGTHS": lambda v: check_numbers("EPISODE_LENGTHS", v, 1, integer=True),
        "VARIANT": lambda v: check_choices("VARIANT", v, ltv_system.VARIANTS),
        "BACKEND": lambda v: check_choices("BACKEND", v, mpc.BACKENDS),
    }
    for name, check in checks.items():
        if name in s:
            check(s[name])


def _check_unique(name, values):
    if len(set(values)) != len(values):
        raise ConfigError(f"{name} has duplicated values: {values}")


# --- files -------------------------------------------------------------------------------------


def _atomic(path, write):
    """Call ``write(tmp_path)`` for a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_table(table, path):
    _atomic(path, lambda tmp: table.to_csv(tmp, index=False))


def write_arrays(path, **arrays):
    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    _atomic(path, write)


def read_table(path, columns, producer):
    """A results table, checked for the columns a plot needs; the error names the run script."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: run `python {producer}` first")
    table = pd.read_csv(path)
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ValueError(f"{path} lacks columns {missing}: rerun `python {producer}`")
    return table


def _git(*args):
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance():
    """Git commit (and whether the tree was dirty), Python and package versions."""
    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": _git("rev-parse", "HEAD"), "git_dirty": None if status is None else bool(status),
            "python": platform.python_version(), "packages": versions}


def now():
    return datetime.datetime.now(datetime.timezone.utc)


def write_settings(out_dir, script, settings, started, finished):
    """``settings.json`` beside the results: every constant, provenance, start, end, wall time."""
    record = {"script": Path(script).name, "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
              **provenance(), "started": started.isoformat(), "finished": finished.isoformat(),
              "wall_time_s": (finished - started).total_seconds()}
    _atomic(Path(out_dir) / "settings.json", lambda tmp: Path(tmp).write_text(json.dumps(record, indent=2) + "\n"))


def read_settings(out_dir):
    """The settings of a finished run (tuples restored), as written by :func:`write_settings`."""
    record = json.loads((Path(out_dir) / "settings.json").read_text())
    record["settings"] = {k: tuple(v) if isinstance(v, list) else v for k, v in record["settings"].items()}
    return record


def grid_table(metrics, **axes):
    """A tidy table from metric arrays of shape ``[len(axis) for axis in axes]``, one row per cell."""
    names = list(axes)
    mesh = np.meshgrid(*[np.asarray(axes[n]) for n in names], indexing="ij")
    columns = {n: m.ravel() for n, m in zip(names, mesh)}
    columns.update({k: np.asarray(v).ravel() for k, v in metrics.items()})
    return pd.DataFrame(columns)


def concat_rows(tables, **constant_columns):
    """Concatenate tables of rows and add columns that are the same for every row."""
    table = pd.concat(tables, ignore_index=True)
    for name, value in constant_columns.items():
        table[name] = value
    return table


def summary(table, wall_time, out_dir):
    """The closing line of a sweep: episodes, divergences, wall time, where the results went."""
    diverged = int(table["diverged"].sum())
    return (f"{len(table)} episodes, {diverged} diverged (flagged in results.csv), "
            f"{wall_time.total_seconds():.2f} s wall -> {out_dir}/")
