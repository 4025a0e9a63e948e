"""PREDICTIONS = "file": predictions made elsewhere, read from a ``.npz`` file (PREDICTIONS_FILE).

The file holds one array per predicted field, named as the fields of ``ltv_system.FIELDS``,
``[T, K, ...]`` with T the episode's steps and K the longest lookahead it predicts: entry
``[t, j]`` is the value for step ``t + j`` predicted at step t, so the solve at t of horizon
k <= K reads ``[t, :k]``. Shapes per step: ``w [n]``, ``A [n, n]``, ``B [n, m]``, ``Q [n, n]``,
``R [m, m]``, ``xbar [n]``, ``Qf [n, n]``, ``xbarf [n]`` (``Qf``, ``xbarf``: the terminal
weight and reference of a window that ends at that step). Fields left out are known exactly; a
system with a coefficient (nonlinear, pendulum) also needs ``coefficient [T, K]``. Entries past
the episode (``t + j >= T``) are never read and may be NaN. :func:`write` makes such a file; it
is read with ``allow_pickle=False``, checked against the system's shapes before any work
(``predictions.from_fields``), and its SHA-256 is part of the study's fingerprint: a changed file
makes the study's folder stale.

:func:`read` refuses, in one line naming the file (and the field), what is not a regular file (a
directory, a FIFO, a device: refused before it is opened), a ``.npy`` of one array, and a field
whose ``.npy`` header (read before its data) gives anything but numbers (Python objects are never
unpickled) or more bytes than the machine's memory. :func:`check_fields` is the same check of
fields about to be written (run_export_predictions.py).

Predictions equal the file's values up to rounding (they are held as the truth plus the
difference, ``ltv_system.Predictions``), with the Q, R and terminal-Q diagonals clipped below at
``ltv_system.CLIP_MIN``.
"""

import os
import stat
import zipfile
from pathlib import Path

import numpy as np

import predictions
from harness import budget

_NPY_MAGIC = b"\x93NUMPY"  # the first bytes of a .npy file (numpy.lib.format)
_HEADERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def write(path, **fields):
    """Write predicted ``fields`` (name -> ``[T, K, ...]``) as a predictions file (module docstring)."""
    np.savez(path, **{name: np.asarray(value, dtype=float) for name, value in fields.items()})


def _check_field(where, name, dtype, shape, memory):
    """What a field of a predictions file must be, from its dtype and shape alone: numbers, of at most ``memory``
    bytes; or a ValueError naming ``where`` and the field. Returns its bytes."""
    if dtype.kind not in "fiu":
        why = ": a predictions file is read without unpickling" if dtype.hasobject else ""
        raise ValueError(f"{where}: field {name!r} holds {'Python objects' if dtype.hasobject else dtype}, not "
                         f"numbers{why}")
    nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if nbytes > memory:
        raise ValueError(f"{where}: field {name!r} is an array of shape {tuple(shape)} ({nbytes / 2**30:,.1f} GiB), "
                         f"more than the {memory / 2**30:,.1f} GiB of memory of this machine")
    return nbytes


def check_fields(fields, where):
    """What :func:`read` refuses of predicted ``fields`` (name -> array) about to be written as a predictions file:
    a ValueError naming ``where`` and the field. The fields are then checked against the system by
    ``predictions.from_fields``, as a file read back is."""
    if not isinstance(fields, dict) or not fields:
        raise ValueError(f"{where}: gives no predicted field (a dict of field name -> [T, K, ...]), got "
                         f"{type(fields).__name__} {str(fields)[:60]}")
    for name, value in fields.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{where}: the field name {name!r} is not a string (a field of the data: w, A, ...)")
        try:
            value = np.asarray(value)
        except ValueError as error:  # a ragged sequence, say
            why = " ".join(str(error).split())[:100]
            raise ValueError(f"{where}: field {name!r} is not an array ({why})") from None
        _check_field(where, name, value.dtype, value.shape, budget.machine_memory())


def _kind(path):
    """What ``path`` is if it is not a regular file (a directory, a FIFO, ...), or None; found without opening it."""
    mode = os.stat(path).st_mode
    return None if stat.S_ISREG(mode) else next((what for test, what in _KINDS if test(mode)), "a special file")


def _headers(path):
    """``(field, (shape, fortran order, dtype) or None)`` of each member of the .npz ``path``, from its .npy header
    alone (None: not a .npy of format 1.0 or 2.0)."""
    out = []
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            with archive.open(info) as member:
                magic, version = member.read(len(_NPY_MAGIC)), tuple(member.read(2))
                header = _HEADERS[version](member) if magic == _NPY_MAGIC and version in _HEADERS else None
            out.append((info.filename.removesuffix(".npy"), header))
    return out


def _unreadable(path, error):
    why = " ".join(str(error).split())[:120]
    return ValueError(f"PREDICTIONS_FILE: {path} is not a .npz file of arrays ({type(error).__name__}: {why})")


def read(path):
    """The fields of the predictions file ``path``: or a ValueError naming PREDICTIONS_FILE and what is off."""
    if not path:
        raise ValueError("PREDICTIONS_FILE: PREDICTIONS 'file' reads a .npz file of predicted fields: give "
                         "--predictions_file=PATH (see predictions/from_file.py)")
    where = f"PREDICTIONS_FILE: {path}"
    try:
        kind = _kind(path)
        if kind is None:
            with open(path, "rb") as f:
                npy = f.read(len(_NPY_MAGIC)) == _NPY_MAGIC
            headers = () if npy else _headers(path)
    except FileNotFoundError:
        raise ValueError(f"{where} does not exist") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise _unreadable(path, error) from None
    if kind is not None:
        raise ValueError(f"{where} is {kind}, not a .npz file of predicted fields")
    if npy:
        raise ValueError(f"{where} is a .npy file of one array; a predictions file is a .npz of named fields "
                         "(w, A, ...): predictions.from_file.write(path, w=...)")
    memory, total = budget.machine_memory(), 0
    for name, header in headers:
        if header is None:
            raise ValueError(f"{where}: member {name!r} is not an array (a .npy of format 1.0 or 2.0)")
        shape, _, dtype = header
        total += _check_field(where, name, dtype, shape, memory - total)
    try:
        with np.load(path, allow_pickle=False) as data:
            fields = {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise _unreadable(path, error) from None
    if not fields:
        raise ValueError(f"{where} holds no field")
    return fields


class FilePredictor:
    """The predictions of PREDICTIONS_FILE, the same in every episode (not seeded)."""

    PARAMETERS = {"PREDICTIONS_FILE": ""}  # its settings (name -> default): the scripts take --predictions_file=PATH
    seeded = False
    inputs = ("PREDICTIONS_FILE",)  # the settings that name files it reads (the study's fingerprint)

    def __init__(self, s):
        self.path = s["PREDICTIONS_FILE"]
        self.predicted = read(self.path)
        self.axes = {"predictions": (f"file:{Path(self.path).name}",)}
        first = next(iter(self.predicted.values()))
        self.episode_length = int(first.shape[0]) if first.ndim else None  # the file's T (from_fields checks it)

    def fields(self, truth, k):
        """The file's fields cut to horizon k, under its label."""
        return {self.axes["predictions"][0]: {name: value[:, :k] for name, value in self.predicted.items()}}

    def predict(self, truth, k, seeds):
        one = predictions.from_fields(truth, k, self.predicted, f"PREDICTIONS_FILE {self.path}")
        return predictions.broadcast(one, (1, len(seeds)))
