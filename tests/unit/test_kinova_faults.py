"""Every link fault of the Kinova driver: reply timeout, command-id mismatch, short or malformed packet, bus
closed, device gone mid-motion. The driver reports each in ArmState.faults, never raises into the control loop,
drops what was commanded and reconnects (without moving) when asked."""

import threading
import time
import uuid

import can
import numpy as np
import pytest

from drivers.base import ControlMode, StopKind
from drivers.kinova.config import KinovaConfig
from drivers.kinova.driver import KinovaDriver
from drivers.kinova.errors import CommandMismatch, LinkClosed, MalformedPacket, ReplyTimeout
from drivers.kinova.link import KinovaLink
from drivers.kinova.transports.can import CanTransport
from waiting import wait_until


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.fixture
def driver():
    d = KinovaDriver(KinovaConfig(transport="emulator"))
    d.connect()
    try:
        yield d
    finally:
        d.disconnect()


def control_loop_calls(d: KinovaDriver) -> None:
    """What a control loop does each period; none of it may raise while the link is faulted."""
    d.read_state()
    d.send_joint_velocity(np.array([0.2, 0, 0, 0, 0, 0]))
    d.send_fingers(np.ones(3))
    d.home()
    d.stop(StopKind.QUICK)


def fault_codes(d: KinovaDriver) -> list[str]:
    return [f.split(":", 1)[0] for f in d.read_state().faults]


def assert_reconnects_without_moving(d: KinovaDriver) -> None:
    d.reconnect()
    state = d.read_state()
    assert state.mode == ControlMode.IDLE and state.faults == ()
    q0 = d.emulator.snapshot().q_deg
    time.sleep(0.25)
    assert d.emulator.snapshot().q_deg == q0 and d.emulator.snapshot().fifo_depth == 0
    assert d.read_state().mode == ControlMode.IDLE


@pytest.mark.parametrize("kind, code", [
    ("no_reply", "reply_timeout"),
    ("wrong_command_id", "command_mismatch"),
    ("short_packet", "malformed_packet"),
    ("bad_header", "malformed_packet"),
])
def test_bad_reply_is_a_fault_not_an_exception(driver, kind, code):
    driver.emulator.inject(kind)
    assert wait_until(lambda: driver.read_state().mode == ControlMode.FAULT, 1.0)
    assert fault_codes(driver) == [code]
    control_loop_calls(driver)
    assert driver.read_state().mode == ControlMode.FAULT
    assert_reconnects_without_moving(driver)


def test_bus_closed_under_the_driver(driver):
    driver.transport.bus.shutdown()          # the adapter went away: python-can says the bus is closed
    assert wait_until(lambda: driver.read_state().mode == ControlMode.FAULT, 1.0)
    assert fault_codes(driver) == ["link_closed"]
    control_loop_calls(driver)
    assert_reconnects_without_moving(driver)  # reconnect opens a new bus


def test_device_gone_mid_motion_stops_and_never_resumes(driver):
    end = time.monotonic() + 0.4
    while time.monotonic() < end:
        driver.send_joint_velocity(np.array([0.4, 0, 0, 0, 0, 0]))
        time.sleep(0.01)
    assert driver.emulator.snapshot().dq_deg_s[0] > 15
    driver.emulator.unplug()
    for _ in range(30):                       # the control loop keeps commanding, unaware
        driver.send_joint_velocity(np.array([0.4, 0, 0, 0, 0, 0]))
        time.sleep(0.01)
    state = driver.read_state()
    assert state.mode == ControlMode.FAULT and fault_codes(driver) == ["reply_timeout"]
    # the arm, no longer fed, ran its FIFO dry and stopped by itself
    assert wait_until(lambda: driver.emulator.snapshot().dq_deg_s[0] == 0.0, 1.0)
    control_loop_calls(driver)
    # still gone: reconnect fails, says so, and does not raise
    driver.reconnect()
    assert driver.read_state().mode == ControlMode.FAULT
    driver.emulator.plug()                    # back, without API control
    assert_reconnects_without_moving(driver)
    assert driver.emulator.snapshot().api_control
    # after the reconnect a new command moves it again
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        driver.send_joint_velocity(np.array([0.2, 0, 0, 0, 0, 0]))
        time.sleep(0.01)
    assert driver.emulator.snapshot().dq_deg_s[0] > 5


@pytest.mark.parametrize("kind", ["wrong_command_id", "no_reply"])
def test_fault_during_a_position_motion_stops_it(driver, kind):
    goal = driver.read_state().q_rad.copy()
    goal[0] += 0.5                            # 10 deg/s: about 3 s of motion
    driver.send_joint_position(goal)
    time.sleep(0.3)
    driver.emulator.inject(kind)
    assert wait_until(lambda: driver.read_state().mode == ControlMode.FAULT, 1.0)
    # the arm still hears the driver: it was told to stop, so the position point does not run on
    assert wait_until(lambda: driver.emulator.snapshot().dq_deg_s[0] == 0.0, 1.0)
    q_stopped = driver.emulator.snapshot().q_deg[0]
    time.sleep(0.2)
    assert driver.emulator.snapshot().q_deg[0] == q_stopped


def test_injected_fault_latches_until_reconnect(driver):
    driver.inject_fault("arm reports an actuator error")
    assert fault_codes(driver) == ["injected"]
    control_loop_calls(driver)
    assert_reconnects_without_moving(driver)


def test_connect_to_nothing_raises_connection_error_and_keeps_the_fault():
    channel = f"nobody-{uuid.uuid4()}"
    d = KinovaDriver(KinovaConfig(reply_timeout_s=0.05), transport=CanTransport("virtual", channel))
    with pytest.raises(ConnectionError, match="reply_timeout|no reply"):
        d.connect()
    state = d.read_state()
    assert state.mode == ControlMode.DISCONNECTED and any(f.startswith("reply_timeout") for f in state.faults)
    d.stop()
    d.disconnect()


class ScriptedArm:
    """A hand-scripted device on the virtual bus: replies are literal bytes, sent after an optional delay."""

    def __init__(self, channel: str, replies: list[tuple[float, bytes]]) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, fd=True)
        self.replies = list(replies)
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        for delay, raw in self.replies:
            if self.bus.recv(2.0) is None:
                return
            time.sleep(delay)
            self.bus.send(can.Message(arbitration_id=0x101, is_extended_id=False, is_fd=True, data=raw))

    def close(self) -> None:
        self.thread.join(3.0)
        self.bus.shutdown()


POSITION_REPLY = (hx("0100 0100 0f00 2400") + hx("00003443") + bytes(20) + hx("0080d445") + bytes(8)
                  + bytes(20))   # joint 1 = 180 deg, finger 1 = 6800


def test_link_errors_from_literal_replies_and_a_late_reply_is_discarded():
    channel = f"scripted-{uuid.uuid4()}"
    arm = ScriptedArm(channel, [
        (0.0, POSITION_REPLY),                                # 1: fine
        (0.15, POSITION_REPLY),                               # 2: too late (timeout 0.05)
        (0.0, hx("0100 0100 2c00 2400") + bytes(56)),         # 3: answers command 44 to a 15
        (0.0, hx("0100 0100 0f00")),                          # 4: 6 bytes
        (0.0, hx("0100 0100 0f00 4000") + bytes(56)),         # 5: data size 64 > 56
        (0.0, POSITION_REPLY),                                # 6: fine again
    ])
    with CanTransport("virtual", channel) as transport:
        link = KinovaLink(transport, reply_timeout_s=0.05)
        query = 15
        assert link.query(query)[:4] == hx("00003443")
        with pytest.raises(ReplyTimeout):
            link.query(query)
        time.sleep(0.15)                                      # the late reply arrives now ...
        with pytest.raises(CommandMismatch, match="command id 44"):
            link.query(query)                                 # ... and is dropped, not taken for this one's
        assert link.stale_replies_dropped == 1
        with pytest.raises(MalformedPacket, match="short packet: 6 bytes"):
            link.query(query)
        with pytest.raises(MalformedPacket, match="data size 64"):
            link.query(query)
        assert link.query(query)[24:28] == hx("0080d445")
        transport.bus.shutdown()
        with pytest.raises(LinkClosed):
            link.query(query)
    arm.close()
