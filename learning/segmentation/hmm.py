"""HMM kernels for one series, in numba (cache=True), explicit loops in log space (docs/segmentation.md,
mathematics sections 3 and 5).

Conventions shared by every kernel:
- `ll` (T, K): emission log-likelihoods of each step under every feature (columns are global feature ids);
- `act` (K_i,): the active features of the series, global ids; the kernels work on the restriction to them;
- `eta` (K, K): unnormalised transition weights; row j restricted to `act` and normalised gives pi_j;
- the initial state is uniform over the K_i active features (docs/segmentation.md, mathematics section 1);
- forward recursions subtract each step's maximum log-likelihood and renormalise (scaled recursion);
- `dmin` >= 1: the minimum duration of a run of one feature, in steps. A feature's run first passes dmin - 1
  forced steps (sub-states 0 .. dmin - 2), then reaches its free sub-state dmin - 1, where pi applies: stay with
  pi_jj, leave for k with pi_jk. dmin = 1 is the ordinary HMM. The sub-states follow from z (the position in its
  run, capped at dmin - 1), so z alone still says everything, and a z with a run shorter than dmin followed by
  another run has probability 0 (the last run of a series may be cut short by its end).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LOG_2PI = math.log(2.0 * math.pi)


@njit(cache=True)
def _whitening(A, Lsig, G, c):
    """G_k = Lsig_k^{-1} [-A_k, I] (d x D), c_k = -d/2 log(2 pi) - log|Lsig_k|: then
    log N(y; A x, Sigma) = c_k - |G_k w|^2 / 2 with w = [x; y]."""
    K, d, dr = A.shape
    Linv = np.empty((d, d))
    for k in range(K):
        # inverse of the lower triangular factor, column by column
        for j in range(d):
            for i in range(d):
                if i < j:
                    Linv[i, j] = 0.0
                elif i == j:
                    Linv[i, j] = 1.0 / Lsig[k, i, i]
                else:
                    s = 0.0
                    for m in range(j, i):
                        s += Lsig[k, i, m] * Linv[m, j]
                    Linv[i, j] = -s / Lsig[k, i, i]
        logdet = 0.0
        for a in range(d):
            logdet += math.log(Lsig[k, a, a])
        c[k] = -0.5 * d * LOG_2PI - logdet
        for a in range(d):
            for b in range(dr):
                s = 0.0
                for m in range(d):
                    s += Linv[a, m] * A[k, m, b]
                G[k, a, b] = -s
            for b in range(d):
                G[k, a, dr + b] = Linv[a, b]


@njit(cache=True, fastmath=True)
def _whitened_norms(W, G, c, out):
    T, D = W.shape
    K, d, _ = G.shape
    for t in range(T):
        for k in range(K):
            q = 0.0
            for a in range(d):
                s = 0.0
                for b in range(D):
                    s += G[k, a, b] * W[t, b]
                q += s * s
            out[t, k] = c[k] - 0.5 * q


@njit(cache=True)
def emission_loglik(W, A, Lsig, out):
    """out[t, k] = log N(y_t; A_k x_t, Sigma_k) for every step t and feature k, Sigma_k = Lsig_k Lsig_k^T.
    W (T, dr + d) rows [x_t; y_t], A (K, d, dr), Lsig (K, d, d) lower triangular, out (T, K).
    Computed as c_k - |Lsig_k^{-1}(y - A_k x)|^2 / 2 through one whitening matrix per feature, so the inner loop
    is a plain dot product that the compiler vectorises (fastmath only in that reduction)."""
    K, d, dr = A.shape
    G = np.empty((K, d, dr + d))
    c = np.empty(K)
    _whitening(A, Lsig, G, c)
    _whitened_norms(W, G, c, out)


@njit(cache=True)
def scaled_evidence(ll, E, rowmax):
    """E[t, k] = exp(ll[t, k] - max_k ll[t, k]) once per sweep, so that forward passes need no exp."""
    T, K = ll.shape
    for t in range(T):
        m = -np.inf
        for k in range(K):
            if ll[t, k] > m:
                m = ll[t, k]
        rowmax[t] = m
        for k in range(K):
            E[t, k] = math.exp(ll[t, k] - m)


@njit(cache=True, fastmath=True)
def _forward_scaled(E, rowmax, act, P):
    """Scaled forward pass on precomputed exp-evidence; returns NaN when a step underflows (caller falls back).
    The active columns are gathered first so the recursion runs on contiguous memory."""
    T = E.shape[0]
    Ka = act.shape[0]
    Et = np.empty((T, Ka))
    for t in range(T):
        for a in range(Ka):
            Et[t, a] = E[t, act[a]]
    Pt = np.empty((Ka, Ka))            # transposed, so the inner loop is a contiguous dot product
    for a in range(Ka):
        for b in range(Ka):
            Pt[b, a] = P[a, b]
    alpha = np.empty(Ka)
    new = np.empty(Ka)
    total = 0.0
    for t in range(T):
        if t == 0:
            for b in range(Ka):
                new[b] = Et[0, b] / Ka
        else:
            for b in range(Ka):
                acc = 0.0
                for a in range(Ka):
                    acc += alpha[a] * Pt[b, a]
                new[b] = acc * Et[t, b]
        s = 0.0
        for a in range(Ka):
            s += new[a]
        if not (s > 1e-280):
            return np.nan
        inv = 1.0 / s
        for a in range(Ka):
            alpha[a] = new[a] * inv
        total += math.log(s) + rowmax[t]
    return total


@njit(cache=True)
def forward_loglik_scaled(ll, E, rowmax, act, eta, dmin):
    """forward_loglik using the per-sweep exp-evidence E; falls back to the log-space pass when the active
    features' evidence underflows relative to the best feature overall."""
    if dmin > 1:
        return forward_loglik(ll, act, eta, dmin)
    P = _transition_matrix(eta, act)
    v = _forward_scaled(E, rowmax, act, P)
    if math.isnan(v):
        return forward_loglik(ll, act, eta, dmin)
    return v


@njit(cache=True)
def _transition_matrix(eta, act):
    Ka = act.shape[0]
    P = np.empty((Ka, Ka))
    for a in range(Ka):
        s = 0.0
        for b in range(Ka):
            s += eta[act[a], act[b]]
        for b in range(Ka):
            P[a, b] = eta[act[a], act[b]] / s
    return P


@njit(cache=True)
def _duration_step(prev, P, Ka, m, out):
    """One step of the expanded chain without evidence: out[b m + s] = sum over (a, r) of prev[a m + r] times the
    probability of (a, r) -> (b, s) (see the module doc; m = dmin >= 2)."""
    last = m - 1
    for b in range(Ka):
        entry = 0.0
        for a in range(Ka):
            if a != b:
                entry += prev[a * m + last] * P[a, b]
        out[b * m] = entry
        for r in range(1, last):
            out[b * m + r] = prev[b * m + r - 1]
        out[b * m + last] = prev[b * m + last - 1] + prev[b * m + last] * P[b, b]


@njit(cache=True)
def _duration_weight(a, r, b, s, P, m):
    """Probability of the expanded transition (a, r) -> (b, s), m = dmin >= 2."""
    last = m - 1
    if s == 0:
        return P[a, b] if (r == last and a != b) else 0.0
    if a != b:
        return 0.0
    if s < last:
        return 1.0 if r == s - 1 else 0.0
    if r == last - 1:
        return 1.0
    return P[b, b] if r == last else 0.0


@njit(cache=True)
def sub_states(z, m):
    """The sub-state of every step of z (its position in its run, capped at m - 1), or -1 from the first step
    whose run began before the previous run reached m - 1 (a z of probability 0)."""
    T = z.shape[0]
    sub = np.empty(T, dtype=np.int64)
    for t in range(T):
        if t == 0:
            sub[t] = 0
        elif z[t] != z[t - 1]:
            if sub[t - 1] != m - 1:
                for u in range(t, T):
                    sub[u] = -1
                return sub
            sub[t] = 0
        else:
            sub[t] = min(sub[t - 1] + 1, m - 1)
    return sub


@njit(cache=True)
def _forward_duration(ll, act, eta, m, keep, alpha_all):
    """The forward recursion on the expanded chain (m = dmin >= 2), each step normalised; alpha_all (T, Ka m) is
    filled when `keep`. Returns log p(y | f, eta, theta)."""
    T = ll.shape[0]
    Ka = act.shape[0]
    n = Ka * m
    P = _transition_matrix(eta, act)
    alpha = np.zeros(n)
    new = np.empty(n)
    total = 0.0
    for t in range(T):
        if t == 0:
            for i in range(n):
                new[i] = 0.0
            for a in range(Ka):
                new[a * m] = 1.0 / Ka
        else:
            _duration_step(alpha, P, Ka, m, new)
        # the largest evidence among the features this step can be in (a forced run can make the best one
        # unreachable, and scaling by it would underflow the rest)
        mx = -np.inf
        for b in range(Ka):
            reachable = False
            for r in range(m):
                if new[b * m + r] > 0.0:
                    reachable = True
            if reachable and ll[t, act[b]] > mx:
                mx = ll[t, act[b]]
        if mx == -np.inf:
            return -np.inf
        s = 0.0
        for b in range(Ka):
            e = math.exp(ll[t, act[b]] - mx)
            for r in range(m):
                new[b * m + r] *= e
                s += new[b * m + r]
        if not (s > 0.0):
            return -np.inf
        for i in range(n):
            alpha[i] = new[i] / s
            if keep:
                alpha_all[t, i] = alpha[i]
        total += math.log(s) + mx
    return total


@njit(cache=True)
def forward_loglik(ll, act, eta, dmin):
    """log p(y_{1:T} | f, eta, theta) with z summed out by the scaled forward recursion."""
    if dmin > 1:
        return _forward_duration(ll, act, eta, dmin, False, np.empty((1, 1)))
    T = ll.shape[0]
    Ka = act.shape[0]
    P = _transition_matrix(eta, act)
    alpha = np.empty(Ka)
    new = np.empty(Ka)
    total = 0.0
    for t in range(T):
        m = -np.inf
        for a in range(Ka):
            v = ll[t, act[a]]
            if v > m:
                m = v
        if m == -np.inf:
            return -np.inf
        s = 0.0
        if t == 0:
            for a in range(Ka):
                new[a] = math.exp(ll[t, act[a]] - m) / Ka
                s += new[a]
        else:
            for b in range(Ka):
                acc = 0.0
                for a in range(Ka):
                    acc += alpha[a] * P[a, b]
                new[b] = acc * math.exp(ll[t, act[b]] - m)
                s += new[b]
        if not (s > 0.0):
            return -np.inf
        for a in range(Ka):
            alpha[a] = new[a] / s
        total += math.log(s) + m
    return total


@njit(cache=True)
def _draw(w, n, total, u):
    """The index drawn from weights w[:n] (summing to `total`) by the uniform u."""
    x = u * total
    c = 0.0
    pick = n - 1
    for i in range(n):
        c += w[i]
        if x < c:
            pick = i
            break
    # guard against picking a zero-probability state through rounding at the end of the cumulative sum
    while w[pick] <= 0.0 and pick > 0:
        pick -= 1
    return pick


@njit(cache=True)
def _ffbs_duration(ll, act, eta, u, z, sample, m):
    """ffbs on the expanded chain (m = dmin >= 2): backward sampling of (feature, sub-state) pairs; z gets the
    features. Target mode scores the pairs that z determines (sub_states). Where the data have no probability
    left under the constraint (numerically), log q = -inf and z is left as it was."""
    T = ll.shape[0]
    Ka = act.shape[0]
    n = Ka * m
    P = _transition_matrix(eta, act)
    alpha = np.empty((T, n))
    total = _forward_duration(ll, act, eta, m, True, alpha)
    if total == -np.inf:
        return -np.inf, total
    local = np.full(ll.shape[1], -1, dtype=np.int64)
    for a in range(Ka):
        local[act[a]] = a
    sub = np.empty(T, dtype=np.int64)
    if not sample:
        for t in range(T):
            if z[t] < 0 or z[t] >= local.shape[0] or local[z[t]] < 0:
                return -np.inf, total
        sub = sub_states(z, m)
        if sub[T - 1] < 0:
            return -np.inf, total
    logq = 0.0
    w = np.empty(n)
    drawn = np.empty(T, dtype=np.int64)    # written into z only once the whole sequence is drawn
    nb = -1
    ns = -1
    for t in range(T - 1, -1, -1):
        s = 0.0
        for a in range(Ka):
            for r in range(m):
                i = a * m + r
                w[i] = alpha[t, i] if nb < 0 else alpha[t, i] * _duration_weight(a, r, nb, ns, P, m)
                s += w[i]
        if not (s > 0.0):
            return -np.inf, total
        if sample:
            pick = _draw(w, n, s, u[t])
            drawn[t] = act[pick // m]
        else:
            pick = local[z[t]] * m + sub[t]
        if w[pick] <= 0.0:
            return -np.inf, total
        logq += math.log(w[pick] / s)
        nb = pick // m
        ns = pick % m
    if sample:
        for t in range(T):
            z[t] = drawn[t]
    return logq, total


@njit(cache=True)
def ffbs(ll, act, eta, u, z, sample, dmin):
    """Forward filtering, backward sampling of z_{1:T} (AOAS eq. 16: the same distribution as backward messages
    with forward sampling), returning log q(z), the probability of the sequence under this proposal.
    sample=True: draw z (global ids written into z) using the uniforms u (T,); sample=False ("target" mode):
    score the given z instead (log q = -inf if it uses a feature outside act, or breaks the minimum duration).
    Returns (log q(z), log p(y | f, eta, theta))."""
    if dmin > 1:
        return _ffbs_duration(ll, act, eta, u, z, sample, dmin)
    T = ll.shape[0]
    Ka = act.shape[0]
    P = _transition_matrix(eta, act)
    alpha = np.empty((T, Ka))
    total = 0.0
    for t in range(T):
        m = -np.inf
        for a in range(Ka):
            v = ll[t, act[a]]
            if v > m:
                m = v
        s = 0.0
        for b in range(Ka):
            if t == 0:
                acc = 1.0 / Ka
            else:
                acc = 0.0
                for a in range(Ka):
                    acc += alpha[t - 1, a] * P[a, b]
            alpha[t, b] = acc * math.exp(ll[t, act[b]] - m)
            s += alpha[t, b]
        for b in range(Ka):
            alpha[t, b] /= s
        total += math.log(s) + m
    local = np.full(ll.shape[1], -1, dtype=np.int64)
    for a in range(Ka):
        local[act[a]] = a
    logq = 0.0
    w = np.empty(Ka)
    nxt = -1
    for t in range(T - 1, -1, -1):
        s = 0.0
        for a in range(Ka):
            if nxt < 0:
                w[a] = alpha[t, a]
            else:
                w[a] = alpha[t, a] * P[a, nxt]
            s += w[a]
        if sample:
            pick = _draw(w, Ka, s, u[t])
            z[t] = act[pick]
        else:
            if z[t] < 0 or z[t] >= local.shape[0] or local[z[t]] < 0:
                return -np.inf, total
            pick = local[z[t]]
        if w[pick] <= 0.0:
            return -np.inf, total
        logq += math.log(w[pick] / s)
        nxt = pick
    return logq, total


@njit(cache=True)
def dirichlet_multinomial(z, act, trans_alpha, sticky_kappa, dmin):
    """log p(z | f) with eta integrated out (docs/segmentation.md, mathematics section 4): per active j a
    Dirichlet-multinomial over the active k with weights b_jk = trans_alpha + sticky_kappa [j = k], times the
    uniform initial state 1/K_i. Only steps from a free sub-state count as transitions (the forced ones have
    probability 1); -inf for a z that breaks the minimum duration."""
    Ka = act.shape[0]
    Kall = 0
    for a in range(Ka):
        if act[a] + 1 > Kall:
            Kall = act[a] + 1
    for t in range(z.shape[0]):
        if z[t] + 1 > Kall:
            Kall = z[t] + 1
    local = np.full(Kall, -1, dtype=np.int64)
    for a in range(Ka):
        local[act[a]] = a
    counts = np.zeros((Ka, Ka))
    T = z.shape[0]
    for t in range(T):
        if local[z[t]] < 0:
            return -np.inf
    sub = sub_states(z, dmin)
    if sub[T - 1] < 0:
        return -np.inf
    for t in range(1, T):
        if sub[t - 1] == dmin - 1:
            counts[local[z[t - 1]], local[z[t]]] += 1.0
    total = -math.log(Ka)
    bsum = Ka * trans_alpha + sticky_kappa
    lg_bsum = math.lgamma(bsum)
    lg_a = math.lgamma(trans_alpha)
    lg_ak = math.lgamma(trans_alpha + sticky_kappa)
    for j in range(Ka):
        nj = 0.0
        row = 0.0
        for k in range(Ka):
            c = counts[j, k]
            if c > 0.0:
                nj += c
                b = trans_alpha + (sticky_kappa if j == k else 0.0)
                row += math.lgamma(c + b) - (lg_ak if j == k else lg_a)
        if nj > 0.0:
            total += lg_bsum - math.lgamma(nj + bsum) + row
    return total


@njit(cache=True)
def shared_flips(ll, E, rowmax, eta, f_row, m_minus, u, n_series, ibp_conc, dmin):
    """Metropolis-Hastings flips of f_ik for every feature k owned by another series (docs/segmentation.md,
    mathematics section 3 step 2): target p(f_ik | F_-ik) p(y_i | f_i, eta, theta), p(f_ik = 1 | F_-ik) =
    m_-ik / (N - 1 + c), z summed out by a forward pass; accepted flips are kept for the next proposals; the series
    keeps at least one feature.
    E, rowmax: scaled_evidence(ll). f_row (K,) bool is updated in place; u (K,) uniforms. Returns (accepted,
    proposed, final log-likelihood)."""
    K = f_row.shape[0]
    n_act = 0
    for k in range(K):
        if f_row[k]:
            n_act += 1
    act = np.empty(n_act, dtype=np.int64)
    j = 0
    for k in range(K):
        if f_row[k]:
            act[j] = k
            j += 1
    current = forward_loglik_scaled(ll, E, rowmax, act, eta, dmin)
    accepted = 0
    proposed = 0
    for k in range(K):
        m = m_minus[k]
        if m == 0:
            continue
        if f_row[k] and n_act == 1:
            continue
        proposed += 1
        turn_on = not f_row[k]
        n_new = n_act + 1 if turn_on else n_act - 1
        cand = np.empty(n_new, dtype=np.int64)
        j = 0
        for kk in range(K):
            on = f_row[kk] if kk != k else turn_on
            if on:
                cand[j] = kk
                j += 1
        log_prior = math.log(m) - math.log(n_series - 1.0 + ibp_conc - m)
        if not turn_on:
            log_prior = -log_prior
        new = forward_loglik_scaled(ll, E, rowmax, cand, eta, dmin)
        log_r = log_prior + new - current
        if math.log(u[k]) < log_r:
            f_row[k] = turn_on
            act = cand
            n_act = n_new
            current = new
            accepted += 1
    return accepted, proposed, current


@njit(cache=True)
def transition_counts(z, K, dmin):
    """n_jk: number of transitions j -> k within one series, from free sub-states only (module doc)."""
    counts = np.zeros((K, K))
    sub = sub_states(z, dmin)
    for t in range(1, z.shape[0]):
        if sub[t - 1] == dmin - 1:
            counts[z[t - 1], z[t]] += 1.0
    return counts
