"""The outcome of a segmentation run: compact labels, segments, scores, preprocessing, settings, traces."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Segment:
    start: int          # first row, 0-based
    end: int            # one past the last row
    primitive: int      # compact primitive id

    def to_dict(self) -> dict:
        return {"start": int(self.start), "end": int(self.end), "primitive": int(self.primitive)}


def compact_labels(z: list[np.ndarray], ar_order: int) -> list[np.ndarray]:
    """Per-row labels: ids relabelled 0, 1, ... in order of first appearance over all series concatenated; the
    first ar_order rows of each series (conditioning only) take the series' first estimated label."""
    mapping: dict[int, int] = {}
    out = []
    for zi in z:
        for v in zi:
            if int(v) not in mapping:
                mapping[int(v)] = len(mapping)
        rel = np.array([mapping[int(v)] for v in zi], dtype=np.int64)
        out.append(np.concatenate([np.full(ar_order, rel[0], dtype=np.int64), rel]))
    return out


def segments_of(labels: np.ndarray) -> list[Segment]:
    """Maximal runs of one label (no minimum segment length: every run is reported)."""
    if labels.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [labels.size]])
    return [Segment(int(s), int(e), int(labels[s])) for s, e in zip(starts, ends)]


@dataclass
class SegmentationResult:
    labels: list[np.ndarray]
    segments: list[list[Segment]]
    n_primitives: int
    log_likelihood: float
    log_joint: float
    best_chain: int
    seed: int
    preprocessing: dict
    settings: dict
    traces: list[dict] = field(default_factory=list)
    chains: list[dict] = field(default_factory=list)   # per-chain summary: final scores, resumable final state
    selected: dict = field(default_factory=dict)       # which sample was taken and why
    files: list[str] | None = None

    def to_json_dict(self) -> dict:
        out = {
            "files": list(self.files) if self.files is not None else None,
            "labels": [[int(v) for v in lab] for lab in self.labels],
            "segments": [[s.to_dict() for s in segs] for segs in self.segments],
            "n_primitives": int(self.n_primitives),
            "log_likelihood": float(self.log_likelihood),
            "log_joint": float(self.log_joint),
            "best_chain": int(self.best_chain),
            "seed": int(self.seed),
            "preprocessing": self.preprocessing,
            "settings": self.settings,
            "selected": self.selected,
            "chains": self.chains,
            "traces": self.traces,
        }
        if out["files"] is None:
            del out["files"]
        return out
