"""Success of a run, measured in the simulator, and the segmentation's agreement with the teacher.

- Drinking: the straw tip within `STRAW_TOLERANCE_M` of the mouth point for at least `DRINK_MIN_S` without a
  break, and afterwards the bottle back on the table (bottom within `ON_TABLE_TOLERANCE_M` of the top) and
  upright (tilt under `UPRIGHT_MAX_DEG`).
- Pouring: at some moment the bottle tilted at least `POUR_MIN_TILT_DEG` with its opening (the centre of its top
  face) within `OPENING_TOLERANCE_M` horizontally of the cup's rim centre and above the rim; afterwards the bottle
  back on the table and upright.
Both read the world only (`driver.world`): object poses, the straw tip, the mouth; never the plan.

Segmentation: the normalised Hamming distance between the segmenter's labels and the teacher's phases after the
best one-to-one matching of labels (Hungarian algorithm on the overlap counts, as Fox et al. score mocap
segmentations), boundary agreement, purity (segments inside one phase) and the agreement of the demonstrations'
orders of moving segments. Replay: the executed hand path against the teacher's nominal path at the same spot,
aligned by dynamic time warping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numba import njit

from learning.segmentation.consensus import label_matching

STRAW_TOLERANCE_M = 0.03
DRINK_MIN_S = 1.0
ON_TABLE_TOLERANCE_M = 0.015
UPRIGHT_MAX_DEG = 10.0
POUR_MIN_TILT_DEG = 60.0
OPENING_TOLERANCE_M = 0.03
BOUNDARY_TOLERANCE_S = 1.0
PURE_SHARE = 0.9               # a segment is pure with at least this share of its samples in one teacher phase
MOVING_SPAN_M = 0.01           # a segment moves when the hand's path spans this much ...
MOVING_FINGERS = 0.05          # ... or the fingers change this much


def nominal_file(scene_name: str, directory: Path) -> Path:
    """Where the teacher's nominal demonstration of a scene at a new spot is recorded in `directory` (for scoring a
    replay, never learned from)."""
    return directory / f"{scene_name}_nominal_at_new_spot.csv"


def _tilt_rad(pose: np.ndarray) -> float:
    qx, qy = float(pose[3]), float(pose[4])
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy) / float(np.dot(pose[3:], pose[3:]))
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


@dataclass
class TaskMonitor:
    """Samples the world once per control period during a run and decides success at the end."""

    task: str                                   # "drink water" or "pour water"
    period_s: float = 0.01
    samples: list[dict[str, float]] = field(default_factory=list)

    def sample(self, world, t_s: float) -> None:
        lay = world.layout
        bottle = world.object_pose("bottle", "world")
        row = {"t": float(t_s), "tilt_deg": math.degrees(_tilt_rad(bottle)),
               "bottle_height_m": float(bottle[2] - lay.table_height_m)}
        if self.task == "drink water":
            tip = world.straw_tip_position("world")
            row["straw_to_mouth_m"] = float(np.linalg.norm(tip - world.mouth_position("world")))
        else:
            axis = _rotate_z(bottle[3:])
            opening = bottle[:3] + lay.bottle_height_m * axis
            cup = world.object_pose("cup", "world")
            rim = cup[:3] + lay.cup_height_m * _rotate_z(cup[3:])
            row["opening_to_cup_xy_m"] = float(np.linalg.norm(opening[:2] - rim[:2]))
            row["opening_above_rim_m"] = float(opening[2] - rim[2])
        self.samples.append(row)

    def result(self, world, held_object: str | None = None) -> dict[str, Any]:
        """The verdict and the figures behind it (the world as it is now is the final state)."""
        lay = world.layout
        bottle = world.object_pose("bottle", "world")
        final_tilt = math.degrees(_tilt_rad(bottle))
        final_height = float(bottle[2] - lay.table_height_m)
        on_table = abs(final_height) <= ON_TABLE_TOLERANCE_M and final_tilt < UPRIGHT_MAX_DEG
        out: dict[str, Any] = {"final_bottle_tilt_deg": round(final_tilt, 2),
                               "final_bottle_height_above_table_m": round(final_height, 4),
                               "bottle_upright_on_table": bool(on_table),
                               "bottle_still_held": held_object == "bottle",
                               "duration_s": round(self.samples[-1]["t"] - self.samples[0]["t"], 2)
                               if self.samples else 0.0}
        if self.task == "drink water":
            d = np.array([s["straw_to_mouth_m"] for s in self.samples]) if self.samples else np.array([np.inf])
            near = d <= STRAW_TOLERANCE_M
            out["min_straw_to_mouth_m"] = round(float(d.min()), 4)
            out["longest_straw_at_mouth_s"] = round(_longest_run(near) * self.period_s, 2)
            reached = out["longest_straw_at_mouth_s"] >= DRINK_MIN_S
            last_near = int(np.flatnonzero(near)[-1]) if near.any() else -1
            out["drank"] = bool(reached)
            out["success"] = bool(reached and on_table and last_near < len(d) - 1)
        else:
            tilt = np.array([s["tilt_deg"] for s in self.samples]) if self.samples else np.zeros(1)
            xy = np.array([s["opening_to_cup_xy_m"] for s in self.samples]) if self.samples else np.full(1, np.inf)
            above = np.array([s["opening_above_rim_m"] for s in self.samples]) if self.samples else np.zeros(1)
            pouring = (tilt >= POUR_MIN_TILT_DEG) & (xy <= OPENING_TOLERANCE_M) & (above > 0)
            tilted = tilt >= POUR_MIN_TILT_DEG
            out["max_bottle_tilt_deg"] = round(float(tilt.max()), 2)
            out["min_opening_to_cup_xy_while_tilted_m"] = (round(float(xy[tilted].min()), 4) if tilted.any()
                                                           else None)
            out["poured_s"] = round(float(pouring.sum()) * self.period_s, 2)
            out["poured"] = bool(pouring.any())
            out["success"] = bool(pouring.any() and on_table)
        return out


def _rotate_z(quat: np.ndarray) -> np.ndarray:
    """The z axis of a rotation given as quaternion x y z w."""
    x, y, z, w = (float(v) for v in quat)
    return np.array([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])


def _longest_run(flags: np.ndarray) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


# ----------------------------------------------------------------------------------------------- segmentation

def matched_hamming(predicted: Sequence[Sequence[int]], truth: Sequence[Sequence[str]]) -> dict[str, Any]:
    """Normalised Hamming distance between predicted labels and the teacher's phases over all demonstrations,
    after the one-to-one matching of predicted to true labels that maximises agreement (Hungarian algorithm).
    A predicted label left unmatched (more primitives than phases, or a primitive used for two phases) counts
    as wrong wherever it occurs."""
    pred = np.concatenate([np.asarray(p, dtype=int) for p in predicted])
    true_names = sorted({str(x) for seq in truth for x in seq})
    index = {n: i for i, n in enumerate(true_names)}
    true = np.concatenate([np.array([index[str(x)] for x in seq], dtype=int) for seq in truth])
    if pred.shape != true.shape:
        raise ValueError(f"matched_hamming: {pred.size} predicted labels for {true.size} teacher labels")
    pred_ids, pred_codes = np.unique(pred, return_inverse=True)
    rows, cols, agree = label_matching(pred_codes, true, len(pred_ids), len(true_names))
    return {"hamming": round(1.0 - agree / pred.size, 4),
            "matching": {int(pred_ids[r]): true_names[c] for r, c in zip(rows, cols)}}


def boundaries(labels: Sequence[Any]) -> list[int]:
    """Indices where the label changes."""
    return [i for i in range(1, len(labels)) if labels[i] != labels[i - 1]]


def boundary_agreement(predicted: Sequence[Sequence[int]], truth: Sequence[Sequence[str]], rate_hz: float,
                       tolerance_s: float = BOUNDARY_TOLERANCE_S) -> dict[str, float]:
    """Precision and recall of the predicted segment boundaries against the teacher's phase boundaries: a
    boundary counts as found when one of the other set lies within `tolerance_s`."""
    tol = tolerance_s * rate_hz
    hit_p = n_p = hit_t = n_t = 0
    for p, t in zip(predicted, truth):
        bp, bt = boundaries(list(p)), boundaries(list(t))
        n_p += len(bp)
        n_t += len(bt)
        hit_p += sum(any(abs(a - b) <= tol for b in bt) for a in bp)
        hit_t += sum(any(abs(a - b) <= tol for b in bp) for a in bt)
    return {"boundary_precision": round(hit_p / n_p, 3) if n_p else 0.0,
            "boundary_recall": round(hit_t / n_t, 3) if n_t else 0.0,
            "tolerance_s": tolerance_s}


def _runs(labels: Sequence[Any]) -> list[tuple[int, int]]:
    edges = [0] + boundaries(list(labels)) + [len(labels)]
    return list(zip(edges[:-1], edges[1:]))


def purity(predicted: Sequence[Sequence[int]], truth: Sequence[Sequence[str]], share: float = PURE_SHARE) -> float:
    """The share of predicted segments with at least `share` of their samples in one teacher phase."""
    pure = total = 0
    for p, t in zip(predicted, truth):
        t = np.asarray([str(x) for x in t])
        for a, b in _runs(p):
            _, counts = np.unique(t[a:b], return_counts=True)
            total += 1
            pure += counts.max() >= share * (b - a)
    return round(pure / total, 3) if total else 0.0


def moving_orders(predicted: Sequence[Sequence[int]], positions: Sequence[np.ndarray],
                  fingers: Sequence[np.ndarray]) -> list[tuple[int, ...]]:
    """Per demonstration, its sequence of moving segments' primitives (consecutive repeats merged): a segment moves
    when the hand's positions span MOVING_SPAN_M (the diagonal of their bounding box) or the fingers change by
    MOVING_FINGERS."""
    orders = []
    for p, pos, fing in zip(predicted, positions, fingers):
        order: list[int] = []
        for a, b in _runs(p):
            span = float(np.linalg.norm(np.ptp(pos[a:b], axis=0)))
            if span >= MOVING_SPAN_M or float(np.ptp(fing[a:b])) >= MOVING_FINGERS:
                if not order or order[-1] != int(p[a]):
                    order.append(int(p[a]))
        orders.append(tuple(order))
    return orders


def order_agreement(orders: Sequence[tuple[int, ...]]) -> tuple[float, list[int]]:
    """The share of demonstrations whose order equals the most frequent one, and that order (the first seen among
    equally frequent ones)."""
    if not orders:
        return 0.0, []
    counts: dict[tuple[int, ...], int] = {}
    for o in orders:
        counts[o] = counts.get(o, 0) + 1
    top = max(counts, key=lambda o: (counts[o], -orders.index(o)))
    return round(counts[top] / len(orders), 3), list(top)


@njit(cache=True)
def _dtw(a: np.ndarray, b: np.ndarray) -> tuple[float, float, int]:
    """Dynamic time warping of two paths (n, 3) and (m, 3) by Euclidean distance: (sum, max, count) over the
    aligned pairs of the cheapest alignment."""
    n, m = a.shape[0], b.shape[0]
    d = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(a.shape[1]):
                s += (a[i, k] - b[j, k]) ** 2
            d[i, j] = math.sqrt(s)
    cost = np.full((n + 1, m + 1), np.inf)
    cost[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost[i, j] = d[i - 1, j - 1] + min(cost[i - 1, j], cost[i, j - 1], cost[i - 1, j - 1])
    i, j = n, m
    total, worst, pairs = 0.0, 0.0, 0
    while i > 0 and j > 0:
        total += d[i - 1, j - 1]
        worst = max(worst, d[i - 1, j - 1])
        pairs += 1
        up, left, diag = cost[i - 1, j], cost[i, j - 1], cost[i - 1, j - 1]
        if diag <= up and diag <= left:
            i, j = i - 1, j - 1
        elif up <= left:
            i -= 1
        else:
            j -= 1
    return total, worst, pairs


def path_distance(executed_m: np.ndarray, reference_m: np.ndarray) -> dict[str, float]:
    """Mean and largest distance between two hand paths (positions at the same rate) over the pairs of their
    dynamic-time-warping alignment."""
    total, worst, pairs = _dtw(np.ascontiguousarray(executed_m, dtype=float),
                               np.ascontiguousarray(reference_m, dtype=float))
    return {"mean_m": round(total / pairs, 4), "max_m": round(worst, 4)}
