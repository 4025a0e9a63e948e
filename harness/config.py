"""Settings of a script: UPPER_CASE constants, ``--name=value`` overrides, checks, plug-in paths.

A script declares its settings as UPPER_CASE module constants. ``configure(globals(), argv)``
collects them and applies overrides given as ``--name=value``:

- the name in any case, with ``-`` or ``_``; unknown names are an error;
- the value a Python literal (``0.1``, ``(10, 20)``, ``True``), a comma makes a tuple
  (``--horizons=10,20``), a bare word is a string (``--backend=cvxpy``);
- the type must match the constant's: an int may stand for a float, a scalar given for a tuple
  constant becomes a 1-tuple, and a string constant takes the text as it is;
- ``A..B`` (two integers) is the tuple of the integers from A to B, both included
  (``--horizons=1..100``), of at most MAX_RANGE entries (a longer one is refused before it is made).

``--preset=NAME`` stands for the overrides written in ``presets/NAME.txt`` (or in the file NAME, a
path ending in ``.txt``), one ``--name=value`` a line, ``#`` starting a comment; a preset may name
another. Overrides after it replace its values. The long studies of the Makefile are presets.

A bad setting is a :class:`ConfigError` (a ``ValueError``): ``configure`` prints it as one line
and exits with status 2 before any work. A plug-in (a system, say) refuses a setting by raising
``ValueError`` with a message that names it; ``configure`` reports it the same way. The scripts
call a plug-in's code through :func:`plug_in`: whatever else it raises is one line naming the plug-in.

Like every module of the harness, this one imports no module of the study's mathematics.
"""

import ast
import importlib
import math
import os
import re
import sys
from pathlib import Path

PRESETS = Path(__file__).resolve().parents[1] / "presets"  # the presets of --preset=NAME
_RANGE = re.compile(r"^\s*(-?\d+)\.\.(-?\d+)\s*$")  # A..B: the integers from A to B
# Entries of a range A..B at most (as experiment.MAX_SEEDS): a longer one is a typo, refused before it is made.
MAX_RANGE = 10**6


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


def _parse(text, flag):
    """The value of an override's ``text`` (module docstring); a range longer than MAX_RANGE is a ConfigError."""
    bounds = _RANGE.match(text)
    if bounds:
        try:
            first, last = int(bounds[1]), int(bounds[2])
        except ValueError:  # more digits than Python reads as an int (sys.get_int_max_str_digits)
            raise ConfigError(f"{flag}: a bound of the range {text.strip()[:60]}... has more digits than an integer "
                              "may have") from None
        if last - first + 1 > MAX_RANGE:
            raise ConfigError(f"{flag}: the range {text.strip()[:60]} has more than the {MAX_RANGE:,} entries a range "
                              "may have; give a shorter one")
        return tuple(range(first, last + 1))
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
    hint = " (a range A..B takes two integers, written out)" if ".." in text else ""
    raise ConfigError(f"{flag}: expected {type(default).__name__}, got {text!r}{hint}")


def preset_path(name):
    """The file of preset ``name``: ``presets/<name>.txt``, or ``name`` itself if it is a path ending in .txt."""
    return Path(os.path.expanduser(name)) if name.endswith(".txt") else PRESETS / f"{name}.txt"


def expand_presets(argv, _open=()):
    """``argv`` with every ``--preset=NAME`` replaced by the overrides of its file, as
    ``(argument, origin)`` pairs (origin: the preset file, or None for the command line)."""
    expanded = []
    for arg in argv:
        if not arg.startswith("--preset="):
            expanded.append((arg, _open[-1] if _open else None))
            continue
        name = arg.split("=", 1)[1]
        path = preset_path(name)
        if not path.is_file():
            known = ", ".join(sorted(p.stem for p in PRESETS.glob("*.txt")))
            raise ConfigError(f"--preset={name}: {path} does not exist; the presets are {known}, "
                              "or give the path of a .txt file")
        if str(path) in _open:
            raise ConfigError(f"--preset={name}: {path} names itself, through {', '.join(_open)}")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as error:
            why = " ".join(str(error).split())[:120]
            raise ConfigError(f"--preset={name}: {path} is not a readable text file of --name=value lines "
                              f"({type(error).__name__}: {why})") from None
        lines = [line.split("#", 1)[0].strip() for line in text.splitlines()]
        expanded += expand_presets([line for line in lines if line], _open + (str(path),))
    return expanded


def parse_overrides(defaults, argv):
    """Settings ``defaults`` (name -> value) with the ``--name=value`` overrides of ``argv`` applied
    (``--preset=NAME`` expanded first)."""
    return _apply(defaults, expand_presets(argv))


def _apply(defaults, overrides, also=""):
    """``defaults`` with the ``(argument, origin)`` pairs of :func:`expand_presets` applied.

    ``also``: what else gave settings beside the script (named in the refusal of an unknown one).
    """
    settings = dict(defaults)
    for arg, origin in overrides:
        where = f" (in {origin})" if origin else ""
        if arg in ("-h", "--help"):
            lines = [f"  --{name.lower()}={value!r}" for name, value in defaults.items()]
            print("settings (override with --name=value):\n" + "\n".join(lines))
            raise SystemExit(0)
        if not arg.startswith("--") or "=" not in arg:
            raise ConfigError(f"arguments must look like --name=value, got {arg!r}{where}")
        key, text = arg[2:].split("=", 1)
        name = _name(arg)
        if name not in defaults:
            raise ConfigError(f"--{key}{where}: unknown setting{also}; known: "
                              f"{', '.join(n.lower() for n in defaults)}")
        try:
            value = text if isinstance(defaults[name], str) else _parse(text, f"--{key}")  # a string takes the text
            settings[name] = _coerce(name, value, defaults[name], text)
        except ConfigError as error:
            raise ConfigError(f"{error}{where}") from None
        print(f"override: {name} = {settings[name]!r}{where}")
    return settings


def _name(arg):
    """The setting an argument ``--name=value`` names (UPPER_CASE), or None."""
    return arg[2:].split("=", 1)[0].replace("-", "_").upper() if arg.startswith("--") and "=" in arg else None


def configure(namespace, argv=None, validate=None, defaults=None, parameters=None):
    """Settings of a script: its constants with command-line overrides, checked by ``validate``.

    ``parameters(settings)``: settings ``(name -> default, what)`` that a plug-in named by the
    script's settings adds to them (a system's own parameters, say): overrides may name them
    too, after the script's own are applied. ``defaults(settings)``: values ``(name -> value,
    what)`` that replace the constants not given on the command line (a system's own seeds, say),
    each printed with ``what`` it comes from. Errors in the command line or the values exit with
    status 2 and a one-line message, before any work starts.
    """
    argv = sys.argv[1:] if argv is None else argv
    try:
        overrides = expand_presets(argv)
        own = constants(namespace)
        if parameters is None:
            settings = check_folders(_apply(own, overrides))
        else:  # the script's settings first: they say which plug-in adds which
            first = [(arg, origin) for arg, origin in overrides if _name(arg) in own]
            settings = check_folders(_apply(own, first))
            added, what = parameters(settings)
            clash = sorted(set(added) & set(own))
            if clash:
                raise ConfigError(f"{what} declares {', '.join(clash)}, which the script already has")
            rest = [(arg, origin) for arg, origin in overrides if _name(arg) not in own]
            settings = check_folders(_apply({**settings, **added}, rest, f" of the script or of {what}"))
        if defaults is not None:
            given = {_name(arg) for arg, _ in overrides} - {None}
            values, what = defaults(settings)
            for name, value in values.items():
                if name in settings and name not in given:
                    settings[name] = value
                    print(f"default of {what}: {name} = {value!r}")
        if validate is not None:
            validate(settings)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return settings


# --- checks of settings ------------------------------------------------------------------------


def check_folders(settings):
    """Folder settings (names ending in ``_DIR`` or ``_DIRS``) not empty, with ``~`` expanded.

    A cache's folder (a name ending in ``_CACHE_DIR``) may be empty: no cache on disk.
    """
    out = dict(settings)
    for name, value in settings.items():
        if name.endswith("_DIR") or name.endswith("_DIRS"):
            names = value if isinstance(value, tuple) else (value,)
            if any(not folder.strip() for folder in names) and not (name.endswith("_CACHE_DIR") and value == ""):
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
    check_unique(name, values)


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
    check_unique(name, values)


def check_increasing(name, values):
    """``values`` strictly increasing (a checkpoint schedule, say)."""
    if any(b <= a for a, b in zip(values, values[1:])):
        raise ConfigError(f"{name} must be strictly increasing, got {values}")


# Errors of this size are a thousand times the data (every episode diverges from eps = 1e3 on);

def check_unique(name, values):
    """A ConfigError naming ``name`` if ``values`` repeats one."""
    if len(set(values)) != len(values):
        raise ConfigError(f"{name} has duplicated values: {values}")


# --- plug-in code: what it raises, in one line ------------------------------------------------


def message(error):
    """The message of an exception on one line, even of one whose ``str`` raises."""
    try:
        return " ".join(str(error).split())
    except KeyboardInterrupt:
        raise
    except BaseException:  # a plug-in's exception that cannot say what it is
        return "(its message cannot be shown)"


def described(error):
    """``Type: message`` of an exception on one line, its message cut at 160 characters."""
    text = message(error)[:160]
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def plug_in(what, call, *arguments, refusal=None, hint=""):
    """``call(*arguments)``, the code of a plug-in: what it returns, or a ConfigError in one line.

    ``what`` names the plug-in and the part of it called (``"PREDICTIONS 'mine:P': predict at horizon 3"``).
    A ConfigError passes as it is. With ``refusal`` (the text before the message; ``""``: the message
    alone) a ValueError is the plug-in's refusal of a setting, which its message names; anything else
    it raises (a ValueError without ``refusal``, SystemExit and the other BaseExceptions too) is a
    defect: ``what`` raised ``Type: message``, then ``hint``. A write into the read-only data a
    plug-in is handed (numpy's ValueError "... is read-only") is said so. KeyboardInterrupt (Ctrl-C,
    and SIGTERM in a sweep) passes.
    """
    try:
        return call(*arguments)
    except (KeyboardInterrupt, ConfigError):
        raise
    except BaseException as error:  # SystemExit(0) of a plug-in, say: never a silent end of the run
        if isinstance(error, ValueError) and "read-only" in message(error):
            raise ConfigError(f"{what} writes into the data it is handed, which are read-only ({message(error)}); "
                              "copy what it changes") from None
        if refusal is not None and isinstance(error, ValueError):
            raise ConfigError(refusal + message(error)) from None
        raise ConfigError(f"{what} raised {described(error)}{hint}") from None


def load(path):
    """The module of import path ``path`` (a plug-in), found on sys.path or in the current folder."""
    here = os.getcwd()
    added = here not in sys.path
    if added:
        sys.path.append(here)
    try:
        return importlib.import_module(path)
    finally:
        if added:
            sys.path.remove(here)
