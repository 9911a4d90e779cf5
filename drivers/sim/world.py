"""The simulated room of the seed paper's two experiments: a table, a 0.5 l bottle with a straw, a cup, the user's
mouth, and where the arm is mounted.

World frame (metres): z up, origin on the floor below the middle of the table's near edge, the user sitting at
that edge facing +x (so the user's right is -y). The table top spans x 0..0.80, y -0.60..0.60 at 0.75 m, a
kitchen table's height. Two scenes place the arm as the paper did:

- "drinking": the arm stands on the table to the user's right (right-hand configuration, base at x 0.25,
  y -0.35), the bottle in front of it, the mouth 0.30 m above the marked spot near the user's edge.
- "pouring": the arm is on the wheelchair (the right armrest rail, base 0.62 m above the floor, just in front
  of the table edge), the bottle and the cup on the table.

Both rotate the base 90 degrees about z: the JACO's home pose reaches towards the base frame's -y, which then
points across the table (+x). Every pose the world reads or takes is `[x, y, z, qx, qy, qz, qw]`, in the arm's
base frame by default (the frame of `ArmState.ee_pose`, which planning uses), or in the world frame with
`frame="world"`. An object's frame is the centre of its bottom face, its z axis along its axis (so a bottle
standing on the table has z = the table height in the world frame).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

Pose = np.ndarray  # [x, y, z, qx, qy, qz, qw]
FRAMES = ("base", "world")
IDENTITY_QUAT = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Layout:
    """Dimensions (m, kg) and initial placements (world frame) of one scene. Defaults are the drinking scene."""

    table_height_m: float = 0.75
    table_size_x_m: float = 0.80
    table_size_y_m: float = 1.20
    table_thickness_m: float = 0.04
    # A 0.5 l PET bottle, full: 7 cm across, 22 cm tall, 0.4 kg.
    bottle_radius_m: float = 0.035
    bottle_height_m: float = 0.22
    bottle_mass_kg: float = 0.40
    # The straw stands in the bottle along its axis and sticks out above the cap.
    straw_radius_m: float = 0.003
    straw_above_bottle_m: float = 0.08
    cup_radius_m: float = 0.04
    cup_height_m: float = 0.10
    cup_mass_kg: float = 0.20
    mouth_above_table_m: float = 0.30
    friction: float = 0.9          # bottle, cup and table (lateral); the fingers' pads are set by the hand model
    # Placements in the world frame.
    base_pose_world: tuple[float, ...] = (0.25, -0.35, 0.75, 0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    bottle_xy_m: tuple[float, float] = (0.62, -0.15)
    cup_xy_m: tuple[float, float] = (0.45, 0.20)
    mouth_spot_xy_m: tuple[float, float] = (0.08, 0.0)

    @property
    def straw_tip_in_bottle(self) -> tuple[float, float, float]:
        return (0.0, 0.0, self.bottle_height_m + self.straw_above_bottle_m)


SCENES: dict[str, Layout] = {
    "drinking": Layout(),
    "pouring": Layout(
        base_pose_world=(-0.12, -0.38, 0.62, 0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)),
        bottle_xy_m=(0.30, -0.25),
        cup_xy_m=(0.35, 0.02),
    ),
}


def scene_layout(scene: str, base_pose_world: Any = None) -> Layout:
    """The named scene, with the arm's base moved to `base_pose_world` ([x,y,z] or [x,y,z,qx,qy,qz,qw]) if given."""
    if scene not in SCENES:
        raise ValueError(f"sim scene {scene!r} is unknown; known: {', '.join(SCENES)}")
    layout = SCENES[scene]
    if base_pose_world is None or len(base_pose_world) == 0:
        return layout
    pose = np.asarray(base_pose_world, dtype=float).ravel()
    if pose.shape not in ((3,), (7,)) or not np.all(np.isfinite(pose)):
        raise ValueError(f"sim base_pose must be [x, y, z] or [x, y, z, qx, qy, qz, qw] finite numbers, got "
                         f"{list(base_pose_world)!r}")
    if pose.shape == (3,):
        pose = np.concatenate([pose, layout.base_pose_world[3:]])
    norm = np.linalg.norm(pose[3:])
    if not 0.9 < norm < 1.1:
        raise ValueError(f"sim base_pose quaternion {pose[3:].tolist()} is not a unit quaternion (norm {norm:.3f})")
    pose[3:] /= norm
    return replace(layout, base_pose_world=tuple(float(v) for v in pose))


@dataclass(frozen=True)
class CameraImage:
    """One rendered view: `rgb` (H, W, 3) uint8, `depth_m` (H, W) metres along the view axis, `body_ids` (H, W)
    the pybullet body seen at each pixel (-1 for none), and the camera that took it (world frame)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    body_ids: np.ndarray
    eye_world: np.ndarray
    target_world: np.ndarray
    fov_deg: float


@dataclass
class _Body:
    body_id: int
    movable: bool
    height_m: float = 0.0
    # pybullet places a body by its centre of mass; this is the object frame's pose in that centre-of-mass frame.
    frame_in_com: tuple[float, ...] = (0.0, 0.0, 0.0, *IDENTITY_QUAT)


def _quat_multiply(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a * b of scalar-last quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _quat_rotate(q, v) -> np.ndarray:
    """v rotated by the unit quaternion q: v + w t + u x t with t = 2 u x v, u = (qx, qy, qz) (written out: numpy's
    cross product of two 3-vectors costs 30 times more)."""
    qx, qy, qz, qw = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    tx, ty, tz = 2.0 * (qy * vz - qz * vy), 2.0 * (qz * vx - qx * vz), 2.0 * (qx * vy - qy * vx)
    return np.array([vx + qw * tx + (qy * tz - qz * ty), vy + qw * ty + (qz * tx - qx * tz),
                     vz + qw * tz + (qx * ty - qy * tx)])


def _compose(a: Pose, b: Pose) -> Pose:
    """a * b of poses [x, y, z, qx, qy, qz, qw], in float64 (pybullet's own transform helpers are float32; these
    run on every state read, where scipy's Rotation costs 50 us a call)."""
    return np.array([*(_quat_rotate(a[3:], b[:3]) + a[:3]), *_quat_multiply(a[3:], b[3:])])


def _invert(a: Pose) -> Pose:
    conjugate = (-a[3], -a[4], -a[5], a[6])
    return np.array([*(-_quat_rotate(conjugate, a[:3])), *conjugate])


def _as_pose(pose: Any, what: str) -> Pose:
    arr = np.asarray(pose, dtype=float).ravel()
    if arr.shape != (7,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: a pose is 7 finite numbers [x, y, z, qx, qy, qz, qw], got {pose!r}")
    norm = np.linalg.norm(arr[3:])
    if not 0.9 < norm < 1.1:
        raise ValueError(f"{what}: quaternion {arr[3:].tolist()} is not a unit quaternion (norm {norm:.3f})")
    arr[3:] /= norm
    return arr


class World:
    """The bodies around the arm, built into a pybullet client. The driver creates it; callers use it through
    `driver.world`. Every method takes the driver's lock (pybullet is not thread-safe) and first lets the
    driver's clock catch up (`sync`), so a read in real-time mode sees the present."""

    def __init__(self, client, layout: Layout, lock: threading.RLock | None = None,
                 sync: Callable[[], None] | None = None) -> None:
        self._p = client
        self.layout = layout
        self._lock = lock or threading.RLock()
        self._sync = sync or (lambda: None)
        self._bodies: dict[str, _Body] = {}
        self._mouth_world = np.zeros(3)
        self._mouth_marker = -1
        self._spot_marker = -1
        # Called with an object's name before it is teleported (the grasp lets go of it).
        self.before_teleport: Callable[[str], None] = lambda name: None
        self.base_pose_world = np.array(layout.base_pose_world, dtype=float)
        self._world_pose_base = _invert(self.base_pose_world)   # the world seen from the base
        self._build()

    # -- construction ------------------------------------------------------------------------------------------
    def _build(self) -> None:
        p, lay = self._p, self.layout
        floor = p.createCollisionShape(p.GEOM_PLANE)
        self._bodies["floor"] = _Body(p.createMultiBody(0, floor), movable=False)
        half = [lay.table_size_x_m / 2, lay.table_size_y_m / 2, lay.table_thickness_m / 2]
        table = p.createMultiBody(
            0, p.createCollisionShape(p.GEOM_BOX, halfExtents=half),
            p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.62, 0.45, 0.30, 1]),
            basePosition=[lay.table_size_x_m / 2, 0.0, lay.table_height_m - lay.table_thickness_m / 2])
        self._bodies["table"] = _Body(table, movable=False)

        h, r = lay.bottle_height_m, lay.bottle_radius_m
        straw_len = h - 0.02 + lay.straw_above_bottle_m  # from 2 cm above the bottom to the tip
        straw_mid = lay.straw_tip_in_bottle[2] - straw_len / 2
        bottle_visual = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_CYLINDER, p.GEOM_CYLINDER],
            radii=[r, lay.straw_radius_m], lengths=[h, straw_len],
            visualFramePositions=[[0, 0, h / 2], [0, 0, straw_mid]],
            rgbaColors=[[0.55, 0.75, 0.95, 0.8], [0.95, 0.25, 0.25, 1]])
        bottle = p.createMultiBody(
            lay.bottle_mass_kg,
            p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, collisionFramePosition=[0, 0, h / 2]),
            bottle_visual, basePosition=[*lay.bottle_xy_m, lay.table_height_m],
            baseInertialFramePosition=[0, 0, h / 2])
        self._bodies["bottle"] = _Body(bottle, movable=True, height_m=h, frame_in_com=(0, 0, -h / 2, *IDENTITY_QUAT))

        ch, cr = lay.cup_height_m, lay.cup_radius_m
        cup = p.createMultiBody(
            lay.cup_mass_kg,
            p.createCollisionShape(p.GEOM_CYLINDER, radius=cr, height=ch, collisionFramePosition=[0, 0, ch / 2]),
            p.createVisualShape(p.GEOM_CYLINDER, radius=cr, length=ch, visualFramePosition=[0, 0, ch / 2],
                                rgbaColor=[0.95, 0.95, 0.85, 1]),
            basePosition=[*lay.cup_xy_m, lay.table_height_m], baseInertialFramePosition=[0, 0, ch / 2])
        self._bodies["cup"] = _Body(cup, movable=True, height_m=ch, frame_in_com=(0, 0, -ch / 2, *IDENTITY_QUAT))

        for name in ("table", "bottle", "cup"):
            p.changeDynamics(self._bodies[name].body_id, -1, lateralFriction=lay.friction,
                             spinningFriction=0.002, rollingFriction=0.0005)
        for name in ("bottle", "cup"):
            # Sleeping bodies ignore a gripper that starts touching them; keep them awake.
            p.changeDynamics(self._bodies[name].body_id, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING)

        self._mouth_marker = p.createMultiBody(
            0, -1, p.createVisualShape(p.GEOM_SPHERE, radius=0.015, rgbaColor=[0.9, 0.3, 0.5, 1]))
        self._spot_marker = p.createMultiBody(
            0, -1, p.createVisualShape(p.GEOM_CYLINDER, radius=0.03, length=0.002, rgbaColor=[0.1, 0.1, 0.1, 1]))
        self._place_mouth(np.array([*lay.mouth_spot_xy_m, lay.table_height_m + lay.mouth_above_table_m]))

    def _place_mouth(self, mouth_world: np.ndarray) -> None:
        self._mouth_world = mouth_world.astype(float)
        self._p.resetBasePositionAndOrientation(self._mouth_marker, self._mouth_world.tolist(), IDENTITY_QUAT)
        spot = [self._mouth_world[0], self._mouth_world[1], self.layout.table_height_m + 0.001]
        self._p.resetBasePositionAndOrientation(self._spot_marker, spot, IDENTITY_QUAT)

    # -- frames ------------------------------------------------------------------------------------------------
    def _check_frame(self, frame: str) -> None:
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")

    def to_world(self, pose: Pose, frame: str = "base") -> Pose:
        self._check_frame(frame)
        pose = np.asarray(pose, dtype=float)
        return pose.copy() if frame == "world" else _compose(self.base_pose_world, pose)

    def from_world(self, pose_world: Pose, frame: str = "base") -> Pose:
        self._check_frame(frame)
        pose_world = np.asarray(pose_world, dtype=float)
        if frame == "world":
            return pose_world.copy()
        return _compose(self._world_pose_base, pose_world)

    def _point_to(self, point_world: np.ndarray, frame: str) -> np.ndarray:
        return self.from_world(np.array([*point_world, *IDENTITY_QUAT]), frame)[:3]

    def _point_from(self, point: np.ndarray, frame: str) -> np.ndarray:
        return self.to_world(np.array([*point, *IDENTITY_QUAT]), frame)[:3]

    # -- objects -----------------------------------------------------------------------------------------------
    def object_names(self) -> tuple[str, ...]:
        """The objects a task can move (and `set_object_pose` can place)."""
        return tuple(n for n, b in self._bodies.items() if b.movable)

    def body_id(self, name: str) -> int:
        """The pybullet body of an object (for the grasp and for tests that read contacts)."""
        if name not in self._bodies:
            raise ValueError(f"no object {name!r} in the sim world; objects: {', '.join(self._bodies)}")
        return self._bodies[name].body_id

    def object_pose(self, name: str, frame: str = "base") -> Pose:
        """`[x, y, z, qx, qy, qz, qw]` of the object's frame (centre of its bottom face)."""
        body = self.body_id(name)
        with self._lock:
            self._sync()
            pos, orn = self._p.getBasePositionAndOrientation(body)
        frame_world = _compose(np.array([*pos, *orn]), np.array(self._bodies[name].frame_in_com))
        return self.from_world(frame_world, frame)

    def set_object_pose(self, name: str, pose: Any, frame: str = "base") -> None:
        """Place an object (at rest). A grasp on it is released first."""
        if name not in self._bodies or not self._bodies[name].movable:
            raise ValueError(f"cannot place {name!r}: movable objects are {', '.join(self.object_names())}")
        pose_world = self.to_world(_as_pose(pose, f"set_object_pose({name!r})"), frame)
        with self._lock:
            self._sync()
            self.before_teleport(name)
            body = self._bodies[name]
            com_world = _compose(pose_world, _invert(np.array(body.frame_in_com)))
            self._p.resetBasePositionAndOrientation(body.body_id, com_world[:3].tolist(), com_world[3:].tolist())
            self._p.resetBaseVelocity(body.body_id, [0, 0, 0], [0, 0, 0])

    def place_on_table(self, name: str, x_m: float, y_m: float, frame: str = "world") -> None:
        """Stand an object upright on the table top at (x, y) (world frame by default; in the base frame the
        point is taken on the table plane)."""
        point = self._point_from(np.array([x_m, y_m, 0.0]), frame) if frame == "base" else np.array([x_m, y_m])
        self.set_object_pose(name, [point[0], point[1], self.layout.table_height_m, *IDENTITY_QUAT], "world")

    # -- the user and the bottle's features ---------------------------------------------------------------------
    def mouth_position(self, frame: str = "base") -> np.ndarray:
        """The user's mouth, a point (by default 0.30 m above the marked table spot)."""
        return self._point_to(self._mouth_world, frame)

    def mouth_spot_position(self, frame: str = "base") -> np.ndarray:
        """The marked spot on the table straight below the mouth."""
        return self._point_to(np.array([*self._mouth_world[:2], self.layout.table_height_m]), frame)

    def set_mouth_position(self, position: Any, frame: str = "base") -> None:
        """Move the mouth (the user leaned or moved); the table mark follows below it."""
        arr = np.asarray(position, dtype=float).ravel()
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"set_mouth_position: a position is 3 finite numbers [x, y, z], got {position!r}")
        with self._lock:
            self._place_mouth(self._point_from(arr, frame))

    def straw_tip_position(self, frame: str = "base") -> np.ndarray:
        """Where the straw ends above the bottle (it moves with the bottle)."""
        bottle = self.object_pose("bottle", "world")
        tip = _compose(bottle, np.array([*self.layout.straw_tip_in_bottle, *IDENTITY_QUAT]))
        return self._point_to(tip[:3], frame)

    def bottle_tilt_rad(self) -> float:
        """Angle between the bottle's axis and the vertical: 0 standing, pi/2 lying, pi upside down."""
        return object_tilt_rad(self.object_pose("bottle", "world"))

    def object_on_table(self, name: str, tolerance_m: float = 0.01) -> bool:
        """Standing upright on the table top (bottom face within `tolerance_m` of it, tilt under 0.1 rad)."""
        pose = self.object_pose(name, "world")
        lay = self.layout
        on_top = (0.0 <= pose[0] <= lay.table_size_x_m and abs(pose[1]) <= lay.table_size_y_m / 2
                  and abs(pose[2] - lay.table_height_m) <= tolerance_m)
        return bool(on_top and object_tilt_rad(pose) < 0.1)

    # -- camera ------------------------------------------------------------------------------------------------
    def camera_image(self, width: int = 320, height: int = 240, eye: Any = None, target: Any = None,
                     fov_deg: float = 60.0, frame: str = "world") -> CameraImage:
        """Render a view with pybullet's software renderer (no display needed). By default the camera looks from
        just behind and above the user's mouth at the table. `eye` and `target` are points in `frame`."""
        if not (8 <= width <= 2048 and 8 <= height <= 2048):
            raise ValueError(f"camera image size {width}x{height} is outside 8..2048 pixels")
        eye_w = (self._mouth_world + np.array([-0.25, 0.0, 0.25]) if eye is None
                 else self._point_from(np.asarray(eye, dtype=float), frame))
        target_w = (np.array([self.layout.table_size_x_m / 2, 0.0, self.layout.table_height_m]) if target is None
                    else self._point_from(np.asarray(target, dtype=float), frame))
        near, far = 0.02, 5.0
        p = self._p
        view = p.computeViewMatrix(eye_w.tolist(), target_w.tolist(), [0, 0, 1])
        proj = p.computeProjectionMatrixFOV(fov_deg, width / height, near, far)
        with self._lock:
            self._sync()
            _, _, rgba, depth, seg = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        depth = np.asarray(depth, dtype=np.float32).reshape(height, width)
        depth_m = far * near / (far - (far - near) * depth)  # OpenGL depth buffer -> metres
        seg = np.asarray(seg, dtype=np.int32).reshape(height, width)
        body_ids = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        return CameraImage(rgba[..., :3].copy(), depth_m, body_ids, eye_w, target_w, fov_deg)


def object_tilt_rad(pose: Pose) -> float:
    """Angle between a pose's z axis and the world's (quaternion x y z w): acos of R[2, 2] = 1 - 2 (qx^2 + qy^2)."""
    qx, qy = float(pose[3]), float(pose[4])
    qn = float(np.dot(pose[3:], pose[3:]))
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy) / qn
    return math.acos(max(-1.0, min(1.0, cos_tilt)))
