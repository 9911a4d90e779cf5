"""A move's shape in its own heading: poses turned about the base's vertical axis so that the move's horizontal
travel points along +x.

A primitive groups moves that do the same thing wherever they happen, often towards other headings (the first
reach to a bottle here or there, the carry to the mouth and back). Its DMP's forcing term is learned in absolute
coordinates, so averaged over moves in other headings it would cancel or bend. Each segment is turned into its
own heading before the fit, and a replay is turned back from the heading of its start and goal; vertical and
fingers-only moves (under `LEVEL_M` of horizontal travel) keep heading 0.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

LEVEL_M = 1e-3          # less horizontal travel than this: no heading (0)
SHAPE_FRAME = "heading"  # the value of a primitive's stats["shape_frame"] whose DMP was fitted in headings


def heading(start: np.ndarray, goal: np.ndarray) -> float:
    """The yaw (rad) of the horizontal travel from `start` to `goal` (positions first), 0 when it is under
    LEVEL_M."""
    dx, dy = float(goal[0] - start[0]), float(goal[1] - start[1])
    return math.atan2(dy, dx) if math.hypot(dx, dy) >= LEVEL_M else 0.0


def turned(Y: np.ndarray, yaw: float) -> np.ndarray:
    """Rows x y z qx qy qz qw [extra ...] (one row or many) turned by `yaw` about the base's z axis: positions
    about the origin, orientations in the base frame; extra columns unchanged."""
    Y = np.array(Y, dtype=float)
    flat = Y.reshape(-1, Y.shape[-1])
    r = Rotation.from_rotvec([0.0, 0.0, yaw])
    flat[:, :3] = r.apply(flat[:, :3])
    flat[:, 3:7] = (r * Rotation.from_quat(flat[:, 3:7])).as_quat()
    return flat.reshape(Y.shape)
