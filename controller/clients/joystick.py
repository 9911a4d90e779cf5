"""The terminal teleoperation client of `wmra joystick`, Kinova style (translation, wrist, fingers modes).

Terminals report key presses but no releases, so keys latch: a key sets its axis to full speed in its direction,
the opposite key reverses it, space releases every axis. The client streams `cmd/joystick` at 20 Hz (the service
wants 10 Hz or faster) with its liveliness token id, so that if this process dies the service stops the arm at
once. A Linux gamepad (/dev/input/js*) is read when present: its sticks drive the axes while held.

Keys (shown on screen):
    w / s   +x / -x          a / d   +y / -y          r / f   +z / -z
    (in wrist mode the same keys turn about x, y, z; in fingers mode w / s close / open)
    tab or m   next mode     space   release all      x   stop      !   e-stop      u   resume      q   quit
    c   start / stop recording a demonstration (of the task given as --record-task)
    k   store the hand's pose and fingers as a key point (wmra keypoints follow replays them)
"""

from __future__ import annotations

import os
import select
import struct
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from controller.teleop import JoystickMode, next_mode, twist_from_axes

KEY_AXES = {"w": (0, 1.0), "s": (0, -1.0), "a": (1, 1.0), "d": (1, -1.0), "r": (2, 1.0), "f": (2, -1.0)}
STREAM_HZ = 20.0


@dataclass
class Keys:
    """Latched axes and the joystick mode; `press` returns the action a key asks for (or None)."""

    mode: JoystickMode = JoystickMode.TRANSLATION
    axes: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def press(self, key: str) -> str | None:
        if key in KEY_AXES:
            i, direction = KEY_AXES[key]
            if self.mode is JoystickMode.FINGERS and i != 0:
                return None
            self.axes[i] = direction
            return None
        if key in ("\t", "m"):
            self.mode = next_mode(self.mode)
            self.axes[:] = 0.0  # a mode switch never carries a motion into the new mode
            return "mode"
        if key == " ":
            self.axes[:] = 0.0
            return None
        return {"x": "stop", "!": "estop", "u": "resume", "c": "record", "k": "keypoint", "q": "quit", "\x03": "quit",
                "\x04": "quit"}.get(key)


# Linux joystick API (linux/joystick.h): struct js_event { __u32 time; __s16 value; __u8 type; __u8 number; }
JS_EVENT = struct.Struct("<IhBB")
JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT = 0x01, 0x02, 0x80


def decode_js_event(data: bytes) -> tuple[str, int, float] | None:
    """("axis", number, -1..1) or ("button", number, 0/1) of one js_event; None for anything else."""
    if len(data) != JS_EVENT.size:
        return None
    _, value, kind, number = JS_EVENT.unpack(data)
    kind &= ~JS_EVENT_INIT
    if kind == JS_EVENT_AXIS:
        return "axis", number, max(-1.0, value / 32767.0)
    if kind == JS_EVENT_BUTTON:
        return "button", number, float(value)
    return None


class Gamepad:
    """Reads /dev/input/js0 in a thread: left stick x/y -> axes 0/1 (pushed forward = +x), right stick vertical
    -> axis 2; button 0 switches mode, button 1 stops."""

    DEADZONE = 0.15

    def __init__(self, path: str = "/dev/input/js0") -> None:
        self.path = path
        self.axes = np.zeros(3)
        self.buttons: list[int] = []
        self._fd: int | None = None

    def open(self) -> bool:
        try:
            self._fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError:
            return False
        threading.Thread(target=self._read, name="wmra-gamepad", daemon=True).start()
        return True

    def _read(self) -> None:
        while self._fd is not None:
            ready, _, _ = select.select([self._fd], [], [], 0.1)
            if not ready:
                continue
            try:
                data = os.read(self._fd, JS_EVENT.size)
            except OSError:
                return
            event = decode_js_event(data)
            if event is None:
                continue
            kind, number, value = event
            if kind == "axis":
                value = 0.0 if abs(value) < self.DEADZONE else value
                if number == 1:
                    self.axes[0] = -value
                elif number == 0:
                    self.axes[1] = -value
                elif number in (3, 4):
                    self.axes[2] = -value
            elif value:
                self.buttons.append(number)

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


class JoystickClient:
    """The zenoh side (an ArmClient, whose liveliness token the service watches) and the status line's words."""

    def __init__(self, session, keys, client_id: str | None = None) -> None:
        from controller.api.client import ArmClient

        self.arm = ArmClient(session, keys.arm, client_id or f"joystick-{os.getpid()}-{uuid.uuid4().hex[:6]}")
        self.client_id = self.arm.client_id

    @property
    def mode(self) -> str:
        state = self.arm.state
        return state.mode if state is not None else "?"

    @property
    def recording(self) -> str | None:
        """The recording in progress, as the service's state says."""
        state = self.arm.state
        return state.recording if state is not None else None

    def send(self, linear: np.ndarray, angular: np.ndarray, fingers: float) -> None:
        self.arm.jog(linear, angular, fingers)

    def stop(self) -> None:
        self.arm.stop()

    def estop(self) -> None:
        self.arm.estop()

    def resume(self) -> str:
        return self._said(self.arm.resume)

    def toggle_recording(self, task: str | None, phrases: tuple[str, ...] = ()) -> str:
        """Stop the recording in progress, else start one of `task`; returns what happened, for the status line."""
        if self.recording is not None:
            return self._said(lambda: "recorded {rows} rows to {path}".format(**self.arm.record_stop()))
        if not task:
            return "to record, start wmra joystick with --record-task TASK"
        return self._said(lambda: f"recording to {self.arm.record_start(task, phrases)}")

    def add_keypoint(self) -> str:
        """Store the arm's pose and fingers now as a key point; what happened, for the status line."""
        return self._said(lambda: "key point {index} stored".format(**self.arm.keypoints_add()))

    @staticmethod
    def _said(ask: Callable[[], str]) -> str:
        from controller.errors import WmraError

        try:
            return ask()
        except WmraError as e:   # the service's refusal, or no answer: the status line shows it
            return str(e)

    def close(self) -> None:
        self.arm.close()


def run_terminal(client: JoystickClient, linear_m_s: float, angular_rad_s: float, finger_rate_1_s: float,
                 gamepad: Gamepad | None = None, stdin=None, out=sys.stderr, record_task: str | None = None,
                 record_phrases: tuple[str, ...] = ()) -> int:
    """The interactive loop: raw keys from the terminal, 20 Hz streaming, a one-line status; `c` records
    `record_task`."""
    import termios
    import tty

    stdin = stdin or sys.stdin
    fd = stdin.fileno()
    saved = termios.tcgetattr(fd)
    keys = Keys()
    note = ""
    try:
        tty.setcbreak(fd)
        out.write(__doc__.split("Keys (shown on screen):")[1] + "\n")
        period = 1.0 / STREAM_HZ
        next_send = time.monotonic()
        while True:
            timeout = max(0.0, next_send - time.monotonic())
            ready, _, _ = select.select([fd], [], [], timeout)
            if ready:
                action = keys.press(os.read(fd, 1).decode(errors="ignore"))
                if action == "quit":
                    break
                if action == "stop":
                    keys.axes[:] = 0.0
                    client.stop()
                elif action == "estop":
                    keys.axes[:] = 0.0
                    client.estop()
                elif action == "resume":
                    note = f"resume: {client.resume()}"
                elif action == "record":
                    note = client.toggle_recording(record_task, record_phrases)
                elif action == "keypoint":
                    note = client.add_keypoint()
            if gamepad is not None:
                while gamepad.buttons:
                    button = gamepad.buttons.pop(0)
                    if button == 0:
                        keys.press("m")
                    elif button == 1:
                        client.stop()
            if time.monotonic() >= next_send:
                axes = keys.axes.copy()
                if gamepad is not None and np.any(gamepad.axes):
                    axes = gamepad.axes.copy()
                linear, angular, fingers = twist_from_axes(keys.mode, axes, linear_m_s, angular_rad_s,
                                                           finger_rate_1_s)
                client.send(linear, angular, fingers)
                next_send += period
                out.write(f"\r[{keys.mode.value:11s}] axes {axes.round(1).tolist()}  arm: {client.mode:12s} "
                          f"{note[:40]:40s}")
                out.flush()
    finally:
        client.send(np.zeros(3), np.zeros(3), 0.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        out.write("\n")
    return 0
