"""Steps made joint by joint. Where every demonstration of a task step moved the arm's joints along one straight
line in joint space (a key-point teacher's moves from rest to rest, as Kinova's angular trajectory points, are
such lines), the hand's path between the step's ends depends on where those ends are, and a Cartesian shape
learned at other places bends it. Such a step is replayed the same way: joint by joint, from where it starts to
the arm's configuration at its goal (controller.trajectory), at the pace of its DMP.

Learning reads the recorded joint angles (columns q1 .. q6, rad) and never the arm's kinematics. A demonstration
without them, or a step whose segments do not all pass, is replayed along its DMP's Cartesian path.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from learning.demonstrations import JOINT_COLUMNS, Demonstration

# The joints stray from the line between the segment's ends by at most this share of its length, and by a smaller
# share than the hand strays from the line between its ends (a straight Cartesian move's joints bow a little too).
JOINT_LINE_TOLERANCE = 0.02
MIN_JOINT_TRAVEL_RAD = 0.1      # shorter moves (a hold, the fingers alone) stay Cartesian
MIN_HAND_TRAVEL_M = 0.01


def line_deviation(points: np.ndarray) -> float:
    """The largest distance of `points` (N, d) from the segment between the first and the last, over that
    segment's length (inf when they coincide)."""
    points = np.asarray(points, dtype=float)
    chord = points[-1] - points[0]
    length = float(np.linalg.norm(chord))
    if length == 0.0:
        return float("inf")
    u = np.clip((points - points[0]) @ chord / length ** 2, 0.0, 1.0)
    return float(np.max(np.linalg.norm(points - points[0] - u[:, None] * chord, axis=1)) / length)


def moved_along_joint_line(demo: Demonstration, t_start: float, t_end: float) -> bool:
    """Whether the demonstration's joints went from `t_start` to `t_end` (s, its clock) along one straight line in
    joint space: recorded angles, enough joint and hand travel, within JOINT_LINE_TOLERANCE and straighter than
    the hand's path."""
    if any(c not in demo.extra for c in JOINT_COLUMNS):
        return False
    rows = (demo.t >= t_start - 1e-9) & (demo.t <= t_end + 1e-9)
    if np.count_nonzero(rows) < 3:
        return False
    q = np.unwrap(np.column_stack([np.asarray(demo.extra[c], dtype=float)[rows] for c in JOINT_COLUMNS]), axis=0)
    hand = demo.pose[rows, :3]
    if np.linalg.norm(q[-1] - q[0]) < MIN_JOINT_TRAVEL_RAD or np.linalg.norm(hand[-1] - hand[0]) < MIN_HAND_TRAVEL_M:
        return False
    joint = line_deviation(q)
    return joint <= JOINT_LINE_TOLERANCE and joint < line_deviation(hand)


def step_path(moves: Sequence[tuple[Demonstration, float, float]]) -> str:
    """"joint" when every one of a step's segments (demonstration, start, end) moved along a joint line, else
    "cartesian"."""
    return "joint" if moves and all(moved_along_joint_line(d, a, b) for d, a, b in moves) else "cartesian"
