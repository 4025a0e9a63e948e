"""Compute as a cost: the Pareto front against a brute-force slow path, k* and k*_1%, the scripts."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import experiment
import mpc
from harness import config, store
from metrics import compute_front as cf

ROOT = Path(__file__).resolve().parents[1]


def brute_front(regret, seconds, diverged):
    """The slow path: horizon i is on the front iff its regret is finite, no episode diverged, and no other
    horizon has both strictly less regret and strictly less time."""
    r = np.where(np.isfinite(regret) & (diverged == 0), regret, np.inf)
    return np.array([np.isfinite(r[i]) and not any(r[j] < r[i] and seconds[j] < seconds[i] for j in range(len(r)))
                     for i in range(len(r))])


def random_case(rng):
    """Random regrets and seconds of up to 30 horizons, with ties in both, infinite, NaN and diverged ones."""
    n = int(rng.integers(1, 30))
    regret = rng.choice(rng.lognormal(0.0, 2.0, 8), n) if rng.random() < 0.5 else rng.lognormal(0.0, 2.0, n)
    seconds = rng.choice(rng.uniform(1e-5, 1e-1, 6), n) if rng.random() < 0.5 else rng.uniform(1e-5, 1e-1, n)
    regret[rng.random(n) < 0.1] = np.inf
    regret[rng.random(n) < 0.1] = np.nan
    diverged = (rng.random(n) < 0.1).astype(int)
    return np.arange(1, n + 1) * 3, regret, seconds, diverged


def test_the_front_is_the_brute_force_one_on_random_data():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        _, regret, seconds, diverged = random_case(rng)
        np.testing.assert_array_equal(cf.front(regret, seconds, diverged), brute_front(regret, seconds, diverged))


def test_k_star_and_the_cheapest_within_one_percent_on_random_data():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        k, regret, seconds, diverged = random_case(rng)
        r = np.where(np.isfinite(regret) & (diverged == 0), regret, np.inf)
        star, within = cf.best(k, regret, seconds, diverged), cf.cheapest_within(k, regret, seconds, 0.01, diverged)
        if not np.isfinite(r).any():
            assert star is None and within is None
            continue
        i, j = int(np.flatnonzero(k == star)[0]), int(np.flatnonzero(k == within)[0])
        on = cf.front(regret, seconds, diverged)
        assert r[i] == r.min() and on[i] and on[j]  # both on the front
        assert seconds[j] <= seconds[i] and r.min() <= r[j] <= r.min() * 1.01  # no costlier, within 1%
        assert not np.any((r <= r.min() * 1.01) & (seconds < seconds[j]))  # and nothing cheaper is within 1%
        assert cf.cheapest_within(k, regret, seconds, 0.0, diverged) in k[(r == r.min())]
        finite = np.isfinite(r)
        assert seconds[int(np.flatnonzero(k == cf.cheapest_within(k, regret, seconds, 1e300, diverged))[0])] == \
            seconds[finite].min()  # any finite regret is within an infinite tolerance: the cheapest


def test_the_named_horizons_of_a_known_case_and_their_ties():
    k = np.array([1, 2, 5, 10, 20])
    regret = np.array([30.0, 2.0, 1.005, 1.0, 1.0])
    seconds = np.array([1.0, 2.0, 3.0, 4.0, 4.0])
    assert cf.best(k, regret, seconds) == 10  # equal regrets and times: the shorter
    assert cf.cheapest_within(k, regret, seconds, 0.01) == 5 and cf.cheapest_within(k, regret, seconds, 0.001) == 10
    np.testing.assert_array_equal(cf.front(regret, seconds), [True, True, True, True, True])
    np.testing.assert_array_equal(cf.front(regret, seconds, [0, 0, 0, 1, 0]), [True, True, True, False, True])
    negative = np.array([-2e-14, 1.0, -1e-14])  # rounding: regrets just below 0, the tolerance of |r*|
    assert cf.cheapest_within([1, 2, 3], negative, [3.0, 1.0, 2.0], 0.01) == 1
    assert cf.cheapest_within([1, 2, 3], negative, [3.0, 1.0, 2.0], 1.0) == 3
    with pytest.raises(ValueError, match="seconds must be finite"):
        cf.front([1.0], [np.nan])
    with pytest.raises(ValueError, match="tolerance"):
        cf.cheapest_within([1], [1.0], [1.0], -0.1)


def test_the_fronts_of_a_table_one_row_per_backend_and_error_level():
    rows = [{"system": "ltv", "backend": b, "noise_type": "disturbance", "noise_strength": e, "horizon": k,
             "regret_mean": (0.05 / k + e) * (1 if b == "riccati" else 1.001), "n_diverged": 0,
             "seconds_per_step": k * (1e-6 if b == "riccati" else 1e-3)}
            for b in ("riccati", "dpp") for e in (0.01, 1.0) for k in (1, 10, 100)]
    fronts = cf.fronts(pd.DataFrame(rows), ("noise_type", "noise_strength"))
    assert len(fronts) == 4 and (fronts["k_star"] == 100).all() and (fronts["front"] == "1 10 100").all()
    assert fronts.set_index(["backend", "noise_strength"]).loc[("dpp", 1.0), "k_star_tol"] == 10  # 1.005 within 1% of 1.0005
    assert fronts.set_index(["backend", "noise_strength"]).loc[("riccati", 0.01), "k_star_tol"] == 100


def test_drawing_the_errors_before_the_clock_gives_the_same_bits():
    """The timed predictions (errors drawn into an array) give the lazily drawn ones' inputs to the bit."""
    import run_compute_front

    s = dict(config.constants(vars(run_compute_front)), NOISE_STRENGTHS=(0.1, 1.0), NOISE_TYPES=("disturbance", "full"), SEEDS=(200, 201),
             EPISODE_LENGTH=30, BACKEND="riccati")
    system = experiment.make_system(s, 30)
    lazy = experiment.predict(s, system, 7, s["SEEDS"])
    drawn = run_compute_front.drawn_now(lazy)
    assert isinstance(drawn.errors, np.ndarray) and not isinstance(lazy.errors, np.ndarray)
    a, b = mpc.run_mpc(system, lazy), mpc.run_mpc(system, drawn)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.x, b.x)


def _refusal(capsys, *args):
    import run_compute_front

    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        run_compute_front.main(list(args))
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1
    return err


@pytest.mark.parametrize("args, named", [
    (["--system=ltv-constrained", "--backends=riccati"], "BACKENDS: BACKEND: 'riccati' cannot solve SYSTEM"),
    (["--backends=riccati,fast"], "BACKENDS: 'fast' is not one of"),
    (["--timing_seeds=3", "--seeds=200,201"], "TIMING_SEEDS: 3 is outside"),
    (["--horizons=0,5"], "HORIZONS: 0 is outside"),
    (["--repeats=0"], "REPEATS: 0 is outside"),
    (["--tolerance=-0.01"], "TOLERANCE: -0.01 is outside"),
    (["--regret_backend=ipopt"], "REGRET_BACKEND: BACKEND: 'ipopt' cannot solve SYSTEM 'ltv'"),
])
def test_bad_settings_are_refused_in_one_line_naming_them(tmp_path, capsys, args, named):
    err = _refusal(capsys, *args, f"--out_dir={tmp_path}/bad")
    assert named in err and not (tmp_path / "bad").exists()


def test_the_bounded_system_times_batched_and_dpp_and_its_regret_is_the_batched_ones(tmp_path):
    import run_compute_front

    s = dict(config.constants(vars(run_compute_front)), SYSTEM="ltv-constrained", U_MAX=0.5, X_MAX=np.inf)
    assert run_compute_front.timed_backends(s) == ("batched", "dpp") and run_compute_front.regret_backend(s) == "batched"
    s = dict(config.constants(vars(run_compute_front)))
    assert run_compute_front.timed_backends(s) == ("riccati", "dpp", "cvxpy")
    assert run_compute_front.regret_backend(s) == "riccati"


@pytest.mark.script
def test_the_script_writes_the_table_and_the_front_and_the_plot_draws_them(tmp_path):
    out = tmp_path / "cf"
    args = ["--episode_length=12", "--horizons=1,3,12", "--seeds=200,201", "--noise_strengths=0.01,1",
            "--backends=riccati,dpp", "--repeats=2", "--timing_seconds=0.5", f"--out_dir={out}"]
    subprocess.run([sys.executable, str(ROOT / "run_compute_front.py"), *args], cwd=ROOT, check=True,
                   capture_output=True, timeout=300)
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 2 * 2 * 3 and list(table.columns[:5]) == ["system", "backend", "noise_type", "noise_strength",
                                                                    "horizon"]
    assert (table["seconds_per_step"] > 0).all() and (table["cpu_seconds_per_step"] > 0).all()
    assert table["timing_runs"].between(1, 2).all()
    assert (table["timing_regret_gap"] < 1e-6).all() and (table["n_seeds"] == 2).all()
    regrets = table.pivot_table(index=["noise_strength", "horizon"], columns="backend", values="regret_mean")
    assert (regrets["riccati"] == regrets["dpp"]).all()  # one regret grid, by REGRET_BACKEND
    best = pd.read_csv(out / "k_star.csv")
    expected = cf.with_cpu(table, ("noise_type", "noise_strength"))
    pd.testing.assert_frame_equal(best, expected, check_dtype=False)
    cpu = cf.fronts(table, ("noise_type", "noise_strength"), seconds="cpu_seconds_per_step")
    assert (best["front_cpu"] == cpu["front"]).all() and (best["k_star"] == cpu["k_star"]).all()
    seconds = cf.load_seconds(out)
    assert set(seconds) == {("ltv", b, k) for b in ("riccati", "dpp") for k in (1, 3, 12)}
    assert seconds[("ltv", "dpp", 12)] == table.query("backend == 'dpp' and horizon == 12")["seconds_per_step"].iloc[0]
    cpu = cf.load_seconds(out, "cpu_seconds_per_step")
    assert cpu[("ltv", "riccati", 3)] == table.query("backend == 'riccati' and horizon == 3")["cpu_seconds_per_step"].iloc[0]
    subprocess.run([sys.executable, str(ROOT / "plot_compute_front.py"), f"--compute_front_dirs={out}",
                    f"--figure_dir={tmp_path}/fig"], cwd=ROOT, check=True, capture_output=True, timeout=300)
    subprocess.run([sys.executable, str(ROOT / "plot_compute_front.py"), f"--compute_front_dirs={out}",
                    "--seconds=cpu_seconds_per_step", f"--figure_dir={tmp_path}/fig"], cwd=ROOT, check=True,
                   capture_output=True, timeout=300)
    assert {"compute_front.png", "compute_front.pdf", "compute_front_cpu.png"} <= {p.name for p in (tmp_path / "fig").iterdir()}
    refused = subprocess.run([sys.executable, str(ROOT / "plot_compute_front.py"), f"--compute_front_dirs={out}",
                              "--seconds=seconds", f"--figure_dir={tmp_path}/fig"], cwd=ROOT, capture_output=True,
                             text=True, timeout=300)
    assert refused.returncode == 2 and refused.stderr.startswith("error: SECONDS: 'seconds' is not one of")


@pytest.mark.script
def test_hedge_with_a_compute_price_reads_the_seconds_and_moves_to_cheaper_horizons(tmp_path):
    out = tmp_path / "cf"
    subprocess.run([sys.executable, str(ROOT / "run_compute_front.py"), "--episode_length=12", "--horizons=1,3,12",
                    "--seeds=200", "--noise_strengths=1.0", "--backends=dpp", "--repeats=1", "--timing_seconds=0.5",
                    f"--out_dir={out}"], cwd=ROOT, check=True, capture_output=True, timeout=300)
    seconds = cf.load_seconds(out)
    run = [sys.executable, str(ROOT / "run_adaptive_horizon.py"), "--system=ltv", "--terminal_cost=myopic",
           "--noise_model=iid", "--noise_strengths=1.0", "--horizons=1,3,12", "--episode_length=12", "--episodes=3",
           "--seeds=200", "--system_seed=100", "--controllers=fixed,hedge", f"--compute_seconds={out}",
           "--compute_backend=dpp"]
    means = {}
    for price in (0.001, 1e6):
        folder = tmp_path / f"hedge_{price}"
        subprocess.run(run + [f"--compute_price={price}", f"--out_dir={folder}"], cwd=ROOT, check=True,
                       capture_output=True, timeout=300)
        row = pd.read_csv(folder / "results.csv").query("controller == 'hedge'").iloc[-1]
        low, high = min(seconds.values()), max(seconds.values())  # (a weight of 1 on one horizon: to round-off)
        assert low * (1 - 1e-12) <= row["hedge_seconds_per_step"] <= high * (1 + 1e-12)
        means[price] = row["hedge_mean_horizon"]
    assert means[1e6] < means[0.001]  # a high price moves the weights to the cheap horizons
    missing = subprocess.run(run[:-2] + ["--compute_price=1", f"--out_dir={tmp_path / 'no'}"], cwd=ROOT,
                             capture_output=True, text=True, timeout=300)
    assert missing.returncode == 2 and "with COMPUTE_PRICE > 0 needs COMPUTE_SECONDS" in missing.stderr
    other = subprocess.run(run[:-1] + ["--compute_backend=cvxpy", "--compute_price=1", f"--out_dir={tmp_path / 'no'}"],
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert other.returncode == 2 and "COMPUTE_SECONDS:" in other.stderr and "backend 'cvxpy'" in other.stderr
    assert not (tmp_path / "no").exists()
    unknown = subprocess.run(run[:-2] + ["--controllers=fixed", "--compute_price=1", f"--out_dir={tmp_path / 'no'}"],
                             cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert unknown.returncode == 2 and "--compute_price: unknown setting" in unknown.stderr  # hedge's own, only with it


def _seconds_folder(folder, seconds):
    """A finished run_compute_front.py folder of the paper's system and the riccati backend: ``seconds``
    (horizon -> seconds per step, at one error level), written with the harness's own functions."""
    folder.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame({"system": "ltv", "backend": "riccati", "horizon": list(seconds),
                          "seconds_per_step": list(seconds.values())})
    store.write_table(table, folder / "results.csv")
    at = store.now()
    store.write_settings(folder, "run_compute_front.py", {"OUT_DIR": str(folder)}, at, at,
                         results={"rows": len(table), "files": {"results.csv": store.file_digest(folder / "results.csv")}},
                         tables={"results.csv": store.table_record({"horizon": tuple(seconds)})})


@pytest.mark.parametrize("bad", [np.nan, -1e-4, 0.0, np.inf])
def test_seconds_per_step_that_are_not_finite_and_positive_are_refused_naming_the_setting_and_file(tmp_path, bad):
    _seconds_folder(tmp_path / "cf", {1: 1e-4, 3: bad})
    with pytest.raises(ValueError, match=rf"^COMPUTE_SECONDS: {re.escape(str(tmp_path / 'cf' / 'results.csv'))} gives "
                                         rf"seconds_per_step {bad} for system 'ltv', backend 'riccati', horizon 3, not a finite number of "
                                         r"seconds > 0; remake it with `python run_compute_front.py .* --fresh=True`$"):
        cf.load_seconds(tmp_path / "cf")


def test_a_hedge_run_priced_by_a_compute_folder_is_stale_once_the_folder_is_remade(tmp_path, capsys, monkeypatch):
    """COMPUTE_SECONDS is an input: results, partial or finished, of a folder whose seconds were remade since are
    refused in one line (exit 2), never reported complete nor resumed with the new seconds."""
    import run_adaptive_horizon

    seconds = tmp_path / "cf"
    _seconds_folder(seconds, {1: 1e-4, 3: 2e-4})
    argv = ["--system=ltv", "--terminal_cost=myopic", "--noise_model=iid", "--noise_strengths=0.5,1.0",
            "--horizons=1,3", "--episode_length=12", "--seeds=200", "--system_seed=100", "--controllers=fixed,hedge",
            "--compute_price=1", f"--compute_seconds={seconds}"]

    def refused(out):
        capsys.readouterr()
        with pytest.raises(SystemExit) as stop:
            run_adaptive_horizon.main([*argv, f"--out_dir={out}"])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and err.count("\n") == 1, err
        return err

    chunk = run_adaptive_horizon.chunk

    def stop_at_the_second(s, *key):
        if key[1] == 1.0:
            raise KeyboardInterrupt
        return chunk(s, *key)

    monkeypatch.setattr(run_adaptive_horizon, "chunk", stop_at_the_second)
    with pytest.raises(SystemExit):
        run_adaptive_horizon.main([*argv, f"--out_dir={tmp_path / 'partial'}"])
    monkeypatch.setattr(run_adaptive_horizon, "chunk", chunk)
    run_adaptive_horizon.main([*argv, f"--out_dir={tmp_path / 'finished'}"])
    _seconds_folder(seconds, {1: 1e-4, 3: 1e-3})  # remade with other seconds
    assert (f"holds partial results made from other inputs (COMPUTE_SECONDS {seconds} changed since)"
            in refused(tmp_path / "partial"))
    assert f"holds results made from other inputs (COMPUTE_SECONDS {seconds} changed since)" in refused(tmp_path / "finished")
