"""Preprocessing as in the seed paper (and Niekum's code it modified), after one step of its own: channels that do
not move are dropped; then optional moving-average smoothing, then subtract the mean pooled over all series and
divide each channel by the standard deviation of its first differences, pooled over all series (or by 1, where the
rows are observations in units of their own, a stroke's description, rather than a time series). Recorded so that
it can be inverted: raw = scaled * scale + offset for the kept channels (the smoothing itself is not inverted; the
raw data stay with the caller)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A channel whose first differences spread (max - min, pooled over all series) less than this, in the channel's own
# unit (m, rad, finger fraction), does not move: it says nothing about where one motion ends and the next begins,
# yet its tiny scaled noise would still drive the likelihood. It is left out of the model.
CONSTANT_SPREAD = 1e-6


@dataclass(frozen=True)
class Preprocessing:
    offset: np.ndarray          # (d,) pooled mean, subtracted (kept channels)
    scale: np.ndarray           # (d,) pooled std of first differences (or 1), divided by (kept channels)
    smooth_radius: int          # moving-average radius applied first (0: none)
    dropped_channels: tuple[int, ...]   # indices into the input's channels, left out as constant
    n_channels: int             # channels of the input, dropped ones included

    @property
    def kept_channels(self) -> np.ndarray:
        return np.setdiff1d(np.arange(self.n_channels), self.dropped_channels)

    def apply(self, series: list[np.ndarray]) -> list[np.ndarray]:
        keep = self.kept_channels
        return [(moving_average(np.asarray(y, dtype=np.float64)[:, keep], self.smooth_radius) - self.offset)
                / self.scale for y in series]

    def invert(self, scaled: np.ndarray) -> np.ndarray:
        """The kept channels in their own units (the dropped ones are not part of the model's view)."""
        return np.asarray(scaled) * self.scale + self.offset

    def to_dict(self) -> dict:
        return {"method": "channels whose first differences spread less than "
                          f"{CONSTANT_SPREAD:g} in their unit dropped; moving average, then (y - offset) / scale; "
                          "offset = pooled mean, scale = pooled std of first differences (1 for observations in "
                          "units of their own); invert: y = scaled * scale + offset (kept channels)",
                "smooth_radius": int(self.smooth_radius), "offset": [float(v) for v in self.offset],
                "scale": [float(v) for v in self.scale],
                "dropped_channels": [int(c) for c in self.dropped_channels],
                "kept_channels": [int(c) for c in self.kept_channels]}


def preprocessing_from_dict(d: dict, n_channels: int, where: str = "preprocessing") -> Preprocessing:
    """A stored Preprocessing.to_dict() back, for series of `n_channels` channels (errors name `where`)."""
    try:
        dropped = tuple(int(c) for c in d["dropped_channels"])
        offset = np.asarray(d["offset"], dtype=np.float64)
        scale = np.asarray(d["scale"], dtype=np.float64)
        radius = int(d["smooth_radius"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: not a stored preprocessing ({type(e).__name__}: {e})") from None
    kept = n_channels - len(set(dropped))
    if not all(0 <= c < n_channels for c in dropped) or offset.shape != (kept,) or scale.shape != (kept,):
        raise ValueError(f"{where}: made for other channels (it keeps {offset.size}, dropping {list(dropped)}; "
                         f"the series have {n_channels})")
    if not (np.all(np.isfinite(offset)) and np.all(np.isfinite(scale)) and np.all(scale > 0) and radius >= 0):
        raise ValueError(f"{where}: offset and scale must be finite, scale > 0, smooth_radius >= 0")
    return Preprocessing(offset=offset, scale=scale, smooth_radius=radius, dropped_channels=tuple(sorted(set(dropped))),
                         n_channels=int(n_channels))


def moving_average(y: np.ndarray, radius: int) -> np.ndarray:
    """Centred moving average over 2 radius + 1 steps; near the ends the window shrinks to the steps available."""
    if radius <= 0:
        return y.copy()
    T = y.shape[0]
    c = np.vstack([np.zeros((1, y.shape[1])), np.cumsum(y, axis=0)])
    lo = np.clip(np.arange(T) - radius, 0, T)
    hi = np.clip(np.arange(T) + radius + 1, 0, T)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def constant_channels(series: list[np.ndarray]) -> tuple[int, ...]:
    """Channels whose first differences, pooled over all series, spread less than CONSTANT_SPREAD."""
    diffs = np.vstack([np.diff(np.asarray(y, dtype=np.float64), axis=0) for y in series])
    if diffs.shape[0] == 0:
        return ()
    spread = diffs.max(axis=0) - diffs.min(axis=0)
    return tuple(int(j) for j in np.flatnonzero(spread < CONSTANT_SPREAD))


def fit_preprocessing(series: list[np.ndarray], smooth_radius: int = 0, rescale: bool = True) -> Preprocessing:
    """`rescale` False: the scale is 1 (the rows are in units of their own). Raises ValueError when no channel
    moves."""
    n_channels = np.asarray(series[0]).shape[1]
    dropped = constant_channels(series)
    if len(dropped) == n_channels:
        raise ValueError(f"segment: none of the {n_channels} channels moves (each one's first differences spread "
                         f"less than {CONSTANT_SPREAD:g} in its unit)")
    keep = np.setdiff1d(np.arange(n_channels), dropped)
    smoothed = [moving_average(np.asarray(y, dtype=np.float64)[:, keep], smooth_radius) for y in series]
    stacked = np.vstack(smoothed)
    offset = stacked.mean(axis=0)
    diffs = np.vstack([np.diff(y, axis=0) for y in smoothed])
    scale = np.sqrt(np.mean((diffs - diffs.mean(axis=0)) ** 2, axis=0))
    # A kept channel moves, but smoothing a single step of it can leave its differences almost flat: never 0.
    scale = np.maximum(scale, CONSTANT_SPREAD) if rescale else np.ones_like(offset)
    return Preprocessing(offset=offset, scale=scale, smooth_radius=int(smooth_radius), dropped_channels=dropped,
                         n_channels=int(n_channels))


def lagged(y: np.ndarray, ar_order: int, intercept: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(Y, X) of one series: Y = y_{r..T-1}, X_t = [y_{t-1}; ...; y_{t-r}] (docs/segmentation.md, mathematics
    section 1), with a constant 1 appended to X_t when `intercept` (the affine model y_t = A x_t + b + e_t)."""
    T = y.shape[0]
    Y = y[ar_order:]
    lags = [y[ar_order - lag:T - lag] for lag in range(1, ar_order + 1)]
    if intercept:
        lags.append(np.ones((T - ar_order, 1)))
    return np.ascontiguousarray(Y), np.ascontiguousarray(np.hstack(lags))
