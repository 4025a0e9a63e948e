"""Sweeps on Dask workers (harness/parallel.py): the same bytes as in one process, whatever happens to the workers."""

import contextlib
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]
GRID = ["run_ltv_with_param_noise.py", "--system=ltv-constrained", "--backend=dpp", "--noise_strengths=0.1",
        "--horizons=3,4,5,6,7,8", "--seeds=200", "--episode_length=30"]  # six chunks of 60 DPP solves
CURVE = ["run_ltv_dynamic_regret_curve_analysis.py", "--system=nonlinear", "--backend=ipopt",
         "--noise_types=disturbance", "--noise_strengths=0.1", "--episode_lengths=10,20", "--horizon_ratios=0.5,1.0"]
TIMEOUT = 600  # seconds; generous: the machine is shared
DASK = Path(sys.executable).with_name("dask")  # the command line of the environment's distributed


def run(args, *more, check=True):
    return subprocess.run([sys.executable, str(ROOT / args[0]), *args[1:], *more], cwd=ROOT, capture_output=True,
                          text=True, check=check, timeout=TIMEOUT)


def start(args, *more):
    """The sweep as a terminal starts it: in its own process group, Ctrl-C not ignored."""
    return subprocess.Popen([sys.executable, str(ROOT / args[0]), *args[1:], *more], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def same_files(a, b):
    return all((a / name).read_bytes() == (b / name).read_bytes() for name in ("results.csv", "trajectories.npz"))


def worker_processes(pid):
    """The Dask worker processes that the process ``pid`` spawned (its local cluster's)."""
    workers = []
    for child in psutil.Process(pid).children(recursive=True):
        try:
            if "spawn_main" in " ".join(child.cmdline()):
                workers.append(child)
        except psutil.NoSuchProcess:  # ended since it was listed
            pass
    return workers


def wait_for_chunk(process, out):
    """Wait until the sweep running in ``process`` has saved its first chunk into ``out``."""
    deadline = time.monotonic() + TIMEOUT
    while not [p for p in (out / "chunks").glob("*.json") if p.name != "sweep.json"]:
        assert process.poll() is None and time.monotonic() < deadline, "the sweep ended before its first chunk"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """GRID computed in one process."""
    out = tmp_path_factory.mktemp("reference")
    run(GRID, "--workers=1", f"--out_dir={out}")
    return out


@pytest.mark.script
def test_the_online_controllers_on_two_workers_write_the_bytes_of_one(tmp_path):
    """run_adaptive_horizon.py's chunks (one per forecaster here) on a local cluster: the files of one process."""
    week = ["run_adaptive_horizon.py", "--system=building", "--predictions=weather", "--forecasters=perfect,persistence",
            "--terminal_cost=myopic", "--start_day=20", "--horizons=1,6", "--controllers=fixed,best-fixed,corrected,baps",
            "--cost_period=24"]
    run(week, "--workers=1", f"--out_dir={tmp_path}/one")
    result = run(week, "--workers=2", f"--out_dir={tmp_path}/two")
    assert "chunks on 2 workers" in result.stderr
    assert same_files(tmp_path / "one", tmp_path / "two")


@pytest.mark.script
def test_two_workers_write_the_bytes_of_one(reference, tmp_path):
    result = run(GRID, "--workers=2", f"--out_dir={tmp_path}/grid")
    assert "dpp solves on 2 workers" in result.stderr and "chunks 6/6" in result.stderr  # the bar over chunks
    assert same_files(tmp_path / "grid", reference)
    run(CURVE, "--workers=1", f"--out_dir={tmp_path}/curve_1")
    run(CURVE, "--workers=2", f"--out_dir={tmp_path}/curve_2")
    assert same_files(tmp_path / "curve_2", tmp_path / "curve_1")


@pytest.mark.script
def test_a_worker_killed_mid_sweep_changes_no_byte(reference, tmp_path):
    process = start(GRID, "--workers=2", f"--out_dir={tmp_path}")
    wait_for_chunk(process, tmp_path)  # five chunks to go: both workers are busy
    victim = worker_processes(process.pid)[0]
    victim.kill()
    victim.wait(timeout=60)
    _, stderr = process.communicate(timeout=TIMEOUT)
    assert process.returncode == 0, stderr
    assert same_files(tmp_path, reference)


def ctrl_c_again_and_again(process):
    """Ctrl-C, then again every 0.1 s for a second: some of them while the cluster closes."""
    for _ in range(10):
        os.killpg(process.pid, signal.SIGINT)
        time.sleep(0.1)


@pytest.mark.parametrize("stop", [
    lambda process: process.send_signal(signal.SIGTERM),  # kill <pid>
    lambda process: os.killpg(process.pid, signal.SIGINT),  # Ctrl-C: every process of the command, workers too
    ctrl_c_again_and_again,
], ids=["SIGTERM", "Ctrl-C", "Ctrl-C again"])
@pytest.mark.script
def test_an_interrupted_parallel_sweep_closes_its_cluster_and_resumes(reference, tmp_path, stop):
    process = start(GRID, "--workers=2", f"--out_dir={tmp_path}")
    wait_for_chunk(process, tmp_path)
    workers = worker_processes(process.pid)
    assert len(workers) == 2
    stop(process)
    _, stderr = process.communicate(timeout=TIMEOUT)
    assert process.returncode == 130 and "rerun the same command to resume" in stderr
    # one line, nothing after, and true: the chunks saved by then (the first, or two that end together)
    saved = len([p for p in (tmp_path / "chunks").glob("*.json") if p.name != "sweep.json"])
    assert 1 <= saved < 6 and stderr.rstrip().splitlines()[-1].startswith(f"interrupted: {saved} of 6 chunks"), stderr
    assert "Traceback" not in stderr and "WARNING" not in stderr and "Warning" not in stderr, stderr
    _, alive = psutil.wait_procs(workers, timeout=60)
    assert alive == [] and not (tmp_path / "sweep.lock").exists() and not (tmp_path / "results.csv").exists()
    rerun = run(GRID, "--workers=2", f"--out_dir={tmp_path}")
    assert "resuming:" in rerun.stdout
    assert same_files(tmp_path, reference)


@pytest.mark.script
def test_ctrl_c_while_the_local_cluster_starts_is_one_line(tmp_path):
    """Ctrl-C as the workers' processes appear, still importing: none of them prints a traceback, the run says
    how to resume and the cluster closes."""
    process = start(GRID, "--workers=2", f"--out_dir={tmp_path}")
    deadline = time.monotonic() + TIMEOUT
    while not worker_processes(process.pid):
        assert process.poll() is None and time.monotonic() < deadline, "the sweep ended before its workers started"
        time.sleep(0.02)
    workers = worker_processes(process.pid)
    os.killpg(process.pid, signal.SIGINT)
    _, stderr = process.communicate(timeout=TIMEOUT)
    lines = [line for line in stderr.splitlines() if line.strip() and "solves on" not in line]  # the bar's lines
    assert process.returncode == 130 and len(lines) == 1 and lines[0].startswith("interrupted: 0 of 6"), stderr
    _, alive = psutil.wait_procs(workers, timeout=60)
    assert alive == []


@pytest.mark.script
def test_the_workers_of_a_running_scheduler_write_the_same_bytes(reference, tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                      worker_dashboard_address="127.0.0.1:0") as cluster:  # every port on the loopback address
        result = run(GRID, f"--scheduler={cluster.scheduler_address}", f"--out_dir={tmp_path}")
    assert "on 2 workers" in result.stderr
    assert same_files(tmp_path, reference)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args, constant", [
    (["--workers=-1"], "WORKERS"),
    (["--workers=1.5"], "--workers"),
    (["--scheduler=tcp://127.0.0.1:{port}"], "SCHEDULER"),
    (["--scheduler=not an address"], "SCHEDULER"),
    (["--workers=2", "--scheduler=tcp://127.0.0.1:{port}"], "WORKERS"),
])
@pytest.mark.script
def test_bad_parallel_settings_are_refused_in_one_line_before_any_work(tmp_path, args, constant):
    port = _free_port()
    result = run(GRID, *(a.format(port=port) for a in args), f"--out_dir={tmp_path}/out", check=False)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: ") \
        and constant in lines[0], result.stderr
    assert not (tmp_path / "out").exists()


def documented_cluster():
    """The three commands of docs/speed.md that start a cluster and run a sweep on it, as argument lists."""
    text = (ROOT / "docs" / "speed.md").read_text()
    block = next(b for b in text.split("```bash\n")[1:] if b.startswith("dask scheduler"))
    commands = [shlex.split(line) for line in block.split("```")[0].splitlines()]
    assert [c[:2] for c in commands] == [["dask", "scheduler"], ["dask", "worker"], ["python", GRID[0]]]
    return commands


@contextlib.contextmanager
def stopped_at_the_end(command, folder, env, log):
    """``command`` running in ``folder`` with ``env``, its output in ``log``; stopped (killed if need be) on exit."""
    with open(log, "w") as out:
        process = subprocess.Popen(command, cwd=folder, env=env, stdout=out, stderr=subprocess.STDOUT,
                                   start_new_session=True)
    try:
        yield process
    finally:
        process.terminate()  # a worker's nanny closes its worker on SIGTERM
        try:
            process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.fixture(scope="module")
def documented_reference(tmp_path_factory):
    """The sweep of docs/speed.md's cluster recipe computed in one process."""
    out = tmp_path_factory.mktemp("documented")
    sweep = [a for a in documented_cluster()[2][1:] if not a.startswith(("--scheduler=", "--out_dir="))]
    run(sweep, "--workers=1", f"--out_dir={out}")
    return out


@pytest.mark.parametrize("worker_pythonpath", [False, True], ids=["no PYTHONPATH", "worker PYTHONPATH=repository"])
@pytest.mark.script
def test_a_cluster_started_as_documented_from_elsewhere_writes_the_bytes_of_one_process(
        documented_reference, tmp_path, worker_pythonpath):
    """docs/speed.md's commands, scheduler and worker in a folder outside the repository, no PYTHONPATH for the
    scheduler: the tasks reach it in a form it reads, and the worker runs the code the client sent it."""
    from distributed import Client

    scheduler, worker, sweep = documented_cluster()
    port = str(_free_port())
    scheduler, worker, sweep = ([a.replace("8799", port) for a in c] for c in (scheduler, worker, sweep))
    env = {name: value for name, value in os.environ.items() if name != "PYTHONPATH"}
    env["TMPDIR"] = str(tmp_path)  # the workers' scratch folders
    worker_env = {**env, "PYTHONPATH": str(ROOT)} if worker_pythonpath else env
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    assert not elsewhere.is_relative_to(ROOT)
    address = f"tcp://127.0.0.1:{port}"
    with stopped_at_the_end([str(DASK), *scheduler[1:]], elsewhere, env, tmp_path / "scheduler.log"), \
            stopped_at_the_end([str(DASK), *worker[1:]], elsewhere, worker_env, tmp_path / "worker.log"):
        with Client(address, timeout=TIMEOUT) as client:
            client.wait_for_workers(1, timeout=TIMEOUT)
        out = tmp_path / "out"
        result = run([a for a in sweep[1:] if not a.startswith("--out_dir=")], f"--out_dir={out}")
    assert "on 1 workers" in result.stderr and "chunks 2/2" in result.stderr
    assert "Starting Worker plugin repository-" in (tmp_path / "worker.log").read_text()  # the code it was sent
    assert same_files(out, documented_reference)


MY_SYSTEM = "from systems.ltv import *  # the built-in LTV system, under another name\n"


@pytest.mark.script
def test_a_system_of_ones_own_in_the_folder_the_script_runs_from_is_sent_to_the_workers(tmp_path):
    """A SYSTEM module in the folder the script runs from, not in the repository: the workers of a running scheduler
    get it with the repository's modules and write the bytes of one process."""
    from distributed import LocalCluster

    (tmp_path / "my_system.py").write_text(MY_SYSTEM)
    grid = [sys.executable, str(ROOT / GRID[0]), "--system=my_system", "--backend=riccati"]
    subprocess.run([*grid, "--workers=1", f"--out_dir={tmp_path}/one"], cwd=tmp_path, check=True, timeout=TIMEOUT,
                   capture_output=True)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                      worker_dashboard_address="127.0.0.1:0") as cluster:  # every port on the loopback address
        result = subprocess.run([*grid, f"--scheduler={cluster.scheduler_address}", f"--out_dir={tmp_path}/out"],
                                cwd=tmp_path, capture_output=True, text=True, timeout=TIMEOUT)
    assert result.returncode == 0, result.stderr
    assert same_files(tmp_path / "out", tmp_path / "one")


@pytest.mark.script
def test_a_system_the_workers_cannot_import_is_named_in_one_line_before_any_work(tmp_path):
    """A SYSTEM module found on this process's PYTHONPATH, neither the repository's nor in the folder the script runs
    from: the probe task fails on a worker, and the line names the module and the way out."""
    from distributed import LocalCluster

    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "my_system.py").write_text(MY_SYSTEM)
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "lib")}
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                      worker_dashboard_address="127.0.0.1:0") as cluster:  # every port on the loopback address
        result = subprocess.run([sys.executable, str(ROOT / GRID[0]), "--system=my_system", "--backend=riccati",
                                 f"--scheduler={cluster.scheduler_address}", f"--out_dir={tmp_path}/out"],
                                cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("error: SCHEDULER: a probe task failed") and "'my_system'" in lines[0]
    assert "run it from the folder of a module named there, or install that module on the workers" in lines[0]
    assert not (tmp_path / "out").exists()
