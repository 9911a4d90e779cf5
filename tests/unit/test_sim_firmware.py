"""The firmware model of the simulated JACO (drivers.sim.firmware), tick by tick, without physics."""

import math

import numpy as np
import pytest

from drivers.base import ControlMode, StopKind
from drivers.jaco.limits import HOME_RAD, JACO_LIMITS
from drivers.sim.firmware import QUICK_STOP_DECEL_FACTOR, Firmware, FirmwareTiming

DT = 0.01
ACCEL = JACO_LIMITS.accel_max_rad_s2


def firmware(q=HOME_RAD, **timing) -> Firmware:
    return Firmware(JACO_LIMITS, 3, FirmwareTiming(**timing), np.array(q, dtype=float))


def run(fw: Firmware, t0: float, seconds: float, command=None) -> float:
    """Tick for `seconds` from time t0, re-sending `command` every period if given; returns the end time."""
    t = t0
    for _ in range(int(round(seconds / DT))):
        if command is not None:
            fw.command_velocity(command, t)
        fw.tick(t)
        t += DT
    return t


def test_velocity_is_reached_within_the_acceleration_limit_and_held():
    fw = firmware()
    v = np.array([0.3, 0.0, 0.0, 0.5, 0.0, 0.0])
    fw.command_velocity(v, 0.0)
    fw.tick(0.0)
    # One period changes the velocity by at most a * dt on the joint that needs it most (the others in step).
    assert np.all(np.abs(fw.dq_ref) <= ACCEL * DT + 1e-12)
    assert fw.dq_ref[3] == pytest.approx(ACCEL[3] * DT) and fw.dq_ref[0] == pytest.approx(0.6 * fw.dq_ref[3])
    run(fw, DT, 0.3, v)
    np.testing.assert_allclose(fw.dq_ref, v)
    assert fw.mode == ControlMode.JOINT_VELOCITY


def test_over_speed_commands_are_scaled_together_to_the_hardware_maximum():
    fw = firmware()
    command = np.array([2.0, 0.0, 0.0, 1.0, 0.0, 0.0])   # joint 1 max is 36 deg/s = 0.628 rad/s
    run(fw, 0.0, 0.5, command)
    assert fw.dq_ref[0] == pytest.approx(JACO_LIMITS.speed_max_rad_s[0])
    assert fw.dq_ref[3] == pytest.approx(0.5 * fw.dq_ref[0])


def test_the_latest_command_holds_until_the_timeout_then_the_arm_brakes_to_rest():
    fw = firmware(command_timeout_s=0.1)
    v = np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.0])
    t = run(fw, 0.0, 0.3, v)
    last_command = t - DT
    # Held at full speed while the last command is younger than the timeout...
    while t - last_command <= 0.1 + 1e-9:
        fw.tick(t)
        assert fw.dq_ref[3] == pytest.approx(0.4)
        t += DT
    # ...then braked at the acceleration limit: 0.4 rad/s at 3.49 rad/s^2 takes 0.115 s.
    fw.tick(t)
    assert fw.mode == ControlMode.STOPPING and fw.watchdog_stops == 1
    t = run(fw, t + DT, 0.12)
    assert fw.mode == ControlMode.IDLE and not np.any(fw.dq_ref)


def test_a_longer_configured_timeout_holds_longer():
    fw = firmware(command_timeout_s=0.5)
    v = np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.0])
    t = run(fw, 0.0, 0.2, v)
    t = run(fw, t, 0.45)
    assert fw.dq_ref[3] == pytest.approx(0.4) and fw.watchdog_stops == 0


def test_bounded_joints_brake_onto_their_position_limit_and_stay_there():
    q = HOME_RAD.copy()
    q[1] = JACO_LIMITS.upper_rad[1] - 0.05          # joint 2, 0.05 rad from its upper limit
    fw = firmware(q)
    run(fw, 0.0, 1.0, np.array([0.0, 0.6, 0.0, 0.0, 0.0, 0.0]))
    assert fw.q_ref[1] <= JACO_LIMITS.upper_rad[1]
    assert fw.q_ref[1] == pytest.approx(JACO_LIMITS.upper_rad[1], abs=1e-3)
    assert fw.dq_ref[1] == pytest.approx(0.0, abs=1e-9)
    # Continuous joints have no such limit: joint 1 turns past 2 pi.
    fw2 = firmware()
    run(fw2, 0.0, 11.0, np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert fw2.q_ref[0] > 2 * math.pi


def test_a_position_motion_moves_all_joints_together_at_the_default_speed_and_arrives():
    fw = firmware()
    target = HOME_RAD + np.array([0.2, 0.1, 0.0, -0.4, 0.0, 0.0])
    fw.command_position(target)
    t, speeds = 0.0, []
    while fw.mode == ControlMode.JOINT_POSITION and t < 10:
        fw.tick(t)
        speeds.append(fw.dq_ref.copy())
        t += DT
    assert fw.mode == ControlMode.IDLE
    np.testing.assert_allclose(fw.q_ref, target, atol=1e-9)
    speeds = np.array(speeds)
    assert np.all(np.abs(speeds) <= JACO_LIMITS.speed_default_rad_s + 1e-9)
    # Straight line in joint space: every sample is a multiple of the total displacement.
    direction = (target - HOME_RAD) / np.linalg.norm(target - HOME_RAD)
    for v in speeds[np.linalg.norm(speeds, axis=1) > 1e-6]:
        assert abs(np.dot(v / np.linalg.norm(v), direction)) == pytest.approx(1.0, abs=1e-6)
    # Joint 4 (0.4 rad at 20 deg/s) and joint 1 (0.2 rad at 10 deg/s) both need 1.15 s at cruise: about 1.3 s.
    assert 1.1 < t < 1.6


@pytest.mark.parametrize("kind", [StopKind.SOFT, StopKind.QUICK])
def test_soft_and_quick_stops_brake_at_their_deceleration(kind):
    fw = firmware()
    v = np.array([0.0, 0.0, 0.0, 0.6, 0.0, 0.0])
    t = run(fw, 0.0, 0.4, v)
    fw.stop(kind)
    assert fw.mode == ControlMode.STOPPING
    factor = QUICK_STOP_DECEL_FACTOR if kind is StopKind.QUICK else 1.0
    periods = 0
    while fw.mode == ControlMode.STOPPING:
        fw.tick(t)
        t += DT
        periods += 1
    assert periods == math.ceil(0.6 / (factor * ACCEL[3] * DT) - 1e-9)
    # A command sent before the stop does not resume: the stop dropped it.
    run(fw, t, 0.2)
    assert not np.any(fw.dq_ref)


def test_an_emergency_stop_zeroes_the_velocity_at_once_and_holds_the_measured_position():
    fw = firmware()
    run(fw, 0.0, 0.4, np.array([0.0, 0.0, 0.0, 0.6, 0.0, 0.0]))
    measured = fw.q_ref - 0.001
    fw.stop(StopKind.EMERGENCY, measured)
    assert fw.mode == ControlMode.IDLE and not np.any(fw.dq_ref)
    np.testing.assert_allclose(fw.q_ref, measured)
    fw.tick(1.0)
    np.testing.assert_allclose(fw.q_ref, measured)


def test_fingers_close_at_full_travel_per_close_time_and_stop_freezes_them():
    fw = firmware(finger_close_time_s=1.0)
    fw.command_fingers(np.ones(3))
    t = 0.0
    for _ in range(50):
        fw.tick(t)
        t += DT
    np.testing.assert_allclose(fw.finger_ref, 0.5)
    fw.stop(StopKind.SOFT)
    run(fw, t, 0.5)
    np.testing.assert_allclose(fw.finger_ref, 0.5)
    fw.command_fingers(np.array([2.0, -1.0, 0.5]))  # clipped into 0..1
    np.testing.assert_allclose(fw.finger_target, [1.0, 0.0, 0.5])


def test_hold_takes_the_measured_state_and_never_moves():
    fw = firmware()
    run(fw, 0.0, 0.2, np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]))
    q = HOME_RAD + 0.01
    fw.hold(q, np.array([0.2, 0.2, 0.2]))
    run(fw, 1.0, 0.5)
    np.testing.assert_allclose(fw.q_ref, q)
    np.testing.assert_allclose(fw.finger_ref, 0.2)
    assert fw.mode == ControlMode.IDLE


@pytest.mark.parametrize("field", ["control_period_s", "command_timeout_s", "finger_close_time_s"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_bad_timing_is_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        FirmwareTiming(**{field: value})
