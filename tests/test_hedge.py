"""``hedge`` (controllers/hedge.py): exact counterfactual losses, the delayed FlipFlop learner and its guarantee.

The identity ``cost - cost(OPT) = sum_t (u_t - u*_t(x_t))' S_t (u_t - u*_t(x_t))`` is checked on
every LQ system of the project for arbitrary inputs; the learner's compiled plant path against its
step-by-step form on the same plant written as a time-varying system, and that against a plain
FlipFlop written from the docstring; the guarantee and its a-priori parts on random and adversarial
losses; what one episode as short as its delay leaves for the next; and the rule end to end
through run_adaptive_horizon.py.
"""

import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import controllers
from controllers import hedge, plant
import experiment
import ltv_system as ls
from metrics import suite
import mpc
from predictions import noise_models
from systems import double_integrator as di

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "run_adaptive_horizon.py"


def _system(name, T, **settings):
    """The true data of SYSTEM ``name`` (its defaults, ``settings`` over them) and its unconstrained OPT."""
    s = {"SYSTEM": name, "SYSTEM_SEED": 0, "VARIANT": "published"}
    s.update(experiment.system_defaults(s)[0], **experiment.plug_in_parameters(s)[0])
    s.update(settings)
    system = experiment.make_system(s, T)
    return system, mpc.solve_opt(system)


def _random_closed_loop(system, rng, gain=0.3):
    """``x, u`` of a random affine law ``u = -G x - g`` on the true dynamics (any inputs will do for the identity)."""
    T, n, m = system.T, system.layout.n, system.layout.m
    G = gain * rng.normal(size=(T, m, n))
    g = rng.normal(size=(T, m))
    return mpc.rollout_gains(system, G, g)


@pytest.mark.parametrize("name, settings", [
    ("ltv", {"VARIANT": "published"}), ("ltv", {"VARIANT": "paper-text"}), ("double-integrator", {}),
    ("examples.two_rooms", {}), ("building", {"U_MAX": np.inf}),
])
def test_the_regret_is_the_sum_of_the_exact_losses_of_any_inputs(name, settings):
    system, opt = _system(name, 120, **settings)
    x, u = _random_closed_loop(system, np.random.default_rng(0))
    regret = float(ls.trajectory_cost(system, x, u)) - opt.cost
    terms = hedge.regret_terms(system, opt, x, u)
    assert np.all(terms >= -1e-12)
    assert terms.sum() == pytest.approx(regret, rel=1e-9, abs=1e-9 * abs(opt.cost))


def test_a_candidates_loss_along_another_path_is_within_its_own_regret_and_the_path_term():
    """hedge.path_terms on the paper's system: ``own`` is the law's regret on its own closed loop, ``along`` its exact
    loss along another path, and ``along <= (sqrt(own) + sqrt(path))^2``; OPT's own law has none of either."""
    system, opt = _system("ltv", 80)
    rng = np.random.default_rng(4)
    T, n, m = system.T, system.layout.n, system.layout.m
    K = opt.K + 0.2 * rng.normal(size=(2, 3, T, m, n))  # two runs, three laws near OPT's
    kff = opt.kff + rng.normal(size=(2, 3, T, m))
    K[:, 0], kff[:, 0] = opt.K, opt.kff  # the first is OPT's law
    x, _ = _random_closed_loop(system, rng)
    x = np.stack([x, 0.5 * x])
    own, path, along = hedge.path_terms(system, opt, K, kff, x)
    for b in range(2):
        for i in range(3):
            xi, ui = mpc.rollout_gains(system, K[b, i], kff[b, i])
            assert own[b, i] == pytest.approx(float(ls.trajectory_cost(system, xi, ui)) - opt.cost, rel=1e-8, abs=1e-8)
            u_along = -(K[b, i] @ x[b, :-1, :, None])[..., 0] - kff[b, i]
            assert along[b, i] == pytest.approx(hedge.regret_terms(system, opt, x[b], u_along).sum(), rel=1e-10)
    assert np.all(along <= (np.sqrt(own) + np.sqrt(path)) ** 2 * (1 + 1e-12) + 1e-20)
    np.testing.assert_allclose(own[:, 0], 0.0, atol=1e-8)
    np.testing.assert_allclose(path[:, 0], 0.0, atol=1e-20)
    np.testing.assert_allclose(along[:, 0], 0.0, atol=1e-20)


def _plant_episode(T, eps=0.1, K=5, seed=0):
    system = di.make_system({"SYSTEM_SEED": 0}, T)
    draws = noise_models.draws("iid", system, K, ("disturbance",), (seed,))
    return system, plant.Episode(plant.Plant.of(system), system.w, plant.predicted_disturbances(system, draws, eps))


def _fixed(episode, horizons):
    return np.stack([episode.fixed_run(k)[2] for k in horizons])  # [C, T, m]


def test_on_the_plant_the_losses_of_hedges_inputs_sum_to_its_regret_and_a_candidate_alone_gets_its_own():
    _, episode = _plant_episode(400)
    f = _fixed(episode, range(6))
    state = np.zeros(len(f) + hedge.STATE)
    _, _, cost, _, truncation = hedge.hedge_plant(episode, f, state)
    exact, _ = hedge.opt_feedforward(episode, hedge.delay(episode.plant.F))
    assert abs(truncation) < 1e-6 * (cost - plant.opt_cost(episode))
    for k in (0, 3):
        alone = np.zeros(1 + hedge.STATE)
        _, u, cost, chosen, truncation = hedge.hedge_plant(episode, f[k:k + 1], alone)
        x, u_k, f_k, cost_k = episode.fixed_run(k)
        np.testing.assert_allclose(u, u_k, rtol=1e-12, atol=1e-12)
        assert cost == pytest.approx(cost_k, rel=1e-12)
        # its learned losses are its regret, to the truncation at the delay (reported, and small)
        assert alone[0] + truncation == pytest.approx(cost_k - plant.opt_cost(episode), rel=1e-9)
        assert abs(truncation) < 1e-6 * alone[0]
        assert np.all(chosen == 1.0)
    e = f[2] - exact
    assert np.einsum("tm,mq,tq->", e, episode.plant.S, e) == pytest.approx(
        episode.fixed_cost(2) - plant.opt_cost(episode), rel=1e-9)


def test_the_compiled_plant_path_equals_the_step_by_step_rule_on_the_same_plant_as_a_time_varying_system():
    system, episode = _plant_episode(300)
    opt = mpc.solve_opt(system)
    horizons = (0, 1, 2, 4)
    f = _fixed(episode, horizons)
    fast_state = np.zeros(len(horizons) + hedge.STATE)
    _, u_fast, cost_fast, _, _ = hedge.hedge_plant(episode, f, fast_state)
    K = np.broadcast_to(episode.plant.K, (1, len(horizons), system.T) + episode.plant.K.shape)
    learner = hedge.Learner(1, len(horizons))
    x, u_slow, weights, D, truncation = hedge.hedge_laws(system, opt, K, -f[None], learner, terminal_cost="dare")
    assert D == hedge.delay(episode.plant.F)
    np.testing.assert_allclose(u_slow[0], u_fast, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(learner.state[0], fast_state, rtol=1e-9, atol=1e-12)
    assert abs(truncation[0]) < 1e-6 * (cost_fast - opt.cost)


def _unstable_episode(A, B, T, seed=0):
    """An episode of the time-invariant plant ``x+ = A x + B u + w`` (Q = R = I, the DARE terminal cost, w ~ N(0, I)),
    open-loop unstable, with predictions of w to 7 lookaheads erring by N(0, 0.5^2)."""
    n, m = B.shape
    Q, R = np.eye(n), np.eye(m)
    P = plant.Plant(A, B, Q, R).P
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(T, n))
    system = ls.LTVSystem(Q=np.concatenate([np.broadcast_to(Q, (T, n, n)), P[None]]), R=np.broadcast_to(R, (T, m, m)),
                          xbar=np.zeros((T + 1, n)), A=np.broadcast_to(A, (T, n, n)), B=np.broadcast_to(B, (T, n, m)),
                          w=w, variant="paper-text", system_seed=seed)
    steps = np.arange(T)[:, None] + np.arange(7)[None, :]
    what = np.where((steps < T)[..., None], w[np.minimum(steps, T - 1)] + 0.5 * rng.normal(size=(T, 7, n)), 0.0)
    return system, plant.Episode(plant.Plant.of(system), system.w, what)


UNSTABLE = {"scalar, 2": (np.array([[2.0]]), np.array([[1.0]])),
            "two states, 3": (np.array([[3.0, 1.0], [0.0, 0.5]]), np.array([[1.0], [0.5]]))}


@pytest.mark.parametrize("plant_name", UNSTABLE)
def test_on_an_open_loop_unstable_plant_a_candidates_feedforward_is_that_of_its_own_closed_loop(plant_name):
    """At spectral radius 2 and 3 and T = 10^4 (where inputs replayed through the open loop lose every digit after
    about 50 and 35 steps) the feedforward hedge reads of a candidate is its own, to round-off."""
    _, episode = _unstable_episode(*UNSTABLE[plant_name], 10**4)
    assert np.abs(np.linalg.eigvals(episode.plant.A)).max() >= 2.0
    for k in (0, 3, 7):
        f = hedge.plant_feedforward(episode, plant.Fixed(k, 7, None).run(episode))
        exact = episode.fixed_run(k)[2]
        np.testing.assert_allclose(f, exact, rtol=0, atol=1e-9 * max(np.abs(exact).max(), 1.0))


@pytest.mark.parametrize("plant_name", UNSTABLE)
def test_on_an_open_loop_unstable_plant_the_compiled_rule_equals_the_step_by_step_one_at_t_1e4(plant_name):
    """hedge on the plant (its compiled loop, the candidates' feedforwards read from their outcomes) against the
    step-by-step rule on the same plant as a time-varying system (every candidate's law from its known feedforward)."""
    system, episode = _unstable_episode(*UNSTABLE[plant_name], 10**4)
    opt = mpc.solve_opt(system)
    horizons = (0, 1, 3, 7)
    f = np.stack([hedge.plant_feedforward(episode, plant.Fixed(k, 7, None).run(episode)) for k in horizons])
    state = np.zeros(len(horizons) + hedge.STATE)
    _, u_fast, cost, _, _ = hedge.hedge_plant(episode, f, state)
    K = np.broadcast_to(episode.plant.K, (1, len(horizons), system.T) + episode.plant.K.shape)
    exact = _fixed(episode, horizons)
    learner = hedge.Learner(1, len(horizons))
    _, u_slow, _, _, _ = hedge.hedge_laws(system, opt, K, -exact[None], learner, terminal_cost="dare")
    np.testing.assert_allclose(u_fast, u_slow[0], rtol=0, atol=1e-8 * np.abs(u_slow).max())
    assert np.isfinite(cost) and cost < min(episode.fixed_cost(k) for k in horizons) * 1.05


def _delayed(losses, D):
    """The step-by-step learner on given losses ``[T, C]`` (one batch), revealed D steps late: its state."""
    T, C = losses.shape
    learner = hedge.Learner(1, C)
    learner.start(1)
    weights = np.zeros((T, C))
    for t in range(T):
        if t >= D:
            learner.reveal(t - D, losses[None, t - D])
        weights[t] = learner.decide(t)[0]
    for s in range(max(T - D, 0), T):
        learner.reveal(s, losses[None, s])
    return weights, learner.state[0]


def _plain(losses, D):
    """FlipFlop as the module docstring states it, in plain numpy: the weights of every step ``[T, C]``."""
    T, C = losses.shape
    Lam, delta, regime = np.zeros(C), {"flip": 0.0, "flop": 0.0}, "flip"

    def weights():
        eta = np.inf if regime == "flip" or delta["flop"] == 0 else np.log(C) / delta["flop"]
        if eta == np.inf:
            p = (Lam == Lam.min()).astype(float)
        else:
            p = np.exp(-eta * (Lam - Lam.min()))
        return p / p.sum(), eta

    def mix(eta, sums):  # Phi
        if eta == np.inf:
            return sums.min()
        return sums.min() - np.log(np.mean(np.exp(-eta * (sums - sums.min())))) / eta

    played = np.zeros((T, C))
    for t in range(T + D):
        s = t - D  # revealed now, every earlier step learnt
        if 0 <= s < T:
            p, eta = weights()
            delta[regime] += max(p @ losses[s] - (mix(eta, Lam + losses[s]) - mix(eta, Lam)), 0.0)
            Lam = Lam + losses[s]
            if regime == "flip" and delta["flip"] > hedge.PHI / hedge.ALPHA * delta["flop"]:
                regime = "flop"
            elif regime == "flop" and delta["flop"] > hedge.ALPHA * delta["flip"]:
                regime = "flip"
        if t < T:
            played[t] = weights()[0]
    return played


@pytest.mark.parametrize("T, C, D, kind", [(500, 3, 1, "iid"), (800, 10, 7, "iid"), (600, 5, 30, "switch"),
                                           (300, 40, 3, "adversarial"), (50, 4, 60, "iid")])
def test_the_guarantee_holds_on_random_and_adversarial_losses(T, C, D, kind):
    rng = np.random.default_rng(T + C + D)
    if kind == "iid":
        losses = rng.exponential(size=(T, C)) * rng.uniform(0.5, 1.5, size=C)
    elif kind == "switch":  # the best candidate changes in the middle third
        losses = rng.uniform(size=(T, C))
        losses[:, 0] -= 0.3
        losses[T // 3: 2 * T // 3, 0] += 0.6
    else:  # the loss of the leader of the revealed sums is 1, the others' 0
        losses = np.zeros((T, C))
        L = np.zeros(C)
        for t in range(T):
            losses[t, np.argmin(L + 1e-9 * np.arange(C))] = 1.0
            if t >= D:
                L += losses[t - D]
    weights, state = _delayed(losses, D)
    np.testing.assert_allclose(weights, _plain(losses, D), rtol=1e-10, atol=1e-12)
    H, best = (weights * losses).sum(), losses.sum(axis=0).min()
    row = hedge.guarantee(state, C, D, T)
    assert row["hedge_mixed"] == pytest.approx(H, rel=1e-12)
    assert row["hedge_best_loss"] == pytest.approx(best, rel=1e-12)
    assert H <= row["hedge_bound"] + 1e-9 * max(1.0, H)
    # the a-priori parts: the flip gaps, the turns' W, and the learnt loss within the worst case
    flip, flop, W, S = (state[C + j] for j in (hedge.FLIP, hedge.FLOP, hedge.SWITCHES, hedge.RANGE))
    assert flip <= hedge.PHI / hedge.ALPHA * flop + S + 1e-12
    assert W <= hedge.PHI / (hedge.PHI - 1) * flop + 1e-9 * max(1.0, H)
    assert state[C + hedge.LEARNT] - best <= row["hedge_worst_case"]
    assert row["hedge_mixed"] - row["hedge_delay_price"] == pytest.approx(state[C + hedge.LEARNT], rel=1e-12)
    # scale-free and shift-free: the same weights for losses in other units, or raised by one constant at every step
    scaled, _ = _delayed(1e6 * losses, D)
    np.testing.assert_allclose(scaled, weights, rtol=1e-9, atol=1e-12)
    shifted, _ = _delayed(losses + rng.uniform(0, 5, size=(T, 1)), D)
    np.testing.assert_allclose(shifted, weights, rtol=1e-7, atol=1e-9)


def test_an_episode_as_short_as_the_delay_does_not_set_the_next_episodes_learning_rate():
    """Every step of an episode no longer than D is played at the uniform mean; the candidates' losses range over
    six orders of magnitude and candidate 0 is the best at every step. Learnt at the weights of every earlier step,
    the next episode's weights are on candidate 0 from its first step; the steps' own ranges do not matter."""
    rng = np.random.default_rng(3)
    C, T, D = 20, 50, 60
    learner = hedge.Learner(1, C)
    scales = np.logspace(0, 6, C)
    for episode in range(2):
        losses = scales * rng.uniform(1.0, 2.0, size=(T, C))
        losses[:, 0] = 0.5 * rng.uniform(size=T)
        learner.start(D)
        weights = [learner.decide(t)[0] for t in range(T)]
        for s in range(T):
            learner.reveal(s, losses[None, s])
        if episode == 0:
            np.testing.assert_allclose(weights, 1.0 / C)  # nothing revealed in time
    assert all(p[0] > 1 - 1e-9 for p in weights)
    row = hedge.guarantee(learner.state[0], C, D, 2 * T)
    assert row["hedge_mixed"] <= row["hedge_bound"]


def test_a_candidate_whose_law_fails_gets_no_weight_and_the_others_go_on():
    losses = np.random.default_rng(1).uniform(size=(200, 3))
    losses[50:, 1] = np.nan
    weights, state = _delayed(losses, 4)
    assert np.all(weights[60:, 1] == 0.0) and np.all(np.isfinite(weights))
    assert np.isfinite(state[[0, 2]]).all()


def _run(tmp_path, *args):
    out = tmp_path / "out"
    subprocess.run([sys.executable, str(SCRIPT), f"--out_dir={out}", *args], check=True, capture_output=True,
                   text=True, cwd=ROOT)
    return pd.read_csv(out / "results.csv")


@pytest.mark.script
def test_hedge_runs_on_the_benchmark_beside_its_candidates_with_its_guarantee_in_its_rows(tmp_path):
    table = _run(tmp_path, "--episode_length=2000", "--episodes=2",
                 "--controllers=fixed,baps,gaps,self-tuning-lambda,plugin-horizon,least-squares,hedge")
    hedge_rows = table[table.controller == "hedge"]
    assert len(hedge_rows) == 2
    assert (hedge_rows.regret <= hedge_rows.hedge_mixed * (1 + 1e-9)).all()  # Jensen: the mean of the inputs
    assert (hedge_rows.hedge_mixed <= hedge_rows.hedge_bound * (1 + 1e-12)).all()
    # the best loss over both episodes is the best candidate's summed regret (losses do not depend on the
    # state), to the truncation at the delay
    totals = table[table.controller != "hedge"].groupby("controller").regret.sum()
    assert hedge_rows.hedge_best_loss.iloc[-1] == pytest.approx(totals.min(), rel=1e-6)
    assert "hedge_mixed" not in _run(tmp_path, "--episode_length=200", "--controllers=fixed", "--fresh=True")


@pytest.mark.script
def test_hedge_runs_on_the_papers_system_and_is_refused_where_it_cannot_propose_laws(tmp_path):
    table = _run(tmp_path, "--system=ltv", "--terminal_cost=myopic", "--horizons=1..6", "--episode_length=40",
                 "--seeds=0,1", "--noise_model=iid", "--noise_types=disturbance,full", "--noise_strengths=0.1",
                 "--controllers=fixed,averaged,corrected,baps,hedge")
    rows = table[table.controller == "hedge"]
    assert len(rows) == 4 and not rows.diverged.any()
    assert (rows.regret <= rows.hedge_mixed * (1 + 1e-9)).all()
    assert (rows.hedge_truncation.abs() <= 1e-6 * rows.regret).all()
    # the stated bound through the fixed horizons' own regrets holds
    assert np.isfinite(rows.hedge_fixed_bound).all() and (rows.regret <= rows.hedge_fixed_bound * (1 + 1e-9)).all()
    result = subprocess.run([sys.executable, str(SCRIPT), f"--out_dir={tmp_path / 'no'}", "--system=ltv-constrained",
                             "--terminal_cost=myopic", "--horizons=1,2", "--episode_length=20",
                             "--controllers=fixed,hedge"], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode != 0
    assert "CONTROLLERS: 'hedge' on a time-varying system proposes the candidates' affine laws" in result.stderr
    assert not (tmp_path / "no").exists()


# The open-loop unstable scalar plant x+ = 2x + u + w (Q = R = 1, the DARE terminal cost), a system module and a
# forecaster of one's own, written outside the repository.
UNSTABLE_SYSTEM = '''
import numpy as np
from scipy.linalg import solve_discrete_are

import ltv_system
import mpc
from systems.unconstrained import columns, run_online, solve_opt

BACKENDS = mpc.BACKENDS
DEFAULTS = {"SYSTEM_SEED": 0, "SEEDS": (0,)}


def make_system(s, T):
    A, B, Q, R = (np.array([[v]]) for v in (2.0, 1.0, 1.0, 1.0))
    P = solve_discrete_are(A, B, Q, R)
    w = np.random.default_rng(s["SYSTEM_SEED"]).normal(size=(T, 1))
    return ltv_system.LTVSystem(Q=np.concatenate([np.broadcast_to(Q, (T, 1, 1)), P[None]]),
                                R=np.broadcast_to(R, (T, 1, 1)), xbar=np.zeros((T + 1, 1)),
                                A=np.broadcast_to(A, (T, 1, 1)), B=np.broadcast_to(B, (T, 1, 1)), w=w,
                                variant="paper-text", system_seed=s["SYSTEM_SEED"])
'''
NOISY_FORECAST = '''
import numpy as np


def forecast(system, k):
    T, n = system.w.shape
    steps = np.minimum(np.arange(T)[:, None] + np.arange(k)[None, :], T - 1)
    return {"w": system.w[steps] + 0.5 * np.random.default_rng(7).normal(size=(T, k, n))}
'''


@pytest.mark.script
@pytest.mark.parametrize("T", [400, 10**4])
def test_on_an_open_loop_unstable_plant_of_ones_own_hedge_holds_its_bound_and_is_near_the_best(tmp_path, T):
    (tmp_path / "unstable.py").write_text(UNSTABLE_SYSTEM)
    (tmp_path / "noisy.py").write_text(NOISY_FORECAST)
    names = "fixed,baps,gaps,self-tuning-lambda,plugin-horizon,least-squares,hedge,adaptive-hedge"
    done = subprocess.run([sys.executable, str(SCRIPT), "--system=unstable", "--predictions=noisy:forecast",
                           f"--controllers={names}", "--horizons=0,1,2,3,5,8,12", f"--episode_length={T}",
                           "--out_dir=out"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(tmp_path / "out" / "results.csv").set_index("controller")
    assert not table["diverged"].any()
    for rule, bound in suite.RULES.items():  # the guarantee as make suite checks it, and the cost against the best
        row = table.loc[rule]
        assert row["regret"] <= row["hedge_mixed"] * (1 + 1e-9) and row["hedge_mixed"] <= row[bound] * (1 + 1e-9)
        best = table.drop(index=list(suite.RULES))["cost"].min()
        assert row["cost"] <= 1.05 * best, (rule, row["cost"], best)


def test_hedges_candidates_are_those_that_run_on_the_context():
    context = types.SimpleNamespace(kind="plant", horizons=(0, 1, 2), settings={"SYSTEM": "double-integrator"},
                                    time_invariant=None)
    names = controllers.find("hedge").uses(context)
    assert names[:3] == ("fixed-0", "fixed-1", "fixed-2")
    assert "least-squares" in names and "averaged" not in names and "hedge" not in names
