"""What is measured of the runs beyond cost and regret (``mpc.evaluate``).

- ``assumptions``: the theory's assumptions checked on a system;
- ``asymptotics``: growth exponents of regret with the episode length;
- ``perturbation_analysis``: the constants of Lin et al.'s bound, measured;
- ``best_horizon``: the horizon of least regret, measured and predicted by the bound.
"""
