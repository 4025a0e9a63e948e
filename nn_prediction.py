"""A small network that learns the problem data of the LTV system; its predictions drive MPC.

Model (docs/spec.md, "Neural-network prediction model"): an MLP ``1 -> H -> ReLU -> H -> ReLU -> 20``
(H = 256) maps the time step t, scaled to [-1, 1] with the min and max of the training inputs,

    t_scaled = 2 (t - t_min) / (t_max - t_min) - 1,

to the 20-entry packed data of step t (the published layout, ``ltv_system.pack``, of the two
states and two inputs of the LTV system: Q diag, R diag, xbar, A, B all entries, w, terminal Q
diag and terminal xbar of step t + 1). Training is full batch on the T
steps of one system: MSE loss, Adam, ``torch.manual_seed(seed)`` right before the network is built
(the published code's effective seed; here inside ``torch.random.fork_rng`` so the caller's global
generator is left as it was).

A network's prediction for step tau does not depend on when it is asked, so the predicted data of
a whole episode is the network's output at ``t = 0..T-1``, converted to the named fields:
``ltv_system.Predictions(base=ltv_system.from_packed(output), k=k, layout=system.layout)`` (which
clips the Q, R and terminal-Q diagonals at 1e-6) is what the solvers take.
"""

import contextlib

from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

import ltv_system

# Most training steps: the MSE and MAE after every step are kept in memory (16 bytes a step) and
# written to training.csv (about 50 bytes a step); 10**7 steps take hours at ~800 steps/s.
MAX_STEPS = 10**7


@contextlib.contextmanager
def torch_threads(n):
    """Run the block with ``n`` threads in torch's intra-op pool, the previous count restored after.

    Training this small network in two threads beside one busy process on a two-core machine is
    many times slower than in one (the threads spin waiting for each other; benchmark.py).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"threads must be an integer >= 1, got {n!r}")
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def make_network(hidden=256, seed=0):
    """The MLP, initialised from ``torch.manual_seed(seed)`` without touching the global generator."""
    if isinstance(hidden, bool) or not isinstance(hidden, int) or hidden < 1:
        raise ValueError(f"hidden must be an integer >= 1, got {hidden!r}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return nn.Sequential(nn.Linear(1, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                             nn.Linear(hidden, ltv_system.N_PACKED))


def scaled_inputs(T):
    """The inputs ``[T, 1]``: steps 0..T-1 scaled to [-1, 1] with their min and max."""
    if T < 2:
        raise ValueError(f"T must be >= 2 to scale the inputs to [-1, 1], got {T}")
    t = torch.arange(T, dtype=torch.float32)[:, None]
    return 2.0 * (t - t.min()) / (t.max() - t.min()) - 1.0


def check_device(device):
    """A torch device that exists on this machine, or a ValueError naming the device."""
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be a torch device name such as 'cpu' or 'cuda', got {device!r}") from None
    available = {"cpu": lambda: True, "cuda": torch.cuda.is_available,
                 "mps": lambda: torch.backends.mps.is_available()}
    if parsed.type not in available or not available[parsed.type]():
        raise ValueError(f"device {device!r} is not available on this machine (use 'cpu')")
    return parsed


def train(network, targets, learning_rate, checkpoints, device="cpu", progress=False):
    """Full-batch Adam on the MSE between the network's outputs and ``targets [T, 20]``.

    Yields ``(steps, network, mse, mae)`` after ``steps`` updates for every entry of the strictly
    increasing ``checkpoints``; ``mse[s]`` and ``mae[s]`` (numpy, length ``steps + 1``) are the
    errors over all outputs of the network after s updates.
    """
    checkpoints = [int(c) for c in checkpoints]
    if not checkpoints or checkpoints[0] < 1 or any(b <= a for a, b in zip(checkpoints, checkpoints[1:])):
        raise ValueError(f"checkpoints must be strictly increasing integers >= 1, got {checkpoints}")
    if checkpoints[-1] > MAX_STEPS:
        raise ValueError(f"checkpoints: {checkpoints[-1]} steps is more than MAX_STEPS = {MAX_STEPS}")
    if not np.isfinite(learning_rate) or learning_rate <= 0:
        raise ValueError(f"learning_rate must be finite and > 0, got {learning_rate!r}")
    device = check_device(device)
    network = network.to(device)
    x = scaled_inputs(targets.shape[0]).to(device)
    y = torch.as_tensor(targets, dtype=torch.float32, device=device)
    optimiser = torch.optim.Adam(network.parameters(), lr=learning_rate)
    mse, mae = np.zeros(checkpoints[-1] + 1), np.zeros(checkpoints[-1] + 1)
    with tqdm(total=checkpoints[-1], desc="training", unit="step", disable=not progress, mininterval=0.5) as bar:
        step = 0
        for checkpoint in checkpoints:
            while True:
                error = network(x) - y
                loss = error.square().mean()
                mse[step], mae[step] = loss.item(), error.abs().mean().item()
                if step == checkpoint:
                    break
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                step += 1
                bar.update()
            yield checkpoint, network, mse[: step + 1].copy(), mae[: step + 1].copy()


def predicted_data(network, T, device="cpu"):
    """The network's predicted packed data of steps 0..T-1, ``[T, 20]`` (float64, not clipped)."""
    dtype = next(network.parameters()).dtype
    with torch.no_grad():
        return network(scaled_inputs(T).to(check_device(device), dtype)).cpu().double().numpy()


def checkpoint_path(out_dir, steps):
    """Where run_ltv_with_nn_predictions.py keeps the weights after ``steps`` updates: OUT_DIR/checkpoints/step_<n>.pt."""
    return Path(out_dir) / "checkpoints" / f"step_{steps:06d}.pt"


def save_weights(network, path):
    """Write the network's ``state_dict`` atomically (temporary file, then rename)."""
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(network.state_dict(), tmp)
    tmp.replace(path)


def load_network(path, hidden=256):
    """A network with the weights at ``path``, read with ``weights_only=True``.

    A file that holds no state_dict of this network (damaged, cut short, of another width) is a
    ValueError naming it.
    """
    network = make_network(hidden)
    try:
        network.load_state_dict(torch.load(path, weights_only=True, map_location="cpu"))
    except Exception as error:  # torch reports such files as RuntimeError, EOFError, KeyError, UnpicklingError...
        reason = (str(error).strip().splitlines() or [""])[0][:80]
        raise ValueError(f"{path} holds no state_dict of this network ({type(error).__name__}: {reason})") from None
    return network
