"""Coordinate-frame inference (seed paper, "Learning from demonstration": each segment's final point is expressed
in every object's frame and the robot's, the points are clustered per frame, singleton clusters are discarded,
and the primitive belongs to the frame holding its largest cluster; after Niekum et al.). Learning applies it to
each task step, over the segments that fill that step (a primitive recurring in a task may occur in different
frames: learning.skills), and to each primitive over all its segments as a summary.

Method (docs/learning.md, "wmra learn"):
- End points are the segment's final end-effector pose, expressed in frame F as T_F^-1 T_ee, where T_F is the
  object's pose at the start of that demonstration (objects are assumed not to move while demonstrated) and the
  identity for `robot`. Only frames present in every demonstration of the end points are candidates.
- Clustering: single linkage on the end positions with a distance threshold (default 0.03 m): two end points
  closer than the threshold are in one cluster, and so is any chain of them (scipy's hierarchical clustering).
- Clusters of one point are discarded. The frame with the largest cluster wins. Ties on size go to the tighter
  cluster (smaller RMS spread), unless the tied frames cannot be told apart (their clusters hold the same end
  points and their spreads differ by less than `tie_spread_m`): then an object beats the robot (so the plan
  follows an object that never moved while demonstrated if it moves later), among objects the one whose origin
  is nearest the end points, and the tie is reported.
- No cluster in any frame (a primitive seen once, or scattered ends): the object whose origin is nearest the
  mean end position wins if it lies within `nearest_object_max_m`, else the robot frame; reported as such.
The goal in the chosen frame is the mean of the winning cluster (positions averaged, orientations by the chordal
mean), replayed by `goal_in_base`.

Two kinds of task step are placed without a frame of their own:
- a step whose hand hardly moves (a grasp, a pause) holds: its goal is where the step before it left the hand;
- a step that ends while the hand still moves (mid-way through one of the teacher's moves between two rests) has no
  place of its own in any frame: the move's start and end are where the objects put them. Its goal is placed along
  that move (`AlongMove`, `estimate_along_move`, `goal_along`): at the fraction of the way from the move's start to
  its end that the demonstrations show, plus their mean offset off that line, the hand turned as they turned it
  from the move's start or, the nearer the end, from its end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.transform import Rotation

ROBOT_FRAME = "robot"


@dataclass(frozen=True)
class FrameSettings:
    cluster_distance_m: float = 0.03
    tie_spread_m: float = 0.002
    nearest_object_max_m: float = 0.15


@dataclass(frozen=True)
class SegmentEnd:
    """A segment's final pose in the base frame with the object poses of its demonstration."""

    pose: np.ndarray                       # x y z qx qy qz qw, base frame
    objects: Mapping[str, np.ndarray]      # name -> pose at the demonstration's start, base frame
    demo: str = ""


@dataclass(frozen=True)
class FrameCandidate:
    frame: str
    largest_cluster: int                   # points in the largest cluster (1 when every cluster is a singleton)
    spread_m: float                        # RMS distance of that cluster's points from its mean
    members: tuple[int, ...]               # indices into the primitive's end points


@dataclass(frozen=True)
class AlongMove:
    """A goal on the way of a move: its position `fraction` of the way from the move's start (the goal of task
    step `from_step`, -1: the task's start) to its end (the goal of step `to_step`), plus `offset_m` (base frame)
    off that line. Its orientation is slerped at that fraction from the start's orientation turned by
    `turn_from_start` to the end's turned by `turn_to_end` (rotation vectors in the hand's frame there), so that
    near either end it turns with that end. `spread_m`: RMS distance of the demonstrated ends from where this
    places them."""

    from_step: int
    to_step: int
    fraction: float
    offset_m: np.ndarray
    turn_from_start: np.ndarray = field(default_factory=lambda: np.zeros(3))
    turn_to_end: np.ndarray = field(default_factory=lambda: np.zeros(3))
    spread_m: float = 0.0

    def to_json_dict(self) -> dict:
        return {"from_step": self.from_step, "to_step": self.to_step, "fraction": self.fraction,
                "offset_m": [float(v) for v in self.offset_m],
                "turn_from_start": [float(v) for v in self.turn_from_start],
                "turn_to_end": [float(v) for v in self.turn_to_end], "spread_m": self.spread_m}

    @classmethod
    def from_json_dict(cls, d: Mapping) -> "AlongMove":
        return cls(int(d["from_step"]), int(d["to_step"]), float(d["fraction"]),
                   np.asarray(d["offset_m"], dtype=float), np.asarray(d["turn_from_start"], dtype=float),
                   np.asarray(d["turn_to_end"], dtype=float), float(d.get("spread_m", 0.0)))


@dataclass(frozen=True)
class FrameChoice:
    """The frame of one primitive, its goal in that frame, and how it was decided. For a task step, `holds` keeps
    the hand where the step before left it and `along` places the goal on the move the step ends in; the frame then
    stays as a summary."""

    frame: str
    goal_in_frame: np.ndarray              # x y z qx qy qz qw in `frame`
    method: str                            # "largest-cluster", "tie-to-object", "nearest-object", "robot-default"
    tied_with: tuple[str, ...] = ()        # frames the demonstrations cannot tell apart from `frame`
    candidates: tuple[FrameCandidate, ...] = field(default=())
    along: AlongMove | None = None
    holds: bool = False

    @property
    def by_frame(self) -> bool:
        """Whether the goal is placed by the frame (neither held nor along a move)."""
        return self.along is None and not self.holds

    def to_json_dict(self) -> dict:
        out = {"frame": self.frame, "goal_in_frame": [float(v) for v in self.goal_in_frame],
               "method": self.method, "tied_with": list(self.tied_with),
               "candidates": [{"frame": c.frame, "largest_cluster": c.largest_cluster,
                               "spread_m": c.spread_m, "members": list(c.members)} for c in self.candidates]}
        if self.along is not None:
            out["along"] = self.along.to_json_dict()
        if self.holds:
            out["holds"] = True
        return out

    @classmethod
    def from_json_dict(cls, d: Mapping) -> "FrameChoice":
        return cls(frame=d["frame"], goal_in_frame=np.asarray(d["goal_in_frame"], dtype=float), method=d["method"],
                   tied_with=tuple(d.get("tied_with", ())),
                   candidates=tuple(FrameCandidate(c["frame"], int(c["largest_cluster"]), float(c["spread_m"]),
                                                   tuple(c["members"])) for c in d.get("candidates", ())),
                   along=AlongMove.from_json_dict(d["along"]) if d.get("along") is not None else None,
                   holds=bool(d.get("holds", False)))


def pose_inverse_apply(frame_pose: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """`pose` (base frame) expressed in the frame whose base-frame pose is `frame_pose`: T_F^-1 T."""
    rf = Rotation.from_quat(frame_pose[3:7])
    p = rf.inv().apply(pose[:3] - frame_pose[:3])
    q = (rf.inv() * Rotation.from_quat(pose[3:7])).as_quat()
    return np.concatenate([p, q])


def pose_apply(frame_pose: np.ndarray, pose_in_frame: np.ndarray) -> np.ndarray:
    """A pose given in frame F, expressed in the base frame: T_F T."""
    rf = Rotation.from_quat(frame_pose[3:7])
    p = rf.apply(pose_in_frame[:3]) + frame_pose[:3]
    q = (rf * Rotation.from_quat(pose_in_frame[3:7])).as_quat()
    return np.concatenate([p, q])


def _largest_cluster(points: np.ndarray, threshold_m: float) -> tuple[tuple[int, ...], float]:
    if points.shape[0] < 2:
        return (0,), 0.0
    labels = fcluster(linkage(points, method="single"), t=threshold_m, criterion="distance")
    ids, counts = np.unique(labels, return_counts=True)
    best = None
    for cid, count in zip(ids, counts):
        members = np.flatnonzero(labels == cid)
        spread = float(np.sqrt(np.mean(np.sum((points[members] - points[members].mean(0)) ** 2, axis=1))))
        key = (-int(count), spread, int(members[0]))
        if best is None or key < best[0]:
            best = (key, tuple(int(m) for m in members), spread)
    return best[1], best[2]


def candidate_frames(ends: Sequence[SegmentEnd]) -> list[str]:
    """The robot frame and every object present in all of the primitive's demonstrations, sorted."""
    common = set(ends[0].objects) if ends else set()
    for e in ends[1:]:
        common &= set(e.objects)
    return [ROBOT_FRAME] + sorted(common)


def _in_frame(end: SegmentEnd, frame: str) -> np.ndarray:
    return end.pose.copy() if frame == ROBOT_FRAME else pose_inverse_apply(end.objects[frame], end.pose)


def _mean_pose(poses: np.ndarray) -> np.ndarray:
    return np.concatenate([poses[:, :3].mean(0), Rotation.from_quat(poses[:, 3:7]).mean().as_quat()])


def infer_frame(ends: Sequence[SegmentEnd], settings: FrameSettings = FrameSettings()) -> FrameChoice:
    """Choose the frame of one primitive from its segments' end points (see the module docstring)."""
    if not ends:
        raise ValueError("infer_frame: a primitive needs at least one segment end point")
    frames = candidate_frames(ends)
    in_frame = {f: np.array([_in_frame(e, f) for e in ends]) for f in frames}
    candidates = []
    for f in frames:
        members, spread = _largest_cluster(in_frame[f][:, :3], settings.cluster_distance_m)
        candidates.append(FrameCandidate(f, len(members), spread, members))
    best_size = max(c.largest_cluster for c in candidates)

    if best_size < 2:
        objects = [f for f in frames if f != ROBOT_FRAME]
        if objects:
            dist = {f: float(np.mean([np.linalg.norm(e.objects[f][:3] - e.pose[:3]) for e in ends]))
                    for f in objects}
            nearest = min(objects, key=lambda f: (dist[f], f))
            if dist[nearest] <= settings.nearest_object_max_m:
                return FrameChoice(nearest, _mean_pose(in_frame[nearest]), "nearest-object",
                                   candidates=tuple(candidates))
        return FrameChoice(ROBOT_FRAME, _mean_pose(in_frame[ROBOT_FRAME]), "robot-default",
                           candidates=tuple(candidates))

    top = sorted((c for c in candidates if c.largest_cluster == best_size), key=lambda c: (c.spread_m, c.frame))
    winner = top[0]
    # Frames the demonstrations cannot tell apart: same members, practically the same spread.
    tied = [c for c in top if c.members == winner.members
            and abs(c.spread_m - winner.spread_m) <= settings.tie_spread_m]
    method = "largest-cluster"
    if len(tied) > 1:
        # Every tied frame holds the same end points: an object wins over the robot, and among objects the one
        # whose origin is nearest those end points (a reach ends at what it reaches for).
        members = list(winner.members)

        def distance(c: FrameCandidate) -> float:
            return float(np.mean([np.linalg.norm(ends[i].objects[c.frame][:3] - ends[i].pose[:3]) for i in members]))
        winner = min((c for c in tied if c.frame != ROBOT_FRAME), key=lambda c: (distance(c), c.frame))
        method = "tie-to-object"
    tied_with = tuple(c.frame for c in tied if c.frame != winner.frame)
    goal = _mean_pose(in_frame[winner.frame][list(winner.members)])
    return FrameChoice(winner.frame, goal, method, tied_with=tied_with, candidates=tuple(candidates))


def goal_in_base(choice: FrameChoice, objects: Mapping[str, np.ndarray]) -> np.ndarray:
    """The primitive's goal for the given object poses (a robot-frame goal is returned unchanged)."""
    if choice.frame == ROBOT_FRAME:
        return np.asarray(choice.goal_in_frame, dtype=float).copy()
    if choice.frame not in objects:
        raise KeyError(choice.frame)
    return pose_apply(np.asarray(objects[choice.frame], dtype=float), choice.goal_in_frame)


def estimate_along_move(starts: np.ndarray, ends: np.ndarray, points: np.ndarray, from_step: int,
                        to_step: int) -> AlongMove | None:
    """Where the demonstrations' mid-move end poses `points` lie on their moves from the poses `starts` to the
    poses `ends` (each (N, 7)): the mean fraction of the way (the projection on the line), the mean offset off it,
    and the hand's mean turn from either end. None where no move is longer than 1 cm (a fraction of nothing)."""
    starts, ends, points = (np.asarray(a, dtype=float).reshape(-1, 7) for a in (starts, ends, points))
    way = ends[:, :3] - starts[:, :3]
    length2 = np.sum(way * way, axis=1)
    usable = length2 > 0.01 ** 2
    if not usable.any():
        return None
    way, starts, ends, points = way[usable], starts[usable], ends[usable], points[usable]
    fraction = np.sum((points[:, :3] - starts[:, :3]) * way, axis=1) / length2[usable]
    offset = points[:, :3] - starts[:, :3] - fraction[:, None] * way
    f, r = float(np.mean(fraction)), offset.mean(axis=0)
    hand = Rotation.from_quat(points[:, 3:7])
    from_start = (Rotation.from_quat(starts[:, 3:7]).inv() * hand).mean().as_rotvec()
    to_end = (Rotation.from_quat(ends[:, 3:7]).inv() * hand).mean().as_rotvec()
    placed = starts[:, :3] + f * way + r
    spread = float(np.sqrt(np.mean(np.sum((points[:, :3] - placed) ** 2, axis=1))))
    return AlongMove(from_step, to_step, f, r, from_start, to_end, spread)


def goal_along(move: AlongMove, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The goal pose (x y z qx qy qz qw, base frame) on the move from pose `start` to pose `end`."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    position = start[:3] + move.fraction * (end[:3] - start[:3]) + move.offset_m
    a = Rotation.from_quat(start[3:7]) * Rotation.from_rotvec(move.turn_from_start)
    b = Rotation.from_quat(end[3:7]) * Rotation.from_rotvec(move.turn_to_end)
    s = float(np.clip(move.fraction, 0.0, 1.0))
    quat = (a * Rotation.from_rotvec(s * (a.inv() * b).as_rotvec())).as_quat()
    return np.concatenate([position, quat])
