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
"""

from __future__ import annotations

import math

import numpy as np

from learning.segmentation.model import ChainState, log_ibp_labelled

PAIRS = ((1, 0), (0, 1), (1, 1))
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


def allocate(state: ChainState, F: np.ndarray, z: list[np.ndarray], km: int, i: int, j: int, order: list[int],
             rng: np.random.Generator, target: dict[int, tuple[tuple[int, int], np.ndarray]] | None):
    """Sequential allocation of km's owners to (ka, kb) = ids (K, K + 1), on the split-start state (F, z). Sample
    mode (target None) returns (log q, pairs, new z per series, raw_a, n_a, raw_b, n_b); target mode scores
    target[l] = (pair, z_l in the extended ids) and returns the same tuple for it."""
    K = F.shape[1]
    ka, kb = K, K + 1
    D = state.P0.shape[0]
    h = state.hyper

    def km_stats(l: int, zl: np.ndarray) -> tuple[np.ndarray, int, np.ndarray, int]:
        Wl = state.data.W[l]
        ra, rb = np.zeros((D, D)), np.zeros((D, D))
        sa, sb = zl == ka, zl == kb
        if sa.any():
            ra = Wl[sa].T @ Wl[sa]
        if sb.any():
            rb = Wl[sb].T @ Wl[sb]
        return ra, int(sa.sum()), rb, int(sb.sum())

    # seeds: anchor i's km steps start ka, anchor j's start kb
    def seed(l: int, label: int) -> tuple[np.ndarray, int]:
        Wl = state.data.W[l]
        s = z[l] == km
        return (Wl[s].T @ Wl[s] if s.any() else np.zeros((D, D))), int(s.sum())

    raw_a, n_a = seed(i, ka)
    raw_b, n_b = seed(j, kb)
    placed: dict[int, tuple[int, int]] = {i: (1, 0), j: (0, 1)}
    contrib: dict[int, tuple[np.ndarray, int, np.ndarray, int]] = {
        i: (raw_a.copy(), n_a, np.zeros((D, D)), 0), j: (np.zeros((D, D)), 0, raw_b.copy(), n_b)}
    new_z: dict[int, np.ndarray] = {}
    log_q = 0.0
    for l in order + [i, j]:
        # The auxiliary means of ka and kb come from the statistics as they stand before series l is placed. An
        # anchor's seed leaves the statistics first (so it is not counted twice) but still informs the means it is
        # judged by, as in NPBayesHMM: fitted without its own steps, ka or kb would often be the prior mean, which
        # predicts nothing, and the anchor's steps would then be allocated almost at random.
        aux_a, aux_na, aux_b, aux_nb = raw_a, n_a, raw_b, n_b
        if l in contrib:
            ca, cna, cb, cnb = contrib.pop(l)
            raw_a, n_a, raw_b, n_b = raw_a - ca, n_a - cna, raw_b - cb, n_b - cnb
            placed.pop(l)
        allowed = PAIRS if l not in (i, j) else (((1, 0), (1, 1)) if l == i else ((0, 1), (1, 1)))
        n_seen = len(placed)
        m_a = sum(p[0] for p in placed.values())
        m_b = sum(p[1] for p in placed.values())
        c = h.ibp_conc

        def bern(m: int, f: int) -> float:
            p1 = m / (n_seen + c)
            return math.log(p1) if f else math.log1p(-p1)

        base = np.flatnonzero(F[l]).astype(np.int64)
        base = base[base != km]
        zl = z[l]
        on_km = zl == km
        # Steps off km keep their labels, so their emission terms are the same factor for every choice below and
        # cancel from the pair probabilities and from q(z): they enter as 0, and only ka and kb are evaluated.
        A, L = state.posterior_means(np.stack([aux_a, aux_b]), np.array([aux_na, aux_nb]))
        ll_ab = np.empty((zl.size, 2))
        state.emission_loglik(l, A, L, ll_ab)
        feats_all = np.concatenate([base, [ka, kb]])
        col_lookup = np.full(K + 2, -1, dtype=np.int64)
        col_lookup[feats_all] = np.arange(feats_all.size)
        off = np.flatnonzero(~on_km)
        off_cols = col_lookup[zl[off]]
        masked: list[np.ndarray] = []
        feats_pair: list[np.ndarray] = []
        scores = []
        for pair in allowed:
            cols = list(range(base.size)) + [base.size + c_ for c_, f in enumerate(pair) if f]
            llp = np.full((zl.size, len(cols)), -np.inf)
            # steps off km keep their label (base columns keep their position); km steps take the chosen pair
            llp[off, off_cols] = 0.0
            for n_, cc in enumerate(cols[base.size:]):
                llp[on_km, base.size + n_] = ll_ab[on_km, cc - base.size]
            eta = np.full((len(cols), len(cols)), h.trans_alpha) + h.sticky_kappa * np.eye(len(cols))
            lik = state.forward_loglik(l, llp, np.arange(len(cols), dtype=np.int64), eta)
            # an anchor's own new feature is forced, so only the other one carries a prior term
            prior_a = 0.0 if l == i else bern(m_a, pair[0])
            prior_b = 0.0 if l == j else bern(m_b, pair[1])
            scores.append(prior_a + prior_b + lik)
            masked.append(llp)
            feats_pair.append(feats_all[cols])
        scores = np.array(scores)
        logp = scores - scores.max()
        logp -= math.log(np.exp(logp).sum())
        if target is None:
            pick = int(rng.choice(len(allowed), p=np.exp(logp)))
        else:
            pick = allowed.index(target[l][0])
        log_q += logp[pick]
        llp, feats = masked[pick], feats_pair[pick]
        eta = np.full((feats.size, feats.size), h.trans_alpha) + h.sticky_kappa * np.eye(feats.size)
        act = np.arange(feats.size, dtype=np.int64)
        if target is None:
            zloc = np.empty(zl.size, dtype=np.int64)
            lq, _ = state.ffbs(l, llp, act, eta, rng.random(zl.size), zloc, True)
            if lq == -math.inf:   # no sequence drawn: the proposal fails
                return -np.inf, None, None, None, None, None, None
            zn = feats[zloc]
        else:
            zn = target[l][1]
            pos = np.full(K + 2, -1, dtype=np.int64)
            pos[feats] = np.arange(feats.size)
            zloc = pos[zn]
            if (zloc < 0).any():
                return -np.inf, None, None, None, None, None, None
            lq, _ = state.ffbs(l, llp, act, eta, np.zeros(zl.size), zloc, False)
        log_q += lq
        if not math.isfinite(log_q):
            return -np.inf, None, None, None, None, None, None
        ra, na, rb, nb = km_stats(l, zn)
        raw_a, n_a, raw_b, n_b = raw_a + ra, n_a + na, raw_b + rb, n_b + nb
        placed[l] = allowed[pick]
        new_z[l] = zn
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
