"""The one way motion reaches the arm: every joint velocity target through `safety.filter_velocity`, whose own state
(the velocity and acceleration last sent) this keeps, and every finger target through `safety.filter_fingers`."""

from __future__ import annotations

from typing import Callable

import numpy as np

from controller import safety
from drivers.base import ArmDriver, ArmState


class FilteredOutput:
    """What the loop sends, filtered. `command` is the motion's latest target, `sent` what went to the arm,
    `limited` the filter's rules that changed it (all three published with the state)."""

    def __init__(self, driver: ArmDriver, limits: safety.SafetyLimits) -> None:
        self.driver = driver
        self.limits = limits
        n = limits.speed_rad_s.shape[0]
        self.command = np.zeros(n)
        self.sent = np.zeros(n)
        self._accel = np.zeros(n)
        self.limited: tuple[str, ...] = ()
        self._fingers_sent: np.ndarray | None = None
        self.finger_errors = 0

    def reset(self) -> None:
        """The filter starts again from rest (after a stop of the driver, an e-stop, a fault)."""
        self.sent = np.zeros_like(self.sent)
        self._accel = np.zeros_like(self.sent)

    def hold(self, target: np.ndarray) -> None:
        """Nothing goes out (a mode that never moves): the target is only recorded."""
        self.command = target
        self.limited = ()

    def moving(self) -> bool:
        return bool(np.any(self.sent != 0))

    def send(self, state: ArmState, target: np.ndarray, fingers: np.ndarray | None,
             jacobian: Callable[[], np.ndarray], mouth_m: np.ndarray | None) -> None:
        """Filter and send. From rest with a zero target nothing is sent. Raises what the driver's
        send_joint_velocity raised (the loop faults); a failed finger command is counted and dropped."""
        self.command = target
        if fingers is not None:
            self._send_fingers(state, fingers)
        if not self.moving() and not np.any(target != 0):
            self.limited = ()
            return
        pose = np.asarray(state.ee_pose, float)
        result = safety.filter_velocity(self.limits, np.asarray(state.q_rad, float), pose[:3], jacobian()[:3],
                                        target, self.sent, self._accel, mouth_m)
        self.limited = result.limited
        self.driver.send_joint_velocity(result.dq_rad_s)
        self.sent, self._accel = result.dq_rad_s, result.ddq_rad_s2

    def at_rest(self, state: ArmState, threshold_rad_s: float) -> bool:
        """Both the command and the measured joint speeds under the threshold: the filter is then set to rest."""
        if np.all(np.abs(self.sent) < threshold_rad_s) and np.all(np.abs(np.asarray(state.dq_rad_s)) < threshold_rad_s):
            self.reset()
            return True
        return False

    def _send_fingers(self, state: ArmState, fingers: np.ndarray) -> None:
        f = safety.filter_fingers(fingers, np.asarray(state.fingers, float))
        if self._fingers_sent is None or np.max(np.abs(f - self._fingers_sent)) > 1e-3:
            try:
                self.driver.send_fingers(f)
            except Exception:  # noqa: BLE001 - never raises by contract
                self.finger_errors += 1
            self._fingers_sent = f
