"""SYSTEM = "pendulum": the pendulum of time-varying length (``pendulum``), solved by IPOPT or "batched".

Two states, one input (the torque). The input bound U_MAX applies to the torque (inf: none);
state bounds are not supported, and the model has the variant "published" only (its weights are
constant: "bounded" would be the same system). Its gravity coefficient varies with time, so its
``gamma`` column is NaN.
"""

import math

from dynamics import nonlinear_system
from dynamics import pendulum
from predictions import noise_models
import systems.nonlinear
from systems.nonlinear import NonlinearPredictions

BACKENDS = nonlinear_system.BACKENDS


def check(s):
    systems.nonlinear.check(s)
    if s["VARIANT"] != "published":
        raise ValueError("VARIANT: the pendulum is a continuous-time model discretized by forward Euler; "
                                  "it has the variant 'published' only (its weights are constant, so bounded already)")


def make_system(s, T):
    return pendulum.make_system(T, s["SYSTEM_SEED"])


def noisy_predictions(s, system, k, seeds):
    linear = noise_models.noisy_predictions(system, k, s["NOISE_TYPES"], s["NOISE_STRENGTHS"], seeds,
                                            pendulum.DRAW_ENTRIES, s.get("NOISE_MODEL", "iid"))  # its perturbed entries
    gravity_hat = pendulum.predicted_gravity(system.T, k, s["NOISE_TYPES"], s["NOISE_STRENGTHS"], seeds)
    return NonlinearPredictions(linear, gravity_hat)


def solve_opt(s, system):
    return pendulum.solve_opt(system, s["U_MAX"])


def run_online(s, system, predictions, progress):
    return pendulum.run_nmpc(system, predictions.linear, predictions.gamma_hat, s["TERMINAL_COST"], s["U_MAX"],
                             progress, s["BACKEND"])


def columns(s):
    return {"u_max": s["U_MAX"], "x_max": s["X_MAX"], "gamma": math.nan}
