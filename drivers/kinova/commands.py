"""Command ids and payload layouts of the Kinova host command layer, in the arm's own units (degrees, finger
counts). Conversion to SI is `units.py`'s job; framing is `packets.py`'s.

Source: docs/reference.md, section 4 (libkindrv, reverse-engineered on JACO v1 firmware, matching the structs
of Kinova's SDK headers), never verified on JACO2 hardware. Everything the sources do not settle is a named
constant marked ASSUMPTION (A2, A3, ...) and listed in docs/reference.md, section 4.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from drivers.kinova.errors import MalformedPacket
from drivers.kinova.packets import BODY_SIZE


class CommandId(enum.IntEnum):
    GET_CLIENT_INFO = 1             # 55 packets
    GET_ANGULAR_POSITION = 15
    GET_CARTESIAN_POSITION = 44
    SET_ANGULAR_CONTROL = 47
    SET_CARTESIAN_CONTROL = 49
    START_FORCE_CONTROL = 57
    STOP_FORCE_CONTROL = 58
    GET_CARTESIAN_INFO = 104
    GET_ANGULAR_INFO = 105
    CARTESIAN_COMMAND = 106
    ANGULAR_COMMAND = 107
    CARTESIAN_FORCE = 108
    ANGULAR_FORCE = 109
    GET_ANGULAR_CURRENT = 110
    GET_SENSOR_INFO = 111
    GET_ANGULAR_VELOCITY = 114
    GET_ARM_INFO = 200              # 19 packets
    ERASE_TRAJECTORIES = 301
    START_API_CONTROL = 302
    STOP_API_CONTROL = 303
    JOYSTICK = 305
    SEND_BASIC_TRAJECTORY = 308


class HandMode(enum.IntEnum):
    NONE = 0        # the point does not move the fingers
    POSITION = 1
    VELOCITY = 2


class PositionType(enum.IntEnum):
    NO_MOVEMENT = 0
    CARTESIAN_POSITION = 1
    ANGULAR_POSITION = 2
    CARTESIAN_VELOCITY = 7
    ANGULAR_VELOCITY = 8
    TIME_DELAY = 12


N_JOINTS = 6
N_FINGERS = 3
CLIENT_INFO_PACKETS = 55
ARM_INFO_PACKETS = 19

# libkindrv sends every query (angular position, arm info, ...) with data size 1 and an all-zero body, and the
# control commands (start/stop API control, angular control mode, erase trajectories) with data size 0.
QUERY_DATA_SIZE = 1
CONTROL_DATA_SIZE = 0

# ASSUMPTION (A2): a multi-packet reply is read by polling: the host sends the query with packet id i
# (count 1) and the arm answers packet i of the message; libkindrv reads arm info (200) this way.
# ASSUMPTION (A3): commands that carry no data in the reply (control commands, trajectory points, joystick) are
# acknowledged by one packet that echoes the command id; its body is not interpreted.

# Angular position (15) and angular velocity (114): float32 body[0:6] joints, body[6:9] fingers.
# ASSUMPTION (A4): the angular velocity reply has the same layout as the angular position reply (Kinova's SDK
# returns both as the same `AngularPosition` struct); its joint values are deg/s at half their true value
# (docs/reference.md, section 3; `units.py` doubles them).
_ANGULAR = struct.Struct("<9f")
# Basic trajectory point (308, data size 48): 9 float32 targets (6 joints or pose, 3 fingers), float32 time delay
# (s), int32 hand mode, int32 position type (C enums are 4-byte ints on the SDK's platforms).
_TRAJECTORY = struct.Struct("<9ffii")
# Joystick (305, data size 56): 16 uint16 buttons, 6 float32 axes in [-1, 1].
_JOYSTICK = struct.Struct("<16H6f")
# Client info (1): the head of Kinova's `ClientConfigurations`: five 20-byte NUL-padded strings.
# ASSUMPTION (A5): the 55-packet message is that struct laid out byte for byte, strings first.
CLIENT_STRING_SIZE = 20
CLIENT_FIELDS = ("client_id", "client_name", "organization", "serial", "model")
_CLIENT_HEAD = struct.Struct("<" + f"{CLIENT_STRING_SIZE}s" * len(CLIENT_FIELDS))
# Arm info (200): libkindrv reads the retract mode as an int32 at byte 52 of packet 2's body.
ARM_INFO_RETRACT_MODE_OFFSET = BODY_SIZE + 52


class RetractMode(enum.IntEnum):
    NORMAL_TO_READY = 0
    READY_STANDBY = 1
    READY_TO_RETRACT = 2
    RETRACT_STANDBY = 3
    RETRACT_TO_READY = 4
    NORMAL = 5
    NO_INIT = 6


@dataclass(frozen=True)
class AngularReading:
    """An angular position (deg, finger counts) or the raw angular velocity report (deg/s, half value)."""

    joints: tuple[float, ...]
    fingers: tuple[float, ...]


def decode_angular(data: bytes) -> AngularReading:
    if len(data) < _ANGULAR.size:
        raise MalformedPacket(f"angular reply holds {len(data)} bytes, it needs {_ANGULAR.size}")
    values = _ANGULAR.unpack_from(data, 0)
    if not all(math.isfinite(v) for v in values):
        raise MalformedPacket(f"angular reply holds a non-finite value: {values}")
    return AngularReading(tuple(values[:N_JOINTS]), tuple(values[N_JOINTS:]))


def encode_angular(reading: AngularReading) -> bytes:
    return _ANGULAR.pack(*reading.joints, *reading.fingers)


@dataclass(frozen=True)
class TrajectoryPoint:
    """One basic trajectory point. `target` is 6 joint values (deg or deg/s) or a pose, then 3 finger values."""

    target: tuple[float, ...]
    position_type: PositionType
    hand_mode: HandMode = HandMode.NONE
    time_delay_s: float = 0.0


TRAJECTORY_POINT_SIZE = _TRAJECTORY.size  # 48


def encode_trajectory_point(point: TrajectoryPoint) -> bytes:
    if len(point.target) != N_JOINTS + N_FINGERS:
        raise ValueError(f"a trajectory point has {N_JOINTS + N_FINGERS} targets, got {len(point.target)}")
    return _TRAJECTORY.pack(*point.target, point.time_delay_s, int(point.hand_mode), int(point.position_type))


def decode_trajectory_point(data: bytes) -> TrajectoryPoint:
    if len(data) < _TRAJECTORY.size:
        raise MalformedPacket(f"trajectory point holds {len(data)} bytes, it needs {_TRAJECTORY.size}")
    *target, delay, hand, kind = _TRAJECTORY.unpack_from(data, 0)
    try:
        return TrajectoryPoint(tuple(target), PositionType(kind), HandMode(hand), delay)
    except ValueError as e:
        raise MalformedPacket(f"trajectory point: {e}") from None


@dataclass(frozen=True)
class JoystickCommand:
    """A virtual joystick: 16 buttons (1 pressed) and 6 axes in [-1, 1]. All zero stops any arm motion."""

    buttons: tuple[int, ...] = (0,) * 16
    axes: tuple[float, ...] = (0.0,) * 6


JOYSTICK_SIZE = _JOYSTICK.size  # 56


def encode_joystick(command: JoystickCommand) -> bytes:
    if len(command.buttons) != 16 or len(command.axes) != 6:
        raise ValueError("a joystick command has 16 buttons and 6 axes")
    return _JOYSTICK.pack(*command.buttons, *command.axes)


@dataclass(frozen=True)
class ClientInfo:
    client_id: str
    client_name: str
    organization: str
    serial: str
    model: str


def decode_client_info(message: bytes) -> ClientInfo:
    if len(message) < _CLIENT_HEAD.size:
        raise MalformedPacket(f"client info holds {len(message)} bytes, it needs at least {_CLIENT_HEAD.size}")
    fields = _CLIENT_HEAD.unpack_from(message, 0)
    text = [f.split(b"\0", 1)[0].decode("ascii", errors="replace").strip() for f in fields]
    return ClientInfo(*text)


def decode_retract_mode(message: bytes) -> RetractMode | int:
    """The arm's retract/ready state from the arm info message (an unknown value is returned as the int)."""
    end = ARM_INFO_RETRACT_MODE_OFFSET + 4
    if len(message) < end:
        raise MalformedPacket(f"arm info holds {len(message)} bytes, the retract mode needs {end}")
    (value,) = struct.unpack_from("<i", message, ARM_INFO_RETRACT_MODE_OFFSET)
    try:
        return RetractMode(value)
    except ValueError:
        return value
