"""The seed paper's demonstration interface, simulated ("Task demonstrations": the teacher gathers a few key points
of the trajectory, the arm follows them and the interface exports the motion).

A teacher gives, per phase, a few key points of the hand (pose and fingers). Like a person placing them with a
joystick, never exactly the same twice:
- key points are scattered: via points (the approach, the lift, the carry) by `VIA_SCATTER_M` in each axis; the
  points where the task needs precision by less, and only along the free directions: the grasp height along the
  bottle (+-2 cm), the straw at the mouth and the opening over the cup (<= 1 cm), the tilts (+-4 and +-8 deg);
- every phase runs at its own speed, within +-20% of the teacher's nominal one;
- the teacher pauses now and then between phases, holds the straw at the mouth while the user drinks, holds the
  pour while the water runs, and (pouring) leaves the recording running a few seconds at the end, as in the
  paper's Figure 10.
The key points become a smooth path (a cubic spline through them per phase, orientations by slerp, fingers
linearly), timed with smooth starts and stops, slowed where a joint would exceed the arm's default speed profile
and near the user's face (the controller's face-zone rule), then followed by the simulated arm (`follow`), whose
measured motion is what gets recorded. Key points, timings and labels stay in this module and in the `phase`
column: learning never reads them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from controller.experiments.scenes import ExperimentScene, object_poses_base, point_world_to_base

# Nominal teacher speeds (scaled per phase by a factor in SPEED_RANGE).
LINEAR_SPEED_M_S = 0.15            # under the controller's 0.2 m/s end-effector limit
CONTACT_SPEED_M_S = 0.06           # the last centimetres onto the bottle and onto the table
ANGULAR_SPEED_RAD_S = 0.7
FINGER_SPEED_PER_S = 1.0            # fingers travel (0..1) per second
NEAR_FACE_SPEED_M_S = 0.04          # under the controller's 0.05 m/s face-zone limit
SPEED_RANGE = (0.8, 1.2)
RAMP_S = 0.35                       # smooth start and stop of every phase
VIA_SCATTER_M = 0.03                # +- per axis, uniform
RATE_HZ = 100.0                     # the control rate the arm follows and the recording samples at
JOINT_SPEED_FRACTION = 0.85         # of the arm's maximum joint speeds (the teacher's joystick profile)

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


@dataclass(frozen=True)
class KeyPoint:
    """A hand pose `[x y z qx qy qz qw]` (base frame) and finger target (0 open .. 1 closed); `max_speed_m_s`
    caps the approach to it (None: the phase's speed)."""

    pose: np.ndarray
    fingers: float
    max_speed_m_s: float | None = None


@dataclass(frozen=True)
class TeacherPhase:
    label: str
    keypoints: tuple[KeyPoint, ...]
    speed_factor: float = 1.0
    hold_s: float = 0.0                 # still at the end of the phase (same label)
    # True: the hand moves in a straight line with its orientation slerped between the key points (the Kinova's
    # Cartesian trajectory points), for moves where the hand's path matters: onto the bottle, lifting, lowering,
    # the straw into the mouth, tilting about the hand. False: the arm moves joint by joint through them.
    cartesian: bool = False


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


def drinking_phases(scene: ExperimentScene, spot_xy_m: tuple[float, float], home_pose: np.ndarray,
                    rng: np.random.Generator) -> list[TeacherPhase]:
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
    # The arm stops only where the task needs it (closing and opening the hand, the straw at the mouth) and around
    # the straight moves: down onto the bottle, the lift, the descent to the table (the hand must meet the bottle
    # from above, and the bottle must leave and meet the table vertically).
    return [
        TeacherPhase("reach", (KeyPoint(_pregrasp(grasp, rng), 0.0),), _speed(rng)),
        TeacherPhase("reach", (KeyPoint(grasp, 0.0, CONTACT_SPEED_M_S),), _speed(rng), _maybe_pause(rng),
                     cartesian=True),
        TeacherPhase("grasp", (KeyPoint(grasp, 1.0),), _speed(rng), _maybe_pause(rng), cartesian=True),
        TeacherPhase("pick up", (KeyPoint(lifted, 1.0),), _speed(rng), cartesian=True),
        TeacherPhase("move to mouth", (KeyPoint(_carry_via(lifted, near_mouth, 0.04, rng), 1.0),
                                       KeyPoint(near_mouth, 1.0), KeyPoint(drink, 1.0, NEAR_FACE_SPEED_M_S)),
                     _speed(rng), float(rng.uniform(1.8, 2.5))),  # the user drinks
        TeacherPhase("put down", (KeyPoint(near_mouth, 1.0, NEAR_FACE_SPEED_M_S),
                                  KeyPoint(_carry_via(near_mouth, above_spot, 0.04, rng), 1.0),
                                  KeyPoint(above_spot, 1.0)), _speed(rng)),
        TeacherPhase("put down", (KeyPoint(put_spot, 1.0, CONTACT_SPEED_M_S), KeyPoint(put_spot, 0.0)),
                     _speed(rng), float(rng.uniform(0.2, 0.6)), cartesian=True),
    ]


def pouring_phases(scene: ExperimentScene, spot_xy_m: tuple[float, float], home_pose: np.ndarray,
                   rng: np.random.Generator) -> list[TeacherPhase]:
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
        TeacherPhase("grasp", (KeyPoint(_pregrasp(grasp, rng), 0.0),), _speed(rng)),
        TeacherPhase("grasp", (KeyPoint(grasp, 0.0, CONTACT_SPEED_M_S), KeyPoint(grasp, 1.0)), _speed(rng),
                     _maybe_pause(rng), cartesian=True),
        TeacherPhase("pick up", (KeyPoint(lifted, 1.0),), _speed(rng) * 1.2, 0.0, cartesian=True),
        TeacherPhase("move to cup", (KeyPoint(_carry_via(lifted, stance, 0.05, rng), 1.0), KeyPoint(stance, 1.0)),
                     _speed(rng)),
        TeacherPhase("pour", (KeyPoint(pour, 1.0),), _speed(rng), float(rng.uniform(1.5, 2.5)),
                     cartesian=True),  # the water runs
        TeacherPhase("pour", (KeyPoint(stance, 1.0),), _speed(rng), cartesian=True),
        TeacherPhase("put down", (KeyPoint(_carry_via(stance, above_spot, 0.03, rng), 1.0),
                                  KeyPoint(above_spot, 1.0)), _speed(rng)),
        TeacherPhase("put down", (KeyPoint(put_spot, 1.0, CONTACT_SPEED_M_S), KeyPoint(put_spot, 0.0)),
                     _speed(rng), float(rng.uniform(2.0, 3.0)), cartesian=True),  # still: the paper's last bar
    ]


def teacher_phases(scene: ExperimentScene, spot_xy_m: tuple[float, float], home_pose: np.ndarray,
                   rng: np.random.Generator) -> list[TeacherPhase]:
    if scene.name == "drinking":
        return drinking_phases(scene, spot_xy_m, home_pose, rng)
    if scene.name == "pouring":
        return pouring_phases(scene, spot_xy_m, home_pose, rng)
    raise ValueError(f"no teacher for scene {scene.name!r}")


# ----------------------------------------------------------------------------------------------- the path

@dataclass(frozen=True)
class JointReference:
    """The teacher's motion in joint space at `RATE_HZ`: what the simulated arm is told to follow."""

    t: np.ndarray                       # (N,) s
    q_rad: np.ndarray                   # (N, 6)
    fingers: np.ndarray                 # (N,) finger target
    labels: tuple[str, ...]             # (N,) the teacher's phase


_CONTINUOUS = (0, 3, 4, 5)


def _wrap_near(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The same configuration with each continuous joint within half a turn of `reference`."""
    out = np.array(q, dtype=float)
    for j in _CONTINUOUS:
        out[j] = reference[j] + (out[j] - reference[j] + math.pi) % (2 * math.pi) - math.pi
    return out


def _clearance_m(scene: ExperimentScene, q_path: np.ndarray) -> float:
    """Lowest height of any joint origin or the hand above the table top, over joint configurations (m), counting
    only points above the table's footprint (the wheelchair-mounted arm's base is below and beside it)."""
    from drivers.jaco.kinematics import link_frames, transform_from_pose

    from controller.experiments.scenes import base_pose_world
    base = transform_from_pose(base_pose_world(scene))
    points = link_frames(q_path)[:, 1:, :, 3]                       # (n, 6, 4) homogeneous origins, base frame
    world = points @ base.T
    lay = scene.layout
    over = ((world[..., 0] >= 0.0) & (world[..., 0] <= lay.table_size_x_m)
            & (np.abs(world[..., 1]) <= lay.table_size_y_m / 2))
    heights = np.where(over, world[..., 2] - lay.table_height_m, np.inf)
    return float(heights.min())


def solve_phase_keypoints(scene: ExperimentScene, phase: TeacherPhase, q_start_rad: np.ndarray,
                          n_seeds: int = 24, min_clearance_m: float = 0.04) -> list[np.ndarray]:
    """The arm configuration for each key point of a phase, as the teacher would place the arm: each the IK
    solution nearest (largest joint step smallest) to the previous one whose straight joint-space move keeps the
    arm clear of the table. Raises ValueError naming the phase and key point when none is found."""
    from drivers.jaco.kinematics import solve_ik
    from drivers.jaco.limits import JACO_LIMITS

    lower = np.where(np.isfinite(JACO_LIMITS.lower_rad), JACO_LIMITS.lower_rad, -math.pi)
    upper = np.where(np.isfinite(JACO_LIMITS.upper_rad), JACO_LIMITS.upper_rad, math.pi)
    seeds = np.random.default_rng(12345).uniform(lower, upper, (n_seeds, 6))
    previous = np.asarray(q_start_rad, dtype=float)
    configs = []
    steps = np.linspace(0.0, 1.0, 25)[:, None]
    for k, kp in enumerate(phase.keypoints):
        best, best_step = None, math.inf
        for seed in [previous, *seeds]:
            sol = solve_ik(kp.pose, seed, max_iterations=300)
            if not sol.ok:
                continue
            q = _wrap_near(np.array(sol.q_rad), previous)
            step = float(np.max(np.abs(q - previous)))
            if step >= best_step:
                continue
            if _clearance_m(scene, previous + steps * (q - previous)) < min_clearance_m and step > 1e-6:
                continue
            best, best_step = q, step
            if step < 0.05:    # the seed from the previous key point already lands next to it
                break
        if best is None:
            raise ValueError(f"{scene.name}: teacher phase {phase.label!r}, key point {k + 1}: no arm "
                             f"configuration reaches {np.round(kp.pose, 3).tolist()} clear of the table")
        configs.append(best)
        previous = best
    return configs


def _cartesian_path(scene: ExperimentScene, phase: TeacherPhase, knots: np.ndarray, poses: np.ndarray,
                    progress: np.ndarray, q_start_rad: np.ndarray) -> np.ndarray:
    """Joint angles along straight-line, slerped hand poses through the key points, by IK seeded sample to
    sample (so the arm keeps its configuration). Raises ValueError where the arm cannot follow."""
    from drivers.jaco.kinematics import solve_ik

    positions = np.column_stack([np.interp(progress, knots, poses[:, j]) for j in range(3)])
    quats = np.array(poses[:, 3:7])
    for i in range(1, len(quats)):
        if np.dot(quats[i], quats[i - 1]) < 0:
            quats[i] = -quats[i]
    if len(knots) > 1 and knots[-1] > knots[0]:
        rotations = Slerp(knots, Rotation.from_quat(quats))(np.clip(progress, knots[0], knots[-1]))
    else:
        rotations = Rotation.from_quat(np.repeat(quats[:1], len(progress), axis=0))
    q = np.empty((len(progress), 6))
    seed = np.asarray(q_start_rad, dtype=float)
    for i, (p, r) in enumerate(zip(positions, rotations)):
        sol = solve_ik(_pose(p, r), seed, max_iterations=200)
        if not sol.ok:
            raise ValueError(f"{scene.name}: teacher phase {phase.label!r}: the arm cannot follow the straight "
                             f"move at {np.round(p, 3).tolist()} (IK {sol.reason})")
        seed = _wrap_near(np.array(sol.q_rad), seed)
        q[i] = seed
    if _clearance_m(scene, q[::10]) < 0.0:
        raise ValueError(f"{scene.name}: teacher phase {phase.label!r}: the straight move runs into the table")
    return q


def _ramp_profile(effort_s: float, rate_hz: float, rng: np.random.Generator | None) -> np.ndarray:
    """Progress 0..1 at each sample of a phase: speed rises and falls smoothly (raised cosine over `RAMP_S`) with a
    plateau between, plus a slow +-4% wobble of the teacher's hand on the joystick."""
    ramp = min(RAMP_S, effort_s)
    duration = effort_s + ramp
    n = max(int(math.ceil(duration * rate_hz)), 2)
    t = np.arange(n + 1) / rate_hz
    speed = np.ones_like(t)
    up = t < ramp
    speed[up] = 0.5 * (1 - np.cos(math.pi * t[up] / ramp))
    down = t > duration - ramp
    speed[down] = 0.5 * (1 - np.cos(math.pi * np.clip(duration - t[down], 0, None) / ramp))
    if rng is not None:
        speed *= 1.0 + 0.04 * np.sin(2 * math.pi * t / rng.uniform(2.0, 4.0) + rng.uniform(0, 2 * math.pi))
    progress = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2)])
    return progress / progress[-1]


def _effort_s(pose_a: np.ndarray, fingers_a: float, q_a: np.ndarray, kp: KeyPoint, q_b: np.ndarray,
              speed_factor: float, joint_speed_rad_s: np.ndarray) -> float:
    """Seconds the teacher takes from a to b at full speed: the slowest of translation, rotation, fingers, and
    every joint at `JOINT_SPEED_FRACTION` of `joint_speed_rad_s`."""
    linear = LINEAR_SPEED_M_S * speed_factor
    if kp.max_speed_m_s is not None:
        linear = min(linear, kp.max_speed_m_s)
    distance = float(np.linalg.norm(kp.pose[:3] - pose_a[:3]))
    angle = float((_rot(kp.pose) * _rot(pose_a).inv()).magnitude())
    joints = float(np.max(np.abs(q_b - q_a) / (JOINT_SPEED_FRACTION * joint_speed_rad_s)))
    return max(distance / linear, angle / (ANGULAR_SPEED_RAD_S * speed_factor),
               abs(kp.fingers - fingers_a) / (FINGER_SPEED_PER_S * speed_factor), joints / min(speed_factor, 1.0),
               1e-3)


def joint_reference(scene: ExperimentScene, phases: list[TeacherPhase], q_start_rad: np.ndarray,
                    joint_speed_rad_s: np.ndarray, rate_hz: float = RATE_HZ,
                    rng: np.random.Generator | None = None, lead_in_s: float = 0.5) -> JointReference:
    """The arm moves through the key configurations as the Kinova interface follows trajectory points: per phase
    a cubic spline in joint space through them, timed with smooth starts and stops, then the phase's hold. The
    motion starts `lead_in_s` still at `q_start_rad`. A final pass slows any stretch where a joint would still
    exceed its share of the speed profile (the spline can overshoot the chords' speed between key points)."""
    from drivers.jaco.kinematics import ee_pose

    speed = np.asarray(joint_speed_rad_s, dtype=float)
    lead = max(int(round(lead_in_s * rate_hz)), 1)
    q_parts = [np.repeat(np.asarray(q_start_rad, dtype=float)[None], lead, axis=0)]
    f_parts = [np.zeros(lead)]
    labels: list[str] = [phases[0].label] * lead
    q_now, f_now = np.asarray(q_start_rad, dtype=float), 0.0
    pose_now = ee_pose(q_now)
    for group in ([phase] for phase in phases):
        first, last = group[0], group[-1]
        keypoints = [kp for phase in group for kp in phase.keypoints]
        key_labels = [phase.label for phase in group for _ in phase.keypoints]
        merged = TeacherPhase(first.label, tuple(keypoints), first.speed_factor, last.hold_s, first.cartesian)
        q_keys = ([q_now] * len(keypoints) if first.cartesian else solve_phase_keypoints(scene, merged, q_now))
        knots, qs, fs = [0.0], [q_now], [f_now]
        pose_a, f_a, q_a = pose_now, f_now, q_now
        for phase in group:
            for kp in phase.keypoints:
                q_b = q_keys[len(qs) - 1]
                knots.append(knots[-1] + _effort_s(pose_a, f_a, q_a, kp, q_b, phase.speed_factor, speed))
                qs.append(q_b)
                fs.append(kp.fingers)
                pose_a, f_a, q_a = kp.pose, kp.fingers, q_b
        knots_arr = np.array(knots)
        progress = _ramp_profile(knots_arr[-1], rate_hz, rng) * knots_arr[-1]
        if first.cartesian:
            key_poses = np.array([pose_now] + [kp.pose for kp in keypoints])
            q_path = _cartesian_path(scene, merged, knots_arr, key_poses, progress, q_now)
        elif len(qs) > 2:
            q_path = CubicSpline(knots_arr, np.array(qs), bc_type="natural")(progress)
        else:
            q_path = qs[0] + np.outer(progress / knots_arr[-1], qs[1] - qs[0])
        f_path = np.interp(progress, knots_arr, np.array(fs))
        # Each sample is labelled with the phase of the key point it is heading for.
        segment = np.clip(np.searchsorted(knots_arr, progress, side="left") - 1, 0, len(keypoints) - 1)
        sample_labels = [key_labels[i] for i in segment]
        hold = int(round(last.hold_s * rate_hz))
        if hold:
            q_path = np.vstack([q_path, np.repeat(q_path[-1:], hold, axis=0)])
            f_path = np.concatenate([f_path, np.repeat(f_path[-1:], hold)])
            sample_labels += [last.label] * hold
        q_parts.append(q_path[1:])
        f_parts.append(f_path[1:])
        labels += sample_labels[1:]
        q_now, f_now, pose_now = q_path[-1], float(f_path[-1]), pose_a
    return _retime(np.vstack(q_parts), np.concatenate(f_parts), tuple(labels), speed, rate_hz)


def _retime(q: np.ndarray, fingers: np.ndarray, labels: tuple[str, ...], joint_speed_rad_s: np.ndarray,
            rate_hz: float) -> JointReference:
    dt = 1.0 / rate_hz
    ratio = np.max(np.abs(np.diff(q, axis=0)) / dt / (JOINT_SPEED_FRACTION * joint_speed_rad_s), axis=1)
    stretch = np.maximum(1.0, ratio)
    # Ease into any slow-down over half a second: a running maximum, then a running mean.
    window = max(int(0.5 * rate_hz), 1)
    padded = np.pad(stretch, window, mode="edge")
    running_max = np.array([padded[i:i + 2 * window + 1].max() for i in range(len(stretch))])
    smooth = np.convolve(np.pad(running_max, (window // 2, window - 1 - window // 2), mode="edge"),
                         np.ones(window) / window, "valid")
    t_new = np.concatenate([[0.0], np.cumsum(dt * smooth)])
    grid = np.arange(int(math.floor(t_new[-1] * rate_hz + 1e-9)) + 1) / rate_hz
    q_grid = np.column_stack([np.interp(grid, t_new, q[:, j]) for j in range(q.shape[1])])
    f_grid = np.interp(grid, t_new, fingers)
    idx = np.clip(np.searchsorted(t_new, grid, side="right") - 1, 0, len(labels) - 1)
    return JointReference(grid, q_grid, f_grid, tuple(labels[i] for i in idx))


# ----------------------------------------------------------------------------------------------- recording

FOLLOW_GAIN_PER_S = 4.0             # proportional correction of the arm's tracking of the reference


@dataclass(frozen=True)
class RecordedDemonstration:
    path: str                           # the CSV written
    n_samples: int
    duration_s: float
    outcome: dict                       # the task monitor's verdict on what the arm really did


def record_demonstration(scene: ExperimentScene, spot_xy_m: tuple[float, float], reference: JointReference,
                         csv_path, name: str, sim_options: dict | None = None,
                         on_step=None) -> RecordedDemonstration:
    """Run one demonstration on a fresh simulated arm (batch clock) and write what the arm did, at the control
    rate, through `learning.demonstrations.DemonstrationWriter`: the measured end-effector pose and fingers, the
    joint angles, and the teacher's `phase`. The JSON records the task, its phrases and the object poses at the
    start (base frame). `on_step(driver, t_s)` is called after every control period (for a recording)."""
    from drivers.sim.driver import SimDriver
    from learning.demonstrations import REQUIRED_COLUMNS, DemonstrationWriter

    from controller.experiments.scenes import object_poses_base, object_poses_world
    from controller.experiments.scoring import TaskMonitor

    options = dict(sim_options or {})
    driver = SimDriver(clock="batch", scene=scene.name, start_q_rad=list(reference.q_rad[0]), **options)
    driver.connect()
    try:
        world = driver.world
        for obj, pose in object_poses_world(scene, spot_xy_m).items():
            if obj in world.object_names():
                world.set_object_pose(obj, pose, frame="world")
        driver.advance(0.2)  # let the objects settle on the table
        meta = {"task": scene.task, "phrases": list(scene.phrases),
                "objects": {k: [float(v) for v in p] for k, p in object_poses_base(scene, spot_xy_m).items()},
                "source": f"simulated teacher, {scene.name} scene, bottle spot {name}"}
        columns = REQUIRED_COLUMNS + tuple(f"q{i}" for i in range(1, 7)) + ("phase",)
        monitor = TaskMonitor(scene.task, driver.timing.control_period_s)
        dt = driver.timing.control_period_s
        t0 = driver.read_state().stamp_s
        last_fingers = None
        with DemonstrationWriter(csv_path, meta, columns=columns, flush_interval_s=math.inf,
                                 overwrite=True) as writer:
            for k in range(len(reference.t)):
                state = driver.read_state()
                writer.append([state.stamp_s - t0, *state.ee_pose, float(np.mean(state.fingers)),
                               *state.q_rad, reference.labels[k]])
                monitor.sample(world, state.stamp_s - t0)
                if k + 1 < len(reference.t):
                    target = reference.q_rad[k + 1]
                    feed = (target - reference.q_rad[k]) / dt
                    driver.send_joint_velocity(feed + FOLLOW_GAIN_PER_S * (target - state.q_rad))
                    f = round(float(reference.fingers[k + 1]), 3)
                    if f != last_fingers:
                        driver.send_fingers(np.full(driver.info.n_fingers, min(max(f, 0.0), 1.0)))
                        last_fingers = f
                driver.advance(dt)
                if on_step is not None:
                    on_step(driver, state.stamp_s - t0)
        driver.send_joint_velocity(np.zeros(6))
        driver.advance(1.0)   # the bottle settles where it was left
        outcome = monitor.result(world, driver.held_object)
        return RecordedDemonstration(str(csv_path), len(reference.t), float(reference.t[-1]), outcome)
    finally:
        driver.disconnect()
