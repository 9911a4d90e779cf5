"""Motion segmentation with the beta-process autoregressive HMM (BP-AR-HMM; Fox et al. 2009, AOAS 2014, with the
corrections of docs/segmentation.md, mathematics sections 1-3): demonstrations become sequences of motion
primitives shared across demonstrations.

    result = segment(series, SegmentationSettings(chains=15, iterations=1500, seed=0))
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from learning.segmentation.result import Segment, SegmentationResult, compact_labels, segments_of
from learning.segmentation.settings import SegmentationSettings

__all__ = ["SegmentationSettings", "SegmentationResult", "Segment", "segment"]


def _check_series(series: list[np.ndarray], ar_order: int) -> list[np.ndarray]:
    if len(series) == 0:
        raise ValueError("segment: no series given")
    out = []
    d = None
    for i, y in enumerate(series):
        y = np.asarray(y, dtype=np.float64)
        if y.ndim != 2:
            raise ValueError(f"segment: series {i} must be a (T, d) array, got shape {y.shape}")
        if d is None:
            d = y.shape[1]
        if y.shape[1] != d:
            raise ValueError(f"segment: series {i} has {y.shape[1]} channels, series 0 has {d}")
        need = ar_order + 2 if ar_order else 1   # a row to condition on and two to model; a mixture needs one
        if y.shape[0] < need:
            raise ValueError(f"segment: series {i} has {y.shape[0]} rows; at least {need} are needed")
        if not np.isfinite(y).all():
            r, c = np.argwhere(~np.isfinite(y))[0]
            raise ValueError(f"segment: series {i}, row {r}, channel {c}: not a finite number")
        out.append(y)
    return out


def _held_rows(held: list[np.ndarray | None] | None, series: list[np.ndarray], ar_order: int,
               switch_points: list | None) -> tuple[np.ndarray, list[np.ndarray | None] | None]:
    """The held labels' distinct values (sorted) and, per held series, its modelled rows' labels as features
    0 .. H - 1 (where it switches only at block starts, each block takes its first row's label)."""
    from learning.segmentation.model import block_starts

    if held is None:
        return np.zeros(0, dtype=np.int64), None
    if len(held) != len(series):
        raise ValueError(f"segment: {len(held)} held label sequences for {len(series)} series")
    if all(h is not None for h in held):
        raise ValueError("segment: every series is held; nothing to segment")
    checked = []
    for i, (h, y) in enumerate(zip(held, series)):
        if h is None:
            checked.append(None)
            continue
        h = np.asarray(h)
        if h.shape != (y.shape[0],) or not np.issubdtype(h.dtype, np.integer) or (h < 0).any():
            raise ValueError(f"segment: held series {i}: labels must be {y.shape[0]} integers >= 0, one per row")
        checked.append(h.astype(np.int64))
    values = np.unique(np.concatenate([h for h in checked if h is not None]))
    rows: list[np.ndarray | None] = []
    for i, h in enumerate(checked):
        if h is None:
            rows.append(None)
            continue
        z = np.searchsorted(values, h[ar_order:]).astype(np.int64)
        starts = block_starts(None if switch_points is None else switch_points[i], z.size, ar_order)
        if starts is not None:
            z = np.repeat(z[starts], np.diff(np.append(starts, z.size)))
        rows.append(z)
    # a value used only where a block's first row overrides it is no longer a held behaviour
    used = np.unique(np.concatenate([r for r in rows if r is not None]))
    remap = np.full(values.size, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return values[used], [None if r is None else remap[r] for r in rows]


def _labels_keeping_held(z: list[np.ndarray], values: np.ndarray, held: list[np.ndarray | None],
                         ar_order: int) -> list[np.ndarray]:
    """Per-row labels: a held series' own, held feature f as values[f] everywhere, every other feature a new label
    above all held ones (in order of first appearance); the first ar_order rows of a segmented series take its
    first estimated label."""
    H = values.size
    top = int(np.concatenate([h for h in held if h is not None]).max()) + 1
    mapping: dict[int, int] = {f: int(values[f]) for f in range(H)}
    out = []
    for zi, h in zip(z, held):
        if h is not None:
            out.append(np.asarray(h, dtype=np.int64).copy())
            continue
        for v in zi:
            if int(v) not in mapping:
                mapping[int(v)] = top
                top += 1
        rel = np.array([mapping[int(v)] for v in zi], dtype=np.int64)
        out.append(np.concatenate([np.full(ar_order, rel[0], dtype=np.int64), rel]))
    return out


def segment(series: list[np.ndarray], settings: SegmentationSettings | None = None,
            progress: Callable[[str], None] | None = None, resume: dict | None = None,
            switch_points: list[np.ndarray | None] | None = None, held: list[np.ndarray | None] | None = None,
            preprocessing: dict | None = None) -> SegmentationResult:
    """Segment raw (unscaled) series (each (T_i, d)) into shared primitives; progress(str) gets per-chain lines.
    resume: a previous result's to_json_dict() for the same series and seed: every chain goes on from its saved
    final state and generator for settings.iterations more iterations (the traces cover the new ones).
    switch_points: per series the sample indices where its behaviour may change (None: at every sample); between
    them its label stays put (demonstrations: a move between two rests is one segment).
    held: per series its labels (one integer >= 0 per row) held as given, or None where it is segmented: the others
    are segmented conditioned on them, free to use the held behaviours (which keep their labels in the result) or
    new ones (labelled above every held label). preprocessing: a previous result's, applied instead of fitting one
    (a library grown with the scaling its behaviours were learned in)."""
    from learning.segmentation.chains import run_chains, select_sample
    from learning.segmentation.preprocess import fit_preprocessing, preprocessing_from_dict

    settings = settings or SegmentationSettings()
    series = _check_series(series, settings.ar_order)
    if switch_points is not None and settings.min_duration > 1:
        raise ValueError("segment: a minimum duration and switch points cannot be combined (a block is one run)")
    if preprocessing is None:
        pre = fit_preprocessing(series, settings.smooth_radius, rescale=settings.behaviour_spread == 0)
    else:
        pre = preprocessing_from_dict(preprocessing, series[0].shape[1], "segment: the preprocessing given")
    scaled = pre.apply(series)
    if resume is not None and int(resume.get("seed", settings.seed)) != settings.seed:
        raise ValueError(f"resume: the saved run used seed {resume.get('seed')}, these settings seed {settings.seed}")
    if resume is not None and held is not None:
        raise ValueError("resume: a run with held series cannot be resumed")
    values, held_z = _held_rows(held, series, settings.ar_order, switch_points)
    outputs = run_chains(scaled, settings, progress, resume=resume["chains"] if resume is not None else None,
                         switch_points=switch_points, held_z=held_z)
    chosen = select_sample(outputs, settings.select)
    best, z, it = chosen.chain, chosen.z, chosen.iteration
    out = outputs[best]
    labels = (compact_labels(z, settings.ar_order) if held_z is None
              else _labels_keeping_held(z, values, held, settings.ar_order))
    segs = [segments_of(lab) for lab in labels]
    n_primitives = len({int(v) for lab in labels for v in lab})
    log_joint = chosen.log_joint
    log_lik = out.traces.log_likelihood[it]
    chains = [{"chain": o.chain, "final_log_joint": o.final_log_joint,
               "final_log_likelihood": o.final_log_likelihood, "best_log_joint": o.best_log_joint,
               "best_iteration": o.best_iteration, "final_n_features": int(o.final_F.shape[1]),
               "final_state": {"F": o.final_F.astype(int).tolist(), "z": [zz.tolist() for zz in o.final_z],
                               "hyperparameters": o.final_hyper},
               "rng_state": o.rng_state, "iterations_done": o.iterations_done} for o in outputs]
    selected = {"rule": settings.select, "chain": best,
                "sample": chosen.sample,
                "iteration": int(it), "annealing_ended_at_iteration": int(settings.anneal_iterations),
                "warmup_ended_at_iteration": int(out.warmup_end),   # an index into this run's traces, as `iteration`
                "initialisation": (f"{settings.init_blocks} contiguous unique blocks per series"
                                   if settings.init == "blocks" else "one shared feature"),
                "min_segment_length": settings.min_duration}   # the last run of a series may be cut shorter
    return SegmentationResult(labels=labels, segments=segs, n_primitives=n_primitives, log_likelihood=float(log_lik),
                              log_joint=float(log_joint), best_chain=best, seed=settings.seed,
                              preprocessing=pre.to_dict(), settings=settings.to_dict(),
                              traces=[o.traces.to_dict() for o in outputs], chains=chains, selected=selected)
