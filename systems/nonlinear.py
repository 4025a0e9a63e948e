"""SYSTEM = "nonlinear": the LTV data plus GAMMA (sin x_2, sin x_1) (``nonlinear_system``), with IPOPT
("ipopt") or the batched interior-point method ("batched", ``qp_batched``).

The input bound U_MAX applies (inf: none); state bounds are not supported. The predicted GAMMA of
every solve and step comes with the predicted linear data (:class:`NonlinearPredictions`).
"""

import math
from dataclasses import dataclass

import numpy as np

import ltv_system
from predictions import noise_models
from dynamics import nonlinear_system
import systems

BACKENDS = nonlinear_system.BACKENDS


@dataclass(frozen=True)
class NonlinearPredictions:
    """The predictions of a nonlinear system: its linear data and its coefficient of phi."""

    linear: ltv_system.Predictions  # batch [N, E, S]
    gamma_hat: np.ndarray  # [N, E, S, T, k] predicted coefficient of every solve and step (k = 1 for horizon 0)


def check(s):
    if not math.isinf(s["X_MAX"]):
        raise ValueError(f"X_MAX: the {s['SYSTEM']} system takes input bounds only (X_MAX must be inf)")
    systems.refuse_oracle(s)


def make_system(s, T):
    return ltv_system.make_system(T, s["SYSTEM_SEED"], s["VARIANT"])


def noisy_predictions(s, system, k, seeds):
    linear = noise_models.noisy_predictions(system, k, s["NOISE_TYPES"], s["NOISE_STRENGTHS"], seeds,
                                          noise_model=s.get("NOISE_MODEL", "iid"))
    gamma_hat = nonlinear_system.predicted_gamma(s["GAMMA"], system.T, k, s["NOISE_TYPES"], s["NOISE_STRENGTHS"],
                                                 seeds)
    return NonlinearPredictions(linear, gamma_hat)


def solve_opt(s, system):
    return nonlinear_system.solve_opt(system, s["GAMMA"], s["U_MAX"])


def run_online(s, system, predictions, progress):
    return nonlinear_system.run_nmpc(system, s["GAMMA"], predictions.linear, predictions.gamma_hat,
                                     s["TERMINAL_COST"], s["U_MAX"], progress, backend=s["BACKEND"])


def columns(s):
    return {"u_max": s["U_MAX"], "x_max": s["X_MAX"], "gamma": s["GAMMA"]}
