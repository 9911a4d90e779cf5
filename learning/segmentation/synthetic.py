"""Synthetic switching-VAR(1) data with known labels, for recovery tests and benchmarks."""

from __future__ import annotations

import numpy as np


def stable_dynamics(n_behaviours: int, d: int, rng: np.random.Generator, radius: float = 0.95
                    ) -> list[np.ndarray]:
    """Random VAR(1) matrices, each a rotation-like map with spectral radius `radius` (distinct dynamics)."""
    out = []
    for _ in range(n_behaviours):
        Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
        out.append(radius * Q)
    return out


def switching_var(lengths: list[int], dynamics: list[np.ndarray], noise_std: float, mean_dwell: int,
                  behaviours_per_series: list[list[int]], rng: np.random.Generator
                  ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Series y_t = A_{z_t} y_{t-1} + e_t, e_t ~ N(0, noise_std^2 I); z switches after geometric dwell times
    (mean `mean_dwell`) among the behaviours each series uses, never to the same one. Returns (series, labels)."""
    d = dynamics[0].shape[0]
    series, labels = [], []
    for T, allowed in zip(lengths, behaviours_per_series):
        z = np.empty(T, np.int64)
        y = np.empty((T, d))
        k = int(rng.choice(allowed))
        y[0] = rng.standard_normal(d)
        z[0] = k
        for t in range(1, T):
            if rng.random() < 1.0 / mean_dwell and len(allowed) > 1:
                k = int(rng.choice([a for a in allowed if a != k]))
            z[t] = k
            y[t] = dynamics[k] @ y[t - 1] + noise_std * rng.standard_normal(d)
        series.append(y)
        labels.append(z)
    return series, labels
