"""Solvers behind ``mpc.py`` (the facade every script calls).

- ``qp_batched``: the batched interior-point method for bounded windows (and the nonlinear drift);
- ``qp_kernels``: its inner loops compiled by numba.
"""
