"""Frame inference (seed paper: end points per frame, single-linkage clusters, singletons discarded, the largest
cluster wins, ties the demonstrations cannot resolve go to the object)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.demonstrations import read_demonstration_dir, resample, sample_at
from learning.frames import (AlongMove, FrameChoice, FrameSettings, SegmentEnd, estimate_along_move, goal_along,
                             goal_in_base, infer_frame, pose_apply, pose_inverse_apply)
from learning.skills import segments_from_labels
from synthetic_tasks import EXPECTED_FRAMES, true_labels, write_demos


def _ends_by_primitive(directory):
    demos = read_demonstration_dir(directory)
    ends = {}
    for i, demo in enumerate(demos):
        r = resample(demo, 10.0)
        for s in segments_from_labels(true_labels(demo), r.t, float(demo.t[-1]), i):
            pose, _ = sample_at(demo, [s.t_end])
            ends.setdefault(s.label, []).append(SegmentEnd(pose[0], demo.objects, demo.name))
    return ends


def test_pose_transforms_invert():
    rng = np.random.default_rng(1)
    frame = np.concatenate([rng.normal(size=3), Rotation.random(random_state=2).as_quat()])
    pose = np.concatenate([rng.normal(size=3), Rotation.random(random_state=3).as_quat()])
    back = pose_apply(frame, pose_inverse_apply(frame, pose))
    np.testing.assert_allclose(back[:3], pose[:3], atol=1e-12)
    assert abs(abs(np.dot(back[3:], pose[3:])) - 1) < 1e-12


def test_frames_of_reach_then_move_relative_to_second_object(tmp_path):
    write_demos(tmp_path, cup_moves=True)
    ends = _ends_by_primitive(tmp_path)
    choices = [infer_frame(ends[k]) for k in range(5)]
    assert [c.frame for c in choices] == EXPECTED_FRAMES
    assert all(c.method == "largest-cluster" and not c.tied_with for c in choices)
    reach = choices[0]
    assert {c.frame: c.largest_cluster for c in reach.candidates}["bottle"] == 6
    # the goal in the bottle's frame is the known grasp offset (end-point scatter 3 mm)
    np.testing.assert_allclose(reach.goal_in_frame[:3], [-0.08, 0.0, 0.06], atol=0.004)


def test_object_that_never_moved_ties_with_robot_and_wins(tmp_path):
    write_demos(tmp_path, cup_moves=False)
    ends = _ends_by_primitive(tmp_path)
    carry = infer_frame(ends[2])
    assert carry.frame == "cup" and carry.method == "tie-to-object" and carry.tied_with == ("robot",)
    retreat = infer_frame(ends[4])   # robot point; the cup never moved either: the demos cannot tell them apart
    assert retreat.frame == "cup" and "robot" in retreat.tied_with
    assert infer_frame(ends[0]).frame == "bottle"   # the bottle moved: no tie


def test_singletons_are_discarded_and_fallbacks_reported():
    objects = [{"box": np.array([0.5 + 0.2 * i, 0, 0, 0, 0, 0, 1.0])} for i in range(3)]
    # three scattered end points near a moving box, each 0.1 m from the box centre along a different axis
    offsets = [np.array([0.1, 0, 0]), np.array([0, 0.1, 0]), np.array([0, 0, 0.1])]
    ends = [SegmentEnd(np.concatenate([o["box"][:3] + d, [0, 0, 0, 1]]), o) for o, d in zip(objects, offsets)]
    choice = infer_frame(ends)
    assert all(c.largest_cluster == 1 for c in choice.candidates)
    assert choice.frame == "box" and choice.method == "nearest-object"
    far = infer_frame(ends, FrameSettings(nearest_object_max_m=0.05))
    assert far.frame == "robot" and far.method == "robot-default"


def test_only_objects_present_in_every_demonstration_are_candidates():
    a = SegmentEnd(np.array([0.5, 0, 0, 0, 0, 0, 1.0]), {"cup": np.array([0.5, 0, -0.1, 0, 0, 0, 1.0])})
    b = SegmentEnd(np.array([0.5, 0.001, 0, 0, 0, 0, 1.0]), {})
    choice = infer_frame([a, b])
    assert [c.frame for c in choice.candidates] == ["robot"] and choice.frame == "robot"
    with pytest.raises(ValueError):
        infer_frame([])


def test_goal_follows_the_object_and_robot_goal_is_unchanged():
    choice = FrameChoice("bottle", np.array([0.1, 0, 0, 0, 0, 0, 1.0]), "largest-cluster")
    yaw90 = Rotation.from_euler("z", np.pi / 2).as_quat()
    goal = goal_in_base(choice, {"bottle": np.concatenate([[1.0, 2.0, 0.0], yaw90])})
    np.testing.assert_allclose(goal[:3], [1.0, 2.1, 0.0], atol=1e-12)
    robot = FrameChoice("robot", np.array([0.3, 0.2, 0.1, 0, 0, 0, 1.0]), "largest-cluster")
    np.testing.assert_array_equal(goal_in_base(robot, {}), robot.goal_in_frame)
    with pytest.raises(KeyError):
        goal_in_base(choice, {})
    again = FrameChoice.from_json_dict(choice.to_json_dict())
    assert again.frame == "bottle" and np.array_equal(again.goal_in_frame, choice.goal_in_frame)


def test_tie_between_objects_that_never_moved_goes_to_the_nearest():
    # two demonstrations with the same object poses: robot, bottle and mouth frames cannot be told apart
    objects = {"bottle": np.array([0.5, 0.0, 0.05, 0, 0, 0, 1.0]), "mouth": np.array([0.1, -0.4, 0.6, 0, 0, 0, 1.0])}
    near_mouth = [SegmentEnd(np.array([0.12 + d, -0.38, 0.58, 0, 0, 0, 1.0]), objects) for d in (0.0, 0.004)]
    choice = infer_frame(near_mouth)
    assert choice.frame == "mouth" and choice.method == "tie-to-object"
    assert set(choice.tied_with) == {"robot", "bottle"}
    near_bottle = [SegmentEnd(np.array([0.45 + d, 0.0, 0.1, 0, 0, 0, 1.0]), objects) for d in (0.0, 0.004)]
    assert infer_frame(near_bottle).frame == "bottle"


def test_a_mid_move_end_is_placed_at_its_fraction_of_the_move_wherever_the_move_goes():
    rng = np.random.default_rng(3)
    start_q, end_q = Rotation.random(6, random_state=4), Rotation.random(6, random_state=5)
    starts = np.column_stack([rng.uniform(-0.5, 0.5, (6, 3)), start_q.as_quat()])
    ends = np.column_stack([rng.uniform(-0.5, 0.5, (6, 3)), end_q.as_quat()])
    lift, turn = np.array([0.0, 0.0, 0.02]), Rotation.from_euler("x", 0.4)   # the hand turned 0.4 rad about its x
    points = np.column_stack([starts[:, :3] + 0.3 * (ends[:, :3] - starts[:, :3]) + lift
                              + rng.normal(0, 0.001, (6, 3)), (start_q * turn).as_quat()])
    along = estimate_along_move(starts, ends, points, 2, 4)
    assert (along.from_step, along.to_step) == (2, 4) and abs(along.fraction - 0.3) < 0.02
    np.testing.assert_allclose(along.offset_m, lift, atol=0.005)
    np.testing.assert_allclose(along.turn_from_start, [0.4, 0.0, 0.0], atol=1e-9)
    assert along.spread_m < 0.01
    # a new move: the goal at 30 % of the way, lifted; turned as demonstrated from the start (fraction 0) and
    # from the end (fraction 1)
    start = np.array([0.1, 0.2, 0.3, *Rotation.from_euler("z", 1.0).as_quat()])
    end = np.array([0.5, -0.2, 0.3, *Rotation.from_euler("y", 0.5).as_quat()])
    goal = goal_along(AlongMove(0, 2, 0.3, lift, along.turn_from_start), start, end)
    np.testing.assert_allclose(goal[:3], start[:3] + 0.3 * (end[:3] - start[:3]) + lift, atol=1e-12)
    for f, expected in ((0.0, Rotation.from_euler("z", 1.0) * turn), (1.0, Rotation.from_euler("y", 0.5) * turn)):
        goal = goal_along(AlongMove(0, 2, f, lift, turn.as_rotvec(), turn.as_rotvec()), start, end)
        assert (Rotation.from_quat(goal[3:]).inv() * expected).magnitude() < 1e-9
    assert AlongMove.from_json_dict(along.to_json_dict()).to_json_dict() == along.to_json_dict()
    # moves under 1 cm give no fraction to place anything at
    short = np.column_stack([starts[:, :3] + 0.001, end_q.as_quat()])
    assert estimate_along_move(starts, short, points, 2, 4) is None
