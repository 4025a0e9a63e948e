"""SYSTEM = "pendulum": the pendulum of time-varying length (``pendulum``), solved by IPOPT or "batched".

Two states, one input (the torque). The input bound U_MAX applies to the torque (inf: none);
state bounds are not supported, and the model has the variant "published" only (its weights are
constant: "bounded" would be the same system). Its coefficient is the gravity term, which varies
with time (so its ``gamma`` column is NaN), predicted with the data; the noise models perturb its
parameters only (``DRAW_ENTRIES``).
"""

import math

from dynamics import nonlinear_system
from dynamics import pendulum
import systems
import systems.nonlinear

BACKENDS = nonlinear_system.BACKENDS
DRAW_ENTRIES = pendulum.DRAW_ENTRIES  # the entries the noise models perturb: its parameters
PARAMETERS = {"U_MAX": systems.U_MAX}  # the bound on the torque


def check(s):
    systems.nonlinear.check(s)
    if s["VARIANT"] != "published":
        raise ValueError("VARIANT: the pendulum is a continuous-time model discretized by forward Euler; "
                                  "it has the variant 'published' only (its weights are constant, so bounded already)")


def make_system(s, T):
    return pendulum.make_system(T, s["SYSTEM_SEED"])


def coefficient(s, T):
    return pendulum.gravity(T)


def next_states(s, system, x, u):
    return pendulum.next_states(system, x, u)


def solve_opt(s, system):
    return pendulum.solve_opt(system, s["U_MAX"])


def run_online(s, system, predictions, progress):
    return pendulum.run_nmpc(system, predictions.linear, predictions.gamma_hat, s["TERMINAL_COST"], s["U_MAX"],
                             progress, s["BACKEND"])


def columns(s):
    return {"u_max": s["U_MAX"], "x_max": math.inf, "gamma": math.nan}
