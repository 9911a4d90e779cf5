"""The URDF of the JACO2 6-DOF with a 3-finger hand, generated from the DH model (`drivers.jaco.dh`).

Why generated: Kinova's published URDF origins differ from the DH table by about 0.07 mm; generating the URDF
from the one DH model makes IK, the simulator and the planner share exactly one geometry. Joint i's origin is
DH link (i-1)'s constant part times Rz(offset_i), its axis is (0, 0, sign_i); so the URDF joint value is the raw
Kinova angle in radians and the URDF link frames are `kinematics.link_frames(q)` (the joint frames).

Every link has an <inertial> (masses from Kinova's specification, a solid cylinder's inertia), and a cylinder or
box for visual and collision. The hand (the constants `HAND_*` and `FINGER_*`, in the end-effector frame: z is
the approach direction, the origin the tool centre point between the fingertips) is three single-joint fingers
spaced 120 degrees around the hand axis, splayed open at joint value 0 and closing as the value grows; sized so
that the closed fingers enclose a bottle about 7 cm across.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.jaco.dh import D1_M, JACO2_6DOF
from drivers.jaco.kinematics import DOF, link_frames, link_offsets
from drivers.jaco.limits import JACO_LIMITS, MODEL

ROBOT_NAME = MODEL
BASE_LINK_NAME = f"{MODEL}_link_base"
ARM_LINK_NAMES = tuple(f"{MODEL}_link_{i}" for i in range(1, DOF + 1))
ARM_JOINT_NAMES = tuple(f"{MODEL}_joint_{i}" for i in range(1, DOF + 1))
EE_LINK_NAME = f"{MODEL}_end_effector"
EE_JOINT_NAME = f"{MODEL}_joint_end_effector"
FINGER_LINK_NAMES = tuple(f"{MODEL}_link_finger_{i}" for i in range(1, 4))
FINGER_JOINT_NAMES = tuple(f"{MODEL}_joint_finger_{i}" for i in range(1, 4))

# Masses (kg), Kinova's specification (docs/reference.md, section 1).
BASE_MASS_KG = 0.468
ARM_LINK_MASSES_KG = (0.748, 0.99, 0.676, 0.426, 0.426, 0.99)  # shoulder, arm, forearm, wrist 1, wrist 2, hand
FINGER_MASS_KG = 0.02          # two phalanges of 0.01 kg, modelled as one rigid finger
EE_MASS_KG = 1e-4              # the end-effector frame is massless in reality; pybullet wants some inertia

# Body shapes of the arm (m): cylinders between points of the DH chain.
BASE_HEIGHT_M = 0.15675        # the base housing, from the mounting plane to the first actuator
BASE_RADIUS_M = 0.045
SHOULDER_RADIUS_M = 0.045
ARM_RADIUS_M = 0.04
FOREARM_RADIUS_M = 0.035
WRIST_RADIUS_M = 0.035
WRIST2_LENGTH_M = 0.05         # of joint 6's axis, from the wrist centre, carried by link 5 (the rest: the hand)

# The hand, in the end-effector frame (z along the approach direction, origin at the tool centre point).
HAND_RADIUS_M = 0.045
FINGER_COUNT = 3
FINGER_AZIMUTHS_RAD = (0.0, 2.0 * math.pi / 3.0, -2.0 * math.pi / 3.0)  # around the hand axis, from EE +x
FINGER_BASE_RADIUS_M = 0.040   # distance of each proximal joint from the hand axis
FINGER_BASE_Z_M = -0.090       # the proximal joints' plane, behind the tool centre point (= palm end)
FINGER_LENGTH_M = 0.090        # the fingertips reach the tool centre point's plane when the fingers are parallel
FINGER_WIDTH_M = 0.022         # tangential
FINGER_THICKNESS_M = 0.012     # radial; parallel fingers' inner faces lie 0.034 m from the axis: a 7 cm bottle
FINGER_OPEN_SPLAY_RAD = 0.35   # at joint value 0 each finger leans this far outwards (15 cm between tips)
FINGER_CLOSED_RAD = 1.2        # upper limit of the finger joints (fully closed, empty hand)
FINGER_SPEED_MAX_RAD_S = 1.0
FINGER_EFFORT_MAX_NM = 2.0
ARM_EFFORT_MAX_NM = (40.0, 80.0, 40.0, 20.0, 20.0, 20.0)  # JACO2 actuators: large 40 N m peak, small 20 N m

ARM_COLOR_RGBA = (0.25, 0.25, 0.28, 1.0)
FINGER_COLOR_RGBA = (0.55, 0.55, 0.58, 1.0)


@dataclass(frozen=True)
class _Cylinder:
    """A solid cylinder in a link frame: centre, orientation (its axis is local z) and size."""

    center_m: np.ndarray
    rpy_rad: np.ndarray
    radius_m: float
    length_m: float

    def inertia_diagonal(self, mass_kg: float) -> tuple[float, float, float]:
        across = mass_kg * (3.0 * self.radius_m ** 2 + self.length_m ** 2) / 12.0
        return across, across, 0.5 * mass_kg * self.radius_m ** 2


def _rpy_of(rotation: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll). At pitch = +-pi/2 (several of the JACO's joint
    origins) roll and yaw turn about the same axis: roll is set to 0 and yaw carries the whole turn."""
    r = np.asarray(rotation, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if math.hypot(r[0, 0], r[1, 0]) > 1e-9:
        return np.array([math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])])
    return np.array([0.0, pitch, math.atan2(-r[0, 1], r[1, 1])])


def _cylinder_between(start_m: np.ndarray, end_m: np.ndarray, radius_m: float) -> _Cylinder:
    axis = end_m - start_m
    length = float(np.linalg.norm(axis))
    rotation, _ = Rotation.align_vectors([axis / length], [[0.0, 0.0, 1.0]])
    return _Cylinder(0.5 * (start_m + end_m), _rpy_of(rotation.as_matrix()), radius_m, length)


def _local(frame: np.ndarray, point_m: np.ndarray) -> np.ndarray:
    """Coordinates in `frame` (4x4, base from frame) of a point given in base coordinates."""
    return frame[:3, :3].T @ (np.asarray(point_m) - frame[:3, 3])


def _arm_bodies() -> list[_Cylinder]:
    """One cylinder per arm link, in its own link frame. Each joins points that are fixed in that link (points on
    the link's own axis or on the next joint's axis), computed at q = 0 and expressed locally."""
    frames = link_frames(np.zeros(DOF))          # joint frames 1..6, then the end effector
    origin = [frames[i, :3, 3] for i in range(DOF + 1)]
    ee = frames[DOF]
    ee_axis = ee[:3, 2]
    wrist2_end = origin[5] + WRIST2_LENGTH_M * ee_axis
    hand_end = ee[:3, 3] + FINGER_BASE_Z_M * ee_axis
    ends_world = [
        (np.array([0.0, 0.0, BASE_HEIGHT_M]), np.array([0.0, 0.0, D1_M]), SHOULDER_RADIUS_M),  # link 1
        (origin[1], origin[2], ARM_RADIUS_M),          # link 2: the upper arm, shoulder to elbow
        (origin[3], origin[4], FOREARM_RADIUS_M),      # link 3: the forearm, along joint 4's axis
        (origin[4], origin[5], WRIST_RADIUS_M),        # link 4: along joint 5's axis
        (origin[5], wrist2_end, WRIST_RADIUS_M),       # link 5: the start of joint 6's axis
        (wrist2_end, hand_end, HAND_RADIUS_M),         # link 6: the hand, up to the fingers' joints
    ]
    return [_cylinder_between(_local(frames[i], a), _local(frames[i], b), r)
            for i, (a, b, r) in enumerate(ends_world)]


def _fmt(values) -> str:
    # Round-off below 1e-15 m or rad is written as 0 so the file reads cleanly; it changes nothing measurable.
    return " ".join(repr(0.0 if abs(float(v)) < 1e-15 else float(v)) for v in values)


def _inertial(mass_kg: float, center_m, rpy_rad, inertia: tuple[float, float, float]) -> str:
    ixx, iyy, izz = inertia
    return (f'    <inertial>\n      <origin xyz="{_fmt(center_m)}" rpy="{_fmt(rpy_rad)}"/>\n'
            f'      <mass value="{mass_kg!r}"/>\n'
            f'      <inertia ixx="{ixx!r}" ixy="0" ixz="0" iyy="{iyy!r}" iyz="0" izz="{izz!r}"/>\n'
            f'    </inertial>\n')


def _shape(kind: str, center_m, rpy_rad, geometry: str, material: str | None) -> str:
    material_xml = f'      <material name="{material}"/>\n' if material else ""
    return (f'    <{kind}>\n      <origin xyz="{_fmt(center_m)}" rpy="{_fmt(rpy_rad)}"/>\n'
            f'      <geometry>{geometry}</geometry>\n{material_xml}    </{kind}>\n')


def _cylinder_link(name: str, body: _Cylinder, mass_kg: float, material: str) -> str:
    geometry = f'<cylinder radius="{body.radius_m!r}" length="{body.length_m!r}"/>'
    return (f'  <link name={quoteattr(name)}>\n'
            + _inertial(mass_kg, body.center_m, body.rpy_rad, body.inertia_diagonal(mass_kg))
            + _shape("visual", body.center_m, body.rpy_rad, geometry, material)
            + _shape("collision", body.center_m, body.rpy_rad, geometry, None)
            + "  </link>\n")


def _finger_link(name: str) -> str:
    """A finger: a box from its joint along local +z; its joint turns about local -y (see `_finger_joints`)."""
    center = (0.0, 0.0, 0.5 * FINGER_LENGTH_M)
    size = (FINGER_THICKNESS_M, FINGER_WIDTH_M, FINGER_LENGTH_M)
    t, w, h = size
    m = FINGER_MASS_KG
    inertia = (m * (w * w + h * h) / 12.0, m * (t * t + h * h) / 12.0, m * (t * t + w * w) / 12.0)
    geometry = f'<box size="{_fmt(size)}"/>'
    return (f'  <link name={quoteattr(name)}>\n' + _inertial(m, center, (0, 0, 0), inertia)
            + _shape("visual", center, (0, 0, 0), geometry, "finger")
            + _shape("collision", center, (0, 0, 0), geometry, None) + "  </link>\n")


def _joint(name: str, kind: str, parent: str, child: str, transform: np.ndarray, axis=None, limit: str = "") -> str:
    axis_xml = f'    <axis xyz="{_fmt(axis)}"/>\n' if axis is not None else ""
    return (f'  <joint name={quoteattr(name)} type="{kind}">\n'
            f'    <parent link={quoteattr(parent)}/>\n    <child link={quoteattr(child)}/>\n'
            f'    <origin xyz="{_fmt(transform[:3, 3])}" rpy="{_fmt(_rpy_of(transform[:3, :3]))}"/>\n'
            + axis_xml + (f"    {limit}\n" if limit else "") + "  </joint>\n")


def _finger_joint_origins() -> list[np.ndarray]:
    """Each finger's joint frame in the end-effector frame: at the finger's base on the hand, its x pointing
    radially out, z along the finger when open (leaning out by the splay angle). Turning about -y closes it."""
    origins = []
    for azimuth in FINGER_AZIMUTHS_RAD:
        transform = np.eye(4)
        transform[:3, :3] = Rotation.from_euler("ZY", [azimuth, FINGER_OPEN_SPLAY_RAD]).as_matrix()
        transform[:3, 3] = (FINGER_BASE_RADIUS_M * math.cos(azimuth), FINGER_BASE_RADIUS_M * math.sin(azimuth),
                            FINGER_BASE_Z_M)
        origins.append(transform)
    return origins


def urdf_text() -> str:
    """The complete URDF document (a string)."""
    offsets = link_offsets()
    theta_offset = JACO2_6DOF.offset_rad
    bodies = _arm_bodies()
    parts = [f'<?xml version="1.0"?>\n<!-- Generated by drivers/jaco/urdf.py from the DH model; do not edit. -->\n'
             f'<robot name="{ROBOT_NAME}">\n'
             f'  <material name="arm"><color rgba="{_fmt(ARM_COLOR_RGBA)}"/></material>\n'
             f'  <material name="finger"><color rgba="{_fmt(FINGER_COLOR_RGBA)}"/></material>\n']
    base_body = _cylinder_between(np.zeros(3), np.array([0.0, 0.0, BASE_HEIGHT_M]), BASE_RADIUS_M)
    parts.append(_cylinder_link(BASE_LINK_NAME, base_body, BASE_MASS_KG, "arm"))
    parent = BASE_LINK_NAME
    previous_offset = np.eye(4)
    for i in range(DOF):
        rz_offset = np.eye(4)
        c, s = math.cos(theta_offset[i]), math.sin(theta_offset[i])
        rz_offset[:2, :2] = [[c, -s], [s, c]]
        lower, upper = JACO_LIMITS.lower_rad[i], JACO_LIMITS.upper_rad[i]
        speed = JACO_LIMITS.speed_max_rad_s[i]
        if np.isfinite(lower) and np.isfinite(upper):
            kind = "revolute"
            limit = (f'<limit lower="{float(lower)!r}" upper="{float(upper)!r}" '
                     f'effort="{ARM_EFFORT_MAX_NM[i]!r}" velocity="{float(speed)!r}"/>')
        else:
            kind = "continuous"
            limit = f'<limit effort="{ARM_EFFORT_MAX_NM[i]!r}" velocity="{float(speed)!r}"/>'
        parts.append(_cylinder_link(ARM_LINK_NAMES[i], bodies[i], ARM_LINK_MASSES_KG[i], "arm"))
        parts.append(_joint(ARM_JOINT_NAMES[i], kind, parent, ARM_LINK_NAMES[i], previous_offset @ rz_offset,
                            axis=(0.0, 0.0, JACO2_6DOF.sign[i]), limit=limit))
        parent = ARM_LINK_NAMES[i]
        previous_offset = offsets[i]
    tiny = EE_MASS_KG * 1e-4
    parts.append(f'  <link name={quoteattr(EE_LINK_NAME)}>\n'
                 + _inertial(EE_MASS_KG, (0, 0, 0), (0, 0, 0), (tiny, tiny, tiny)) + "  </link>\n")
    parts.append(_joint(EE_JOINT_NAME, "fixed", parent, EE_LINK_NAME, previous_offset))
    # Fingers hang on the hand (link 6); their origins are given in the end-effector frame.
    hand_from_ee = offsets[DOF - 1]
    finger_limit = (f'<limit lower="0.0" upper="{FINGER_CLOSED_RAD!r}" effort="{FINGER_EFFORT_MAX_NM!r}" '
                    f'velocity="{FINGER_SPEED_MAX_RAD_S!r}"/>')
    for link_name, joint_name, ee_from_finger in zip(FINGER_LINK_NAMES, FINGER_JOINT_NAMES,
                                                      _finger_joint_origins()):
        parts.append(_finger_link(link_name))
        parts.append(_joint(joint_name, "revolute", ARM_LINK_NAMES[-1], link_name, hand_from_ee @ ee_from_finger,
                            axis=(0.0, -1.0, 0.0), limit=finger_limit))
    parts.append("</robot>\n")
    return "".join(parts)


def write_urdf(path: str | Path) -> Path:
    """Write the URDF to `path` (pybullet loads from a file); returns the path."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(urdf_text(), encoding="utf-8")
    return target
