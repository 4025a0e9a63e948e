"""Sizes that cannot fit are refused before any file is written; long runs say how long (issue 25, case 3).

``harness.budget`` on a fake machine (its memory given), the estimates of ``mpc`` and the scripts, and
every run script as a user runs it (``main(argv)`` in this process): a size beyond the machine's
memory is one line naming the setting, exit status 2, no traceback and no file, so the corrected
command then runs without ``--fresh``; a size beyond the upper bound of its setting likewise; a
feasible run estimated above an hour is a warning with the estimate. Nothing long is run.
"""

import io
import os

import pytest

import controllers
from controllers import adaptive_varying
import experiment
import mpc
import run_adaptive_horizon
import run_assumption_check
import run_best_horizon
import run_ltv_dynamic_regret_curve_analysis
import run_ltv_ground_truth_parameters
import run_ltv_with_param_noise
import run_perturbation_analysis
import run_regret_vs_system
from harness import budget, config, sweeps

GIB = 2 ** 30


def _linear(s):
    """A fake estimate: 100 bytes per step per seed, a second per step."""
    return 100.0 * s["T"] * len(s["SEEDS"]), float(s["T"])


SIZES = [budget.Size("T", "steps"), budget.Size("SEEDS", "seeds", count=True)]


@pytest.fixture(autouse=True)
def nothing_else_runs(monkeypatch):
    """The machine's free memory read as unknown: the warnings depend on the estimate alone."""
    monkeypatch.setattr(budget, "available_memory", lambda: None)


def test_above_the_memory_is_refused_naming_the_setting_and_what_fits():
    with pytest.raises(config.ConfigError) as refused:
        budget.check({"T": 1000, "SEEDS": (1,)}, _linear, SIZES, memory=10_000)
    assert str(refused.value) == ("T: 1,000 steps need about 0 MiB of memory (estimated), this machine has 0 MiB; "
                                  "at most about 100 fit")


def test_a_count_setting_is_lowered_by_keeping_its_first_entries():
    s = {"T": 10, "SEEDS": tuple(range(50))}
    assert budget.largest_fitting(s, _linear, SIZES[1], memory=10_000) == 10
    with pytest.raises(config.ConfigError, match=r"^SEEDS: 50 seeds need .* at most about 10 fit \(or lower T\)$"):
        budget.check(s, _linear, SIZES, memory=10_000, defaults={"T": 10, "SEEDS": (0,)})


def test_the_setting_raised_above_its_default_is_named_first():
    s = {"T": 100, "SEEDS": tuple(range(1000))}
    with pytest.raises(config.ConfigError, match="^SEEDS: 1,000 seeds"):
        budget.check(s, _linear, SIZES, memory=100_000, defaults={"T": 100, "SEEDS": (0,)})
    with pytest.raises(config.ConfigError, match="^T: 100 steps"):
        budget.check(s, _linear, SIZES, memory=100_000)  # no defaults: the order given


def test_a_size_that_fits_nowhere_says_so():
    with pytest.raises(config.ConfigError, match="even 1 does not fit"):
        budget.check({"T": 5, "SEEDS": (1,)}, lambda s: (1e12, 1.0), SIZES, memory=10)


@pytest.mark.parametrize("seconds, line", [(10.0, ""), (600.0, "estimate: about 10 min and 1 GiB of memory"),
                                           (7200.0, "warning: this run will take about 2.0 h and 1 GiB")])
def test_time_only_warns_above_an_hour_and_notes_above_a_minute(seconds, line):
    stream = io.StringIO()
    budget.check({"T": 1}, lambda s: (GIB, seconds), SIZES[:1], memory=2 * GIB, stream=stream)
    text = stream.getvalue()
    assert text.startswith(line) and text.count("\n") == (1 if line else 0)


def test_a_run_beyond_the_free_memory_but_within_the_machine_warns(monkeypatch):
    monkeypatch.setattr(budget, "available_memory", lambda: GIB)
    stream = io.StringIO()
    budget.check({"T": 1}, lambda s: (2 * GIB, 1.0), SIZES[:1], memory=4 * GIB, stream=stream)
    assert stream.getvalue().startswith("warning: this run needs about 1 s and 2 GiB") and "free now" in stream.getvalue()


def test_the_machine_memory_is_its_physical_memory_or_less():
    physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert 0 < budget.machine_memory() <= physical


def test_riccati_errors_are_held_a_block_at_a_time():
    """The drawn errors of a chunk are bounded by the block, not by T k: a thousand times T, the same errors term."""
    def errors_term(T):
        return mpc.run_estimate(1, 1, T, 100, 26, 26)[0] - (mpc.BLOCK_EPISODE_BYTES + mpc.EPISODE_STEP_BYTES) * T
    small, large = errors_term(10**6), errors_term(10**9)
    assert large - small < mpc.DRAWN_COPIES * 8 * 100 * 26 * 10**6 * 1e-3
    assert mpc.run_estimate(1, 1, 100, 10, 26, 26, "dpp")[0] > mpc.run_estimate(1, 1, 100, 10, 26, 26)[0]


def _settings(module, **values):
    return {**config.constants(vars(module)), **values}


def test_the_grid_estimate_grows_with_the_episodes_and_is_within_the_measured_peaks():
    """At T = 2e4 and 1e5 (k = 10, 40 episodes) the grid peaked at 0.79 and 3.57 GB here (/usr/bin/time -v)."""
    s = _settings(run_ltv_with_param_noise, EPISODE_LENGTH=20_000, HORIZONS=(10,), NOISE_TYPES=("disturbance",))
    width = run_ltv_with_param_noise.experiment.error_width(s, s["SEEDS"])
    for T, measured in ((20_000, 0.79e9), (100_000, 3.57e9)):
        nbytes, _ = run_ltv_with_param_noise.estimate(dict(s, EPISODE_LENGTH=T), width)
        assert measured / 2 < nbytes < 2 * measured


def _refused(capsys, module, argv, named):
    """``main(argv)``: exit 2, one line naming ``named``, nothing written."""
    with pytest.raises(SystemExit) as stop:
        module.main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.startswith(f"error: {named}: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


HUGE = "1000000000"
CASES = {  # the commands of issue 25, case 3
    "grid": (run_ltv_with_param_noise, [f"--episode_length={HUGE}"], "EPISODE_LENGTH", "steps need about"),
    "curve": (run_ltv_dynamic_regret_curve_analysis, [f"--episode_lengths={HUGE}"], "EPISODE_LENGTHS", "need about"),
    "adaptive": (run_adaptive_horizon, [f"--episode_length={HUGE}"], "EPISODE_LENGTH", "need about"),
    "adaptive episodes": (run_adaptive_horizon, [f"--episodes={HUGE}"], "EPISODES", "episodes need about"),
    "assumptions": (run_assumption_check, [f"--episode_lengths={HUGE}"], "EPISODE_LENGTHS", "need about"),
    "best horizon": (run_best_horizon, [f"--episode_lengths={HUGE}"], "EPISODE_LENGTHS", "need about"),
    "offline": (run_ltv_ground_truth_parameters, [f"--episode_length={HUGE}"], "EPISODE_LENGTH", "need about"),
    "perturbation": (run_perturbation_analysis, [f"--episode_length={HUGE}"], "EPISODE_LENGTH", "need about"),
    "regret vs system": (run_regret_vs_system, [f"--episode_length={HUGE}"], "EPISODE_LENGTH", "need about"),
    "grid seeds": (run_ltv_with_param_noise, ["--seeds=0..2000000"], "--seeds", "the range 0..2000000 has more than"),
    "episode length bound": (run_ltv_with_param_noise, ["--episode_length=10000000000"], "EPISODE_LENGTH",
                             "outside the allowed range"),
}


@pytest.mark.parametrize("case", CASES)
def test_a_size_that_cannot_fit_is_refused_in_one_line_before_any_file(tmp_path, capsys, case):
    module, argv, named, fragment = CASES[case]
    out = tmp_path / "out"
    err = _refused(capsys, module, argv + [f"--out_dir={out}"], named)
    assert fragment in err
    assert not out.exists()


def test_the_network_refuses_a_width_beyond_its_bound_and_beyond_the_memory(tmp_path, capsys):
    import run_ltv_with_nn_predictions  # imports torch: here only

    out = tmp_path / "out"
    err = _refused(capsys, run_ltv_with_nn_predictions, [f"--hidden={HUGE}", f"--out_dir={out}"], "HIDDEN")
    assert "outside the allowed range [1, 100000]" in err
    err = _refused(capsys, run_ltv_with_nn_predictions, ["--hidden=100000", f"--out_dir={out}"], "HIDDEN")
    assert "units need about" in err and "at most about" in err
    assert not out.exists() and not (out / "checkpoints").exists()


def test_after_a_refusal_the_corrected_command_runs_without_fresh(tmp_path, capsys):
    out = tmp_path / "out"
    small = ["--noise_types=disturbance", "--noise_strengths=0.1", "--horizons=5", "--seeds=200", "--workers=1",
             f"--out_dir={out}"]
    _refused(capsys, run_ltv_with_param_noise, small + [f"--episode_length={HUGE}"], "EPISODE_LENGTH")
    run_ltv_with_param_noise.main(small + ["--episode_length=10"])
    captured = capsys.readouterr()
    assert "1 episodes, 0 diverged" in captured.out and "error" not in captured.err
    assert (out / "results.csv").is_file()


def test_a_long_feasible_run_starts_with_a_warning_and_its_estimate(tmp_path, capsys, monkeypatch):
    """T = 10^7, three horizons: estimated above an hour. The run is stopped as its sweep opens."""
    monkeypatch.setattr(budget, "machine_memory", lambda: 64 * GIB)

    def stop(*args, **kwargs):
        raise SystemExit(99)

    monkeypatch.setattr(sweeps, "open_sweep", stop)
    with pytest.raises(SystemExit) as stopped:
        run_ltv_with_param_noise.main(["--episode_length=10000000", "--horizons=10,20,30", "--seeds=200",
                                       "--noise_strengths=0.1", "--noise_types=disturbance", "--workers=1",
                                       f"--out_dir={tmp_path / 'out'}"])
    err = capsys.readouterr().err
    assert stopped.value.code == 99
    assert err.startswith("warning: this run will take about ") and err.count("\n") == 1
    assert "GiB of memory (estimated from measured rates)" in err


@pytest.mark.parametrize("argv", [
    ["--system=ltv", "--terminal_cost=myopic", "--noise_model=iid", "--noise_strengths=0.1", "--horizons=1,3,5",
     "--episode_length=30", "--seeds=200,201", "--controllers=fixed,best-fixed,averaged,corrected"],
    ["--system=ltv", "--terminal_cost=myopic", "--noise_model=iid", "--noise_strengths=0.1", "--horizons=1,3,5",
     "--episode_length=300", "--seeds=200", "--cost_period=50", "--controllers=fixed,corrected"],
    ["--noise_strengths=0.025", "--horizons=0,1,2", "--episode_length=500", "--seeds=0,1",
     "--controllers=fixed,gaps,least-squares"]])
def test_the_adaptive_estimate_counts_the_traces_a_chunk_keeps(argv, tmp_path):
    """The traces term of ``run_adaptive_horizon.chunk_costs`` against the arrays one chunk returns: the plant keeps
    trusts of every lookahead, a time-varying system its time, horizon and periods' costs (the paper's adaptive study,
    20 seeds, was refused at 32.7 GiB for traces it does not keep, and runs in 0.2 GiB a seed pair)."""
    s = config.configure(vars(run_adaptive_horizon), argv + [f"--out_dir={tmp_path}"], lambda s: None,
                         run_adaptive_horizon.experiment.system_defaults, run_adaptive_horizon.experiment.plug_in_parameters)
    kind = run_adaptive_horizon.kind(s)
    width = run_adaptive_horizon.experiment.error_width(run_adaptive_horizon.system_settings(s), s["SEEDS"]) \
        if kind == "windows" else None
    chunks, _, _, _, traces = run_adaptive_horizon.chunk_costs(s, width)
    _, arrays = run_adaptive_horizon.chunk(s, "disturbance", s["NOISE_STRENGTHS"][0])
    kept = sum(a.nbytes for a in arrays.values())
    assert kept <= traces / chunks <= 1.5 * kept


@pytest.mark.parametrize("argv", [
    ["--noise_types=disturbance"],  # the default controllers: every one that runs on the paper's system
    ["--noise_types=full", "--controllers=fixed,best-fixed,baps,averaged,corrected,hedge", "--episodes=2"]])
def test_the_adaptive_estimate_counts_the_dares_of_the_dare_terminal_cost(argv, tmp_path, monkeypatch):
    """``run_adaptive_horizon.dare_solves`` against the DAREs one chunk solves on the paper's system, with errors in w
    alone (one DARE per step and run) and in all data (one per step, run and seed): most of a chunk's time there."""
    from scipy import linalg

    solved = []
    dare = linalg.solve_discrete_are
    monkeypatch.setattr(linalg, "solve_discrete_are", lambda *args: solved.append(1) or dare(*args))
    for module, memo in ((adaptive_varying, "_LOOPS"), (adaptive_varying, "_LAST"), (experiment, "_SOLVED")):
        monkeypatch.setattr(module, memo, {})  # made afresh, as in a new process
    s = config.configure(vars(run_adaptive_horizon), ["--system=ltv", "--noise_model=iid", "--horizons=1,3,5",
                                                      "--episode_length=30", "--seeds=200,201", *argv,
                                                      f"--out_dir={tmp_path}"], lambda s: None,
                         experiment.system_defaults, experiment.plug_in_parameters)
    s = run_adaptive_horizon.with_controllers(s)
    columns, layout = experiment.error_width(run_adaptive_horizon.system_settings(s), s["SEEDS"])
    names = controllers.expand(s["CONTROLLERS"], s["HORIZONS"])
    estimate = sum(run_adaptive_horizon.dare_solves(s, names, 30, 5, layout, columns))
    solved.clear()
    run_adaptive_horizon.chunk(s, s["NOISE_TYPES"][0], 0.1)
    assert len(solved) <= estimate <= 1.5 * len(solved)  # the windows at the episode's end share their last step
