"""Steps 1-3 of a sweep (docs/segmentation.md, mathematics section 3): instantiate theta and eta from their full
conditionals, flip shared features by Metropolis-Hastings with z summed out, then block-sample every z^(i)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from learning.segmentation import hmm
from learning.segmentation.model import ChainState


@dataclass
class Instantiated:
    """theta for every feature and eta per series, with the emission log-likelihood matrices (T_i, K)."""

    A: np.ndarray
    Lsig: np.ndarray
    eta: list[np.ndarray]
    ll: list[np.ndarray]


def draw_eta(state: ChainState, i: int, rng: np.random.Generator, size: int) -> np.ndarray:
    """eta^(i) (size x size): for active j, pi_j ~ Dirichlet(trans_alpha + sticky_kappa [j = k] + n_jk) over the
    active k, scaled by C_j ~ Gamma(K_i trans_alpha + sticky_kappa, 1) (AOAS eqs. 19-20, the exact update);
    every other entry from the prior Gamma(trans_alpha + sticky_kappa [j = k], 1)."""
    h = state.hyper
    base = np.full((size, size), h.trans_alpha) + h.sticky_kappa * np.eye(size)
    eta = rng.gamma(base)
    act = state.active(i)
    Ka = act.size
    counts = state.transition_counts(i)[np.ix_(act, act)]
    g = rng.gamma(base[:Ka, :Ka] + counts)
    C = rng.gamma(np.full(Ka, Ka * h.trans_alpha + h.sticky_kappa))
    eta[np.ix_(act, act)] = g / g.sum(axis=1, keepdims=True) * C[:, None]
    return np.maximum(eta, 1e-300)


def instantiate(state: ChainState, rng: np.random.Generator, extra: int = 0) -> Instantiated:
    """Step 1, plus the per-sweep emission matrices; `extra` spare columns for features born in this block."""
    A, Lsig = state.draw_posterior(rng)
    size = state.K + extra
    eta, ll = [], []
    for i in range(state.data.n_series):
        eta.append(draw_eta(state, i, rng, size))
        out = np.full((state.data.length(i), size), -np.inf)
        state.emission_loglik(i, A, Lsig, out)
        ll.append(out)
    return Instantiated(A, Lsig, eta, ll)


def flip_shared(state: ChainState, inst: Instantiated, rng: np.random.Generator) -> tuple[int, int]:
    """Step 2: MH flips of f_ik for features owned by other series, series in order (held ones left as they are),
    accepted flips kept."""
    accepted = proposed = 0
    N = state.data.n_series
    if N < 2:
        return 0, 0
    for i in state.data.free_series:
        m_minus = (state.F.sum(axis=0) - state.F[i]).astype(np.int64)
        u = rng.random(state.K)
        row = np.ascontiguousarray(state.F[i])
        ll = state.blocked_ll(i, np.ascontiguousarray(inst.ll[i][:, :state.K]))
        E = np.empty_like(ll)
        rowmax = np.empty(ll.shape[0])
        hmm.scaled_evidence(ll, E, rowmax)
        a, p, _ = hmm.shared_flips(ll, E, rowmax, inst.eta[i], row, m_minus, u, N, state.hyper.ibp_conc,
                                    state.dmin)
        state.F[i] = row
        accepted += a
        proposed += p
    return accepted, proposed


def sample_states(state: ChainState, inst: Instantiated, rng: np.random.Generator) -> float:
    """Step 3: block-sample z^(i) for every series but the held ones; returns the seed paper's score
    sum_i log p(y_i | f_i, eta, theta) (z summed out) under the instantiated parameters."""
    total = 0.0
    for i in range(state.data.n_series):
        act = state.active(i)
        if state.data.is_held(i):
            total += state.forward_loglik(i, inst.ll[i], act, inst.eta[i])
            continue
        u = rng.random(state.data.length(i))
        z_i = state.z(i)
        _, loglik = state.ffbs(i, inst.ll[i], act, inst.eta[i], u, z_i, True)
        total += loglik
    return total
