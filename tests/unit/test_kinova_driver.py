"""KinovaDriver against the in-process emulated JACO on python-can's virtual bus: state, units, commands, pacing,
stops. (Fault handling is in test_kinova_faults.py.)"""

import math
import time

import numpy as np
import pytest

from drivers.base import ControlMode, StopKind
from drivers.jaco.kinematics import ee_pose
from drivers.jaco.limits import HOME_RAD, JACO_LIMITS
from drivers.kinova.config import KinovaConfig
from drivers.kinova.driver import KinovaDriver
from drivers.kinova.emulator import SERIAL
from drivers.registry import create_driver
from waiting import wait_until


def stream(driver, dq, duration_s: float, rate_hz: float = 100.0) -> None:
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        driver.send_joint_velocity(np.asarray(dq, dtype=float))
        time.sleep(1.0 / rate_hz)


@pytest.fixture
def driver():
    d = KinovaDriver(KinovaConfig(transport="emulator", reply_timeout_s=0.5))   # generous: the cores are shared with the whole suite
    d.connect()
    try:
        yield d
    finally:
        d.disconnect()


def test_registry_creates_it_from_the_config_section_keys():
    from controller.config import load_config
    options = dict(load_config()["kinova"], transport="emulator")
    d = create_driver("kinova", **options)
    assert isinstance(d, KinovaDriver) and d.name == "kinova"
    # the flat TOML keys nest by transport in the driver's typed config
    assert (d.config.usb.vendor_id, d.config.can.channel, d.config.can.host_to_arm_id) == \
        (options["usb_vendor_id"], options["can_channel"], options["can_host_to_arm_id"])
    assert d.config.command_timeout_s == options["command_timeout_s"] == d.info.command_timeout_s
    with pytest.raises(ValueError, match="has no key 'can_chanel'"):
        create_driver("kinova", **{**options, "can_chanel": "can1"})
    with pytest.raises(ValueError, match="transport 'serial'"):
        KinovaConfig(transport="serial")
    with pytest.raises(ValueError, match="rate_hz"):
        KinovaConfig(transport="emulator", rate_hz=0)


def test_state_after_connect_is_si_and_matches_the_arm(driver):
    s1 = driver.read_state()
    s2 = driver.read_state()
    assert s1.mode == ControlMode.IDLE and not s1.faulted
    assert s2.seq == s1.seq + 1
    assert abs(s1.stamp_s - time.time()) < 1.0
    assert np.allclose(s1.q_rad, HOME_RAD, atol=1e-6)          # the emulator starts at home (in degrees)
    assert np.allclose(s1.ee_pose, ee_pose(s1.q_rad))
    assert np.allclose(s1.fingers, 0.0) and np.allclose(s1.dq_rad_s, 0.0)
    assert driver.info.serial == SERIAL and driver.info.dof == 6 and "joint_velocity" in driver.info.capabilities
    assert driver.emulator.snapshot().api_control               # connect took API control ...
    assert driver.emulator.snapshot().fifo_depth == 0           # ... and moved nothing


def test_velocity_command_moves_and_the_half_value_report_is_doubled(driver):
    stream(driver, [0, 0, 0, 0, 0, 0.3], 0.4)
    reported, truth = [], []
    for _ in range(10):   # medians over 0.1 s: a late point on the shared cores makes a brief dip
        stream(driver, [0, 0, 0, 0, 0, 0.3], 0.01)
        reported.append(driver.read_state().dq_rad_s[5])
        truth.append(math.radians(driver.emulator.snapshot().dq_deg_s[5]))
    state = driver.read_state()
    assert state.mode == ControlMode.JOINT_VELOCITY
    assert np.median(truth) == pytest.approx(0.3, abs=0.02)
    assert np.median(reported) == pytest.approx(np.median(truth), abs=0.03)  # not half of it
    assert state.q_rad[5] > 0.08


def test_velocity_over_the_hardware_maximum_is_scaled_keeping_direction(driver):
    big = np.array([0, 0, 0, 0, 2.0, 1.0])   # joint 5 max 48 deg/s = 0.838 rad/s
    stream(driver, big, 0.6)
    dq = np.radians(driver.emulator.snapshot().dq_deg_s)
    assert dq[4] == pytest.approx(JACO_LIMITS.speed_max_rad_s[4], rel=0.05)
    assert dq[4] <= JACO_LIMITS.speed_max_rad_s[4] + 1e-9
    assert dq[5] == pytest.approx(dq[4] / 2, rel=0.1)


def test_command_timeout_stops_the_arm(driver):
    stream(driver, [0.3, 0, 0, 0, 0, 0], 0.4)
    assert driver.read_state().dq_rad_s[0] > 0.2
    # no more commands: after command_timeout_s (0.1 s) the watchdog stops it (decelerating at 200 deg/s^2)
    assert wait_until(lambda: driver.read_state().mode == ControlMode.IDLE, 1.0)
    assert abs(driver.read_state().dq_rad_s[0]) < 0.01
    assert driver.emulator.snapshot().dq_deg_s[0] == 0.0


def test_stream_to_the_arm_is_paced_at_the_control_rate(driver):
    """The emulator round trip at 100 Hz: however fast the caller sends, the arm gets one velocity point per
    10 ms period (a faster stream would fill the firmware FIFO), and the state is refreshed every period."""
    log = driver.emulator.motion_log
    before = len(log)
    seq_stamps = set()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        driver.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.1]))
        seq_stamps.add(driver.read_state().stamp_s)
        time.sleep(0.0005)           # the caller sends at about 1-2 kHz
    elapsed = time.monotonic() - t0
    points = len(log) - before
    assert points <= 100 * elapsed + 3
    assert points >= 50 * elapsed    # a loose floor: the cores are shared with the rest of the suite
    assert len(seq_stamps) >= 50 * elapsed
    assert driver.emulator.snapshot().fifo_depth <= 5   # at most a few periods queued: no growing backlog


def test_position_command_reaches_the_goal_then_idles(driver):
    goal = HOME_RAD.copy()
    goal[5] += 0.1                   # joint 6 at its default 20 deg/s: about 0.4 s
    driver.send_joint_position(goal)
    assert driver.read_state().mode == ControlMode.JOINT_POSITION
    assert wait_until(lambda: driver.read_state().mode == ControlMode.IDLE, 3.0)
    assert np.allclose(driver.read_state().q_rad, goal, atol=math.radians(0.05))


def test_home_returns_to_the_home_pose(driver):
    stream(driver, [0, 0, 0, 0.3, 0, 0], 0.3)
    driver.home()
    assert wait_until(lambda: driver.read_state().mode == ControlMode.IDLE, 3.0)
    assert np.allclose(driver.read_state().q_rad, HOME_RAD, atol=math.radians(0.05))


@pytest.mark.parametrize("bad, words", [
    ([0, 2.9, 1.3, 4.2, 1.4], "expected 6 numbers"),
    ([0, 2.9, math.nan, 4.2, 1.4, 0], "finite"),
    ([0, 0.1, 1.3, 4.2, 1.4, 0], "joint 2 target 0.1000 rad is outside its limits"),
])
def test_bad_position_commands_never_reach_the_arm(driver, bad, words):
    before = len(driver.emulator.motion_log)
    with pytest.raises(ValueError, match=words):
        driver.send_joint_position(np.array(bad, dtype=float))
    with pytest.raises(ValueError, match="finite"):
        driver.send_joint_velocity(np.array([0, 0, np.inf, 0, 0, 0]))
    with pytest.raises(ValueError, match="0 \\(open\\) .. 1"):
        driver.send_fingers(np.array([0.5, 1.5, 0.0]))
    time.sleep(0.05)
    assert len(driver.emulator.motion_log) == before
    assert driver.read_state().mode == ControlMode.IDLE


def test_fingers_close_in_about_a_second_and_open(driver):
    driver.send_fingers(np.ones(3))
    time.sleep(0.5)
    half = driver.read_state().fingers
    assert np.all((half > 0.2) & (half < 0.8))
    assert wait_until(lambda: np.allclose(driver.read_state().fingers, 1.0, atol=0.01), 1.5)
    driver.send_fingers(np.array([0.0, 0.5, 0.0]))
    assert wait_until(lambda: np.allclose(driver.read_state().fingers, [0, 0.5, 0], atol=0.01), 1.5)


def test_fingers_move_while_velocity_streaming(driver):
    driver.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.1]))
    driver.send_fingers(np.array([0.6, 0.6, 0.6]))
    stream(driver, [0, 0, 0, 0, 0, 0.1], 1.2)
    assert np.allclose(driver.read_state().fingers, 0.6, atol=0.02)
    assert driver.read_state().mode == ControlMode.JOINT_VELOCITY


def _stopping_distance_deg(driver, kind) -> float:
    """How far joint 6 of the emulated arm travels from the moment the stop was acknowledged (the model's own
    motion, so the figure does not depend on how busy the machine is)."""
    stream(driver, [0, 0, 0, 0, 0, 0.6], 0.5)      # 34 deg/s
    assert math.radians(driver.emulator.snapshot().dq_deg_s[5]) > 0.5
    driver.stop(kind)                              # returns once the arm has acknowledged the stop packets
    at_stop = driver.emulator.snapshot()
    assert wait_until(lambda: driver.emulator.snapshot().dq_deg_s[5] == 0.0, 2.0)
    assert wait_until(lambda: driver.read_state().mode == ControlMode.IDLE, 1.0)
    if kind == StopKind.EMERGENCY:
        assert at_stop.dq_deg_s[5] == 0.0          # halted at once
    return driver.emulator.snapshot().q_deg[5] - at_stop.q_deg[5]


def test_stop_kinds_soft_quick_emergency(driver):
    # braking from 34 deg/s: soft at 200 deg/s^2 covers 2.9 deg, quick at 800 deg/s^2 0.7 deg, emergency none
    soft = _stopping_distance_deg(driver, StopKind.SOFT)
    quick = _stopping_distance_deg(driver, StopKind.QUICK)
    assert driver.emulator.snapshot().api_control
    emergency = _stopping_distance_deg(driver, StopKind.EMERGENCY)
    assert not driver.emulator.snapshot().api_control     # emergency drops API control ...
    assert 1.2 < soft < 3.0
    assert 0.0 <= quick < 0.9
    assert emergency == 0.0
    stream(driver, [0, 0, 0, 0, 0, 0.2], 0.3)             # ... and a new command takes it again
    assert driver.emulator.snapshot().api_control and driver.read_state().dq_rad_s[5] > 0.1


def test_stop_wins_over_a_queued_command(driver):
    driver.send_joint_velocity(np.array([0.3, 0, 0, 0, 0, 0]))
    driver.stop(StopKind.SOFT)
    time.sleep(0.1)
    assert driver.emulator.snapshot().dq_deg_s[0] == 0.0
    assert driver.read_state().mode == ControlMode.IDLE


def test_disconnect_releases_control_and_is_idempotent():
    d = KinovaDriver(KinovaConfig(transport="emulator"))
    assert d.round_trips == 0
    d.connect()
    d.connect()
    assert d.round_trips > 0                               # connect asked the arm who it is and took control
    emulator = d.emulator
    d.disconnect()
    d.disconnect()
    state = d.read_state()
    assert state.mode == ControlMode.DISCONNECTED and "disconnected" in state.faults
    assert np.allclose(state.q_rad, HOME_RAD, atol=1e-6)   # the last known state
    assert emulator.arm.api_control is False
    d.stop(StopKind.EMERGENCY)                              # still never raises
    d.send_joint_velocity(np.zeros(6))                      # dropped: the state says why
    d.connect()                                             # and it connects again, fault-free
    try:
        state = d.read_state()
        assert state.mode == ControlMode.IDLE and state.faults == ()
    finally:
        d.disconnect()


def test_the_actuators_torque_readings_are_in_the_state(driver):
    """Command 109 (angular force), polled every TORQUE_EVERY periods, in N m."""
    from drivers.kinova.driver import TORQUE_EVERY

    first = driver.read_state()
    assert first.tau_nm is not None and np.allclose(first.tau_nm, 0.0)
    driver.emulator.set_torques([1.5, -3.0, 6.5, -1.25, 0.5, 0.0])
    assert wait_until(lambda: np.allclose(driver.read_state().tau_nm, [1.5, -3.0, 6.5, -1.25, 0.5, 0.0]),
                      2.0 + TORQUE_EVERY / 100.0)
    polls = driver.emulator.requests[109], driver.emulator.requests[15]
    assert 0 < polls[0] <= polls[1] / TORQUE_EVERY + 1   # one torque query per TORQUE_EVERY state polls


def test_an_arm_without_torque_readings_is_driven_without_them(driver):
    """An arm that answers the torque query with no data (assumption A6 wrong for it): no torques from then
    on, no fault, and no further torque queries."""
    driver.emulator.set_torques(None)
    asked = driver.emulator.requests[109]
    assert wait_until(lambda: driver.read_state().tau_nm is None, 2.0)
    assert driver.emulator.requests[109] > asked
    state = driver.read_state()
    assert not state.faulted and state.mode == ControlMode.IDLE
    settled = driver.emulator.requests[109]
    time.sleep(0.3)
    assert driver.emulator.requests[109] == settled   # asked no more
