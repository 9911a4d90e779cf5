"""The checks every backend makes of a motion command before any of it reaches the arm: the right number of
finite values, joint targets within the joint limits, finger targets within 0 (open) .. 1 (closed). A command that
fails one is refused whole with a ValueError that names the call, the field and, for a limit, the joint."""

from __future__ import annotations

import numpy as np


def checked_vector(values, n: int, what: str) -> np.ndarray:
    """`values` as a copy of `n` finite floats in one dimension, or a ValueError that says what was wrong. A copy:
    a backend may keep the command (the simulated firmware does), and the caller may reuse its buffer."""
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected {n} numbers, got {values!r}") from None
    if arr.shape != (n,):
        raise ValueError(f"{what}: expected {n} numbers, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: values must be finite, got {arr.tolist()}")
    return arr


def checked_joint_velocities(dq_rad_s, dof: int) -> np.ndarray:
    """One finite velocity per joint (rad/s); the speed limits are the caller's (a backend scales over-speed
    commands down together, keeping their direction)."""
    return checked_vector(dq_rad_s, dof, "send_joint_velocity: joint velocities")


def checked_joint_targets(q_rad, lower_rad: np.ndarray, upper_rad: np.ndarray) -> np.ndarray:
    """A position target within the joint limits (the firmware refuses one outside them)."""
    q = checked_vector(q_rad, len(lower_rad), "send_joint_position: joint angles")
    outside = np.nonzero((q < lower_rad) | (q > upper_rad))[0]
    if outside.size:
        j = int(outside[0])
        raise ValueError(f"send_joint_position: joint {j + 1} target {q[j]:.4f} rad is outside its limits "
                         f"[{lower_rad[j]:.4f}, {upper_rad[j]:.4f}] rad")
    return q


def checked_finger_targets(position, n_fingers: int) -> np.ndarray:
    """One finite position per finger, each within 0 (open) .. 1 (closed)."""
    f = checked_vector(position, n_fingers, "send_fingers: finger positions")
    if np.any(f < 0) or np.any(f > 1):
        raise ValueError(f"send_fingers: finger positions must be within 0 (open) .. 1 (closed), got {f.tolist()}")
    return f
