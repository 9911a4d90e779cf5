"""The arm follows the teacher's key points (`controller.experiments.teacher`) as the Kinova interface follows
trajectory points, and the motion is recorded as a demonstration: per phase a cubic spline in joint space through
the key configurations (or a straight Cartesian line where the phase says so), timed with smooth starts and stops,
slowed where a joint would exceed the arm's default speed profile, then followed by the simulated arm, whose
measured motion is what gets recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from controller.experiments.scenes import ExperimentScene
from controller.experiments.teacher import (KeyPoint, TeacherPhase, RATE_HZ, RAMP_S, LINEAR_SPEED_M_S, ANGULAR_SPEED_RAD_S, FINGER_SPEED_PER_S, JOINT_SPEED_FRACTION)


def _rotation(pose: np.ndarray) -> Rotation:
    return Rotation.from_quat(pose[3:7])


def _pose_of(position: np.ndarray, rotation: Rotation) -> np.ndarray:
    return np.concatenate([np.asarray(position, dtype=float), rotation.as_quat()])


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
        sol = solve_ik(_pose_of(p, r), seed, max_iterations=200)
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
    angle = float((_rotation(kp.pose) * _rotation(pose_a).inv()).magnitude())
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
