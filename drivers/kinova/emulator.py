"""An emulated JACO2 host command layer on a python-can bus: it answers the driver as the arm would.

It exists so that the driver, the service and the tests can run with no arm (`--transport emulator` runs it in
the same process, on python-can's in-process virtual bus). It is written from the protocol description on its
own: it parses and builds packets with its own code, not with the driver's `packets.py`/`commands.py`, so that a
mistake in the driver's codec shows up as a disagreement instead of being mirrored.

What it models (in the arm's own units: degrees, deg/s, finger counts):
- API control: motion commands are acknowledged but ignored until "start API control" (302); "stop API control"
  (303) halts the arm at once and drops its trajectory FIFO.
- The trajectory FIFO (2000 points, the firmware's). An angular velocity point lasts one 10 ms control period; an
  angular position point holds until the joints reach it, moving at the default speed profile. With the FIFO
  empty the arm decelerates to rest, so an arm whose host stops sending stops by itself within a period.
- Joint speed limits, the joint acceleration limit (200 deg/s^2) and the position limits of joints 2 and 3.
- Fingers: 0..6800 counts, about one second from open to closed; position or velocity per point (hand mode).
- "Erase trajectories" (301) empties the FIFO (the arm decelerates within its acceleration limit); an all-zero
  joystick packet (305) also stops any motion, decelerating faster; a non-zero joystick drives the joints.
- The angular velocity report at half its true value, as the real firmware does.
- Client info (1, 55 packets) and arm info (200, 19 packets) as multi-packet replies read packet by packet.
Unknown command ids and frames that are not 64-byte packets get no reply (the driver sees a timeout).

Simplifications (documented in docs/drivers.md): Cartesian commands are not modelled; a non-zero joystick moves the
joints directly (joint i at axis i x its default speed) instead of Kinova's Cartesian joystick modes; the
joystick state holds until the next joystick packet, as libkindrv describes.

Test hooks: `unplug()` / `plug()` (the device leaves and comes back; it loses API control as a re-enumerated arm
does) and `inject(kind, count)` (corrupt the next replies: "wrong_command_id", "short_packet", "bad_header",
"no_reply").
"""

from __future__ import annotations

import collections
import math
import struct
import threading
import time
from dataclasses import dataclass

import can

# The emulator's own protocol table (docs/reference.md, section 4), independent of drivers.kinova.commands.
_GET_CLIENT_INFO = 1
_GET_ANGULAR_POSITION = 15
_SET_ANGULAR_CONTROL = 47
_GET_ANGULAR_FORCE = 109
_GET_ANGULAR_VELOCITY = 114
_GET_ARM_INFO = 200
_ERASE_TRAJECTORIES = 301
_START_API = 302
_STOP_API = 303
_JOYSTICK = 305
_BASIC_TRAJECTORY = 308
_ACKED = {_SET_ANGULAR_CONTROL, _ERASE_TRAJECTORIES, _START_API, _STOP_API, _JOYSTICK, _BASIC_TRAJECTORY}

_FRAME = 64
_BODY = 56
_TYPE_ANGULAR_POSITION = 2
_TYPE_ANGULAR_VELOCITY = 8
_HAND_POSITION = 1
_HAND_VELOCITY = 2

# The arm (docs/reference.md, sections 2 and 3), Kinova degrees.
LOWER_DEG = (-math.inf, 47.0, 19.0, -math.inf, -math.inf, -math.inf)
UPPER_DEG = (math.inf, 313.0, 341.0, math.inf, math.inf, math.inf)
SPEED_MAX_DEG_S = (36.0, 36.0, 36.0, 48.0, 48.0, 48.0)
SPEED_DEFAULT_DEG_S = (10.0, 10.0, 10.0, 20.0, 20.0, 20.0)
ACCEL_DEG_S2 = 200.0
QUICK_DECEL_DEG_S2 = 800.0     # emulator's choice for the all-zero joystick stop: faster than a soft stop
CONTROL_PERIOD_S = 0.010
FIFO_CAPACITY = 2000
FINGER_CLOSED_UNITS = 6800.0
FINGER_SPEED_UNITS_S = 6800.0  # open to closed in about one second
HOME_DEG = tuple(math.degrees(v) for v in (0.0, 2.9, 1.3, 4.2, 1.4, 0.0))
_SUBSTEP_S = 0.001
_AT_TARGET_DEG = 0.01

SERIAL = "EMU-J2N6S300-0001"
MODEL = "j2n6s300"
_RETRACT_MODE_NORMAL = 5


@dataclass
class _Point:
    kind: int                   # _TYPE_ANGULAR_POSITION or _TYPE_ANGULAR_VELOCITY
    joints: list[float]
    hand_mode: int
    fingers: list[float]


@dataclass(frozen=True)
class ArmSnapshot:
    q_deg: tuple[float, ...]
    dq_deg_s: tuple[float, ...]
    fingers_units: tuple[float, ...]
    api_control: bool
    fifo_depth: int


class EmulatedArm:
    """The arm model: joint and finger integration under the firmware's command semantics (Kinova units)."""

    def __init__(self, q_deg: tuple[float, ...] = HOME_DEG, fingers_units: tuple[float, ...] = (0.0,) * 3) -> None:
        self.q = list(q_deg)
        self.dq = [0.0] * 6
        self.fingers = list(fingers_units)
        self.tau = [0.0] * 6           # the actuators' torque readings (N m): what a test sets (no dynamics here)
        self.finger_velocity = [0.0] * 3
        self.finger_target: list[float] | None = None
        self.api_control = False
        self.fifo: collections.deque[_Point] = collections.deque()
        self.current: _Point | None = None
        self.current_left_s = 0.0
        self.joystick_axes = [0.0] * 6
        self.decel = ACCEL_DEG_S2

    # --- commands -------------------------------------------------------------------------------------------
    def start_api(self) -> None:
        self.api_control = True

    def stop_api(self) -> None:
        self.api_control = False
        self.halt()

    def halt(self) -> None:
        self.erase()
        self.dq = [0.0] * 6
        self.finger_velocity = [0.0] * 3
        self.finger_target = None

    def erase(self, decel: float = ACCEL_DEG_S2) -> None:
        # Emulator's choice: a stop also stops the fingers where they are (the firmware's is undocumented).
        self.finger_target = None
        self.fifo.clear()
        self.current = None
        self.current_left_s = 0.0
        self.joystick_axes = [0.0] * 6
        self.decel = decel

    def push(self, point: _Point) -> bool:
        if not self.api_control or len(self.fifo) >= FIFO_CAPACITY:
            return False
        self.fifo.append(point)
        return True

    def joystick(self, axes: list[float]) -> None:
        if not any(axes):
            self.erase(QUICK_DECEL_DEG_S2)
            return
        if self.api_control:
            self.joystick_axes = [max(-1.0, min(1.0, a)) for a in axes]

    # --- time -----------------------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        while dt > 1e-9:
            h = min(dt, _SUBSTEP_S)
            self._step(h)
            dt -= h

    def _next_point(self) -> None:
        self.current = self.fifo.popleft() if self.fifo else None
        if self.current is None:
            self.current_left_s = 0.0
            return
        # Carry what the last step overran, so that points last 10 ms on average to the microsecond.
        self.current_left_s = CONTROL_PERIOD_S + min(self.current_left_s, 0.0)
        self.decel = ACCEL_DEG_S2
        p = self.current
        if p.hand_mode == _HAND_POSITION:
            self.finger_target = [max(0.0, min(FINGER_CLOSED_UNITS, f)) for f in p.fingers]
        elif p.hand_mode == _HAND_VELOCITY:
            self.finger_target = None

    def _step(self, h: float) -> None:
        if self.current is None and self.fifo:
            self._next_point()
        want = [0.0] * 6
        finger_velocity = [0.0] * 3
        p = self.current
        if any(self.joystick_axes):
            want = [a * s for a, s in zip(self.joystick_axes, SPEED_DEFAULT_DEG_S)]
        elif p is not None and p.kind == _TYPE_ANGULAR_VELOCITY:
            want = [max(-s, min(s, v)) for v, s in zip(p.joints, SPEED_MAX_DEG_S)]
            if p.hand_mode == _HAND_VELOCITY:
                finger_velocity = [max(-FINGER_SPEED_UNITS_S, min(FINGER_SPEED_UNITS_S, v)) for v in p.fingers]
        elif p is not None and p.kind == _TYPE_ANGULAR_POSITION:
            target = [max(lo, min(hi, t)) for t, lo, hi in zip(p.joints, LOWER_DEG, UPPER_DEG)]
            for i in range(6):
                err = target[i] - self.q[i]
                # The fastest speed from which the arm can still stop at the target, capped by the profile.
                reach = math.sqrt(2.0 * ACCEL_DEG_S2 * max(abs(err) - _AT_TARGET_DEG / 2, 0.0))
                want[i] = math.copysign(min(SPEED_DEFAULT_DEG_S[i], reach), err)
        rate = ACCEL_DEG_S2 if p is not None or any(self.joystick_axes) else self.decel
        for i in range(6):
            step = max(-rate * h, min(rate * h, want[i] - self.dq[i]))
            self.dq[i] += step
            q = self.q[i] + self.dq[i] * h
            if q < LOWER_DEG[i] or q > UPPER_DEG[i]:
                q = max(LOWER_DEG[i], min(UPPER_DEG[i], q))
                self.dq[i] = 0.0
            self.q[i] = q
        if self.finger_target is not None:
            for j in range(3):
                err = self.finger_target[j] - self.fingers[j]
                finger_velocity[j] = math.copysign(min(FINGER_SPEED_UNITS_S, abs(err) / h), err)
        for j in range(3):
            self.fingers[j] = max(0.0, min(FINGER_CLOSED_UNITS, self.fingers[j] + finger_velocity[j] * h))
        self.finger_velocity = finger_velocity
        if p is not None:
            if p.kind == _TYPE_ANGULAR_POSITION:
                target = [max(lo, min(hi, t)) for t, lo, hi in zip(p.joints, LOWER_DEG, UPPER_DEG)]
                reached = all(abs(t - q) < _AT_TARGET_DEG for t, q in zip(target, self.q))
                if reached and all(abs(v) < 1.0 for v in self.dq):
                    self.q = target
                    self.dq = [0.0] * 6
                    self.current_left_s = 0.0
                    self._next_point()
            else:
                self.current_left_s -= h
                if self.current_left_s <= 1e-9:
                    self._next_point()

    def snapshot(self) -> ArmSnapshot:
        depth = len(self.fifo) + (self.current is not None)
        return ArmSnapshot(tuple(self.q), tuple(self.dq), tuple(self.fingers), self.api_control, depth)


def _client_info_message() -> bytes:
    strings = [b"EMULATOR", b"wmra emulated JACO", b"wmra", SERIAL.encode(), MODEL.encode()]
    head = b"".join(s.ljust(20, b"\0") for s in strings)
    return head.ljust(55 * _BODY, b"\0")


def _arm_info_message() -> bytes:
    message = bytearray(19 * _BODY)
    struct.pack_into("<i", message, _BODY + 52, _RETRACT_MODE_NORMAL)
    return bytes(message)


_MESSAGES = {_GET_CLIENT_INFO: (_client_info_message(), 55), _GET_ARM_INFO: (_arm_info_message(), 19)}
FAULT_KINDS = ("wrong_command_id", "short_packet", "bad_header", "no_reply")


class KinovaEmulator:
    """The emulated arm on a python-can bus, answering in its own thread. Use as a context manager."""

    def __init__(self, channel: str = "wmra-kinova-emulator", interface: str = "virtual", *,
                 host_to_arm_id: int = 0x100, arm_to_host_id: int = 0x101, extended_id: bool = False,
                 arm: EmulatedArm | None = None) -> None:
        self.channel = channel
        self.interface = interface
        self.host_to_arm_id = host_to_arm_id
        self.arm_to_host_id = arm_to_host_id
        self.extended_id = extended_id
        self.arm = arm or EmulatedArm()
        self._lock = threading.Lock()
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._plugged = True
        self._faults: collections.deque[str] = collections.deque()
        self.requests: collections.Counter[int] = collections.Counter()
        self.motion_log: collections.deque[tuple[float, int, int]] = collections.deque(maxlen=20000)

    # --- lifecycle ------------------------------------------------------------------------------------------
    def start(self) -> "KinovaEmulator":
        if self._thread is not None:
            return self
        mask = 0x1FFFFFFF if self.extended_id else 0x7FF
        self._bus = can.Bus(interface=self.interface, channel=self.channel, fd=True,
                            can_filters=[{"can_id": self.host_to_arm_id, "can_mask": mask,
                                          "extended": self.extended_id}])
        self._running.set()
        self._thread = threading.Thread(target=self._serve, name="kinova-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running.clear()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def __enter__(self) -> "KinovaEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- test hooks -----------------------------------------------------------------------------------------
    def unplug(self) -> None:
        """The device leaves the bus: it stops answering (its arm stops as its FIFO runs dry)."""
        with self._lock:
            self._plugged = False

    def plug(self) -> None:
        """The device is back, without API control (as after re-enumeration)."""
        with self._lock:
            self.arm.api_control = False
            self._plugged = True

    def inject(self, kind: str, count: int = 1) -> None:
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown emulator fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        with self._lock:
            self._faults.extend([kind] * count)

    def snapshot(self) -> ArmSnapshot:
        with self._lock:
            return self.arm.snapshot()

    def set_torques(self, tau_nm) -> None:
        """What the actuators' torque sensors read from now on (N m; the emulated arm has no dynamics); None: the
        arm answers the torque query with no data."""
        with self._lock:
            self.arm.tau = None if tau_nm is None else [float(v) for v in tau_nm]

    # --- the command layer ----------------------------------------------------------------------------------
    def _serve(self) -> None:
        last = time.monotonic()
        bus = self._bus
        while self._running.is_set():
            try:
                frame = bus.recv(timeout=0.002)
            except can.CanOperationError:
                return
            now = time.monotonic()
            with self._lock:
                self.arm.advance(now - last)
                last = now
                reply = self._handle(frame) if frame is not None and self._plugged else None
            if reply is not None:
                try:
                    bus.send(can.Message(arbitration_id=self.arm_to_host_id, is_extended_id=self.extended_id,
                                         is_fd=True, bitrate_switch=True, data=reply))
                except can.CanError:
                    return

    def _handle(self, frame: can.Message) -> bytes | None:
        data = bytes(frame.data)
        if len(data) != _FRAME:
            return None
        packet_id, _count, command, size = struct.unpack_from("<4H", data, 0)
        body = data[8:]
        self.requests[command] += 1
        if command in (_GET_ANGULAR_POSITION, _GET_ANGULAR_VELOCITY, _GET_ANGULAR_FORCE):
            arm = self.arm
            if command == _GET_ANGULAR_POSITION:
                values = arm.q + arm.fingers
            elif command == _GET_ANGULAR_FORCE:
                if arm.tau is None:   # an arm without torque readings: an empty answer
                    return self._corrupt(self._packet(1, 1, command, 0, b""))
                values = arm.tau + [0.0] * 3
            else:  # the firmware reports joint velocity at half its value
                values = [v / 2.0 for v in arm.dq] + arm.finger_velocity
            reply = self._packet(1, 1, command, 36, struct.pack("<9f", *values))
        elif command in _MESSAGES:
            message, count = _MESSAGES[command]
            if not 1 <= packet_id <= count:
                return None
            chunk = message[(packet_id - 1) * _BODY: packet_id * _BODY]
            reply = self._packet(packet_id, count, command, len(message), chunk)
        elif command in _ACKED:
            self._command(command, size, body)
            reply = self._packet(1, 1, command, 0, b"")
        else:
            return None
        return self._corrupt(reply)

    def _command(self, command: int, size: int, body: bytes) -> None:
        arm = self.arm
        if command == _START_API:
            arm.start_api()
        elif command == _STOP_API:
            arm.stop_api()
        elif command == _ERASE_TRAJECTORIES:
            arm.erase()
        elif command == _JOYSTICK:
            values = struct.unpack_from("<16H6f", body, 0)
            arm.joystick(list(values[16:]))
        elif command == _BASIC_TRAJECTORY and size >= 48:
            *target, _delay, hand, kind = struct.unpack_from("<9ffii", body, 0)
            if kind in (_TYPE_ANGULAR_POSITION, _TYPE_ANGULAR_VELOCITY) and all(map(math.isfinite, target)):
                if arm.push(_Point(kind, list(target[:6]), hand, list(target[6:]))):
                    self.motion_log.append((time.monotonic(), kind, hand))

    def _corrupt(self, reply: bytes) -> bytes | None:
        if not self._faults:
            return reply
        kind = self._faults.popleft()
        if kind == "no_reply":
            return None
        if kind == "short_packet":
            return reply[:10]
        packet_id, count, command, size = struct.unpack_from("<4H", reply, 0)
        if kind == "wrong_command_id":
            return struct.pack("<4H", packet_id, count, command + 1, size) + reply[8:]
        return struct.pack("<4H", 0, count, command, size) + reply[8:]  # bad_header: packet id 0

    @staticmethod
    def _packet(packet_id: int, count: int, command: int, size: int, payload: bytes) -> bytes:
        return struct.pack("<4H", packet_id, count, command, size) + payload.ljust(_BODY, b"\0")
