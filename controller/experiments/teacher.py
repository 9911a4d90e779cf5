"""The seed paper's demonstration interface, simulated ("Task demonstrations": the teacher gathers a few key points
of the trajectory, the arm follows them and the interface exports the motion).

A teacher gives, per phase, a few key points of the hand (pose and fingers), as `wmra keypoints` takes them: the
phase's name as each point's label, a speed as a fraction of the safety profile, a hold where the arm waits. Like a
person placing them with a joystick, never exactly the same twice:
- key points are scattered: via points (the approach, the lift, the carry) by `VIA_SCATTER_M` in each axis; the
  points where the task needs precision by less, and only along the free directions: the grasp height along the
  bottle (+-2 cm), the straw at the mouth and the opening over the cup (<= 1 cm), the tilts (+-4 and +-8 deg);
- every phase runs at its own speed, `SPEED_RANGE` of the safety profile (its limits, since the real arm could make
  no faster demonstration), the last centimetres onto the bottle and the table at `CONTACT_SPEED` of that;
- the arm stops at the end of every phase and passes the via points inside one;
- the teacher pauses now and then between phases, holds the straw at the mouth while the user drinks, holds the
  pour while the water runs, and (pouring) leaves the recording running a few seconds at the end, as in the
  paper's Figure 10.
The service's key-point path follows them and records the motion (`controller.experiments.following`). Key points,
timings and labels stay in these modules and in the `phase` column: learning never reads them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from controller.experiments.scenes import ExperimentScene, object_poses_base, point_world_to_base
from controller.keypoints import KeyPoint

SPEED_RANGE = (0.9, 1.0)            # of the safety profile, drawn per phase
CONTACT_SPEED = 0.5                 # of the phase's speed: the last centimetres onto the bottle and onto the table
VIA_SCATTER_M = 0.03                # +- per axis, uniform

GRASP_HEIGHT_M = 0.165              # the tool centre point above the bottle's bottom (fingers round its top
GRASP_HEIGHT_SCATTER_M = 0.015      # 6 cm, the palm above the cap)
PREGRASP_BACK_M = 0.10              # the approach starts this far back along the hand's axis (above the bottle)
DRINK_TILT_DEG = 35.0               # towards the user, so the straw (0.30 m from the bottom) meets the mouth
POUR_TILT_DEG = 90.0
# The bottle's top leans back towards the arm's base and sideways (counter-clockwise seen from above), half and
# half: leaning straight back makes the hand turn through the JACO's wrist singularity (joint 5 at zero).
POUR_DIRECTION_RADIAL = math.sqrt(0.5)
POUR_DIRECTION_TANGENT = math.sqrt(0.5)
POUR_CLEARANCE_M = 0.06             # the opening above the cup's rim while pouring


# ----------------------------------------------------------------------------------------------- geometry

def _pose(position: np.ndarray, rotation: Rotation) -> np.ndarray:
    return np.concatenate([np.asarray(position, dtype=float), rotation.as_quat()])


def _rot(pose: np.ndarray) -> Rotation:
    return Rotation.from_quat(pose[3:7])


# The hand's frame in the bottle's frame: a grasp from above. The simulated hand's three fingers stand 120 degrees
# apart around its axis (drivers.jaco.urdf), so a hand approaching a standing bottle from the side always has one
# finger on the bottle's axis line, which runs into the bottle on the approach and knocks it over; from above the
# fingers close evenly around it. The hand's axis (+z) points down the bottle's axis, its +x along the bottle's +x
# turned by `GRASP_YAW_DEG` (any yaw grips a round bottle; this one keeps the JACO's wrist away from its
# singular, folded configuration). The straw is only drawn (it has no collision shape), so it passes the palm.
GRASP_YAW_DEG = 30.0
_GRASP_IN_BOTTLE = (Rotation.from_rotvec([0.0, 0.0, math.radians(GRASP_YAW_DEG)])
                    * Rotation.from_rotvec([math.pi, 0.0, 0.0]))


def hand_pose_for_bottle(bottle_pose: np.ndarray, grasp_height_m: float) -> np.ndarray:
    """The hand pose that holds a bottle at `bottle_pose` (its frame: bottom centre, z along its axis), the tool
    centre point on the axis `grasp_height_m` above the bottom."""
    r = _rot(bottle_pose)
    return _pose(bottle_pose[:3] + r.apply([0.0, 0.0, grasp_height_m]), r * _GRASP_IN_BOTTLE)


def _horizontal_unit(v: np.ndarray) -> np.ndarray:
    h = np.array([v[0], v[1], 0.0])
    return h / np.linalg.norm(h)


def tilted_rotation(upright: Rotation, towards: np.ndarray, tilt_rad: float) -> Rotation:
    """`upright` (a standing object's orientation) leaned by `tilt_rad` so that its axis turns from +z towards
    the horizontal direction `towards`: a rotation about z x towards."""
    d = _horizontal_unit(towards)
    axis = np.cross([0.0, 0.0, 1.0], d)
    return Rotation.from_rotvec(axis * tilt_rad) * upright


def drinking_bottle_pose(mouth: np.ndarray, upright: Rotation, user_direction: np.ndarray, straw_tip_m: float,
                         tilt_rad: float) -> np.ndarray:
    """Where the bottle is while the user drinks: leaning `tilt_rad` towards the user, the straw tip
    (`straw_tip_m` along the axis from the bottom) at the mouth."""
    r = tilted_rotation(upright, user_direction, tilt_rad)
    return _pose(np.asarray(mouth, dtype=float) - straw_tip_m * r.apply([0.0, 0.0, 1.0]), r)


def pouring_bottle_pose(cup_top: np.ndarray, upright: Rotation, towards_cup: np.ndarray, bottle_height_m: float,
                        tilt_rad: float, clearance_m: float) -> np.ndarray:
    """The bottle while pouring: leaning `tilt_rad` towards the cup with its opening (the top centre)
    `clearance_m` above the centre of the cup's rim `cup_top`."""
    opening = np.asarray(cup_top, dtype=float) + [0.0, 0.0, clearance_m]
    r = tilted_rotation(upright, towards_cup, tilt_rad)
    return _pose(opening - bottle_height_m * r.apply([0.0, 0.0, 1.0]), r)


# ----------------------------------------------------------------------------------------------- key points

class NominalDraws:
    """Stands in for the teacher's generator to give the nominal demonstration (for scoring a replay, never learned
    from): every uniform draw at the middle of its range (no scatter, nominal speeds and holds), no random pause."""

    def uniform(self, low=0.0, high=1.0, size=None):
        middle = (np.asarray(low, dtype=float) + np.asarray(high, dtype=float)) / 2
        return middle if size is None else np.full(size, middle)

    def random(self) -> float:
        return 1.0   # never below a probability: the chance events (a pause) do not happen


def _scatter(rng: np.random.Generator, magnitude_m: float) -> np.ndarray:
    return rng.uniform(-magnitude_m, magnitude_m, 3)


def _phase(label: str, targets: list[tuple[np.ndarray, float]], speed: float, hold_s: float = 0.0,
           contact: bool = False, straight: bool = False) -> list[KeyPoint]:
    """A phase's key points: (pose, fingers) targets at `speed` (times CONTACT_SPEED where the hand meets the
    bottle or the table), passed through up to the last, where the arm stops and holds `hold_s`; `straight`: a
    move whose path matters (onto the bottle, the lift, the descent to the table, the tilt about the hand)."""
    speed = min(1.0, speed * (CONTACT_SPEED if contact else 1.0))
    last = len(targets) - 1
    return [KeyPoint(np.asarray(pose, dtype=float), float(fingers), hold_s if k == last else 0.0, speed, label,
                     through=k < last, straight=straight) for k, (pose, fingers) in enumerate(targets)]


def _speed(rng: np.random.Generator) -> float:
    return float(rng.uniform(*SPEED_RANGE))


def _maybe_pause(rng: np.random.Generator) -> float:
    return float(rng.uniform(0.3, 0.8)) if rng.random() < 0.5 else 0.0


def _translated(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    out = np.array(pose, dtype=float)
    out[:3] += offset
    return out


def _pregrasp(grasp: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    back = _rot(grasp).apply([0.0, 0.0, -PREGRASP_BACK_M])
    return _translated(grasp, back + _scatter(rng, VIA_SCATTER_M))


def _carry_via(a: np.ndarray, b: np.ndarray, rise_m: float, rng: np.random.Generator) -> np.ndarray:
    """A via point half-way between two hand poses, raised, with the orientation half-way too."""
    mid = Slerp([0.0, 1.0], Rotation.from_quat([a[3:], b[3:]]))(0.5)
    position = (a[:3] + b[:3]) / 2 + [0.0, 0.0, rise_m] + _scatter(rng, VIA_SCATTER_M)
    return _pose(position, mid)


def drinking_keypoints(scene: ExperimentScene, spot_xy_m: tuple[float, float],
                       rng: np.random.Generator) -> list[KeyPoint]:
    """The teacher's key points for one drinking demonstration (Figure 6: reach, grasp, pick up, move to the
    mouth, put down), with the bottle starting at `spot_xy_m` (world frame)."""
    lay = scene.layout
    objects = object_poses_base(scene, spot_xy_m)
    bottle = objects["bottle"]
    mouth = objects["mouth"][:3]
    # The user sits at the table's near edge (world x = 0), facing +x.
    user = point_world_to_base(scene, np.array([-1.0, lay.mouth_spot_xy_m[1], lay.table_height_m])) - mouth
    g = GRASP_HEIGHT_M + rng.uniform(-GRASP_HEIGHT_SCATTER_M, GRASP_HEIGHT_SCATTER_M)
    grasp = hand_pose_for_bottle(bottle, g)
    lift = 0.08 + rng.uniform(-0.02, 0.02)
    lifted = _translated(grasp, [0.0, 0.0, lift])
    tilt = math.radians(DRINK_TILT_DEG + rng.uniform(-4.0, 4.0))
    mouth_target = mouth + rng.uniform(-0.008, 0.008, 3)
    drink_bottle = drinking_bottle_pose(mouth_target, _rot(bottle), user, lay.straw_tip_in_bottle[2], tilt)
    drink = hand_pose_for_bottle(drink_bottle, g)
    # The last 8 cm to the mouth come straight towards the user, at the face-zone speed.
    near_mouth = _translated(drink, -0.08 * _horizontal_unit(user))
    put_spot = _translated(grasp, [*rng.uniform(-0.01, 0.01, 2), 0.003])
    above_spot = _translated(put_spot, [0.0, 0.0, lift] + _scatter(rng, 0.015) * [1, 1, 0])
    # The arm stops at the end of each phase and passes the via points; the moves down onto the bottle, the lift and
    # the descent to the table are straight (the hand meets the bottle from above, the bottle leaves and meets the
    # table vertically). Near the mouth the safety profile's face speed slows the hand by itself.
    return [
        *_phase("reach", [(_pregrasp(grasp, rng), 0.0)], _speed(rng)),
        *_phase("reach", [(grasp, 0.0)], _speed(rng), _maybe_pause(rng), contact=True, straight=True),
        *_phase("grasp", [(grasp, 1.0)], _speed(rng), _maybe_pause(rng)),
        *_phase("pick up", [(lifted, 1.0)], _speed(rng), straight=True),
        *_phase("move to mouth", [(_carry_via(lifted, near_mouth, 0.04, rng), 1.0), (near_mouth, 1.0), (drink, 1.0)],
                _speed(rng), float(rng.uniform(1.8, 2.5))),  # the user drinks
        *_phase("put down", [(near_mouth, 1.0), (_carry_via(near_mouth, above_spot, 0.04, rng), 1.0),
                             (above_spot, 1.0)], _speed(rng)),
        *_phase("put down", [(put_spot, 1.0)], _speed(rng), contact=True, straight=True),
        *_phase("put down", [(put_spot, 0.0)], _speed(rng), float(rng.uniform(0.2, 0.6))),
    ]


def pouring_keypoints(scene: ExperimentScene, spot_xy_m: tuple[float, float],
                      rng: np.random.Generator) -> list[KeyPoint]:
    """The teacher's key points for one pouring demonstration (Figure 9: grasp, pick up, move to the cup, pour,
    put down), the bottle starting at `spot_xy_m` (world frame)."""
    lay = scene.layout
    objects = object_poses_base(scene, spot_xy_m)
    bottle = objects["bottle"]
    cup = objects["cup"]
    g = GRASP_HEIGHT_M + rng.uniform(-GRASP_HEIGHT_SCATTER_M, GRASP_HEIGHT_SCATTER_M)
    grasp = hand_pose_for_bottle(bottle, g)
    lift = 0.04 + rng.uniform(-0.01, 0.01)   # a small, quick lift (the paper's pick-up rolled into the grasp)
    lifted = _translated(grasp, [0.0, 0.0, lift])
    cup_top = cup[:3] + [0.0, 0.0, lay.cup_height_m] + [*rng.uniform(-0.01, 0.01, 2), 0.0]
    # The bottle leans over the cup towards the arm's side, so the hand (round its top) stays near the arm.
    radial = _horizontal_unit(cup_top)
    lean = POUR_DIRECTION_RADIAL * -radial + POUR_DIRECTION_TANGENT * np.cross([0.0, 0.0, 1.0], radial)
    tilt = math.radians(POUR_TILT_DEG + rng.uniform(-8.0, 8.0))
    pour_bottle = pouring_bottle_pose(cup_top, _rot(bottle), lean, lay.bottle_height_m, tilt,
                                      POUR_CLEARANCE_M + rng.uniform(-0.01, 0.01))
    pour = hand_pose_for_bottle(pour_bottle, g)
    # Before pouring the bottle stands upright just beyond the cup, its bottom above the rim.
    stance = _pose(pour[:3] - 0.04 * _horizontal_unit(lean) + [0.0, 0.0, 0.13], _rot(grasp))
    stance = _translated(stance, _scatter(rng, 0.015))
    put_spot = _translated(grasp, [*rng.uniform(-0.01, 0.01, 2), 0.003])
    above_spot = _translated(put_spot, [0.0, 0.0, lift + 0.03] + _scatter(rng, 0.015) * [1, 1, 0])
    return [
        *_phase("grasp", [(_pregrasp(grasp, rng), 0.0)], _speed(rng)),
        *_phase("grasp", [(grasp, 0.0)], _speed(rng), contact=True, straight=True),
        *_phase("grasp", [(grasp, 1.0)], _speed(rng), _maybe_pause(rng)),
        *_phase("pick up", [(lifted, 1.0)], _speed(rng) * 1.2, straight=True),
        *_phase("move to cup", [(_carry_via(lifted, stance, 0.05, rng), 1.0), (stance, 1.0)], _speed(rng)),
        *_phase("pour", [(pour, 1.0)], _speed(rng), float(rng.uniform(1.5, 2.5)), straight=True),  # the water runs
        *_phase("pour", [(stance, 1.0)], _speed(rng), straight=True),
        *_phase("put down", [(_carry_via(stance, above_spot, 0.03, rng), 1.0), (above_spot, 1.0)], _speed(rng)),
        *_phase("put down", [(put_spot, 1.0)], _speed(rng), contact=True, straight=True),
        *_phase("put down", [(put_spot, 0.0)], _speed(rng), float(rng.uniform(2.0, 3.0))),  # the paper's last bar
    ]


def teacher_keypoints(scene: ExperimentScene, spot_xy_m: tuple[float, float],
                      rng: np.random.Generator) -> list[KeyPoint]:
    """One demonstration's key points in the scene, the bottle starting at `spot_xy_m` (world frame)."""
    if scene.name == "drinking":
        return drinking_keypoints(scene, spot_xy_m, rng)
    if scene.name == "pouring":
        return pouring_keypoints(scene, spot_xy_m, rng)
    raise ValueError(f"no teacher for scene {scene.name!r}")
