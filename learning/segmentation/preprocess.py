"""Preprocessing as in the seed paper (and Niekum's code it modified): optional moving-average smoothing, then
subtract the mean pooled over all series and divide each channel by the standard deviation of its first
differences, pooled over all series. Recorded so that it can be inverted: raw = scaled * scale + offset
(the smoothing itself is not inverted; the raw data stay with the caller)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A channel whose first differences have (numerically) no spread is constant; it keeps scale 1 instead of
# dividing by zero, so that it does not break the model (it then carries no information about the segmentation).
CONSTANT_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Preprocessing:
    offset: np.ndarray          # (d,) pooled mean, subtracted
    scale: np.ndarray           # (d,) pooled std of first differences, divided by
    smooth_radius: int          # moving-average radius applied first (0: none)
    constant_channels: tuple[int, ...]

    def apply(self, series: list[np.ndarray]) -> list[np.ndarray]:
        return [(moving_average(np.asarray(y, dtype=np.float64), self.smooth_radius) - self.offset) / self.scale
                for y in series]

    def invert(self, scaled: np.ndarray) -> np.ndarray:
        return np.asarray(scaled) * self.scale + self.offset

    def to_dict(self) -> dict:
        return {"method": "moving average, then (y - offset) / scale; offset = pooled mean, scale = pooled std of "
                          "first differences (1 for constant channels); invert: y = scaled * scale + offset",
                "smooth_radius": int(self.smooth_radius), "offset": [float(v) for v in self.offset],
                "scale": [float(v) for v in self.scale],
                "constant_channels": [int(c) for c in self.constant_channels]}


def moving_average(y: np.ndarray, radius: int) -> np.ndarray:
    """Centred moving average over 2 radius + 1 steps; near the ends the window shrinks to the steps available."""
    if radius <= 0:
        return y.copy()
    T = y.shape[0]
    c = np.vstack([np.zeros((1, y.shape[1])), np.cumsum(y, axis=0)])
    lo = np.clip(np.arange(T) - radius, 0, T)
    hi = np.clip(np.arange(T) + radius + 1, 0, T)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def fit_preprocessing(series: list[np.ndarray], smooth_radius: int = 0) -> Preprocessing:
    smoothed = [moving_average(np.asarray(y, dtype=np.float64), smooth_radius) for y in series]
    stacked = np.vstack(smoothed)
    offset = stacked.mean(axis=0)
    diffs = np.vstack([np.diff(y, axis=0) for y in smoothed])
    std = np.sqrt(np.mean((diffs - diffs.mean(axis=0)) ** 2, axis=0)) if diffs.shape[0] > 1 else \
        np.zeros(stacked.shape[1])
    constant = tuple(int(j) for j in np.flatnonzero(std <= CONSTANT_TOLERANCE * max(1.0, np.abs(offset).max())))
    scale = std.copy()
    scale[list(constant)] = 1.0
    return Preprocessing(offset=offset, scale=scale, smooth_radius=int(smooth_radius), constant_channels=constant)


def lagged(y: np.ndarray, ar_order: int) -> tuple[np.ndarray, np.ndarray]:
    """(Y, X) of one series: Y = y_{r..T-1}, X_t = [y_{t-1}; ...; y_{t-r}] (BPARHMM.md section 1)."""
    T = y.shape[0]
    Y = y[ar_order:]
    X = np.hstack([y[ar_order - lag:T - lag] for lag in range(1, ar_order + 1)])
    return np.ascontiguousarray(Y), np.ascontiguousarray(X)
