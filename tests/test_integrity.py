"""Results that can never be silently wrong: verified chunks and files, one writer per folder.

The sweep protocol of ``sweeps.Sweep`` on a tiny in-process sweep (damaged chunks, extra
files, row checks), and the run scripts as a user runs them (damaged finished folders, concurrent
writers, bad output folders, failed OPT, colliding chunk names).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from harness import config, lock, store, sweeps

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("a", "b", "c")


def _settings(out, **extra):
    return {"OUT_DIR": str(out), "FRESH": False, "N": 3, **extra}


def _chunk(key):
    """The rows and arrays of chunk ``key``: int and float columns, two rows."""
    i = KEYS.index(key)
    table = pd.DataFrame({"key": [key, key], "row": [2 * i, 2 * i + 1], "value": [0.1 * i, 0.2 * i]})
    return table, {"x": np.full((2, 3), float(i))}


def _partial_sweep(out, keys=KEYS):
    """A sweep of KEYS into ``out`` with the chunks ``keys`` saved and not finished."""
    sweep = sweeps.Sweep("run_x.py", _settings(out), KEYS)
    for key in keys:
        table, arrays = _chunk(key)
        sweep.save(key, table, **arrays)
    sweep.lock.release()
    return sweep


def _finish(out):
    """Resume the sweep in ``out``, computing what is pending; the final table and arrays."""
    with sweeps.Sweep("run_x.py", _settings(out), KEYS) as sweep:
        for key in sweep.pending():
            table, arrays = _chunk(key)
            sweep.save(key, table, **arrays)
        table = sweep.finish()
    return table, np.load(out / "trajectories.npz", allow_pickle=False)


def _expected():
    tables, arrays = zip(*(_chunk(key) for key in KEYS))
    return pd.concat(tables, ignore_index=True), np.concatenate([a["x"] for a in arrays])


def _truncate_half(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _five_lines(path):
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:2]))


DAMAGES = {
    "csv truncated to half": ("b.csv", _truncate_half),
    "csv cut to its first lines": ("b.csv", _five_lines),
    "csv replaced by other columns": ("b.csv", lambda p: p.write_text("hello,world\n1,2\n")),
    "csv emptied": ("b.csv", lambda p: p.write_bytes(b"")),
    "npz garbage": ("b.npz", lambda p: p.write_bytes(b"PK\x03\x04 not a zip")),
    "npz deleted": ("b.npz", lambda p: p.unlink()),
    "manifest garbage": ("b.json", lambda p: p.write_text("{{{")),
    "manifest of other settings": ("b.json", lambda p: p.write_text(
        json.dumps({**json.loads(p.read_text()), "settings_digest": "0" * 64}))),
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_chunk_is_named_and_recomputed(tmp_path, capsys, damage):
    _partial_sweep(tmp_path)
    name, spoil = DAMAGES[damage]
    spoil(tmp_path / "chunks" / name)
    sweep = sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS)
    assert sweep.pending() == ["b"]
    sweep.lock.release()
    assert "recomputing chunk b" in capsys.readouterr().err
    table, arrays = _finish(tmp_path)
    expected_table, expected_x = _expected()
    pd.testing.assert_frame_equal(table, expected_table)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "results.csv"), expected_table)  # ints stay ints
    np.testing.assert_array_equal(arrays["x"], expected_x)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv", "settings.json", "trajectories.npz"]


def test_a_chunk_without_manifest_is_recomputed_silently(tmp_path, capsys):
    _partial_sweep(tmp_path)
    (tmp_path / "chunks/c.json").unlink()  # killed between writing the chunk's files and its manifest
    sweep = sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS)
    assert sweep.pending() == ["c"] and not (tmp_path / "chunks/c.csv").exists()
    sweep.lock.release()
    assert "recomputing" not in capsys.readouterr().err


def test_finished_files_record_their_checksums_and_rows(tmp_path):
    _partial_sweep(tmp_path)
    _finish(tmp_path)
    results = store.read_settings(tmp_path)["results"]
    assert results["rows"] == 6
    assert results["files"] == {name: store.file_digest(tmp_path / name)
                                for name in ("results.csv", "trajectories.npz")}
    again = sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS)
    assert again.complete and again.pending() == []
    again.lock.release()


def test_a_chunk_whose_arrays_have_other_rows_is_refused(tmp_path):
    with sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS) as sweep:
        table, _ = _chunk("a")
        with pytest.raises(ValueError, match=r"chunk a: arrays \{'x': 3\} do not have the table's 2 rows"):
            sweep.save("a", table, x=np.zeros((3, 1)))


def test_fresh_removes_only_the_files_the_script_writes(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints/step_000010.pt").write_bytes(b"weights")
    (tmp_path / "checkpoints/notes.txt").write_text("mine")
    (tmp_path / "results.csv").write_text("a\n1\n")
    settings = _settings(tmp_path, FRESH=True)
    sweep = sweeps.Sweep("run_x.py", settings, KEYS, extra=("checkpoints/step_*.pt",))
    sweep.lock.release()
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["notes.txt"]
    assert not (tmp_path / "results.csv").exists()


def test_the_checksums_cover_the_scripts_own_files(tmp_path):
    with sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS, extra=("training.csv",)) as sweep:
        (tmp_path / "training.csv").write_text("step\n0\n")
        for key in KEYS:
            table, arrays = _chunk(key)
            sweep.save(key, table, **arrays)
        sweep.finish()
    (tmp_path / "training.csv").write_text("step\n1\n")
    with pytest.raises(config.ConfigError, match="training.csv does not match its recorded checksum"):
        sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS, extra=("training.csv",))


def test_one_lock_per_folder_names_its_holder(tmp_path):
    with lock.FolderLock(tmp_path, "run_x.py").acquire():
        with pytest.raises(config.ConfigError, match=rf"is in use by PID {os.getpid()} since .*run_x.py"):
            lock.FolderLock(tmp_path, "run_y.py").acquire()
        with pytest.raises(config.ConfigError, match="in use by PID"):
            sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS)
    assert list(tmp_path.iterdir()) == []  # released: the lock file is gone
    lock.FolderLock(tmp_path, "run_y.py").acquire().release()


@pytest.mark.script
def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from harness import lock; lock.FolderLock(sys.argv[1], 'run_x.py').acquire(); "
        "print('locked', flush=True); time.sleep(60)"), str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "locked\n"
    with pytest.raises(config.ConfigError, match=f"in use by PID {holder.pid}"):
        lock.FolderLock(tmp_path, "run_y.py").acquire()
    holder.kill()
    holder.wait()
    lock.FolderLock(tmp_path, "run_y.py").acquire().release()
    assert f"taking over the lock of PID {holder.pid}" in capsys.readouterr().err


# --- the run scripts, as a user runs them ------------------------------------------------------

GRID = ["run_ltv_with_param_noise.py", "--noise_strengths=0.1", "--horizons=3,4", "--seeds=200,201",
        "--episode_length=10"]
SLOW = ["run_ltv_with_param_noise.py", "--backend=cvxpy", "--noise_types=disturbance", "--noise_strengths=0.1",
        "--horizons=2,3,4,5,6,7,8,9,10", "--seeds=200", "--episode_length=15"]  # slow enough for a second process to start


def run(script, *args, check=True, env=None):
    return subprocess.run([sys.executable, str(ROOT / script), *args], cwd=ROOT, capture_output=True,
                          text=True, check=check, timeout=300, env=env)


def _one_line_error(result, *fragments):
    """An exit with status 2 and one line on stderr holding every fragment."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    run(*GRID, f"--out_dir={out}")
    return out


def _copy(folder, to):
    to.mkdir()
    for path in folder.iterdir():
        (to / path.name).write_bytes(path.read_bytes())
    return to


@pytest.mark.parametrize("damage, named", [
    (lambda out: _truncate_half(out / "results.csv"), "results.csv does not match its recorded checksum"),
    (lambda out: (out / "results.csv").unlink(), "results.csv is missing"),
    (lambda out: (out / "trajectories.npz").unlink(), "trajectories.npz is missing"),
    (lambda out: (out / "trajectories.npz").write_bytes(b"garbage"), "trajectories.npz does not match"),
])
@pytest.mark.script
def test_a_damaged_finished_folder_is_refused_until_fresh(reference, tmp_path, damage, named):
    out = _copy(reference, tmp_path / "out")
    damage(out)
    _one_line_error(run(*GRID, f"--out_dir={out}", check=False), named, "--fresh=True")
    run(*GRID, f"--out_dir={out}", "--fresh=True")
    for name in ("results.csv", "trajectories.npz"):
        assert (out / name).read_bytes() == (reference / name).read_bytes()


@pytest.mark.parametrize("name, text", [("settings.json", "garbage"), ("settings.json", ""),
                                        ("chunks/sweep.json", "[1, 2"), ("chunks/sweep.json", "[1, 2]")])
@pytest.mark.script
def test_unreadable_records_are_named(reference, tmp_path, name, text):
    out = _copy(reference, tmp_path / "out")
    if name.startswith("chunks"):
        (out / "settings.json").unlink()
        (out / "chunks").mkdir()
    (out / name).write_text(text)
    _one_line_error(run(*GRID, f"--out_dir={out}", check=False), f"{out / name} is unreadable", "--fresh=True")


def _start(args, out):
    """Start a slow sweep into ``out`` and wait until its first chunk is saved."""
    process = subprocess.Popen([sys.executable, str(ROOT / args[0]), *args[1:], f"--out_dir={out}"], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not [p for p in (out / "chunks").glob("*.json") if p.name != "sweep.json"]:
        assert process.poll() is None and time.monotonic() < deadline, "the sweep ended before its first chunk"
        time.sleep(0.01)
    return process


@pytest.mark.parametrize("other", [[], ["--seeds=201"], ["--fresh=True"]])
@pytest.mark.script
def test_a_second_writer_is_refused_and_the_first_finishes(tmp_path, other):
    first = _start(SLOW, tmp_path / "out")
    second = run(*SLOW, f"--out_dir={tmp_path / 'out'}", *other, check=False)
    _one_line_error(second, f"is in use by PID {first.pid} since", "run_ltv_with_param_noise.py")
    _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    reference = run(*SLOW, f"--out_dir={tmp_path / 'reference'}")
    assert "cvxpy solves" in reference.stderr
    assert (tmp_path / "out/results.csv").read_bytes() == (tmp_path / "reference/results.csv").read_bytes()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["results.csv", "settings.json", "trajectories.npz"]


@pytest.mark.script
def test_a_run_killed_mid_sweep_leaves_a_lock_that_is_taken_over(tmp_path):
    first = _start(SLOW, tmp_path / "out")
    first.kill()
    first.communicate()
    next((tmp_path / "out/chunks").glob("*.csv")).write_text("hello,world\n")  # and a chunk is damaged
    rerun = run(*SLOW, f"--out_dir={tmp_path / 'out'}")
    assert f"taking over the lock of PID {first.pid}" in rerun.stderr and "recomputing chunk" in rerun.stderr
    run(*SLOW, f"--out_dir={tmp_path / 'reference'}")
    assert (tmp_path / "out/results.csv").read_bytes() == (tmp_path / "reference/results.csv").read_bytes()


@pytest.mark.parametrize("out_dir, fragments", [
    ("", ["OUT_DIR: a folder name is empty"]),
    ("{tmp}/file", ["OUT_DIR {tmp}/file is a file, not a folder"]),
    ("{tmp}/file/sub", ["OUT_DIR {tmp}/file/sub cannot be created (Not a directory)"]),
])
@pytest.mark.script
def test_bad_output_folders_are_refused_in_one_line(tmp_path, out_dir, fragments):
    (tmp_path / "file").write_text("not a folder")
    result = run(*GRID, f"--out_dir={out_dir.format(tmp=tmp_path)}", check=False)
    _one_line_error(result, *(f.format(tmp=tmp_path) for f in fragments))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"] and not (ROOT / "results.csv").exists()


@pytest.mark.script
def test_a_read_only_output_folder_is_refused_in_one_line(tmp_path):
    readonly = tmp_path / "ro"
    readonly.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro", "tmpfs", str(readonly)], capture_output=True).returncode:
        pytest.skip("mounting a read-only file system needs root")
    try:
        _one_line_error(run(*GRID, f"--out_dir={readonly}/x", check=False),
                        f"OUT_DIR {readonly}/x cannot be created (Read-only file system)")
    finally:
        subprocess.run(["umount", str(readonly)], check=True)


@pytest.mark.script
def test_a_home_folder_is_expanded(tmp_path):
    result = run(*GRID, "--out_dir=~/results", env={**os.environ, "HOME": str(tmp_path)})
    assert "OUT_DIR = '~/results'" in result.stdout
    assert (tmp_path / "results/results.csv").is_file() and not (ROOT / "~").exists()


@pytest.mark.parametrize("args", [
    ["--system=ltv-constrained", "--backend=dpp", "--x_max=1e-6"],
    ["--system=ltv-constrained", "--backend=batched", "--x_max=1e-6"],
    ["--system=nonlinear", "--backend=ipopt", "--gamma=1e300"],  # IPOPT's OPT stops: the search direction vanishes
])
@pytest.mark.script
def test_a_failed_opt_is_flagged_and_counted(tmp_path, args):
    result = run("run_ltv_with_param_noise.py", *args, "--noise_types=disturbance", "--noise_strengths=0.1",
                 "--horizons=3", "--seeds=200,201",
                 "--episode_length=10", f"--out_dir={tmp_path}")
    table = pd.read_csv(tmp_path / "results.csv")
    assert table["opt_failed"].all() and table["regret"].isna().all()
    failed, diverged = int(table["failed_solves"].sum()), int(table["diverged"].sum())
    assert failed > 0
    assert (f"2 episodes, {diverged} diverged, 2 with failed OPT (regret undefined), {failed} failed solves in 2 "
            "episodes" in result.stdout)


@pytest.mark.script
def test_ratios_that_print_alike_get_their_own_chunks(tmp_path):
    run("run_ltv_dynamic_regret_curve_analysis.py", "--horizon_ratios=0.5,0.50000001", "--episode_lengths=20",
        "--noise_types=disturbance", "--noise_strengths=0.1", f"--out_dir={tmp_path}")
    table = pd.read_csv(tmp_path / "results.csv")
    assert table["horizon_ratio"].tolist() == [0.5, 0.50000001]


@pytest.mark.script
def test_the_lock_serialises_the_perturbation_analysis(tmp_path):
    with lock.FolderLock(tmp_path, "run_x.py").acquire():
        result = run("run_perturbation_analysis.py", f"--out_dir={tmp_path}", check=False)
    _one_line_error(result, f"is in use by PID {os.getpid()}")


def test_a_chunk_copied_over_another_is_recomputed(tmp_path, capsys):
    """The files of chunk a copied onto b's names: b is refused as a copy and computed again."""
    _partial_sweep(tmp_path)
    for suffix in (".csv", ".npz", ".json"):
        (tmp_path / "chunks" / f"b{suffix}").write_bytes((tmp_path / "chunks" / f"a{suffix}").read_bytes())
    table, arrays = _finish(tmp_path)
    assert "is the manifest of chunk 'a', not of 'b' (a copy): recomputing chunk b" in capsys.readouterr().err
    expected_table, expected_x = _expected()
    pd.testing.assert_frame_equal(table, expected_table)
    assert np.array_equal(arrays["x"], expected_x)


def test_an_assembled_table_off_its_grid_is_not_finished(tmp_path):
    """A table whose rows are not its grid's, each once, is never recorded as finished."""
    grid = {"results.csv": store.table_record({"row": range(6)})}
    with sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS, tables=grid) as sweep:
        for key in KEYS:
            table, arrays = _chunk("a" if key == "c" else key)  # chunk c computed with a's rows
            sweep.save(key, table, **arrays)
        with pytest.raises(RuntimeError, match=r"the assembled results.csv has 6 rows, .* \(2 missing\); its chunks"):
            sweep.finish()
    assert not (tmp_path / "settings.json").exists() and (tmp_path / "chunks/c.json").exists()


def test_a_symbolic_link_in_place_of_the_lock_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "elsewhere.txt"
    target.write_text("a file outside the folder\n")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / lock.LOCK_NAME).symlink_to(target)
    with pytest.raises(config.ConfigError, match="sweep.lock is a symbolic link"):
        lock.FolderLock(tmp_path / "out", "run_x.py").acquire()
    assert target.read_text() == "a file outside the folder\n"


@pytest.mark.parametrize("record, why", [
    ({"script": "run_x.py", "settings": {}, "results": None}, "results is NoneType, not dict"),
    ({"script": "run_x.py", "settings": {}, "results": {"files": "x"}}, "results.files is str, not dict"),
    ({"script": "run_x.py", "settings": [1]}, "settings is list, not dict"),
    ({"script": "run_x.py", "settings": {}, "tables": {"results.csv": []}}, "the record of results.csv is list"),
])
def test_a_record_of_valid_json_with_wrong_inner_types_is_named(tmp_path, capsys, record, why):
    """Neither a sweep nor a reader fails on a settings.json of the wrong shape: one line each."""
    (tmp_path / "results.csv").write_text("key\na\n")
    (tmp_path / "settings.json").write_text(json.dumps(record))
    with pytest.raises(config.ConfigError, match=f"settings.json is unreadable .*{why}"):
        sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS)
    with pytest.raises(SystemExit) as stop:
        store.read_table(tmp_path / "results.csv", ["key"], "run_x.py")
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "settings.json is not a settings record" in err and err.count("\n") == 1, err


def test_a_file_in_place_of_the_chunks_folder_is_refused(tmp_path):
    (tmp_path / "chunks").write_text("not a folder\n")
    with pytest.raises(config.ConfigError, match="chunks is a file, not the folder of a sweep's chunks"):
        sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS)


def test_a_full_disk_ends_the_sweep_in_one_line_and_it_resumes(tmp_path, capsys, monkeypatch):
    """ENOSPC while saving a chunk: one line, exit 2, the saved chunks kept; the rerun finishes."""
    real = store.write_table

    def full(table, path):
        if Path(path).name == "b.csv":
            raise OSError(28, "No space left on device", str(path))
        real(table, path)

    monkeypatch.setattr(sweeps, "write_table", full)
    with pytest.raises(SystemExit) as stop:
        with sweeps.Sweep("run_x.py", _settings(tmp_path), KEYS) as sweep:
            for key in sweep.pending():
                sweep.save(key, *_chunk(key)[:1], **_chunk(key)[1])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.startswith(f"error: OUT_DIR {tmp_path} is full (No space left on device")
    assert "1 of 3 chunks are saved" in err and err.count("\n") == 1
    monkeypatch.setattr(sweeps, "write_table", real)
    table, arrays = _finish(tmp_path)
    pd.testing.assert_frame_equal(table, _expected()[0])


@pytest.mark.script
def test_an_episode_cheaper_than_opt_flags_opt_as_suspect(tmp_path):
    """GAMMA = -1e6 makes the nonlinear program nonconvex: IPOPT's OPT is a local optimum that the
    online episodes beat by 1e12. Each such row is flagged and counted, not reported as a regret."""
    result = run("run_ltv_with_param_noise.py", "--system=nonlinear", "--backend=batched", "--gamma=-1e6",
                 "--noise_types=disturbance", "--noise_strengths=0.1", "--horizons=10,20", "--seeds=200",
                 "--episode_length=20", "--workers=1", f"--out_dir={tmp_path}")
    table = pd.read_csv(tmp_path / "results.csv")
    suspect = table["opt_suspect"]
    assert suspect.dtype == bool and suspect.any() and not table["opt_failed"].any()
    assert (table.loc[suspect, "regret"] < -1e-6 * (1 + table.loc[suspect, "opt_cost"].abs())).all()
    assert f"{int(suspect.sum())} cheaper than OPT (OPT suspect: not the optimum)" in result.stdout


def test_the_closing_line_counts_every_flag(tmp_path):
    sweep = _partial_sweep(tmp_path, keys=())
    table = pd.DataFrame({"diverged": [True, False, False], "opt_failed": [False] * 3,
                          "opt_suspect": [False, True, True], "failed_solves": [0, 0, 2]})
    line = sweeps.summary(sweep, table, store.now())
    assert line.startswith("3 episodes, 1 diverged, 2 cheaper than OPT (OPT suspect: not the optimum), "
                           "2 failed solves in 1 episodes (flagged in results.csv)")


# The fault injector: a sitecustomize.py that counts the file operations of a run (every write-mode
# open, rename, unlink and folder removal) and, with FAULT_AT=n, kills the process with SIGKILL
# just before the n-th, as a power cut would. With FAULT_COUNT=<file> it writes the count at exit.
INJECTOR = '''
import atexit, builtins, os, shutil, signal
_at, _count, _done = int(os.environ.get("FAULT_AT", "0")), os.environ.get("FAULT_COUNT"), [0]
def _before():
    _done[0] += 1
    if _done[0] == _at:
        os.kill(os.getpid(), signal.SIGKILL)
def _wrap(function, writes=lambda *a, **k: True):
    def wrapped(*args, **kwargs):
        if writes(*args, **kwargs):
            _before()
        return function(*args, **kwargs)
    return wrapped
def _writes(file, mode="r", *args, **kwargs):
    return isinstance(file, (str, os.PathLike)) and "/out/" in os.fspath(file) and any(c in mode for c in "wax+")
builtins.open = _wrap(builtins.open, _writes)
os.replace, os.unlink, shutil.rmtree = _wrap(os.replace), _wrap(os.unlink), _wrap(shutil.rmtree)
if _count:
    atexit.register(lambda: open(_count + ".txt", "x").write(str(_done[0])))
'''
FAULT_GRID = ["run_ltv_with_param_noise.py", "--noise_types=disturbance", "--noise_strengths=0.1", "--horizons=3,4,5",
              "--seeds=200", "--episode_length=10", "--workers=1"]


@pytest.mark.script
def test_a_run_killed_before_any_file_operation_resumes_to_the_same_bytes(tmp_path):
    """Every kill point of a small sweep: killed there, rerun, the files of an uninterrupted run."""
    (tmp_path / "sitecustomize.py").write_text(INJECTOR)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    run(*FAULT_GRID, f"--out_dir={tmp_path}/ref/out", env={**env, "FAULT_COUNT": str(tmp_path / "count")})
    points = int((tmp_path / "count.txt").read_text())
    assert points >= 20  # lock, sweep.json, three chunks of three files, the final files, the clean-up
    for n in range(1, points + 1):
        out = tmp_path / f"kill_{n:03d}" / "out"
        killed = run(*FAULT_GRID, f"--out_dir={out}", env={**env, "FAULT_AT": str(n)}, check=False)
        assert killed.returncode == -signal.SIGKILL, (n, killed.stderr)
        resumed = run(*FAULT_GRID, f"--out_dir={out}", env=env, check=False)
        assert resumed.returncode == 0 and "Traceback" not in resumed.stderr, (n, resumed.stderr)
        for name in ("results.csv", "trajectories.npz"):
            assert (out / name).read_bytes() == (tmp_path / "ref/out" / name).read_bytes(), (n, name)
        assert not (out / "chunks").exists() and not (out / lock.LOCK_NAME).exists()


@pytest.mark.script
@pytest.mark.parametrize("script, args", [(FAULT_GRID[0], FAULT_GRID[1:]), ("plot_best_horizon.py", [])])
def test_ctrl_c_at_any_moment_ends_a_script_in_one_line(tmp_path, script, args):
    """SIGINT from the first import to the last line: exit 130 (or done), never a traceback; the
    sweep then resumes to the bytes of an uninterrupted run."""
    out = [f"--out_dir={tmp_path}/out"] if script.startswith("run_") else [f"--best_horizon_dir={tmp_path}/none",
                                                                          f"--figure_dir={tmp_path}/fig"]
    # The clock starts when the interpreter has started (a sitecustomize leaves a mark just before
    # the script's first line): an interrupt during Python's own start-up is Python's, not the script's.
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "sitecustomize.py").write_text("import os\nopen(os.environ['STARTED'], 'w').close()\n")
    for delay in (0.05, 0.15, 0.3, 0.5, 0.8, 1.2, 1.8):
        started = tmp_path / f"started_{delay}"
        env = {**os.environ, "PYTHONPATH": str(tmp_path / "site"), "STARTED": str(started)}
        process = subprocess.Popen([sys.executable, str(ROOT / script), *args, *out], cwd=ROOT, text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        deadline = time.monotonic() + 60
        while not started.exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(delay)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
        assert "Traceback" not in stderr, (delay, stderr)
        # done (0, or 2 for the plot without data), or signalled while the interpreter shuts down (-2)
        assert process.returncode == 130 or (delay > 0.3 and process.returncode in (0, 2, -signal.SIGINT)), stderr
        if process.returncode == 130:  # during the imports, the checks, the sweep or the closing lines
            assert stderr.strip().count("\n") == 0 and "interrupted" in stderr, (delay, stderr)
    if script.startswith("run_"):
        run(script, *args, *out)
        run(script, *args, f"--out_dir={tmp_path}/ref")
        for name in ("results.csv", "trajectories.npz"):
            assert (tmp_path / "out" / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()
