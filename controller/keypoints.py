"""Key points: the seed paper's demonstration interface on the service. A teacher stores a few hand poses (with
the joystick, `wmra keypoints add`, or a file); the arm follows them, one ruckig state-to-state move from rest to
rest per key point, within the safety profile, and the motion can be recorded as a demonstration.

A key point file is a JSON list of objects: `pose` [x y z qx qy qz qw] (m, base frame), `fingers` 0 (open) .. 1
(closed), and optionally `hold_s` (still at the point, s), `speed` (a fraction of the safety profile) and `label`
(written as the recording's `phase` column). Pure numerics here; the loop streams the result (KeypointMotion).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.safety import SafetyLimits, ee_speed_allowed
from controller.trajectory import JointTrajectory, ReplayError, joint_path, within_position_limits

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

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"pose": [float(v) for v in self.pose], "fingers": float(self.fingers),
                               "hold_s": float(self.hold_s), "label": self.label}
        if self.speed is not None:
            out["speed"] = float(self.speed)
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
    unknown = sorted(set(data) - {"pose", "fingers", "hold_s", "speed", "label"})
    if unknown:
        raise ValueError(f"{where}: unknown field {unknown[0]!r} (known: pose, fingers, hold_s, speed, label)")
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
    return KeyPoint(p, fingers, hold, speed, label)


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

def _rest_to_rest(q0: np.ndarray, q1: np.ndarray, limits: SafetyLimits, scale: float, minimum_s: float):
    """A ruckig state-to-state move from rest at q0 to rest at q1 (never waypoints)."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    n = q0.size
    inp = InputParameter(n)
    inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
    inp.current_velocity = inp.current_acceleration = inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity = (scale * limits.speed_rad_s).tolist()
    inp.max_acceleration = (scale * limits.accel_rad_s2).tolist()
    inp.max_jerk = (scale * limits.jerk_rad_s3).tolist()
    inp.minimum_duration = float(minimum_s)
    trajectory = Trajectory(n)
    result = Ruckig(n).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise ReplayError(f"ruckig found no move ({result})")
    return trajectory


def _sample(trajectory, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities at dt, 2 dt, ... up to the end (the end itself included)."""
    steps = max(1, int(math.ceil(trajectory.duration / dt - 1e-9)))
    q, dq = [], []
    for k in range(1, steps + 1):
        p, v, _ = trajectory.at_time(min(k * dt, trajectory.duration))
        q.append(p)
        dq.append(v)
    return np.array(q), np.array(dq)


def follow_trajectory(keypoints: Sequence[KeyPoint], q_start_rad: np.ndarray, fingers_start: float,
                      limits: SafetyLimits, speed: float, run: str, mouth_m: np.ndarray | None = None,
                      limit_fraction: float = 0.9) -> JointTrajectory:
    """The arm's joint trajectory through `keypoints` from rest at `q_start_rad`: per key point the IK of its pose
    (seeded from the previous one), a ruckig move from rest to rest within `speed` (or the point's own) times
    `limit_fraction` of the safety profile's joint speeds, accelerations and jerks, slowed until the hand stays
    under its speed limit (slower near the mouth), the fingers moving with it (never faster than FINGERS_PER_S
    at that speed), then the point's hold. Rows at the safety profile's period; `label` per row. ReplayError
    names the key point that cannot be followed."""
    from drivers.jaco.kinematics import ee_pose

    dt = limits.dt_s
    q_prev = np.asarray(q_start_rad, dtype=float).copy()
    f_prev = float(np.clip(fingers_start, 0.0, 1.0))
    qs, dqs, fs, labels = [q_prev[None]], [np.zeros((1, q_prev.size))], [np.array([f_prev])], [""]
    hand = [np.asarray(ee_pose(q_prev)[:3])[None]]
    for i, kp in enumerate(keypoints):
        where = f"key point {i + 1}" + (f" ({kp.label})" if kp.label else "")
        scale = limit_fraction * (kp.speed if kp.speed is not None else speed)
        try:
            q_goal = joint_path(np.asarray(kp.pose, float)[None], q_prev, np.zeros(1), limits)[0]
        except ReplayError as e:
            raise ReplayError(f"{where}: {e}".replace(" at t = 0.00 s", "")) from None
        minimum = abs(kp.fingers - f_prev) / (FINGERS_PER_S * scale)
        for _ in range(_RETIMES):
            trajectory = _rest_to_rest(q_prev, q_goal, limits, scale, minimum)
            if not within_position_limits(trajectory, limits):
                raise ReplayError(f"{where}: the move there leaves the joint limits")
            q, dq = _sample(trajectory, dt)
            positions = np.array([ee_pose(row)[:3] for row in np.vstack([q_prev[None], q])])
            hand_speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt
            allowed = limit_fraction * ee_speed_allowed(limits, positions[1:], mouth_m)
            ratio = float(np.max(hand_speed / np.maximum(allowed, 1e-9))) if hand_speed.size else 0.0
            if ratio <= 1.0:
                break
            minimum = trajectory.duration * ratio * 1.05
        else:
            raise ReplayError(f"{where}: the hand's speed limit cannot be met on the way there")
        share = np.arange(1, q.shape[0] + 1) / q.shape[0]
        qs.append(q)
        dqs.append(dq)
        fs.append(f_prev + (kp.fingers - f_prev) * share)
        hand.append(positions[1:])
        labels += [kp.label] * q.shape[0]
        hold = int(round(kp.hold_s / dt))
        if hold:
            qs.append(np.repeat(q_goal[None], hold, axis=0))
            dqs.append(np.zeros((hold, q_goal.size)))
            fs.append(np.full(hold, kp.fingers))
            hand.append(np.repeat(positions[-1:], hold, axis=0))
            labels += [kp.label] * hold
        q_prev, f_prev = q_goal, kp.fingers
    q_all = np.vstack(qs)
    ee = np.vstack(hand)
    n = q_all.shape[0]
    return JointTrajectory(run=run, task="", t_s=np.arange(n) * dt, q_rad=q_all, dq_rad_s=np.vstack(dqs),
                           fingers=np.concatenate(fs), primitive=np.full(n, -1, dtype=int), ee_position_m=ee,
                           label=tuple(labels))
