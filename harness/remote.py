"""What a running Dask scheduler and its workers execute of a sweep, with no copy of this repository.

A scheduler started with ``dask scheduler`` from any folder unpickles every task graph it is sent,
and its workers unpickle every task: a task that named a function of this repository by reference
(``run_ltv_with_param_noise.horizon_chunk``, ``experiment``) would need the repository on both
``sys.path`` s. parallel.py registers this module with ``cloudpickle.register_pickle_by_value``, so
that its function :func:`run` and its plugin :class:`Code` travel as code; they use only the
standard library and ``distributed``, which scheduler and workers have. What a task computes
reaches the worker as opaque bytes (the pickled function and arguments) that only :func:`run`
unpickles, once the repository's modules are importable there.

Those modules come from the client: :class:`Code` carries the repository's Python files, and the
scheduler hands it to every worker that is or will be connected (a Dask worker plugin). Each worker
writes them into its own scratch folder, named by their fingerprint, so the code a worker runs is
the code of the client that sent the task, however many times the files changed; numba's cache and
the compiled ``.pyc`` files go beside them.

Nothing here may import a module of the repository: this module is pickled by value, and a
reference to a repository module would be unpickled, and so imported, on the scheduler.
"""

import hashlib
import importlib
import os
import sys
from pathlib import Path

import cloudpickle
from distributed import get_worker
from distributed.diagnostics.plugin import WorkerPlugin


def _folder(local_directory, fingerprint):
    return os.path.join(local_directory, f"repository-{fingerprint}")


def _use(folder, names):
    """Import the modules ``names`` (top-level names) from ``folder`` from now on.

    ``folder`` goes first on ``sys.path``, and a module of one of those names already loaded from
    anywhere else (another client's copy, or a PYTHONPATH the worker was started with) is
    forgotten, so that the next import reads the client's copy.
    """
    if sys.path[:1] != [folder]:
        if folder in sys.path:
            sys.path.remove(folder)
        sys.path.insert(0, folder)
        importlib.invalidate_caches()
    inside = folder + os.sep
    for name, module in list(sys.modules.items()):
        if name.partition(".")[0] in names and not (getattr(module, "__file__", None) or "").startswith(inside):
            del sys.modules[name]


class Code(WorkerPlugin):
    """The repository's Python files, written by every worker into its scratch folder as it gets them.

    ``files`` maps a path relative to the repository to the file's bytes; ``fingerprint`` (16 hex
    digits of their SHA-256) names the folder and the plugin, so that a client whose code differs
    registers a plugin of its own instead of replacing another's.
    """

    def __init__(self, files):
        self.files = files
        digest = hashlib.sha256()
        for path in sorted(files):
            digest.update(path.encode() + b"\0" + hashlib.sha256(files[path]).digest())
        self.fingerprint = digest.hexdigest()[:16]
        self.names = frozenset(Path(path).parts[0].removesuffix(".py") for path in files)
        self.name = f"repository-{self.fingerprint}"

    def setup(self, worker):
        """Write the files (into a folder renamed into place when complete) and import from them."""
        folder = _folder(worker.local_directory, self.fingerprint)
        if not os.path.isdir(folder):
            partial = f"{folder}.{os.getpid()}.partial"
            for path, content in self.files.items():
                target = os.path.join(partial, path)
                os.makedirs(os.path.dirname(target), exist_ok=True)
                with open(target, "wb") as file:
                    file.write(content)
            os.rename(partial, folder)
        _use(folder, self.names)


def run(fingerprint, names, payload):
    """The task of every chunk: ``function(*arguments)`` of ``payload``, with the client's code.

    ``payload`` is the pickled ``(function, arguments)``; it is unpickled only here, on the worker,
    after the modules ``names`` are made to come from the folder that :class:`Code` of
    ``fingerprint`` wrote (again before every task: a worker may serve clients of different code).
    """
    folder = _folder(get_worker().local_directory, fingerprint)
    if not os.path.isdir(folder):
        raise RuntimeError(f"this worker has no copy of the client's code {fingerprint} (its plugin did not run)")
    _use(folder, names)
    function, arguments = cloudpickle.loads(payload)
    return function(*arguments)
