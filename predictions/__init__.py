"""Predictions of a system's data: how their errors are made.

- ``noise_models``: the error models of NOISE_MODEL and the predictions they give
  (``noise_models.noisy_predictions``).

The trained network's predictions are ``nn_prediction.py``, at the root.
"""
