"""Resumable, verified sweeps: a run's results saved chunk by chunk in ``OUT_DIR/chunks/``.

Killed at any moment, a rerun with the same settings recomputes only the missing chunks; the
final files are always assembled from the chunk files, so a resumed run writes the same bytes as
an uninterrupted one. A rerun with other settings into the same folder is refused unless
``FRESH``. Nothing is trusted unchecked: every chunk and the finished files carry their
checksums, a chunk that fails its check is recomputed, finished files that fail it are refused;
one process at a time writes a folder (:class:`harness.lock.FolderLock`).
"""

import datetime
import errno
import hashlib
import json
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.config import ConfigError
from harness.lock import FolderLock
from harness.store import (DataError, atomic, check_rows, file_digest, input_fingerprint, jsonable, mismatch, now,
                           read_record, table_record, table_spec, write_arrays, write_settings, write_table)

RESULT_FILES = ("results.csv", "trajectories.npz", "settings.json")
UNFINGERPRINTED = ("OUT_DIR", "FRESH", "WORKERS", "SCHEDULER")  # settings that do not change what a sweep computes


class Sweep:
    """The chunked, resumable, verified results of one run script in ``settings["OUT_DIR"]``.

    ``keys`` names the chunks in their final order. Use as a context manager (SIGTERM then ends
    the run like Ctrl-C; a ConfigError of a chunk, a plug-in's fault, ends it with one line and exit
    status 2, the chunks saved so far kept; the folder's lock is released on every exit)::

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
    patterns relative to OUT_DIR) and the record of each table (``tables``: file name ->
    :func:`harness.store.table_record`, its row grid; results.csv without a grid by default);
    ``chunks/`` is gone. ``sweep.complete`` is True when the folder
    already held the finished results of these settings and they pass the check (``pending()`` is
    then empty and :meth:`finish` returns the existing table); finished results that fail it are
    refused with the command that recomputes them. ``inputs``: the settings that name the files and
    finished folders the run reads (the scripts' ``experiment.run_inputs``); their fingerprints
    (:func:`harness.store.input_fingerprint`) are part of the sweep's with its settings, so partial or
    finished results made from other inputs are refused in one line naming the setting.
    """

    def __init__(self, script, settings, keys, extra=(), tables=None, inputs=None):
        self.script, self.settings, self.keys = script, settings, list(keys)
        if len(set(self.keys)) != len(self.keys):
            raise ValueError(f"chunk names must be unique, got {self.keys}")
        self.extra = tuple(extra)
        self.tables = {"results.csv": table_record()} if tables is None else dict(tables)
        self.out = Path(settings["OUT_DIR"])
        self.chunks = self.out / "chunks"
        self.fingerprint = jsonable({k: v for k, v in settings.items() if k not in UNFINGERPRINTED})
        # The finished folders and files the sweep reads: setting -> the fingerprint of what it names.
        self.inputs = {name: _fingerprint(name, settings[name]) for name in inputs or ()}
        identity = {"settings": self.fingerprint, "inputs": self.inputs} if self.inputs else self.fingerprint
        self.digest = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()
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
                record = read_record(path)
                old = {k: v for k, v in record.get("settings", {}).items() if k not in UNFINGERPRINTED}
                if old != self.fingerprint:
                    changed = sorted(k for k in set(old) | set(self.fingerprint) if old.get(k) != self.fingerprint.get(k))
                    raise ConfigError(
                        f"OUT_DIR {self.out} holds {what} of other settings ({', '.join(changed)} differ); "
                        "rerun with --fresh=True to replace them, or choose another --out_dir")
                inputs = record.get("inputs", {})
                if inputs != self.inputs:
                    changed = sorted(k for k in set(inputs) | set(self.inputs) if inputs.get(k) != self.inputs.get(k))
                    folders = ", ".join(f"{k} {self.settings.get(k)}" for k in changed)
                    raise ConfigError(
                        f"OUT_DIR {self.out} holds {what} made from other inputs ({folders} changed since); rerun "
                        "with --fresh=True to recompute them, or choose another --out_dir")
                if what == "results":
                    finished = record
        if finished is not None and not self.chunks.exists():
            files = finished.get("results", {}).get("files")
            why = ("it was written without checksums (by an older version of this code)" if files is None
                   else mismatch(self.out, files))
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
        if self.chunks.exists() and not self.chunks.is_dir():
            raise ConfigError(f"{self.chunks} is a file, not the folder of a sweep's chunks; remove it, or choose "
                              "another --out_dir")
        self.chunks.mkdir(exist_ok=True)
        state = self.chunks / "sweep.json"
        if not state.is_file():
            atomic(state, lambda tmp: Path(tmp).write_text(json.dumps(
                {"settings": self.fingerprint, "inputs": self.inputs, "started": self.started.isoformat()},
                indent=2) + "\n"))
            return
        try:
            self.started = datetime.datetime.fromisoformat(read_record(state)["started"])
        except (KeyError, TypeError, ValueError) as error:
            raise ConfigError(f"{state} is unreadable ({type(error).__name__}: {error}); rerun with --fresh=True to "
                              "recompute the results, or choose another --out_dir") from None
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
                elif manifest["key"] != key or set(manifest["files"]) != {table_path.name, arrays_path.name}:
                    why = f"{manifest_path} is the manifest of chunk {manifest['key']!r}, not of {key!r} (a copy)"
                else:
                    why = mismatch(self.chunks, manifest["files"])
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
        manifest = {"key": key, "settings_digest": self.digest, "rows": len(table), "columns": list(table.columns),
                    "files": {p.name: file_digest(p) for p in (table_path, arrays_path)}}
        atomic(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2) + "\n"))
        self._done.add(key)  # the manifest is written last: a chunk counts once it exists

    def finish(self, derived=None):
        """Assemble the final files from the chunks, write the settings with checksums, remove the chunks.

        The assembled table must hold the rows of its grid (``tables``), each once, before anything
        is recorded as finished. ``derived``: tables made from the assembled one (file name ->
        function of the table), written beside it and checksummed with it.
        """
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
        grid, keys = table_spec({"tables": self.tables}, "results.csv")
        try:
            check_rows(table, "the assembled results.csv", grid, keys)
        except DataError as error:
            raise RuntimeError(f"{error}; its chunks are kept in {self.chunks}/ (rerun with --fresh=True)") from None
        write_table(table, self.out / "results.csv")
        for name, make in (derived or {}).items():
            write_table(make(table), self.out / name)
        arrays = [np.load(self._paths(key)[1], allow_pickle=False) for key in self.keys]
        write_arrays(self.out / "trajectories.npz",
                     **{name: np.concatenate([a[name] for a in arrays]) for name in arrays[0].files})
        files = {name: file_digest(self.out / name) for name in ("results.csv", "trajectories.npz")}
        files.update({str(path.relative_to(self.out)): file_digest(path) for path in self._extra_files()})
        files.update({name: file_digest(self.out / name) for name in derived or {}})
        write_settings(self.out, self.script, self.settings, self.started, now(),
                       results={"rows": len(table), "files": files}, tables=self.tables, inputs=self.inputs)
        shutil.rmtree(self.chunks)
        return table

    def __enter__(self):
        def stop(signum, frame):
            raise KeyboardInterrupt(f"signal {signum}")
        # Ctrl-C and SIGTERM interrupt the work, which saves what it has and says how to resume.
        self._previous = {number: signal.signal(number, stop) for number in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, kind, error, traceback):
        for number, handler in self._previous.items():  # first: an interrupt during the release is the script's
            signal.signal(number, handler)
        self.lock.release()
        if kind is KeyboardInterrupt:
            print(f"\ninterrupted: {len(self._done)} of {len(self.keys)} chunks are saved in {self.chunks}/; "
                  "rerun the same command to resume", file=sys.stderr)
            raise SystemExit(130)
        if kind is not None and issubclass(kind, ConfigError):  # a plug-in's fault in a chunk (config.plug_in)
            print(f"error: {error}; {len(self._done)} of {len(self.keys)} chunks are saved in {self.chunks}/",
                  file=sys.stderr)
            raise SystemExit(2) from None
        if kind is not None and issubclass(kind, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
            where = f": {error.filename}" if error.filename else ""
            print(f"error: OUT_DIR {self.out} is full ({error.strerror}{where}); {len(self._done)} of "
                  f"{len(self.keys)} chunks are saved: free some space and rerun the same command to resume, "
                  "or choose another --out_dir", file=sys.stderr)
            raise SystemExit(2) from None
        return False


def _fingerprint(name, path):
    """:func:`harness.store.input_fingerprint` of input setting ``name``: a ConfigError naming it if there is none."""
    try:
        return input_fingerprint(path)
    except ConfigError as error:
        raise ConfigError(f"{name}: {error}") from None


def open_sweep(script, settings, keys, extra=(), tables=None, inputs=None):
    """A :class:`Sweep`, or exit with status 2 and a one-line message if OUT_DIR cannot be used."""
    try:
        return Sweep(script, settings, keys, extra, tables, inputs)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None


def summary(sweep, table, started):
    """The closing line of a sweep: episodes, the flagged ones, failed solves, wall time, where to.

    Flagged rows: ``diverged`` (cost not finite or beyond ``mpc.DIVERGENCE_FACTOR`` x OPT),
    ``opt_failed`` (OPT has no solution, so regret is undefined) and ``opt_suspect`` (an episode
    cheaper than OPT beyond solver tolerance: OPT is not the optimum); failed solves are the windows
    without a solution (u = 0 applied), summed over the rows.
    """
    if sweep.complete:
        return (f"{sweep.out}/ already holds the complete results of these settings "
                "(--fresh=True recomputes them)")
    counts = [f"{len(table)} episodes", f"{int(table['diverged'].sum()) if 'diverged' in table else 0} diverged"]
    if "opt_failed" in table and table["opt_failed"].any():
        counts.append(f"{int(table['opt_failed'].sum())} with failed OPT (regret undefined)")
    if "opt_suspect" in table and table["opt_suspect"].any():
        counts.append(f"{int(table['opt_suspect'].sum())} cheaper than OPT (OPT suspect: not the optimum)")
    if "failed_solves" in table and table["failed_solves"].any():
        counts.append(f"{int(table['failed_solves'].sum())} failed solves in "
                      f"{int((table['failed_solves'] > 0).sum())} episodes")
    return (f"{', '.join(counts)} (flagged in results.csv), "
            f"{(now() - started).total_seconds():.2f} s wall -> {sweep.out}/")
