"""The JACO firmware's command semantics, as the simulated arm's reference generator (pure: no pybullet).

Every control period (10 ms on the JACO) the firmware turns the latest command into a joint reference (q, dq)
that the motors track, as docs/reference.md, section 3 describes:
- A velocity command holds until the next one; with no new command within `command_timeout_s` the reference
  decelerates to rest (the watchdog the real host API lacks and the controller relies on).
- Velocities are capped at the hardware maxima (scaled together, so the direction of motion is kept) and changed
  at most by the acceleration limit per period (again scaled together).
- Bounded joints brake so they come to rest exactly at their position limit: the speed towards a limit at
  distance s is at most sqrt(2 a s), the braking curve of constant deceleration a.
- A position motion (and homing) moves along the straight line in joint space at the default speed, all joints
  arriving together, braking on the same sqrt(2 a s) curve.
- Stops: soft decelerates at the acceleration limit, quick at QUICK_STOP_DECEL_FACTOR times it (an assumption:
  Kinova documents no figure), emergency sets the reference velocity to zero at once and holds the measured
  position, dropping any motion. None of them moves the fingers.
- Fingers move towards their target at 1/finger_close_time_s of full travel per second (about 1 s to close).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.base import ControlMode, JointLimits, StopKind

QUICK_STOP_DECEL_FACTOR = 4.0
POSITION_REACHED_RAD = 1e-4


@dataclass(frozen=True)
class FirmwareTiming:
    control_period_s: float = 0.01
    command_timeout_s: float = 0.1
    finger_close_time_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("control_period_s", "command_timeout_s", "finger_close_time_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"sim {name} must be a positive number of seconds, got {value!r}")


def _scale_to_box(v: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Scale v uniformly so that |v_i| <= bound_i for all i (direction kept)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.max(np.where(bound > 0, np.abs(v) / bound, np.where(v != 0, np.inf, 0.0)))
    return v if ratio <= 1.0 else v / ratio


class Firmware:
    """Reference generator for `dof` joints and `n_fingers` fingers. Call `tick(now_s)` once per control period;
    read `q_ref`, `dq_ref` and `finger_ref` (0 open .. 1 closed) after it."""

    def __init__(self, limits: JointLimits, n_fingers: int, timing: FirmwareTiming, q_start_rad: np.ndarray,
                 fingers_start: np.ndarray | None = None) -> None:
        self.limits = limits
        self.timing = timing
        self.dof = len(limits.lower_rad)
        self.q_ref = np.array(q_start_rad, dtype=float)
        self.dq_ref = np.zeros(self.dof)
        self.finger_ref = np.zeros(n_fingers) if fingers_start is None else np.array(fingers_start, dtype=float)
        self.finger_target = self.finger_ref.copy()
        self.mode = ControlMode.IDLE
        self.watchdog_stops = 0          # how often the command timeout stopped a velocity command
        self._velocity_cmd = np.zeros(self.dof)
        self._velocity_stamp_s = -np.inf
        self._position_target: np.ndarray | None = None
        self._stop_decel = np.array(limits.accel_max_rad_s2, dtype=float)

    # -- commands ----------------------------------------------------------------------------------------------
    def command_velocity(self, dq_rad_s: np.ndarray, now_s: float) -> None:
        self._velocity_cmd = _scale_to_box(np.asarray(dq_rad_s, dtype=float), self.limits.speed_max_rad_s)
        self._velocity_stamp_s = now_s
        self._position_target = None
        self.mode = ControlMode.JOINT_VELOCITY

    def command_position(self, q_rad: np.ndarray) -> None:
        self._position_target = np.array(q_rad, dtype=float)
        self.mode = ControlMode.JOINT_POSITION

    def command_fingers(self, target: np.ndarray) -> None:
        self.finger_target = np.clip(np.asarray(target, dtype=float), 0.0, 1.0)

    def stop(self, kind: StopKind, q_measured_rad: np.ndarray | None = None) -> None:
        self._position_target = None
        self._velocity_cmd = np.zeros(self.dof)
        self._velocity_stamp_s = -np.inf
        self.finger_target = self.finger_ref.copy()
        accel = np.array(self.limits.accel_max_rad_s2, dtype=float)
        if kind is StopKind.EMERGENCY:
            self.dq_ref = np.zeros(self.dof)
            if q_measured_rad is not None:
                self.q_ref = np.array(q_measured_rad, dtype=float)
            self.mode = ControlMode.IDLE
            return
        self._stop_decel = accel * (QUICK_STOP_DECEL_FACTOR if kind is StopKind.QUICK else 1.0)
        self.mode = ControlMode.STOPPING if np.any(self.dq_ref != 0) else ControlMode.IDLE

    def hold(self, q_measured_rad: np.ndarray, fingers_measured: np.ndarray) -> None:
        """Take the measured state as the reference, at rest (after connect or reconnect: never move by itself)."""
        self.q_ref = np.array(q_measured_rad, dtype=float)
        self.dq_ref = np.zeros(self.dof)
        self.finger_ref = np.clip(np.array(fingers_measured, dtype=float), 0.0, 1.0)
        self.finger_target = self.finger_ref.copy()
        self._position_target = None
        self._velocity_cmd = np.zeros(self.dof)
        self._velocity_stamp_s = -np.inf
        self.mode = ControlMode.IDLE

    # -- one control period ------------------------------------------------------------------------------------
    def _desired_velocity(self, now_s: float) -> np.ndarray:
        lim = self.limits
        if self.mode is ControlMode.JOINT_VELOCITY:
            if now_s - self._velocity_stamp_s <= self.timing.command_timeout_s + 1e-9:
                return self._velocity_cmd
            self.watchdog_stops += 1
            self._velocity_cmd = np.zeros(self.dof)
            self._stop_decel = np.array(lim.accel_max_rad_s2, dtype=float)
            self.mode = ControlMode.STOPPING
            return np.zeros(self.dof)
        if self.mode is ControlMode.JOINT_POSITION and self._position_target is not None:
            error = self._position_target - self.q_ref
            dt = self.timing.control_period_s
            # Per joint: the default speed, the braking curve, and no overshoot within one period.
            cap = np.minimum(lim.speed_default_rad_s, np.sqrt(2.0 * lim.accel_max_rad_s2 * np.abs(error)))
            cap = np.minimum(cap, np.abs(error) / dt)
            return _scale_to_box(error * 1e9, cap) if np.any(error != 0) else np.zeros(self.dof)
        return np.zeros(self.dof)

    def tick(self, now_s: float) -> None:
        lim, dt = self.limits, self.timing.control_period_s
        v_des = self._desired_velocity(now_s)
        # Bounded joints: never faster towards a limit than the braking curve allows.
        room_up = np.where(np.isfinite(lim.upper_rad), np.maximum(lim.upper_rad - self.q_ref, 0.0), np.inf)
        room_down = np.where(np.isfinite(lim.lower_rad), np.maximum(self.q_ref - lim.lower_rad, 0.0), np.inf)
        v_des = np.clip(v_des, -np.sqrt(2.0 * lim.accel_max_rad_s2 * room_down),
                        np.sqrt(2.0 * lim.accel_max_rad_s2 * room_up))
        decel = self._stop_decel if self.mode is ControlMode.STOPPING else np.asarray(lim.accel_max_rad_s2)
        dv = _scale_to_box(v_des - self.dq_ref, decel * dt)
        self.dq_ref = self.dq_ref + dv
        q_next = self.q_ref + self.dq_ref * dt
        clamped = np.clip(q_next, lim.lower_rad, lim.upper_rad)
        self.dq_ref = np.where(clamped != q_next, 0.0, self.dq_ref)
        self.q_ref = clamped

        if self.mode is ControlMode.JOINT_POSITION and self._position_target is not None:
            if np.max(np.abs(self._position_target - self.q_ref)) < POSITION_REACHED_RAD and \
                    np.max(np.abs(self.dq_ref)) < 1e-3:
                self.q_ref = np.clip(self._position_target, lim.lower_rad, lim.upper_rad)
                self.dq_ref = np.zeros(self.dof)
                self._position_target = None
                self.mode = ControlMode.IDLE
        elif self.mode is ControlMode.STOPPING and not np.any(self.dq_ref):
            self.mode = ControlMode.IDLE

        step = dt / self.timing.finger_close_time_s
        self.finger_ref = self.finger_ref + np.clip(self.finger_target - self.finger_ref, -step, step)

    @property
    def moving(self) -> bool:
        return self.mode in (ControlMode.JOINT_VELOCITY, ControlMode.JOINT_POSITION, ControlMode.STOPPING) or \
            bool(np.any(self.finger_ref != self.finger_target))
