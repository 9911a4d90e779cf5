"""'Getting it right' joint-distribution tests (Geweke 2004; docs/segmentation.md, mathematics section 5) for the
feature moves.

Successive-conditional simulator: alternate y ~ p(y | z, F) (a fresh theta from its prior each time, the first
step fixed) with one sampler sweep restricted to the move under test; the chain's (F, z) must then follow the
prior p(F, z), conditioned on every series owning a feature. Forward draws from that prior give the reference.
Tiny problems: N = 3 series, T_i = 5 (4 modelled steps), d = 1; annealing off; hyperparameters fixed. Statistics
that expose p(F) errors: K+, unique features and K_i of one series, duplicate columns, used features, the number
of label changes in one series. Means are compared with batch-means standard errors (autocorrelation-aware).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from learning.segmentation import model, mniw
from learning.segmentation.model import ChainState, Hyperparameters, SeriesData
from learning.segmentation.sampler import sweep
from learning.segmentation.settings import SegmentationSettings

N_SERIES, T, MASS, CONC, ALPHA, KAPPA = 3, 5, 1.5, 1.0, 1.0, 2.0
PRIOR = mniw.MNIWPrior(nu0=3.0, S0=np.array([[0.5]]), K0=np.array([[1.0]]), M=np.zeros((1, 1)))


def stats_of(F: np.ndarray, z: list[np.ndarray], series: int = 0) -> np.ndarray:
    F = F[:, F.any(axis=0)]
    m = F.sum(axis=0)
    cols = {tuple(c) for c in F.T.astype(int)}
    used = len({int(v) for zz in z for v in zz})
    s = series
    return np.array([F.shape[1], int(((m == 1) & F[s]).sum()), int(F[s].sum()), F.shape[1] - len(cols), used,
                     int((np.diff(z[s]) != 0).sum())], dtype=float)


NAMES = ("K+", "unique features of series 0", "K_0", "duplicate columns", "used features",
         "label changes in series 0")


def prior_draw(rng: np.random.Generator, mass: float, n_series: int = N_SERIES, dmin: int = 1,
               blocks: tuple[int, ...] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """Two-parameter IBP by the sequential (buffet) construction, rejected until every series owns a feature;
    then z^(i) with a uniform first state and Dirichlet(alpha + kappa [j = k]) rows over the owned features, a
    run staying put for its first dmin - 1 steps. `blocks`: the chain runs over blocks of these lengths (rows),
    each block one label."""
    while True:
        cols: list[list[int]] = []
        for n in range(n_series):
            for c in cols:
                c.append(1 if rng.random() < sum(c) / (CONC + n) else 0)
            for _ in range(rng.poisson(mass * CONC / (CONC + n))):
                cols.append([0] * n + [1])
        if not cols:
            continue
        F = np.array(cols, dtype=bool).T
        if F.any(axis=1).all():
            break
    z = []
    for i in range(n_series):
        act = np.flatnonzero(F[i])
        Ka = act.size
        P = rng.gamma(ALPHA + KAPPA * np.eye(Ka))
        C = np.cumsum(P / P.sum(axis=1, keepdims=True), axis=1)
        steps = T - 1 if blocks is None else len(blocks)
        u = rng.random(steps)
        s = min(int(u[0] * Ka), Ka - 1)
        zi = [s]
        run = 1
        for t in range(1, steps):
            if run >= dmin:
                s = min(int(np.searchsorted(C[s], u[t], side="right")), Ka - 1)
            run = run + 1 if s == zi[-1] else 1
            zi.append(s)
        zi = np.array(zi) if blocks is None else np.repeat(zi, blocks)
        z.append(act[zi])
    return F, z


# The affine model: y_t = a y_{t-1} + b + e_t, the intercept's prior precision other than the slope's.
AFFINE_PRIOR = mniw.MNIWPrior(nu0=3.0, S0=np.array([[0.5]]), K0=np.diag([1.0, 0.4]), M=np.zeros((1, 2)))


# The mixture (AR order 0 with the intercept, the strokes model's emission): y_t = b + e_t, every row modelled.
MIXTURE_PRIOR = mniw.MNIWPrior(nu0=3.0, S0=np.array([[0.5]]), K0=np.array([[0.4]]), M=np.zeros((1, 1)))


def regenerate_data(F: np.ndarray, z: list[np.ndarray], rng: np.random.Generator, prior: mniw.MNIWPrior = PRIOR,
                    ar_order: int = 1) -> list[np.ndarray]:
    A, L = mniw.draw_prior(F.shape[1], prior, rng)
    if ar_order == 0:   # one row per label
        return [np.array([A[k] @ [1.0] + L[k] @ rng.standard_normal(1) for k in zi]) for zi in z]
    affine = prior.dr == 2
    series = []
    for zi in z:
        y = np.empty((T, 1))
        y[0] = 0.7
        for t in range(1, T):
            k = zi[t - 1]
            x = np.array([y[t - 1, 0], 1.0]) if affine else y[t - 1]
            y[t] = A[k] @ x + L[k] @ rng.standard_normal(1)
        series.append(y)
    return series


def batch_means(x: np.ndarray, batches: int = 50) -> tuple[np.ndarray, np.ndarray]:
    n = x.shape[0] // batches * batches
    b = x[:n].reshape(batches, -1, x.shape[1]).mean(axis=1)
    return x[:n].mean(axis=0), b.std(axis=0, ddof=1) / math.sqrt(batches)


def run_joint_chain(settings: SegmentationSettings, iterations: int, seed: int, n_series: int = N_SERIES,
                    prior: mniw.MNIWPrior = PRIOR, blocks: tuple[int, ...] | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    F, z = prior_draw(rng, MASS, n_series, settings.min_duration, blocks)
    hyper = Hyperparameters(MASS, CONC, ALPHA, KAPPA)
    # a block of rows starting at row j begins at sample j + 1 (AR order 1)
    switch = None if blocks is None else [np.cumsum((0,) + blocks[:-1]) + 1] * n_series
    out = []
    for it in range(iterations):
        series = regenerate_data(F, z, rng, prior, settings.ar_order)
        data = SeriesData.from_scaled(series, settings.ar_order, intercept=settings.intercept, switch_points=switch)
        state = ChainState(data, prior, F, np.concatenate(z), hyper, min_duration=settings.min_duration)
        sweep(state, settings, rng, it)
        state.check()
        F = state.F.copy()
        z = [state.z(i).copy() for i in range(n_series)]
        out.append(stats_of(F, z))
    return np.array(out)


def prior_stats(draws: int, seed: int, mass: float = MASS, n_series: int = N_SERIES, dmin: int = 1,
                blocks: tuple[int, ...] | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([stats_of(*prior_draw(rng, mass, n_series, dmin, blocks)) for _ in range(draws)])


def z_scores(chain: np.ndarray, reference: np.ndarray) -> np.ndarray:
    mc, se_c = batch_means(chain)
    mr = reference.mean(axis=0)
    se_r = reference.std(axis=0, ddof=1) / math.sqrt(reference.shape[0])
    return (mc - mr) / np.sqrt(se_c ** 2 + se_r ** 2 + 1e-12)


BASE = dict(sample_ibp_mass=False, sample_ibp_conc=False, sample_trans_alpha=False, sample_sticky_kappa=False,
            anneal_iterations=0, temper_fraction=0.0, split_merge=0, window_min=1, window_max=3, ibp_mass=MASS,
            ibp_conc=CONC, trans_alpha=ALPHA, sticky_kappa=KAPPA)
ITERATIONS = 4000
THRESHOLD = 4.0


@pytest.fixture(scope="module")
def reference_one():
    return prior_stats(20000, seed=99, n_series=1)


@pytest.fixture(scope="module")
def reference_three():
    return prior_stats(20000, seed=98, n_series=3)


def _assert_matches(chain, reference, names=NAMES):
    z = z_scores(chain, reference)
    msg = ", ".join(f"{n}: z={v:+.1f}" for n, v in zip(names, z))
    assert np.all(np.abs(z) < THRESHOLD), msg


def test_data_driven_birth_death_alone_leaves_the_prior_invariant(reference_one):
    # one series: every feature is unique, so birth/death alone is ergodic on F (with z from its Gibbs step)
    settings = SegmentationSettings(flips=False, births="data", **BASE)
    _assert_matches(run_joint_chain(settings, ITERATIONS, seed=2, n_series=1), reference_one)


def test_prior_birth_death_alone_leaves_the_prior_invariant(reference_one):
    settings = SegmentationSettings(flips=False, births="prior", **BASE)
    _assert_matches(run_joint_chain(settings, ITERATIONS, seed=3, n_series=1), reference_one)


def test_shared_flips_with_birth_death_leave_the_prior_invariant(reference_three):
    # flips cannot change the number of features; with three series they need birth/death to be ergodic
    settings = SegmentationSettings(flips=True, births="data", **BASE)
    _assert_matches(run_joint_chain(settings, ITERATIONS, seed=1, n_series=3), reference_three)


def test_split_merge_with_flips_and_births_leaves_the_prior_invariant(reference_three):
    settings = SegmentationSettings(flips=True, births="data", **{**BASE, "split_merge": 1})
    _assert_matches(run_joint_chain(settings, ITERATIONS, seed=4, n_series=3), reference_three)


def test_every_move_with_a_minimum_duration_leaves_the_prior_invariant():
    """Runs last at least 2 of the 4 modelled steps: flips, births, block sampling and split-merge on the expanded
    chain; the label changes per series (at most one here) expose a wrong duration rule."""
    reference = prior_stats(20000, seed=97, n_series=3, dmin=2)
    settings = SegmentationSettings(flips=True, births="data", min_duration=2, **{**BASE, "split_merge": 1})
    _assert_matches(run_joint_chain(settings, ITERATIONS, seed=6, n_series=3), reference)


def test_every_move_with_switches_only_at_block_starts_leaves_the_prior_invariant():
    """The 4 modelled steps in blocks of 2, 1 and 1 rows, the label constant within a block (a move between two
    rests): flips, births, block sampling and split-merge on the chain over blocks; the label changes per series
    (at most two here, never inside the first block) expose a move that breaks a block or miscounts its
    transitions."""
    blocks = (2, 1, 1)
    reference = prior_stats(20000, seed=96, n_series=3, blocks=blocks)
    settings = SegmentationSettings(flips=True, births="data", **{**BASE, "split_merge": 1})
    chain = run_joint_chain(settings, 2500, seed=7, n_series=3, blocks=blocks)
    _assert_matches(chain, reference)


def test_every_move_with_the_affine_model_leaves_the_prior_invariant(reference_three):
    settings = SegmentationSettings(flips=True, births="data", intercept=True, **{**BASE, "split_merge": 1})
    _assert_matches(run_joint_chain(settings, ITERATIONS, seed=5, n_series=3, prior=AFFINE_PRIOR), reference_three)


def test_every_move_with_the_mixture_emission_leaves_the_prior_invariant(reference_three):
    """AR order 0 with the intercept (the strokes model): the same four labels per series, now every row its own
    observation."""
    settings = SegmentationSettings(flips=True, births="data", ar_order=0, intercept=True,
                                    **{**BASE, "split_merge": 1})
    _assert_matches(run_joint_chain(settings, 3000, seed=6, n_series=3, prior=MIXTURE_PRIOR), reference_three)


def test_the_joint_test_detects_the_class_form_double_count(reference_one, monkeypatch):
    """The public codebases' error must fail: the class-form IBP (with 1 / prod K_h!) combined with the 1 / n_i
    death choice, which makes the number of unique features ~ mass^u / (u!)^2 instead of Poisson."""
    from math import lgamma

    original = model.log_ibp_labelled

    def class_form(F, mass, conc):
        F = F[:, F.any(axis=0)]
        counts = np.unique(F.T, axis=0, return_counts=True)[1] if F.shape[1] else np.array([], dtype=int)
        return original(F, mass, conc) - sum(lgamma(c + 1) for c in counts)

    monkeypatch.setattr(model, "log_ibp_labelled", class_form)
    settings = SegmentationSettings(flips=False, births="data", **BASE)
    z = z_scores(run_joint_chain(settings, 1500, seed=2, n_series=1), reference_one)
    assert np.max(np.abs(z)) > THRESHOLD, z


def _tempered_chain(births: str, power: float, iterations: int, seed: int, y: np.ndarray,
                    monkeypatch) -> np.ndarray:
    from learning.segmentation import sampler

    monkeypatch.setattr(sampler, "tempering_power", lambda iteration, settings: power)
    settings = SegmentationSettings(flips=False, births=births, **BASE)
    data = SeriesData.from_scaled([y], 1)
    rng = np.random.default_rng(seed)
    state = ChainState(data, PRIOR, np.ones((1, 1), dtype=bool), np.zeros(data.length(0), np.int64),
                       Hyperparameters(MASS, CONC, ALPHA, KAPPA))
    out = []
    for it in range(iterations):
        sweep(state, settings, rng, it)
        out.append(stats_of(state.F, [state.z(0).copy()]))
    return np.array(out)


def test_tempered_moves_all_target_the_same_tempered_posterior(monkeypatch):
    """At a fixed beta < 1 the seed paper's prior births (instantiated theta, z summed out by forward passes over
    tempered emissions) and the collapsed data-driven births (tempered marginals) must leave the same distribution
    on fixed data. A control in which the emissions are left untempered must be caught."""
    rng = np.random.default_rng(3)
    y = np.concatenate([np.cumsum(rng.normal(0, 0.3, 5)), 2.0 * 0.5 ** np.arange(5) + rng.normal(0, 0.3, 5)])[:, None]

    def disagreement() -> np.ndarray:
        a, b = (_tempered_chain(births, 0.4, 4000, seed, y, monkeypatch)
                for births, seed in (("prior", 1), ("data", 2)))
        (ma, sa), (mb, sb) = batch_means(a), batch_means(b)
        return (ma - mb) / np.sqrt(sa ** 2 + sb ** 2 + 1e-12)

    z = disagreement()
    assert np.all(np.abs(z) < THRESHOLD), ", ".join(f"{n}: z={v:+.1f}" for n, v in zip(NAMES, z))
    tempered = ChainState.emission_loglik

    def untempered(self, i, A, Lsig, out):
        power, self.power = self.power, 1.0
        try:
            tempered(self, i, A, Lsig, out)
        finally:
            self.power = power

    monkeypatch.setattr(ChainState, "emission_loglik", untempered)
    assert np.max(np.abs(disagreement())) > THRESHOLD


# A held series (a library's stored demonstration): features 0 and 1, its four modelled rows 0 0 1 1.
HELD_F, HELD_Z = np.array([True, True]), np.array([0, 0, 1, 1])


def given_held_draw(rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """(F, z) of series 1 and 2 from the prior given series 0 as held: the buffet goes on from series 0's two
    dishes (rows are exchangeable), rejected until both own a feature; their z as in `prior_draw`."""
    while True:
        cols = [[1], [1]]
        for n in (1, 2):
            for c in cols:
                c.append(1 if rng.random() < sum(c) / (CONC + n) else 0)
            for _ in range(rng.poisson(MASS * CONC / (CONC + n))):
                cols.append([0] * n + [1])
        F = np.array(cols, dtype=bool).T
        if F[1:].any(axis=1).all():
            break
    z = [HELD_Z.copy()]
    for i in (1, 2):
        act = np.flatnonzero(F[i])
        P = rng.gamma(ALPHA + KAPPA * np.eye(act.size))
        C = np.cumsum(P / P.sum(axis=1, keepdims=True), axis=1)
        u = rng.random(T - 1)
        s = [min(int(u[0] * act.size), act.size - 1)]
        for t in range(1, T - 1):
            s.append(min(int(np.searchsorted(C[s[-1]], u[t], side="right")), act.size - 1))
        z.append(act[np.array(s)])
    return F, z


def test_every_move_with_a_held_series_leaves_the_prior_given_it_invariant():
    """Series 0 held (its features and labels given, as a library's stored demonstration when it grows): flips,
    births and split-merge on series 1 and 2 must leave p(F, z | series 0's) invariant, series 0 untouched."""
    rng = np.random.default_rng(11)
    reference = np.array([stats_of(*given_held_draw(rng), series=1) for _ in range(20000)])
    settings = SegmentationSettings(flips=True, births="data", **{**BASE, "split_merge": 1})
    F, z = given_held_draw(rng)
    hyper = Hyperparameters(MASS, CONC, ALPHA, KAPPA)
    out = []
    for it in range(2000):
        data = SeriesData.from_scaled(regenerate_data(F, z, rng), 1, held=[True, False, False])
        state = ChainState(data, PRIOR, F, np.concatenate(z), hyper)
        sweep(state, settings, rng, it)
        state.check()
        F, z = state.F.copy(), [state.z(i).copy() for i in range(3)]
        assert np.array_equal(F[0, :2], HELD_F) and not F[0, 2:].any() and np.array_equal(z[0], HELD_Z)
        out.append(stats_of(F, z, series=1))
    _assert_matches(np.array(out), reference, tuple(n.replace("series 0", "series 1") for n in NAMES))
