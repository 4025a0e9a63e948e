"""The systems a grid or curve script can run: the registry of the built-in ones and the interface.

``--system=<name>`` names a system of :data:`REGISTRY` or, for a system of one's own, the import
path of its module (``--system=mypackage.mysystem``, importable from ``sys.path`` or the current
folder; ``examples/two_rooms.py`` is a complete one). A system module has, with ``s`` the settings
of the script (its UPPER_CASE constants after the overrides, checked)::

    BACKENDS                                  names of the backends that solve it (--backend=...)
    make_system(s, T)                         its true data for an episode of T steps, seed s["SYSTEM_SEED"]:
                                              an ``ltv_system.LTVSystem`` of n states and m inputs (any n, m >= 1;
                                              its trajectories are x [..., T+1, n], u [..., T, m])
    solve_opt(s, system)                      OPT, an ``mpc.Opt``
    run_online(s, system, predictions, progress)
                                              online MPC with backend s["BACKEND"] for the predictions of a
                                              predictor (``predictions``), an ``mpc.Rollout`` of the same batch;
                                              ``progress`` True, False or a tqdm bar to advance per solve
    columns(s)                                its columns of a results table (name -> value), after ``system``
    PARAMETERS                                optional: the system's own settings, name -> :class:`Parameter`
                                              (its bounds, its nonlinearity's strength): the scripts take them as
                                              --name=value when they run this system, check and record them
    check(s)                                  optional: raise ``ValueError`` naming the setting when ``s``
                                              asks for what the system cannot do
    DEFAULTS                                  optional: settings (name -> value) the system takes unless they
                                              are given on the command line, e.g. its own seeds
    coefficient(s, T)                         optional, for a nonlinear system: the true coefficient of its
                                              nonlinearity, a number or [T]; its predictions are then
                                              ``predictions.NonlinearPredictions`` (the coefficient predicted too)
    next_states(s, system, x, u)              with ``coefficient``: its true next state of every step of trajectories
                                              x [..., T+1, n], u [..., T, m], [..., T, n] (run_adaptive_horizon.py's
                                              bench checks the states a controller reports with it; an LQ system's are
                                              those of its data, ``ltv_system.next_states``)
    DRAW_ENTRIES                              optional: the entries the noise models perturb, per noise type
                                              (``published_draws.prediction_errors``; default: every entry)
    disturbance_covariance(s)                 optional: E[w_t w_t'], w iid over time (run_adaptive_horizon.py's
                                              oracle-statistics controller needs it)
    weather(s, T)                             optional, for a system driven by weather: its hourly record and the
                                              map of weather to w (``predictions.weather.Weather``), which the
                                              weather forecasters (``--predictions=weather``) forecast

What a controller is told about the system comes from a predictor, not from the system
(``predictions``: ``--predictions=noise``, the default, is the truth plus the errors of NOISE_MODEL).
``experiment.check_system`` (the scripts' view of a system) refuses a module that lacks a part,
and data of inconsistent shapes (built for T = 2: ``LTVSystem`` checks every field), before any
work. The data ``make_system``
returns is what ``mpc.evaluate`` measures costs with (``ltv_system.trajectory_cost``).

Adding a built-in system is one module in this folder and one line below.
"""

import math
from dataclasses import dataclass

REGISTRY = {  # name -> import path of its module
    "ltv": "systems.ltv",
    "ltv-constrained": "systems.ltv_constrained",
    "nonlinear": "systems.nonlinear",
    "pendulum": "systems.pendulum",
    "double-integrator": "systems.double_integrator",
    "building": "systems.building",
    "robot-tracking": "systems.robot_tracking",  # Li et al. 2022 (self-tuning lambda-confident control)
    "ev-charging": "systems.ev_charging",  # Li et al. 2022
    "lac-tracking": "systems.lac_tracking",  # Li 2025 (LAC)
    "slow-target": "systems.slow_target",  # after Tsiamis et al. 2024 (PLOT)
    "random-instance": "systems.random_instance",  # a random plant and disturbance of a seed (run_instances.py)
}
FUNCTIONS = ("make_system", "solve_opt", "run_online", "columns")
INTERFACE = ("BACKENDS",) + FUNCTIONS  # the parts every system module has


@dataclass(frozen=True)
class Parameter:
    """A setting of a system's own: its default, what it means, and the values it may take.

    Values in ``[low, high]`` and finite, or +inf with ``allow_inf``.
    """

    default: float
    doc: str
    low: float = -math.inf
    high: float = math.inf
    allow_inf: bool = False


# The bounds of the systems that have them; 1e-9 stands for > 0 (a bound of 0 admits no input).
U_MAX = Parameter(0.5, "bound on |u_i| (inf disables); OPT's inputs reach 1.35 (ltv data), 1.05 (pendulum torque)",
                  1e-9, allow_inf=True)
X_MAX = Parameter(math.inf, "bound on |x_i| of the predicted states (inf disables)", 1e-9, allow_inf=True)


def refuse_oracle(s):
    """The check of a system without the exact cost-to-go of OPT: TERMINAL_COST 'oracle' is refused."""
    if s.get("TERMINAL_COST") == "oracle":
        raise ValueError(f"TERMINAL_COST: 'oracle' (the exact cost-to-go of the unconstrained LTV problem) "
                          f"is not defined for SYSTEM {s['SYSTEM']!r}; use myopic, zero or dare")
