"""Online MPC whose predictions come from a network learning the problem data (Figures 8, 9).

ONE training run of the network of nn_prediction.py on the T steps of the true system, evaluated
at every checkpoint of TRAIN_CHECKPOINTS: the network's output at t = 0..T-1 is the predicted data
of every step (the same whatever step a solve is made at), and online MPC runs for every horizon
through the batched Riccati backend, with the true dynamics and the true cost. (The published code
retrained the network from scratch for every horizon with the same seed: the same predictions, ten
times the training.)

    python run_ltv_with_nn_predictions.py
    python run_ltv_with_nn_predictions.py --train_checkpoints=10,50 --horizons=10,50 --out_dir=/tmp/nn

Writes into OUT_DIR: results.csv (one row per checkpoint and horizon), training.csv (step, mse,
mae of the network after every number of updates), checkpoints/step_<n>.pt (the network's
state_dict after n updates; load with nn_prediction.load_network, weights_only=True),
trajectories.npz (x, u in row order), settings.json. Interrupted, it resumes: the saved
checkpoints are loaded instead of training again (a checkpoint or training.csv that cannot be read
is reported, and the network is trained again from scratch).
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import experiment
from harness import config, store, sweeps
import ltv_system
import mpc
import nn_prediction
from predictions.network import predictions_of

# -----------------------------------------------------------------------------------------------
TRAIN_CHECKPOINTS = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 30000, 40000, 50000)  # Adam updates
HORIZONS = tuple(range(10, 101, 10))  # prediction horizons k, in steps (1 <= k <= EPISODE_LENGTH)
HIDDEN = 256  # width of the two hidden layers
LEARNING_RATE = 1e-4  # Adam step size
TORCH_SEED = 0  # torch.manual_seed before the network is built (the published code's effective seed)
SYSTEM_SEED = 100  # seed of the disturbance w of the true system
EPISODE_LENGTH = 100  # T, steps; also the number of training examples (t = 0..T-1)
VARIANT = "published"  # "published" (the published figures), "paper-text" (the paper's equations) or
# "bounded" (the published system, the growing weight of Q_t stopped at T = 200: ltv_system)
DEVICE = "cpu"  # torch device for training, e.g. "cuda" on a machine with a GPU
TORCH_THREADS = 1  # threads of torch's intra-op pool; 1 is as fast as 2 alone and far faster beside a busy core
OUT_DIR = "data/nn_prediction"  # output folder
FRESH = False  # True: replace results of other settings in OUT_DIR instead of refusing
# -----------------------------------------------------------------------------------------------

_TORCH_BYTES = 300 * 2**20  # torch imported beside numpy (an estimate: its libraries resident in memory)


def validate(s):
    experiment.check_shared(s)
    config.check_numbers("TRAIN_CHECKPOINTS", s["TRAIN_CHECKPOINTS"], 1, integer=True)
    config.check_increasing("TRAIN_CHECKPOINTS", s["TRAIN_CHECKPOINTS"])
    if s["TRAIN_CHECKPOINTS"][-1] > nn_prediction.MAX_STEPS:
        raise config.ConfigError(
            f"TRAIN_CHECKPOINTS: {s['TRAIN_CHECKPOINTS'][-1]} steps is more than the {nn_prediction.MAX_STEPS} "
            "that training supports (the MSE and MAE of every step are kept in memory and written to training.csv)")
    config.check_numbers("TORCH_THREADS", s["TORCH_THREADS"], 1, 1024, integer=True)  # far beyond any machine's cores
    config.check_numbers("EPISODE_LENGTH", s["EPISODE_LENGTH"], 2, experiment.MAX_EPISODE_LENGTH, integer=True)
    config.check_numbers("HORIZONS", s["HORIZONS"], 1, s["EPISODE_LENGTH"], integer=True)
    config.check_numbers("HIDDEN", s["HIDDEN"], 1, nn_prediction.MAX_HIDDEN, integer=True)
    config.check_numbers("TORCH_SEED", s["TORCH_SEED"], 0, 2**63 - 1, integer=True)  # torch.manual_seed's range
    if not (np.isfinite(s["LEARNING_RATE"]) and s["LEARNING_RATE"] > 0):
        raise config.ConfigError(f"LEARNING_RATE: {s['LEARNING_RATE']!r} must be finite and > 0")
    try:
        nn_prediction.check_device(s["DEVICE"])
    except ValueError as error:
        raise config.ConfigError(f"DEVICE: {error}") from None
    experiment.check_budget(s, estimate, [("HIDDEN", "units", False), ("EPISODE_LENGTH", "steps", False),
                                          ("TRAIN_CHECKPOINTS", "steps", False)], globals())


def estimate(s):
    """``(peak bytes, seconds)``: training, then MPC of every horizon on all checkpoints' predictions at once."""
    T, checkpoints = s["EPISODE_LENGTH"], len(s["TRAIN_CHECKPOINTS"])
    nbytes, seconds = nn_prediction.training_estimate(s["HIDDEN"], T, max(s["TRAIN_CHECKPOINTS"]))
    size = ltv_system.Layout(2, 2).size
    runs = [mpc.run_estimate(checkpoints, 0, T, k, 0, size) for k in s["HORIZONS"]]
    mpc_bytes = max(b for b, _ in runs) + 8 * checkpoints * T * size + experiment.SYSTEM_STEP_BYTES * T
    rows = experiment.trajectory_bytes(checkpoints * len(s["HORIZONS"]), T, ltv_system.Layout(2, 2))
    return (experiment.PROCESS_BYTES + _TORCH_BYTES + max(nbytes, mpc_bytes, 2 * rows),
            seconds + sum(c for _, c in runs) + experiment.OPT_STEP_SECONDS * T)


def checkpoint_outputs(s, system, out):
    """The network's predicted data at every checkpoint, ``[C, T, 20]``, and the training table.

    Trains (saving every checkpoint's weights and then training.csv) unless a previous run of
    these settings left them; either way the outputs are computed from the saved weights on the
    CPU, so a resumed run gives the same numbers as an uninterrupted one. Saved files that cannot
    be read are reported and made again: training is deterministic, so it starts from scratch.
    """
    folder, training_path = out / "checkpoints", out / "training.csv"
    paths = [nn_prediction.checkpoint_path(out, c) for c in s["TRAIN_CHECKPOINTS"]]
    if all(p.is_file() for p in paths) and training_path.is_file():
        try:
            return _saved_outputs(s, system, paths, training_path)
        except ValueError as error:
            print(f"warning: {error}; training again from scratch (it is deterministic) and rewriting every "
                  "checkpoint", file=sys.stderr)
    folder.mkdir(parents=True, exist_ok=True)
    network = nn_prediction.make_network(s["HIDDEN"], s["TORCH_SEED"])
    for (steps, trained, mse, mae), path in zip(
            nn_prediction.train(network, ltv_system.packed_data(system), s["LEARNING_RATE"],
                                s["TRAIN_CHECKPOINTS"], s["DEVICE"], progress=True), paths):
        nn_prediction.save_weights(trained, path)
    store.write_table(pd.DataFrame({"step": np.arange(mse.size), "mse": mse, "mae": mae}), training_path)
    return _saved_outputs(s, system, paths, training_path)


def _saved_outputs(s, system, paths, training_path):
    """The outputs of the saved networks and the saved training table; a ValueError naming a file
    that cannot be read or does not hold every step up to the last checkpoint."""
    outputs = np.stack([nn_prediction.predicted_data(nn_prediction.load_network(p, s["HIDDEN"]), system.T)
                        for p in paths])
    training = store.parse_table(training_path, ("step", "mse", "mae"))
    store.check_rows(training, training_path, {"step": range(s["TRAIN_CHECKPOINTS"][-1] + 1)})
    if not all(pd.api.types.is_float_dtype(training[c]) for c in ("mse", "mae")):
        raise store.DataError(f"{training_path}: mse and mae must be numbers")
    return outputs, training


def tables(s):
    """The row grids: results.csv one row per checkpoint and horizon, training.csv one per step."""
    return {"results.csv": store.table_record({"train_steps": s["TRAIN_CHECKPOINTS"], "horizon": s["HORIZONS"]}),
            "training.csv": store.table_record({"step": range(max(s["TRAIN_CHECKPOINTS"]) + 1)})}


def main(argv=None):
    s = config.configure(globals(), argv, validate)
    started = store.now()
    chunks = {f"horizon_{k:04d}": k for k in s["HORIZONS"]}
    with sweeps.open_sweep(__file__, s, chunks, extra=("training.csv", "checkpoints/step_*.pt"),
                           tables=tables(s), inputs=experiment.run_inputs(s)) as sweep:
        pending = sweep.pending()
        if pending:
            system = ltv_system.make_system(s["EPISODE_LENGTH"], s["SYSTEM_SEED"], s["VARIANT"])
            opt = mpc.solve_opt(system)
            with nn_prediction.torch_threads(s["TORCH_THREADS"]):
                outputs, training = checkpoint_outputs(s, system, Path(s["OUT_DIR"]))
            at_checkpoints = training.set_index("step").loc[list(s["TRAIN_CHECKPOINTS"])]
        for key in pending:
            k = chunks[key]
            rollout = mpc.run_mpc(system, predictions_of(outputs, system.layout, k))
            metrics = mpc.evaluate(system, opt, rollout)
            metrics.update(mae=at_checkpoints["mae"].to_numpy(), mse=at_checkpoints["mse"].to_numpy())
            table = store.grid_table(metrics, train_steps=s["TRAIN_CHECKPOINTS"])
            table.insert(1, "horizon", k)
            table = store.add_columns(table, episode_length=system.T, system_seed=s["SYSTEM_SEED"],
                                           variant=s["VARIANT"])
            sweep.save(key, table, x=rollout.x, u=rollout.u)
        table = sweep.finish()
    print(sweeps.summary(sweep, table, started))


if __name__ == "__main__":
    main()
