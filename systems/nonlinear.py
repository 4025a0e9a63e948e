"""SYSTEM = "nonlinear": the LTV data plus GAMMA (sin x_2, sin x_1) (``nonlinear_system``), with IPOPT
("ipopt") or the batched interior-point method ("batched", ``qp_batched``).

Its parameters: the input bound U_MAX (inf: none; state bounds are not supported) and GAMMA. Its
coefficient is
GAMMA: a predictor predicts it for every solve and step beside the linear data
(``predictions.NonlinearPredictions``).
"""

import math

import ltv_system
from dynamics import nonlinear_system
import systems

BACKENDS = nonlinear_system.BACKENDS
# Any finite GAMMA: where IPOPT's OPT fails (GAMMA = 1e300) the episode is flagged (opt_failed).
PARAMETERS = {"U_MAX": systems.U_MAX,
              "GAMMA": systems.Parameter(0.5, "strength of gamma * (sin x_2, sin x_1) in the dynamics (0: the LTV "
                                         "system)")}


def check(s):
    systems.refuse_oracle(s)


def make_system(s, T):
    return ltv_system.make_system(T, s["SYSTEM_SEED"], s["VARIANT"])


def coefficient(s, T):
    return s["GAMMA"]


def next_states(s, system, x, u):
    return nonlinear_system.next_states(system, s["GAMMA"], x, u)


def solve_opt(s, system):
    return nonlinear_system.solve_opt(system, s["GAMMA"], s["U_MAX"])


def run_online(s, system, predictions, progress):
    return nonlinear_system.run_nmpc(system, s["GAMMA"], predictions.linear, predictions.gamma_hat,
                                     s["TERMINAL_COST"], s["U_MAX"], progress, backend=s["BACKEND"])


def columns(s):
    return {"u_max": s["U_MAX"], "x_max": math.inf, "gamma": s["GAMMA"]}
