"""JACO2 6-DOF joint limits and home pose, as data (docs/reference.md, section 2).

Positions are raw Kinova joint angles in radians (the URDF joint values). Joints 2 and 3 are bounded by the arm's
own structure; joints 1, 4, 5 and 6 turn without end (lower = -inf, upper = +inf). Speeds: the hardware maxima and
the conservative default user profile that Kinova ships (the one wmra uses unless told otherwise).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.base import ArmInfo, JointLimits

MODEL = "j2n6s300"
DOF = 6
N_FINGERS = 3

_INF = math.inf
_LOWER_DEG = [-_INF, 47.0, 19.0, -_INF, -_INF, -_INF]
_UPPER_DEG = [_INF, 313.0, 341.0, _INF, _INF, _INF]
SPEED_MAX_DEG_S = (36.0, 36.0, 36.0, 48.0, 48.0, 48.0)
_SPEED_DEFAULT_DEG_S = [10.0, 10.0, 10.0, 20.0, 20.0, 20.0]
ACCEL_MAX_DEG_S2 = (200.0,) * DOF  # firmware joint acceleration


def _frozen_rad(values_deg) -> np.ndarray:
    array = np.radians(np.array(values_deg, dtype=float))
    array.setflags(write=False)
    return array


JACO_LIMITS = JointLimits(
    lower_rad=_frozen_rad(_LOWER_DEG),
    upper_rad=_frozen_rad(_UPPER_DEG),
    speed_max_rad_s=_frozen_rad(SPEED_MAX_DEG_S),
    speed_default_rad_s=_frozen_rad(_SPEED_DEFAULT_DEG_S),
    accel_max_rad_s2=_frozen_rad(ACCEL_MAX_DEG_S2),
)

HOME_RAD = np.array([0.0, 2.9, 1.3, 4.2, 1.4, 0.0])
"""The home configuration of Kinova's simulation (raw Kinova angles, rad); within JACO_LIMITS."""
HOME_RAD.setflags(write=False)

BOUNDED_JOINTS = np.isfinite(JACO_LIMITS.lower_rad) | np.isfinite(JACO_LIMITS.upper_rad)
"""Mask of the joints with position limits (joints 2 and 3); the others are continuous."""
BOUNDED_JOINTS.setflags(write=False)


def within_position_limits(q_rad: np.ndarray, limits: JointLimits = JACO_LIMITS) -> np.ndarray:
    """True where a configuration (..., 6) is inside the position limits (and finite)."""
    q = np.asarray(q_rad, dtype=float)
    return np.all(np.isfinite(q) & (q >= limits.lower_rad) & (q <= limits.upper_rad), axis=-1)


def arm_info(capabilities: frozenset[str] = frozenset(), serial: str = "", *, command_timeout_s: float) -> ArmInfo:
    """The JACO2 6-DOF's ArmInfo; a driver passes what its backend can do, the unit's serial number and its
    velocity-command timeout (required: the control loop relies on it)."""
    return ArmInfo(model=MODEL, dof=DOF, n_fingers=N_FINGERS, limits=JACO_LIMITS, home_rad=HOME_RAD.copy(),
                   capabilities=frozenset(capabilities), serial=serial, command_timeout_s=float(command_timeout_s))
