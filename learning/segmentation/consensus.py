"""The sample that agrees best with the others (`select = "consensus"`): among the samples kept after the warm-up in
every chain, the one with the least mean matched Hamming distance to all the others, a posterior summary under
Hamming loss (the labelling each chain's samples vote for) rather than one mode's height.

The matched Hamming distance between two labellings of the same rows is the share of rows left over after the
one-to-one matching of their labels that agrees on the most rows; a label without a partner counts as wrong
wherever it occurs. It is symmetric, so each pair is matched once.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment


def label_matching(a: np.ndarray, b: np.ndarray, ka: int, kb: int) -> tuple[np.ndarray, np.ndarray, int]:
    """The one-to-one matching of labellings `a`'s labels (0 .. ka - 1) to `b`'s (0 .. kb - 1) that agrees on the
    most rows (Hungarian algorithm): the matched pairs (a's labels, b's labels) and how many rows agree."""
    overlap = np.bincount(np.asarray(a) * kb + np.asarray(b), minlength=ka * kb).reshape(ka, kb)
    rows, cols = linear_sum_assignment(overlap, maximize=True)
    return rows, cols, int(overlap[rows, cols].sum())


def matched_distance(a: Sequence[int], b: Sequence[int]) -> float:
    """The matched Hamming distance between two labellings of the same rows (any integer labels)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"matched_distance: two labellings of the same rows needed (got {a.shape} and {b.shape})")
    (ua, ia), (ub, ib) = (np.unique(x, return_inverse=True) for x in (a, b))
    return 1.0 - label_matching(ia, ib, ua.size, ub.size)[2] / a.size


def central_sample(samples: Sequence[np.ndarray]) -> tuple[int, np.ndarray]:
    """The index of the labelling with the least mean matched Hamming distance to the other labellings (ties: the
    first), and every labelling's mean distance to the others."""
    if not samples:
        raise ValueError("central_sample: no samples")
    coded = [np.unique(np.asarray(s), return_inverse=True) for s in samples]
    rows = coded[0][1].size
    if any(c[1].size != rows for c in coded):
        raise ValueError("central_sample: the samples label different numbers of rows")
    n = len(samples)
    agree = np.zeros((n, n))
    for i in range(n):
        ui, zi = coded[i]
        for j in range(i + 1, n):
            uj, zj = coded[j]
            agree[i, j] = agree[j, i] = label_matching(zi, zj, ui.size, uj.size)[2]
    risk = 1.0 - agree.sum(axis=1) / (rows * max(n - 1, 1))
    return int(np.argmin(risk)), risk
