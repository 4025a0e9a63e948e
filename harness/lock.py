"""One writer per results folder: an exclusive ``flock`` on ``<folder>/sweep.lock``."""

import fcntl
import json
import os
import socket
import sys
from pathlib import Path

from harness.config import ConfigError
from harness.store import now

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


def check_writable(folder, setting):
    """A ConfigError naming ``setting`` unless ``folder`` is a folder this process may write into, or
    could be created as one (its nearest existing parent is a writable folder). Nothing is created."""
    folder = Path(folder)
    existing = next(path for path in (folder, *folder.absolute().parents) if path.exists())
    if not existing.is_dir():
        raise ConfigError(f"{setting} {folder}: {existing} is a file, not a folder; choose another --{setting.lower()}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{setting} {folder}: {existing} is not writable; choose another --{setting.lower()}")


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
            if self.path.is_symlink():  # never follow it: the run would write the file it points to
                raise ConfigError(f"{self.path} is a symbolic link, not a lock this code wrote; remove it, "
                                  "or choose another --out_dir")
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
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

        with lock.lock_folder(__file__, out):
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
