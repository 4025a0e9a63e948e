"""``adaptive-hedge``: hedge that competes with the best *sequence* of candidates (adaptive regret).

``hedge`` (:mod:`controllers.hedge`) is measured against the best single candidate over the whole
run. When the instance changes regime (a season, an attack on the predictions, a drifting target)
the best candidate changes too, and a rule whose weights have settled on the first regime's best
pays the second regime's difference linearly. This rule runs the same learner on the same exact,
delayed losses ``l[t, i]`` (hedge's identity), restarted on a geometric cover of time, and mixes
the restarted learners by their own losses.

**The cover.** Time g counts the steps of every episode the rule has played (its learning carries
from one episode to the next). Level ``k >= k0`` restarts a learner at every multiple of ``2^k``,
so its instances are the intervals ``[j 2^k, (j + 1) 2^k)``, j >= 1; ``k0`` is the least k with
``2^k >= 2 D`` (a shorter interval would end before it learned anything), and there are
``LEVELS`` levels. One more learner, started at g = 0 and never restarted, is hedge itself.
Every learner is hedge's FlipFlop over the C candidates (``hedge.learn``), its losses those of its
own interval. An instance is *awake* from its birth + D on, once the first loss of its interval is
revealed (until then it knows nothing, and its weights would be uniform); hedge's learner is
awake from the start.

**The mixture.** Learner J proposes weights ``p_{t,J}``; its loss is ``h_{t,J} = p_{t,J} . l_t``.
Over the learners awake at t the rule puts weights ``q_{t,J} ~ pi_J exp(-eta_t Lambda_J)``,
``eta_t = 1 / Delta_t`` (the least ``Lambda``, by ``pi``, while ``Delta = 0``), and plays the mean
of the candidates' inputs under ``p_t = sum_J q_{t,J} p_{t,J}``: as for hedge, the loss is convex
in the input, so its loss is at most ``h_t = q_t . h_{t,.} = p_t . l_t`` (Jensen). The prior:
``pi = 1/2`` for hedge's learner, ``1 / (2 LEVELS j (j + 1))`` for the j-th instance of a level
(the priors of every instance that can ever exist sum to 1). The learners are *specialists*
(Freund, Schapire, Singer, Warmuth, STOC 1997): a learner not awake at step t is given the
mixture's *mix loss* ``m_t = -ln(sum_J q_{t,J} exp(-eta_t h_{t,J})) / eta_t``, so a learner starts
with ``Lambda`` equal to the mix losses revealed by its birth; ``Delta`` sums the mixability gaps
``delta_t = h_t - m_t >= 0``.

**The guarantee.** With the mix loss given to the sleeping learners, ``Phi(eta, Lambda) = -ln(sum_J
pi_J exp(-eta Lambda_J)) / eta`` over every learner that can exist rises by exactly m_t at step t,
and it does not decrease as eta falls; so ``sum_t m_t <= Phi(eta_end, Lambda_end) <= Lambda_J +
ln(1/pi_J) / eta_end`` for every J. ``Lambda_J`` minus the mix losses is the sum over J's awake
steps A_J of ``h_{t,J} - m_t``; with ``eta_end = 1 / Delta`` and ``h_t = m_t + delta_t``, for every
instance J and every candidate i,

    sum_{t in A_J} (l_t(u_t) - h_{t,J})  <=  sum_{t in A_J} (h_t - h_{t,J})  <=  Delta (1 + ln(1/pi_J)) + E_J.

**With the delay** the rule decides from the losses of the steps <= t - D; the argument is made for
``q~_t``, the weights it would have had at t with every loss before t (computed when step t is
revealed, all earlier steps being revealed by then, at the same eta_t): ``m_t``, ``delta_t`` and
``Delta`` are those of ``q~_t``, and ``E_J = sum_{t in A_J} (h_t - q~_t . h_{t,.})`` is the price of
the delay, measured (0 without delay), as hedge's E. The bound then holds on every run, exactly.
``sum_{t in A_J} (h_{t,J} - l_{t,i})`` is the learner's own regret on its awake steps, at most
hedge's bound ``B_J`` on its interval (``Delta_flip + Delta_flop + ln C / eta + W + E'``, its own)
plus ``D S`` (S the largest range of one step's losses), as is each of the D steps before it wakes.
So on every interval of the cover the rule's regret against any candidate is at most ``Delta (1 +
ln(1/pi_J)) + E_J + B_J + 2 D S``,
and on the whole run (J = hedge's learner, ``pi = 1/2``) it is at most hedge's own mixed loss plus
``Delta (1 + ln 2) + E``. Any interval I splits into at most ``2 log2 |I|`` consecutive intervals of
the cover and two ends shorter than ``2^k0``: the rule's regret on I against any candidate, and so
against the best sequence of candidates with its switches at those points, is the sum of those
terms. ``Delta <= S sqrt(3 T / 2) + (2 D - 1) S`` by hedge's argument with ln C replaced by 1; the
bound is weakly adaptive (``Delta`` grows with the whole run T, not with |I|).
``adaptive_excess``, the largest ``sum_{t in A_J} (q~_t . h_{t,.} - h_{t,J}) - Delta (1 +
ln(1/pi_J))`` over the instances, is <= 0 on every run: the tests and the suite check it.

**Rows.** ``hedge_mixed`` (the sum of ``h_t``), ``hedge_best_loss`` (the best candidate's sum),
``adaptive_static`` (the sum of hedge's own ``h_{t,0}``), ``hedge_gaps`` (Delta),
``hedge_delay_price`` (E over the whole run), ``adaptive_bound`` (``adaptive_static + Delta (1 +
ln 2) + E``: the rule against hedge, the inequality above with J the whole run), ``hedge_worst_case`` (the bound on Delta),
``adaptive_interval_regret`` (the largest ``sum_{t in J} h_t`` minus the best candidate's sum on an
interval J of the cover; NaN before the first), ``adaptive_excess`` and ``hedge_delay`` (D).
"""

import numpy as np
from numba import njit

from controllers import hedge, plant as plant_module

LEVELS = 40  # the cover's levels k0 .. k0 + LEVELS - 1 (intervals up to 2^(k0 + 39) steps)

# columns of a learner's row in ``slots [J, SLOT]``: J = 0 hedge's learner, J = 1 + level
BORN, INDEX, LAMBDA, MIXED, VERSUS, PREV_BORN, PREV_MIXED, PREV_VERSUS, PREV_INDEX, PREV_LAMBDA = range(10)
SLOT = 10
# columns of ``totals [C + TOTAL]`` after the candidates' sums: the steps decided, the mixture's Delta, the
# mix losses' sum, the mixed loss, hedge's own, the largest range, the largest interval regret, the largest
# excess, the price of the delay
STEPS, GAPS, MIX, H, STATIC, RANGE, INTERVAL, EXCESS, DELAY_PRICE = range(9)
TOTAL = 9


def first_level(D):
    """k0: the least k with ``2^k >= 2 D``."""
    return int(np.ceil(np.log2(2 * max(D, 1))))


@njit(cache=True, error_model="numpy")
def _log_prior(J, index):
    """``ln(1/pi)`` of learner J's instance ``index`` (hedge's: ln 2)."""
    if J == 0:
        return np.log(2.0)
    return np.log(2.0 * LEVELS * index * (index + 1.0))


@njit(cache=True, error_model="numpy")
def _psi(eta, X):
    """``-ln(sum_J exp(-eta X_J)) / eta`` over the finite X (the least at eta = inf)."""
    low = np.inf
    for J in range(X.shape[0]):
        low = min(low, X[J])
    if eta == np.inf or not np.isfinite(low):
        return low
    total = 0.0
    for J in range(X.shape[0]):
        if np.isfinite(X[J]):
            total += np.exp(-eta * (X[J] - low))
    return low - np.log(total) / eta


@njit(cache=True, error_model="numpy")
def _close(slots, L_prev, totals, J, C):
    """The interval regret and excess of learner J's finished previous instance, into ``totals``."""
    best = np.inf
    for i in range(C):
        best = min(best, L_prev[J, i])
    regret = slots[J, PREV_MIXED] - best
    if np.isfinite(regret):
        totals[C + INTERVAL] = max(totals[C + INTERVAL], regret)
    excess = slots[J, PREV_VERSUS] - totals[C + GAPS] * (1.0 + _log_prior(J, slots[J, PREV_INDEX]))
    if np.isfinite(excess):
        totals[C + EXCESS] = max(totals[C + EXCESS], excess)


@njit(cache=True, error_model="numpy")
def _decide(k0, D, slots, learners, L_prev, totals, q, p, eta, born, awake, played):
    """The decision of the next step g = ``totals[C + STEPS]``: restarts, every learner's weights, the mixture.

    ``learners [J, C + hedge.STATE]``: each slot's FlipFlop (``hedge.learn``), its revealed sums first.
    Writes the decision's record: ``q [J]``, ``p [J, C]`` (the learners' weights), ``eta [1]`` (the
    mixture's), ``born [J]`` (each slot's instance: its birth step, -1 for none), ``awake [J]`` (1 once
    the instance's first loss is revealed, D steps after its birth; hedge's learner from the start) and
    ``played [C]``.
    """
    nJ = learners.shape[0]
    C = L_prev.shape[1]
    logC = np.log(C)
    g = totals[C + STEPS]
    if g == 0.0:
        slots[0, BORN] = 0.0
    for J in range(1, nJ):
        length = 2.0 ** (k0 + J - 1)
        if g > 0.0 and g % length == 0.0:  # a new instance of level J - 1
            if slots[J, PREV_BORN] >= 0.0:
                _close(slots, L_prev, totals, J, C)
            slots[J, PREV_BORN], slots[J, PREV_MIXED] = slots[J, BORN], slots[J, MIXED]
            slots[J, PREV_VERSUS], slots[J, PREV_INDEX] = slots[J, VERSUS], slots[J, INDEX]
            slots[J, PREV_LAMBDA] = slots[J, LAMBDA]
            L_prev[J] = learners[J, :C]
            learners[J] = 0.0
            slots[J, MIXED], slots[J, VERSUS] = 0.0, 0.0
            slots[J, BORN], slots[J, INDEX] = g, slots[J, INDEX] + 1.0
            slots[J, LAMBDA] = totals[C + MIX]  # asleep until now: the mix losses revealed
    low = np.inf
    for J in range(nJ):
        born[J] = slots[J, BORN]
        awake[J] = 1.0 if born[J] >= 0.0 and (J == 0 or g >= born[J] + D) else 0.0
        if born[J] >= 0.0:
            hedge.flipflop_weights(learners[J], C, logC, p[J])
            if awake[J] > 0.0 and np.isfinite(slots[J, LAMBDA]):
                low = min(low, slots[J, LAMBDA])
    gaps = totals[C + GAPS]
    eta[0] = np.inf if gaps == 0.0 else 1.0 / gaps
    total = 0.0
    for J in range(nJ):
        q[J] = 0.0
        if awake[J] > 0.0 and np.isfinite(slots[J, LAMBDA]):
            prior = np.exp(-_log_prior(J, slots[J, INDEX]))
            if eta[0] == np.inf:
                q[J] = prior if slots[J, LAMBDA] == low else 0.0
            else:
                q[J] = prior * np.exp(-eta[0] * (slots[J, LAMBDA] - low))
        total += q[J]
    for i in range(C):
        played[i] = 0.0
    for J in range(nJ):
        q[J] /= total
        if q[J] > 0.0:
            for i in range(C):
                played[i] += q[J] * p[J, i]
    totals[C + STEPS] = g + 1.0


@njit(cache=True, error_model="numpy")
def _reveal(loss, slots, learners, L_prev, totals, q, p, eta, born, awake):
    """Step s's losses ``loss [C]`` (non-finite: +inf), with the record of its decision.

    The gaps, the mix loss of the sleeping learners and the bound are those of ``q~_s``, the weights
    the mixture would have had at s with every loss before s revealed (the module docstring): every
    step before s is revealed by now, so ``q~_s`` is the mixture's weights at its current sums.
    """
    nJ, C = learners.shape[0], L_prev.shape[1]
    h = np.full(nJ, np.inf)
    lam = np.full(nJ, np.inf)  # the sums of the instances awake at s, every step before s in them
    log_prior = np.zeros(nJ)  # ln(1/pi) of those instances
    mixed, low = 0.0, np.inf
    for J in range(nJ):
        if born[J] >= 0.0:
            h[J] = hedge.mixed_loss(p[J], loss)
        if q[J] > 0.0:
            mixed += q[J] * h[J]
        if awake[J] > 0.0:
            current = born[J] == slots[J, BORN]
            lam[J] = slots[J, LAMBDA] if current else slots[J, PREV_LAMBDA]
            log_prior[J] = _log_prior(J, slots[J, INDEX] if current else slots[J, PREV_INDEX])
            low = min(low, lam[J])
    # q~ at the decision's eta: as _decide, on the sums with every step before s
    wanted = np.zeros(nJ)
    total = 0.0
    for J in range(nJ):
        if awake[J] > 0.0 and np.isfinite(lam[J]):
            prior = np.exp(-log_prior[J])
            if eta[0] == np.inf:
                wanted[J] = prior if lam[J] == low else 0.0
            else:
                wanted[J] = prior * np.exp(-eta[0] * (lam[J] - low))
            total += wanted[J]
    ideal, least = 0.0, np.inf
    for J in range(nJ):
        wanted[J] /= total
        if wanted[J] > 0.0:
            ideal += wanted[J] * h[J]
            least = min(least, h[J])
    # the mix loss m~ = -ln(sum_J q~_J exp(-eta h_J)) / eta, in logs (the awake learners' weights below q~'s
    # precision still count): m~ = min c - ln(sum exp(-eta (c - min c))) / eta, c_J = h_J - ln(q~_J) / eta
    # (at eta = inf, min over the awake of Lambda + h, minus the least Lambda); one learner awake gives h exactly
    c = np.full(nJ, np.inf)
    log_total = 0.0
    if eta[0] < np.inf:
        acc = 0.0
        for J in range(nJ):
            if awake[J] > 0.0 and np.isfinite(lam[J]):
                acc += np.exp(-log_prior[J] - eta[0] * (lam[J] - low))
        log_total = np.log(acc)
    for J in range(nJ):
        if awake[J] > 0.0 and np.isfinite(lam[J]) and np.isfinite(h[J]):
            c[J] = h[J] + (lam[J] - low)
            if eta[0] < np.inf:
                c[J] += (log_prior[J] + log_total) / eta[0]
    mix = _psi(eta[0], c) if np.isfinite(least) else least
    if np.isfinite(ideal):
        totals[C + GAPS] += max(ideal - mix, 0.0)
    totals[C + MIX] += mix
    totals[C + H] += mixed
    totals[C + STATIC] += h[0]
    totals[C + DELAY_PRICE] += mixed - ideal
    lo, hi = np.inf, -np.inf
    for i in range(C):
        totals[i] += loss[i]
        if np.isfinite(loss[i]):
            lo, hi = min(lo, loss[i]), max(hi, loss[i])
    totals[C + RANGE] = max(totals[C + RANGE], hi - lo)
    scratch = np.empty(C)
    logC = np.log(C)
    for J in range(nJ):
        own = h[J] if awake[J] > 0.0 else mix  # the meta's loss of the instance awake at s: its own, else m~
        if born[J] >= 0.0 and born[J] == slots[J, BORN]:  # a step of the current instance: learnt, awake or not
            hedge.learn(learners[J], C, logC, loss, p[J], scratch)
            slots[J, MIXED] += mixed
            if awake[J] > 0.0:
                slots[J, VERSUS] += ideal - h[J]
            slots[J, LAMBDA] += own
        else:  # the current instance was not yet born: asleep
            slots[J, LAMBDA] += mix
            if born[J] >= 0.0 and born[J] == slots[J, PREV_BORN]:  # the previous instance, its last steps
                for i in range(C):
                    L_prev[J, i] += loss[i]
                slots[J, PREV_MIXED] += mixed
                if awake[J] > 0.0:
                    slots[J, PREV_VERSUS] += ideal - h[J]
                slots[J, PREV_LAMBDA] += own



@njit(cache=True, error_model="numpy")
def _episode(loss, D, k0, slots, learners, L_prev, totals, weights):
    """The rule over one episode's losses ``loss [T, C]`` that do not depend on what it plays (the plant).

    Step t decides from the steps <= t - D; the episode's end reveals the rest. ``weights [T, C]``.
    """
    T, C = loss.shape
    nJ = learners.shape[0]
    ring = D + 1
    q, eta, p = np.zeros((ring, nJ)), np.zeros((ring, 1)), np.zeros((ring, nJ, C))
    born, awake = np.zeros((ring, nJ)), np.zeros((ring, nJ))
    for t in range(T):
        if t >= D:
            r = (t - D) % ring
            _reveal(loss[t - D], slots, learners, L_prev, totals, q[r], p[r], eta[r], born[r], awake[r])
        r = t % ring
        _decide(k0, D, slots, learners, L_prev, totals, q[r], p[r], eta[r], born[r], awake[r], weights[t])
    for s in range(max(T - D, 0), T):
        r = s % ring
        _reveal(loss[s], slots, learners, L_prev, totals, q[r], p[r], eta[r], born[r], awake[r])


class Learner:
    """The rule for a batch [S] of runs, step by step (:meth:`decide`, :meth:`reveal`), as ``hedge.Learner``.

    Its state is carried between episodes; D (and so the cover) is fixed by the first episode's
    :meth:`start`.
    """

    def __init__(self, S, C):
        self.S, self.C, self.k0 = S, C, None
        self.slots = np.zeros((S, 1 + LEVELS, SLOT))
        self.slots[..., [BORN, PREV_BORN]] = -1.0
        self.learners = np.zeros((S, 1 + LEVELS, C + hedge.STATE))  # each slot's FlipFlop (hedge.learn)
        self.L_prev = np.zeros((S, 1 + LEVELS, C))
        self.totals = np.zeros((S, C + TOTAL))
        self.totals[:, C + INTERVAL] = self.totals[:, C + EXCESS] = -np.inf  # maxima over the intervals closed

    def start(self, D):
        """A new episode of delay D: no decision kept."""
        if self.k0 is None:
            self.k0, self.D = first_level(D), D
        self.records = {}

    def decide(self, t):
        """``p [S, C]``: the weights of step t over the candidates."""
        nJ, C = 1 + LEVELS, self.C
        record = (np.zeros((self.S, nJ)), np.zeros((self.S, nJ, C)), np.zeros((self.S, 1)), np.zeros((self.S, nJ)),
                  np.zeros((self.S, nJ)))
        played = np.zeros((self.S, C))
        for b in range(self.S):
            _decide(self.k0, self.D, self.slots[b], self.learners[b], self.L_prev[b], self.totals[b],
                    *(part[b] for part in record), played[b])
        self.records[t] = record
        return played

    def reveal(self, s, loss):
        """Step s's losses ``[S, C]``."""
        record = self.records.pop(s)
        loss = np.where(np.isfinite(loss), loss, np.inf)
        for b in range(self.S):
            _reveal(loss[b], self.slots[b], self.learners[b], self.L_prev[b], self.totals[b], *(part[b] for part in record))

    def episode(self, loss, D):
        """The rule over one episode's losses ``[S, T, C]`` that do not depend on what it plays; ``weights [S, T, C]``."""
        self.start(D)
        weights = np.zeros(loss.shape)
        for b in range(self.S):
            _episode(np.where(np.isfinite(loss[b]), loss[b], np.inf), D, self.k0, self.slots[b], self.learners[b],
                     self.L_prev[b], self.totals[b], weights[b])
        return weights

    def columns(self, b, D):
        """The row's columns of run b (module docstring)."""
        C, totals = self.C, self.totals[b]
        slots, L, L_prev = self.slots[b].copy(), self.learners[b, :, :C], self.L_prev[b]
        finished = totals.copy()
        for J in range(1, 1 + LEVELS):  # the instances still open count as they stand
            for born, mixed, versus, index, sums in ((PREV_BORN, PREV_MIXED, PREV_VERSUS, PREV_INDEX, L_prev[J]),
                                                     (BORN, MIXED, VERSUS, INDEX, L[J])):
                if slots[J, born] >= 0.0 and np.isfinite(sums).any():
                    finished[C + INTERVAL] = max(finished[C + INTERVAL], slots[J, mixed] - sums.min())
                    finished[C + EXCESS] = max(finished[C + EXCESS], slots[J, versus]
                                               - totals[C + GAPS] * (1.0 + _log_prior(J, slots[J, index])))
        best = totals[:C][np.isfinite(totals[:C])]
        S_range, T = totals[C + RANGE], totals[C + STEPS]
        gaps = float(totals[C + GAPS])
        return {"hedge_mixed": float(totals[C + H]), "hedge_best_loss": float(best.min()) if best.size else np.inf,
                "adaptive_static": float(totals[C + STATIC]), "hedge_gaps": gaps,
                "hedge_delay_price": float(totals[C + DELAY_PRICE]),
                "adaptive_bound": float(totals[C + STATIC]) + gaps * (1.0 + np.log(2.0)) + float(totals[C + DELAY_PRICE]),
                "hedge_worst_case": float(S_range * np.sqrt(1.5 * T) + (2 * D - 1) * S_range),
                "adaptive_interval_regret": _finite(finished[C + INTERVAL]),
                "adaptive_excess": _finite(finished[C + EXCESS]), "hedge_delay": D}


def _finite(value):
    """``value`` as a float, NaN where no interval has been closed."""
    return float(value) if np.isfinite(value) else np.nan


def run_plant(episode, f, learner, prices=None):
    """The rule over the candidates' feedforwards ``f [C, T, m]`` on one plant episode (``learner``: a batch of one).

    On the time-invariant plant a candidate's loss does not depend on the state (hedge's
    docstring), so every loss is known before the rule plays: ``(f_{t,i} - f*_t)' S (f_{t,i} - f*_t)``
    with OPT's feedforward truncated to D lookaheads. Returns ``(x, u, cost, weights [T, C],
    truncation)`` as ``hedge.hedge_plant``.
    """
    p = episode.plant
    D = hedge.delay(p.F)
    exact, truncated = hedge.opt_feedforward(episode, D)
    loss = hedge.plant_losses(episode, f, D, prices)  # hedge's own bits: its learner inside this rule is hedge
    weights = learner.episode(loss[None], D)[0]
    f_h = np.einsum("tc,ctm->tm", weights, f)
    x, u, cost = plant_module.closed_loop(episode, f_h)
    applied, learned = f_h - exact, f_h - truncated
    truncation = float(np.einsum("tm,mq,tq->", applied, p.S, applied) - np.einsum("tm,mq,tq->", learned, p.S, learned))
    return x, u, cost, weights, truncation
