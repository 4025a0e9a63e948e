"""Online controllers that choose a horizon, or a trust in the predictions, as they run: the registry and the interface.

``--controllers=<name>,...`` names controllers of :data:`REGISTRY` (``fixed`` stands for
``fixed-<k>`` of every k of HORIZONS, ``all`` for every one that runs on the system and the
predictions: :func:`with_every`) or, for a controller of one's own, the import path of its
class, ``--controllers=mypackage.mymodule:MyController`` (importable from ``sys.path`` or the
current folder, like a system). Each name is one row per episode in the results.

The episodes a controller plays are of one of three kinds (:data:`KINDS`), set by the system and
the predictions, not by the controller:

- ``"plant"``: a time-invariant LQ system with the DARE terminal cost (the GAPS/BAPS benchmark):
  ``plant.Episode`` (the plant, the true ``w [T, n]``, the predicted ``what [T, K, n]``), one
  noise seed at a time; the outcome a ``plant.Outcome`` (states, inputs, horizon and trusts at
  ``plant.trace_times``);
- ``"windows"``: a time-varying system (the paper's), on its own MPC windows: ``windows.Episode``,
  one episode of every noise seed at once (the fixed horizons' runs, the predictions of the
  longest horizon ``longest``, the system and OPT); the outcome a ``windows.Outcome`` (every
  seed's states and inputs, the horizon in force);
- ``"network"``: a network's predictions, the same whichever solve asks: ``network.Episode``
  (the predicted data, the gains of every horizon); the outcome a ``network.Outcome`` (states,
  inputs, the horizon in force).

What a controller is handed is read-only (``ltv_system.read_only``: the true data, OPT, the
predictions, the fixed horizons' runs); a write into it stops the run with one line naming the
controller. An outcome holds the states ``x`` (from x_0 = 0) and inputs ``u`` the controller
played; the bench checks that each state follows from the one before and its input under the true
dynamics (:func:`applied`) and computes the cost, the regret and the divergence flag itself. Its
``extra`` columns are the controller's own and may not be named like the bench's (:func:`row`).

A controller is a class with, ``context`` a :class:`Context`::

    refuse(name, context)      classmethod: None if the controller runs on this kind, system and these
                               predictions, else why not, one line (the script prints
                               "CONTROLLERS: '<name>' <reason>" and stops before any work)
    __init__(name, context)    one player per batch of seeds (plant: one seed; windows: every seed);
                               it plays that batch's EPISODES one after another, keeping what it learned
    run(episode, played)       the outcome of one episode; ``played``: {name: outcome} of the
                               controllers that ran before it on the same episode
    USES                       optional: names of controllers whose outcome of the episode it reads
                               from ``played`` (run first, without rows of their own if not asked for);
                               or a classmethod ``uses(context)`` naming them for a context (hedge's
                               candidates: those that run there)
    finish(kept)               optional: the outcomes of every episode of the batch, from what ``run``
                               returned of each (a choice in hindsight: best-fixed)
    PLAYS_GAINS                optional, windows: True if it plays the fixed horizons' MPC gains
                               (``windows.Episode.gains``, ``published``)
    READS_LAWS                 optional, windows: True if it reads the affine laws the others applied
                               (``windows.Outcome.law``, hedge)
    PARAMETERS                 optional: its own settings, name -> default (the script takes them as
                               --name=value when it is named in CONTROLLERS)
    inputs                     optional: the names of its settings that name files or finished folders
                               it reads ("": not used); their fingerprints are part of the study's
                               (``experiment.run_inputs``: hedge's COMPUTE_SECONDS)

The built-in ones are ``builtin``'s (one method per kind they run). A controller never draws
predictions itself: it reads them from its episode, which the kind's bench built from
``context.predictions``. Adding a built-in controller is one class and one line below.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from harness import config
import ltv_system

REGISTRY = {  # name -> import path of its class
    "fixed": "controllers.builtin:Fixed",
    "best-fixed": "controllers.builtin:BestFixed",
    "baps": "controllers.builtin:Baps",
    "gaps": "controllers.builtin:Gaps",
    "gaps-final": "controllers.builtin:GapsFinal",
    "self-tuning-lambda": "controllers.builtin:SelfTuningLambda",
    "oracle-statistics": "controllers.builtin:OracleStatistics",
    "plugin-horizon": "controllers.builtin:PluginHorizon",
    "least-squares": "controllers.builtin:LeastSquares",
    "averaged": "controllers.builtin:Averaged",
    "corrected": "controllers.builtin:Corrected",
    "bootstrap-horizon": "controllers.builtin:BootstrapHorizon",
    "hedge": "controllers.builtin:Hedge",
    "adaptive-hedge": "controllers.builtin:AdaptiveHedge",
}
KINDS = {  # kind of episode -> import path of its bench (the episodes, and the rows of their outcomes)
    "plant": "controllers.plant:Bench",
    "windows": "controllers.windows:Bench",
    "network": "controllers.network:Bench",
}
INTERFACE = ("refuse", "run")  # what every controller class has
# A state a controller reports may differ from the one its inputs give under the true dynamics by this fraction of
# the largest state of its trajectory (round-off: the closed loops are computed in other orders than one step at a time).
STATE_TOLERANCE = 1e-6


@dataclass
class Context:
    """What a controller and its bench are told of a run: the kind, the settings, the system and the predictions.

    ``settings``: the script's settings as the system reads them (HORIZONS, SEEDS, EPISODES,
    SYSTEM, BACKEND, TERMINAL_COST, NOISE_TYPES, ...). ``predictions``: where the predictions come
    from, the only way in: ``predictions(system, k, seeds, episode)`` (``ltv_system.Predictions``
    of batch [1, 1, S]), ``disturbances(system, K, seed, episode)`` (``what [T, K, n]``),
    ``base(T)`` (a network's predicted data), ``check_statistics()`` and ``statistics(K, n)``
    (the second moments of w and of the errors, or ValueError saying what is missing).
    ``labels``: the chunk's columns of a row (noise setting and strength, or checkpoint).
    """

    kind: str
    settings: dict
    predictions: object
    make_system: object  # () -> the true data of EPISODE_LENGTH steps (ltv_system.LTVSystem)
    solve_opt: object  # system -> its OPT (mpc.Opt), the system's own
    run_online: object  # (system, predictions) -> mpc.Rollout of the system's own online MPC
    time_invariant: str = None  # why the system is not a time-invariant plant (None: it is one)
    labels: dict = None
    next_states: object = ltv_system.next_states  # (system, x, u) -> the true next state of every step [..., T, n]

    @property
    def horizons(self):
        return tuple(self.settings["HORIZONS"])

    @cached_property
    def system(self):
        return self.make_system()

    @cached_property
    def opt(self):
        return self.solve_opt(self.system)


def applied(name, outcome, shapes, next_states):
    """``(x, u)``: the states and inputs of controller ``name``'s ``outcome``, checked before the bench measures them.

    ``shapes``: those of ``x [..., T+1, n]`` and ``u [..., T, m]``; ``next_states(x, u)``: the true next
    state of every step. The states start at x_0 = 0 and each follows from the one before and its
    input (to :data:`STATE_TOLERANCE` of the trajectory's largest state; a trajectory that is not
    finite is a divergence, flagged by its cost). Else a ``config.ConfigError`` naming the
    controller (one line; the sweep keeps its finished chunks): the bench computes every cost from
    these arrays, never from what a controller says it cost.
    """
    where = f"CONTROLLERS {name!r}"
    try:
        x, u = np.asarray(outcome.x, dtype=float), np.asarray(outcome.u, dtype=float)
    except (AttributeError, TypeError, ValueError) as error:
        raise config.ConfigError(f"{where}: its outcome must hold the states x and inputs u it played as arrays of "
                                 f"numbers ({type(error).__name__}: {error})") from None
    if (x.shape, u.shape) != tuple(shapes):
        raise config.ConfigError(f"{where}: its outcome has x of shape {x.shape} and u {u.shape}; the episode's are "
                                 f"x {shapes[0]} (from x_0 = 0) and u {shapes[1]}")
    if np.any(x[..., 0, :] != 0.0):
        raise config.ConfigError(f"{where}: its states do not start at x_0 = 0")
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(x).all(axis=(-2, -1)) & np.isfinite(u).all(axis=(-2, -1))
        true = next_states(x, u)
        off = np.where(finite, np.abs(x[..., 1:, :] - true).max(axis=(-2, -1), initial=0.0), 0.0)
        scale = np.maximum(np.abs(x).max(axis=(-2, -1)), np.abs(true).max(axis=(-2, -1), initial=0.0))
        wrong = finite & (off > STATE_TOLERANCE * scale)
    if np.any(wrong):
        first = np.unravel_index(np.argmax(wrong), wrong.shape)
        raise config.ConfigError(f"{where}: its states do not follow from its inputs under the true dynamics (batch "
                                 f"entry {first if first else 0}: off by {float(off[first]):.3g}, its largest state "
                                 f"{float(scale[first]):.3g}); report the states the applied inputs give")
    return x, u


def row(name, columns, extra):
    """A results row: the bench's ``columns`` and the controller's own ``extra`` ones (a dict, or None).

    The bench's columns are the bench's alone: an extra column of the same name is a ``config.ConfigError``
    naming the controller and the column.
    """
    extra = {} if extra is None else extra
    if not isinstance(extra, dict):
        raise config.ConfigError(f"CONTROLLERS {name!r}: its outcome's extra columns must be a dict, got "
                                 f"{type(extra).__name__}")
    clash = sorted(set(extra) & set(columns))
    if clash:
        raise config.ConfigError(f"CONTROLLERS {name!r}: its extra columns {', '.join(map(repr, clash))} are the bench's "
                                 "own (measured by the bench, never by a controller); name them otherwise")
    return {**columns, **extra}


def find(name):
    """The class of a controller name: ``fixed-<k>``, a key of :data:`REGISTRY` or an import path ``module:Class``."""
    path = REGISTRY["fixed" if name.startswith("fixed-") else name] if ":" not in name else name
    module, _, attribute = path.partition(":")
    cls = config.plug_in(f"CONTROLLERS: {name!r} is not an importable controller class: loading {path!r}",
                         lambda: getattr(config.load(module), attribute))
    missing = [part for part in INTERFACE if not callable(getattr(cls, part, None))]
    if missing:
        raise ValueError(f"CONTROLLERS: {name!r} lacks {', '.join(missing)} of the controller interface "
                         "(see controllers/__init__.py)")
    return cls


def expand(names, horizons):
    """CONTROLLERS with "fixed" replaced by ``fixed-<k>`` for every k of HORIZONS, in order, once each."""
    out = []
    for name in names:
        for one in ([f"fixed-{k}" for k in horizons] if name == "fixed" else [name]):
            if one not in out:
                out.append(one)
    return out


def check(names, horizons):
    """Raise ValueError naming CONTROLLERS for a name that is not a controller of HORIZONS."""
    if not names:
        raise ValueError("CONTROLLERS must not be empty")
    if len(set(names)) != len(names):
        raise ValueError(f"CONTROLLERS has duplicated names: {names}")
    for name in names:
        if name.startswith("fixed-"):
            k = name[len("fixed-"):]
            if not (k.isdigit() and int(k) in horizons):
                raise ValueError(f"CONTROLLERS: {name!r} is not fixed-<k> with k one of HORIZONS {tuple(horizons)}")
        elif ":" in name:
            find(name)
        elif name not in REGISTRY:
            raise ValueError(f"CONTROLLERS: {name!r} is not one of {', '.join(REGISTRY)}, fixed-<k> or an import "
                             "path module:Class")


def bench_class(context):
    """The class of the bench of the context's kind, ``KINDS[context.kind]``."""
    module, _, attribute = KINDS[context.kind].partition(":")
    return getattr(config.load(module), attribute)


def bench(names, context):
    """The bench of the context's kind for the controllers ``names``: ``batches()``, ``episodes(batch)``, ``rows``."""
    return bench_class(context)(context, classes(names, context))


def refusal(names, context):
    """None if every controller of ``names`` (:func:`expand`-ed) runs on ``context``, else the one line why not.

    A controller whose ``refuse`` raises or gives neither None nor a str, or whose ``USES`` (``uses``)
    names no controller of HORIZONS, is a ConfigError naming it.
    """
    reason = bench_class(context).refuse(context)
    if reason is not None:
        return reason
    for name in names:
        reason = refused(name, context)
        if reason is not None:
            return f"CONTROLLERS: {name!r} {reason}; these run here: {', '.join(every(context))}"
    for name in names:  # once every refuse answered: hedge's candidates are the controllers that run here
        for used in uses(name, find(name), context):
            try:
                check([used], context.horizons)
            except ValueError as error:
                why = str(error).removeprefix(f"CONTROLLERS: {used!r} ")
                raise config.ConfigError(f"CONTROLLERS {name!r}: its USES names {used!r}, which {why}") from None
    return None


def refused(name, context):
    """The answer of controller ``name``'s ``refuse(name, context)``: None (it runs here) or why not, a str; a
    ConfigError naming it if it raises or gives anything else."""
    reason = config.plug_in(f"CONTROLLERS {name!r}: refuse", find(name).refuse, name, context)
    if not (reason is None or (isinstance(reason, str) and reason.strip())):
        raise config.ConfigError(f"CONTROLLERS {name!r}: refuse gave {reason!r}; it gives None (the controller runs "
                                 "here) or why not, a str (see controllers/__init__.py)")
    return reason


def uses(name, cls, context):
    """The names of the controllers whose outcomes ``cls`` (controller ``name``) reads: ``cls.uses(context)`` or
    ``cls.USES``; a ConfigError naming it if it raises or they are not a tuple of names."""
    got = config.plug_in(f"CONTROLLERS {name!r}: uses",
                         lambda: cls.uses(context) if hasattr(cls, "uses") else getattr(cls, "USES", ()))
    if not (isinstance(got, (tuple, list)) and all(isinstance(one, str) for one in got)):
        raise config.ConfigError(f"CONTROLLERS {name!r}: its USES must be a tuple of controller names, got {got!r}")
    return tuple(got)


def every(context):
    """The names of :data:`REGISTRY` whose controllers run on ``context``, in its order ("fixed" for every horizon)."""
    return [name for name in REGISTRY if refused("fixed-0" if name == "fixed" else name, context) is None]


def with_every(names, context):
    """CONTROLLERS with the name "all" replaced by :func:`every` controller that runs on ``context``, once each."""
    out = []
    for name in names:
        for one in every(context) if name == "all" else [name]:
            if one not in out:
                out.append(one)
    return tuple(out)


def classes(names, context):
    """``{name: class}`` of ``names`` with the controllers they use (``USES``) before them."""
    out = {}
    for name in names:
        for one in uses(name, find(name), context) + (name,):
            out.setdefault(one, find(one))
    return out


def play(names, context, bench, batch):
    """``{name: [outcome of every episode]}`` of the controllers ``names`` on one batch of ``bench``'s episodes.

    One player per controller for the batch; every episode is built once and played by every
    controller in turn (those it ``USES`` first), then ``finish`` turns what a controller kept into
    its outcomes.

    A controller's ``__init__``, ``run`` or ``finish`` that raises, or a ``run`` that gives None, is a
    ConfigError naming it (``config.plug_in``).
    """
    players = {name: config.plug_in(f"CONTROLLERS {name!r}: __init__", cls, name, context)
               for name, cls in classes(names, context).items()}
    kept = {name: [] for name in players}
    for episode in bench.episodes(batch):
        played = {}
        for name, player in players.items():
            played[name] = config.plug_in(f"CONTROLLERS {name!r}: run", player.run, episode, played)
            if played[name] is None:
                raise config.ConfigError(f"CONTROLLERS {name!r}: run gave None; it gives the outcome of the episode "
                                         "(see controllers/__init__.py)")
            kept[name].append(played[name])
    return {name: config.plug_in(f"CONTROLLERS {name!r}: finish", players[name].finish, kept[name])
            if hasattr(players[name], "finish") else kept[name] for name in names}
