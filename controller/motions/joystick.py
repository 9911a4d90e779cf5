"""Teleoperation: the joystick's door to the loop (`JoystickInput`) and its motion (`JoystickMotion`: the latest
twist as joint velocities by damped least squares, and the finger rate)."""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from controller.api.messages import JoystickCommand
from controller.inbox import Mailbox
from controller.modes import Mode
from controller.motions.motion import Jacobian, Motion
from controller.teleop import joint_velocity_from_twist
from drivers.base import ArmState


class JoystickInput:
    """A size-one mailbox of joystick commands with their arrival times (a newer command replaces an unread one:
    stale commands are dropped, never queued), and the rule that after a stop, an e-stop or a fault a joystick
    still held must return to neutral (or go silent for `timeout_s`) before it moves the arm again: a stuck key
    never restarts a motion. `active`: above any of the preempt thresholds (m/s, rad/s, 1/s)."""

    def __init__(self, timeout_s: float, preempt: tuple[float, float, float],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = timeout_s
        self.preempt = preempt
        self.clock = clock
        self.neutral_needed = False
        self.ignored = 0          # commands that arrived in a mode that does not accept them, or not at neutral
        self._mailbox = Mailbox()
        self._arrival = -math.inf

    @property
    def dropped(self) -> int:
        return self._mailbox.dropped

    def offer(self, command: JoystickCommand) -> None:
        """Any thread."""
        self._mailbox.put((command, self.clock()))

    def take(self, accepted: bool) -> tuple[JoystickCommand, float, bool] | None:
        """The loop thread, once per period (`accepted`: the mode takes joystick input): the newest command, its
        arrival time and whether it is active, if it may drive the arm."""
        item = self._mailbox.take()
        if item is None:
            return None
        command, arrived = item
        previous, self._arrival = self._arrival, arrived
        if not accepted:
            self.ignored += 1
            return None
        linear, angular, fingers = command.magnitude()
        active = linear > self.preempt[0] or angular > self.preempt[1] or fingers > self.preempt[2]
        if self.neutral_needed:
            if active and arrived - previous <= self.timeout_s:
                self.ignored += 1
                return None
            self.neutral_needed = False
        return command, arrived, active


class JoystickMotion(Motion):
    """Follows the last joystick command the loop took; `silent_for` tells the watchdog how old it is."""

    modes = frozenset({Mode.TEACHING, Mode.RECORDING})

    def __init__(self, damping: float, period_s: float) -> None:
        self.damping = damping
        self.period_s = period_s
        self.command: JoystickCommand | None = None
        self.arrived = -math.inf
        self.owner: str | None = None     # client id of the joystick that owns the motion
        self._finger_target: np.ndarray | None = None

    def take(self, command: JoystickCommand, arrived: float) -> None:
        self.command, self.arrived = command, arrived
        if command.client is not None:
            self.owner = command.client

    def silent_for(self, now: float) -> float:
        return now - self.arrived

    def target(self, state: ArmState, now: float, jacobian: Jacobian) -> tuple[np.ndarray, np.ndarray | None]:
        command = self.command
        dq = joint_velocity_from_twist(jacobian(), command.linear_m_s, command.angular_rad_s, self.damping)
        fingers = None
        if command.fingers_1_s != 0.0:
            base = self._finger_target if self._finger_target is not None else np.asarray(state.fingers, float)
            fingers = np.clip(base + command.fingers_1_s * self.period_s, 0.0, 1.0)
            self._finger_target = fingers
        return dq, fingers
