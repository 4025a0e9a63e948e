"""Lin et al.'s assumptions: known constants, a system that satisfies all, one built to violate each."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from metrics import assumptions as asm
import ltv_system as ls

ROOT = Path(__file__).resolve().parents[1]
LENGTHS = (50, 100, 200, 400)


def _data(T, n=2, m=2, q=None, r=None, a=None, b=None):
    """Constant data ``Q = I, R = I, A = 0.9 I, B = [I; 0]`` of T steps, with the named ones replaced."""
    Q = np.broadcast_to(np.eye(n), (T + 1, n, n)).copy() if q is None else q
    R = np.broadcast_to(np.eye(m), (T, m, m)).copy() if r is None else r
    A = np.broadcast_to(0.9 * np.eye(n), (T, n, n)).copy() if a is None else a
    B = np.broadcast_to(np.eye(n, m), (T, n, m)).copy() if b is None else b
    return Q, R, A, B


def _failing(rows):
    table = pd.DataFrame(rows, columns=["T", "name", "measured", "previous", "holds"])
    return {name: asm.fails_from(group["T"], group["holds"]) for name, group in table.groupby("name")
            if asm.fails_from(group["T"], group["holds"]) is not None}


def test_controllability_matrix_of_a_time_invariant_pair_is_the_textbook_one():
    rng = np.random.default_rng(0)
    A1, B1 = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    M = asm.controllability_matrices(np.broadcast_to(A1, (5, 3, 3)), np.broadcast_to(B1, (5, 3, 1)), 3)
    assert M.shape == (3, 3, 3)
    np.testing.assert_allclose(M[0], np.hstack([A1 @ A1 @ B1, A1 @ B1, B1]))


def test_controllability_matrix_orders_the_time_varying_products():
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(4, 2, 2)), rng.normal(size=(4, 2, 1))
    M = asm.controllability_matrices(A, B, 3)
    np.testing.assert_allclose(M[1], np.hstack([A[3] @ A[2] @ B[1], A[3] @ B[2], B[3]]))


def test_measured_constants_of_known_data():
    T = 10
    s = np.arange(T + 1)
    Q = np.zeros((T + 1, 2, 2))
    Q[:, 0, 0], Q[:, 1, 1] = 1.0 + s, 0.5
    found = asm.measure(*_data(T, q=Q), d=1)
    assert found["mu_Q"] == pytest.approx(0.5) and found["L_Q"] == pytest.approx(11.0)
    assert found["mu_R"] == found["L_R"] == pytest.approx(1.0)
    assert found["a"] == pytest.approx(0.9) and found["b"] == pytest.approx(1.0) and found["sigma"] == pytest.approx(1.0)


def test_a_system_with_uniform_constants_satisfies_every_assumption():
    # A chain of three integrators driven at its end (n = 3, m = 1): controllable in d = 3 steps.
    T = max(LENGTHS)
    shift = np.eye(3) + np.eye(3, k=1)
    R = (1.5 + np.cos(0.1 * np.arange(T)))[:, None, None]  # bounded and time-varying
    data = _data(T, n=3, m=1, r=R, a=np.broadcast_to(shift, (T, 3, 3)).copy(),
                 b=np.broadcast_to(np.array([[0.0], [0.0], [1.0]]), (T, 3, 1)).copy())
    rows = asm.check(*data, 3, LENGTHS)
    assert all(row[-1] for row in rows) and not _failing(rows)


@pytest.mark.parametrize("violation, name, from_T", [
    ("growing Q", "L_Q", 100),
    ("vanishing R", "mu_R", 100),
    ("uncontrollable pair", "sigma", 50),
    ("growing A", "a", 100),
])
def test_a_system_built_to_violate_one_assumption_fails_that_one_only(violation, name, from_T):
    T = max(LENGTHS)
    t = np.arange(T + 1)
    changed = {
        "growing Q": {"q": (1.0 + 0.05 * t)[:, None, None] * np.eye(2)},
        "vanishing R": {"r": np.exp(-0.05 * t[:T])[:, None, None] * np.eye(2)},
        "uncontrollable pair": {"m": 1, "b": np.broadcast_to([[1.0], [0.0]], (T, 2, 1)).copy(),
                                "r": np.ones((T, 1, 1))},
        "growing A": {"a": (0.9 + 0.01 * t[:T])[:, None, None] * np.eye(2)},
    }[violation]
    assert _failing(asm.check(*_data(T, **changed), 2, LENGTHS)) == {name: from_T}


def test_fails_from_is_the_start_of_the_last_failing_run():
    assert asm.fails_from([50, 100, 200, 400], [True, True, False, False]) == 200
    assert asm.fails_from([400, 50, 200, 100], [False, True, False, True]) == 200  # any order
    assert asm.fails_from([50, 100, 200], [True, False, True]) is None
    assert asm.fails_from([50, 100], [False, False]) == 50


def test_bad_shapes_and_lengths_are_refused():
    with pytest.raises(ValueError, match="must have shapes"):
        asm.measure(*_data(5)[:3], np.zeros((4, 2, 2)), d=1)
    with pytest.raises(ValueError, match="lengths must increase"):
        asm.check(*_data(100), 1, (100, 50))
    with pytest.raises(ValueError, match="controllability window d"):
        asm.controllability_matrices(*_data(3)[2:], 4)


def test_published_system_fails_the_bound_on_q_and_the_bounded_variant_does_not():
    for variant, expected in (("published", {"L_Q": 400}), ("bounded", {})):
        data = asm.discrete_data(ls.make_system(800, variant=variant))
        np.testing.assert_allclose(data[2][5], np.eye(2) + 0.1 * ls.make_system(10).A[5])  # forward Euler
        assert _failing(asm.check(*data, 2, (100, 200, 400, 800))) == expected


@pytest.mark.script
def test_script_writes_the_table_and_refuses_bad_lengths_in_one_line(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "run_assumption_check.py", *args], cwd=ROOT, capture_output=True,
                              text=True)

    done = run("--systems=ltv,pendulum", "--episode_lengths=400,800,1600", f"--out_dir={tmp_path}/a")
    assert done.returncode == 0, done.stderr
    results = pd.read_csv(tmp_path / "a" / "results.csv")
    assert len(results) == (3 + 1) * 3 * len(asm.ASSUMPTIONS)  # ltv: three variants; pendulum: published only
    summary = pd.read_csv(tmp_path / "a" / "summary.csv")
    failing = summary.dropna(subset=["fails_from"])
    assert set(zip(failing["variant"], failing["assumption"])) == {("published", "L_Q"), ("paper-text", "L_Q")}
    assert "left out pendulum/bounded" in done.stdout
    refused = run("--episode_lengths=400,200", f"--out_dir={tmp_path}/b")
    assert refused.returncode == 2 and refused.stderr.startswith("error: EPISODE_LENGTHS")
    assert refused.stderr.count("\n") == 1 and not (tmp_path / "b").exists()
