"""Birth/death of unique features (owned by one series alone).

- `data_birth_death`: the collapsed data-driven move of AOAS section 6.6 as docs/segmentation.md, mathematics
  section 3 step 5 states it: the newborn's auxiliary emission is the posterior mean given a random window of the
  series; z*(i) is proposed by forward filtering, backward sampling under auxiliary means; accepted on the
  collapsed joint of section 4.
- `prior_birth_death`: the seed paper's (Fox 2009) reversible jump with the newborn's theta and eta drawn from
  their priors and z summed out, run inside the instantiated block (labelled IBP prior, so the death choice
  1 / n_i is counted once).
"""

from __future__ import annotations

import math

import numpy as np

from learning.segmentation import mniw
from learning.segmentation import model
from learning.segmentation.model import ChainState
from learning.segmentation.moves.features import Instantiated


def _choose_window(T: int, rng: np.random.Generator, wmin: int, wmax: int) -> tuple[int, int]:
    length = min(int(rng.integers(wmin, wmax + 1)), T)
    start = int(rng.integers(0, T - length + 1))
    return start, start + length


def _aux_loglik(state: ChainState, i: int, raw: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Emission log-likelihoods of series i under the auxiliary (posterior-mean) theta of each given statistic."""
    A, Lsig = state.posterior_means(raw, counts)
    out = np.empty((state.data.length(i), raw.shape[0]))
    state.emission_loglik(i, A, Lsig, out)
    return out


def _aux_eta(state: ChainState, Ka: int) -> np.ndarray:
    """Auxiliary transitions: the prior means trans_alpha + sticky_kappa [j = k]."""
    return np.full((Ka, Ka), state.hyper.trans_alpha) + state.hyper.sticky_kappa * np.eye(Ka)


def _log_prior_ratio(state: ChainState, F_star: np.ndarray) -> float:
    """log p*(F*) - log p*(F) (for one new unique feature: log(mass c) - log(N - 1 + c))."""
    h = state.hyper
    return (model.log_ibp_labelled(F_star, h.ibp_mass, h.ibp_conc)
            - model.log_ibp_labelled(state.F, h.ibp_mass, h.ibp_conc))


def _unique_features(state: ChainState, i: int) -> np.ndarray:
    owners = state.owners()
    act = state.active(i)
    return act[owners[act] == 1]


def data_birth_death(state: ChainState, i: int, rng: np.random.Generator, anneal: float,
                     wmin: int, wmax: int) -> tuple[int, int, bool]:
    """One collapsed data-driven birth or death proposal for series i. Returns (accepted, proposed, was_birth)."""
    N = state.data.n_series
    T = state.data.length(i)
    act = state.active(i)
    Ka = act.size
    unique = _unique_features(state, i)
    can_death = unique.size > 0 and Ka > 1
    birth = (not can_death) or rng.random() < 0.5
    w0, w1 = _choose_window(T, rng, wmin, wmax)
    D = state.P0.shape[0]
    raw_window = np.empty((D, D))
    mniw.window_stats(state.data.W[i], w0, w1, raw_window)
    z_old = state.z(i).copy()
    u = rng.random(T)

    if birth:
        new_id = state.K                                   # provisional id (column appended on acceptance)
        feats_new = np.append(act, new_id)
        raw_fwd = np.concatenate([state.raw[act], raw_window[None]])
        cnt_fwd = np.append(state.counts[act], w1 - w0)
        ll_fwd = _aux_loglik(state, i, raw_fwd, cnt_fwd)
        zl_new = np.empty(T, dtype=np.int64)
        local_all = np.arange(Ka + 1, dtype=np.int64)
        logq_fwd, _ = state.ffbs(i, ll_fwd, local_all, _aux_eta(state, Ka + 1), u, zl_new, True)
        if logq_fwd == -math.inf:   # no sequence drawn (the data have no probability left under the proposal)
            return 0, 1, birth
        z_new = feats_new[zl_new]
        # proposed statistics over the touched features (act and the newborn)
        old_raw_i, old_cnt_i = state.series_stats(i, z_old, feats_new)
        new_raw_i, new_cnt_i = state.series_stats(i, z_new, feats_new)
        base_raw = np.concatenate([state.raw[act], np.zeros((1, D, D))])
        base_cnt = np.append(state.counts[act], 0)
        raw_star = base_raw - old_raw_i + new_raw_i
        cnt_star = base_cnt - old_cnt_i + new_cnt_i
        # reverse: death of the newborn from the proposed state, auxiliaries from the proposed statistics
        ll_rev = _aux_loglik(state, i, raw_star[:Ka], cnt_star[:Ka])
        local_old = np.searchsorted(act, z_old).astype(np.int64)
        logq_rev, _ = state.ffbs(i, ll_rev, np.arange(Ka, dtype=np.int64), _aux_eta(state, Ka), u, local_old, False)
        log_choice_fwd = math.log(0.5) if can_death else 0.0
        log_choice_rev = math.log(0.5) - math.log(unique.size + 1)
        F_star = np.hstack([state.F, np.zeros((N, 1), dtype=bool)])
        F_star[i, -1] = True
        d_pF = _log_prior_ratio(state, F_star)
        d_pz = state.log_pz(i, z_new, feats_new) - state.log_pz(i)
        logm_star = state.log_marginal_of(raw_star, cnt_star)
        d_m = float(logm_star.sum() - state.logm[act].sum())
    else:
        kill = int(unique[int(rng.integers(unique.size))])
        feats_new = act[act != kill]
        ll_fwd = _aux_loglik(state, i, state.raw[feats_new], state.counts[feats_new])
        zl_new = np.empty(T, dtype=np.int64)
        logq_fwd, _ = state.ffbs(i, ll_fwd, np.arange(Ka - 1, dtype=np.int64), _aux_eta(state, Ka - 1), u, zl_new,
                                 True)
        if logq_fwd == -math.inf:
            return 0, 1, birth
        z_new = feats_new[zl_new]
        old_raw_i, old_cnt_i = state.series_stats(i, z_old, act)
        new_raw_i, new_cnt_i = state.series_stats(i, z_new, act)
        raw_star = state.raw[act] - old_raw_i + new_raw_i      # the killed feature's entry ends empty
        cnt_star = state.counts[act] - old_cnt_i + new_cnt_i
        # reverse: rebirth of `kill` from the same window, the others' auxiliaries from the proposed statistics
        keep = act != kill
        raw_rev = raw_star.copy()
        cnt_rev = cnt_star.copy()
        raw_rev[~keep] = raw_window
        cnt_rev[~keep] = w1 - w0
        ll_rev = _aux_loglik(state, i, raw_rev, cnt_rev)
        local_old = np.searchsorted(act, z_old).astype(np.int64)
        logq_rev, _ = state.ffbs(i, ll_rev, np.arange(Ka, dtype=np.int64), _aux_eta(state, Ka), u, local_old, False)
        can_death_after = unique.size - 1 > 0 and Ka - 1 > 1
        log_choice_fwd = math.log(0.5) - math.log(unique.size)
        log_choice_rev = math.log(0.5) if can_death_after else 0.0
        F_star = state.F.copy()
        F_star[i, kill] = False
        d_pF = _log_prior_ratio(state, F_star)
        d_pz = state.log_pz(i, z_new, feats_new) - state.log_pz(i)
        logm_star = state.log_marginal_of(raw_star[keep], cnt_star[keep])
        d_m = float(logm_star.sum() - state.logm[act].sum())

    log_hastings = (logq_rev + log_choice_rev) - (logq_fwd + log_choice_fwd)
    if anneal == 0.0:
        if not math.isfinite(log_hastings):
            return 0, 1, birth
        log_r = d_pF + d_pz + d_m
    else:
        log_r = d_pF + d_pz + d_m + anneal * log_hastings
    if not (math.log(rng.random()) < log_r):
        return 0, 1, birth
    # accept
    if birth:
        new_id = state.add_feature()
        state.F[i, new_id] = True
        state.raw[feats_new] = raw_star
        state.counts[feats_new] = cnt_star
        state.logm[feats_new] = logm_star
        state.z(i)[:] = z_new
    else:
        state.F[i, kill] = False
        state.raw[act] = raw_star
        state.counts[act] = cnt_star
        state.logm[feats_new] = logm_star
        state.logm[kill] = 0.0
        state.z(i)[:] = z_new
        state.drop_unowned()
    return 1, 1, birth


def prior_birth_death(state: ChainState, inst: Instantiated, i: int, rng: np.random.Generator,
                      slot: int) -> tuple[int, int, bool]:
    """The seed paper's unique-feature move for series i, inside the instantiated block (before z is sampled):
    birth of a feature whose theta and eta entries are drawn from their priors (their densities cancel against
    the proposal), or death of a unique feature chosen uniformly; z summed out by a forward pass.
    `slot` is the spare column (>= state.K) the newborn takes. Returns (accepted, proposed, was_birth)."""
    act = state.active(i)
    Ka = act.size
    unique = _unique_features(state, i)
    can_death = unique.size > 0 and Ka > 1
    birth = (not can_death) or rng.random() < 0.5
    ll = inst.ll[i]
    eta = inst.eta[i]
    current = state.forward_loglik(i, ll, act, eta)
    if birth:
        A, Lsig = mniw.draw_prior(1, state.prior, rng)
        col = np.empty((state.data.length(i), 1))
        state.emission_loglik(i, A, Lsig, col)
        ll[:, slot] = col[:, 0]
        cand = np.append(act, slot).astype(np.int64)
        new = state.forward_loglik(i, ll, cand, eta)
        F_star = state.F.copy()
        F_star[i, slot] = True
        log_r = (new - current + _log_prior_ratio(state, F_star) - math.log(unique.size + 1) + math.log(0.5)
                 - (math.log(0.5) if can_death else 0.0))
    else:
        kill = int(unique[int(rng.integers(unique.size))])
        cand = act[act != kill]
        new = state.forward_loglik(i, ll, cand, eta)
        can_death_after = unique.size - 1 > 0 and Ka - 1 > 1
        F_star = state.F.copy()
        F_star[i, kill] = False
        log_r = (new - current + _log_prior_ratio(state, F_star) + math.log(unique.size) - math.log(0.5)
                 + (math.log(0.5) if can_death_after else 0.0))
    if not (math.log(rng.random()) < log_r):
        return 0, 1, birth
    if birth:
        state.F[i, slot] = True
    else:
        state.F[i, kill] = False
    return 1, 1, birth
