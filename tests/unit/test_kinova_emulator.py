"""The emulated JACO answers hand-written packets as the protocol describes, on python-can's virtual bus.
Requests and expected replies are literal bytes, so these tests judge the emulator without the driver's codec."""

import math
import struct
import time
import uuid

import can
import pytest

from drivers.kinova.emulator import HOME_DEG, KinovaEmulator

HOST_TO_ARM, ARM_TO_HOST = 0x100, 0x101


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.fixture
def bus_and_emulator():
    channel = f"test-emu-{uuid.uuid4()}"
    with KinovaEmulator(channel) as emulator:
        bus = can.Bus(interface="virtual", channel=channel, fd=True,
                      can_filters=[{"can_id": ARM_TO_HOST, "can_mask": 0x7FF, "extended": False}])
        try:
            yield bus, emulator
        finally:
            bus.shutdown()


def ask(bus, raw: bytes, timeout: float = 0.5) -> bytes | None:
    bus.send(can.Message(arbitration_id=HOST_TO_ARM, is_extended_id=False, is_fd=True, data=raw))
    frame = bus.recv(timeout)
    return None if frame is None else bytes(frame.data)


def angles(reply: bytes) -> tuple[float, ...]:
    return struct.unpack_from("<9f", reply, 8)


GET_POSITION = hx("0100 0100 0f00 0100") + bytes(56)
GET_VELOCITY = hx("0100 0100 7200 0100") + bytes(56)       # 114 = 0x72
START_API = hx("0100 0100 2e01 0000") + bytes(56)
STOP_API = hx("0100 0100 2f01 0000") + bytes(56)           # 303
ERASE = hx("0100 0100 2d01 0000") + bytes(56)              # 301
ZERO_JOYSTICK = hx("0100 0100 3101 3800") + bytes(56)


def velocity_point(joint1_deg_s_hex: str) -> bytes:
    # 308, size 48: joint 1 velocity, 8 more zero floats, delay 0, hand mode 0, type 8
    return (hx("0100 0100 3401 3000") + hx(joint1_deg_s_hex) + bytes(32) + bytes(4) + hx("00000000 08000000")
            + bytes(8))


def test_position_reply_header_and_home_pose(bus_and_emulator):
    bus, _ = bus_and_emulator
    reply = ask(bus, GET_POSITION)
    assert reply[:8] == hx("0100 0100 0f00 2400")     # echoes 15, data size 36
    assert angles(reply)[:6] == pytest.approx(HOME_DEG, abs=1e-3)


def test_commands_are_acknowledged_with_their_id(bus_and_emulator):
    bus, _ = bus_and_emulator
    assert ask(bus, START_API)[:8] == hx("0100 0100 2e01 0000")
    assert ask(bus, ZERO_JOYSTICK)[:8] == hx("0100 0100 3101 0000")


def test_velocity_points_move_only_under_api_control_and_report_half_value(bus_and_emulator):
    bus, emulator = bus_and_emulator
    start = angles(ask(bus, GET_POSITION))[0]
    for _ in range(20):                       # 0.2 s of 20 deg/s (00 00 a0 41) without API control
        ask(bus, velocity_point("0000a041"))
        time.sleep(0.01)
    assert angles(ask(bus, GET_POSITION))[0] == pytest.approx(start, abs=1e-6)
    ask(bus, START_API)
    t0 = time.monotonic()
    for _ in range(40):                       # 0.4 s streamed at about 100 Hz: it accelerates at 200 deg/s^2
        ask(bus, velocity_point("0000a041"))
        time.sleep(0.01)
    streamed_s = time.monotonic() - t0
    true_velocity = emulator.snapshot().dq_deg_s[0]
    reported = angles(ask(bus, GET_VELOCITY))[0]
    assert true_velocity > 10.0
    assert reported == pytest.approx(true_velocity / 2, rel=0.2)
    moved = angles(ask(bus, GET_POSITION))[0] - start
    assert 2.0 < moved < 20.0 * (streamed_s + 0.02)   # never faster than the commanded 20 deg/s
    time.sleep(0.3)                            # no new points: the FIFO runs dry and the arm stops by itself
    assert emulator.snapshot().dq_deg_s[0] == pytest.approx(0.0, abs=1e-6)


def test_erase_and_stop_api_control_stop_motion(bus_and_emulator):
    bus, emulator = bus_and_emulator
    ask(bus, START_API)
    for _ in range(30):
        ask(bus, velocity_point("0000a041"))
    # 30 points queued (0.3 s of motion); stopping API control halts at once and drops them
    time.sleep(0.05)
    assert emulator.snapshot().fifo_depth > 10
    ask(bus, STOP_API)
    snap = emulator.snapshot()
    assert snap.fifo_depth == 0 and not snap.api_control and snap.dq_deg_s[0] == 0.0
    ask(bus, START_API)
    for _ in range(30):
        ask(bus, velocity_point("0000a041"))
    ask(bus, ERASE)
    assert emulator.snapshot().fifo_depth == 0


def test_client_info_is_read_packet_by_packet(bus_and_emulator):
    bus, _ = bus_and_emulator
    bodies = []
    for i in range(1, 56):
        reply = ask(bus, struct.pack("<4H", i, 1, 1, 1) + bytes(56))
        assert reply[:8] == struct.pack("<4H", i, 55, 1, 3080)
        bodies.append(reply[8:])
    message = b"".join(bodies)
    assert message[60:80].rstrip(b"\0") == b"EMU-J2N6S300-0001"   # 4th 20-byte string: serial
    assert message[80:100].rstrip(b"\0") == b"j2n6s300"


def test_garbage_and_unknown_commands_get_no_reply(bus_and_emulator):
    bus, _ = bus_and_emulator
    assert ask(bus, hx("0100 0100 0f00"), timeout=0.05) is None            # not 64 bytes
    assert ask(bus, hx("0100 0100 3930 0000") + bytes(56), timeout=0.05) is None  # command 12345


def test_fault_injection_and_unplug(bus_and_emulator):
    bus, emulator = bus_and_emulator
    emulator.inject("wrong_command_id")
    assert ask(bus, GET_POSITION)[:8] == hx("0100 0100 1000 2400")   # 16 instead of 15
    emulator.inject("short_packet")
    assert len(ask(bus, GET_POSITION)) == 10
    emulator.unplug()
    assert ask(bus, GET_POSITION, timeout=0.05) is None
    emulator.plug()
    assert ask(bus, GET_POSITION)[:8] == hx("0100 0100 0f00 2400")
    assert not emulator.snapshot().api_control


def test_position_point_reaches_target_at_default_speed(bus_and_emulator):
    bus, emulator = bus_and_emulator
    ask(bus, START_API)
    target = list(HOME_DEG)
    target[5] += 4.0   # joint 6: default 20 deg/s, so about 0.3 s with acceleration
    body = struct.pack("<9ffii", *target, 6800.0, 0.0, 0.0, 0.0, 1, 2)
    ask(bus, hx("0100 0100 3401 3000") + body + bytes(8))
    time.sleep(0.15)
    mid = emulator.snapshot()
    assert abs(mid.dq_deg_s[5]) <= 20.0 + 1e-6 and mid.q_deg[5] > HOME_DEG[5]
    time.sleep(1.0)
    done = emulator.snapshot()
    assert done.q_deg[5] == pytest.approx(target[5], abs=0.02)
    assert done.fingers_units[0] == pytest.approx(6800.0) and done.fingers_units[1] == 0.0
    assert math.isclose(done.dq_deg_s[5], 0.0, abs_tol=1e-9)


def test_joystick_axis_drives_until_the_all_zero_packet(bus_and_emulator):
    bus, emulator = bus_and_emulator
    ask(bus, START_API)
    # 305, size 56: 16 zero buttons, then axis 0 = 1.0 (00 00 80 3f): joint 1 at its default 10 deg/s
    ask(bus, hx("0100 0100 3101 3800") + bytes(32) + hx("0000803f") + bytes(20))
    time.sleep(0.3)                           # the joystick state holds: no need to repeat it
    assert emulator.snapshot().dq_deg_s[0] == pytest.approx(10.0)
    ask(bus, ZERO_JOYSTICK)
    time.sleep(0.05)                          # 10 deg/s at 800 deg/s^2: stopped in about 13 ms
    assert emulator.snapshot().dq_deg_s[0] == 0.0
