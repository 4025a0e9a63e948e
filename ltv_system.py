"""The paper's linear time-varying (LTV) tracking problem, the data layout of any dimension, and
the prediction-error models.

Model (docs/spec.md, "System"). With ``dt = 0.1`` and ``s = t * dt`` for steps ``t = 0..T``::

    Q_t    = diag(1 + exp(-s), 1 + 0.05 s)     variant "bounded": diag(1 + exp(-s), 1 + 0.05 min(s, 20))
    R_t    = diag(1, 0.1 + exp(-s))            variant "paper-text": diag(1, 1 + exp(-s))
    xbar_t = (sin s, cos s)
    A_t    = [[cos s, sin s], [-sin s, cos s]]
    B_t    = diag(1, 0.1 + exp(-s))
    w_t    ~ N(0, 0.2^2) per entry, rows of default_rng(system_seed).normal(0, 0.2, (T, 2))

Dynamics, variant "published" (the default): forward Euler of the continuous model,
``x_{t+1} = x_t + dt (A_t x_t + B_t u_t + w_t)``; variant "paper-text":
``x_{t+1} = A_t x_t + B_t u_t + w_t``. Both are the discrete affine model
``x_{t+1} = Ad_t x_t + Bd_t u_t + c_t`` returned by :func:`discretize`.

Variant "bounded": the published system (forward Euler, the published R_t) with the growing
weight of Q_t stopped at its value at s = 20 (T = 200): 2. The published weight 1 + 0.05 s has no
upper bound, outside the uniform bounds mu I <= Q_t <= L I of Lin et al.'s assumptions
(``assumptions``); every other bound they assume holds for the published data already.

Any system of this form with n states and m inputs is an :class:`LTVSystem` of time-leading arrays
``Q [T+1, n, n]`` (``Q_T`` the true terminal cost), ``R [T, m, m]``, ``xbar [T+1, n]``,
``A [T, n, n]``, ``B [T, n, m]``, ``w [T, n]`` and the terminal data of a window that ends after
step t, ``Qf [T, n, n]``, ``xbarf [T, n]`` (by default those of step t + 1: ``Q[1:]``, ``xbar[1:]``).
True cost of a trajectory ``x [T+1, n]``, ``u [T, m]``::

    sum_{t<T} (x_t - xbar_t)' Q_t (x_t - xbar_t) + u_t' R_t u_t  +  (x_T - xbar_T)' Q_T (x_T - xbar_T)

Predicted data. The data of step t are the named fields ``Q, R, xbar, A, B, w, Qf, xbarf``; a
:class:`Layout` of (n, m) stores them as one flat vector per step (fields in that order, matrices
row-major) so that errors are added by column. The predicted data of an episode with horizon k is
every field with a window axis, ``Q [T, k, n, n]`` etc.: entry ``[t, j]`` is what the solve at
step t believes about step ``t + j``. A solve at t looks ``n_t = min(t + k, T) - t`` steps ahead,
so entries with ``j >= n_t`` do not exist; only the terminal fields of the last predicted step
``j = n_t - 1`` enter a solve. :class:`Predictions` holds a batch of such episodes as "per-step
data plus scaled unit errors" and hands solvers the named fields of one window offset j at a time.

The published 20-entry packed vector (:func:`pack`, :func:`unpack`; Q, R and terminal-Q diagonals,
A and B row-major, for n = m = 2 only) is the network's output layout (``nn_prediction``)::

    [0:2]   Q diagonal          [10:14] B, all entries row-major
    [2:4]   R diagonal          [14:16] w
    [4:6]   xbar                [16:18] terminal Q diagonal (data of step tau + 1)
    [6:10]  A, row-major        [18:20] terminal xbar       (data of step tau + 1)

Prediction errors are drawn in the published order (docs/spec.md, "Prediction errors"): per solve, per
predicted step, the perturbed entries in the order of the fields above (:data:`NOISE_TYPES`).
"""

from dataclasses import dataclass

import numpy as np

DT = 0.1  # system time step of the continuous model [s]
DISTURBANCE_STD = 0.2  # standard deviation of each entry of w_t
VARIANTS = ("published", "paper-text", "bounded")
EULER_VARIANTS = ("published", "bounded")  # the variants discretized by forward Euler
BOUNDED_S = 20.0  # variant "bounded": the weight 1 + 0.05 s of Q_t stops at this s (T = 200)
NOISE_TYPES = ("none", "disturbance", "full")
N_PACKED = 20  # entries of the published packed vector (n = m = 2)
CLIP_MIN = 1e-6  # predicted Q, R and terminal-Q diagonals are clipped below at this value
FIELDS = ("Q", "R", "xbar", "A", "B", "w", "Qf", "xbarf")  # the data of one step, in layout and draw order

# Slices of the packed vector.
Q_DIAG, R_DIAG, XBAR, A_FLAT, B_FLAT, W, QF_DIAG, XBARF = (
    slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 10), slice(10, 14), slice(14, 16),
    slice(16, 18), slice(18, 20),
)


@dataclass(frozen=True)
class Layout:
    """The flat vector of one step's named fields for n states and m inputs.

    Fields in the order of :data:`FIELDS`, each flattened row-major: ``Q [n, n]``, ``R [m, m]``,
    ``xbar [n]``, ``A [n, n]``, ``B [n, m]``, ``w [n]``, ``Qf [n, n]``, ``xbarf [n]``.
    """

    n: int
    m: int

    def __post_init__(self):
        check_int("n", self.n, 1)
        check_int("m", self.m, 1)
        n, m = self.n, self.m
        shapes = {"Q": (n, n), "R": (m, m), "xbar": (n,), "A": (n, n), "B": (n, m), "w": (n,), "Qf": (n, n),
                  "xbarf": (n,)}
        sizes = [int(np.prod(shapes[f])) for f in FIELDS]
        starts = np.concatenate([[0], np.cumsum(sizes)])
        object.__setattr__(self, "shapes", shapes)
        object.__setattr__(self, "slices", {f: slice(int(a), int(b)) for f, a, b in zip(FIELDS, starts, starts[1:])})
        object.__setattr__(self, "size", int(starts[-1]))
        # The diagonals of Q, R and Qf, each a strided slice of the flat vector (row-major).
        diagonals = [slice(self.slices[f].start, self.slices[f].stop, shapes[f][0] + 1) for f in ("Q", "R", "Qf")]
        object.__setattr__(self, "diagonals", diagonals)

    def index(self, field, entry):
        """The flat position of ``field[entry]``."""
        return self.slices[field].start + int(np.ravel_multi_index(entry, self.shapes[field]))

    def columns(self, entries):
        """Flat positions of ``(field, entry)`` pairs, in their order."""
        return np.array([self.index(f, e) for f, e in entries], dtype=int)

    def flatten(self, fields):
        """Named fields (leading axes ``[...]``) as flat vectors ``[..., size]``."""
        lead = np.shape(fields["w"])[:-1]
        return np.concatenate([np.reshape(np.broadcast_to(fields[f], lead + self.shapes[f]), lead + (-1,))
                               for f in FIELDS], axis=-1)

    def fields(self, z):
        """The named fields of flat vectors ``z [..., size]`` (views)."""
        lead = z.shape[:-1]
        return {f: z[..., self.slices[f]].reshape(lead + self.shapes[f]) for f in FIELDS}

    def draw_entries(self, noise_type):
        """The entries the published error model perturbs, in draw order (docs/spec.md): "disturbance" w;
        "full" the Q and R diagonals, xbar, all of A, the diagonal of B, w, the terminal-Q diagonal
        and the terminal xbar. For n = m = 2 the 18 draws of the published code."""
        check_choice("noise_type", noise_type, NOISE_TYPES)
        if noise_type == "none":
            return []
        if noise_type == "disturbance":
            return self.entries("w")
        return (self.entries("Q", diagonal=True) + self.entries("R", diagonal=True) + self.entries("xbar")
                + self.entries("A") + self.entries("B", diagonal=True) + self.entries("w")
                + self.entries("Qf", diagonal=True) + self.entries("xbarf"))

    def entries(self, field, diagonal=False):
        """Every ``(field, entry)`` of a field in row-major order, or of the diagonal of a matrix."""
        shape = self.shapes[field]
        if diagonal:
            return [(field, (i, i)) for i in range(min(shape))]
        return [(field, entry) for entry in np.ndindex(shape)]


@dataclass(frozen=True)
class LTVSystem:
    """True problem data of one episode (time-leading arrays; module docstring).

    Shapes are checked on construction: a ValueError names the field that does not fit, or a
    cost matrix that is not symmetric, Q and Qf positive semidefinite, R positive definite.
    """

    Q: np.ndarray  # [T+1, n, n] stage cost of the state; Q[T] is the true terminal cost
    R: np.ndarray  # [T, m, m] stage cost of the input
    xbar: np.ndarray  # [T+1, n] reference state
    A: np.ndarray  # [T, n, n] state matrix (of the continuous model for the variant "published")
    B: np.ndarray  # [T, n, m] input matrix
    w: np.ndarray  # [T, n] disturbance
    variant: str
    system_seed: int
    Qf: np.ndarray = None  # [T, n, n] terminal cost of a window ending after step t (default Q[1:])
    xbarf: np.ndarray = None  # [T, n] its reference (default xbar[1:])

    def __post_init__(self):
        check_choice("variant", self.variant, VARIANTS)
        fields = {f: np.asarray(getattr(self, f), dtype=float) for f in ("Q", "R", "xbar", "A", "B", "w")}
        if fields["w"].ndim != 2:
            raise ValueError(f"w must have shape [T, n], got {fields['w'].shape}")
        T, n = fields["w"].shape
        check_int("T", T, 1)
        if fields["B"].ndim != 3:
            raise ValueError(f"B must have shape [T, n, m], got {fields['B'].shape}")
        m = fields["B"].shape[-1]
        for f in ("Qf", "xbarf"):
            value = getattr(self, f)
            default = {"Qf": fields["Q"][1:], "xbarf": fields["xbar"][1:]}[f]
            fields[f] = default if value is None else np.asarray(value, dtype=float)
        expected = {"Q": (T + 1, n, n), "R": (T, m, m), "xbar": (T + 1, n), "A": (T, n, n), "B": (T, n, m),
                    "Qf": (T, n, n), "xbarf": (T, n)}
        for f, shape in expected.items():
            if fields[f].shape != shape:
                raise ValueError(f"{f} must have shape {list(shape)} (T = {T}, n = {n} from w, m = {m} from B), "
                                 f"got {list(fields[f].shape)}")
        for f, array in fields.items():
            check_finite(f, array)
        for f, strict in (("Q", False), ("R", True), ("Qf", False)):
            _check_cost_matrix(f, fields[f], strict)
        for f, array in fields.items():
            object.__setattr__(self, f, array)

    @property
    def T(self):
        return self.w.shape[0]

    @property
    def layout(self):
        return Layout(self.w.shape[1], self.B.shape[-1])


def _check_cost_matrix(name, M, strict):
    """Raise unless every ``M[t]`` is symmetric and positive (semi)definite."""
    scale = max(1.0, float(np.abs(M).max()))
    asymmetric = np.abs(M - np.swapaxes(M, -1, -2)).max(axis=(-2, -1)) > 1e-12 * scale
    if asymmetric.any():
        raise ValueError(f"{name} must be symmetric, but {name}[{int(np.argmax(asymmetric))}] is not")
    lowest = np.linalg.eigvalsh(M)[..., 0]
    bad = lowest <= 0 if strict else lowest < -1e-12 * scale
    if bad.any():
        t = int(np.argmax(bad))
        kind = "positive definite" if strict else "positive semidefinite"
        raise ValueError(f"{name} must be {kind}, but {name}[{t}] has the eigenvalue {lowest[t]:.3g}")


def check_choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def check_int(name, value, low, high=None):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be {allowed}, got {value}")


def check_finite(name, array):
    """Raise if ``array`` holds NaN or infinity."""
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got non-finite entries")


def check_noise_strength(noise_strength):
    eps = np.asarray(noise_strength, dtype=float)
    if not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise ValueError(f"noise_strength must be finite and >= 0, got {noise_strength!r}")
    return eps


def make_system(T, system_seed=100, variant="published"):
    """The paper's LTV system for an episode of ``T`` steps (docs/spec.md, "System")."""
    check_int("T", T, 1)
    check_int("system_seed", system_seed, 0)
    check_choice("variant", variant, VARIANTS)
    s = np.arange(T + 1) * DT
    one = np.ones_like(s)
    r2 = 1.0 + np.exp(-s) if variant == "paper-text" else 0.1 + np.exp(-s)
    q2 = 1.0 + 0.05 * (np.minimum(s, BOUNDED_S) if variant == "bounded" else s)
    Q = _diag(1.0 + np.exp(-s), q2)
    R = _diag(one, r2)[:T]
    xbar = np.stack([np.sin(s), np.cos(s)], axis=-1)
    A = np.stack([np.stack([np.cos(s), np.sin(s)], -1), np.stack([-np.sin(s), np.cos(s)], -1)], -2)[:T]
    B = _diag(one, 0.1 + np.exp(-s))[:T]
    # One call for all T rows: the w of a shorter episode is a prefix of a longer one's.
    w = np.random.default_rng(system_seed).normal(0.0, DISTURBANCE_STD, size=(T, 2))
    return LTVSystem(Q=Q, R=R, xbar=xbar, A=A, B=B, w=w, variant=variant, system_seed=system_seed)


def _diag(a, b):
    out = np.zeros(np.shape(a) + (2, 2))
    out[..., 0, 0], out[..., 1, 1] = a, b
    return out


def discretize(A, B, w, variant):
    """The discrete affine model ``x+ = Ad x + Bd u + c`` of continuous data (any leading shape)."""
    if variant in EULER_VARIANTS:
        return np.eye(A.shape[-1]) + DT * A, DT * B, DT * w
    check_choice("variant", variant, VARIANTS)
    return A, B, w


def step(system, t, x, u):
    """True next state from state ``x [..., n]`` and input ``u [..., m]`` at step t."""
    Ad, Bd, c = discretize(system.A[t], system.B[t], system.w[t], system.variant)
    return x @ Ad.T + u @ Bd.T + c


def next_states(system, x, u):
    """True next states ``[..., T, n]`` of every step of trajectories ``x [..., T+1, n]``, ``u [..., T, m]``: row t is
    ``Ad_t x_t + Bd_t u_t + c_t`` (:func:`step` of every t at once)."""
    Ad, Bd, c = discretize(system.A, system.B, system.w, system.variant)
    return (np.einsum("tij,...tj->...ti", Ad, x[..., :-1, :]) + np.einsum("tij,...tj->...ti", Bd, u) + c)


def read_only(value):
    """``value`` with every numpy array it holds made read-only, in place, and returned.

    Arrays in the attributes of dataclasses (their fields and what ``__post_init__`` derived), dicts,
    lists and tuples are reached, and the arrays they view: a view of a read-only array cannot be
    made writeable again, so what a plug-in is handed cannot be written through, and a write raises
    numpy's ``ValueError`` ("... is read-only").
    """
    if isinstance(value, np.ndarray):
        array = value
        while isinstance(array, np.ndarray):
            array.flags.writeable = False
            array = array.base
    elif isinstance(value, dict):
        for item in value.values():
            read_only(item)
    elif isinstance(value, (list, tuple)):
        for item in value:
            read_only(item)
    elif hasattr(value, "__dataclass_fields__"):
        for item in vars(value).values():
            read_only(item)
    return value


def trajectory_cost(system, x, u):
    """True cost of trajectories ``x [..., T+1, n]``, ``u [..., T, m]``; returns ``[...]``.

    Non-finite states (a diverged closed loop) give a non-finite cost rather than an error.
    """
    T, (n, m) = system.T, (system.layout.n, system.layout.m)
    if np.shape(x)[-2:] != (T + 1, n) or np.shape(u)[-2:] != (T, m):
        raise ValueError(f"x must have shape [..., {T + 1}, {n}] and u [..., {T}, {m}], "
                         f"got {np.shape(x)} and {np.shape(u)}")
    e = x - system.xbar
    stage = np.einsum("...ti,tij,...tj->...", e[..., :-1, :], system.Q[:-1], e[..., :-1, :])
    effort = np.einsum("...ti,tij,...tj->...", u, system.R, u)
    terminal = np.einsum("...i,ij,...j->...", e[..., -1, :], system.Q[-1], e[..., -1, :])
    return stage + effort + terminal


def period_costs(system, x, u, period):
    """True cost of every period of ``period`` steps of trajectories ``x [..., T+1, n]``, ``u [..., T, m]``:
    ``[..., ceil(T / period)]``, the last period (shorter if ``period`` does not divide T) with the terminal term.

    The stage costs of :func:`trajectory_cost` summed per period: the periods add up to its cost to round-off.
    """
    T = system.T
    e = x - system.xbar
    stage = (np.einsum("...ti,tij,...tj->...t", e[..., :-1, :], system.Q[:-1], e[..., :-1, :])
             + np.einsum("...ti,tij,...tj->...t", u, system.R, u))  # [..., T]
    out = np.add.reduceat(stage, np.arange(0, T, period), axis=-1)
    out[..., -1] += np.einsum("...i,ij,...j->...", e[..., -1, :], system.Q[-1], e[..., -1, :])
    return out


def step_data(system):
    """True data of steps ``0..T-1`` as flat vectors of ``system.layout``, ``[T, size]``."""
    return system.layout.flatten({"Q": system.Q[:-1], "R": system.R, "xbar": system.xbar[:-1], "A": system.A,
                                  "B": system.B, "w": system.w, "Qf": system.Qf, "xbarf": system.xbarf})


def from_step_data(z, layout, variant, system_seed=0):
    """The system whose :func:`step_data` is ``z [T, layout.size]`` (the inverse of step_data).

    The true terminal cost and reference, ``Q[T]`` and ``xbar[T]``, are the terminal entries of the
    last step (as in every system this module makes, where ``Qf = Q[1:]``).
    """
    d = layout.fields(np.asarray(z, dtype=float))
    return LTVSystem(Q=np.concatenate([d["Q"], d["Qf"][-1:]]), R=d["R"],
                     xbar=np.concatenate([d["xbar"], d["xbarf"][-1:]]), A=d["A"], B=d["B"], w=d["w"],
                     variant=variant, system_seed=system_seed, Qf=d["Qf"], xbarf=d["xbarf"])


# --- the published packed vector (n = m = 2) -----------------------------------------------


def pack(Q, R, xbar, A, B, w, Qf, xbarf):
    """Pack per-step data (matrices ``[..., 2, 2]``, vectors ``[..., 2]``) into ``[..., 20]``."""
    lead = np.shape(w)[:-1]
    return np.concatenate([
        np.diagonal(Q, axis1=-2, axis2=-1), np.diagonal(R, axis1=-2, axis2=-1), xbar,
        np.reshape(A, lead + (4,)), np.reshape(B, lead + (4,)), w,
        np.diagonal(Qf, axis1=-2, axis2=-1), xbarf,
    ], axis=-1)


def unpack(z):
    """Inverse of :func:`pack`: a dict of ``Q, R, xbar, A, B, w, Qf, xbarf`` from ``[..., 20]``."""
    lead = z.shape[:-1]
    return {
        "Q": _diag(z[..., 0], z[..., 1]), "R": _diag(z[..., 2], z[..., 3]), "xbar": z[..., XBAR],
        "A": z[..., A_FLAT].reshape(lead + (2, 2)), "B": z[..., B_FLAT].reshape(lead + (2, 2)),
        "w": z[..., W], "Qf": _diag(z[..., 16], z[..., 17]), "xbarf": z[..., XBARF],
    }


def packed_data(system):
    """True data of steps ``0..T-1`` packed as ``[T, 20]`` (the network's targets; n = m = 2)."""
    if (system.layout.n, system.layout.m) != (2, 2):
        raise ValueError(f"the packed layout has 2 states and 2 inputs, the system has "
                         f"{system.layout.n} and {system.layout.m}")
    return pack(system.Q[:-1], system.R, system.xbar[:-1], system.A, system.B, system.w, system.Qf, system.xbarf)


def from_packed(z):
    """Packed data ``[..., 20]`` (a network's output) as flat vectors of the (2, 2) layout."""
    return Layout(2, 2).flatten(unpack(z))


def window_lengths(T, k):
    """``n_t = min(t + k, T) - t``: the number of steps the solve at step t looks ahead."""
    return np.minimum(np.arange(T) + k, T) - np.arange(T)


BLOCK_BYTES = 2**28  # at most this much drawn error data is held at once (:meth:`Predictions.blocks`)
# A backward sweep works on arrays of one float per episode and solve of its block: with at most this many
# (episode, solve) pairs a block (:meth:`Predictions.blocks`, ``max_pairs``), each is 64 KB and stays in the
# core's cache (a batch of 1000 episodes at T = 100 otherwise sweeps arrays of 800 KB; docs/speed.md).
SWEEP_PAIRS = 2**13


@dataclass(frozen=True)
class Predictions:
    """Predicted window data of a batch of episodes with horizon k.

    ``predicted[..., t, j, :] = clip(base[..., min(t + j, T - 1), :] + scale[...] * errors[..., t, j, :])``:
    per-step data ``base [..., T, layout.size]`` (flat vectors of ``layout``: the true data for the
    noise models, a network's output for learned predictors) plus scaled unit errors (or none),
    with the Q, R and terminal-Q diagonals clipped below at ``CLIP_MIN``. ``errors``: an array
    ``[..., T, k, size]``, or an error source (:class:`ErrorDraws`, ``noise_models``) that draws
    them a block of solves at a time. The leading axes of ``base``, ``scale`` and ``errors``
    broadcast to the batch shape. Solvers read one block of solves (:meth:`blocks`,
    :meth:`block`) and in it the named fields of one window offset j at a time, so the full
    ``[..., T, k, size]`` array is never built for a batch.
    """

    base: np.ndarray
    k: int
    layout: Layout
    errors: object = None
    scale: np.ndarray = 0.0

    def __post_init__(self):
        base = np.asarray(self.base, dtype=float)
        size = self.layout.size
        if base.ndim < 2 or base.shape[-1] != size:
            raise ValueError(f"base must have shape [..., T, {size}] (the layout of n = {self.layout.n}, "
                             f"m = {self.layout.m}), got {base.shape}")
        check_finite("base", base)
        check_int("k", self.k, 1, base.shape[-2])
        scale = check_noise_strength(self.scale)
        if self.errors is not None and not isinstance(self.errors, np.ndarray):
            if (self.errors.T, self.errors.k) != (base.shape[-2], self.k):
                raise ValueError(f"errors are drawn for T={self.errors.T}, k={self.errors.k}, "
                                 f"the predictions have T={base.shape[-2]}, k={self.k}")
        elif self.errors is not None:
            expected = (base.shape[-2], self.k, size)
            if self.errors.shape[-3:] != expected:
                raise ValueError(f"errors must have shape [..., {expected}], got {self.errors.shape}")
            check_finite("errors", self.errors)
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "scale", scale)
        # The data the errors do not touch is the clipped base: clipped here once, not per offset.
        object.__setattr__(self, "_clipped_base", clip(base.copy(), self.layout))

    @property
    def T(self):
        return self.base.shape[-2]

    @property
    def solves(self):
        return np.arange(self.T)

    @property
    def _drawn(self):
        return self.errors is not None and not isinstance(self.errors, np.ndarray)

    @property
    def batch_shape(self):
        shapes = [self.base.shape[:-2], self.scale.shape]
        if self._drawn:
            shapes.append(self.errors.batch_shape)
        elif self.errors is not None:
            shapes.append(self.errors.shape[:-3])
        return np.broadcast_shapes(*shapes)

    def block(self, t0, t1):
        """The predictions of the solves ``t0..t1-1`` (:class:`PredictionBlock`)."""
        if self._drawn:
            columns, values = self.errors.columns, self.errors.solves(t0, t1)
        elif self.errors is not None:
            columns, values = slice(0, self.layout.size), self.errors[..., t0:t1, :, :]
        else:
            columns, values = None, None
        return PredictionBlock(self.base, self._clipped_base, self.k, self.layout, t0, t1, columns, values,
                               self.scale, self.batch_shape)

    def blocks(self, max_bytes=None, max_pairs=None):
        """:meth:`block` of consecutive ranges of solves covering ``0..T-1``, in order.

        Errors that are drawn on demand are held for at most ``max_bytes`` (default
        :data:`BLOCK_BYTES`) at a time, at least one solve's; errors given as an array, or none,
        come as one block. ``max_pairs``: also at most this many (episode, solve) pairs a block
        (at least one solve; :data:`SWEEP_PAIRS`), or no such bound (None).
        """
        size, max_bytes = self.T, BLOCK_BYTES if max_bytes is None else max_bytes
        if self._drawn:
            width = self.errors.columns.stop - self.errors.columns.start
            per_solve = 8 * self.k * width * int(np.prod(self.errors.batch_shape))
            size = int(np.clip(max_bytes // max(per_solve, 1), 1, self.T))
        if max_pairs is not None:
            size = max(1, min(size, max_pairs // max(int(np.prod(self.batch_shape)), 1)))
        for t0 in range(0, self.T, size):
            yield self.block(t0, min(t0 + size, self.T))

    def offset(self, j):
        """Predicted fields of step ``t + j`` for the solves ``t = 0..T-j-1``: ``[*batch_shape, T-j, ...]``."""
        return self.block(0, self.T).offset(j)

    def last_step(self):
        """Predicted fields of the last step of every solve's window, ``t + n_t - 1``: ``[*batch_shape, T, ...]``."""
        return self.block(0, self.T).last_step()

    def dense(self):
        """The whole predicted data, fields ``[*batch_shape, T, k, ...]``, NaN where ``j >= n_t``."""
        block = self.block(0, self.T)
        out = np.full(self.batch_shape + (self.T, self.k, self.layout.size), np.nan)
        for j in range(self.k):
            out[..., : self.T - j, j, :] = block.flat_offset(j)
        return self.layout.fields(out)


@dataclass(frozen=True)
class PredictionBlock:
    """The predictions of the solves ``t0..t1-1`` of a :class:`Predictions` (its :meth:`~Predictions.block`).

    ``values [..., t1-t0, k, C]``: the unit errors of these solves in the layout ``columns`` (a
    slice of C columns), or None for no error.
    """

    base: np.ndarray
    clipped_base: np.ndarray  # ``base`` with the diagonals clipped: the data outside ``columns``
    k: int
    layout: Layout
    t0: int
    t1: int
    columns: slice
    values: np.ndarray
    scale: np.ndarray
    batch_shape: tuple

    @property
    def T(self):
        return self.base.shape[-2]

    @property
    def solves(self):
        return np.arange(self.t0, self.t1)

    def active(self, j):
        """How many of the block's solves reach window offset j (``j < n_t``): the first ones."""
        return int(np.clip(min(self.t1, self.T - j) - self.t0, 0, self.t1 - self.t0))

    def flat_offset(self, j):
        """:meth:`offset` as flat vectors ``[*batch_shape, active, size]``."""
        active = self.active(j)
        rows = slice(self.t0 + j, self.t0 + j + active)
        shape = self.batch_shape + (active, self.layout.size)
        if self.values is None:
            return np.broadcast_to(self.clipped_base[..., rows, :], shape).copy()
        c = self.columns
        z = np.empty(shape)
        z[..., : c.start] = self.clipped_base[..., rows, : c.start]
        z[..., c.stop:] = self.clipped_base[..., rows, c.stop:]
        np.multiply(self.scale[..., None, None], self.values[..., :active, j, :], out=z[..., c])
        z[..., c] += self.base[..., rows, c]
        return clip(z, self.layout, c)

    def offset(self, j):
        """Predicted fields of step ``t + j`` for the block's first :meth:`active` solves: ``[*batch_shape, active, ...]``."""
        return self.layout.fields(self.flat_offset(j))

    def last_step(self):
        """Predicted fields of the last step ``t + n_t - 1`` of every solve of the block: ``[*batch_shape, t1-t0, ...]``."""
        n = window_lengths(self.T, self.k)[self.t0: self.t1]
        rows = np.arange(self.t1 - self.t0)
        z = np.broadcast_to(self.base[..., self.t0 + rows + n - 1, :],
                            self.batch_shape + (rows.size, self.layout.size)).copy()
        if self.values is not None:
            z[..., self.columns] += self.scale[..., None, None] * self.values[..., rows, n - 1, :]
        return self.layout.fields(clip(z, self.layout))


def clip(z, layout, columns=slice(None)):
    """Clip the Q, R and terminal-Q diagonals of flat data (those in ``columns``) below at CLIP_MIN, in place."""
    start, stop, _ = columns.indices(layout.size)
    for diagonal in layout.diagonals:
        first = diagonal.start + diagonal.step * max(0, -(-(start - diagonal.start) // diagonal.step))
        inside = slice(first, min(diagonal.stop, stop), diagonal.step)
        np.maximum(z[..., inside], CLIP_MIN, out=z[..., inside])
    return z
