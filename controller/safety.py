"""The one safety filter every joint-velocity command passes before it reaches the driver.

`filter_velocity` is a pure function of the arm's state and the requested joint velocity. It works in two stages:

1. Smoothing (comfort): from the last sent velocity and acceleration towards the requested velocity within the
   joint acceleration and jerk limits, with ruckig's velocity interface (a state-to-state problem: never
   waypoints), each joint on its own time-optimal profile. The speed limits (a, c below) scale the
   target first, so smoothing converges on an allowed velocity in the commanded direction.
2. Hard limits (safety), applied to the smoothed result in this order, each one only shrinking the command so
   that none undoes another, and all of them winning over smoothness:
   a. joint speed within the active user profile (uniform scaling, keeps the direction);
   b. joint position limits with a margin: towards a limit a joint may move at most sqrt(2 a d) and d / dt,
      with d the distance left to (limit - margin); past the margin only away from the limit (per joint);
   c. end-effector speed at most `ee_speed_m_s`, tapering to `face_speed_m_s` within `face_radius_m` of the
      user's mouth: v_max(d) = sqrt(face_speed^2 + 2 a_c (d - r)), capped at ee_speed (so the arm has slowed to
      the face speed by the time it enters the face zone, decelerating at the Cartesian acceleration a_c);
      with no mouth point known, the face speed applies everywhere;
   d. workspace box and keep-out boxes: the end effector's straight-line path over a look-ahead horizon
      (one period plus the time to brake from full speed at a_c) must stay inside the workspace and outside every
      keep-out box; the command is scaled down to the largest fraction that does (slab-method segment clipping).
      Where the arm is already outside the workspace or inside a keep-out box, only motion that does not
      deepen the violation passes.

A command that is not a finite vector of the right size is replaced by zero (and reported as `invalid`).
Stopping is never limited by the hard limits (zero always passes them). The e-stop does not use this filter:
the loop sends zero at once and tells the driver to stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from drivers.base import ArmInfo

# Names of the rules, as reported in `FilterResult.limited` and on the state topic.
INVALID = "invalid"
ACCELERATION = "acceleration"
JOINT_SPEED = "joint_speed"
JOINT_POSITION = "joint_position"
EE_SPEED = "ee_speed"
FACE_SPEED = "face_speed"
WORKSPACE = "workspace"
KEEP_OUT = "keep_out"

_EPS = 1e-12


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the robot base frame (m)."""

    lower_m: np.ndarray
    upper_m: np.ndarray

    @classmethod
    def from_list(cls, values: Sequence[float], where: str) -> "Box":
        if len(values) != 6 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise ValueError(f"{where}: a box is [xmin, ymin, zmin, xmax, ymax, zmax] in metres, got {values!r}")
        lower, upper = np.array(values[:3], dtype=float), np.array(values[3:], dtype=float)
        if np.any(lower >= upper):
            raise ValueError(f"{where}: box {values!r} has a min not below its max")
        return cls(lower, upper)

    def contains(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self.lower_m) and np.all(p <= self.upper_m))


@dataclass(frozen=True)
class SafetyLimits:
    """Everything the filter enforces, in SI units. `lower_rad`/`upper_rad` already include the margin."""

    dt_s: float
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    speed_rad_s: np.ndarray
    accel_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray
    ee_speed_m_s: float
    face_speed_m_s: float
    face_radius_m: float
    cartesian_accel_m_s2: float
    workspace: Box
    keep_out: tuple[Box, ...] = field(default_factory=tuple)

    @property
    def lookahead_s(self) -> float:
        return self.dt_s + self.ee_speed_m_s / self.cartesian_accel_m_s2


def limits_from_config(safety, info: ArmInfo, rate_hz: float) -> SafetyLimits:
    """SafetyLimits from the `[safety]` settings (`controller.settings.SafetySettings`) and the arm's own limits;
    refuses a profile above the hardware's."""
    n = info.dof
    hw = info.limits

    def per_joint(key: str, scale: float) -> np.ndarray:
        values = getattr(safety, key)
        if len(values) != n or not all(isinstance(v, (int, float)) and v > 0 for v in values):
            raise ValueError(f"[safety] {key}: needs {n} positive numbers, got {values!r}")
        return np.array(values, dtype=float) * scale

    deg = math.pi / 180.0
    speed = per_joint("joint_speed_deg_s", deg)
    over = np.nonzero(speed > hw.speed_max_rad_s + 1e-9)[0]
    if over.size:
        i = int(over[0])
        raise ValueError(f"[safety] joint_speed_deg_s: joint {i + 1} at {speed[i] / deg:g} deg/s exceeds the "
                         f"arm's maximum {hw.speed_max_rad_s[i] / deg:g} deg/s")
    accel = per_joint("joint_accel_deg_s2", deg)
    over = np.nonzero(accel > hw.accel_max_rad_s2 + 1e-9)[0]
    if over.size:
        i = int(over[0])
        raise ValueError(f"[safety] joint_accel_deg_s2: joint {i + 1} exceeds the arm's maximum "
                         f"{hw.accel_max_rad_s2[i] / deg:g} deg/s^2")
    jerk = per_joint("joint_jerk_deg_s3", deg)
    margin = float(safety.joint_margin_deg) * deg
    if margin < 0:
        raise ValueError("[safety] joint_margin_deg must not be negative")
    lower = np.where(np.isfinite(hw.lower_rad), hw.lower_rad + margin, -np.inf)
    upper = np.where(np.isfinite(hw.upper_rad), hw.upper_rad - margin, np.inf)
    for key in ("ee_speed_max_m_s", "face_speed_max_m_s", "face_radius_m", "cartesian_accel_m_s2"):
        if not getattr(safety, key) > 0:
            raise ValueError(f"[safety] {key} must be positive")
    if safety.face_speed_max_m_s > safety.ee_speed_max_m_s:
        raise ValueError("[safety] face_speed_max_m_s must not exceed ee_speed_max_m_s")
    workspace = Box.from_list(safety.workspace, "[safety] workspace")
    keep_out = tuple(Box.from_list(b, f"[safety] keep_out[{i}]") for i, b in enumerate(safety.keep_out))
    if not rate_hz > 0:
        raise ValueError("control rate must be positive")
    return SafetyLimits(dt_s=1.0 / rate_hz, lower_rad=lower, upper_rad=upper, speed_rad_s=speed,
                        accel_rad_s2=accel, jerk_rad_s3=jerk,
                        ee_speed_m_s=float(safety.ee_speed_max_m_s),
                        face_speed_m_s=float(safety.face_speed_max_m_s),
                        face_radius_m=float(safety.face_radius_m),
                        cartesian_accel_m_s2=float(safety.cartesian_accel_m_s2),
                        workspace=workspace, keep_out=keep_out)


@dataclass(frozen=True)
class FilterResult:
    dq_rad_s: np.ndarray        # what may be sent
    ddq_rad_s2: np.ndarray      # the acceleration state at the end of the period (the next call's `ddq_prev`)
    limited: tuple[str, ...]    # the rules that changed the command


def _smooth(limits: SafetyLimits, dq_target: np.ndarray, dq_prev: np.ndarray, ddq_prev: np.ndarray,
            limited: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """One period of ruckig's velocity interface (state-to-state, no waypoints): the time-optimal, jerk- and
    acceleration-limited move from the last sent velocity and acceleration to the target velocity, each joint on
    its own time-optimal profile (time synchronisation lets a joint overshoot its target velocity, which a stop
    must never do)."""
    from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

    n = dq_target.shape[0]
    inp = InputParameter(n)
    inp.control_interface = ControlInterface.Velocity
    inp.synchronization = Synchronization.No
    inp.current_position = [0.0] * n
    inp.current_velocity = dq_prev.tolist()
    inp.current_acceleration = np.clip(ddq_prev, -limits.accel_rad_s2, limits.accel_rad_s2).tolist()
    inp.target_velocity = dq_target.tolist()
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = [1e3] * n  # unused by the velocity interface; speed is a hard limit below
    inp.max_acceleration = limits.accel_rad_s2.tolist()
    inp.max_jerk = limits.jerk_rad_s3.tolist()
    trajectory = Trajectory(n)
    try:
        result = Ruckig(n).calculate(inp, trajectory)
    except RuntimeError:  # ruckig.RuckigError: numerically unsolvable input
        result = None
    if result not in (Result.Working, Result.Finished):
        # Not expected with valid limits; fall back to an acceleration-limited step (never faster).
        limited.append(ACCELERATION)
        step = np.clip(dq_target - dq_prev, -limits.accel_rad_s2 * limits.dt_s, limits.accel_rad_s2 * limits.dt_s)
        return dq_prev + step, step / limits.dt_s
    if trajectory.duration <= limits.dt_s:
        return dq_target.copy(), np.zeros(n)
    limited.append(ACCELERATION)
    _, velocity, acceleration = trajectory.at_time(limits.dt_s)
    dq, ddq = np.array(velocity, dtype=float), np.array(acceleration, dtype=float)
    # Stopping wins over comfort: a joint never speeds away from its target while its acceleration unwinds.
    away = (dq - dq_prev) * (dq_target - dq_prev) < 0
    return np.where(away, dq_prev, dq), np.where(away, 0.0, ddq)


def face_speed_allowed(limits: SafetyLimits, distance_m):
    """The end-effector speed allowed at `distance_m` (a float or an array) from the mouth: the face speed within
    the face radius, rising outside it as fast as the Cartesian acceleration allows, up to the end-effector limit."""
    excess = np.maximum(distance_m - limits.face_radius_m, 0.0)
    return np.minimum(np.sqrt(limits.face_speed_m_s ** 2 + 2.0 * limits.cartesian_accel_m_s2 * excess),
                      limits.ee_speed_m_s)


def ee_speed_allowed(limits: SafetyLimits, positions_m: np.ndarray, mouth_m: np.ndarray | None) -> np.ndarray:
    """`face_speed_allowed` at each position (N, 3), its distance taken one period's travel closer than the position
    (a command holds for that period). Where the face is unknown it could be anywhere: the face speed applies."""
    positions_m = np.atleast_2d(np.asarray(positions_m, float))
    if mouth_m is None:
        return np.full(positions_m.shape[0], limits.face_speed_m_s)
    return face_speed_allowed(limits, np.linalg.norm(positions_m - mouth_m, axis=1) - limits.ee_speed_m_s * limits.dt_s)


def _segment_inside_fraction(box: Box, p: np.ndarray, d: np.ndarray) -> float:
    """Largest f in [0, 1] such that p + t d stays inside `box` for t in [0, f] (p inside); if p is outside,
    1 when d does not move further out on any violated axis, else 0."""
    f = 1.0
    for k in range(3):
        lo, hi = box.lower_m[k], box.upper_m[k]
        if p[k] < lo or p[k] > hi:
            if (p[k] < lo and d[k] < 0) or (p[k] > hi and d[k] > 0):
                return 0.0
            continue
        if d[k] > _EPS:
            f = min(f, (hi - p[k]) / d[k])
        elif d[k] < -_EPS:
            f = min(f, (lo - p[k]) / d[k])
    return max(0.0, f)


def _segment_outside_fraction(box: Box, p: np.ndarray, d: np.ndarray) -> float:
    """Largest f in [0, 1] such that p + t d stays out of `box` for t in [0, f); inside already: 1 if d does not
    deepen the penetration (moves towards the nearest face or along it), else 0."""
    if box.contains(p):
        depth_lo = p - box.lower_m
        depth_hi = box.upper_m - p
        k_lo, k_hi = int(np.argmin(depth_lo)), int(np.argmin(depth_hi))
        if depth_lo[k_lo] <= depth_hi[k_hi]:
            return 1.0 if d[k_lo] <= 0 else 0.0
        return 1.0 if d[k_hi] >= 0 else 0.0
    t_enter, t_exit = 0.0, 1.0
    for k in range(3):
        lo, hi = box.lower_m[k], box.upper_m[k]
        if abs(d[k]) <= _EPS:
            if p[k] < lo or p[k] > hi:
                return 1.0  # parallel to this slab and outside it: never enters
            continue
        t0, t1 = (lo - p[k]) / d[k], (hi - p[k]) / d[k]
        if t0 > t1:
            t0, t1 = t1, t0
        t_enter, t_exit = max(t_enter, t0), min(t_exit, t1)
        if t_enter > t_exit:
            return 1.0
    return max(0.0, min(1.0, t_enter))


def _speed_scale(limits: SafetyLimits, dq: np.ndarray, jacobian_linear: np.ndarray, ee_position_m: np.ndarray,
                 mouth_m: np.ndarray | None) -> tuple[float, str | None]:
    """The uniform factor (<= 1) that brings `dq` within the joint-speed profile and the end-effector speed limit
    (slower near the face), and the rule that set it."""
    scale, rule = 1.0, None
    peak = float(np.max(np.abs(dq) / limits.speed_rad_s))
    if peak > 1.0:
        scale, rule = 1.0 / peak, JOINT_SPEED
    # (ee_speed_allowed for one position, without its array overhead: this runs every period)
    if mouth_m is None:
        speed_max = limits.face_speed_m_s
    else:
        distance = float(np.linalg.norm(ee_position_m - mouth_m)) - limits.ee_speed_m_s * limits.dt_s
        speed_max = float(face_speed_allowed(limits, distance))
    ee_rule = FACE_SPEED if speed_max < limits.ee_speed_m_s else EE_SPEED
    speed = float(np.linalg.norm(jacobian_linear @ dq)) * scale
    if speed > speed_max:
        scale, rule = scale * speed_max / speed, ee_rule
    return scale, rule


def filter_velocity(limits: SafetyLimits, q_rad: np.ndarray, ee_position_m: np.ndarray,
                    jacobian_linear: np.ndarray, dq_target: np.ndarray, dq_prev: np.ndarray,
                    ddq_prev: np.ndarray, mouth_m: np.ndarray | None) -> FilterResult:
    """Filter one joint-velocity command (see the module docstring for the rules and their order).

    `jacobian_linear` (3 x n) maps joint velocity to the end effector's linear velocity at `q_rad`;
    `dq_prev`/`ddq_prev` are the velocity and acceleration sent last period; `mouth_m` the user's mouth point
    (None: unknown, so the face speed limit applies everywhere)."""
    limited: list[str] = []
    n = limits.speed_rad_s.shape[0]
    target = np.asarray(dq_target, dtype=float)
    if target.shape != (n,) or not np.all(np.isfinite(target)):
        limited.append(INVALID)
        target = np.zeros(n)
    dq_prev = np.where(np.isfinite(dq_prev), dq_prev, 0.0)
    ddq_prev = np.where(np.isfinite(ddq_prev), ddq_prev, 0.0)

    # The speed limits shape the target first, so that smoothing converges on an allowed velocity instead of
    # pushing against the limit (and so that a scaled command keeps its direction).
    scale, rule = _speed_scale(limits, target, jacobian_linear, ee_position_m, mouth_m)
    if rule is not None:
        target = target * scale
        limited.append(rule)

    dq, ddq = _smooth(limits, target, dq_prev, ddq_prev, limited)
    smoothed = dq

    # a + c. joint speed and end-effector speed, again on what will be sent (uniform scaling)
    scale, rule = _speed_scale(limits, dq, jacobian_linear, ee_position_m, mouth_m)
    if rule is not None:
        dq = dq * scale
        limited.append(rule)

    # b. joint position limits (per joint)
    accel = limits.accel_rad_s2
    room_up = limits.upper_rad - q_rad
    room_down = q_rad - limits.lower_rad
    with np.errstate(invalid="ignore"):
        v_up = np.where(room_up > 0, np.minimum(np.sqrt(2 * accel * np.maximum(room_up, 0)),
                                                room_up / limits.dt_s), 0.0)
        v_down = np.where(room_down > 0, np.minimum(np.sqrt(2 * accel * np.maximum(room_down, 0)),
                                                    room_down / limits.dt_s), 0.0)
    v_up = np.where(np.isfinite(limits.upper_rad), v_up, np.inf)
    v_down = np.where(np.isfinite(limits.lower_rad), v_down, np.inf)
    clipped = np.clip(dq, -v_down, v_up)
    if np.any(clipped != dq):
        limited.append(JOINT_POSITION)
        dq = clipped

    # d. zones, along the look-ahead path
    v_ee = jacobian_linear @ dq
    if np.any(v_ee != 0):
        path = v_ee * limits.lookahead_s
        f = _segment_inside_fraction(limits.workspace, ee_position_m, path)
        rule = WORKSPACE
        for box in limits.keep_out:
            g = _segment_outside_fraction(box, ee_position_m, path)
            if g < f:
                f, rule = g, KEEP_OUT
        if f < 1.0:
            dq = dq * f
            limited.append(rule)

    # The acceleration state for the next period: ruckig's own where no hard limit intervened, else what the
    # hard limit made of the period.
    if not np.array_equal(dq, smoothed):
        ddq = np.clip((dq - dq_prev) / limits.dt_s, -limits.accel_rad_s2, limits.accel_rad_s2)
    return FilterResult(dq, ddq, tuple(dict.fromkeys(limited)))


def filter_fingers(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Finger targets clipped to 0 (open) .. 1 (closed); a non-finite target holds the current position."""
    target = np.asarray(target, dtype=float)
    if target.shape != np.shape(current) or not np.all(np.isfinite(target)):
        return np.asarray(current, dtype=float).copy()
    return np.clip(target, 0.0, 1.0)
