"""The split-merge proposal (learning/segmentation/moves/splitmerge.py): its proposal probabilities are exact, i.e.
"target" mode scores exactly what sample mode drew, accepted moves keep the running statistics exact, and the move
leaves the prior invariant on its own (Geweke, with only the z Gibbs step beside it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from learning.segmentation.model import ChainState, Hyperparameters, SeriesData
from learning.segmentation.moves import splitmerge
from learning.segmentation.sampler import make_prior
from learning.segmentation.settings import SegmentationSettings
from learning.segmentation.synthetic import switching_var


def _state(seed: int = 0, lumped: bool = False, block: int = 0, min_duration: int = 1) -> ChainState:
    """Three series of a 3-behaviour switching VAR (d = 2), labelled by the truth except that series 1's steps of
    behaviour 0 have a feature of their own (something to merge); lumped: behaviours 1 and 2 also share one feature
    (something to split). block > 0: behaviours change only every `block` rows (each block takes its first row's
    label); min_duration: runs shorter than that take the label before them."""
    rng = np.random.default_rng(seed)
    dyn = [np.array([[0.9, 0.2], [-0.2, 0.9]]), np.array([[0.5, 0.0], [0.0, 1.1]]), np.array([[1.0, -0.4], [0.3, 0.6]])]
    series, labels = switching_var([60, 70, 80], dyn, 0.3, 12, [[0, 1, 2], [0, 1], [1, 2]], rng)
    settings = SegmentationSettings()
    for lab in labels:                              # the modelled rows lab[1:]; a short run joins the one before
        while True:
            edges = np.flatnonzero(np.diff(lab[1:])) + 2
            runs = np.diff(np.concatenate([edges, [len(lab)]]))
            short = [e for e, n in zip(edges, runs) if n < min_duration]
            if not short:
                break
            lab[short[0]:short[0] + runs[list(edges).index(short[0])]] = lab[short[0] - 1]
    switch = [np.arange(1, len(y), block) for y in series] if block else None
    if block:
        labels = [np.concatenate([lab[:1], np.repeat(lab[1::block], block)[:len(lab) - 1]]) for lab in labels]
    data = SeriesData.from_scaled(series, 1, switch_points=switch)
    z = np.concatenate([lab[1:] for lab in labels]).astype(np.int64)
    F = np.zeros((3, 4), dtype=bool)
    for i, lab in enumerate(labels):
        F[i, np.unique(lab[1:])] = True
    # behaviour 0's steps of series 1 get their own feature 3
    o = data.offsets
    seg = z[o[1]:o[2]]
    seg[seg == 0] = 3
    F[1, 0], F[1, 3] = False, True
    if lumped:
        z[z == 2] = 1
        F[:, 1] |= F[:, 2]
        F[:, 2] = False
        F = F[:, [0, 1, 3]]
        z[z == 3] = 2
    return ChainState(data, make_prior(series, settings), F, z, Hyperparameters(2.0, 1.0, 1.0, 10.0),
                      min_duration=min_duration)


@pytest.mark.parametrize("seed, block, min_duration, power", [(0, 0, 1, 1.0), (1, 0, 1, 1.0), (2, 0, 1, 0.4),
                                                             (3, 5, 1, 1.0), (4, 0, 3, 1.0), (5, 4, 1, 0.4)])
def test_split_allocation_target_mode_scores_what_sample_mode_drew(seed, block, min_duration, power):
    """Also where behaviours change only at block starts, with a minimum duration and tempered."""
    state = _state(block=block, min_duration=min_duration)
    state.power = power
    state.recompute_stats()
    rng = np.random.default_rng(seed)
    z = [state.z(l).copy() for l in range(3)]
    K = state.K
    km, i, j = 1, 0, 2                              # feature 1 is owned by all three series
    log_q, pairs, new_z, *_ = splitmerge.allocate(state, state.F, z, km, i, j, [1], rng, None)
    assert math.isfinite(log_q) and log_q <= 0.0
    assert pairs[i][0] == 1 and pairs[j][1] == 1 and set(new_z) == {0, 1, 2}
    for l, zl in new_z.items():                     # only km's steps move, and only to the features l took
        off = z[l] != km
        assert np.array_equal(zl[off], z[l][off])
        assert set(np.unique(zl[~off])) <= {K + n for n, f in enumerate(pairs[l]) if f}
        if block:                                   # and every block keeps one label
            assert all(len(set(zl[s:s + block])) == 1 for s in range(0, zl.size, block))
    target = {l: (pairs[l], new_z[l]) for l in new_z}
    again, *_ = splitmerge.allocate(state, state.F, z, km, i, j, [1], rng, target)
    assert again == pytest.approx(log_q, abs=1e-9)
    # a target the allocation cannot produce (series 1's km steps on the new feature it did not take): -inf
    if pairs[1] != (1, 1):
        missing = K + 1 if pairs[1] == (1, 0) else K
        bad = {**target, 1: (pairs[1], np.where(z[1] == km, missing, z[1]))}
        assert splitmerge.allocate(state, state.F, z, km, i, j, [1], rng, bad)[0] == -math.inf
    both = [l for l in new_z if pairs[l] == (1, 1)]
    if block and both:   # a target whose label changes inside a block (both labels its own): -inf
        l = both[0]
        inside = int(np.flatnonzero(z[l] == km)[0]) // block * block + 1
        zl = new_z[l].copy()
        zl[inside] = K if zl[inside] == K + 1 else K + 1
        assert splitmerge.allocate(state, state.F, z, km, i, j, [1], rng, {**target, l: (pairs[l], zl)})[0] == -math.inf


@pytest.mark.parametrize("power", [1.0, 0.4])
def test_accepted_splits_and_merges_keep_the_statistics_exact(power):
    """After every accepted proposal the running statistics and the cached (tempered, at power < 1) marginals
    equal those recomputed from (F, z), and every step uses a feature its series owns."""
    accepted = {True: 0, False: 0}
    for lumped in (False, True):
        state = _state(lumped=lumped)
        state.power = power
        state.recompute_stats()
        rng = np.random.default_rng(3)
        for _ in range(150):
            a, _, was_split = splitmerge.split_merge(state, rng, 1.0)
            accepted[was_split] += a
            if a:
                state.check()
                raw, counts, logm = state.raw.copy(), state.counts.copy(), state.logm.copy()
                state.recompute_stats()
                assert np.allclose(raw, state.raw, atol=1e-8) and np.array_equal(counts, state.counts)
                assert np.allclose(logm, state.logm, atol=1e-6)
    assert accepted[True] > 0 and accepted[False] > 0, accepted


def test_split_merge_alone_leaves_the_prior_invariant():
    """Geweke joint test (docs/segmentation.md, mathematics section 5) with only split-merge and the z Gibbs step:
    no flips, no births."""
    from tests.unit.test_segmentation_geweke import BASE, NAMES, prior_stats, run_joint_chain, z_scores

    settings = SegmentationSettings(flips=False, births="none", **{**BASE, "split_merge": 1})
    z = z_scores(run_joint_chain(settings, 4000, seed=4, n_series=3), prior_stats(20000, seed=98, n_series=3))
    assert np.all(np.abs(z) < 4.0), ", ".join(f"{n}: z={v:+.1f}" for n, v in zip(NAMES, z))
