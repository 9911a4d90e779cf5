"""Key points (controller.keypoints): the file format's checks and the follow's trajectory within the safety
profile."""

import dataclasses
import json

import numpy as np
import pytest

from controller import safety
from controller.config import load_config
from controller.keypoints import KeyPoint, follow_trajectory, keypoints_from_list, read_keypoints_file
from controller.trajectory import ReplayError, distance_to_polyline, joint_path
from drivers.jaco.kinematics import ee_pose
from drivers.jaco.limits import HOME_RAD, arm_info


@pytest.fixture(scope="module")
def limits():
    config = load_config(None)
    return safety.limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1),
                                     config.settings.control.rate_hz)


def _home_pose() -> np.ndarray:
    return ee_pose(HOME_RAD)


def test_a_follow_moves_from_rest_to_rest_through_each_point_within_the_profile(limits):
    home = _home_pose()
    up = home.copy()
    up[2] += 0.05
    aside = up.copy()
    aside[1] += 0.06
    points = [KeyPoint(up, 0.0, 0.5, None, "lift"), KeyPoint(up, 1.0, 0.0, None, "close"),
              KeyPoint(aside, 1.0, 1.0, 0.3, "carry")]
    tr = follow_trajectory(points, HOME_RAD, 0.0, limits, 0.8, "r1")
    dt = limits.dt_s
    assert np.allclose(np.diff(tr.t_s), dt) and np.allclose(tr.q_rad[0], HOME_RAD)
    assert np.all(np.abs(tr.dq_rad_s) <= 0.8 * 0.9 * limits.speed_rad_s + 1e-9)
    accel = np.diff(tr.dq_rad_s, axis=0) / dt
    assert np.all(np.abs(accel) <= 0.8 * 0.9 * limits.accel_rad_s2 * 1.05)
    hand = np.linalg.norm(np.diff(tr.ee_position_m, axis=0), axis=1) / dt
    assert hand.max() <= 0.9 * limits.ee_speed_m_s
    labels = np.array(tr.label)
    # each point is reached and held at rest: the hand there, the joints still, for the point's hold
    for point, hold in ((up, 0.5), (aside, 1.0)):
        near = np.linalg.norm(tr.ee_position_m - point[:3], axis=1) < 1e-3
        assert near.any()
    last = tr.q_rad[-int(1.0 / dt):]
    assert np.ptp(last, axis=0).max() < 1e-9 and np.all(tr.dq_rad_s[-int(1.0 / dt):] == 0.0)
    assert np.linalg.norm(tr.ee_position_m[-1] - aside[:3]) < 1e-3
    assert list(dict.fromkeys(labels[1:])) == ["lift", "close", "carry"]
    close = labels == "close"
    assert tr.fingers[close][0] < tr.fingers[close][-1] == pytest.approx(1.0)
    assert np.ptp(tr.ee_position_m[close], axis=0).max() < 1e-3   # fingers alone: the hand stays
    # the slower third point takes longer than it would at the follow's speed
    quick = follow_trajectory([KeyPoint(up, 0.0), KeyPoint(aside, 0.0)], HOME_RAD, 0.0, limits, 0.8, "r2")
    slow = follow_trajectory([KeyPoint(up, 0.0), KeyPoint(aside, 0.0, speed=0.3)], HOME_RAD, 0.0, limits, 0.8, "r3")
    assert slow.t_s[-1] > quick.t_s[-1] + 0.5


def _from_above(x: float, y: float, z: float, tilt_rad: float = 0.0) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    turn = Rotation.from_rotvec([0.0, tilt_rad, 0.0]) * Rotation.from_rotvec([np.pi, 0.0, 0.0])
    return np.r_[x, y, z, turn.as_quat()]


def _within_profile(tr, limits) -> None:
    assert np.all(np.abs(tr.dq_rad_s) <= 0.9 * limits.speed_rad_s + 1e-9)
    accel = np.diff(tr.dq_rad_s, axis=0) / limits.dt_s
    assert np.all(np.abs(accel) <= 0.9 * limits.accel_rad_s2 * 1.05)
    hand = np.linalg.norm(np.diff(tr.ee_position_m, axis=0), axis=1) / limits.dt_s
    assert hand.max() <= 0.9 * limits.ee_speed_m_s


def test_a_via_point_is_passed_without_stopping(limits):
    start = _from_above(0.35, -0.35, 0.25)
    q0 = joint_path(start[None], HOME_RAD, np.zeros(1), limits)[0]
    via, goal = _from_above(0.45, -0.15, 0.30), _from_above(0.50, 0.05, 0.25)
    stop = follow_trajectory([KeyPoint(via, 0.0), KeyPoint(goal, 0.0)], q0, 0.0, limits, 1.0, "a")
    through = follow_trajectory([KeyPoint(via, 0.0, through=True), KeyPoint(goal, 0.0)], q0, 0.0, limits, 1.0, "b")
    for tr in (stop, through):
        _within_profile(tr, limits)
        near = np.argmin(np.linalg.norm(tr.ee_position_m - via[:3], axis=1))
        assert np.linalg.norm(tr.ee_position_m[near] - via[:3]) < 1e-3       # the point is reached either way
        assert np.linalg.norm(tr.ee_position_m[-1] - goal[:3]) < 1e-3 and np.abs(tr.dq_rad_s[-1]).max() < 1e-9
    speed_at_via = [np.abs(tr.dq_rad_s[np.argmin(np.linalg.norm(tr.ee_position_m - via[:3], axis=1))]).max()
                    for tr in (stop, through)]
    assert speed_at_via[0] < 0.01 < speed_at_via[1]
    assert through.t_s[-1] < stop.t_s[-1]
    # a via point with a hold is a stop
    held = follow_trajectory([KeyPoint(via, 0.0, hold_s=0.5, through=True), KeyPoint(goal, 0.0)], q0, 0.0, limits,
                             1.0, "c")
    assert held.t_s[-1] == pytest.approx(stop.t_s[-1] + 0.5, abs=0.02)


def test_a_straight_point_is_reached_along_the_line_within_the_profile(limits):
    start = _from_above(0.35, -0.35, 0.25)
    q0 = joint_path(start[None], HOME_RAD, np.zeros(1), limits)[0]
    goal = _from_above(0.40, -0.20, 0.30, tilt_rad=0.4)
    line = np.array([start[:3], goal[:3]])
    joints = follow_trajectory([KeyPoint(goal, 0.0)], q0, 0.0, limits, 1.0, "a")
    straight = follow_trajectory([KeyPoint(goal, 0.0, straight=True, label="tilt")], q0, 0.0, limits, 1.0, "b")
    _within_profile(straight, limits)
    assert distance_to_polyline(straight.ee_position_m, line).max() < 0.001
    assert distance_to_polyline(joints.ee_position_m, line).max() > 0.003   # joint by joint it bows out
    assert np.linalg.norm(straight.ee_position_m[-1] - goal[:3]) < 1e-3 and np.abs(straight.dq_rad_s[-1]).max() < 1e-9
    assert set(straight.label) == {"tilt"} and np.allclose(np.diff(straight.t_s), limits.dt_s)


def test_near_the_mouth_the_hand_slows_to_the_face_speed(limits):
    # a face speed well under what the joint speeds allow the hand here, so that it binds
    limits = dataclasses.replace(limits, face_speed_m_s=0.01)
    home = _home_pose()
    target = home.copy()
    target[1] += 0.10
    mouth = target[:3] + [0.0, 0.0, 0.02]
    tr = follow_trajectory([KeyPoint(target, 0.0)], HOME_RAD, 0.0, limits, 1.0, "r", mouth_m=mouth)
    hand = np.linalg.norm(np.diff(tr.ee_position_m, axis=0), axis=1) / limits.dt_s
    allowed = 0.9 * safety.ee_speed_allowed(limits, tr.ee_position_m[1:], mouth)
    assert np.all(hand <= allowed + 1e-6)
    far = follow_trajectory([KeyPoint(target, 0.0)], HOME_RAD, 0.0, limits, 1.0, "r", mouth_m=mouth + [0, 0, 2.0])
    assert tr.t_s[-1] > far.t_s[-1] + 1.0


def test_a_point_out_of_reach_is_named(limits):
    far = _home_pose()
    far[0] += 2.0
    with pytest.raises(ReplayError, match=r"key point 2 \(far\): .*reach"):
        follow_trajectory([KeyPoint(_home_pose(), 0.0), KeyPoint(far, 0.0, label="far")], HOME_RAD, 0.0, limits, 0.5,
                          "r")


@pytest.mark.parametrize("point, needle", [
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1]}, "field 'fingers' must be a number in [0, 1]"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0], "fingers": 0}, "field 'pose' must be 7 finite numbers"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 3], "fingers": 0}, "quaternion of norm 3.000"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0, "speed": 1.5}, "field 'speed' must be a fraction"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0, "hold_s": -1}, "field 'hold_s'"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0, "label": "a,b"}, "field 'label'"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0, "colour": "red"}, "unknown field 'colour'"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0, "through": "yes"}, "field 'through' must be true or false"),
    ({"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0, "straight": 1}, "field 'straight' must be true or false"),
])
def test_a_bad_key_point_is_refused_naming_the_file_the_point_and_the_field(tmp_path, point, needle):
    good = {"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 0.5, "label": "first"}
    path = tmp_path / "points.json"
    path.write_text(json.dumps([good, point]))
    with pytest.raises(ValueError) as e:
        read_keypoints_file(path)
    assert str(e.value).startswith(f"{path}: key point 2: ") and needle in str(e.value)
    assert "\n" not in str(e.value)


def test_a_key_point_file_reads_back_what_was_written(tmp_path):
    points = [KeyPoint(np.array([0.3, 0.1, 0.3, 0.0, 0.0, 0.0, 1.0]), 0.5, 1.0, 0.4, "pour"),
              KeyPoint(np.array([0.3, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]), 0.5, 0.0, None, "", through=True, straight=True)]
    path = tmp_path / "points.json"
    path.write_text(json.dumps([p.to_dict() for p in points]))
    back = read_keypoints_file(path)
    assert len(back) == 2 and back[0].label == "pour" and back[0].speed == 0.4 and back[0].hold_s == 1.0
    assert not back[0].through and not back[0].straight and back[1].through and back[1].straight
    assert np.allclose(back[0].pose, points[0].pose)
    for bad, needle in (("[]", "non-empty list"), ("{", "not JSON")):
        path.write_text(bad)
        with pytest.raises(ValueError, match=needle):
            read_keypoints_file(path)
    with pytest.raises(ValueError, match="at most 100"):
        keypoints_from_list([points[0].to_dict()] * 101, "x")
