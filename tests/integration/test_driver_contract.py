"""The behavioural contract of `drivers.base.ArmDriver`, run against every driver in drivers_under_test.DRIVERS:
the state, velocity commands, the command-timeout stop, fingers, home and position motions, the stop kinds,
bad input, and (where a driver can inject one) faults. The same assertions hold for the simulator and for the
Kinova driver on its emulator, so the controller can rely on them whatever the arm is.

Motions are small (a tenth of a radian on joints that clear everything from the home pose) so that each test
takes about a second of the driver's time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.base import ArmDriver, ControlMode, StopKind
from drivers.jaco.kinematics import ee_pose

from drivers_under_test import DRIVERS, DriverUnderTest

# Joints 1, 4 and 6 turn freely from the home pose; the command keeps every other joint still.
VELOCITY_RAD_S = np.array([0.2, 0.0, 0.0, 0.3, 0.0, -0.3])
SPEED_TOLERANCE = 0.10          # relative, on the measured speed during a steady stream
STILL_RAD = 2e-3                # "not moving": less than this over the observation window


@pytest.fixture(params=sorted(DRIVERS))
def dut(request) -> DriverUnderTest:
    under_test = DRIVERS[request.param]()
    under_test.driver.connect()
    try:
        yield under_test
    finally:
        under_test.driver.disconnect()


def wait_until(dut: DriverUnderTest, predicate, timeout_s: float, step_s: float = 0.02) -> bool:
    elapsed = 0.0
    while elapsed < timeout_s:
        if predicate():
            return True
        dut.wait(step_s)
        elapsed += step_s
    return predicate()


def travel_over(dut: DriverUnderTest, seconds: float) -> float:
    """How far (max over joints, rad) the arm moves while `seconds` pass without a command."""
    q0 = dut.driver.read_state().q_rad
    dut.wait(seconds)
    return float(np.max(np.abs(dut.driver.read_state().q_rad - q0)))


def test_state_after_connect(dut):
    d: ArmDriver = dut.driver
    info = d.info
    s1, s2 = d.read_state(), d.read_state()
    assert s1.mode == ControlMode.IDLE and not s1.faulted
    assert s2.seq == s1.seq + 1 and s2.stamp_s >= s1.stamp_s
    assert s1.q_rad.shape == (info.dof,) and s1.dq_rad_s.shape == (info.dof,)
    assert s1.fingers.shape == (info.n_fingers,) and np.all((s1.fingers >= 0) & (s1.fingers <= 1))
    assert np.all(s1.q_rad >= info.limits.lower_rad) and np.all(s1.q_rad <= info.limits.upper_rad)
    assert np.max(np.abs(s1.dq_rad_s)) < 1e-2
    # The end-effector pose is the JACO's forward kinematics of the joint angles, in the base frame.
    assert s1.ee_pose.shape == (7,) and math.isclose(float(np.linalg.norm(s1.ee_pose[3:])), 1.0, abs_tol=1e-6)
    expected = ee_pose(s1.q_rad)
    assert np.linalg.norm(s1.ee_pose[:3] - expected[:3]) < 1e-3
    assert abs(float(np.dot(s1.ee_pose[3:], expected[3:]))) > 1 - 1e-6
    assert {"joint_velocity", "joint_position", "fingers"} <= set(info.capabilities)
    # At rest, connected and untouched, the arm stays where it is.
    assert travel_over(dut, 0.3) < STILL_RAD


def test_connect_and_disconnect_are_idempotent_and_a_disconnected_state_says_so(dut):
    d = dut.driver
    d.connect()
    assert not d.read_state().faulted
    q = d.read_state().q_rad
    d.disconnect()
    d.disconnect()
    state = d.read_state()
    assert state.faulted and state.mode in (ControlMode.DISCONNECTED, ControlMode.FAULT)
    np.testing.assert_allclose(state.q_rad, q, atol=1e-3)   # the last known state, not zeros
    d.stop(StopKind.EMERGENCY)                               # stop works in every state
    d.send_joint_velocity(VELOCITY_RAD_S)                    # dropped while disconnected, no exception
    d.connect()
    assert not d.read_state().faulted and d.read_state().mode == ControlMode.IDLE


def test_a_velocity_stream_moves_the_joints_at_the_commanded_speed(dut):
    d = dut.driver
    q_start = d.read_state().q_rad
    dut.stream_velocity(VELOCITY_RAD_S, 0.3)                 # accelerate (200 deg/s^2 takes < 0.1 s)
    s1 = d.read_state()
    assert s1.mode == ControlMode.JOINT_VELOCITY
    dut.stream_velocity(VELOCITY_RAD_S, 0.3)
    s2 = d.read_state()
    measured = (s2.q_rad - s1.q_rad) / (s2.stamp_s - s1.stamp_s)
    moving = VELOCITY_RAD_S != 0
    np.testing.assert_allclose(measured[moving], VELOCITY_RAD_S[moving], rtol=SPEED_TOLERANCE)
    np.testing.assert_allclose(s2.dq_rad_s[moving], VELOCITY_RAD_S[moving], rtol=SPEED_TOLERANCE)
    assert np.max(np.abs((s2.q_rad - q_start)[~moving])) < STILL_RAD
    # The end-effector pose keeps following the joints.
    assert np.linalg.norm(s2.ee_pose[:3] - ee_pose(s2.q_rad)[:3]) < 1e-3


def test_velocities_over_the_hardware_maxima_are_scaled_down_together(dut):
    d = dut.driver
    speed_max = d.info.limits.speed_max_rad_s
    command = np.array([10.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    dut.stream_velocity(command, 0.35)
    s1 = d.read_state()
    dut.stream_velocity(command, 0.1)
    s2 = d.read_state()
    measured = (s2.q_rad - s1.q_rad) / (s2.stamp_s - s1.stamp_s)
    assert np.all(np.abs(measured) <= speed_max * (1 + SPEED_TOLERANCE))
    # The direction is kept: joint 4 moves at half joint 1's speed, as commanded.
    assert measured[0] > 0.5 * speed_max[0]
    assert measured[3] / measured[0] == pytest.approx(0.5, rel=0.15)
    d.stop(StopKind.QUICK)


def test_without_new_commands_the_arm_stops_by_itself(dut):
    """The command timeout (100 ms by default): a client that freezes mid-stream must not leave the arm moving."""
    d = dut.driver
    dut.stream_velocity(VELOCITY_RAD_S, 0.3)
    q_last_command = d.read_state().q_rad
    dut.wait(0.5)                                    # timeout + braking from 0.3 rad/s at 200 deg/s^2, with room
    s = d.read_state()
    coasted = float(np.max(np.abs(s.q_rad - q_last_command)))
    # At most the timeout's worth of motion plus braking (0.3 rad/s * (0.1 s + 0.05 s) = 0.045 rad), with slack:
    # the timeout the driver reports (the control loop relies on it to follow a replay through a late period).
    assert d.info.command_timeout_s == pytest.approx(0.1)
    assert coasted < 0.3 * (d.info.command_timeout_s + 0.15)
    assert s.mode == ControlMode.IDLE and np.max(np.abs(s.dq_rad_s)) < 1e-2
    assert travel_over(dut, 0.3) < STILL_RAD


@pytest.mark.parametrize("name", sorted(DRIVERS))
def test_the_driver_reports_the_command_timeout_it_was_given(name):
    """The control loop follows a replay through a late period by this figure (ArmInfo.command_timeout_s)."""
    for timeout_s in (0.05, 0.2):
        under_test = DRIVERS[name](command_timeout_s=timeout_s)
        under_test.driver.connect()   # the Kinova driver builds its ArmInfo anew on connect (the arm's serial)
        try:
            assert under_test.driver.info.command_timeout_s == pytest.approx(timeout_s)
        finally:
            under_test.driver.disconnect()


@pytest.mark.parametrize("bad", [
    np.array([0.1, 0.0, 0.0, math.nan, 0.0, 0.0]),
    np.array([0.1, 0.0, 0.0, math.inf, 0.0, 0.0]),
    np.array([0.1, 0.0, 0.0]),
    np.full((2, 3), 0.1),   # six numbers, but not one per joint
    np.full((6, 1), 0.1),
    "fast",
])
def test_malformed_velocity_commands_are_refused_and_never_move_the_arm(dut, bad):
    d = dut.driver
    with pytest.raises(ValueError, match="send_joint_velocity"):
        d.send_joint_velocity(bad)
    assert travel_over(dut, 0.2) < STILL_RAD


def test_position_targets_outside_the_limits_are_refused(dut):
    d = dut.driver
    target = d.info.home_rad.copy()
    target[1] = d.info.limits.lower_rad[1] - 0.1
    with pytest.raises(ValueError, match="joint 2"):
        d.send_joint_position(target)
    with pytest.raises(ValueError):
        d.send_joint_position(np.full(6, math.nan))
    with pytest.raises(ValueError, match="shape"):
        d.send_joint_position(d.info.home_rad.reshape(2, 3))
    assert travel_over(dut, 0.2) < STILL_RAD


def test_position_motion_and_home(dut):
    d = dut.driver
    home = d.info.home_rad
    offset = np.array([0.08, 0.0, 0.0, 0.1, 0.0, -0.1])
    d.send_joint_position(home + offset)
    dut.wait(0.1)
    assert d.read_state().mode == ControlMode.JOINT_POSITION
    assert wait_until(dut, lambda: d.read_state().mode == ControlMode.IDLE, 5.0)
    np.testing.assert_allclose(d.read_state().q_rad, home + offset, atol=5e-3)
    d.home()
    dut.wait(0.1)
    assert d.read_state().mode == ControlMode.JOINT_POSITION
    assert wait_until(dut, lambda: d.read_state().mode == ControlMode.IDLE, 5.0)
    np.testing.assert_allclose(d.read_state().q_rad, home, atol=5e-3)
    assert travel_over(dut, 0.2) < STILL_RAD


def test_fingers_take_about_a_second_to_close_and_open(dut):
    d = dut.driver
    n = d.info.n_fingers
    d.send_fingers(np.ones(n))
    dut.wait(0.3)
    partway = d.read_state().fingers
    assert np.all(partway > 0.05) and np.all(partway < 0.9)   # moving, not jumping
    assert wait_until(dut, lambda: np.all(d.read_state().fingers > 0.9), 2.5)
    d.send_fingers(np.zeros(n))
    assert wait_until(dut, lambda: np.all(d.read_state().fingers < 0.1), 2.5)
    with pytest.raises(ValueError, match="send_fingers"):
        d.send_fingers(np.full(n, 1.5))
    with pytest.raises(ValueError, match="send_fingers"):
        d.send_fingers(np.full(n + 1, 0.5))


@pytest.mark.parametrize("kind", list(StopKind))
def test_every_stop_kind_brings_the_arm_to_rest_where_it_is(dut, kind):
    d = dut.driver
    dut.stream_velocity(VELOCITY_RAD_S, 0.3)
    q_at_stop = d.read_state().q_rad
    d.stop(kind)
    dut.wait(0.3)
    s = d.read_state()
    # Braking from 0.3 rad/s at the acceleration limit covers 0.013 rad; quicker kinds cover less.
    assert float(np.max(np.abs(s.q_rad - q_at_stop))) < 0.03
    assert s.mode == ControlMode.IDLE and not s.faulted
    assert travel_over(dut, 0.3) < STILL_RAD
    # The arm takes new commands after a stop (latching an e-stop is the controller's job).
    dut.stream_velocity(VELOCITY_RAD_S, 0.2)
    assert d.read_state().mode == ControlMode.JOINT_VELOCITY


def test_an_unknown_stop_kind_still_stops_the_arm(dut):
    d = dut.driver
    dut.stream_velocity(VELOCITY_RAD_S, 0.3)
    q_at_stop = d.read_state().q_rad
    d.stop("brake-gently-please")                   # not a StopKind: must not raise, must stop
    dut.wait(0.3)
    assert float(np.max(np.abs(d.read_state().q_rad - q_at_stop))) < 0.03
    assert travel_over(dut, 0.3) < STILL_RAD


def test_stop_interrupts_a_position_motion(dut):
    d = dut.driver
    target = d.info.home_rad + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])  # 1.7 s at 10 deg/s
    d.send_joint_position(target)
    dut.wait(0.5)
    d.stop(StopKind.QUICK)
    dut.wait(0.3)
    q = d.read_state().q_rad
    assert travel_over(dut, 0.5) < STILL_RAD
    assert abs(q[0] - target[0]) > 0.1              # it did not carry on to the target
    assert d.read_state().mode == ControlMode.IDLE


def test_stop_works_in_every_state_and_never_raises(dut):
    d = dut.driver
    for kind in StopKind:
        d.stop(kind)                                 # idle
    d.send_fingers(np.ones(d.info.n_fingers))
    d.stop(StopKind.SOFT)                            # fingers moving: they stop where they are
    dut.wait(0.3)
    f = d.read_state().fingers
    dut.wait(0.5)
    np.testing.assert_allclose(d.read_state().fingers, f, atol=0.02)
    d.disconnect()
    for kind in StopKind:
        d.stop(kind)                                 # disconnected


def test_a_fault_stops_the_arm_drops_commands_until_reconnect(dut):
    d = dut.driver
    if not hasattr(d, "inject_fault"):
        pytest.skip(f"{type(d).__name__} cannot inject a fault")
    dut.stream_velocity(VELOCITY_RAD_S, 0.2)
    d.inject_fault("test: joint 2 over current")
    dut.wait(0.3)
    s = d.read_state()
    assert s.faulted and s.mode == ControlMode.FAULT
    assert any("over current" in f for f in s.faults)
    d.send_joint_velocity(VELOCITY_RAD_S)            # dropped, no exception
    assert travel_over(dut, 0.3) < STILL_RAD
    d.reconnect()
    s = d.read_state()
    assert not s.faulted and s.mode == ControlMode.IDLE
    assert travel_over(dut, 0.3) < STILL_RAD           # a reconnect never moves the arm by itself
