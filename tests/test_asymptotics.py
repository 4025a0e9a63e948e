"""Local exponents on known power laws, the bound's predicted exponents, the figure script end to end."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from metrics import asymptotics
ROOT = Path(__file__).resolve().parents[1]


def _curve_table(T=(100, 200, 400, 800), seeds=(1, 2, 3), alpha=1.5):
    """Rows of the curve script's results: regret = seed * T^alpha, cost(OPT) = T, sum_e2 = T^0.5."""
    rows = [("disturbance", 0.1, 1.0, length, seed, seed * length ** alpha, float(length), length ** 0.5, False)
            for length in T for seed in seeds]
    return pd.DataFrame(rows, columns=["noise_type", "noise_strength", "horizon_ratio", "episode_length", "seed",
                                       "regret", "opt_cost", "sum_e2", "diverged"])


def test_chord_exponents_of_a_power_law_are_its_exponent_and_nan_where_not_positive():
    T = np.array([10.0, 20.0, 80.0])
    np.testing.assert_allclose(asymptotics.chord_exponents(T, 3.0 * T ** 0.7), [0.7, 0.7])
    assert np.isnan(asymptotics.chord_exponents(T, [1.0, 0.0, 2.0])).all()


def test_local_exponents_of_power_laws_have_no_seed_spread():
    table = asymptotics.local_exponents(_curve_table()).set_index(["quantity", "T_from"])
    expected = {"regret": 1.5, "opt_cost": 1.0, "regret_over_opt": 0.5, "sum_e2": 0.5}
    for quantity, alpha in expected.items():
        rows = table.loc[quantity]
        np.testing.assert_allclose(rows[["exponent", "seed_min", "seed_max"]], alpha)
        np.testing.assert_allclose(rows["seed_std"], 0.0, atol=1e-12)
        assert list(rows.index) == [100, 200, 400] and (rows["n_seeds"] == 3).all()


def test_a_span_pair_and_a_diverged_episode():
    curve = _curve_table()
    curve.loc[(curve["seed"] == 2) & (curve["episode_length"] == 800), ["regret", "diverged"]] = (1e30, True)
    span = asymptotics.local_exponents(curve, [(100, 800), (100, 5000)])
    assert set(span["T_to"]) == {800}  # a pair outside the measured lengths is left out
    regret = span[span["quantity"] == "regret"].iloc[0]
    assert regret["n_seeds"] == 2 and regret["exponent"] == pytest.approx(1.5)


def test_ratio_variation_over_a_span():
    table = asymptotics.ratio_variation(_curve_table(alpha=1.0), 200, 800)
    assert table["variation"].iloc[0] == pytest.approx(0.0, abs=1e-12)
    table = asymptotics.ratio_variation(_curve_table(alpha=1.5), 200, 800)
    assert table["variation"].iloc[0] == pytest.approx(2.0 - 1.0)  # the ratio grows like sqrt(T): x2 on 200..800


def test_predicted_exponents_of_decaying_errors():
    beta = np.array([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(asymptotics.predicted_exponent(beta, "bound"), [1.0, 0.75, 0.5, 0.5])
    np.testing.assert_allclose(asymptotics.predicted_exponent(beta, "E"), [1.0, 0.5, 0.0, 0.0])
    with pytest.raises(ValueError, match="beta must be"):
        asymptotics.predicted_exponent(-0.1)
    with pytest.raises(ValueError, match="quantity must be"):
        asymptotics.predicted_exponent(0.1, "regret")


@pytest.mark.script
def test_figure_script_draws_from_two_variant_curves_and_refuses_a_bad_span(tmp_path):
    def run(script, *args):
        return subprocess.run([sys.executable, script, *args], cwd=ROOT, capture_output=True, text=True)

    folders = []
    for variant in ("published", "bounded"):
        folders.append(f"{tmp_path}/{variant}")
        done = run("run_ltv_dynamic_regret_curve_analysis.py", f"--variant={variant}", "--episode_lengths=20,40,80",
                   "--horizon_ratios=0.5,1.0", "--noise_types=disturbance", "--noise_strengths=0.1",
                   "--noise_seeds=1,2", f"--out_dir={folders[-1]}")
        assert done.returncode == 0, done.stderr
    decaying = f"{tmp_path}/decaying"
    done = run("run_ltv_dynamic_regret_curve_analysis.py", "--variant=bounded", "--noise_model=decaying:0.5",
               "--episode_lengths=20,40,80", "--horizon_ratios=1.0", "--noise_types=disturbance",
               "--noise_strengths=0.1", "--noise_seeds=1,2", f"--out_dir={decaying}")
    assert done.returncode == 0, done.stderr
    drawn = run("plot_asymptotics.py", f"--curve_dirs={','.join(folders)}", "--span=20,80",
                f"--decaying_dirs={decaying},{tmp_path}/none", f"--figure_dir={tmp_path}/fig")
    assert drawn.returncode == 0, drawn.stderr
    assert (tmp_path / "fig" / "asymptotics.png").exists() and "bounded" in drawn.stdout
    assert (tmp_path / "fig" / "asymptotics_decaying.png").exists() and "beta = 0.5: measured" in drawn.stdout
    assert f"skipping {tmp_path}/none" in drawn.stdout
    wrong = run("plot_asymptotics.py", f"--curve_dirs={','.join(folders)}", "--span=20,80",
                f"--decaying_dirs={folders[0]}", f"--figure_dir={tmp_path}/fig3")
    assert wrong.returncode == 2 and "not decaying:BETA" in wrong.stderr
    refused = run("plot_asymptotics.py", f"--curve_dirs={','.join(folders)}", "--span=80,20",
                  f"--figure_dir={tmp_path}/fig2")
    assert refused.returncode == 2 and refused.stderr.startswith("error: SPAN") and refused.stderr.count("\n") == 1
