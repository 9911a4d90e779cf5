"""The JACO's limits and home pose, as data."""

import math

import numpy as np
import pytest

from drivers.base import ArmInfo, JointLimits
from drivers.jaco.limits import BOUNDED_JOINTS, HOME_RAD, JACO_LIMITS, arm_info, within_position_limits


def test_position_limits_in_kinova_degrees():
    assert isinstance(JACO_LIMITS, JointLimits)
    assert BOUNDED_JOINTS.tolist() == [False, True, True, False, False, False]
    np.testing.assert_allclose(np.degrees(JACO_LIMITS.lower_rad[1:3]), [47.0, 19.0])
    np.testing.assert_allclose(np.degrees(JACO_LIMITS.upper_rad[1:3]), [313.0, 341.0])
    for i in (0, 3, 4, 5):
        assert JACO_LIMITS.lower_rad[i] == -math.inf and JACO_LIMITS.upper_rad[i] == math.inf


def test_speeds_and_acceleration():
    np.testing.assert_allclose(np.degrees(JACO_LIMITS.speed_max_rad_s), [36, 36, 36, 48, 48, 48])
    np.testing.assert_allclose(np.degrees(JACO_LIMITS.speed_default_rad_s), [10, 10, 10, 20, 20, 20])
    np.testing.assert_allclose(np.degrees(JACO_LIMITS.accel_max_rad_s2), 200.0)
    assert np.all(JACO_LIMITS.speed_default_rad_s < JACO_LIMITS.speed_max_rad_s)


def test_limits_are_read_only():
    for array in (JACO_LIMITS.lower_rad, JACO_LIMITS.speed_max_rad_s, HOME_RAD):
        assert not array.flags.writeable


def test_home_is_within_limits_and_out_of_range_is_not():
    assert within_position_limits(HOME_RAD)
    q = HOME_RAD.copy()
    q[1] = math.radians(46.0)
    assert not within_position_limits(q)
    q[1] = np.nan
    assert not within_position_limits(q)
    q = np.tile(HOME_RAD, (3, 1))
    q[2, 2] = math.radians(342.0)
    assert within_position_limits(q).tolist() == [True, True, False]


def test_arm_info():
    info = arm_info(frozenset({"joint_velocity"}), serial="PJ00000001", command_timeout_s=0.1)
    assert isinstance(info, ArmInfo)
    assert (info.model, info.dof, info.n_fingers, info.serial) == ("j2n6s300", 6, 3, "PJ00000001")
    assert info.capabilities == {"joint_velocity"}
    np.testing.assert_array_equal(info.home_rad, HOME_RAD)
    assert info.limits is JACO_LIMITS


def test_a_backend_must_state_its_command_timeout():
    # The loop follows a replay through a late period by this timeout: no backend may fall back on a guess.
    with pytest.raises(TypeError, match="command_timeout_s"):
        ArmInfo(model="j2n6s300", dof=6, n_fingers=3, limits=JACO_LIMITS, home_rad=HOME_RAD.copy())
    with pytest.raises(TypeError, match="command_timeout_s"):
        arm_info(frozenset({"joint_velocity"}), serial="PJ00000001")
    assert arm_info(command_timeout_s=0.05).command_timeout_s == 0.05
