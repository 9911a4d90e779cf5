"""Choosing the reported sample by consensus: the matched Hamming distance against brute force over every
matching, the central sample of a pool, and `select = "consensus"` end to end."""

import itertools

import numpy as np
import pytest

from learning.segmentation import SegmentationSettings, segment
from learning.segmentation.consensus import central_sample, matched_distance
from learning.segmentation.result import compact_labels
from learning.segmentation.synthetic import stable_dynamics, switching_var


def brute_distance(a, b) -> float:
    """1 - the most rows any one-to-one matching of a's labels to b's agrees on (padded, so a label may stay
    unmatched)."""
    la, lb = sorted(set(a)), sorted(set(b))
    n = max(len(la), len(lb))
    lb_padded = lb + [None] * (n - len(lb))
    best = 0
    for perm in itertools.permutations(lb_padded, n):
        match = dict(zip(la, perm))
        best = max(best, sum(1 for x, y in zip(a, b) if match.get(x) == y))
    return 1.0 - best / len(a)


def test_matched_distance_equals_brute_force_is_symmetric_and_ignores_label_names():
    rng = np.random.default_rng(3)
    for _ in range(40):
        n = int(rng.integers(1, 25))
        a, b = rng.integers(0, rng.integers(1, 5), n), rng.integers(0, rng.integers(1, 5), n)
        d = matched_distance(a, b)
        assert d == pytest.approx(brute_distance(a.tolist(), b.tolist()))
        assert matched_distance(b, a) == pytest.approx(d)
        assert matched_distance(a * 7 + 100, b) == pytest.approx(d)      # names do not matter, only the partition
    assert matched_distance([0, 0, 1, 1], [5, 5, 9, 9]) == 0.0
    assert matched_distance([0, 0, 0, 0], [0, 1, 2, 3]) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="same rows"):
        matched_distance([0, 1], [0, 1, 2])


def test_the_central_sample_is_the_one_the_others_agree_with():
    base = np.repeat([0, 1, 2, 3], 10)
    split = base.copy()
    split[5:10] = 9                                  # behaviour 0 cut in two
    other_split = base.copy()
    other_split[15:20] = 9                           # behaviour 1 cut in two
    merged = np.where(base == 3, 2, base)            # behaviours 2 and 3 as one
    index, risk = central_sample([split, merged, base * 2 + 1, other_split])
    assert index == 2                                # between the two splits and the merge (names do not matter)
    np.testing.assert_allclose(risk, [(0.375 + 0.125 + 0.25) / 3, (0.375 + 0.25 + 0.375) / 3,
                                      (0.125 + 0.25 + 0.125) / 3, (0.25 + 0.375 + 0.125) / 3])
    assert central_sample([split, merged, merged])[0] == 1     # a labelling drawn twice outvotes one drawn once
    with pytest.raises(ValueError, match="different numbers of rows"):
        central_sample([base, base[:-1]])
    with pytest.raises(ValueError, match="no samples"):
        central_sample([])


def test_consensus_reports_one_of_the_kept_samples_and_is_the_same_with_two_workers(monkeypatch):
    from learning.segmentation import chains
    from learning.segmentation.sampler import kept_iterations

    seen = []

    def spy(samples):
        out = central_sample(samples)
        seen.append((list(samples), out[0]))
        return out

    monkeypatch.setattr(chains, "central_sample", spy)
    rng = np.random.default_rng(4)
    series, _ = switching_var([80, 70, 60], stable_dynamics(3, 2, rng), 0.2, 25, [[0, 1, 2]] * 3, rng)
    settings = dict(chains=3, iterations=40, seed=2, split_merge=1, select="consensus", consensus_samples=6)
    runs = [segment(series, SegmentationSettings(workers=w, **settings)) for w in (1, 2)]
    a, b = (r.to_json_dict() for r in runs)
    assert a["labels"] == b["labels"] and a["selected"] == b["selected"]
    sel = a["selected"]
    assert sel["rule"] == "consensus" and "18 samples kept after the warm-up (3 chains;" in sel["sample"]
    # the reported sample: at a kept iteration (6 per chain, evenly after the warm-up, the last included), and its
    # joint is the chain's trace there
    warmup = SegmentationSettings(**settings).warmup_iterations
    assert sel["iteration"] in kept_iterations(warmup, 40, 6) and runs[0].log_joint == pytest.approx(
        a["traces"][sel["chain"]]["log_joint"][sel["iteration"]])
    assert len(kept_iterations(warmup, 40, 6)) == 6 and 39 in kept_iterations(warmup, 40, 6)
    assert kept_iterations(40, 40, 6) == {39}
    # the labels reported are the chosen sample's (AR order 1: the first row takes the second's label)
    samples, index = seen[0]
    assert len(samples) == 18
    cuts = np.cumsum([len(y) - 1 for y in series])[:-1]
    chosen = compact_labels(np.split(samples[index], cuts), 1)
    assert [lab.tolist() for lab in chosen] == [lab.tolist() for lab in runs[0].labels]
    with pytest.raises(ValueError, match="consensus_samples"):
        SegmentationSettings(consensus_samples=0)
