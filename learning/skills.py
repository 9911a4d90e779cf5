"""Demonstrations -> a library of motion primitives and tasks (seed paper, "Learning from demonstration":
segmentation, the motion primitive and task libraries, frame inference; DMPs for replay).

`learn_library` is pure computation on demonstrations and the previous library content; the caller stores the
result (one transaction). Steps:
1. every demonstration is resampled to `rate_hz` (default 10 Hz) and turned into the segmentation channels
   x y z, rx ry rz (rotation vector relative to one reference orientation for all), fingers;
2. all demonstrations of all tasks are segmented jointly (one BP-AR-HMM run), so a primitive shared by two
   tasks is one primitive;
3. segment boundaries become times on each demonstration's own clock; every primitive's segments, sampled at
   `dmp_rate_hz` from the raw demonstration, fit one pose + fingers DMP (`CartesianDMP.fit_many`);
4. every primitive's frame is inferred from all its segments' end points (learning.frames): kept for display
   and as a summary; replay uses the frames of the task steps (7.);
5. primitive ids are kept stable across re-learning: new primitives are matched to the previous library's by
   the Hungarian method on their overlap (in time) on the demonstrations both runs saw; matched ones keep the
   old id, the rest get ids never used before;
6. a task's primitive order is the most frequent order among its demonstrations (ties: the earliest); every
   position of that order is a step;
7. every demonstration of the task is aligned to that order (`align_to_order`: a global alignment of the
   primitive-id sequences that also weighs how far apart in relative time a segment and a step are), so a
   demonstration with an extra or a missing segment still gives its matched
   segments to their steps; an unmatched segment fills no step (it still shapes its primitive's DMP). Each
   step's frame and goal are inferred from the end points of the segments that fill it (the paper's rule,
   per step rather than pooled over the primitive: one primitive recurs in a task with different goals in
   different frames), its finger goal and duration are the means over those segments. A step whose hand hardly
   moves holds it; a step without a place of its own (its segments end mid-move, or its ends cluster in no
   frame) gets its goal placed along its move, from the rest before it to the rest after it
   (`learning.frames.AlongMove`), where that fits its demonstrated ends better than its frame does.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from learning.demonstrations import (DEFAULT_CHANNELS, Demonstration, StillRule, demonstration_csv_text,
                                     fill_still_labels, orientation_reference, parse_demonstration, resample,
                                     sample_at, segmentation_channels)
from learning.frames import ROBOT_FRAME, FrameChoice, SegmentEnd, estimate_along_move, goal_in_base, infer_frame
from learning.growth import HeldTasks
from learning.joint_lines import step_path
from learning.library import LibraryContent, Primitive, StoredDemonstration, StoredSegment, Task, TaskStep
from learning.library_edit import PHRASE_EDITS, apply_phrase_edits
from learning.settings import LearnSettings
from learning.strokes import (DESCRIPTOR_NAMES, STROKES_VERSION, StrokeRule, sample_labels, stroke_descriptors,
                              stroke_labels, strokes_of)
from learning.textfiles import read_text

log = logging.getLogger("wmra.learn")

DMP_FORMAT = "json"


@dataclass(frozen=True)
class SegmentationOutcome:
    labels: list[np.ndarray]         # per series one integer per row
    summary: dict                    # n_primitives, log_joint, ... (stored with the learn run)


# series -> labels; a segmenter may take, per series, the samples where a behaviour may change (switch points)
Segmenter = Callable[..., SegmentationOutcome]


def bparhmm_segmenter(settings: LearnSettings, progress: Callable | None = None) -> Segmenter:
    """The project's BP-AR-HMM (learning.segmentation): the settings' model and budget."""

    def run(series: list[np.ndarray], switch_points: list[np.ndarray] | None = None,
            held: list[np.ndarray | None] | None = None, preprocessing: dict | None = None,
            strokes: bool = False) -> SegmentationOutcome:
        from learning.segmentation import segment
        from learning.segmentation.models import model_named

        seg = model_named(settings.model).settings(settings.rate_hz, at_rests=strokes or switch_points is not None,
                                                   chains=settings.chains,
                                                   iterations=settings.iterations, seed=settings.seed,
                                                   workers=settings.workers, **settings.segmentation_overrides)
        result = segment(series, seg, progress=progress, switch_points=switch_points, held=held,
                         preprocessing=preprocessing)
        # what the library was learned with: the model, every setting it resolved to, the preprocessing
        summary = {"n_primitives": int(result.n_primitives), "log_joint": float(result.log_joint),
                   "model": settings.model, "settings": result.settings, "preprocessing": result.preprocessing}
        for key in ("log_likelihood", "best_chain"):
            if hasattr(result, key):
                summary[key] = _json_scalar(getattr(result, key))
        return SegmentationOutcome([np.asarray(lab, dtype=int) for lab in result.labels], summary)

    return run


def _segment_moves(series: list[np.ndarray], resampled: Sequence[Demonstration], settings: LearnSettings,
                   segmenter: Segmenter, held: list[np.ndarray | None] | None = None,
                   preprocessing: dict | None = None) -> SegmentationOutcome:
    """Segment the series; where the model leaves still samples out, only the moving ones, each still sample then
    taking the label of the move before it (learning.demonstrations.fill_still_labels), and where it switches at
    rests, one behaviour per move (the segmenter gets each move's first sample as a switch point). `held`: per
    series its rows' labels held as stored (a growing library), with the stored `preprocessing`."""
    from learning.segmentation.models import model_named

    model = model_named(settings.model)
    if model.strokes is not None:
        return segment_strokes(resampled, settings, model.strokes, segmenter, held, preprocessing)
    rule = model.still
    moving, switch = model.moves_of(resampled)
    kept = [s[m] for s, m in zip(series, moving)]
    log.info("segmenting %d demonstrations (%d of %d rows at %g Hz, %d channels%s)", len(series),
             sum(k.shape[0] for k in kept), sum(s.shape[0] for s in series), settings.rate_hz, series[0].shape[1],
             "" if held is None else f"; {sum(h is not None for h in held)} held as stored")
    given = {} if held is None else {"held": [None if h is None else h[m] for h, m in zip(held, moving)],
                                     "preprocessing": preprocessing}
    outcome = segmenter(kept, **given) if switch is None else segmenter(kept, switch, **given)
    if len(outcome.labels) != len(series):
        raise ValueError(f"segmentation returned {len(outcome.labels)} label sequences for {len(series)} series")
    if rule is None:
        return outcome
    labels = [fill_still_labels(lab, m) for lab, m in zip(outcome.labels, moving)]
    summary = dict(outcome.summary)
    summary["preprocessing"] = {**summary.get("preprocessing", {}),
                                "still_left_out": {**rule.to_dict(), "rows": int(sum((~m).sum() for m in moving)),
                                                   "of": int(sum(m.size for m in moving))}}
    if switch is not None:   # one behaviour per move: how many moves the demonstrations make
        summary["preprocessing"]["moves"] = int(sum(s.size for s in switch))
    return SegmentationOutcome(labels, summary)


def segment_strokes(resampled: Sequence[Demonstration], settings: LearnSettings, rule: StrokeRule,
                     segmenter: Segmenter, held: list[np.ndarray | None] | None = None,
                     preprocessing: dict | None = None) -> SegmentationOutcome:
    """Segment the demonstrations' strokes (learning.strokes): the segmenter sees one row per stroke, its
    description, and every sample takes its stroke's label. `held`: per demonstration its samples' stored labels
    (read back stroke by stroke), with the stored `preprocessing`."""
    if tuple(settings.channels) != DEFAULT_CHANNELS:
        raise ValueError(f"learn: the strokes model describes the hand's pose and fingers itself; [learning] "
                         f"channels must be left at {', '.join(DEFAULT_CHANNELS)} (got {', '.join(settings.channels)}) "
                         f"or another model chosen")
    strokes = [strokes_of(d, rule, settings.rate_hz) for d in resampled]
    series = [stroke_descriptors(d, s, rule) for d, s in zip(resampled, strokes)]
    n_strokes, n_holds = sum(len(s) for s in strokes), sum(st.hold for s in strokes for st in s)
    log.info("segmenting %d demonstrations as %d strokes (%d holds)%s", len(series), n_strokes, n_holds,
             "" if held is None else f"; {sum(h is not None for h in held)} held as stored")
    given = {} if held is None else {"held": [None if h is None else stroke_labels(h, s)
                                              for h, s in zip(held, strokes)], "preprocessing": preprocessing}
    outcome = segmenter(series, strokes=True, **given)
    if len(outcome.labels) != len(series):
        raise ValueError(f"segmentation returned {len(outcome.labels)} label sequences for {len(series)} series")
    labels = [sample_labels(lab, s, d.n_samples) for lab, s, d in zip(outcome.labels, strokes, resampled)]
    summary = dict(outcome.summary)
    summary["preprocessing"] = {**summary.get("preprocessing", {}),
                                "strokes": {**rule.to_dict(), "version": STROKES_VERSION,
                                            "descriptors": list(DESCRIPTOR_NAMES),
                                            "moves": int(n_strokes - n_holds), "holds": int(n_holds)}}
    return SegmentationOutcome(labels, summary)


def _json_scalar(v):
    return v.item() if isinstance(v, np.generic) else v


# ----------------------------------------------------------------------------------------------- demonstrations

def stored_from_files(demo: Demonstration) -> StoredDemonstration:
    """The demonstration's files verbatim (or the canonical text of an in-memory demonstration)."""
    if demo.source:
        src = Path(demo.source)
        return StoredDemonstration(demo.name, demo.task, read_text(src), read_text(src.with_suffix(".json")))
    return StoredDemonstration(demo.name, demo.task, demonstration_csv_text(demo),
                               json.dumps(demo.metadata_json(), indent=2) + "\n")


def parse_stored(stored: Sequence[StoredDemonstration]) -> list[Demonstration]:
    """Read stored demonstrations back through the one parser of the format (errors name the stored name)."""
    out = []
    for s in stored:
        where = f"stored demonstration '{s.name}'"
        try:
            meta = json.loads(s.metadata_text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{where}: metadata: line {e.lineno}, column {e.colno}: {e.msg}") from None
        out.append(parse_demonstration(s.csv_text, meta, f"{where}: csv", f"{where}: metadata", name=s.name))
    return out


def merge_demonstrations(previous: Sequence[StoredDemonstration],
                         new: Sequence[tuple[Demonstration, StoredDemonstration]]
                         ) -> tuple[list[StoredDemonstration], list[Demonstration], list[str], list[str]]:
    """All stored demonstrations plus the new ones: identical content is skipped, a name already taken by other
    content gets a suffix. Returns (stored, new demonstrations kept, names added, names skipped)."""
    stored = list(previous)
    by_hash = {s.sha256 for s in stored}
    names = {s.name for s in stored}
    kept, added, skipped = [], [], []
    for demo, s in new:
        if s.sha256 in by_hash:
            skipped.append(s.name)
            continue
        name, k = s.name, 2
        while name in names:
            name, k = f"{s.name}-{k}", k + 1
        s = StoredDemonstration(name, s.task, s.csv_text, s.metadata_text)
        stored.append(s)
        by_hash.add(s.sha256)
        names.add(name)
        kept.append(replace(demo, name=name))
        added.append(name)
    return stored, kept, added, skipped


# ----------------------------------------------------------------------------------------------- segments

@dataclass(frozen=True)
class _Segment:
    demo: int
    start_row: int
    end_row: int
    t_start: float
    t_end: float
    label: int


def segments_from_labels(labels: np.ndarray, grid: np.ndarray, t_end: float, demo: int,
                         min_duration_s: float = 0.0) -> list[_Segment]:
    """Runs of equal labels as segments [start, end) on the resampled grid, with times on the demonstration's
    clock: a segment spans grid[start] .. grid[end] (the next one's first sample; the last one ends at the
    demonstration's end), so consecutive segments meet. A run lasting less than `min_duration_s` (learning
    passes one sample period: only a run on the last row alone, after the last grid point, can be that short)
    is merged into its predecessor."""
    labels = np.asarray(labels, dtype=int)
    if labels.shape[0] != grid.shape[0]:
        raise ValueError(f"segmentation returned {labels.shape[0]} labels for {grid.shape[0]} rows")
    cuts = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [labels.shape[0]]])
    out: list[_Segment] = []
    for s, e in zip(starts, ends):
        ts = float(grid[s])
        te = float(grid[e]) if e < grid.shape[0] else float(t_end)
        if te - ts < max(min_duration_s, 1e-9) and out:
            p = out[-1]
            out[-1] = _Segment(demo, p.start_row, int(e), p.t_start, te, p.label)
            continue
        out.append(_Segment(demo, int(s), int(e), ts, te, int(labels[s])))
    return out


def _label_at(segments: Sequence[StoredSegment], times: np.ndarray) -> np.ndarray:
    out = np.full(times.shape[0], -1, dtype=int)
    for k, s in enumerate(segments):
        last = k == len(segments) - 1
        mask = (times >= s.t_start) & ((times <= s.t_end) if last else (times < s.t_end))
        out[mask] = s.primitive_id
    return out


def match_primitive_ids(new_labels: Mapping[str, tuple[np.ndarray, np.ndarray]], previous: LibraryContent | None,
                        n_new: int, held: frozenset[int] = frozenset()) -> tuple[dict[int, int], int, dict]:
    """Stable ids: new label -> id. `new_labels` maps a demonstration name to (grid times, new labels; -1 for a
    row of a held primitive, which keeps its id and takes part in no match).

    Overlap counts rows of demonstrations that the previous library also segmented where new label k and old
    id j coincide; the Hungarian method maximises the total overlap; a pair with no overlap is no match."""
    next_id = previous.next_primitive_id if previous else 0
    mapping: dict[int, int] = {}
    report = {"matched": {}, "new": [], "retired": []}
    if previous and set(previous.primitives) - held:
        old_ids = sorted(set(previous.primitives) - held)
        col = {pid: j for j, pid in enumerate(old_ids)}
        overlap = np.zeros((n_new, len(old_ids)))
        for name, (times, labels) in new_labels.items():
            segs = previous.segments_of(name)
            if not segs:
                continue
            old = _label_at(segs, times)
            for k, j in zip(labels, old):
                if k >= 0 and j in col:
                    overlap[k, col[j]] += 1
        rows, cols = linear_sum_assignment(-overlap)
        for r, c in zip(rows, cols):
            if overlap[r, c] > 0:
                mapping[int(r)] = old_ids[c]
                report["matched"][int(r)] = {"id": old_ids[c], "overlap_rows": int(overlap[r, c])}
        report["retired"] = [pid for pid in old_ids if pid not in mapping.values()]
    for k in range(n_new):
        if k not in mapping:
            mapping[k] = next_id
            report["new"].append(next_id)
            next_id += 1
    return mapping, next_id, report


# ----------------------------------------------------------------------------------------------- DMPs

def _segment_samples(demo: Demonstration, t_start: float, t_end: float, rate_hz: float) -> tuple[np.ndarray,
                                                                                                   np.ndarray]:
    n = max(2, int(round((t_end - t_start) * rate_hz)) + 1)
    times = np.linspace(t_start, t_end, n)
    pose, fingers = sample_at(demo, times)
    return times - t_start, np.column_stack([pose, fingers])


def fit_primitive_dmp(samples: Sequence[tuple[np.ndarray, np.ndarray]], n_basis: int) -> tuple[bytes, dict]:
    """One pose + fingers DMP from all of a primitive's segments; returns its serialized file and fit figures."""
    from learning.dmp import CartesianDMP

    shortest = min(t.shape[0] for t, _ in samples)
    n = int(max(2, min(n_basis, shortest - 1)))
    dmp = CartesianDMP(n_basis=n, n_extra=1)
    residual = dmp.fit_many(list(samples))
    # Reproduction RMSE per channel, averaged over the segments (m for x y z, rad for orientation, fingers 0..1).
    rmse = np.asarray(residual.rmse, dtype=float).mean(axis=0)
    info = {"n_basis": n, "fit_rmse": {name: float(v) for name, v in zip(residual.channels, rmse)}}
    return dmp.to_bytes(), info


def load_dmp(primitive: Primitive):
    """The primitive's DMP object (learning.dmp.CartesianDMP) from its stored bytes."""
    from learning.dmp import CartesianDMP

    if primitive.dmp_format != DMP_FORMAT:
        raise ValueError(f"primitive {primitive.id}: its DMP is stored as {primitive.dmp_format!r}, "
                         f"this wmra reads {DMP_FORMAT!r}")
    try:
        return CartesianDMP.from_bytes(primitive.dmp_data, where=f"primitive {primitive.id}'s stored DMP")
    except (ValueError, KeyError) as e:
        raise ValueError(f"primitive {primitive.id}: its stored DMP cannot be read: {e}") from None


# ----------------------------------------------------------------------------------------------- task steps

# A segment pairs with a step of its primitive for a score of 1 less ALIGN_TIME_WEIGHT times how far apart they are in
# relative time (each a fraction of its own demonstration): one more than a quarter of a demonstration away never pairs.
ALIGN_TIME_WEIGHT = 4.0


def align_to_order(order: Sequence[int], sequence: Sequence[int], order_times: Sequence[float] | None = None,
                   times: Sequence[float] | None = None) -> list[int | None]:
    """For every segment of one demonstration (its primitive ids, `sequence`), the step of the task's `order` it
    fills, or None for a segment the order does not have (an extra one); a step no segment fills is one this
    demonstration skipped. A global alignment (Needleman-Wunsch, gaps free): equal ids pair in order, for the
    highest total score; with relative start times (`order_times` per step, `times` per segment, each 0..1 of its
    demonstration) a pair scores less the further apart in time (ALIGN_TIME_WEIGHT), so a primitive that recurs
    (a rest, a grasp) fills the step at the same point of the task, not another one of its steps. Ties go to the
    earlier step."""
    n, m = len(order), len(sequence)
    timed = order_times is not None and times is not None

    def pair(i: int, j: int) -> float:
        if order[i] != sequence[j]:
            return -math.inf
        return 1.0 - ALIGN_TIME_WEIGHT * abs(order_times[i] - times[j]) if timed else 1.0

    score = np.zeros((n + 1, m + 1))
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            score[i, j] = max(score[i - 1, j], score[i, j - 1], score[i - 1, j - 1] + max(pair(i - 1, j - 1), -1.0))
    out: list[int | None] = [None] * m
    i, j = n, m
    while i > 0 and j > 0:
        if score[i, j] == score[i - 1, j]:
            i -= 1
        elif pair(i - 1, j - 1) > 0 and score[i, j] == score[i - 1, j - 1] + pair(i - 1, j - 1):
            out[j - 1] = i - 1
            i, j = i - 1, j - 1
        else:
            j -= 1
    return out


def _task_steps(order: Sequence[int], exemplar: int, members: Sequence[int], segments: Sequence[_Segment],
                samples: Sequence[tuple[np.ndarray, np.ndarray]], demos: Sequence[Demonstration],
                pid_of: Mapping[int, int], settings: LearnSettings) -> tuple[list[TaskStep], list[dict]]:
    """The steps of one task: its demonstrations (`members`) aligned to `order` (the sequence of demonstration
    `exemplar`, whose segments' times are the steps'), each step's frame, goal, finger goal and duration from the
    segments that fill it. Returns the steps and the alignment of every demonstration."""
    filling: list[list[int]] = [[] for _ in order]      # segment indices per step
    alignment = []
    relative = {i: [(segments[k].t_start - float(demos[i].t[0])) / max(float(demos[i].t[-1] - demos[i].t[0]), 1e-9)
                    for k, s in enumerate(segments) if s.demo == i] for i in members}
    for i in members:
        mine = [k for k, s in enumerate(segments) if s.demo == i]
        steps_of = align_to_order(order, [pid_of[segments[k].label] for k in mine], relative[exemplar], relative[i])
        for k, step in zip(mine, steps_of):
            if step is not None:
                filling[step].append(k)
        alignment.append({"demonstration": demos[i].name, "steps": steps_of,
                          "unmatched_segments": [n for n, step in enumerate(steps_of) if step is None],
                          "missing_steps": sorted(set(range(len(order))) - set(steps_of))})
    steps = []
    for pid, ks in zip(order, filling):
        # never empty: the order is one demonstration's own sequence, which aligns to it entirely
        ends = [SegmentEnd(samples[k][1][-1, :7], demos[segments[k].demo].objects, demos[segments[k].demo].name)
                for k in ks]
        choice = infer_frame(ends, settings.frames)
        durations = [segments[k].t_end - segments[k].t_start for k in ks]
        fingers = float(np.clip(np.mean([samples[k][1][-1, 7] for k in ks]), 0.0, 1.0))
        stats = {"n_segments": len(ks), "duration_range_s": [float(min(durations)), float(max(durations))],
                 "demonstrations": [demos[segments[k].demo].name for k in ks]}
        path = step_path([(demos[segments[k].demo], segments[k].t_start, segments[k].t_end) for k in ks])
        steps.append(TaskStep(pid, choice, fingers, float(np.mean(durations)), stats, path))
    return _place_unanchored_goals(steps, filling, segments, samples, demos), alignment


# How far either side of a segment's end the hand's speed is measured, to tell a rest from a move under way.
END_SPEED_WINDOW_S = 0.1
# A step whose hand path spans less than this (the diagonal of its positions' bounding box) holds the hand still.
HOLD_SPAN_M = 0.01


def _ends_moving(demo: Demonstration, t_end: float, rule: StillRule = StillRule()) -> bool:
    """Whether the hand (position or orientation; not the fingers) moves through `t_end`: over the
    END_SPEED_WINDOW_S before it and over the one after it (a move that starts or stops there does not)."""
    h = END_SPEED_WINDOW_S
    times = np.clip(np.array([t_end - h, t_end, t_end + h]), demo.t[0], demo.t[-1])
    pose, _ = sample_at(demo, times)
    for a in (0, 1):
        dt = times[a + 1] - times[a]
        if dt <= 0:
            return False
        speed = float(np.linalg.norm(pose[a + 1, :3] - pose[a, :3])) / dt
        turn = float((Rotation.from_quat(pose[a, 3:7]).inv() * Rotation.from_quat(pose[a + 1, 3:7])).magnitude()) / dt
        if speed < rule.speed_m_s and turn < rule.turn_rad_s:
            return False
    return True


def _frame_rms(choice: FrameChoice, ends: Sequence[SegmentEnd]) -> float:
    """RMS distance of the demonstrated end points from the goal `choice` places for each demonstration."""
    placed = [goal_in_base(choice, e.objects)[:3] for e in ends]
    return float(np.sqrt(np.mean([np.sum((p - e.pose[:3]) ** 2) for p, e in zip(placed, ends)])))


def _place_unanchored_goals(steps: list[TaskStep], filling: Sequence[Sequence[int]], segments: Sequence[_Segment],
                            samples: Sequence[tuple[np.ndarray, np.ndarray]],
                            demos: Sequence[Demonstration]) -> list[TaskStep]:
    """Steps whose hand path spans less than HOLD_SPAN_M in most of their segments hold. Steps without a place of
    their own (most of their segments end with the hand still moving, or their ends cluster in no frame) get their
    goal along the move from the last step before them that ends at rest (or the task's start) to the first after
    them that ends at rest where a frame's cluster puts it, if that places the ends of at least two demonstrations
    closer (RMS) than their frame does."""
    def most(flags: list[bool]) -> bool:
        return sum(flags) * 2 > len(flags)

    still = [most([float(np.linalg.norm(np.ptp(samples[k][1][:, :3], axis=0))) < HOLD_SPAN_M for k in ks])
             for ks in filling]
    moving = [not still[j] and most([_ends_moving(demos[segments[k].demo], segments[k].t_end) for k in ks])
              for j, ks in enumerate(filling)]

    def end_in(step: int, demo: int, last: bool) -> np.ndarray | None:
        ks = [k for k in filling[step] if segments[k].demo == demo]
        return samples[ks[-1 if last else 0]][1][-1, :7] if ks else None

    placeless = [not still[j] and (moving[j] or s.frame.method in ("robot-default", "nearest-object"))
                 for j, s in enumerate(steps)]
    out = list(steps)
    for k, step in enumerate(steps):
        if still[k]:
            out[k] = replace(step, frame=replace(step.frame, holds=True), stats={**step.stats, "ends": "holds"})
            continue
        if not placeless[k]:
            continue
        before = max((a for a in range(k) if not moving[a]), default=-1)
        after = next((b for b in range(k + 1, len(steps)) if not still[b] and not placeless[b]), None)
        if after is None:
            continue
        starts, ends, points, frame_ends = [], [], [], []
        for seg in filling[k]:
            i = segments[seg].demo
            start = demos[i].pose[0, :7] if before < 0 else end_in(before, i, last=True)
            end = end_in(after, i, last=False)
            if start is None or end is None:
                continue
            starts.append(start)
            ends.append(end)
            points.append(samples[seg][1][-1, :7])
            frame_ends.append(SegmentEnd(samples[seg][1][-1, :7], demos[i].objects, demos[i].name))
        if len(points) < 2:   # as a frame's cluster: one demonstration shows no place
            continue
        along = estimate_along_move(np.array(starts), np.array(ends), np.array(points), before, after)
        by_frame_m = _frame_rms(step.frame, frame_ends)
        if along is None or along.spread_m >= by_frame_m:
            continue
        out[k] = replace(step, frame=replace(step.frame, along=along),
                         stats={**step.stats, "ends": "mid-move" if moving[k] else "rest", "frame_rms_m": by_frame_m})
    return out


# ----------------------------------------------------------------------------------------------- learning

def _mean_start(demos: Sequence[Demonstration]) -> np.ndarray:
    pos = np.mean([d.pose[0, :3] for d in demos], axis=0)
    quat = Rotation.from_quat(np.array([d.pose[0, 3:7] for d in demos])).mean().as_quat()
    return np.concatenate([pos, quat, [float(np.mean([d.fingers[0] for d in demos]))]])


def learn_library(stored: Sequence[StoredDemonstration], demos: Sequence[Demonstration], settings: LearnSettings,
                  previous: LibraryContent | None = None, segmenter: Segmenter | None = None,
                  hold: Sequence[str] = ()) -> LibraryContent:
    """Learn primitives, frames, DMPs and tasks jointly from every demonstration (see the module docstring).
    `stored[i]` and `demos[i]` are the same demonstration; `previous` supplies ids to keep stable.

    `hold`: tasks of `previous` kept as stored (a growing library): their demonstrations keep their segments, their
    rows stay identical, and the primitives they use keep their DMPs; the other demonstrations are segmented with
    those held as stored (learning.segmentation.segment's `held`), in the stored scaling and orientation reference,
    so a held primitive they make keeps its id."""
    if not demos:
        raise ValueError("learn: no demonstrations")
    if len(stored) != len(demos):
        raise ValueError("learn: stored and parsed demonstrations differ in number")
    segmenter = segmenter or bparhmm_segmenter(settings)
    held_tasks = set(hold)
    growth = HeldTasks.of(previous, held_tasks, demos, settings) if held_tasks else None
    reference = growth.previous.orientation_reference if growth else orientation_reference(demos)
    resampled = [resample(d, settings.rate_hz) for d in demos]
    short = [d.name for d in resampled if d.n_samples < 10]
    if short:
        raise ValueError(f"learn: demonstration(s) {', '.join(short)} have fewer than 10 samples at "
                         f"{settings.rate_hz:g} Hz (need at least 1 s of motion)")
    series = [segmentation_channels(d, reference, settings.channels) for d in resampled]
    if growth:
        outcome = _segment_moves(series, resampled, settings, segmenter, growth.held_rows(demos, resampled),
                                 growth.preprocessing)
    else:
        outcome = _segment_moves(series, resampled, settings, segmenter)
    free = [i for i, d in enumerate(demos) if d.task not in held_tasks]
    held_ids = growth.primitive_ids if growth else frozenset()

    segments: list[_Segment] = []
    for i in free:
        segments += segments_from_labels(outcome.labels[i], resampled[i].t, float(demos[i].t[-1]), i,
                                         min_duration_s=0.999 / settings.rate_hz)
    # a held primitive's label is its id (the segmenter keeps held labels); every other label is a new behaviour
    labels_used = sorted({s.label for s in segments})
    fresh = [lab for lab in labels_used if lab not in held_ids]
    compact = {lab: k for k, lab in enumerate(fresh)}
    new_labels = {}
    for i in free:
        rows = np.empty(resampled[i].n_samples, dtype=int)
        for s in segments:
            if s.demo == i:
                rows[s.start_row:s.end_row] = compact.get(s.label, -1)
        new_labels[demos[i].name] = (resampled[i].t, rows)
    ids, next_id, id_report = match_primitive_ids(new_labels, previous, len(fresh), held_ids)
    pid_of = {lab: ids[compact[lab]] if lab in compact else lab for lab in labels_used}

    samples = [_segment_samples(demos[s.demo], s.t_start, s.t_end, settings.dmp_rate_hz) for s in segments]
    primitives: dict[int, Primitive] = {}
    for lab in fresh:
        pid = pid_of[lab]
        ks = [k for k, s in enumerate(segments) if s.label == lab]
        mine = [segments[k] for k in ks]
        dmp_data, fit_info = fit_primitive_dmp([samples[k] for k in ks], settings.dmp_n_basis)
        # The primitive's frame over all its segments: a summary (`wmra tasks`); replay uses each step's frame.
        ends = [SegmentEnd(samples[k][1][-1, :7], demos[s.demo].objects, demos[s.demo].name) for k, s in zip(ks, mine)]
        choice = infer_frame(ends, settings.frames)
        durations = [s.t_end - s.t_start for s in mine]
        stats = {"n_segments": len(mine), "duration_s": float(np.mean(durations)),
                 "duration_range_s": [float(min(durations)), float(max(durations))],
                 "fingers_goal": float(np.mean([samples[k][1][-1, 7] for k in ks])),
                 "tasks": sorted({demos[s.demo].task for s in mine}), **fit_info}
        primitives[pid] = Primitive(pid, choice, DMP_FORMAT, dmp_data, stats)
        log.info("primitive %d: %d segments, %.2f s, frame %s (%s)", pid, len(mine), stats["duration_s"],
                 choice.frame, choice.method)
    stored_segments = [StoredSegment(demos[s.demo].name, s.start_row, s.end_row, s.t_start, s.t_end,
                                     pid_of[s.label]) for s in segments]
    if growth:
        stored_segments = growth.held_segments(demos) + stored_segments
        task_of = {d.name: d.task for d in demos}
        for pid in held_ids:   # its DMP and frame as stored; the tasks whose segments it fills now
            p = growth.previous.primitives[pid]
            using = sorted({task_of[s.demonstration] for s in stored_segments if s.primitive_id == pid})
            primitives[pid] = replace(p, stats={**p.stats, "tasks": using})
    tasks: dict[str, Task] = {}
    ties = []
    phrase_edits = {k: v for k, v in (previous.settings.get(PHRASE_EDITS, {}) if previous else {}).items()
                    if any(d.task == k for d in demos)}
    for name in dict.fromkeys(d.task for d in demos):
        if name in held_tasks:
            tasks[name] = growth.previous.tasks[name]
            continue
        members = [i for i, d in enumerate(demos) if d.task == name]
        orders = [tuple(pid_of[s.label] for s in segments if s.demo == i) for i in members]
        counts = Counter(orders)
        best = max(counts.values())
        exemplar = next(i for i, o in zip(members, orders) if counts[o] == best)
        order = orders[members.index(exemplar)]
        steps, alignment = _task_steps(order, exemplar, members, segments, samples, demos, pid_of, settings)
        for k, step in enumerate(steps):
            log.info("task %r step %d: primitive %d, %d segments, %.2f s, frame %s (%s), fingers %.2f", name, k,
                     step.primitive, step.stats["n_segments"], step.duration_s, step.frame.frame, step.frame.method,
                     step.fingers_goal)
            if step.frame.tied_with:
                ties.append({"task": name, "step": k, "primitive": step.primitive, "frame": step.frame.frame,
                             "tied_with": list(step.frame.tied_with)})
        phrases = apply_phrase_edits(name, tuple(dict.fromkeys(p for i in members for p in demos[i].phrases)),
                                     phrase_edits)
        objects = sorted({s.frame.frame for s in steps} - {ROBOT_FRAME})
        info = {"objects": objects, "n_demonstrations": len(members),
                "demonstrations": [demos[i].name for i in members],
                "objects_demonstrated": sorted({o for i in members for o in demos[i].objects}),
                "orders": [{"primitives": list(o), "count": c} for o, c in counts.most_common()],
                "alignment": alignment}
        tasks[name] = Task(name, phrases, tuple(steps), _mean_start([demos[i] for i in members]), info)

    used = sorted(primitives)
    summary = {"segmentation": outcome.summary, "n_primitives": len(primitives), "primitive_ids": used,
               "ids": id_report, "frame_ties": ties,
               "tasks": {t.name: list(t.primitives) for t in tasks.values()},
               "steps": {t.name: [{"primitive": s.primitive, "frame": s.frame.frame} for s in t.steps]
                         for t in tasks.values()}}
    if growth:
        summary["held"] = {"tasks": sorted(held_tasks), "primitives": sorted(held_ids),
                           "learned": [t for t in tasks if t not in held_tasks]}
    kept = {PHRASE_EDITS: phrase_edits} if phrase_edits else {}
    learned_with = settings.to_json_dict()
    scaling = growth.preprocessing if growth else outcome.summary.get("preprocessing")
    if scaling is not None:
        learned_with["segmentation"]["preprocessing"] = scaling
    content = LibraryContent(list(stored), stored_segments, primitives, tasks, {**learned_with, **kept},
                             reference, next_id, summary)
    content.check("learned library")
    return content
