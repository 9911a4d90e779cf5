"""What one learn runs with (`wmra learn`, `[learning]`): the segmentation's rate, budget, model and channels, the
DMPs' basis and rate, the frames' clustering."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from learning.demonstrations import DEFAULT_CHANNELS, channel_names, check_channels
from learning.frames import FrameSettings
from learning.segmentation.models import DEFAULT_MODEL


@dataclass(frozen=True)
class LearnSettings:
    rate_hz: float = 10.0            # segmentation rate (every demonstration is resampled to it)
    chains: int = 15                 # the seed paper's budget
    iterations: int = 1500
    seed: int = 0
    workers: int | None = None       # None: one per CPU core
    model: str = DEFAULT_MODEL       # the segmentation model (learning.segmentation.models)
    channels: tuple[str, ...] = DEFAULT_CHANNELS   # the channel groups the segmenter sees (learning.demonstrations)
    segmentation_overrides: Mapping[str, Any] = field(default_factory=dict)   # settings that override the model's
    dmp_n_basis: int = 50
    dmp_rate_hz: float = 100.0       # segments are sampled at this rate from the raw demonstration to fit DMPs
    frames: FrameSettings = field(default_factory=FrameSettings)

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be a positive number (got {self.rate_hz!r})")
        if not (self.dmp_rate_hz > 0 and math.isfinite(self.dmp_rate_hz)):
            raise ValueError(f"dmp_rate_hz must be a positive number (got {self.dmp_rate_hz!r})")
        if not (isinstance(self.dmp_n_basis, int) and self.dmp_n_basis >= 2):
            raise ValueError(f"dmp_n_basis must be an integer >= 2 (got {self.dmp_n_basis!r})")
        check_channels(self.channels)
        if not self.frames.cluster_distance_m > 0:
            raise ValueError(f"frame cluster distance must be > 0 m (got {self.frames.cluster_distance_m!r})")

    def to_json_dict(self) -> dict:
        return {"rate_hz": self.rate_hz, "channels": list(channel_names(self.channels)),
                "channel_groups": list(self.channels),
                "segmentation": {"chains": self.chains, "iterations": self.iterations, "seed": self.seed,
                                 "model": self.model, "overrides": dict(self.segmentation_overrides)},
                "dmp": {"n_basis": self.dmp_n_basis, "rate_hz": self.dmp_rate_hz, "K": 100.0, "D": 20.0},
                "frames": {"method": "single-linkage on end positions",
                           "cluster_distance_m": self.frames.cluster_distance_m,
                           "tie_spread_m": self.frames.tie_spread_m,
                           "nearest_object_max_m": self.frames.nearest_object_max_m}}
