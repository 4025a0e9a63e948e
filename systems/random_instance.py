"""SYSTEM = "random-instance": a random LQ plant and disturbance drawn from one seed, INSTANCE (run_instances.py).

Every draw is made from two generators of the seed I = INSTANCE, the plant's
``default_rng([I, PLANT_SEED])`` and the disturbance's ``default_rng([I, DISTURBANCE_SEED])``, in
the order written here (:func:`draw`, :func:`disturbance`); SYSTEM_SEED, VARIANT, U_MAX, X_MAX and
GAMMA are ignored. U{a..b} is uniform on the integers, U(a, b) on the interval, N(0, 1) standard
normal, each entry independent.

The plant. ``n ~ U{1..6}`` states, ``m ~ U{1..3}`` inputs, open-loop spectral radius ``rho ~ U(0.5,
2.5)``; ``A = rho A0 / rho(A0)`` with ``A0`` an n x n matrix of N(0, 1) entries, ``B`` an n x m one,
redrawn (B alone, at most 100 times) until (A, B) is stabilizable with a margin: for every eigenvalue
lambda of A with ``|lambda| >= 1``, ``sigma_min([A - lambda I, B]) >= 0.05 ||B||_2`` (the PBH test),
and the LQR closed loop ``F = A - B K`` of (A, B, Q, R) has spectral radius at most 0.95 (so that the
losses' delay of hedge, ``controllers.hedge.delay``, stays at most a few hundred steps). The costs

    Q = G G' / n + 0.1 I,      R = r (H H' / m + 0.1 I),      r = 10^U(-2, 1),

G (n x n) and H (m x m) of N(0, 1) entries, are positive definite; the target is 0, ``x_0 = 0``.

Time-invariant or time-varying, each with probability 1/2. Time-invariant: ``A_t = A``, the terminal
cost ``x_T' P x_T`` with P the DARE matrix of (A, B, Q, R), the windows' terminal data (Q, 0), so
that TERMINAL_COST "dare" gives every window the terminal cost P and horizon 0 is the LQR law: the
plant bench of ``controllers.plant`` runs it. Time-varying: A drifts slowly around A,

    A_t = A + delta rho(A) sin(2 pi t / period + phase) E,      delta ~ U(0.02, 0.1),
    period ~ U{200..2000},      phase ~ U(0, 2 pi),

E an n x n matrix of N(0, 1) entries scaled to spectral norm 1; the episode's terminal cost is the
DARE matrix of the last step's plant (A_{T-1}, B, Q, R), every window's terminal cost ``Qf_t = P``
(the mean plant's), read by TERMINAL_COST "myopic" (:func:`check` refuses another): the MPC windows
of ``controllers.windows`` run it (a DARE per window's last step, "dare", would take T solves per
run).

The disturbance ``w_t = mu_t + sigma_t v_t`` (n entries), v of one kind of three, each with
probability 1/3 (xi_t of N(0, 1) entries, independent over t):

- "iid": ``v_t = xi_t``;
- "ar1": ``v_0 = xi_0``, ``v_t = a v_{t-1} + sqrt(1 - a^2) xi_t``, ``a ~ U(0.5, 0.98)``;
- "sinusoid": ``v_{t,i} = c_i sin(2 pi t / p + phi_i) + 0.3 xi_{t,i}``, ``c_i ~ U(0.5, 2)``,
  ``p ~ U(10, 200)``, ``phi_i ~ U(0, 2 pi)``;

with regime changes with probability 1/2: the steps fall into segments of independent lengths
``1 + Geometric(1 / L)`` (``L ~ U{50..500}``), each with its own level ``sigma ~ 10^U(-1, 0.5)`` and
mean ``mu ~ 0.5 N(0, I)``; without, ``sigma_t = 1`` and ``mu_t = 0``. The plant's draws are made
first (they do not depend on T), then the disturbance's kind and parameters, then its T steps.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

import ltv_system
import mpc
import systems
from systems.unconstrained import columns, run_online, solve_opt  # noqa: F401 (the interface)

PLANT_SEED = 3401  # the plant of instance I: default_rng([I, PLANT_SEED])
DISTURBANCE_SEED = 3402  # its disturbance: default_rng([I, DISTURBANCE_SEED])
MARGIN = 0.05  # stabilizable with a margin: sigma_min([A - lambda I, B]) >= MARGIN ||B|| at |lambda| >= 1
CLOSED_LOOP_RADIUS = 0.95  # the LQR closed loop's spectral radius at most this
TRIES = 100  # draws of B at most before the instance's A is drawn again
DISTURBANCE_KINDS = ("iid", "ar1", "sinusoid")

BACKENDS = mpc.BACKENDS
PARAMETERS = {"INSTANCE": systems.Parameter(0, "the seed of the random instance (run_instances.py draws a range)",
                                            0, 2**63 - 1)}


@dataclass(frozen=True)
class Plant:
    """The drawn plant of one instance (module docstring): its matrices and how A drifts."""

    A: np.ndarray  # [n, n] the (mean) state matrix
    B: np.ndarray  # [n, m]
    Q: np.ndarray  # [n, n]
    R: np.ndarray  # [m, m]
    P: np.ndarray  # [n, n] the DARE matrix of (A, B, Q, R)
    rho: float  # the open-loop spectral radius of A
    varying: bool  # A drifts (time-varying) or not
    delta: float  # the drift's relative amplitude (0 when time-invariant)
    period: int  # the drift's period in steps
    phase: float
    E: np.ndarray  # [n, n] the drift's direction, spectral norm 1

    @property
    def F(self):
        """The LQR closed loop ``A - B K`` of the mean plant."""
        K = np.linalg.solve(self.R + self.B.T @ self.P @ self.B, self.B.T @ self.P @ self.A)
        return self.A - self.B @ K

    def A_t(self, T):
        """``[T, n, n]``: the state matrix of every step."""
        if not self.varying:
            return np.broadcast_to(self.A, (T,) + self.A.shape)
        wave = np.sin(2 * np.pi * np.arange(T) / self.period + self.phase)
        return self.A + self.delta * self.rho * wave[:, None, None] * self.E


def stabilizable(A, B):
    """Whether every eigenvalue of A of modulus >= 1 passes the PBH test with the module's MARGIN."""
    n = A.shape[0]
    scale = MARGIN * np.linalg.norm(B, 2)
    return all(np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)[-1] >= scale
               for lam in np.linalg.eigvals(A) if abs(lam) >= 1.0)


def positive_definite(rng, d):
    """``G G' / d + 0.1 I`` of a d x d matrix G of N(0, 1) entries."""
    G = rng.standard_normal((d, d))
    return G @ G.T / d + 0.1 * np.eye(d)


def draw(instance):
    """The :class:`Plant` of ``instance`` (module docstring)."""
    rng = np.random.default_rng([int(instance), PLANT_SEED])
    n, m = int(rng.integers(1, 7)), int(rng.integers(1, 4))
    rho = float(rng.uniform(0.5, 2.5))
    Q = positive_definite(rng, n)
    while True:
        A0 = rng.standard_normal((n, n))
        A = rho * A0 / np.abs(np.linalg.eigvals(A0)).max()
        R = 10.0 ** rng.uniform(-2.0, 1.0) * positive_definite(rng, m)
        for _ in range(TRIES):
            B = rng.standard_normal((n, m))
            if not stabilizable(A, B):
                continue
            P = solve_discrete_are(A, B, Q, R)
            K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            if np.abs(np.linalg.eigvals(A - B @ K)).max() <= CLOSED_LOOP_RADIUS:
                break
        else:
            continue
        break
    varying = bool(rng.random() < 0.5)
    delta, period, phase = float(rng.uniform(0.02, 0.1)), int(rng.integers(200, 2001)), float(rng.uniform(0, 2 * np.pi))
    E = rng.standard_normal((n, n))
    E /= np.linalg.norm(E, 2)
    return Plant(A=A, B=B, Q=Q, R=R, P=(P + P.T) / 2, rho=rho, varying=varying, delta=delta if varying else 0.0,
                 period=period, phase=phase, E=E)


@dataclass(frozen=True)
class Disturbance:
    """The drawn disturbance model of one instance (module docstring)."""

    kind: str  # one of DISTURBANCE_KINDS
    regimes: bool  # regime changes of its level and mean
    ar: float  # "ar1": a
    amplitudes: np.ndarray  # "sinusoid": c [n]
    sine_period: float  # "sinusoid": p
    phases: np.ndarray  # "sinusoid": phi [n]
    segment: int  # regime changes: L, the segments' mean length


def disturbance(instance, n, T):
    """``(Disturbance, w [T, n])`` of ``instance`` for an episode of T steps (module docstring)."""
    rng = np.random.default_rng([int(instance), DISTURBANCE_SEED])
    kind = DISTURBANCE_KINDS[int(rng.integers(len(DISTURBANCE_KINDS)))]
    regimes = bool(rng.random() < 0.5)
    model = Disturbance(kind=kind, regimes=regimes, ar=float(rng.uniform(0.5, 0.98)),
                        amplitudes=rng.uniform(0.5, 2.0, n), sine_period=float(rng.uniform(10.0, 200.0)),
                        phases=rng.uniform(0.0, 2 * np.pi, n), segment=int(rng.integers(50, 501)))
    xi = rng.standard_normal((T, n))
    if kind == "iid":
        v = xi
    elif kind == "ar1":
        v = np.empty((T, n))
        v[0] = xi[0]
        for t in range(1, T):
            v[t] = model.ar * v[t - 1] + np.sqrt(1 - model.ar ** 2) * xi[t]
    else:
        t = np.arange(T)[:, None]
        v = model.amplitudes * np.sin(2 * np.pi * t / model.sine_period + model.phases) + 0.3 * xi
    sigma, mu = np.ones((T, 1)), np.zeros((T, n))
    if regimes:
        start = 0
        while start < T:
            end = min(T, start + 1 + int(rng.geometric(1.0 / model.segment)))
            sigma[start:end] = 10.0 ** rng.uniform(-1.0, 0.5)
            mu[start:end] = 0.5 * rng.standard_normal(n)
            start = end
    return model, mu + sigma * v


def terminal_cost(plant):
    """The TERMINAL_COST the instance's windows read: "dare" time-invariant, "myopic" time-varying (module docstring)."""
    return "myopic" if plant.varying else "dare"


def check(s):
    plant = draw(s["INSTANCE"])
    if s.get("TERMINAL_COST", terminal_cost(plant)) != terminal_cost(plant):
        kind = "time-varying" if plant.varying else "time-invariant"
        raise ValueError(f"TERMINAL_COST: instance {s['INSTANCE']} is {kind}: its windows read their terminal cost "
                         f"with --terminal_cost={terminal_cost(plant)}, got {s['TERMINAL_COST']!r}")


def make_system(s, T):
    plant = draw(s["INSTANCE"])
    n, m = plant.B.shape
    _, w = disturbance(s["INSTANCE"], n, T)
    A = plant.A_t(T)
    last = solve_discrete_are(A[-1], plant.B, plant.Q, plant.R) if plant.varying else plant.P
    Q = np.concatenate([np.broadcast_to(plant.Q, (T, n, n)), ((last + last.T) / 2)[None]])
    Qf = np.concatenate([np.broadcast_to(plant.P, (T - 1, n, n)), Q[-1:]]) if plant.varying else \
        np.broadcast_to(plant.Q, (T, n, n))
    return ltv_system.LTVSystem(Q=Q, R=np.broadcast_to(plant.R, (T, m, m)), xbar=np.zeros((T + 1, n)), A=A,
                                B=np.broadcast_to(plant.B, (T, n, m)), w=w, variant="paper-text",
                                system_seed=int(s["INSTANCE"]), Qf=Qf, xbarf=np.zeros((T, n)))
