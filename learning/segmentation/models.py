"""Named segmentation models: each one a set of SegmentationSettings values, picked by name (`--model NAME` on
`wmra segment` and `wmra learn`, `[learning] model`). Settings given explicitly (a flag, a keyword) override the
model's; the budget (chains, iterations, seed, workers) is never part of a model.

A model's minimum duration is given in seconds and turned into steps at the data's rate, so the same model means
the same thing at 10 Hz and at 30 Hz. A model may leave still samples out (`still`): where the series are
demonstrations, `wmra learn` segments only the samples where the hand or the fingers move and gives every still
sample the label of the move it ends (other series are segmented whole). A model may instead segment strokes
(`strokes`, learning.strokes): where the series are demonstrations, the sampler sees one row per move or hold, its
description, and every sample takes its stroke's label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np

from learning.demonstrations import Demonstration, StillRule, move_starts, moving_samples
from learning.segmentation.settings import SegmentationSettings
from learning.strokes import StrokeRule

BUDGET = ("chains", "iterations", "seed", "workers")


@dataclass(frozen=True)
class SegmentationModel:
    name: str
    summary: str
    values: Mapping[str, Any] = field(default_factory=dict)   # SegmentationSettings fields
    min_duration_s: float = 0.0                               # 0: no minimum (the ordinary HMM)
    still: StillRule | None = None                            # demonstrations: leave still samples out
    # demonstrations: a behaviour changes only where a move begins after a rest, so a move is one segment, with
    # `at_rests` (SegmentationSettings fields) applied on top of `values` there
    switch_at_rests: bool = False
    # demonstrations: one row per stroke (a move or a hold) instead of one per sample, with `at_rests` applied
    strokes: StrokeRule | None = None
    at_rests: Mapping[str, Any] = field(default_factory=dict)

    def settings(self, rate_hz: float, at_rests: bool = False, **overrides: Any) -> SegmentationSettings:
        """The model's settings at this data rate (`at_rests`: for series cut at their rests), with `overrides`
        (None values ignored) applied last."""
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"segmentation model {self.name!r}: the data rate must be a positive number of Hz "
                             f"(got {rate_hz!r})")
        values = dict(self.values)
        values["min_duration"] = max(1, int(round(self.min_duration_s * rate_hz)))
        if at_rests:
            values.update(self.at_rests)
        values.update({k: v for k, v in overrides.items() if v is not None})
        known = {f.name for f in fields(SegmentationSettings)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"segmentation model {self.name!r}: unknown setting {unknown[0]!r}")
        return replace(SegmentationSettings(), **values)

    def moves_of(self, demos: Sequence[Demonstration]) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
        """Per demonstration the samples this model segments (the moving ones where it leaves still samples out,
        else all) and, where it switches at rests, the first sample of each move among them (else None)."""
        if self.still is None:
            return [np.ones(d.n_samples, dtype=bool) for d in demos], None
        moving = [moving_samples(d, self.still) for d in demos]
        return moving, ([move_starts(m) for m in moving] if self.switch_at_rests else None)

    def to_dict(self) -> dict:
        return {"name": self.name, "summary": self.summary, "values": dict(self.values),
                "min_duration_s": self.min_duration_s, "still": self.still.to_dict() if self.still else None,
                "switch_at_rests": self.switch_at_rests,
                "strokes": self.strokes.to_dict() if self.strokes else None, "at_rests": dict(self.at_rests)}


# The seed paper's method as it states it: Fox's preprocessing and parameters, AR order 1, the reversible-jump
# births of her toolbox (theta drawn from the prior), no split-merge, no tempering, and of the chains the one with
# the highest final log likelihood. Fox's priors: nu0 = d + 2, S0 = 0.75 x the first-difference covariance,
# K0 = 0.1 I, kappa ~ Gamma(100, 1) started at 100, alpha ~ Gamma(1, 1), 5 initial blocks per series.
PAPER = SegmentationModel(
    "paper", "the seed paper's method: Fox's settings, AR(1), births from the prior, highest final log likelihood",
    dict(ar_order=1, intercept=False, smooth_radius=0, select="loglik", births="prior", split_merge=0,
         temper_fraction=0.0, anneal_iterations=0, nu0_extra=2.0, s0_scale=0.75, k0_scale=0.1,
         sticky_kappa=100.0, sticky_kappa_prior=(100.0, 1.0), trans_alpha=1.0, trans_alpha_prior=(1.0, 1.0),
         init="blocks", init_blocks=5))

# The model of the first releases: NPBayesHMM's VAR(1) priors, collapsed data-driven births, split-merge, tempering.
VAR1 = SegmentationModel("var1", "VAR(1) without intercept on the scaled channels (NPBayesHMM's priors)", {})

# Affine VAR(2): "the velocity decays at this rate under this push" is one behaviour wherever the hand is; runs of
# at least 1 s, so the end of a move or a short pause is not a behaviour of its own.
AFFINE2 = SegmentationModel(
    "affine2", "affine VAR(2): an intercept and two lags, runs of at least 1 s",
    dict(ar_order=2, intercept=True), min_duration_s=1.0)

# Affine VAR(2) on the moves alone: pauses and holds are no behaviour of their own but the end of the move before
# them, so a move's behaviour does not depend on how long the teacher paused after it.
MOVES = SegmentationModel(
    "moves", "affine VAR(2) on the moving samples; a pause belongs to the move it ends",
    dict(ar_order=2, intercept=True), still=StillRule())

# Affine VAR(2) over whole moves: where the series are demonstrations, the hand's behaviour changes only where it
# starts again after a rest, so a move (from rest to rest) is one segment, never its start from rest alone, and the
# sampler groups whole moves. Between moves, staying with the same behaviour is no likelier than leaving it (no
# sticky bonus there). Other series are segmented whole, as by `moves`.
RESTS = SegmentationModel(
    "rests", "affine VAR(2) on the moving samples, one behaviour per move from rest to rest",
    dict(ar_order=2, intercept=True), still=StillRule(), switch_at_rests=True,
    at_rests=dict(sticky_kappa=0.0, sample_sticky_kappa=False))

# Strokes: where the series are demonstrations, each move from rest to rest and each hold of at least 1 s is one
# observation, described by how far the hand travels along and turns about each base axis and how much the
# fingers change (learning.strokes); the behaviours are Gaussian clusters of those descriptions (AR order 0 with
# the intercept: y = b + e), with no sticky bonus (two strokes in a row are not the same behaviour by default).
# The descriptions keep their unit (0 .. 1), a behaviour's strokes spreading by about 0.1 a priori (the same move
# elsewhere, 20% longer or 15 degrees off, moves each by 0.05-0.15); births are proposed from 1-3 strokes (a
# window of 15 rows is a whole demonstration's strokes) and splits and merges ten times per iteration, so that
# chains find the best grouping rather than one merging two kinds; the sample reported is the best grouping found
# (the highest joint). Other series are segmented as by `var1`, but the sample reported is the consensus of every
# chain's samples: on a long time series the highest joint is one of many modes that each add a few behaviours.
STROKES = SegmentationModel(
    "strokes", "one observation per move or hold, what it does wherever it happens; var1 on other series, the "
               "consensus sample reported",
    dict(select="consensus"), strokes=StrokeRule(),
    at_rests=dict(ar_order=0, intercept=True, sticky_kappa=0.0, sample_sticky_kappa=False, behaviour_spread=0.1,
                  window_min=1, window_max=3, split_merge=10, select="joint"))

MODELS: dict[str, SegmentationModel] = {m.name: m for m in (PAPER, VAR1, AFFINE2, MOVES, RESTS, STROKES)}
DEFAULT_MODEL = "strokes"


def model_named(name: str) -> SegmentationModel:
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown segmentation model {name!r} (known: {', '.join(MODELS)})") from None
