"""Nonlinear dynamics beyond the paper's LTV system (``ltv_system.py``, at the root), each with the
programs that solve it, so this layer sits above the solvers it builds on.

- ``nonlinear_system``: the paper's system with a smooth nonlinearity ``gamma * phi(x)``, its
  online MPC and OPT solved by CasADi and IPOPT (or the batched interior point);
- ``pendulum``: a pendulum of time-varying length tracking a time-varying angle reference.
"""
