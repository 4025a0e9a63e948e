"""The harness: what every run and plot script shares and no mathematics needs.

- ``config``: the UPPER_CASE settings of a script, ``--name=value`` overrides, checks, plug-in paths;
- ``store``: result files written atomically, tables and arrays read back checked, settings records
  with provenance, checksums and the row grid of each table;
- ``lock``: one writer per results folder;
- ``sweeps``: resumable, verified sweeps saved chunk by chunk;
- ``parallel``: a sweep's chunks on a local Dask cluster or a running scheduler's workers, and
  ``remote``: what those workers run, sent by value with the repository's modules.

It imports no module of the study (``tests/test_layers.py`` checks it): a system, a predictor or a
controller never reaches it, and it can be read and tested on its own.
"""
