"""Controllers that choose horizons or trusts online (controllers/, run_adaptive_horizon.py).

The published rules are checked against step-by-step implementations written here from their
papers' descriptions (small cases), the fast closed loop against the receding-horizon MPC of
``mpc`` and a plain loop, and the GAPS benchmark against the numbers its code reports.
"""

import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import controllers
from controllers import own, own_varying, plant, published
import experiment
import ltv_system as ls
import mpc
from predictions import noise_models
import run_adaptive_horizon
from systems import double_integrator as di

ROOT = Path(__file__).resolve().parents[1]
EPS = 0.025
# The GAPS code as published (jpreiss/adaptive_policy_selection, discrete_vs_cts.py, T = 10^4,
# seed 0): cost relative to horizon 0 of horizons 1..7, of BAPS, of GAPS while learning and of
# GAPS replayed with its final trusts (its printed results, 4 digits).
GAPS_RATIOS = (0.83349452, 0.72015505, 0.67238259, 0.68798196, 0.75133283, 0.84549965, 0.95042951)
PUBLISHED = {"baps": 0.7937, "gaps": 0.7490, "gaps-final": 0.6323}
BENCHMARK = ("fixed", "best-fixed", "baps", "gaps", "gaps-final", "self-tuning-lambda", "oracle-statistics",
             "plugin-horizon", "least-squares", "hedge")  # the Makefile's BENCHMARK_CONTROLLERS


def _episode(T, eps=EPS, K=7, noise_model="cumulative", seed=0):
    system = di.make_system({"SYSTEM_SEED": 0}, T)
    draws = noise_models.draws(noise_model, system, K, ("disturbance",), (seed,))
    return system, plant.Episode(plant.Plant.of(system), system.w,
                                    plant.predicted_disturbances(system, draws, eps))


def _context(eps, K=7, n=4):
    return {"covariance": (di.disturbance_covariance({}), eps ** 2 * noise_models.Cumulative.error_covariance(K, n))}


OWN_RULES = ("plugin-horizon", "least-squares")  # told neither eps nor the error model
TIME_VARYING_RULES = {"averaged": own_varying.averaged_predictions, "corrected": own_varying.corrected_predictions}
ALONE = {"baps": published.Baps, "gaps": published.Gaps, "self-tuning-lambda": published.SelfTuningLambda,
         "plugin-horizon": own.PluginHorizon, "least-squares": own.LeastSquares}


def make(name, K, context):
    """The plant's implementation of a controller, alone (without the registry's interface)."""
    return ALONE[name](K, context)


class _Statistics:
    """Predictions whose second moments are given (what oracle-statistics is told), at strength eps."""

    def __init__(self, eps):
        self.eps = eps

    def check_statistics(self):
        pass

    def statistics(self, K, n):
        return _context(self.eps, K, n)["covariance"]


def run_seed(names, horizons, eps, episodes):
    """``{name: [outcome of every episode]}``: ``controllers.play`` of the registry's controllers on given episodes."""
    system = di.make_system({"SYSTEM_SEED": 0}, episodes[0].T)
    context = controllers.Context(kind="plant", settings={"HORIZONS": horizons, "SEEDS": (0,), "SYSTEM": "double-integrator"},
                                  predictions=_Statistics(eps), make_system=lambda: system, solve_opt=None,
                                  run_online=None)
    return controllers.play(names, context, types.SimpleNamespace(episodes=lambda batch: iter(episodes)), (0,))


def cost_of(episode, outcome):
    """The true cost of an outcome's states and inputs, as the plant's bench measures it."""
    return plant.trajectory_cost(episode.plant, outcome.x, outcome.u)


@pytest.fixture(scope="module")
def benchmark():
    """Every controller on the GAPS benchmark, T = 10^4."""
    _, episode = _episode(10_000)
    names = controllers.expand(BENCHMARK, tuple(range(8)))
    outcomes = run_seed(names, tuple(range(8)), EPS, [episode])
    lqr = cost_of(episode, outcomes["fixed-0"][0])
    return {name: cost_of(episode, out[0]) / lqr for name, out in outcomes.items()}, episode


def test_rollout_equals_the_step_by_step_recursion():
    rng = np.random.default_rng(3)
    for T, n, block, rest in [(1, 1, 128, ()), (37, 3, 8, ()), (300, 4, 128, (2,)), (129, 2, 128, (3, 2))]:
        F = 0.9 * rng.normal(size=(n, n)) / np.sqrt(n)
        d = rng.normal(size=(T, n) + rest)
        x0 = rng.normal(size=(n,) + rest)
        x = plant.rollout(F, d, x0, block=block)
        slow = [x0]
        for t in range(T):
            slow.append(np.einsum("ab,b...->a...", F, slow[-1]) + d[t])
        np.testing.assert_allclose(x, np.array(slow), rtol=1e-10, atol=1e-12)


def test_fixed_horizons_and_opt_equal_receding_horizon_mpc():
    system, episode = _episode(300)
    s = {"NOISE_TYPES": ("disturbance",), "NOISE_STRENGTHS": (EPS,), "NOISE_MODEL": "cumulative"}
    for k in (0, 1, 3, 7):
        predictions = noise_models.noisy_predictions(system, k, ("disturbance",), (EPS,), (0,), noise_model="cumulative")
        rollout = mpc.run_mpc(system, predictions, terminal_cost="dare")
        _, u, _, cost = episode.fixed_run(k)
        np.testing.assert_allclose(u, rollout.u[0, 0, 0], rtol=1e-9, atol=1e-12)
        assert cost == pytest.approx(float(ls.trajectory_cost(system, rollout.x, rollout.u).item()), rel=1e-10)
    assert plant.opt_cost(episode) == pytest.approx(float(mpc.solve_opt(system).cost), rel=1e-10)
    assert s["NOISE_MODEL"] == "cumulative"


def test_the_regret_is_the_sum_of_the_quadratic_form_of_the_feedforward_errors():
    _, episode = _episode(200)
    p, T = episode.plant, episode.T
    wtilde = episode.what * np.random.default_rng(1).uniform(0, 1, size=(1, 7, 1))
    _, _, cost = plant.closed_loop(episode, plant.feedforward(episode, wtilde))
    regret = 0.0
    for t in range(T):
        G, delta = p.P, np.zeros(4)
        for i in range(T - t):
            estimate = wtilde[t, i] if i < 7 else 0.0
            delta += G @ (estimate - episode.w[t + i])
            G = p.F.T @ G
        regret += delta @ p.H @ delta
    assert cost - plant.opt_cost(episode) == pytest.approx(regret, rel=1e-9)


def test_the_benchmark_reproduces_the_numbers_of_the_gaps_code(benchmark):
    ratios, _ = benchmark
    np.testing.assert_allclose([ratios[f"fixed-{k}"] for k in range(1, 8)], GAPS_RATIOS, rtol=1e-6)
    for name, published in PUBLISHED.items():
        assert round(ratios[name], 4) == published, name
    assert ratios["best-fixed"] == ratios["fixed-3"]


def test_the_own_rule_beats_every_fixed_horizon_and_gaps_at_t_1e4(benchmark):
    ratios, _ = benchmark
    assert ratios["least-squares"] <= 0.61
    assert ratios["least-squares"] < min(ratios["gaps-final"], ratios["best-fixed"], ratios["self-tuning-lambda"])
    assert ratios["oracle-statistics"] <= ratios["least-squares"]


def _gaps_step_by_step(episode, scale):
    """GAPS as its paper states it: a buffer of the input sensitivities, truncated, OGD, projection."""
    p, T, K = episode.plant, episode.T, episode.K
    rho, _ = p.contraction()
    rate = (1 - rho) ** 2.5 / np.sqrt(T)
    length = int(np.log(T) / (2 * np.log(1 / rho)) + 1)
    M = p.gains(K)
    theta, x = np.zeros(K), np.zeros(4)
    sensitivities = []  # du_s/dtheta of the steps before, newest first
    history, cost = [], 0.0
    for t in range(T):
        dudtheta = np.stack([-M[i] @ episode.what[t, i] for i in range(K)], axis=1)  # [m, K]
        u = -p.K @ x + dudtheta @ theta
        # dx_t/dtheta through the last `length` inputs, each theta held at today's value
        dxdtheta = sum(np.linalg.matrix_power(p.F, j) @ p.B @ sensitivities[j] for j in range(min(length, t)))
        dxdtheta = dxdtheta if t else np.zeros((4, K))
        dfdx, dfdu = 2 * scale * x @ p.Q, 2 * scale * u @ p.R
        gradient = (dfdx - dfdu @ p.K) @ dxdtheta + dfdu @ dudtheta
        history.append(theta.copy())
        cost += x @ p.Q @ x + u @ p.R @ u
        x = p.A @ x + p.B @ u + episode.w[t]
        theta = np.clip(theta - rate * gradient, 0, 1)
        sensitivities.insert(0, dudtheta)
    return cost + x @ p.P @ x, np.array(history), theta


def test_gaps_equals_its_step_by_step_statement():
    _, episode = _episode(400, eps=0.05)
    scale = plant.cost_scale(episode)
    cost, history, final = _gaps_step_by_step(episode, scale)
    gaps = published.Gaps(7, None)
    outcome = gaps.run(episode)
    assert cost_of(episode, outcome) == pytest.approx(cost, rel=1e-9)
    np.testing.assert_allclose(outcome.trust, history[plant.trace_times(400)], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(gaps.final, final, rtol=1e-8, atol=1e-12)
    assert np.ptp(final) > 0  # the trusts moved: the check is not of the starting point


def test_gaps_in_blocks_of_steps_is_gaps(monkeypatch):
    _, episode = _episode(400, eps=0.05)
    whole = published.Gaps(7, None).run(episode)
    monkeypatch.setattr(published, "GAPS_BLOCK", 7)
    blocks = published.Gaps(7, None).run(episode)
    np.testing.assert_array_equal(blocks.u, whole.u)


def test_baps_equals_exp3_over_batches_step_by_step():
    _, episode = _episode(3000, eps=0.05)
    p, T, arms = episode.plant, episode.T, 8
    rho, C = p.contraction()
    growth = C / (1 - rho)
    batch = int(2 * growth ** (2 / 3) * (T / (arms * np.log(arms))) ** (1 / 3))
    rate = (growth * arms * T ** 2) ** (-1 / 3) * np.log(arms) ** (2 / 3)
    scale = plant.cost_scale(episode)
    M = p.gains(7)
    rng, y = np.random.default_rng(1), np.ones(arms)
    x, cost, loss, arms_played = np.zeros(4), 0.0, 0.0, []
    for t in range(T):
        if t % batch == 0:
            if t:
                y[arm] *= np.exp(-rate * loss / y[arm])
            y /= y.sum()
            arm, loss = rng.choice(arms, p=y), 0.0
        u = -p.K @ x - sum(M[i] @ episode.what[t, i] for i in range(arm))
        stage = x @ p.Q @ x + u @ p.R @ u
        cost, loss = cost + stage, loss + scale * stage
        arms_played.append(arm)
        x = p.A @ x + p.B @ u + episode.w[t]
    outcome = published.Baps(7, None).run(episode)
    assert cost_of(episode, outcome) == pytest.approx(cost + x @ p.P @ x, rel=1e-9)
    np.testing.assert_array_equal(outcome.horizon, np.array(arms_played)[plant.trace_times(T)])
    assert len(set(arms_played)) > 1


def test_self_tuning_lambda_equals_its_follow_the_leader_sums():
    _, episode = _episode(120, eps=0.1, K=5)
    p, T, K = episode.plant, episode.T, 5
    G = [np.linalg.matrix_power(p.F.T, i) @ p.P for i in range(K)]
    lam = np.ones(T)
    for t in range(2, T):
        num = den = 0.0
        for s in range(t):
            d = min(K, t - s)  # lookaheads of solve s revealed by step t
            eta = sum(G[i] @ episode.w[s + i] for i in range(d) if s + i < T)
            etahat = sum(G[i] @ episode.what[s, i] for i in range(d))
            num += eta @ p.H @ etahat
            den += etahat @ p.H @ etahat
        lam[t] = np.clip(num / den, 0, 1)
    outcome = published.SelfTuningLambda(K, None).run(episode)
    _, _, cost = plant.closed_loop(episode, plant.feedforward(episode, episode.what * lam[:, None, None]))
    assert cost_of(episode, outcome) == pytest.approx(cost, rel=1e-10)
    np.testing.assert_allclose(outcome.trust[:, 0], lam[plant.trace_times(T)], rtol=1e-10)
    assert 0 < lam[10:].min() < 1


def test_oracle_statistics_is_the_full_horizon_without_error():
    _, episode = _episode(500, eps=0.0)
    oracle = own.OracleStatistics(7, _context(0.0)).run(episode)
    assert cost_of(episode, oracle) == pytest.approx(episode.fixed_cost(7), rel=1e-12)
    with pytest.raises(ValueError, match="second moments"):
        own.OracleStatistics(7, None)


def test_the_plugin_forms_are_the_regret_of_each_horizon_on_the_moments_they_are_given():
    _, episode = _episode(300, eps=0.05, K=4)
    p, T, K, n = episode.plant, episode.T, 4, 4
    truth = plant.windows(episode)
    z = np.concatenate([(episode.what - truth).reshape(T, K * n), truth.reshape(T, K * n)], axis=1)
    impact = np.concatenate([np.linalg.matrix_power(p.F.T, i) @ p.P for i in range(K)], axis=1)
    forms = own._regret_forms(impact.T @ p.H @ impact, K, n)
    moments = z.T @ z / T
    for k in range(K + 1):
        delta = [sum(impact[:, i * n:(i + 1) * n] @ ((episode.what[t, i] - truth[t, i]) if i < k else -truth[t, i])
                     for i in range(K)) for t in range(T)]
        direct = np.mean([d @ p.H @ d for d in delta])
        assert (forms[k] * moments).sum() == pytest.approx(direct, rel=1e-10)


@pytest.mark.parametrize("name", OWN_RULES)
def test_own_rules_give_the_same_inputs_whatever_eps_is_declared(name):
    _, episode = _episode(2000)
    outcomes = [run_seed([name], tuple(range(8)), eps, [episode])[name][0] for eps in (0.025, 0.5)]
    np.testing.assert_array_equal(outcomes[0].u, outcomes[1].u)
    alone = make(name, 7, None).run(episode)  # nor do they need the statistics at all
    np.testing.assert_array_equal(alone.u, outcomes[0].u)


def test_controllers_keep_what_they_learned_between_episodes():
    _, episode = _episode(1000)
    for name in ("least-squares", "gaps", "self-tuning-lambda", "plugin-horizon", "baps"):
        controller = make(name, 7, None)
        first, second = controller.run(episode), controller.run(episode)
        assert cost_of(episode, first) != cost_of(episode, second), name
        fresh = make(name, 7, None).run(episode)
        assert cost_of(episode, fresh) == cost_of(episode, first), name


def test_names_are_checked():
    controllers.check(["fixed-0", "fixed-7", "baps", "best-fixed", "gaps-final"], range(8))
    for bad, message in [("fixed-8", "HORIZONS"), ("fixed-x", "HORIZONS"), ("exp3", "not one of")]:
        with pytest.raises(ValueError, match=message):
            controllers.check([bad], range(8))
    assert controllers.expand(("fixed", "baps", "fixed-2"), (0, 2)) == ["fixed-0", "fixed-2", "baps"]


def _run(tmp_path, *args):
    return subprocess.run([sys.executable, "run_adaptive_horizon.py", f"--out_dir={tmp_path}", *args],
                          cwd=ROOT, capture_output=True, text=True)


@pytest.mark.script
def test_the_script_writes_every_controller_and_resumes(tmp_path):
    args = ("--episode_length=600", "--seeds=0,1", "--episodes=2", "--noise_strengths=0.025,0.1")
    done = _run(tmp_path, *args)
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "results.csv")
    recorded = json.loads((tmp_path / "settings.json").read_text())["settings"]["CONTROLLERS"]
    assert recorded == [*BENCHMARK, "adaptive-hedge"]  # the default: every controller that runs on the benchmark
    names = controllers.expand(recorded, run_adaptive_horizon.HORIZONS)
    assert len(table) == len(names) * 2 * 2 * 2
    assert list(table["controller"].unique()) == names
    assert (table["regret"] > 0).all() and not table["diverged"].any()
    lqr = table[table["controller"] == "fixed-0"].set_index(["noise_strength", "seed", "episode"])["cost"]
    for name, rows in table.groupby("controller"):
        np.testing.assert_allclose(rows["cost_vs_lqr"], rows["cost"].to_numpy()
                                   / lqr.loc[list(rows[["noise_strength", "seed", "episode"]].itertuples(index=False))])
    arrays = np.load(tmp_path / "trajectories.npz", allow_pickle=False)
    assert arrays["trust"].shape == (len(table), plant.trace_times(600).size, 7)
    best = table[table["controller"] == "best-fixed"]
    fixed = table[table["controller"].str.startswith("fixed-")]
    for (eps, seed), rows in best.groupby(["noise_strength", "seed"]):
        totals = fixed[(fixed["noise_strength"] == eps) & (fixed["seed"] == seed)].groupby("controller")["cost"].sum()
        assert rows["cost"].sum() == pytest.approx(totals.min())
    again = _run(tmp_path, *args)
    assert again.returncode == 0 and "already holds" in again.stdout
    assert json.loads((tmp_path / "settings.json").read_text())["settings"]["EPISODES"] == 2


def test_averaged_predictions_are_the_record_weighted_means_of_what_was_received():
    T, k = 8, 4
    system = ls.make_system(T, 100, "published")
    predictions = noise_models.noisy_predictions(system, k, ("full", "disturbance"), (0.3,), (200, 201))
    dense = predictions.dense()
    received = system.layout.flatten({name: dense[name] for name in ls.FIELDS})  # [..., solve, lookahead, size]
    out = own_varying.averaged_predictions(predictions, system).dense()
    averaged = system.layout.flatten({name: out[name] for name in ls.FIELDS})
    truth = ls.step_data(system)

    def record(r, t):  # mean squared error of solve r over its steps revealed by step t (those < t)
        return np.mean([np.sum((received[..., r, q - r, :] - truth[q]) ** 2, axis=-1)
                        for q in range(r, min(r + k, T)) if q < t], axis=0)

    for t in range(T):
        for tau in range(t, min(t + k, T)):
            solves = [s for s in range(t + 1) if tau - s < k]
            weights = [1.0 if t == 0 else 1.0 / record(min(s, t - 1), t) for s in solves]
            expected = sum(w[..., None] * received[..., s, tau - s, :] if t else received[..., s, tau - s, :]
                           for w, s in zip(weights, solves)) / (sum(weights)[..., None] if t else 1.0)
            np.testing.assert_allclose(averaged[..., t, tau - t, :], expected, rtol=1e-9, atol=1e-12)


def _flat(system, predictions):
    """``[..., solve, lookahead, size]``: the layout vectors of ``predictions`` (NaN past the episode)."""
    dense = predictions.dense()
    return system.layout.flatten({name: dense[name] for name in ls.FIELDS})


def _corrected_by_its_definition(system, received, averaged):
    """own_varying.corrected_predictions written out with loops over the revealed pairs of each solve."""
    T, k = received.shape[-3:-1]
    truth = ls.step_data(system)
    mixed = np.array(averaged)
    for t in range(T):
        revealed = [(s, 0) for s in range(t)]  # each solve's prediction of its own step, revealed one step later
        for columns in system.layout.slices.values():
            change = [received[..., s, j, columns] - averaged[..., s, j, columns] for s, j in revealed]
            missed = [truth[s + j, columns] - averaged[..., s, j, columns] for s, j in revealed]
            cross = sum(((c * m).sum(axis=-1) for c, m in zip(change, missed)), np.zeros(received.shape[:-3]))
            square = sum(((c * c).sum(axis=-1) for c in change), np.zeros(received.shape[:-3]))
            ridge = own_varying.CORRECTED_RIDGE / max(len(revealed), 1)
            gamma = np.where(square > 0, cross / np.where(square > 0, square * (1 + ridge), 1.0), 0.0)
            gamma = np.clip(gamma, 0.0, 1.0)[..., None, None]
            mixed[..., t, :, columns] = averaged[..., t, :, columns] + gamma * (received[..., t, :, columns]
                                                                              - averaged[..., t, :, columns])
    w = system.layout.slices["w"]
    squared = lambda s, j: np.mean((mixed[..., s, j, w] - truth[s + j, w]) ** 2, axis=-1)
    H = own_varying.CORRECTED_LEVEL_SOLVES
    level = [np.mean([squared(r, 0) for r in range(max(s - H + 1, 0), s + 1)], axis=0) for s in range(T)]
    out = np.array(mixed)
    for t in range(1, T):
        power = np.mean(truth[:t, w] ** 2)
        for j in range(min(k, T - t)):
            lookahead = min(j, t - 1)  # a lookahead not yet revealed takes the farthest one revealed
            relative = [np.where(level[s] > 0, squared(s, lookahead) / np.where(level[s] > 0, level[s], 1.0), 0.0)
                        for s in range(t - lookahead)]
            expected = np.mean(relative, axis=0) * level[t - 1]
            out[..., t, j, w] = mixed[..., t, j, w] * (power / (power + expected))[..., None]
    return out


@pytest.mark.parametrize("noise_model, noise_types", [("iid", ("full", "disturbance")), ("regime", ("full",)),
                                                      ("cumulative", ("disturbance",))])
def test_corrected_predictions_follow_their_definition(noise_model, noise_types):
    T, k = 9, 4
    system = ls.make_system(T, 100, "published")
    predictions = noise_models.noisy_predictions(system, k, noise_types, (0.3,), (200, 201), noise_model=noise_model)
    received, averaged = _flat(system, predictions), _flat(system, own_varying.averaged_predictions(predictions, system))
    corrected = _flat(system, own_varying.corrected_predictions(predictions, system))
    expected = _corrected_by_its_definition(system, received, averaged)
    inside = np.isfinite(received)
    np.testing.assert_array_equal(np.isfinite(corrected), inside)
    np.testing.assert_allclose(corrected[inside], expected[inside], rtol=1e-9, atol=1e-12)
    assert not np.allclose(corrected[inside], averaged[inside])  # the rule does more than average


def test_corrected_predictions_use_only_the_truths_already_revealed():
    T, k, t0 = 30, 10, 12
    system = ls.make_system(T, 100, "published")
    predictions = noise_models.noisy_predictions(system, k, ("disturbance",), (0.5,), (200,), noise_model="cumulative")
    changed = system.__class__(**{**vars(system), "w": np.where(np.arange(T)[:, None] >= t0, 0.0, system.w)})
    one, other = (_flat(system, own_varying.corrected_predictions(predictions, truth)) for truth in (system, changed))
    np.testing.assert_array_equal(one[..., :t0 + 1, :, :], other[..., :t0 + 1, :, :])  # solves <= t0 know steps < t0
    assert not np.allclose(one[..., t0 + 2:, :, :][np.isfinite(one[..., t0 + 2:, :, :])],
                           other[..., t0 + 2:, :, :][np.isfinite(other[..., t0 + 2:, :, :])])


@pytest.mark.parametrize("rule", sorted(TIME_VARYING_RULES))
def test_the_time_varying_rules_do_not_read_eps(rule):
    system = ls.make_system(30, 100, "published")
    draws = noise_models.draws("iid", system, 30, ("full",), (200,))
    errors = np.concatenate([np.zeros((1, 1, 1, 30, 30, draws.columns.start)), draws.solves(0, 30)], axis=-1)
    errors = np.concatenate([errors, np.zeros(errors.shape[:-1] + (system.layout.size - errors.shape[-1],))], axis=-1)
    out = []
    for eps, scale in ((0.1, 1.0), (0.5, 0.2)):  # the same predictions declared with two strengths
        predictions = ls.Predictions(base=ls.step_data(system), k=30, layout=system.layout, errors=errors * scale,
                                     scale=np.full((1, 1, 1), eps))
        out.append(mpc.run_mpc(system, TIME_VARYING_RULES[rule](predictions, system)).u)
    np.testing.assert_allclose(out[0], out[1], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("rule, noise_model, noise_types", [
    ("averaged", "iid", ("disturbance", "full")), ("averaged", "regime", ("disturbance", "full")),
    ("corrected", "iid", ("disturbance", "full")), ("corrected", "regime", ("disturbance", "full")),
    ("corrected", "cumulative", ("disturbance",))])
def test_the_own_rules_beat_the_best_fixed_horizon_on_the_paper_system(rule, noise_model, noise_types):
    system = ls.make_system(40, 100, "published")
    opt = mpc.solve_opt(system)
    seeds, eps = (200, 201, 202), (0.05, 0.5)
    best = np.full((len(noise_types), 2, 3), np.inf)
    for k in range(1, 41):
        predictions = noise_models.noisy_predictions(system, k, noise_types, eps, seeds, noise_model=noise_model)
        best = np.minimum(best, mpc.evaluate(system, opt, mpc.run_mpc(system, predictions))["regret"])
    predictions = noise_models.noisy_predictions(system, 40, noise_types, eps, seeds, noise_model=noise_model)
    own = mpc.evaluate(system, opt, mpc.run_mpc(system, TIME_VARYING_RULES[rule](predictions, system)))
    assert np.all(own["regret"].mean(axis=-1) < best.mean(axis=-1))


@pytest.mark.script
def test_the_script_runs_the_paper_system_with_the_controllers_it_has(tmp_path):
    args = ("--system=ltv", "--terminal_cost=myopic", "--noise_model=iid", "--noise_types=disturbance,full",
            "--controllers=fixed,best-fixed,averaged,corrected", "--horizons=1,5,20", "--episode_length=20",
            "--noise_strengths=0.1", "--seeds=200,201", "--system_seed=100")
    done = _run(tmp_path, *args)
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "results.csv")
    assert len(table) == 6 * 2 * 2 and table["cost_vs_lqr"].isna().all()
    system = ls.make_system(20, 100, "published")
    opt = mpc.solve_opt(system)
    predictions = noise_models.noisy_predictions(system, 20, ("disturbance", "full"), (0.1,), (200, 201))
    for rule, build in TIME_VARYING_RULES.items():
        regret = mpc.evaluate(system, opt, mpc.run_mpc(system, build(predictions, system)))["regret"][:, 0, :]
        rows = table[table["controller"] == rule].sort_values(["noise_type", "seed"])
        np.testing.assert_allclose(rows["regret"].to_numpy(), regret.ravel(), rtol=1e-12)
    for k in (1, 5, 20):
        predictions = noise_models.noisy_predictions(system, k, ("disturbance", "full"), (0.1,), (200, 201))
        regret = mpc.evaluate(system, opt, mpc.run_mpc(system, predictions))["regret"][:, 0, :]
        rows = table[table["controller"] == f"fixed-{k}"].sort_values(["noise_type", "seed"])
        np.testing.assert_allclose(rows["regret"].to_numpy(), regret.ravel(), rtol=1e-12)
    fixed = table[table["controller"].str.startswith("fixed-")].groupby(["noise_type", "seed"])["regret"].min()
    best = table[table["controller"] == "best-fixed"].set_index(["noise_type", "seed"])["regret"]
    np.testing.assert_allclose(best.sort_index().to_numpy(), fixed.sort_index().to_numpy())
    refused = _run(tmp_path / "x", *args[:4], "--controllers=fixed,least-squares", "--horizons=1,5")
    assert refused.returncode == 2 and "CONTROLLERS: 'least-squares' needs a time-invariant system" in refused.stderr


@pytest.mark.parametrize("args, message", [
    (("--controllers=averaged",), "CONTROLLERS: 'averaged' runs on time-varying systems"),
    (("--controllers=corrected",), "CONTROLLERS: 'corrected' runs on time-varying systems"),
    (("--controllers=fixed-9",), "CONTROLLERS: 'fixed-9'"),
    (("--controllers=exp3",), "CONTROLLERS: 'exp3'"),
    (("--system=ltv", "--terminal_cost=myopic", "--horizons=1,2", "--controllers=fixed,oracle-statistics"),
     "CONTROLLERS: 'oracle-statistics' needs a time-invariant system"),
    (("--system=ltv", "--terminal_cost=myopic", "--horizons=1,2", "--controllers=fixed,baps"),
     "CONTROLLERS: 'baps' on SYSTEM 'ltv': the closed loop"),
    (("--terminal_cost=myopic",), "TERMINAL_COST: the controllers of a time-invariant system assume 'dare'"),
    (("--noise_model=decaying:0.5", "--controllers=fixed,oracle-statistics"),
     "CONTROLLERS: 'oracle-statistics' needs the noise model's error_covariance"),
    (("--noise_types=full", "--noise_model=iid"), "NOISE_TYPES: 'full' is not one of"),
    (("--horizons=0",), "HORIZONS: the largest horizon must be >= 1"),
    (("--episodes=0",), "EPISODES"),
    (("--cost_period=100",), "COST_PERIOD: the costs per period are written on a time-varying system's MPC windows"),
    (("--cost_period=-1",), "COST_PERIOD"),
])
@pytest.mark.script
def test_bad_settings_are_refused_in_one_line(tmp_path, args, message):
    done = _run(tmp_path, *args)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "results.csv").exists()


@pytest.mark.script
def test_the_figures_are_drawn_from_the_folders_and_a_damaged_trace_file_is_refused(tmp_path):
    for T in (300, 900):
        done = _run(tmp_path / f"T{T}", f"--episode_length={T}", "--seeds=0,1")
        assert done.returncode == 0, done.stderr
    paper = _run(tmp_path / "ltv", "--system=ltv", "--terminal_cost=myopic", "--noise_model=iid",
                 "--noise_types=disturbance,full", "--controllers=fixed,best-fixed,averaged,corrected",
                 "--horizons=1,10", "--episode_length=10", "--noise_strengths=0.01,0.1", "--seeds=200,201")
    assert paper.returncode == 0, paper.stderr
    plot = [sys.executable, "plot_adaptive_horizon.py", f"--adaptive_dirs={tmp_path}/T300,{tmp_path}/T900",
            f"--paper_system_dirs={tmp_path}/ltv,{tmp_path}/absent", f"--network_dir={tmp_path}/absent",
            f"--published_dirs={tmp_path}/absent", f"--figure_dir={tmp_path}/fig"]
    done = subprocess.run(plot, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert f"skipping {tmp_path}/absent/results.csv" in done.stdout
    assert {p.name for p in (tmp_path / "fig").glob("*.png")} == {
        "adaptive_horizon_costs.png", "adaptive_horizon_choices.png", "adaptive_horizon_paper_system.png"}
    (tmp_path / "T900" / "trajectories.npz").write_bytes(b"not an npz")
    done = subprocess.run(plot, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 2 and "trajectories.npz does not match the checksum" in done.stderr
    unfixed = _run(tmp_path / "unfixed", "--system=ltv", "--terminal_cost=myopic", "--noise_model=iid",
                   "--controllers=fixed,averaged", "--horizons=1,10", "--episode_length=10", "--seeds=200")
    assert unfixed.returncode == 0, unfixed.stderr
    done = subprocess.run(plot[:2] + [f"--adaptive_dirs={tmp_path}/T300", f"--paper_system_dirs={tmp_path}/unfixed",
                                      f"--network_dir={tmp_path}/absent", f"--published_dirs={tmp_path}/absent",
                                      f"--figure_dir={tmp_path}/unfixed_fig"],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 2 and "unfixed/results.csv has no best-fixed rows" in done.stderr, done.stderr
    assert not (tmp_path / "unfixed_fig").exists()  # refused before any figure is drawn
    missing = subprocess.run(plot[:2] + [f"--adaptive_dirs={tmp_path}/none", f"--paper_system_dirs={tmp_path}/none",
                                          f"--published_dirs={tmp_path}/none",
                                          f"--network_dir={tmp_path}/none", f"--figure_dir={tmp_path}/fig"],
                             cwd=ROOT, capture_output=True, text=True)
    assert missing.returncode == 2 and "does not exist" in missing.stderr


def test_growing_and_regime_errors_scale_the_published_draws():
    system = ls.make_system(40, 100, "published")
    iid = noise_models.draws("iid", system, 10, ("full", "disturbance"), (200, 201)).solves(3, 17)
    flat = noise_models.draws("growing:0", system, 10, ("full", "disturbance"), (200, 201)).solves(3, 17)
    np.testing.assert_array_equal(flat, iid)
    growing = noise_models.draws("growing:0.5", system, 10, ("full", "disturbance"), (200, 201)).solves(3, 17)
    np.testing.assert_allclose(growing, iid * np.sqrt(1.0 + np.arange(10))[:, None], rtol=1e-15)
    regime = noise_models.draws("regime", system, 10, ("full", "disturbance"), (200, 201)).solves(3, 17)
    level = np.where(np.arange(3, 17) < 10, 1.0, noise_models.REGIME_FACTOR)  # T // 4 = 10
    np.testing.assert_allclose(regime, iid * level[:, None, None], rtol=1e-15)
    covariance = noise_models.Growing.error_covariance(3, 2, 1.0)
    np.testing.assert_allclose(covariance[2, 2], 9.0 / 3.0 * np.eye(2))
    assert not covariance[0, 1].any()
    with pytest.raises(ValueError, match="needs its p"):
        noise_models.parse("growing")


def test_the_baps_batch_is_at_least_one_step():
    batch, rate = published.baps_schedule(0.0, 1.0, 100, 10)  # the formula rounds to 0 steps here
    assert batch == 1 and rate == pytest.approx((100 * 10 ** 2) ** (-1 / 3) * np.log(100) ** (2 / 3))
    assert published.baps_schedule(0.76, 7.1, 8, 10_000)[0] == int(2 * (7.1 / 0.24) ** (2 / 3) * (10_000 / (8 * np.log(8))) ** (1 / 3))
