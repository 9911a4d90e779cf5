"""Split-merge by sequential allocation (AOAS section 7.2, Algorithm 1; docs/segmentation.md, mathematics
section 3 step 6), on the collapsed state (F, z).

Anchors: two distinct series i, j; ki uniform among i's features; kj among j's features with probability
proportional to m(Y_ki + Y_k) / (m(Y_ki) m(Y_k)), ki itself (when j owns it) taking 2/3 so that splits are
proposed about that often, mixed with 1% uniform so no reverse probability vanishes.
- ki = kj = km: split km into ka, kb. Every owner of km is placed in turn (non-anchors in random order, anchors
  last): it draws (f_ka, f_kb) from {10, 01, 11} (anchor i from {10, 11}, anchor j from {01, 11}) proportional to
  prior x likelihood, the prior an independent Bernoulli(m / (n_placed + c)) per new feature over the series placed
  so far (anchors count from the start with ka resp. kb), the likelihood its forward pass under auxiliary means
  (posterior means; transitions at their prior means) with z restricted to relabelling its km steps; then its km
  steps are block-sampled between the chosen features and ka / kb's statistics updated. Steps on other features
  keep their labels, so only km's statistics change.
- ki != kj: merge them (F* = OR of the columns, z* relabelled: deterministic); the reverse probability is the
  allocation above run in "target" mode on the merged state, recreating F and z.
Accepted by the collapsed joint ratio times the annealed Hastings factor.
With held series (SeriesData.held) the move lives on the others: anchors among the free series, ki and kj among
their free features (ChainState.free_features), whose owners are all free; a held behaviour is never split or merged.
One series' placement is one compiled kernel (`_place`); the Python loop draws, per series, one uniform for the pair
(as `Generator.choice(p=...)` consumes it), then `rng.random(T_l)` for its steps.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from learning.segmentation import hmm, mniw
from learning.segmentation.model import ChainState, log_ibp_labelled

PAIRS = ((1, 0), (0, 1), (1, 1))
_ANCHOR_PAIRS = (((1, 0), (1, 1)), ((0, 1), (1, 1)))   # anchor i, anchor j: each keeps its own new feature
_PAIR_ARRAYS = {pairs: np.array(pairs, dtype=np.int64) for pairs in (PAIRS,) + _ANCHOR_PAIRS}
MIX_UNIFORM = 0.01
SPLIT_WEIGHT = 2.0 / 3.0


def _logm(state: ChainState, raw: np.ndarray, n: int) -> float:
    return state.log_marginal_one(raw, n)


def _kj_log_probs(state: ChainState, ki: int, act_j: np.ndarray, raw: np.ndarray, counts: np.ndarray,
                  logm: np.ndarray) -> np.ndarray:
    """log q(kj | ki) over act_j (see module doc), computed as log differences with max subtraction."""
    others = act_j[act_j != ki]
    score = np.array([_logm(state, raw[ki] + raw[k], counts[ki] + counts[k]) - logm[ki] - logm[k] for k in others])
    q = np.zeros(act_j.size)
    own = ki in set(act_j.tolist())
    if others.size:
        w = np.exp(score - score.max())
        w /= w.sum()
        q[act_j != ki] = w * ((1.0 - SPLIT_WEIGHT) if own else 1.0)
        if own:
            q[act_j == ki] = SPLIT_WEIGHT
    else:
        q[act_j == ki] = 1.0
    q = (1.0 - MIX_UNIFORM) * q + MIX_UNIFORM / act_j.size
    return np.log(q)


def _log_choice(state: ChainState, F: np.ndarray, i: int, j: int, ki: int, kj: int, raw: np.ndarray,
                counts: np.ndarray, logm: np.ndarray) -> float:
    """log q of choosing ki (uniform among anchor i's features) then kj (`_kj_log_probs` over anchor j's) on the
    state (F, statistics): the choice part of a reverse move, scored on the proposed state."""
    free = state.free_features(F)
    act_i = np.flatnonzero(F[i] & free).astype(np.int64)
    act_j = np.flatnonzero(F[j] & free).astype(np.int64)
    lq = _kj_log_probs(state, ki, act_j, raw, counts, logm)
    return -math.log(act_i.size) + float(lq[int(np.flatnonzero(act_j == kj)[0])])


def _accept(state: ChainState, F: np.ndarray, raw: np.ndarray, counts: np.ndarray, logm: np.ndarray,
            new_z: dict[int, np.ndarray]) -> None:
    state.F = np.ascontiguousarray(F)
    state.raw, state.counts, state.logm = raw, counts, logm
    for l, zn in new_z.items():
        state.z(l)[:] = zn
    state.drop_unowned()


@njit(cache=True)
def _block_of(starts, T):
    """Per row, the block it lies in (blocks begin at `starts`; without blocks every row is its own)."""
    out = np.empty(T, dtype=np.int64)
    b = 0
    for t in range(T):
        if starts.size == 0:
            out[t] = t
            continue
        if b + 1 < starts.size and t >= starts[b + 1]:
            b += 1
        out[t] = b
    return out


@njit(cache=True)
def _blocked(ll, block, n_steps):
    """ll summed over each row's block (ChainState.blocked_ll, compiled); ll itself when every row is its own."""
    T, C = ll.shape
    if n_steps == T:
        return ll
    out = np.zeros((n_steps, C))
    for t in range(T):
        for c in range(C):
            out[block[t], c] += ll[t, c]
    return out


@njit(cache=True)
def _pair_loglik(ll_ab, z, km, lookup, n_base, pair, power):
    """Series l's per-row log-likelihoods over (base features, the pair's new features): a step off km keeps its
    label (0 there, -inf elsewhere), a km step may take either feature of the pair."""
    T = z.size
    n_new = pair[0] + pair[1]
    llp = np.full((T, n_base + n_new), -np.inf)
    for t in range(T):
        if z[t] != km:
            llp[t, lookup[z[t]]] = 0.0
        else:
            c = n_base
            for f in range(2):
                if pair[f]:
                    llp[t, c] = ll_ab[t, f] * power
                    c += 1
    return llp


@njit(cache=True)
def _place(W, z, km, base, ka, kb, aux_raw, aux_n, P0, const, power, trans_alpha, sticky_kappa, dmin, starts,
           pairs, prior, u_pick, u, sample, target_pick, target_z, zn, raw_out, counts_out):
    """One series' step of the sequential allocation (see `allocate`): the pair of new features it takes (drawn
    with the uniform u_pick, or target_pick scored) and its km steps relabelled between them (drawn with the
    uniforms u, or target_z scored), written into zn, and the statistics of its steps on ka and kb into raw_out
    (2, D, D) and counts_out (2,). Returns (log q of both choices, the pick, status). Status 0: done; 1: the
    proposal fails (nothing can be drawn, or the target is impossible); 2: the auxiliary statistics are not
    positive definite; 3: no pair has any probability when sampling (a state the model gives probability 0)."""
    T = z.size
    d = int(const[1])
    dr = int(const[2])
    A = np.empty((2, d, dr))
    L = np.empty((2, d, d))
    for f in range(2):
        if not mniw.posterior_mean(aux_raw[f] * power, aux_n[f] * power, P0, const, A[f], L[f]):
            return -np.inf, -1, 2
    ll_ab = np.empty((T, 2))
    hmm.emission_loglik(W, A, L, ll_ab)
    block = _block_of(starts, T)
    n_steps = starts.size if starts.size else T
    n_base = base.size
    lookup = np.full(max(kb, km) + 1, -1, dtype=np.int64)
    for c in range(n_base):
        lookup[base[c]] = c
    n_pairs = pairs.shape[0]
    scores = np.empty(n_pairs)
    tables = []   # each pair's (blocked) log-likelihoods, kept for the pair that is taken
    for p in range(n_pairs):
        llp = _blocked(_pair_loglik(ll_ab, z, km, lookup, n_base, pairs[p], power), block, n_steps)
        tables.append(llp)
        n = llp.shape[1]
        eta = np.full((n, n), trans_alpha) + sticky_kappa * np.eye(n)
        scores[p] = prior[p] + hmm.forward_loglik(llp, np.arange(n), eta, dmin)
    top = scores.max()
    if not top > -np.inf:
        return -np.inf, -1, 3 if sample else 1
    logp = scores - top
    logp -= math.log(np.exp(logp).sum())
    if sample:   # as Generator.choice(p=...): the first index whose cumulative probability exceeds u_pick
        cdf = np.cumsum(np.exp(logp))
        cdf /= cdf[-1]
        pick = 0
        while pick < n_pairs - 1 and cdf[pick] <= u_pick:
            pick += 1
    else:
        pick = target_pick
    pair = pairs[pick]
    feats = np.empty(n_base + pair[0] + pair[1], dtype=np.int64)
    feats[:n_base] = base
    c = n_base
    if pair[0]:
        feats[c] = ka
        c += 1
    if pair[1]:
        feats[c] = kb
    n = feats.size
    llp = tables[pick]
    eta = np.full((n, n), trans_alpha) + sticky_kappa * np.eye(n)
    act = np.arange(n)
    zloc = np.empty(n_steps, dtype=np.int64)
    if sample:
        lq, _ = hmm.ffbs(llp, act, eta, u[:n_steps], zloc, True, dmin)
        if lq == -np.inf:
            return -np.inf, pick, 1
    else:
        pos = np.full(max(kb, km) + 1, -1, dtype=np.int64)
        for c in range(n):
            pos[feats[c]] = c
        for t in range(T):
            v = target_z[t]
            if v < 0 or v >= pos.size or pos[v] < 0:
                return -np.inf, pick, 1
            b = block[t]
            if t == 0 or block[t - 1] != b:
                zloc[b] = pos[v]
            elif pos[v] != zloc[b]:   # a target that changes inside a block has probability 0
                return -np.inf, pick, 1
        lq, _ = hmm.ffbs(llp, act, eta, np.zeros(n_steps), zloc, False, dmin)
    for t in range(T):
        zn[t] = feats[zloc[block[t]]]
    log_q = logp[pick] + lq
    if not math.isfinite(log_q):
        return -np.inf, pick, 1
    new = np.full(zn.size, 2, dtype=np.int64)   # 0: ka, 1: kb, 2: neither
    for t in range(T):
        if zn[t] == ka:
            new[t] = 0
        elif zn[t] == kb:
            new[t] = 1
    raw3 = np.empty((3,) + raw_out.shape[1:])
    counts3 = np.empty(3, dtype=np.int64)
    mniw.accumulate_stats(W, new, 3, raw3, counts3)
    raw_out[:] = raw3[:2]
    counts_out[:] = counts3[:2]
    return log_q, pick, 0


def _bernoulli(m: int, n_seen: int, c: float, f: int) -> float:
    """log of f under Bernoulli(m / (n_seen + c)): a new feature's prior given the series placed so far."""
    p1 = m / (n_seen + c)
    return math.log(p1) if f else math.log1p(-p1)


def allocate(state: ChainState, F: np.ndarray, z: list[np.ndarray], km: int, i: int, j: int, order: list[int],
             rng: np.random.Generator, target: dict[int, tuple[tuple[int, int], np.ndarray]] | None):
    """Sequential allocation of km's owners to (ka, kb) = ids (K, K + 1), on the split-start state (F, z). Sample
    mode (target None) returns (log q, pairs, new z per series, raw_a, n_a, raw_b, n_b); target mode scores
    target[l] = (pair, z_l in the extended ids) and returns the same tuple for it. Each series' step is `_place`,
    compiled."""
    K = F.shape[1]
    ka, kb = K, K + 1
    D = state.P0.shape[0]
    h = state.hyper
    no_blocks = np.zeros(0, dtype=np.int64)
    failed = (-np.inf, None, None, None, None, None, None)

    # seeds: anchor i's km steps start ka, anchor j's start kb; stats[0] is ka's, stats[1] kb's
    stats, counts = np.zeros((2, D, D)), np.zeros(2, dtype=np.int64)
    contrib: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for f, anchor in enumerate((i, j)):
        Wl = state.data.W[anchor]
        s = z[anchor] == km
        stats[f] = Wl[s].T @ Wl[s] if s.any() else 0.0
        counts[f] = int(s.sum())
        own_raw, own_n = np.zeros((2, D, D)), np.zeros(2, dtype=np.int64)
        own_raw[f], own_n[f] = stats[f], counts[f]
        contrib[anchor] = (own_raw, own_n)
    placed: dict[int, tuple[int, int]] = {i: (1, 0), j: (0, 1)}
    m_a = m_b = 1
    c = h.ibp_conc
    new_z: dict[int, np.ndarray] = {}
    log_q = 0.0
    for l in order + [i, j]:
        # The auxiliary means of ka and kb come from the statistics as they stand before series l is placed. An
        # anchor's seed leaves the statistics first (so it is not counted twice) but still informs the means it is
        # judged by, as in NPBayesHMM: fitted without its own steps, ka or kb would often be the prior mean, which
        # predicts nothing, and the anchor's steps would then be allocated almost at random.
        aux_raw, aux_n = stats, counts.astype(np.float64)   # stats is rebound below, never changed in place
        if l in contrib:
            own_raw, own_n = contrib.pop(l)
            stats, counts = stats - own_raw, counts - own_n
            fa, fb = placed.pop(l)
            m_a, m_b = m_a - fa, m_b - fb
        allowed = PAIRS if l not in (i, j) else _ANCHOR_PAIRS[l == j]
        n_seen = len(placed)
        # an anchor's own new feature is forced, so only the other one carries a prior term
        prior = np.array([(0.0 if l == i else _bernoulli(m_a, n_seen, c, pair[0]))
                          + (0.0 if l == j else _bernoulli(m_b, n_seen, c, pair[1])) for pair in allowed])
        base = np.flatnonzero(F[l]).astype(np.int64)
        base = base[base != km]
        zl = z[l]
        starts = state.starts(l)
        zn = np.empty(zl.size, dtype=np.int64)
        raw_ab, n_ab = np.empty((2, D, D)), np.empty(2, dtype=np.int64)
        if target is None:
            u_pick, u, target_pick, target_z = rng.random(), rng.random(zl.size), 0, zl   # no target: unused
        else:
            u_pick, u, target_pick, target_z = 0.0, np.zeros(0), allowed.index(target[l][0]), target[l][1]
        # Steps off km keep their labels, so their emission terms are the same factor for every choice and cancel
        # from the pair probabilities and from q(z): only ka and kb are evaluated (state.power tempers them).
        lq, pick, status = _place(state.data.W[l], zl, km, base, ka, kb, aux_raw, aux_n, state.P0, state.const,
                                  state.power, h.trans_alpha, h.sticky_kappa, state.dmin,
                                  no_blocks if starts is None else starts, _PAIR_ARRAYS[allowed], prior,
                                  u_pick, u, target is None, target_pick, np.asarray(target_z, dtype=np.int64), zn,
                                  raw_ab, n_ab)
        if status == 2:
            raise FloatingPointError("auxiliary statistics are not positive definite")
        if status == 3:
            raise AssertionError(f"split-merge: series {l} has no allocation of any probability (its labels break "
                                 "the model)")
        if status:
            return failed
        log_q += lq
        stats, counts = stats + raw_ab, counts + n_ab
        placed[l] = allowed[pick]
        m_a, m_b = m_a + allowed[pick][0], m_b + allowed[pick][1]
        new_z[l] = zn
    raw_a, n_a, raw_b, n_b = stats[0], int(counts[0]), stats[1], int(counts[1])
    return log_q, placed, new_z, raw_a, n_a, raw_b, n_b


def split_merge(state: ChainState, rng: np.random.Generator, anneal: float) -> tuple[int, int, bool]:
    """One split or merge proposal. Returns (accepted, proposed, was_split)."""
    N = state.data.n_series
    i, j = (int(v) for v in rng.choice(state.data.free_series, size=2, replace=False))
    free = state.free_features()
    act_i, act_j = state.active(i), state.active(j)
    act_i, act_j = act_i[free[act_i]], act_j[free[act_j]]
    if act_i.size == 0 or act_j.size == 0:   # an anchor that uses held behaviours only: nothing to propose
        return 0, 0, True
    ki = int(act_i[int(rng.integers(act_i.size))])
    lq_kj = _kj_log_probs(state, ki, act_j, state.raw, state.counts, state.logm)
    pick = int(rng.choice(act_j.size, p=np.exp(lq_kj) / np.exp(lq_kj).sum()))
    kj = int(act_j[pick])
    log_fwd_choice = -math.log(act_i.size) + lq_kj[pick]
    z_list = [state.z(l).copy() for l in range(N)]
    K = state.K
    if ki == kj:
        km = ki
        owners = [l for l in range(N) if state.F[l, km]]
        order = [l for l in owners if l not in (i, j)]
        order = [order[n] for n in rng.permutation(len(order))]
        log_alloc, pairs, new_z, raw_a, n_a, raw_b, n_b = allocate(state, state.F, z_list, km, i, j, order, rng,
                                                                   None)
        if not math.isfinite(log_alloc):
            return 0, 1, True
        # proposed state: km's column replaced by ka, kb (ids K, K + 1), later compacted
        F_new = np.hstack([state.F, np.zeros((N, 2), dtype=bool)])
        for l, (fa, fb) in pairs.items():
            F_new[l, km] = False
            F_new[l, K] = bool(fa)
            F_new[l, K + 1] = bool(fb)
        logm_a = _logm(state, raw_a, n_a)
        logm_b = _logm(state, raw_b, n_b)
        d_m = logm_a + logm_b - state.logm[km]
        h = state.hyper
        d_F = log_ibp_labelled(F_new, h.ibp_mass, h.ibp_conc) - state.log_pF()
        d_z = sum(state.log_pz(l, new_z[l], np.flatnonzero(F_new[l]).astype(np.int64)) - state.log_pz(l)
                  for l in owners)
        # reverse: merge of ka (from i) with kb (from j) in the proposed state
        raw_star = np.concatenate([state.raw, raw_a[None], raw_b[None]])
        cnt_star = np.concatenate([state.counts, [n_a, n_b]])
        logm_star = np.concatenate([state.logm, [logm_a, logm_b]])
        log_rev = _log_choice(state, F_new, i, j, K, K + 1, raw_star, cnt_star, logm_star)
        log_fwd = log_fwd_choice + log_alloc
        log_r = d_m + d_F + d_z + _hastings(anneal, log_rev - log_fwd)
        if not (math.log(rng.random()) < log_r):
            return 0, 1, True
        raw_star[km], cnt_star[km], logm_star[km] = 0.0, 0, 0.0   # km's steps all went to ka and kb
        _accept(state, F_new, raw_star, cnt_star, logm_star, new_z)
        return 1, 1, True
    # merge ki and kj into km (id K in the extended arrays; ki and kj dropped afterwards)
    km = K
    F_new = np.hstack([state.F, (state.F[:, ki] | state.F[:, kj])[:, None]])
    F_new[:, ki] = False
    F_new[:, kj] = False
    owners = [l for l in range(N) if F_new[l, km]]
    z_new = {l: np.where((z_list[l] == ki) | (z_list[l] == kj), km, z_list[l]) for l in owners}
    raw_m = state.raw[ki] + state.raw[kj]
    n_m = int(state.counts[ki] + state.counts[kj])
    logm_m = _logm(state, raw_m, n_m)
    d_m = logm_m - state.logm[ki] - state.logm[kj]
    h = state.hyper
    d_F = log_ibp_labelled(F_new, h.ibp_mass, h.ibp_conc) - state.log_pF()
    d_z = sum(state.log_pz(l, z_new[l], np.flatnonzero(F_new[l]).astype(np.int64)) - state.log_pz(l)
              for l in owners)
    # reverse: the split of km with anchors i, j that recreates (F, z), ka -> ki and kb -> kj
    raw_star = np.concatenate([state.raw, raw_m[None]])
    cnt_star = np.concatenate([state.counts, [n_m]])
    logm_star = np.concatenate([state.logm, [logm_m]])
    raw_star[ki] = raw_star[kj] = 0.0
    cnt_star[ki] = cnt_star[kj] = 0
    logm_star[ki] = logm_star[kj] = 0.0
    log_rev_choice = _log_choice(state, F_new, i, j, km, km, raw_star, cnt_star, logm_star)
    z_star = [z_new.get(l, z_list[l]) for l in range(N)]
    Kx = F_new.shape[1]     # allocation ids: ka = Kx, kb = Kx + 1
    target = {}
    for l in owners:
        zt = z_list[l].copy()
        zt[z_list[l] == ki] = Kx
        zt[z_list[l] == kj] = Kx + 1
        target[l] = ((int(state.F[l, ki]), int(state.F[l, kj])), zt)
    order = [l for l in owners if l not in (i, j)]
    order = [order[n] for n in rng.permutation(len(order))]
    log_alloc, *_ = allocate(state, F_new, z_star, km, i, j, order, rng, target)
    log_rev = log_rev_choice + log_alloc
    log_r = d_m + d_F + d_z + _hastings(anneal, log_rev - log_fwd_choice)
    if not (math.log(rng.random()) < log_r):
        return 0, 1, False
    _accept(state, F_new, raw_star, cnt_star, logm_star, z_new)
    return 1, 1, False


def _hastings(anneal: float, log_q_ratio: float) -> float:
    """Annealed Hastings factor; with 1/T_s = 0 an infinite log q-ratio rejects (no 0 * inf)."""
    if anneal == 0.0:
        return 0.0 if math.isfinite(log_q_ratio) else -math.inf
    return anneal * log_q_ratio
