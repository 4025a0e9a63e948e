"""The chunks of a sweep as tasks: in this process, on a local Dask cluster, or on a running one.

Every run script that sweeps declares two settings that choose where its chunks are computed:

- ``WORKERS = 1``: in this process, one chunk after the other (Dask is not used).
- ``WORKERS = N > 1``: on a local cluster of N worker processes (one thread each), started for the
  run and closed after it; never more processes than there are chunks to compute.
- ``WORKERS = 0`` (auto): N = the cores this process may use for a sweep whose backend solves one
  program per window or a time step at a time (``slow``: cvxpy, dpp, ipopt, batched, any backend but
  riccati); 1 for the Riccati backend, whose chunks take milliseconds (starting processes would
  cost more than it saves).
- ``SCHEDULER = "tcp://host:port"``: on the workers of a running Dask scheduler (``dask scheduler``
  and ``dask worker`` started from any folder, or dask-jobqueue on Slurm). WORKERS must then be 0:
  the size of a running cluster is that of the workers it was given. Scheduler and workers need the
  packages of requirements.txt, not this repository: its Python files are sent to the workers as
  the client connects, with the modules of one's own that the run imported from the folder it runs
  from (a SYSTEM, a forecaster or a controller named by import path: :func:`own_files`), and the
  tasks reach the scheduler in a form it reads without them (harness/remote.py). A probe task
  checks that before any work.

A chunk is computed by a module-level function of the run script, ``compute(s, argument)`` or,
with a bar over solves, ``compute(s, argument, progress)``, that returns ``(table, arrays)``: the
rows of the chunk and its arrays (first axis = rows). Only this process writes into OUT_DIR:
results come back from the workers (Dask pickles them in memory between processes; nothing is
pickled to disk: worker memory is not spilled) and are saved with ``Sweep.save`` as they arrive;
``Sweep.finish`` assembles them in key order, so the final files are the same bytes whatever
WORKERS is. A chunk that raises, or whose worker dies, is computed again, up to RETRIES times (on
a running scheduler, worker deaths count against its own ``distributed.scheduler.allowed-failures``).
Worker processes run one BLAS/OpenMP thread each (WORKER_ENV), so N workers use N cores.
"""

import logging
import multiprocessing
import multiprocessing.spawn
import os
import shlex
import shutil
import signal
import sys
import tempfile
import uuid
from pathlib import Path

import cloudpickle
from tqdm import tqdm

from harness import config

RETRIES = 3  # a chunk whose worker dies, or that raises, is computed again up to this many times
CONNECT_TIMEOUT = 5  # seconds to reach a SCHEDULER before it is refused as unreachable
PROBE_TIMEOUT = 120  # seconds for the probe task on an idle worker, which imports the repository's modules first
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}  # one core a worker
ROOT = Path(__file__).resolve().parents[1]  # the repository, whose Python files the workers of a SCHEDULER are sent


def check(s):
    """WORKERS an integer >= 0, and not given (other than 0, auto) together with a SCHEDULER."""
    config.check_numbers("WORKERS", s["WORKERS"], 0, integer=True)
    if s["SCHEDULER"] and s["WORKERS"]:
        raise config.ConfigError(
            f"WORKERS: --workers={s['WORKERS']} together with --scheduler={s['SCHEDULER']}: a running cluster has "
            "the workers it was started with; leave --workers=0 (auto) with --scheduler, or give --scheduler= for none")


def cores():
    """The number of cores this process may run on (its CPU affinity: a Slurm allocation, say)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def local_workers(s, n_chunks, slow):
    """The worker processes for ``n_chunks`` chunks (1: in this process): WORKERS, 0 read as auto."""
    wanted = s["WORKERS"] or (cores() if slow else 1)
    return max(1, min(wanted, n_chunks))


def dask_setup(worker):
    """Dask's preload hook, run in every local worker process as it starts (``preload=["harness.parallel"]``).

    Ctrl-C in a terminal signals every process of the command, its local workers included: they
    ignore it, and this process, which saves the chunks, ends the run and closes the cluster.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def worker_interpreter():
    """A script in a new temporary folder that runs this interpreter with SIGINT ignored: the local workers' (their
    processes are spawned through it), so that a Ctrl-C as they start, still importing, prints nothing."""
    path = Path(tempfile.mkdtemp(prefix="sweep-workers-")) / "python"
    path.write_text(f"#!/bin/sh\ntrap '' INT\nexec {shlex.quote(sys.executable)} \"$@\"\n")
    path.chmod(0o755)
    return path


def probe(check, s):
    """The probe task of a SCHEDULER: True, on a worker that imports the repository's modules and
    passes ``check(s)`` (None: nothing more; a script with a SYSTEM checks that it imports there)."""
    if check is not None:
        check(s)
    return True


def repository_files(root=ROOT):
    """The Python files that the workers of a SCHEDULER are sent: path relative to ``root`` -> bytes.

    The top-level modules and every package (a folder with ``__init__.py``: systems, examples; not
    tests), so that a system module put into the repository goes with them.
    """
    paths = sorted(root.glob("*.py"))
    for package in sorted(init.parent for init in root.glob("*/__init__.py")):
        paths += sorted(path for path in package.rglob("*.py") if "__pycache__" not in path.parts)
    return {path.relative_to(root).as_posix(): path.read_bytes() for path in paths}


def own_files(folder=None, root=ROOT):
    """The Python files of the modules this process imported from ``folder`` (default: the current one), outside the
    repository ``root``: the plug-ins of one's own named by import path (a SYSTEM, a forecaster, a controller), which
    the workers of a SCHEDULER are sent with the repository's files. Path relative to ``folder`` -> bytes; a package
    goes whole."""
    folder = Path(os.getcwd() if folder is None else folder).resolve()
    if folder == root or root in folder.parents:
        return {}
    paths = []
    for name, module in list(sys.modules.items()):
        if "." in name or name == "__main__":  # a top-level module or package; not the script
            continue
        path = Path(getattr(module, "__file__", None) or "/").resolve()
        if path.parent == folder and path.suffix == ".py":  # folder/name.py
            paths.append(path)
        elif path.name == "__init__.py" and path.parent.parent == folder:  # folder/name/__init__.py
            paths += [one for one in path.parent.rglob("*.py") if "__pycache__" not in one.parts]
    return {path.relative_to(folder).as_posix(): path.read_bytes() for path in sorted(set(paths))}


def _remote():
    """remote.py, pickled by value from now on (imported when first needed, as it imports distributed)."""
    from harness import remote

    cloudpickle.register_pickle_by_value(remote)
    return remote


class _Run:
    """``remote.run`` as the function of a task, pickled by value whatever pickler Dask uses.

    Dask pickles a graph with the standard pickle first, which ignores cloudpickle's by-value
    registry and would name ``remote.run``, a module the scheduler cannot import: this object
    reduces to cloudpickle's pickle of the function's code, which the scheduler loads as the
    function itself. Calling it (Dask accepts only callables) calls the function.
    """

    def __call__(self, *arguments):
        return _remote().run(*arguments)

    def __reduce__(self):
        return cloudpickle.loads, (cloudpickle.dumps(_remote().run),)


def _task(code, function, arguments):
    """What to submit for ``function(*arguments)`` (a function and its arguments): itself, or ``remote.run`` of it."""
    if code is None:
        return function, *arguments
    return _Run(), code.fingerprint, code.names, cloudpickle.dumps((function, arguments))


class Cluster:
    """Where the chunks of one run are computed; closes what it started on exit (Ctrl-C included).

    Made by :func:`connect`, which reaches a SCHEDULER before any work; a local cluster is started
    only when there are chunks to compute.
    """

    def __init__(self, s):
        self.s = s
        self.client = None
        self.code = None  # the remote.Code sent to the workers of a SCHEDULER; None on a local cluster
        self._local = None
        self._interpreter = None  # the local workers' interpreter (worker_interpreter), removed as the cluster closes

    def run(self, sweep, compute, chunks, solves=None, desc="chunks", slow=True, bar=None):
        """Compute every pending chunk of ``sweep`` and save it as it arrives.

        ``chunks`` maps a chunk's key to the argument of ``compute``. ``solves`` (key -> number of
        solves): a bar over solves, advanced by ``compute`` in this process (it gets the bar as its
        third argument; a chunk's solves that it did not count are counted as it ends) and chunk
        by chunk on workers; None: a bar over chunks. ``slow``: the backend solves one program per
        window (WORKERS = 0 then means one worker per core). ``bar``: show the bar in this process
        (None: for slow backends only; workers' runs always show it).
        """
        pending = sweep.pending()
        if not pending:
            return
        if self.client is None:
            n = local_workers(self.s, len(pending), slow)
            if n == 1:
                self._in_process(sweep, compute, chunks, pending, solves, desc, slow if bar is None else bar)
                return
            self._start(n)
        self._distributed(sweep, compute, chunks, pending, solves, desc)

    def _in_process(self, sweep, compute, chunks, pending, solves, desc, shown):
        total = sum(solves[key] for key in pending) if solves else len(pending)
        with tqdm(total=total, desc=desc, unit="solve" if solves else "chunk", disable=not shown) as bar:
            done = 0
            for key in pending:
                if solves:
                    table, arrays = compute(self.s, chunks[key], bar)
                    done += solves[key]
                    bar.update(done - bar.n)  # a backend that solves all windows at once does not count them
                else:
                    table, arrays = compute(self.s, chunks[key])
                    bar.update()
                sweep.save(key, table, **arrays)

    def _distributed(self, sweep, compute, chunks, pending, solves, desc):
        from distributed import as_completed

        n_workers = len(self.client.scheduler_info()["workers"])
        if not n_workers:
            print(f"the scheduler {self.s['SCHEDULER']} has no workers yet: the chunks wait for "
                  f"`dask worker {self.s['SCHEDULER']}`", file=sys.stderr)
        arguments = (False,) if solves else ()  # no bar on a worker
        run = Path(sweep.script).stem
        # Submitted last first: in the grid and curve sweeps the later chunks are the longer ones (larger
        # k or T), and starting the longest first shortens the tail in which workers wait for the last one.
        futures = {self.client.submit(*_task(self.code, compute, (self.s, chunks[key], *arguments)),
                                      key=f"{run}-{key}-{uuid.uuid4().hex[:8]}", retries=RETRIES, pure=False): key
                   for key in reversed(pending)}
        total = sum(solves[key] for key in pending) if solves else len(pending)
        with tqdm(total=total, desc=f"{desc} on {n_workers} workers", unit="solve" if solves else "chunk") as bar:
            for done, future in enumerate(as_completed(futures), 1):
                key = futures[future]
                table, arrays = future.result()
                sweep.save(key, table, **arrays)
                bar.set_postfix_str(f"chunks {done}/{len(pending)}", refresh=False)
                bar.update(solves[key] if solves else 1)

    def _start(self, n):
        import dask
        from distributed import Client, LocalCluster

        # Spawned worker processes start with this process's sys.path and folder: they import the
        # repository as it does. memory_limit=0: no spilling of results to disk (pickles on disk).
        # Dask's own log lines are not shown (CRITICAL only): its warnings (a task cancelled as the cluster
        # closes on Ctrl-C, a worker restarted), and the error with a traceback that a worker logs when its
        # heartbeat finds the scheduler closed first on Ctrl-C or SIGTERM. The run says what happened: a
        # chunk's exception reaches this process as the task's result, a lost chunk is computed again.
        # A terminal's Ctrl-C signals every process of the command, and a worker still importing would print its
        # traceback: the workers start through an interpreter that ignores SIGINT from its first instruction
        # (:func:`worker_interpreter`; an ignored SIGINT stays ignored across exec, and Python then installs no
        # KeyboardInterrupt), and this process holds Ctrl-C back while the cluster starts and takes it once the
        # cluster is whole, which then closes cleanly.
        # The scheduler's HTTP server (no dashboard) listens on a free loopback port, not on 8787, which another
        # cluster of the machine may hold.
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        self._interpreter = worker_interpreter()
        spawning = multiprocessing.spawn.get_executable()
        multiprocessing.set_executable(str(self._interpreter))
        try:
            with dask.config.set({"distributed.scheduler.allowed-failures": RETRIES}):  # deaths of a chunk's workers
                self._local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, memory_limit=0,
                                           env=WORKER_ENV, preload=["harness.parallel"], silence_logs=logging.CRITICAL)
            self.client = Client(self._local)
        finally:
            multiprocessing.set_executable(spawning)
            signal.pthread_sigmask(signal.SIG_SETMASK, held)

    def close(self):
        """Close the client and the local cluster; Ctrl-C and SIGTERM meanwhile are ignored, as the run ends anyway
        (an exit in the middle would leave the cluster's semaphores to the resource tracker's warnings)."""
        previous = {number: signal.signal(number, signal.SIG_IGN) for number in (signal.SIGINT, signal.SIGTERM)}
        try:
            if self.client is not None:
                self.client.close()
                self.client = None
            if self._local is not None:
                self._local.close()
                self._local = None
            if self._interpreter is not None:
                shutil.rmtree(self._interpreter.parent, ignore_errors=True)
                self._interpreter = None
        finally:
            for number, handler in previous.items():
                signal.signal(number, handler)

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        self.close()
        return False


def _connect(s, check):
    """A client of the SCHEDULER and the remote.Code its workers were sent, once a probe task ran; or a ConfigError.

    The probe (:func:`probe` of ``check``) travels as every chunk does (the scheduler reads the
    graph, a worker unpickles it with the code sent): a scheduler that cannot read it says so at
    once, and a worker that cannot import the repository's modules, or fails ``check``, raises. A probe still waiting after the timeout waits
    for a free worker (or the first one): the scheduler accepted it, and the chunks will wait too.
    """
    from distributed import Client

    address = s["SCHEDULER"]
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT)
    except Exception as error:  # refused, timed out, or not an address: all the user's input
        why = " ".join(str(error).split())[:120] or type(error).__name__
        raise config.ConfigError(f"SCHEDULER: cannot reach a Dask scheduler at {address!r} within "
                                 f"{CONNECT_TIMEOUT} s ({why}); start one with `dask scheduler`, or give "
                                 "--scheduler= to run without one") from None
    code = _remote().Code({**own_files(), **repository_files()})
    try:
        client.register_plugin(code, name=code.name)  # to every worker now connected and every one that connects
        task = client.submit(*_task(code, probe, (check, s)), key=f"probe-{uuid.uuid4().hex[:8]}", pure=False,
                             priority=1)
        try:
            task.result(timeout=PROBE_TIMEOUT if client.scheduler_info()["workers"] else CONNECT_TIMEOUT)
        except TimeoutError:
            task.cancel()
    except Exception as error:
        client.close()
        why = f"{type(error).__name__}: {' '.join(str(error).split())[:160]}"
        raise config.ConfigError(f"SCHEDULER: a probe task failed on the cluster of {address} ({why}); start its "
                                 "scheduler and workers with the packages of this repository's requirements.txt "
                                 f"(pip install -r {ROOT / 'requirements.txt'}); the workers are sent the "
                                 "repository's modules and those of one's own in the folder the script runs from: "
                                 "run it from the folder of a module named there, or install that module on the "
                                 "workers") from None
    return client, code


def connect(s, check=None):
    """The :class:`Cluster` of the settings (a SCHEDULER reached and probed now), or exit with status 2 and one line.

    ``check(s)``: run on a worker of the SCHEDULER before any work (``experiment.system_module``,
    say: the run's SYSTEM imports there).
    """
    cluster = Cluster(s)
    if s["SCHEDULER"]:
        try:
            cluster.client, cluster.code = _connect(s, check)
        except config.ConfigError as error:
            print(f"error: {error}", file=sys.stderr)
            raise SystemExit(2) from None
    return cluster
