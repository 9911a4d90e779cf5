"""The JACO2 6-DOF (j2n6s300) classic Denavit-Hartenberg table, as data.

Source: Kinova's "JACO2 6 DOF advanced specification" DH section and kinova-ros `kinova_arm_kinematics.cpp`
(docs/reference.md, section 1). Convention (classic DH): the transform from frame i-1 to frame i is

    A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i),    theta_i = sign_i * q_i + offset_i,

where q_i is the raw Kinova joint angle in radians (the value the Kinova API reports in degrees, and the joint
value of the URDF generated in `drivers.jaco.urdf`). Frame 0 is the base frame (origin on the bottom plane of
the base, on its axis, +z up); frame 6 is the end effector (tool centre point between the fingertips, +z the
approach direction out of the hand).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Link lengths of the j2n6s300 (m), Kinova's names.
D1_M = 0.2755   # base to shoulder
D2_M = 0.4100   # upper arm
D3_M = 0.2073   # forearm (elbow to wrist centre)
D4_M = 0.0741   # first wrist segment
D5_M = 0.0741   # second wrist segment
D6_M = 0.1600   # wrist to the centre of the hand (end effector)
E2_M = 0.0098   # elbow lateral offset
WRIST_ANGLE_RAD = math.radians(30.0)  # "aa": half the 60-degree angle between consecutive wrist axes

_SA = math.sin(WRIST_ANGLE_RAD)
_S2A = math.sin(2.0 * WRIST_ANGLE_RAD)
_WRIST_D_RATIO = _SA / _S2A  # how far along each tilted wrist axis its segment length projects


@dataclass(frozen=True)
class DHTable:
    """A serial arm of revolute joints in classic DH form; arrays have one entry per joint."""

    a_m: np.ndarray
    d_m: np.ndarray
    alpha_rad: np.ndarray
    sign: np.ndarray        # theta = sign * q + offset
    offset_rad: np.ndarray

    @property
    def dof(self) -> int:
        return int(self.a_m.shape[0])

    def theta_rad(self, q_rad: np.ndarray) -> np.ndarray:
        """DH joint angles theta for raw joint angles q (any leading batch shape)."""
        return self.sign * np.asarray(q_rad, dtype=float) + self.offset_rad


def _frozen(values: list[float]) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


JACO2_6DOF = DHTable(
    a_m=_frozen([0.0, D2_M, 0.0, 0.0, 0.0, 0.0]),
    d_m=_frozen([
        D1_M,
        0.0,
        -E2_M,
        -(D3_M + _WRIST_D_RATIO * D4_M),
        -(_WRIST_D_RATIO * D4_M + _WRIST_D_RATIO * D5_M),
        -(_WRIST_D_RATIO * D5_M + D6_M),
    ]),
    alpha_rad=_frozen([math.pi / 2, math.pi, math.pi / 2, 2 * WRIST_ANGLE_RAD, 2 * WRIST_ANGLE_RAD, math.pi]),
    sign=_frozen([-1.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
    offset_rad=_frozen([0.0, -math.pi / 2, math.pi / 2, 0.0, -math.pi, math.pi / 2]),
)
"""The j2n6s300 model every part of wmra uses."""
