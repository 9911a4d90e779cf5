"""Key points: the seed paper's demonstration interface on the service. A teacher stores a few hand poses (with
the joystick, `wmra keypoints add`, or a file); the arm follows them, one ruckig state-to-state move from rest to
rest per key point, within the safety profile, and the motion can be recorded as a demonstration.

A key point file is a JSON list of objects: `pose` [x y z qx qy qz qw] (m, base frame), `fingers` 0 (open) .. 1
(closed), and optionally `hold_s` (still at the point, s), `speed` (a fraction of the safety profile), `label`
(written as the recording's `phase` column), `through` (true: the arm passes the point without stopping, as a
via point; a point with a hold, the last, and one before a straight move are always stops) and `straight` (true:
the hand gets there along a straight line, turning evenly, as Kinova's Cartesian trajectory points; else the arm
moves joint by joint). Pure numerics here; the loop streams the result (KeypointMotion).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.safety import SafetyLimits, ee_speed_allowed
from controller.trajectory import (JointTrajectory, ReplayError, joint_path, nearest_configuration,
                                   path_trajectory, within_position_limits)

FINGERS_PER_S = 1.0          # finger travel (0..1) per second at full speed
MAX_KEYPOINTS = 100
MAX_HOLD_S = 60.0
LABEL_CHARACTERS = 60
_RETIMES = 6                 # attempts to slow a move down until the hand stays under its speed limit


@dataclass(frozen=True)
class KeyPoint:
    pose: np.ndarray             # x y z qx qy qz qw (m, base frame)
    fingers: float               # 0 open .. 1 closed
    hold_s: float = 0.0          # still at the point afterwards
    speed: float | None = None   # a fraction of the safety profile (None: the follow's own)
    label: str = ""              # the recording's `phase` while moving to and holding at this point
    through: bool = False        # passed without stopping (a via point), unless it has a hold or is the last
    straight: bool = False       # reached along a straight line, turning evenly (else joint by joint)

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"pose": [float(v) for v in self.pose], "fingers": float(self.fingers),
                               "hold_s": float(self.hold_s), "label": self.label}
        if self.speed is not None:
            out["speed"] = float(self.speed)
        for flag in ("through", "straight"):
            if getattr(self, flag):
                out[flag] = True
        return out


def _number(data: dict, key: str, where: str, low: float, high: float, default: float | None = None) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not low <= value <= high:
        raise ValueError(f"{where}: field '{key}' must be a number in [{low:g}, {high:g}], got {value!r}")
    return float(value)


def speed_fraction(value: Any, where: str) -> float:
    """A speed as a fraction of the safety profile: in (0, 1]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 < value <= 1.0):
        raise ValueError(f"{where} must be a fraction of the safety profile in (0, 1], got {value!r}")
    return float(value)


def keypoint_from_dict(data: Any, where: str) -> KeyPoint:
    """One key point from its JSON object; ValueError naming `where` and the field."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: must be an object with 'pose' and 'fingers', got {type(data).__name__}")
    unknown = sorted(set(data) - {"pose", "fingers", "hold_s", "speed", "label", "through", "straight"})
    if unknown:
        raise ValueError(f"{where}: unknown field {unknown[0]!r} (known: pose, fingers, hold_s, speed, label, "
                         f"through, straight)")
    pose = data.get("pose")
    if not (isinstance(pose, list) and len(pose) == 7 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                              and math.isfinite(v) for v in pose)):
        raise ValueError(f"{where}: field 'pose' must be 7 finite numbers [x y z qx qy qz qw], got {pose!r}")
    p = np.array(pose, dtype=float)
    norm = float(np.linalg.norm(p[3:]))
    if not 0.9 < norm < 1.1:
        raise ValueError(f"{where}: field 'pose' has a quaternion of norm {norm:.3f} (needs a unit quaternion)")
    p[3:] /= norm
    fingers = _number(data, "fingers", where, 0.0, 1.0)
    hold = _number(data, "hold_s", where, 0.0, MAX_HOLD_S, default=0.0)
    speed = None if data.get("speed") is None else speed_fraction(data["speed"], f"{where}: field 'speed'")
    label = data.get("label", "")
    if not isinstance(label, str) or len(label) > LABEL_CHARACTERS or any(c in label for c in ',"\n\r'):
        raise ValueError(f"{where}: field 'label' must be text of at most {LABEL_CHARACTERS} characters without "
                         f"commas, quotes or newlines, got {label!r}")
    flags = {flag: data.get(flag, False) for flag in ("through", "straight")}
    for flag, value in flags.items():
        if not isinstance(value, bool):
            raise ValueError(f"{where}: field '{flag}' must be true or false, got {value!r}")
    return KeyPoint(p, fingers, hold, speed, label, **flags)


def keypoints_from_list(data: Any, where: str) -> list[KeyPoint]:
    if not isinstance(data, list) or not data:
        raise ValueError(f"{where}: must be a non-empty list of key points")
    if len(data) > MAX_KEYPOINTS:
        raise ValueError(f"{where}: {len(data)} key points, at most {MAX_KEYPOINTS}")
    return [keypoint_from_dict(k, f"{where}: key point {i + 1}") for i, k in enumerate(data)]


def read_keypoints_file(path: str | Path) -> list[KeyPoint]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise ValueError(f"{path}: cannot read the key points: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    return keypoints_from_list(data, str(path))


# ----- following ------------------------------------------------------------------------------------------------

def _move(q0: np.ndarray, v0: np.ndarray, q1: np.ndarray, v1: np.ndarray, limits: SafetyLimits, scale: float,
          minimum_s: float):
    """A ruckig state-to-state move from (q0, v0) to (q1, v1), both without acceleration (never waypoints), phase
    synchronised where it can be (a move from rest to rest is then a straight line in joint space)."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    n = q0.size
    inp = InputParameter(n)
    inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
    inp.current_velocity, inp.target_velocity = v0.tolist(), v1.tolist()
    inp.current_acceleration = inp.target_acceleration = [0.0] * n
    inp.max_velocity = (scale * limits.speed_rad_s).tolist()
    inp.max_acceleration = (scale * limits.accel_rad_s2).tolist()
    inp.max_jerk = (scale * limits.jerk_rad_s3).tolist()
    inp.minimum_duration = float(minimum_s)
    inp.synchronization = Synchronization.Phase
    trajectory = Trajectory(n)
    result = Ruckig(n).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise ReplayError(f"ruckig found no move ({result})")
    return trajectory


def _through_velocities(starts: list[np.ndarray], goals: list[np.ndarray], durations: list[float],
                        caps: list[np.ndarray]) -> list[np.ndarray]:
    """The joint velocity at the end of each move of a chain: at a via point the mean velocity of the two moves
    around it (from rest to rest), zero for a joint that turns back there, within `caps`; zero at the chain's end."""
    ends = [np.zeros_like(goals[-1]) for _ in goals]
    for k in range(len(goals) - 1):
        before, after = goals[k] - starts[k], goals[k + 1] - goals[k]
        tangent = (before + after) / max(durations[k] + durations[k + 1], 1e-9)
        tangent[np.sign(before) * np.sign(after) <= 0] = 0.0
        ends[k] = np.clip(tangent, -caps[k], caps[k])
    return ends


def follow_trajectory(keypoints: Sequence[KeyPoint], q_start_rad: np.ndarray, fingers_start: float,
                      limits: SafetyLimits, speed: float, run: str, mouth_m: np.ndarray | None = None,
                      limit_fraction: float = 0.9) -> JointTrajectory:
    """The arm's joint trajectory through `keypoints` from rest at `q_start_rad`: per key point the configuration
    quickest to reach from the previous one (`nearest_configuration`; a `straight` point: the IK along the line) and
    a ruckig state-to-state move there, within `speed` (or the point's own) times
    `limit_fraction` of the safety profile's joint speeds, accelerations and jerks. The arm stops at each key point
    and holds there for its `hold_s`, except at a `through` point without a hold, which it passes at the mean speed
    of the moves around it. Moves are slowed until the hand stays under its speed limit (slower near the mouth);
    the fingers move with each move (never faster than FINGERS_PER_S at its speed). Rows at the safety profile's
    period; `label` per row. ReplayError names the key point that cannot be followed."""
    from drivers.jaco.kinematics import ee_pose

    dt = limits.dt_s
    q_prev = np.asarray(q_start_rad, dtype=float).copy()
    f_prev = float(np.clip(fingers_start, 0.0, 1.0))
    # the start row belongs to the first move (a recording has no phase without a label)
    qs, dqs, fs = [q_prev[None]], [np.zeros((1, q_prev.size))], [np.array([f_prev])]
    labels = [keypoints[0].label if keypoints else ""]
    hand = [np.asarray(ee_pose(q_prev)[:3])[None]]
    names = [f"key point {i + 1}" + (f" ({kp.label})" if kp.label else "") for i, kp in enumerate(keypoints)]
    pose_prev = np.asarray(ee_pose(q_prev), dtype=float)
    first = 0
    while first < len(keypoints):
        last = first
        while (not keypoints[last].straight and last + 1 < len(keypoints) and keypoints[last].through
               and keypoints[last].hold_s <= 0.0 and not keypoints[last + 1].straight):
            last += 1
        chain = list(range(first, last + 1))
        if keypoints[first].straight:
            kp = keypoints[first]
            try:
                q, dq, f, positions = _straight_move(pose_prev, q_prev, f_prev, kp, limits,
                                                     limit_fraction * (kp.speed if kp.speed is not None else speed),
                                                     mouth_m)
            except ReplayError as e:
                raise ReplayError(f"{names[first]}: {e}") from None
            goals, rows = [q[-1]], np.zeros(len(q), dtype=int)
        else:
            goals, seed = [], q_prev
            for i in chain:
                try:
                    seed = nearest_configuration(keypoints[i].pose, seed, limits)
                except ReplayError as e:
                    raise ReplayError(f"{names[i]}: {e}") from None
                goals.append(seed)
            q, dq, f, rows, positions = _follow_chain([keypoints[i] for i in chain], [names[i] for i in chain],
                                                      q_prev, f_prev, goals, limits, speed, limit_fraction, mouth_m)
        qs.append(q)
        dqs.append(dq)
        fs.append(f)
        hand.append(positions)
        labels += [keypoints[chain[m]].label for m in rows]
        end = keypoints[last]
        hold = int(round(end.hold_s / dt))
        if hold:
            qs.append(np.repeat(goals[-1][None], hold, axis=0))
            dqs.append(np.zeros((hold, q_prev.size)))
            fs.append(np.full(hold, end.fingers))
            hand.append(np.repeat(positions[-1:], hold, axis=0))
            labels += [end.label] * hold
        q_prev, f_prev, first = goals[-1], end.fingers, last + 1
        pose_prev = np.asarray(ee_pose(q_prev), dtype=float)
    q_all = np.vstack(qs)
    n = q_all.shape[0]
    return JointTrajectory(run=run, task="", t_s=np.arange(n) * dt, q_rad=q_all, dq_rad_s=np.vstack(dqs),
                           fingers=np.concatenate(fs), primitive=np.full(n, -1, dtype=int),
                           ee_position_m=np.vstack(hand), label=tuple(labels))


def _follow_chain(points: list[KeyPoint], names: list[str], q_start: np.ndarray, f_start: float,
                  goals: list[np.ndarray], limits: SafetyLimits, speed: float, limit_fraction: float,
                  mouth_m: np.ndarray | None):
    """One chain of moves from rest through via points to rest, sampled at the control period: joint positions,
    velocities and fingers per row, each row's move, and the hand's positions."""
    from drivers.jaco.kinematics import ee_pose

    dt = limits.dt_s
    scales = [limit_fraction * (kp.speed if kp.speed is not None else speed) for kp in points]
    starts = [q_start, *goals[:-1]]
    f_from = [f_start, *[kp.fingers for kp in points[:-1]]]
    minimum = [abs(kp.fingers - f0) / (FINGERS_PER_S * s) for kp, f0, s in zip(points, f_from, scales)]
    zero = np.zeros_like(q_start)
    rest = [_move(a, zero, b, zero, limits, s, m).duration for a, b, s, m in zip(starts, goals, scales, minimum)]
    caps = [min(scales[k], scales[min(k + 1, len(points) - 1)]) * limits.speed_rad_s for k in range(len(points))]
    ends = _through_velocities(starts, goals, rest, caps)
    slow = np.ones(len(points))           # how much each move is slowed for the hand's speed limit
    for _ in range(_RETIMES):
        moves = []
        for k, (a, b, s, m) in enumerate(zip(starts, goals, scales, minimum)):
            v0 = zero if k == 0 else ends[k - 1] / max(slow[k - 1], slow[k])
            v1 = ends[k] / max(slow[k], slow[min(k + 1, len(points) - 1)])
            try:
                move = _move(a, v0, b, v1, limits, s, m)
            except ReplayError as e:
                raise ReplayError(f"{names[k]}: {e}") from None
            if not within_position_limits(move, limits):
                raise ReplayError(f"{names[k]}: the move there leaves the joint limits")
            moves.append(move)
        durations = np.array([m.duration for m in moves])
        ends_t = np.cumsum(durations)
        steps = max(1, int(math.ceil(ends_t[-1] / dt - 1e-9)))
        times = np.minimum(np.arange(1, steps + 1) * dt, ends_t[-1])
        rows = np.minimum(np.searchsorted(ends_t, times - 1e-12), len(moves) - 1)
        local = np.clip(times - (ends_t[rows] - durations[rows]), 0.0, durations[rows])
        q, dq = np.empty((steps, q_start.size)), np.empty((steps, q_start.size))
        for r in range(steps):
            q[r], dq[r], _ = moves[rows[r]].at_time(float(local[r]))
        positions = np.asarray(ee_pose(np.vstack([q_start[None], q]))[:, :3])
        hand_speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt
        allowed = limit_fraction * ee_speed_allowed(limits, positions[1:], mouth_m)
        over = hand_speed / np.maximum(allowed, 1e-9)
        ratios = np.array([over[rows == k].max(initial=0.0) for k in range(len(moves))])
        if np.all(ratios <= 1.0):
            share = np.where(durations[rows] > 0, local / np.maximum(durations[rows], 1e-12), 1.0)
            f0 = np.array(f_from)[rows]
            fingers = f0 + (np.array([kp.fingers for kp in points])[rows] - f0) * share
            return q, dq, fingers, rows, positions[1:]
        over_limit = ratios > 1.0
        slow = np.where(over_limit, slow * ratios * 1.05, slow)
        minimum = [d * r * 1.05 if o else m for d, r, o, m in zip(durations, ratios, over_limit, minimum)]
    worst = int(np.argmax(ratios))
    raise ReplayError(f"{names[worst]}: the hand's speed limit cannot be met on the way there")


STRAIGHT_STEP_M = 0.005      # the straight line's samples, at most this far apart ...
STRAIGHT_STEP_RAD = 0.02     # ... and turning at most this much
STRAIGHT_RAMP_S = 0.5        # a straight move's first timing speeds up and slows down over this (retiming then
                             # slows what the limits need): a slower ramp, as a minimum-jerk profile's, leaves a
                             # long move's first and last seconds almost still
STRAIGHT_TURN_RAD_S = 1.0    # the first timing's turning speed at the full profile


def _straight_move(pose_from: np.ndarray, q_from: np.ndarray, f_from: float, kp: KeyPoint, limits: SafetyLimits,
                   scale: float, mouth_m: np.ndarray | None):
    """From rest at `pose_from` to rest at the key point along a straight line, turning evenly, as a replay's path
    is made (controller.trajectory: IK sample by sample, retimed within `scale` of the profile, ruckig segments
    that keep to the line): joint positions, velocities, fingers and hand positions, one row per period after
    the start."""
    from scipy.spatial.transform import Rotation, Slerp

    goal = np.asarray(kp.pose, dtype=float)
    rotations = Rotation.from_quat(np.array([pose_from[3:7], goal[3:7]]))
    distance = float(np.linalg.norm(goal[:3] - pose_from[:3]))
    angle = float((rotations[1] * rotations[0].inv()).magnitude())
    # A first timing quicker than any limit allows, with smooth ramps and a steady middle; retiming only slows it
    # down, and judges accelerations over the keypoint interval of this timing, so where it slows the move much
    # the timing is made again over the duration the limits gave (else the ramps grow with the slowing).
    duration = max(distance / (scale * limits.ee_speed_m_s), angle / (scale * STRAIGHT_TURN_RAD_S),
                   abs(kp.fingers - f_from) / (FINGERS_PER_S * scale), 0.05)
    for _ in range(2):
        ramp = min(STRAIGHT_RAMP_S, duration / 3.0)
        # samples by the path's length: denser ones would let the IK's tolerance ripple read as jerk
        n = max(3, int(math.ceil(max(distance / STRAIGHT_STEP_M, angle / STRAIGHT_STEP_RAD, ramp / 0.05))) + 1)
        t = np.linspace(0.0, duration + ramp, n)
        speed = 0.5 - 0.5 * np.cos(np.pi * np.minimum(1.0, np.minimum(t, t[-1] - t) / ramp))
        s = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2)])
        s /= s[-1]
        poses = np.hstack([pose_from[:3] + s[:, None] * (goal[:3] - pose_from[:3]),
                           Slerp([0.0, 1.0], rotations)(s).as_quat()])
        q = joint_path(poses, q_from, t, limits)
        fingers = f_from + (kp.fingers - f_from) * s
        trajectory = path_trajectory(t, q, poses[:, :3], fingers, np.full(n, -1), limits, mouth_m, scale)
        if trajectory.t_s[-1] <= 1.2 * t[-1]:
            break
        duration = float(trajectory.t_s[-1]) - ramp
    return (trajectory.q_rad[1:], trajectory.dq_rad_s[1:], trajectory.fingers[1:], trajectory.ee_position_m[1:])
