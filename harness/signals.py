"""Ctrl-C or SIGTERM at any moment of a script: one line and exit status 130, never a traceback.

Every script imports this module before anything else, so that from then on an interrupt during
its imports, its checks, its closing lines or a folder lock's release ends it with one line. A
sweep (:class:`harness.sweeps.Sweep`) takes the two signals over while it runs, to save what it
has and say how to resume; its chunks and every file are written atomically, so an interrupt
anywhere loses nothing that was saved. The handlers are installed only in a script run as a
program (its ``__main__``), never in a process that imports one (a test, a Dask worker).
"""

import _signal  # the C module: ``signal`` imports enum and functools, a window in which an interrupt is a traceback
import os
import sys

# the repository, whose scripts run as __main__ (os.path, not pathlib: the handlers are installed as early as can be)
ROOT = os.path.dirname(os.path.dirname(os.path.realpath(__file__)))
NAMES = {_signal.SIGINT: "SIGINT", _signal.SIGTERM: "SIGTERM"}


def _stop(signum, frame):
    os.write(2, f"\ninterrupted ({NAMES[signum]}): nothing is half-written; rerun the same command\n".encode())
    os._exit(130)


def install():
    """From now on SIGINT and SIGTERM end the process with one line (status 130)."""
    _signal.signal(_signal.SIGINT, _stop)
    _signal.signal(_signal.SIGTERM, _stop)


if os.path.dirname(os.path.realpath(getattr(sys.modules.get("__main__"), "__file__", None) or "/")) == ROOT:
    install()
