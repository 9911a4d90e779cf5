"""Steps made joint by joint: the rule that finds them in the recorded joint angles (learning.joint_lines) and the
replay's joint path that moves them the same way (controller.trajectory.plan_joint_path)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from controller import safety
from controller.config import load_config
from controller.trajectory import ReplayError, joint_path, nearest_configuration, plan_joint_path
from drivers.jaco.kinematics import ee_pose
from drivers.jaco.limits import HOME_RAD, arm_info
from learning.demonstrations import JOINT_COLUMNS, Demonstration
from learning.joint_lines import line_deviation, moved_along_joint_line, step_path
from learning.planner import Plan, PlannedStep

Q_GOAL = HOME_RAD + np.array([0.6, -0.3, 0.4, 0.2, -0.2, 0.3])


@pytest.fixture(scope="module")
def limits():
    config = load_config(None)
    return safety.limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1),
                                     config.settings.control.rate_hz)


def demonstration(q: np.ndarray, with_joints: bool = True) -> Demonstration:
    """A recording of the arm moving through joint positions `q` (N, 6) at 10 Hz: the hand's poses by forward
    kinematics, the angles as the recorder writes them (wrapped to [0, 2 pi))."""
    t = np.arange(len(q)) * 0.1
    extra = {c: np.mod(q[:, k], 2 * np.pi) for k, c in enumerate(JOINT_COLUMNS)} if with_joints else {}
    return Demonstration("d", t, np.array([ee_pose(row) for row in q]), np.zeros(len(q)), "task", extra=extra)


def test_line_deviation_is_the_farthest_point_over_the_chord():
    assert line_deviation(np.array([[0.0, 0], [0.5, 0], [1, 0]])) == 0.0
    assert line_deviation(np.array([[0.0, 0], [0.5, 0.2], [1, 0]])) == pytest.approx(0.2)
    assert line_deviation(np.array([[0.0, 0], [2, 0], [1, 0]])) == pytest.approx(1.0)   # past the end
    assert line_deviation(np.zeros((3, 2))) == np.inf


def test_a_move_along_a_joint_line_is_found_and_a_straight_hand_move_or_a_hold_is_not(limits):
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 40))            # from rest to rest
    line = HOME_RAD + s[:, None] * (Q_GOAL - HOME_RAD)
    demo = demonstration(np.vstack([np.repeat(HOME_RAD[None], 5, axis=0), line]))   # a rest, then the move
    assert moved_along_joint_line(demo, 0.0, demo.t[-1])
    hand = line_deviation(demo.pose[:, :3])
    assert hand > 0.05                                               # its hand path bows: a Cartesian DMP would not
    # the same ends reached along a straight line of the hand: its joints bow, so it is a Cartesian move
    poses = np.array([np.concatenate([(1 - f) * demo.pose[0, :3] + f * demo.pose[-1, :3], demo.pose[0, 3:]])
                      for f in s])
    straight = joint_path(poses, HOME_RAD, np.arange(len(s)) * 0.1, limits)
    assert not moved_along_joint_line(demonstration(straight), 0.0, 3.9)
    assert not moved_along_joint_line(demonstration(line, with_joints=False), 0.0, 3.9)    # no angles recorded
    assert not moved_along_joint_line(demonstration(np.repeat(HOME_RAD[None], 20, axis=0)), 0.0, 1.9)   # a hold
    bowed = line + np.sin(np.pi * s)[:, None] * np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0])    # a via point
    assert not moved_along_joint_line(demonstration(bowed), 0.0, 3.9)
    assert step_path([(demo, 0.0, demo.t[-1])] * 2) == "joint"
    assert step_path([(demo, 0.0, demo.t[-1]), (demonstration(bowed), 0.0, 3.9)]) == "cartesian"
    assert step_path([]) == "cartesian"


def _plan(poses: np.ndarray, steps: list[tuple[int, str]]) -> Plan:
    """A Plan over `poses` (N, 7) at 100 Hz whose steps are (their last row, path)."""
    n = len(poses)
    step_col = np.empty(n, dtype=int)
    planned, first = [], 0
    for k, (last, path) in enumerate(steps):
        step_col[first:last + 1] = k
        planned.append(PlannedStep(k, k, "robot", np.r_[poses[max(first - 1, 0)], 0.0], np.r_[poses[last], 0.0],
                                   max(first - 1, 0) * 0.01, last * 0.01, 0.0, 0.0, path))
        first = last + 1
    return Plan("task", np.arange(n) * 0.01, poses, np.zeros(n), step_col.copy(), tuple(planned), step_col, 100.0)


def test_a_joint_step_is_replayed_on_the_joint_line_to_its_goal_at_the_pace_of_its_poses(limits):
    home, goal = ee_pose(HOME_RAD), ee_pose(Q_GOAL)
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 120))
    turn = Slerp([0.0, 1.0], Rotation.from_quat([home[3:], goal[3:]]))
    reach = np.column_stack([(1 - s)[:, None] * home[:3] + s[:, None] * goal[:3], turn(s).as_quat()])
    reach[-1] = goal
    lift = np.array([np.concatenate([goal[:3] + [0.0, 0.0, 0.04 * f], goal[3:]]) for f in np.linspace(0, 1, 41)[1:]])
    plan = _plan(np.vstack([reach, lift]), [(119, "joint"), (159, "cartesian")])
    q, positions = plan_joint_path(plan, HOME_RAD, limits)
    q_goal = nearest_configuration(goal, HOME_RAD, limits)
    np.testing.assert_allclose(q[0], HOME_RAD, atol=1e-12)
    np.testing.assert_allclose(q[119], q_goal, atol=1e-12)
    np.testing.assert_allclose(ee_pose(q[119])[:3], goal[:3], atol=1e-3)
    share = (q[:120] - HOME_RAD) @ (q_goal - HOME_RAD) / np.sum((q_goal - HOME_RAD) ** 2)
    np.testing.assert_allclose(q[:120], HOME_RAD + share[:, None] * (q_goal - HOME_RAD), atol=1e-12)  # the line
    assert np.all(np.diff(share) >= 0) and share[60] == pytest.approx(0.5, abs=0.02)   # the poses' own pace
    np.testing.assert_allclose(positions[:120], np.array([ee_pose(row)[:3] for row in q[:120]]), atol=1e-9)
    # the Cartesian step after it: IK of its poses from where the joint move ended, its positions the plan's
    np.testing.assert_allclose(q[120:], joint_path(plan.pose[119:], q[119], plan.t[119:], limits)[1:], atol=1e-12)
    np.testing.assert_array_equal(positions[120:], plan.pose[120:, :3])
    # all Cartesian: the IK of every pose, as before steps had paths (a straight line from home to this goal would
    # pass a singular configuration: the joint step is what makes that reach)
    poses = np.vstack([goal, lift])
    cartesian = _plan(poses, [(20, "cartesian"), (40, "cartesian")])
    np.testing.assert_allclose(plan_joint_path(cartesian, q_goal, limits)[0],
                               joint_path(poses, q_goal, cartesian.t, limits), atol=1e-12)


def test_a_jump_between_configurations_is_caught_at_a_step_boundary_too(limits):
    """The straight hand line from home to the goal passes a singular configuration: split into two Cartesian
    steps at any row, the plan is still refused there, as in one piece."""
    home, goal = ee_pose(HOME_RAD), ee_pose(Q_GOAL)
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 120))
    turn = Slerp([0.0, 1.0], Rotation.from_quat([home[3:], goal[3:]]))
    line = np.column_stack([(1 - s)[:, None] * home[:3] + s[:, None] * goal[:3], turn(s).as_quat()])
    whole = _plan(line, [(119, "cartesian")])
    with pytest.raises(ReplayError, match="singular") as e:
        plan_joint_path(whole, HOME_RAD, limits)
    at = float(str(e.value).split("t = ")[1].split(" s")[0])
    row = int(round(at * 100))
    for split in (row - 1, row, row + 1):       # the jump's row first in the second step, or next to it
        with pytest.raises(ReplayError, match="singular"):
            plan_joint_path(_plan(line, [(split - 1, "cartesian"), (119, "cartesian")]), HOME_RAD, limits)


def test_a_joint_step_whose_hand_stays_put_is_paced_by_its_rows(limits):
    """Its DMP only turns the hand: the rows share the line evenly, and the last one reaches the goal's
    configuration."""
    home = ee_pose(HOME_RAD)
    turned = ee_pose(HOME_RAD + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.8]))
    turn = Slerp([0.0, 1.0], Rotation.from_quat([home[3:], turned[3:]]))
    f = np.linspace(0.0, 1.0, 30)
    poses = np.column_stack([np.tile(turned[:3], (30, 1)), turn(f).as_quat()])
    poses[0] = home
    lead = np.vstack([np.tile(home, (10, 1)), poses[1:]])        # a Cartesian hold, then the joint turn
    q, _ = plan_joint_path(_plan(lead, [(9, "cartesian"), (38, "joint")]), HOME_RAD, limits)
    q_goal = nearest_configuration(lead[-1], q[9], limits)
    np.testing.assert_allclose(q[38], q_goal, atol=1e-12)
    steps = np.linalg.norm(np.diff(q[9:39], axis=0), axis=1)
    assert steps.min() > 0 and steps.max() - steps.min() < 1e-9 + 0.05 * steps.max()
