"""Hyperparameter moves (docs/segmentation.md, mathematics section 3 step 4), on the collapsed state (F, z).

ibp_mass by Gibbs: Gamma(a + K+, b + sum_n c / (c + n - 1)) under a Gamma(a, b) prior (p*(F) is Gamma-shaped in
it); ibp_conc by a log-scale random walk on p*(F); trans_alpha and sticky_kappa by log-scale random walks on the
Dirichlet-multinomial p(z | F) (eta integrated out; valid because eta is redrawn from its full conditional before
it is next used). The log-scale walk carries the Jacobian log(x*/x) because the priors are on x.
"""

from __future__ import annotations

import math

import numpy as np

from learning.segmentation.model import ChainState, harmonic, log_gamma_density, log_ibp_labelled
from learning.segmentation.settings import SegmentationSettings


def _log_pz_all(state: ChainState, trans_alpha: float, sticky_kappa: float) -> float:
    return sum(state.log_pz(i, trans_alpha=trans_alpha, sticky_kappa=sticky_kappa)
               for i in range(state.data.n_series))


def sample_hyperparameters(state: ChainState, settings: SegmentationSettings, rng: np.random.Generator
                           ) -> dict[str, tuple[int, int]]:
    h = state.hyper
    stats: dict[str, tuple[int, int]] = {}
    step = settings.hyper_step
    if settings.sample_ibp_conc:
        a, b = settings.ibp_conc_prior
        new = h.ibp_conc * math.exp(step * rng.standard_normal())
        log_r = (log_ibp_labelled(state.F, h.ibp_mass, new) - log_ibp_labelled(state.F, h.ibp_mass, h.ibp_conc)
                 + log_gamma_density(new, a, b) - log_gamma_density(h.ibp_conc, a, b) + math.log(new / h.ibp_conc))
        ok = math.log(rng.random()) < log_r
        if ok:
            h.ibp_conc = new
        stats["ibp_conc"] = (int(ok), 1)
    if settings.sample_ibp_mass:
        a, b = settings.ibp_mass_prior
        K_plus = int(state.F.any(axis=0).sum())
        h.ibp_mass = float(rng.gamma(a + K_plus, 1.0 / (b + harmonic(state.data.n_series, h.ibp_conc))))
        stats["ibp_mass"] = (1, 1)
    if settings.sample_trans_alpha or settings.sample_sticky_kappa:
        current = _log_pz_all(state, h.trans_alpha, h.sticky_kappa)
        for name, flag, prior in (("trans_alpha", settings.sample_trans_alpha, settings.trans_alpha_prior),
                                  ("sticky_kappa", settings.sample_sticky_kappa, settings.sticky_kappa_prior)):
            if not flag:
                continue
            old = getattr(h, name)
            if old <= 0.0:
                continue
            new = old * math.exp(step * rng.standard_normal())
            alpha = new if name == "trans_alpha" else h.trans_alpha
            kappa = new if name == "sticky_kappa" else h.sticky_kappa
            proposed = _log_pz_all(state, alpha, kappa)
            log_r = (proposed - current + log_gamma_density(new, *prior) - log_gamma_density(old, *prior)
                     + math.log(new / old))
            ok = math.log(rng.random()) < log_r
            if ok:
                setattr(h, name, new)
                current = proposed
            stats[name] = (int(ok), 1)
    return stats


def log_hyperprior(state: ChainState, settings: SegmentationSettings) -> float:
    """log p(hyperparameters) of those that move (added to the joint as AOAS traces do)."""
    h = state.hyper
    total = 0.0
    for name, flag, prior in (("ibp_mass", settings.sample_ibp_mass, settings.ibp_mass_prior),
                              ("ibp_conc", settings.sample_ibp_conc, settings.ibp_conc_prior),
                              ("trans_alpha", settings.sample_trans_alpha, settings.trans_alpha_prior),
                              ("sticky_kappa", settings.sample_sticky_kappa, settings.sticky_kappa_prior)):
        if flag:
            total += log_gamma_density(getattr(h, name), *prior)
    return total
