"""Online controllers that choose a horizon, or a trust in the predictions, as they run.

- ``adaptive``: the time-invariant benchmark's controllers (fixed horizons, BAPS, GAPS,
  self-tuning lambda, the own rules) and the rules on the paper's system;
- ``adaptive_varying``: BAPS, GAPS and self-tuning lambda on the MPC windows of a time-varying system.
"""
