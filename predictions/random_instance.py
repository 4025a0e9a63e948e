"""PREDICTIONS = "random-instance": predictions of a kind drawn from the instance's seed (run_instances.py).

For SYSTEM "random-instance" (``systems/random_instance.py``), whose INSTANCE I it reads. The
kind and its parameters are drawn from ``default_rng([I, KIND_SEED])``, in the order written
here; the errors of noise seed S (an episode's: run_adaptive_horizon.py's seed + 1,000,003 e) from
``default_rng([I, S, ERROR_SEED])`` or, for the predictors reused below, with their own draws of
the noise seed ``SeedSequence([I, S, ERROR_SEED]).generate_state(1)[0]`` (a 32-bit word: the
cumulative model's RandomState takes no larger seed). Only w is predicted with error; every other
datum is known exactly. Sizes are relative to the disturbance's root mean square over the episode,
``s_w = sqrt(mean(w^2))``, and ``level ~ 10^U(-1.5, 0.5)``. The prediction made at step t of
``w_{t+j}`` is ``w_{t+j} + e[t, j]``, one kind of five, each with probability 1/5:

- "noise": a noise model of ``predictions.noise_models`` (iid, cumulative, growing:P with
  ``P ~ U(0.25, 1)``, decaying:BETA with ``BETA ~ U(0.25, 1)``, regime; each with probability 1/5),
  ``e = eps * errors``, ``eps = level s_w``;
- "biased": ``predictions.untrusted.StepErrors`` (one error per predicted step, the same in every
  solve) of mean ``b = +-U(0.2, 1) s_w`` (either sign with probability 1/2) and standard deviation
  ``level s_w``;
- "revised": forecasts revised as the target step approaches (the martingale model of forecast
  evolution): the forecast of step s is revised by ``c zeta_{s, i}`` at every lead i, so that
  at lead j its error is the revisions still to come,

      e[t, j] = c sum_{i=0..j} zeta_{t+j, i},      zeta of N(0, 1) entries,      c = level s_w / 4,

  of variance ``c^2 (j + 1)`` per entry, shrinking to ``c^2`` at lead 0 (lead 15: ``level^2 s_w^2``),
  the errors of the solves that predict one step correlated; the draws ``zeta`` are made lead by
  lead (``[k, T, n]``), so a horizon's predictions are the first leads of a longer one's;
- "persistence": the last disturbance seen, ``w_{t-1}`` (0 at t = 0), at every lead (exact
  predictions of nothing, no seed);
- "attack": ``predictions.untrusted.MidEpisodeAttack`` (LAC's attack: exact predictions but on
  two solves in five of the middle third, errors of norm ``a s_w`` on its five leads), ``a ~ U(2, 8)``.

One entry: the column ``prediction_kind`` labels it (:func:`draw`'s label: the kind and its parameters).
"""

from dataclasses import dataclass

import numpy as np

from predictions import noise_models, untrusted

KIND_SEED = 3403  # the kind of instance I: default_rng([I, KIND_SEED])
ERROR_SEED = 3404  # the errors of noise seed S: default_rng([I, S, ERROR_SEED])
KINDS = ("noise", "biased", "revised", "persistence", "attack")
NOISE_MODELS = ("iid", "cumulative", "growing", "decaying", "regime")
REVISED_SCALE = 0.25  # "revised": c = REVISED_SCALE level s_w


@dataclass(frozen=True)
class Kind:
    """The drawn predictions of one instance (module docstring)."""

    kind: str  # one of KINDS
    level: float  # the errors' size relative to s_w
    noise_model: str  # "noise": NAME or NAME:VALUE of noise_models
    bias: float  # "biased": b / s_w
    attack: float  # "attack": a

    @property
    def label(self):
        """The entry's label in results.csv (column ``prediction_kind``)."""
        return {"noise": f"noise {self.noise_model} level={self.level:.3g}",
                "biased": f"biased bias={self.bias:.3g} level={self.level:.3g}",
                "revised": f"revised level={self.level:.3g}", "persistence": "persistence",
                "attack": f"attack norm={self.attack:.3g}"}[self.kind]


def draw(instance):
    """The :class:`Kind` of ``instance`` (module docstring)."""
    rng = np.random.default_rng([int(instance), KIND_SEED])
    kind = KINDS[int(rng.integers(len(KINDS)))]
    level = float(10.0 ** rng.uniform(-1.5, 0.5))
    model = NOISE_MODELS[int(rng.integers(len(NOISE_MODELS)))]
    parameter = float(rng.uniform(0.25, 1.0))
    bias = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 1.0))
    attack = float(rng.uniform(2.0, 8.0))
    noise_model = f"{model}:{parameter:.3g}" if model in ("growing", "decaying") else model
    return Kind(kind=kind, level=level, noise_model=noise_model, bias=bias, attack=attack)


def noise_seed(instance, seed):
    """The 32-bit noise seed of the reused predictors for the instance's noise seed ``seed``."""
    return int(np.random.SeedSequence([int(instance), int(seed), ERROR_SEED]).generate_state(1)[0])


class RandomInstancePredictor:
    """The predictions of the kind drawn from INSTANCE (module docstring): one entry, seeded."""

    seeded = True

    def __init__(self, s):
        if "INSTANCE" not in s:
            raise ValueError(f"PREDICTIONS: 'random-instance' draws its kind from INSTANCE, a setting of SYSTEM "
                             f"'random-instance'; got SYSTEM {s.get('SYSTEM')!r}")
        self.instance = int(s["INSTANCE"])
        self.kind = draw(self.instance)
        self.axes = {"prediction_kind": (self.kind.label,)}

    def errors(self, system, k, seeds):
        """``e [1, seeds, T, k, n]``: the errors of every solve and lead of ``system``'s true data."""
        w = system.w
        T, n = w.shape
        scale = float(np.sqrt(np.mean(w ** 2)))
        kind = self.kind
        if kind.kind == "persistence":
            seen = np.vstack([np.zeros((1, n)), w[:-1]])
            steps = np.minimum(np.arange(T)[:, None] + np.arange(k)[None, :], T - 1)
            return np.broadcast_to(seen[:, None, :] - w[steps], (1, len(seeds), T, k, n))
        out = []
        for seed in seeds:
            if kind.kind == "revised":
                zeta = np.random.default_rng([self.instance, int(seed), ERROR_SEED]).standard_normal((k, T, n))
                ahead = np.cumsum(zeta, axis=0)  # [j, s]: the revisions of step s still to come at lead j
                steps = np.minimum(np.arange(T)[:, None] + np.arange(k)[None, :], T - 1)
                out.append(REVISED_SCALE * kind.level * scale * ahead[np.arange(k)[None, :], steps])
            else:
                out.append(self._reused(system, k, noise_seed(self.instance, seed), scale))
        return np.array(out)[None]

    def _reused(self, system, k, seed, scale):
        """``e [T, k, n]`` of a reused predictor ("noise", "biased", "attack") for its noise seed ``seed``."""
        T, n = system.w.shape
        kind = self.kind
        if kind.kind == "biased":
            model = untrusted.StepErrors({"ERROR_STDS": (kind.level * scale,), "ERROR_MEAN": kind.bias * scale})
            e = model.errors(T, n, (seed,))[0, 0]
            steps = np.minimum(np.arange(T)[:, None] + np.arange(k)[None, :], T - 1)
            return e[steps]
        if kind.kind == "attack":
            model = untrusted.MidEpisodeAttack({"ATTACK_NORMS": (kind.attack * scale,)})
            e = model.errors(T, n, (seed,))[0, 0]
            if k > model.lookaheads:
                e = np.concatenate([e, np.zeros((T, k - model.lookaheads, n))], axis=1)
            return e[:, :k]
        draws = noise_models.draws(kind.noise_model, system, k, ("disturbance",), (seed,))
        return kind.level * scale * draws.solves(0, T).reshape(T, k, n)

    def predict(self, truth, k, seeds):
        return untrusted.predictions_of(truth, k, self.errors(truth.system, k, seeds))
