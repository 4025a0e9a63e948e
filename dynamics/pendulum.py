"""A pendulum of time-varying length tracking a time-varying angle reference.

The physical system of the study (SYSTEM = "pendulum"): a point mass m on a rod whose length l(t)
is reeled in and out (the load of a crane), driven by a torque tau at the pivot, with viscous
damping beta and a random torque disturbance. Its time-varying data are the length (through the
gravity, damping and input gains) and the reference; gravity is the nonlinearity. Conservation
of angular momentum, ``d/dt (m l^2 theta') = -m g l sin theta - beta theta' + tau + m l^2 d``, gives::

    theta'' = -(g / l) sin theta - (2 l' / l + beta / (m l^2)) theta' + tau / (m l^2) + d

In units of the nominal pendulum (time 1 / omega_0 with omega_0^2 = g / l_0, length
``lambda = l / l_0``, input ``u = tau / (2 m g l_0)``, so ``|u| <= 0.5`` is the torque that
holds the nominal pendulum horizontal), with state ``x = (theta, theta')``::

    theta'' = -(1 / lambda) sin theta - (2 lambda' / lambda + c / lambda^2) theta' + (2 / lambda^2) u + d

and ``lambda(s) = 1 + LENGTH_SWING sin(LENGTH_FREQUENCY s)``, ``d_t ~ N(0, 0.2^2)`` (rows of
``default_rng(system_seed)``, as the LTV system's w). This is the study's nonlinear form
(``nonlinear_system``, nonlinearity "pendulum") with two states and one input (n = 2, m = 1)::

    A_t = [[0, 1], [0, -(2 lambda'/lambda + c/lambda^2)]]     B_t = [[0], [2/lambda^2]]
    w_t = (0, d_t)     gamma_t = -1/lambda     phi(x) = (0, sin x_1)
    Q_t = diag(Q_ANGLE, Q_RATE)     R_t = [[R_TORQUE]]
    xbar_t = (theta_ref, theta_ref'),   theta_ref(s) = REF_AMPLITUDE sin(REF_FREQUENCY s)

discretized by forward Euler with the study's dt = 0.1 (the "published" variant).

Prediction errors are those of the study on the entries that are parameters of the pendulum
(:data:`DRAW_ENTRIES`, in the published order): "disturbance" perturbs d_t; "full" perturbs Q,
R, the reference, the damping, the torque gain, d_t, the terminal data, and the gravity
coefficient gamma_t (the ``coefficient`` of ``systems.pendulum``, which the noise models predict).
The kinematic row ``theta_{t+1} = theta_t + dt theta'_t`` is known exactly.
"""

import numpy as np

import ltv_system
from dynamics import nonlinear_system
NONLINEARITY = "pendulum"
DAMPING = 0.2  # c = beta / (m l_0^2 omega_0)
LENGTH_SWING = 0.3  # lambda = l / l_0 swings by this share around 1
LENGTH_FREQUENCY = 0.2  # of the length, per unit of nondimensional time
REF_AMPLITUDE = 1.0  # of the angle reference, rad
REF_FREQUENCY = 0.6  # of the angle reference, per unit of nondimensional time
Q_ANGLE, Q_RATE, R_TORQUE = 1.0, 0.1, 0.1  # stage-cost weights
# Entries perturbed by each error model, in draw order (see predictions.published_draws.prediction_errors):
# Q diagonal, R, reference, A[1, 1] (damping), B[1, 0] (torque gain), d, terminal Q diagonal, xbar.
DRAW_ENTRIES = {
    "none": [],
    "disturbance": [("w", (1,))],
    "full": [("Q", (0, 0)), ("Q", (1, 1)), ("R", (0, 0)), ("xbar", (0,)), ("xbar", (1,)), ("A", (1, 1)),
             ("B", (1, 0)), ("w", (1,)), ("Qf", (0, 0)), ("Qf", (1, 1)), ("xbarf", (0,)), ("xbarf", (1,))],
}


def length(s):
    """``lambda(s) = l / l_0`` and its time derivative."""
    return (1.0 + LENGTH_SWING * np.sin(LENGTH_FREQUENCY * s),
            LENGTH_SWING * LENGTH_FREQUENCY * np.cos(LENGTH_FREQUENCY * s))


def make_system(T, system_seed=100):
    """The linear data of the pendulum for an episode of ``T`` steps (``gravity`` is the rest)."""
    base = ltv_system.make_system(T, system_seed)  # checks T and the seed; its w is the draw of d
    s = np.arange(T + 1) * ltv_system.DT
    lam, dlam = length(s)
    zero, one = np.zeros_like(s), np.ones_like(s)
    A = np.stack([np.stack([zero, one], -1), np.stack([zero, -(2 * dlam / lam + DAMPING / lam ** 2)], -1)], -2)[:T]
    B = np.stack([zero, 2 / lam ** 2], -1)[:T, :, None]
    Q = np.zeros((T + 1, 2, 2))
    Q[:, 0, 0], Q[:, 1, 1] = Q_ANGLE, Q_RATE
    R = np.full((T, 1, 1), R_TORQUE)
    xbar = np.stack([REF_AMPLITUDE * np.sin(REF_FREQUENCY * s),
                     REF_AMPLITUDE * REF_FREQUENCY * np.cos(REF_FREQUENCY * s)], -1)
    w = np.stack([np.zeros(T), base.w[:, 1]], -1)
    return ltv_system.LTVSystem(Q=Q, R=R, xbar=xbar, A=A, B=B, w=w, variant="published",
                                system_seed=system_seed)


def gravity(T):
    """The gravity coefficient ``gamma_t = -1 / lambda_t`` of steps ``0..T-1``."""
    return -1.0 / length(np.arange(T) * ltv_system.DT)[0]


def step(system, t, x, u):
    """True next state of the pendulum."""
    return nonlinear_system.step(system, gravity(system.T), t, x, u, NONLINEARITY)


def next_states(system, x, u):
    """True next states of every step of the pendulum's trajectories (``nonlinear_system.next_states``)."""
    return nonlinear_system.next_states(system, gravity(system.T), x, u, NONLINEARITY)


def solve_opt(system, u_max=np.inf):
    """OPT of the pendulum (``nonlinear_system.solve_opt``)."""
    return nonlinear_system.solve_opt(system, gravity(system.T), u_max, NONLINEARITY)


def run_nmpc(system, predictions, gravity_hat, terminal_cost="myopic", u_max=np.inf, progress=False,
             backend="ipopt"):
    """Online nonlinear MPC of the pendulum (``nonlinear_system.run_nmpc``)."""
    return nonlinear_system.run_nmpc(system, gravity(system.T), predictions, gravity_hat, terminal_cost, u_max,
                                     progress, NONLINEARITY, backend)
