"""Shared scaffolding of the tests, and the two tiers.

``make test-fast`` runs ``pytest -m "not script"``: the unit tests and known answers, in about a
minute. A test that runs a whole script (or a Dask scheduler or worker) in a subprocess carries
``@pytest.mark.script`` and runs in the full suite only (``make test``, CI). An unmarked test that
starts a Python process fails, naming the marker, so the fast tier stays what it says.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    config.addinivalue_line("markers", "script: runs a whole script in a subprocess; left out by make test-fast")


def _is_python(command):
    """True for a command that starts this Python or a tool of its environment (dask, pytest)."""
    first = command if isinstance(command, (str, Path)) else (command[0] if command else "")
    return Path(str(first).split()[0]).parent == Path(sys.executable).parent


@pytest.fixture(autouse=True)
def only_marked_tests_start_scripts(request, monkeypatch):
    """A test without the ``script`` marker may not start a Python process (git, say, it may)."""
    if request.node.get_closest_marker("script"):
        return
    popen = subprocess.Popen

    class Refused(popen):
        def __init__(self, args, *rest, **options):
            if _is_python(args):
                raise AssertionError(f"{request.node.nodeid} starts {args!r}: mark it @pytest.mark.script")
            super().__init__(args, *rest, **options)

    monkeypatch.setattr(subprocess, "Popen", Refused)
