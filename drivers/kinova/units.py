"""Kinova's units <-> the SI units of `drivers.base`. The only place these conventions live.

- Joint angles: the Kinova API reports degrees (0..360 for the limited joints; continuous joints may report any
  angle, several turns included). The project's URDF is built so that its joint value is the raw Kinova angle in
  radians (docs/reference.md, section 1), so the conversion is a plain scaling with no offset and no wrapping:
  wrapping a continuous joint would make the arm unwind a turn to reach a target it is already at.
- Joint velocity: commands are deg/s; the firmware's velocity report is half the true value (docs/reference.md,
  section 3; kinova-ros doubles it), so a reading is doubled here.
- Fingers: 0 (open) .. about 6800 (closed) firmware counts on JACO2, varying per unit; exposed as 0..1 with the
  closed count configurable (`[kinova] finger_closed_units`).
"""

from __future__ import annotations

import numpy as np

FINGER_CLOSED_UNITS = 6800.0        # JACO2 typical; configurable because it varies per unit
VELOCITY_REPORT_SCALE = 2.0         # true velocity = 2 x the reported value


def kinova_deg_to_rad(deg: np.ndarray) -> np.ndarray:
    return np.radians(np.asarray(deg, dtype=float))


def rad_to_kinova_deg(rad: np.ndarray) -> np.ndarray:
    return np.degrees(np.asarray(rad, dtype=float))


def reported_velocity_to_rad_s(reported_deg_s: np.ndarray) -> np.ndarray:
    """The firmware's angular velocity report (deg/s, half value) as the true joint velocity in rad/s."""
    return np.radians(np.asarray(reported_deg_s, dtype=float) * VELOCITY_REPORT_SCALE)


def rad_s_to_command_deg_s(rad_s: np.ndarray) -> np.ndarray:
    """A joint velocity in rad/s as the deg/s an angular-velocity trajectory point carries (not halved)."""
    return np.degrees(np.asarray(rad_s, dtype=float))


def finger_units_to_fraction(units: np.ndarray, closed_units: float = FINGER_CLOSED_UNITS) -> np.ndarray:
    """Firmware finger counts as 0 (open) .. 1 (closed); readings past either end are clipped."""
    return np.clip(np.asarray(units, dtype=float) / closed_units, 0.0, 1.0)


def fraction_to_finger_units(fraction: np.ndarray, closed_units: float = FINGER_CLOSED_UNITS) -> np.ndarray:
    return np.clip(np.asarray(fraction, dtype=float), 0.0, 1.0) * closed_units
