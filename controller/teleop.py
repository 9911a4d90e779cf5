"""Teleoperation: a Cartesian twist from a joystick to joint velocities, and the Kinova joystick modes.

The service receives twists (`cmd/joystick`: linear and angular velocity in the base frame, finger rate); the
joystick modes are the client's mapping from a few axes to that twist, as on the Kinova joystick: in
`translation` the stick moves the hand along x, y, z; in `wrist` it turns the hand about the same axes; in
`fingers` one axis opens and closes the hand. Users switch modes often (Herlant et al., HRI 2016, report about
17% of task time), so switching is one key and the mode is always shown.
"""

from __future__ import annotations

import enum

import numpy as np


SINGULAR_REGION = 0.05
"""Smallest singular value of the Jacobian below which damping sets in (Chiaverini's singular region)."""


def joint_velocity_from_twist(jacobian: np.ndarray, linear_m_s: np.ndarray, angular_rad_s: np.ndarray,
                              damping: float, singular_region: float = SINGULAR_REGION) -> np.ndarray:
    """dq = J^T (J J^T + lambda^2 I)^-1 [v; w]: damped least squares (Wampler 1986; Nakamura and Hanafusa 1986)
    with the damping that varies with the smallest singular value s of J (Chiaverini, Siciliano and Egeland 1994):
    lambda^2 = damping^2 (1 - (s / singular_region)^2) inside the singular region, 0 outside it. So the twist is
    followed exactly away from singular configurations and the joint speeds stay bounded near them.
    `jacobian` is the 6 x n geometric Jacobian (linear rows first) in the base frame."""
    twist = np.concatenate([np.asarray(linear_m_s, float), np.asarray(angular_rad_s, float)])
    smallest = float(np.linalg.svd(jacobian, compute_uv=False)[-1])
    lam2 = damping ** 2 * (1.0 - (smallest / singular_region) ** 2) if smallest < singular_region else 0.0
    jjt = jacobian @ jacobian.T
    return jacobian.T @ np.linalg.solve(jjt + lam2 * np.eye(jjt.shape[0]), twist)


class JoystickMode(str, enum.Enum):
    TRANSLATION = "translation"
    WRIST = "wrist"
    FINGERS = "fingers"


MODE_ORDER = (JoystickMode.TRANSLATION, JoystickMode.WRIST, JoystickMode.FINGERS)


def next_mode(mode: JoystickMode) -> JoystickMode:
    return MODE_ORDER[(MODE_ORDER.index(mode) + 1) % len(MODE_ORDER)]


def twist_from_axes(mode: JoystickMode, axes: np.ndarray, linear_speed_m_s: float, angular_speed_rad_s: float,
                    finger_rate_1_s: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(linear, angular, fingers) for three axes in -1..1 in the given mode. In `fingers` mode the first axis
    closes (+) or opens (-) the hand."""
    a = np.clip(np.asarray(axes, dtype=float), -1.0, 1.0)
    zero = np.zeros(3)
    if mode is JoystickMode.TRANSLATION:
        return a * linear_speed_m_s, zero, 0.0
    if mode is JoystickMode.WRIST:
        return zero, a * angular_speed_rad_s, 0.0
    return zero, zero, float(a[0]) * finger_rate_1_s
