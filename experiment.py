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

A sweep (:class:`Sweep`) records its finished work chunk by chunk in ``OUT_DIR/chunks/``. Killed
at any moment, a rerun with the same settings recomputes only the missing chunks; the final files
are always assembled from the chunk files, so a resumed run writes the same bytes as an
uninterrupted one. A rerun with other settings into the same folder is refused unless ``FRESH``.
Nothing is trusted unchecked: every chunk and the finished files carry their checksums, a chunk
that fails its check is recomputed, finished files that fail it are refused; one process at a
time writes a folder (:class:`FolderLock`).
"""

import ast
import datetime
import fcntl
import hashlib
import itertools
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import uuid
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "cvxpy", "clarabel", "casadi", "tqdm", "dask", "distributed")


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

    A script with a SYSTEM takes the system's own ``DEFAULTS`` (``systems``) for the settings not
    given on the command line. Errors in the command line or the values exit with status 2 and a
    one-line message, before any work starts.
    """
    argv = sys.argv[1:] if argv is None else argv
    try:
        settings = check_folders(parse_overrides(constants(namespace), argv))
        if "SYSTEM" in settings:
            given = {arg[2:].split("=", 1)[0].replace("-", "_").upper() for arg in argv if "=" in arg}
            for name, value in getattr(system_module(settings), "DEFAULTS", {}).items():
                if name in settings and name not in given:
                    settings[name] = value
                    print(f"default of SYSTEM {settings['SYSTEM']}: {name} = {value!r}")
        if validate is not None:
            validate(settings)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return settings


# --- checks of settings ------------------------------------------------------------------------


def check_folders(settings):
    """Folder settings (names ending in ``_DIR`` or ``_DIRS``) not empty, with ``~`` expanded."""
    out = dict(settings)
    for name, value in settings.items():
        if name.endswith("_DIR") or name.endswith("_DIRS"):
            names = value if isinstance(value, tuple) else (value,)
            if any(not folder.strip() for folder in names):
                raise ConfigError(f"{name}: a folder name is empty; give --{name.lower()}=<folder>"
                                  + (" (several separated by commas, or () for none)" if isinstance(value, tuple)
                                     else ""))
            expanded = tuple(os.path.expanduser(folder) for folder in names)
            out[name] = expanded if isinstance(value, tuple) else expanded[0]
    return out


def check_choices(name, values, allowed):
    values = values if isinstance(values, tuple) else (values,)
    if not values:
        raise ConfigError(f"{name} must not be empty")
    for value in values:
        if value not in allowed:
            raise ConfigError(f"{name}: {value!r} is not one of {allowed}")
    _check_unique(name, values)


def check_numbers(name, values, low, high=math.inf, integer=False, allow_inf=False):
    """Every value in ``[low, high]`` and finite (``allow_inf``: or +inf); no duplicates, not empty."""
    values = values if isinstance(values, tuple) else (values,)
    if not values:
        raise ConfigError(f"{name} must not be empty")
    for value in values:
        if integer and (isinstance(value, bool) or not isinstance(value, int)):
            raise ConfigError(f"{name}: {value!r} is not an integer")
        if not (math.isfinite(value) or (allow_inf and value == math.inf)) or not low <= value <= high:
            allowed = f"[{low}, {high}]" + (" or inf" if allow_inf and high < math.inf else "")
            raise ConfigError(f"{name}: {value!r} is outside the allowed range {allowed}")
    _check_unique(name, values)


def check_increasing(name, values):
    """``values`` strictly increasing (a checkpoint schedule, say)."""
    if any(b <= a for a, b in zip(values, values[1:])):
        raise ConfigError(f"{name} must be strictly increasing, got {values}")


# Errors of this size are a thousand times the data (every episode diverges from eps = 1e3 on);
# beyond it the costs overflow double precision.
MAX_NOISE_STRENGTH = 1e6


def check_shared(s):
    """Checks of the constants that several run scripts share, for those that ``s`` has."""
    import ltv_system
    import mpc
    import noise_models

    checks = {
        "NOISE_MODEL": lambda v: noise_models.check(v, s.get("NOISE_TYPES", ())),
        "NOISE_TYPES": lambda v: check_choices("NOISE_TYPES", v, ltv_system.NOISE_TYPES),
        "NOISE_STRENGTHS": lambda v: check_numbers("NOISE_STRENGTHS", v, 0.0, MAX_NOISE_STRENGTH),
        "SEEDS": lambda v: check_numbers("SEEDS", v, 0, integer=True),
        "NOISE_SEEDS": lambda v: check_numbers("NOISE_SEEDS", v, 0, integer=True),
        "SYSTEM_SEED": lambda v: check_numbers("SYSTEM_SEED", v, 0, integer=True),
        "SYSTEM_SEEDS": lambda v: check_numbers("SYSTEM_SEEDS", v, 0, integer=True),
        "EPISODE_LENGTH": lambda v: check_numbers("EPISODE_LENGTH", v, 1, integer=True),
        "EPISODE_LENGTHS": lambda v: check_numbers("EPISODE_LENGTHS", v, 1, integer=True),
        "VARIANT": lambda v: check_choices("VARIANT", v, ltv_system.VARIANTS),
        "TERMINAL_COST": lambda v: check_choices("TERMINAL_COST", v, mpc.TERMINAL_COSTS),
    }
    for name, check in checks.items():
        if name in s:
            check(s[name])
    if "WORKERS" in s:
        import parallel

        parallel.check(s)


# The systems a grid or curve script can run are modules with one interface (``systems``): the
# built-in ones of systems.REGISTRY, or a user's module named by its import path.


def system_module(s):
    """The module of the settings' SYSTEM, checked for every part of the interface of ``systems``."""
    import systems

    name = s["SYSTEM"]
    try:
        module = _import_here(systems.REGISTRY.get(name, name))
    except Exception as error:  # any failure to import the user's module is the user's input
        why = f"{type(error).__name__}: {' '.join(str(error).split())}"
        raise ConfigError(f"SYSTEM: {name!r} is neither a built-in system ({', '.join(systems.REGISTRY)}) nor an "
                          f"importable system module ({why})") from None
    missing = [part for part in systems.INTERFACE if not hasattr(module, part)]
    if missing:
        raise ConfigError(f"SYSTEM {name!r}: its module {module.__name__} lacks {', '.join(missing)} "
                          "of the system interface (see systems/__init__.py)")
    not_callable = [part for part in systems.FUNCTIONS + ("check",)
                    if hasattr(module, part) and not callable(getattr(module, part))]
    if not_callable:
        raise ConfigError(f"SYSTEM {name!r}: {', '.join(not_callable)} of its module {module.__name__} "
                          "must be a function (see systems/__init__.py)")
    backends = module.BACKENDS
    if not (isinstance(backends, tuple) and backends and all(isinstance(b, str) for b in backends)):
        raise ConfigError(f"SYSTEM {name!r}: BACKENDS of its module {module.__name__} must be a non-empty tuple "
                          f"of backend names, got {backends!r}")
    return module


def _import_here(path):
    """The module of import path ``path``, found on sys.path or in the current folder."""
    import importlib

    here = os.getcwd()
    added = here not in sys.path
    if added:
        sys.path.append(here)
    try:
        return importlib.import_module(path)
    finally:
        if added:
            sys.path.remove(here)


def check_system(s):
    """SYSTEM, the bounds U_MAX and X_MAX, GAMMA, a BACKEND that can solve it, and the system's own checks."""
    module = system_module(s)
    for name in ("U_MAX", "X_MAX"):
        if not s[name] > 0:
            raise ConfigError(f"{name}: {s[name]!r} must be > 0 (inf disables the bound)")
    if not math.isfinite(s["GAMMA"]):
        raise ConfigError(f"GAMMA: {s['GAMMA']!r} must be finite")
    if s["BACKEND"] not in module.BACKENDS:
        why = " (the riccati backend solves unconstrained problems only)" if s["BACKEND"] == "riccati" else ""
        raise ConfigError(f"BACKEND: {s['BACKEND']!r} cannot solve SYSTEM {s['SYSTEM']!r}{why}; it needs "
                          + " or ".join(f"--backend={b}" for b in module.BACKENDS))
    if hasattr(module, "check"):
        module.check(s)
    import ltv_system

    try:  # the data's shapes and cost matrices, on an episode of two steps
        system = module.make_system(s, 2)
    except ValueError as error:
        raise ConfigError(f"SYSTEM {s['SYSTEM']!r}: its data are inconsistent: {error}") from None
    if not isinstance(system, ltv_system.LTVSystem):
        raise ConfigError(f"SYSTEM {s['SYSTEM']!r}: make_system must return an ltv_system.LTVSystem, "
                          f"got {type(system).__name__}")


def make_system(s, T):
    """The true data of the settings' SYSTEM for an episode of ``T`` steps."""
    return system_module(s).make_system(s, T)


def noisy_predictions(s, system, k, seeds):
    """Predictions of the settings' NOISE_TYPES and NOISE_STRENGTHS for the noise ``seeds``."""
    return system_module(s).noisy_predictions(s, system, k, seeds)


def dimensions(s):
    """The state and input dimensions ``(n, m)`` of the settings' SYSTEM, from its data."""
    layout = make_system(s, 2).layout
    return layout.n, layout.m


def system_columns(s):
    """The columns that name the settings' system in a results table."""
    return {"system": s["SYSTEM"], **system_module(s).columns(s)}


def solve_opt(s, system):
    """OPT of the settings' SYSTEM on the true data of ``system``."""
    return system_module(s).solve_opt(s, system)


_SOLVED = {}  # (settings, T) -> (system, OPT) in this process: see system_and_opt


def system_and_opt(s, T):
    """The settings' true system of ``T`` steps and its OPT, computed once per process.

    Every chunk of a grid asks for the same pair; a chunk computed on a worker computes it there
    once. (OPT of the constrained and nonlinear systems is a solve of the whole episode.)
    """
    key = (json.dumps(_jsonable(s), sort_keys=True), T)
    if key not in _SOLVED:
        if len(_SOLVED) >= 8:
            _SOLVED.clear()
        system = make_system(s, T)
        _SOLVED[key] = system, solve_opt(s, system)
    return _SOLVED[key]


def run_online(s, system, predictions, progress):
    """Online MPC of the settings' SYSTEM and BACKEND for ``noisy_predictions(s, system, k, <seeds>)``."""
    return system_module(s).run_online(s, system, predictions, progress)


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
            np.savez(f, **arrays)
    _atomic(path, write)


class DataError(ValueError):
    """A results file that is missing, damaged, or not the one a script needs."""


# The rows of a complete table, by (producing script, file name): the values of each key column
# from the producer's settings. A complete table holds every combination exactly once.
_GRIDS = {
    ("run_ltv_ground_truth_parameters.py", "results.csv"): lambda s: {"system_seed": s["SYSTEM_SEEDS"]},
    ("run_ltv_with_param_noise.py", "results.csv"): lambda s: {
        "noise_type": s["NOISE_TYPES"], "noise_strength": s["NOISE_STRENGTHS"], "horizon": s["HORIZONS"],
        "seed": s["SEEDS"]},
    ("run_ltv_dynamic_regret_curve_analysis.py", "results.csv"): lambda s: {
        "noise_type": s["NOISE_TYPES"], "noise_strength": s["NOISE_STRENGTHS"], "horizon_ratio": s["HORIZON_RATIOS"],
        "episode_length": s["EPISODE_LENGTHS"], "seed": s["NOISE_SEEDS"]},
    ("run_regret_vs_system.py", "results.csv"): lambda s: {
        "swept": (s["SWEPT"],), "value": s["VALUES"], "noise_type": s["NOISE_TYPES"],
        "noise_strength": s["NOISE_STRENGTHS"], "horizon": s["HORIZONS"], "seed": s["SEEDS"]},
    ("run_ltv_with_nn_predictions.py", "results.csv"): lambda s: {
        "train_steps": s["TRAIN_CHECKPOINTS"], "horizon": s["HORIZONS"]},
    ("run_ltv_with_nn_predictions.py", "training.csv"): lambda s: {"step": range(max(s["TRAIN_CHECKPOINTS"]) + 1)},
    ("run_perturbation_analysis.py", "decay.csv"): lambda s: {"lag": range(s["EPISODE_LENGTH"])},
    ("run_adaptive_horizon.py", "results.csv"): lambda s: _adaptive_grid(s),
    ("run_best_horizon.py", "k_star.csv"): lambda s: {
        "episode_length": s["EPISODE_LENGTHS"], "noise_type": s["NOISE_TYPES"], "noise_strength": s["NOISE_STRENGTHS"]},
    ("run_perturbation_analysis.py", "decay_fits.csv"): lambda s: {
        "quantity": ("q2_w", "q2_xbar", "q3", "truncation", "q1")},
    ("run_perturbation_analysis.py", "step2.csv"): lambda s: {
        "noise_strength": s["NOISE_STRENGTHS"], "horizon": s["HORIZONS"], "seed": s["SEEDS"]},
}


def _adaptive_grid(s):
    import adaptive

    if s.get("PREDICTIONS", "noise") == "network":  # one episode per checkpoint of the network
        return {"controller": tuple(adaptive.expand(s["CONTROLLERS"], s["HORIZONS"])),
                "train_steps": s["TRAIN_CHECKPOINTS"]}
    return {"controller": tuple(adaptive.expand(s["CONTROLLERS"], s["HORIZONS"])), "noise_type": s["NOISE_TYPES"],
            "noise_strength": s["NOISE_STRENGTHS"], "seed": s["SEEDS"], "episode": range(s["EPISODES"])}


# Tables whose rows depend on other tables, not on the settings: their key columns, never empty.
_KEYS = {
    ("run_perturbation_analysis.py", "step3.csv"):
        ("sweep", "noise_type", "noise_strength", "horizon", "episode_length", "seed"),
    ("run_perturbation_analysis.py", "exponents.csv"):
        ("noise_type", "noise_strength", "horizon_ratio", "terminal_cost"),
}


def parse_table(path, columns):
    """The CSV table at ``path`` with at least ``columns``, or a DataError naming the file.

    Refused: a file that is empty, is not CSV text, does not end with a newline (every table is
    written whole, so its last line was cut), or lacks a column.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path} does not exist")
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size:
            f.seek(-1, os.SEEK_END)
            last = f.read(1)
    if not size:
        raise DataError(f"{path} is empty")
    try:
        table = pd.read_csv(path)
    except (UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise DataError(f"{path} is not a CSV table ({str(error).splitlines()[0][:80]})") from None
    if last != b"\n":
        raise DataError(f"{path} is truncated (its last line is cut)")
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise DataError(f"{path} lacks columns {missing}")
    return table


def check_rows(table, path, grid=None, keys=()):
    """A DataError naming ``path`` unless the ``keys`` columns are never empty and the rows are
    every combination of the values of ``grid`` (column -> values) exactly once; a ``diverged``
    column must be boolean."""
    if not len(table):
        raise DataError(f"{path} has no rows")
    keys = tuple(grid or ()) + tuple(keys)
    missing = [c for c in keys if c not in table.columns]
    if missing:
        raise DataError(f"{path} lacks columns {missing}")
    for column in keys:
        empty = int(table[column].isna().sum())
        if empty:
            raise DataError(f"{path}: {empty} rows have no {column} (a damaged table)")
    if "diverged" in table and table["diverged"].dtype != bool:
        raise DataError(f"{path}: column diverged holds values other than True and False (a damaged table)")
    if grid:
        expected = set(itertools.product(*grid.values()))
        found = list(table[list(grid)].itertuples(index=False, name=None))
        missing = len(expected - set(found))
        if missing or len(found) != len(expected):
            raise DataError(f"{path} has {len(found)} rows, not one for each of the {len(expected)} combinations "
                            f"of ({', '.join(grid)}) its settings give ({missing} missing)")


def read_table(path, columns, producer):
    """A complete results table with the ``columns`` a script needs, or exit with status 2 and a
    one-line message naming the file and the command that makes it.

    ``producer`` is that command after ``python ``; its first word is the run script, which the
    ``settings.json`` beside the table must name. The table must match the checksum recorded
    there (if any), parse (:func:`parse_table`) and hold the rows its settings imply
    (:func:`check_rows`).
    """
    path = Path(path)
    script = producer.split()[0]
    remake = f"remake it with `python {producer}`"
    try:
        if not path.is_file():
            raise DataError(f"{path} does not exist: run `python {producer}` first")
        record_path = path.parent / "settings.json"
        if not record_path.is_file():
            raise DataError(f"{path} has no settings.json beside it: {remake}")
        try:
            record = read_settings(path.parent)
            written_by, settings = record["script"], record["settings"]
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            raise DataError(f"{record_path} is not a settings record ({type(error).__name__}: "
                            f"{str(error).splitlines()[0][:60]}): {remake}") from None
        if "FRESH" in settings:  # a sweep refuses to replace its folder's files without it
            remake += " (with --fresh=True to replace the folder's files)"
        if written_by != script:
            raise DataError(f"{path} was written by {written_by}, not by {script}: give a folder of "
                            f"`python {producer}`")
        digest = (record.get("results") or {}).get("files", {}).get(path.name)
        if digest is not None and file_digest(path) != digest:
            raise DataError(f"{path} does not match the checksum in its settings.json (changed or truncated "
                            f"since it was written): {remake}")
        try:
            grid = ({column: tuple(values) for column, values in _GRIDS[script, path.name](settings).items()}
                    if (script, path.name) in _GRIDS else None)
        except (KeyError, TypeError) as error:
            raise DataError(f"{record_path} lacks or garbles a setting ({type(error).__name__}: {error}): "
                            f"{remake}") from None
        try:
            table = parse_table(path, columns)
            check_rows(table, path, grid, _KEYS.get((script, path.name), ()))
        except DataError as error:
            raise DataError(f"{error}: {remake}") from None
    except DataError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return table


def read_arrays(folder, names, rows, producer):
    """The arrays ``names`` of ``folder/trajectories.npz``, each with ``rows`` rows (its table's), or
    exit with status 2 and a one-line message naming the file and the command that remakes it."""
    path = Path(folder) / "trajectories.npz"
    remake = f"remake it with `python {producer}`"
    try:
        if not path.is_file():
            raise DataError(f"{path} does not exist: run `python {producer}` first")
        digest = (read_settings(path.parent).get("results") or {}).get("files", {}).get(path.name)
        if digest is not None and file_digest(path) != digest:
            raise DataError(f"{path} does not match the checksum in its settings.json (changed or truncated "
                            f"since it was written): {remake}")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in names if name in data.files}
        except (OSError, ValueError) as error:
            raise DataError(f"{path} is not a readable .npz ({type(error).__name__}): {remake}") from None
        for name in names:
            if name not in arrays:
                raise DataError(f"{path} lacks the array {name!r}: {remake}")
            if arrays[name].shape[:1] != (rows,):
                raise DataError(f"{path}: {name!r} has {arrays[name].shape[0]} rows, its table {rows}: {remake}")
    except DataError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return arrays


def makefile_command(script, folder, target):
    """The producer (command after ``python ``) of a results ``folder`` that a Makefile ``target`` makes.

    The Makefile's own line for that folder when it has one (the exact settings that made it),
    else the script with the settings to fill in; either way followed by the target, in the
    backtick form that :func:`read_table` closes.
    """
    makefile = Path(__file__).resolve().parent / "Makefile"
    for line in makefile.read_text().splitlines() if makefile.is_file() else ():
        words = line.split()
        if script in words and f"--out_dir={folder}" in words:
            command = words[words.index(script):]
            if any("$(" in word for word in command):  # settings in Makefile variables: name the target's
                return f"{script} <the settings of the Makefile's {target} target> --out_dir={folder}` or `make {target}"
            return f"{' '.join(command)}` or `make {target}"
    return f"{script} --system=<its system> --backend=<its backend> --out_dir={folder}` or `make {target}"


def read_table_if_present(path, columns, producer):
    """:func:`read_table`, or None with a message naming the run script when ``path`` does not exist."""
    if not Path(path).is_file():
        print(f"skipping {path}: it does not exist (run `python {producer}` to make it)")
        return None
    return read_table(path, columns, producer)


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


def write_settings(out_dir, script, settings, started, finished, results=None):
    """``settings.json`` beside the results: every constant, provenance, start, end, wall time.

    ``results``: what a reader checks the result files against (:class:`Sweep`: rows, checksums).
    """
    record = {"script": Path(script).name, "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
              **provenance(), "started": started.isoformat(), "finished": finished.isoformat(),
              "wall_time_s": (finished - started).total_seconds()}
    if results is not None:
        record["results"] = results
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


def concat(tables):
    """Tables of rows, one after the other."""
    return pd.concat(tables, ignore_index=True)


def add_columns(table, **constant_columns):
    """``table`` with columns that hold the same value in every row appended."""
    return table.assign(**constant_columns)


def summary(sweep, table, started):
    """The closing line of a sweep: episodes, the flagged ones, failed solves, wall time, where to.

    Flagged rows: ``diverged`` (cost not finite or beyond ``mpc.DIVERGENCE_FACTOR`` x OPT) and
    ``opt_failed`` (OPT has no solution, so regret is undefined); failed solves are the windows
    without a solution (u = 0 applied), summed over the rows.
    """
    if sweep.complete:
        return (f"{sweep.out}/ already holds the complete results of these settings "
                "(--fresh=True recomputes them)")
    counts = [f"{len(table)} episodes", f"{int(table['diverged'].sum()) if 'diverged' in table else 0} diverged"]
    if "opt_failed" in table and table["opt_failed"].any():
        counts.append(f"{int(table['opt_failed'].sum())} with failed OPT (regret undefined)")
    if "failed_solves" in table and table["failed_solves"].any():
        counts.append(f"{int(table['failed_solves'].sum())} failed solves in "
                      f"{int((table['failed_solves'] > 0).sum())} episodes")
    return (f"{', '.join(counts)} (flagged in results.csv), "
            f"{(now() - started).total_seconds():.2f} s wall -> {sweep.out}/")


# --- one writer per folder ---------------------------------------------------------------------

LOCK_NAME = "sweep.lock"


def make_folder(folder, setting="OUT_DIR"):
    """Create ``folder`` (and its parents), or a ConfigError naming ``setting`` and the way out."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{setting} {folder} is a file, not a folder; choose another --{setting.lower()}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"{setting} {folder} cannot be created ({error.strerror}); "
                          f"choose another --{setting.lower()}") from None


class FolderLock:
    """One writer per results folder: an exclusive ``flock`` on ``folder/sweep.lock``.

    Taken before anything in the folder is read or touched, released on every exit. The kernel
    drops the lock of a process that ends in any way (kill -9 included), so a lock whose holder
    died is free: it is taken over with a message naming the old holder. The file records the
    holder (PID, script, host, since when) for the message that a refused run prints.
    """

    def __init__(self, folder, script):
        self.folder, self.script = Path(folder), Path(script).name
        self.path = self.folder / LOCK_NAME
        self._fd = None

    def acquire(self):
        make_folder(self.folder)
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as error:
                raise ConfigError(f"OUT_DIR {self.folder} is not writable ({error.strerror}); "
                                  "choose another --out_dir") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _lock_holder(fd) or "another process"
                os.close(fd)
                raise ConfigError(f"OUT_DIR {self.folder} is in use by {holder}; wait for it to finish, "
                                  "or choose another --out_dir") from None
            try:  # the holder may have released (removed) the file between our open and flock
                if os.fstat(fd).st_ino == os.stat(self.path).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        stale = _lock_holder(fd)
        if stale:
            print(f"taking over the lock of {stale} on {self.folder}/: that process is gone", file=sys.stderr)
        record = {"pid": os.getpid(), "script": self.script, "host": socket.gethostname(),
                  "since": now().isoformat(timespec="seconds")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
        self._fd = fd
        return self

    def release(self):
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # while still holding it: no one can lock the old file
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        self.release()
        return False


def lock_folder(script, folder):
    """The :class:`FolderLock` of ``folder``, taken; or exit with status 2 and a one-line message.

    For scripts that write their folder at once rather than as a :class:`Sweep`::

        with experiment.lock_folder(__file__, out):
            ...
    """
    try:
        return FolderLock(folder, script).acquire()
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None


def _lock_holder(fd):
    """``PID n since <time> (<script> on <host>)`` from a lock file's record, or None if it has none."""
    try:
        record = json.loads(os.pread(fd, 4096, 0).decode())
        return f"PID {record['pid']} since {record['since']} ({record['script']} on {record['host']})"
    except (ValueError, KeyError, TypeError):
        return None


# --- resumable, verified sweeps ----------------------------------------------------------------

RESULT_FILES = ("results.csv", "trajectories.npz", "settings.json")
UNFINGERPRINTED = ("OUT_DIR", "FRESH", "WORKERS", "SCHEDULER")  # settings that do not change what a sweep computes


def file_digest(path):
    """SHA-256 of a file's bytes, in hex."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _mismatch(folder, files):
    """Why the files ``{name: digest}`` below ``folder`` are not the recorded ones, or None."""
    for name, digest in files.items():
        path = Path(folder) / name
        if not path.is_file():
            return f"{path} is missing"
        if file_digest(path) != digest:
            return f"{path} does not match its recorded checksum (changed or truncated since it was written)"
    return None


def _read_record(path):
    """A JSON record this code wrote, or a ConfigError naming the file and the way out."""
    try:
        record = json.loads(Path(path).read_text())
        if not isinstance(record, dict):
            raise ValueError("not a JSON object")
        return record
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ConfigError(f"{path} is unreadable ({error}); rerun with --fresh=True to recompute the "
                          "results, or choose another --out_dir") from None


class Sweep:
    """The chunked, resumable, verified results of one run script in ``settings["OUT_DIR"]``.

    ``keys`` names the chunks in their final order. Use as a context manager (SIGTERM then ends
    the run like Ctrl-C; the folder's lock is released on every exit)::

        with Sweep(__file__, settings, keys) as sweep:
            for key in sweep.pending():
                sweep.save(key, table, x=..., u=...)
            table = sweep.finish()

    One process at a time: the folder's :class:`FolderLock` is taken before anything in it is
    read. Every chunk is three files in ``chunks/``: its table (``.csv``), its arrays (``.npz``,
    first axis = rows) and, written last, a manifest (``.json``) with the settings digest, rows,
    columns and SHA-256 of the other two. A chunk that fails that check is reported, naming the
    file, and recomputed. The finished folder holds ``results.csv``, ``trajectories.npz`` (the
    chunks' arrays concatenated along axis 0, the same rows as the table) and ``settings.json``,
    which records the checksums of those files and of the script's own files (``extra``: glob
    patterns relative to OUT_DIR); ``chunks/`` is gone. ``sweep.complete`` is True when the folder
    already held the finished results of these settings and they pass the check (``pending()`` is
    then empty and :meth:`finish` returns the existing table); finished results that fail it are
    refused with the command that recomputes them.
    """

    def __init__(self, script, settings, keys, extra=()):
        self.script, self.settings, self.keys = script, settings, list(keys)
        if len(set(self.keys)) != len(self.keys):
            raise ValueError(f"chunk names must be unique, got {self.keys}")
        self.extra = tuple(extra)
        self.out = Path(settings["OUT_DIR"])
        self.chunks = self.out / "chunks"
        self.fingerprint = _jsonable({k: v for k, v in settings.items() if k not in UNFINGERPRINTED})
        self.digest = hashlib.sha256(json.dumps(self.fingerprint, sort_keys=True).encode()).hexdigest()
        self.started = now()
        self._done = set()
        self.lock = FolderLock(self.out, script).acquire()
        try:
            if settings.get("FRESH"):
                self._remove_results()
            self.complete = self._check_existing()
            self._remove_stale_temporaries()
            if not self.complete:
                self._open()
        except BaseException:
            self.lock.release()
            raise

    def _extra_files(self):
        return sorted(path for pattern in self.extra for path in self.out.glob(pattern) if path.is_file())

    def _remove_results(self):
        for name in RESULT_FILES:
            (self.out / name).unlink(missing_ok=True)
        for path in self._extra_files():  # only the files the script writes, not their folders' others
            path.unlink()
        shutil.rmtree(self.chunks, ignore_errors=True)

    def _remove_stale_temporaries(self):
        folders = {self.out, self.chunks, *((self.out / pattern).parent for pattern in self.extra)}
        for folder in folders:
            if folder.is_dir():
                for tmp in folder.glob(".*.tmp"):
                    tmp.unlink(missing_ok=True)

    def _check_existing(self):
        """True if the verified results of these settings are there; refuse others' and damaged ones."""
        records = ((self.out / "settings.json", "results"), (self.chunks / "sweep.json", "partial results"))
        finished = None
        for path, what in records:
            if path.is_file():
                record = _read_record(path)
                old = {k: v for k, v in record.get("settings", {}).items() if k not in UNFINGERPRINTED}
                if old != self.fingerprint:
                    changed = sorted(k for k in set(old) | set(self.fingerprint) if old.get(k) != self.fingerprint.get(k))
                    raise ConfigError(
                        f"OUT_DIR {self.out} holds {what} of other settings ({', '.join(changed)} differ); "
                        "rerun with --fresh=True to replace them, or choose another --out_dir")
                if what == "results":
                    finished = record
        if finished is not None and not self.chunks.exists():
            files = finished.get("results", {}).get("files")
            why = ("it was written without checksums (by an older version of this code)" if files is None
                   else _mismatch(self.out, files))
            if why is not None:
                raise ConfigError(f"the finished results in {self.out} fail their check: {why}; rerun with "
                                  "--fresh=True to recompute them")
            return True
        leftovers = any((self.out / name).exists() for name in RESULT_FILES) or self._extra_files()
        if finished is None and not self.chunks.exists() and leftovers:
            raise ConfigError(f"OUT_DIR {self.out} holds results without their settings.json; "
                              "rerun with --fresh=True to replace them, or choose another --out_dir")
        return False

    def _open(self):
        self.chunks.mkdir(exist_ok=True)
        state = self.chunks / "sweep.json"
        if not state.is_file():
            _atomic(state, lambda tmp: Path(tmp).write_text(json.dumps(
                {"settings": self.fingerprint, "started": self.started.isoformat()}, indent=2) + "\n"))
            return
        self.started = datetime.datetime.fromisoformat(_read_record(state)["started"])
        for key in self.keys:
            why = self._check_chunk(key)
            if why is None:
                self._done.add(key)
            elif why:
                print(f"{why}: recomputing chunk {key}", file=sys.stderr)
        print(f"resuming: {len(self._done)} of {len(self.keys)} chunks are already done in {self.chunks}/")

    def _paths(self, key):
        return self.chunks / f"{key}.csv", self.chunks / f"{key}.npz", self.chunks / f"{key}.json"

    def _check_chunk(self, key):
        """None if chunk ``key`` is complete and intact; else why not ("" if it was never finished).

        A chunk that fails is removed, so that it is computed again.
        """
        table_path, arrays_path, manifest_path = self._paths(key)
        why = ""  # no manifest: the run stopped while saving this chunk
        if manifest_path.is_file():
            try:
                manifest = json.loads(manifest_path.read_text())
                if manifest["settings_digest"] != self.digest:
                    why = f"{manifest_path} was made with other settings"
                else:
                    why = _mismatch(self.chunks, manifest["files"])
            except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as error:
                why = f"{manifest_path} is unreadable ({error})"
            if why is None:
                return None
        for path in self._paths(key):
            path.unlink(missing_ok=True)
        return why

    def pending(self):
        """The keys whose chunk is not done yet, in order."""
        return [key for key in self.keys if key not in self._done] if not self.complete else []

    def save(self, key, table, **arrays):
        """Record one finished chunk: its rows and its arrays (first axis = rows)."""
        rows = {name: a.shape[0] for name, a in arrays.items() if a.shape[0] != len(table)}
        if rows:
            raise ValueError(f"chunk {key}: arrays {rows} do not have the table's {len(table)} rows")
        table_path, arrays_path, manifest_path = self._paths(key)
        write_arrays(arrays_path, **arrays)
        write_table(table, table_path)
        manifest = {"settings_digest": self.digest, "rows": len(table), "columns": list(table.columns),
                    "files": {p.name: file_digest(p) for p in (table_path, arrays_path)}}
        _atomic(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2) + "\n"))
        self._done.add(key)  # the manifest is written last: a chunk counts once it exists

    def finish(self):
        """Assemble the final files from the chunks, write the settings with checksums, remove the chunks."""
        if self.complete:
            return pd.read_csv(self.out / "results.csv")
        missing = self.pending()
        if missing:
            raise RuntimeError(f"cannot finish {self.out}: chunks {missing} are missing")
        tables = [pd.read_csv(self._paths(key)[0]) for key in self.keys]
        for key, chunk in zip(self.keys, tables):  # the bytes were checked; the reading is checked too
            manifest = json.loads(self._paths(key)[2].read_text())
            if len(chunk) != manifest["rows"] or list(chunk.columns) != manifest["columns"]:
                raise RuntimeError(f"chunk {self._paths(key)[0]} reads back as {len(chunk)} rows of "
                                   f"{list(chunk.columns)}, not as saved")
        table = pd.concat(tables, ignore_index=True)
        write_table(table, self.out / "results.csv")
        arrays = [np.load(self._paths(key)[1], allow_pickle=False) for key in self.keys]
        write_arrays(self.out / "trajectories.npz",
                     **{name: np.concatenate([a[name] for a in arrays]) for name in arrays[0].files})
        files = {name: file_digest(self.out / name) for name in ("results.csv", "trajectories.npz")}
        files.update({str(path.relative_to(self.out)): file_digest(path) for path in self._extra_files()})
        write_settings(self.out, self.script, self.settings, self.started, now(),
                       results={"rows": len(table), "files": files})
        shutil.rmtree(self.chunks)
        return table

    def __enter__(self):
        def stop(signum, frame):
            raise KeyboardInterrupt(f"signal {signum}")
        self._previous = signal.signal(signal.SIGTERM, stop)
        return self

    def __exit__(self, kind, error, traceback):
        signal.signal(signal.SIGTERM, self._previous)
        self.lock.release()
        if kind is KeyboardInterrupt:
            print(f"\ninterrupted: {len(self._done)} of {len(self.keys)} chunks are saved in {self.chunks}/; "
                  "rerun the same command to resume", file=sys.stderr)
            raise SystemExit(130)
        return False


def open_sweep(script, settings, keys, extra=()):
    """A :class:`Sweep`, or exit with status 2 and a one-line message if OUT_DIR cannot be used."""
    try:
        return Sweep(script, settings, keys, extra)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None


def _jsonable(settings):
    return json.loads(json.dumps({k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}))
