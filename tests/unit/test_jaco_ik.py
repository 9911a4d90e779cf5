"""Inverse kinematics of the JACO model: round trips from home and from seeds far from the answer, never the
answer itself; failures reported clearly. Every error is recomputed here with forward_kinematics."""

import math

import numpy as np
import pytest

from drivers.base import JointLimits
from drivers.jaco import kinematics
from drivers.jaco.kinematics import IKSolution, ee_pose, forward_kinematics, jacobian, solve_ik
from drivers.jaco.limits import BOUNDED_JOINTS, HOME_RAD, JACO_LIMITS, within_position_limits

N_ROUND_TRIPS = 200
POSITION_TOL_M = 1e-4
ORIENTATION_TOL_RAD = 1e-3


def random_configurations(n: int, seed: int) -> np.ndarray:
    lower = np.where(BOUNDED_JOINTS, JACO_LIMITS.lower_rad, -math.pi)
    upper = np.where(BOUNDED_JOINTS, JACO_LIMITS.upper_rad, math.pi)
    return np.random.default_rng(seed).uniform(lower, upper, size=(n, 6))


def pose_error(q: np.ndarray, target_pose: np.ndarray) -> tuple[float, float]:
    reached = forward_kinematics(q)
    target = kinematics.transform_from_pose(target_pose)
    position = float(np.linalg.norm(reached[:3, 3] - target[:3, 3]))
    cos_angle = (np.trace(target[:3, :3] @ reached[:3, :3].T) - 1.0) / 2.0
    return position, float(math.acos(max(-1.0, min(1.0, cos_angle))))


def check_solution(solution: IKSolution, target_pose: np.ndarray, seed: np.ndarray) -> None:
    """A success must really be one: recomputed errors within tolerance, limits kept, continuous joints within pi
    of the seed, and the reported errors true."""
    position, orientation = pose_error(solution.q_rad, target_pose)
    assert position == pytest.approx(solution.position_error_m, abs=1e-9)
    assert orientation == pytest.approx(solution.orientation_error_rad, abs=1e-6)
    if solution.ok:
        assert solution.reason == "converged"
        assert position < POSITION_TOL_M and orientation < ORIENTATION_TOL_RAD
        assert within_position_limits(solution.q_rad)
        continuous = ~BOUNDED_JOINTS
        assert np.all(np.abs(solution.q_rad[continuous] - seed[continuous]) <= math.pi + 1e-9)


def round_trip_rate(answers: np.ndarray, seeds: np.ndarray, label: str) -> float:
    targets = ee_pose(answers)
    outcomes = []
    for target, seed in zip(targets, seeds):
        solution = solve_ik(target, seed)
        check_solution(solution, target, seed)
        outcomes.append(solution)
    rate = float(np.mean([s.ok for s in outcomes]))
    first_try = float(np.mean([s.ok and s.attempts == 1 for s in outcomes]))
    reasons = {r: sum(s.reason == r for s in outcomes) for r in {s.reason for s in outcomes}}
    print(f"IK round trips {label}: {100 * rate:.1f}% of {len(outcomes)} within 0.1 mm and 1 mrad "
          f"({100 * first_try:.1f}% from the seed alone, no restart); outcomes {reasons}")
    return rate


def test_round_trips_seeded_from_home():
    answers = random_configurations(N_ROUND_TRIPS, seed=1)
    seeds = np.tile(HOME_RAD, (N_ROUND_TRIPS, 1))
    assert np.all(np.max(np.abs(answers - seeds), axis=1) >= 0.2)  # home is never (nearly) the answer
    assert round_trip_rate(answers, seeds, "seeded from home") >= 0.99


def far_seeds(answers: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Seeds at least 0.5 rad from the answer in every joint (0.5..1.0 rad, random sign), kept within limits by
    flipping the sign of an offset that would leave them."""
    offsets = rng.uniform(0.5, 1.0, size=answers.shape) * rng.choice([-1.0, 1.0], size=answers.shape)
    seeds = answers + offsets
    outside = (seeds < JACO_LIMITS.lower_rad) | (seeds > JACO_LIMITS.upper_rad)
    seeds[outside] = answers[outside] - offsets[outside]
    assert within_position_limits(seeds).all()
    assert np.all(np.abs(seeds - answers) >= 0.5)
    return seeds


def test_round_trips_seeded_half_a_radian_or_more_from_the_answer():
    answers = random_configurations(N_ROUND_TRIPS, seed=2)
    seeds = far_seeds(answers, np.random.default_rng(3))
    assert round_trip_rate(answers, seeds, "seeded 0.5-1.0 rad from the answer in every joint") >= 0.99


def test_without_restarts_a_nearby_seed_leads_to_the_nearby_answer():
    """Tracking a path: the seed 0.05-0.1 rad from the answer in every joint; restarts=0 must still succeed, and
    land on the answer the seed was near, not another IK branch. (Near a singularity other configurations close
    by reach the same pose within tolerance, so "near" is within 0.3 rad; most land within 0.01 rad.)"""
    rng = np.random.default_rng(4)
    answers = random_configurations(100, seed=5)
    offsets = rng.uniform(0.05, 0.1, size=answers.shape) * rng.choice([-1.0, 1.0], size=answers.shape)
    seeds = np.clip(answers + offsets, JACO_LIMITS.lower_rad, JACO_LIMITS.upper_rad)
    ok, near, same_branch = 0, 0, 0
    for answer, seed in zip(answers, seeds):
        target = ee_pose(answer)
        solution = solve_ik(target, seed, restarts=0)
        check_solution(solution, target, seed)
        ok += solution.ok
        near += solution.ok and np.max(np.abs(solution.q_rad - answer)) < 0.01
        same_branch += solution.ok and np.max(np.abs(solution.q_rad - answer)) < 0.3
    print(f"IK with restarts=0, seeds 0.05-0.1 rad away: {ok}/100 converged, {same_branch}/100 within 0.3 rad "
          f"of the answer, {near}/100 within 0.01 rad")
    assert ok >= 98 and same_branch == ok and near >= 90


def test_target_beyond_reach_is_reported_unreachable_at_once():
    solution = solve_ik(np.array([1.2, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0]), HOME_RAD)
    assert not solution.ok and solution.reason == "unreachable"
    assert solution.iterations == 0 and "from the shoulder" in solution.detail
    check_solution(solution, np.array([1.2, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0]), HOME_RAD)


def test_pose_within_reach_but_unattainable_fails_clearly():
    """Within reach in position, but with the hand pointing straight down at the floor under the base: no
    configuration reaches it. Reported as a failure, with the reason and the true remaining error."""
    target = np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])  # 5 cm above the base's mounting plane, on its axis
    solution = solve_ik(target, HOME_RAD)
    print(f"unattainable pose: {solution.reason}: {solution.detail}")
    assert not solution.ok and solution.reason == "unreachable" and solution.attempts == 33
    assert "no solution from the seed nor from 32 restarts" in solution.detail
    check_solution(solution, target, HOME_RAD)
    assert solution.position_error_m > POSITION_TOL_M or solution.orientation_error_rad > ORIENTATION_TOL_RAD
    local = solve_ik(target, HOME_RAD, restarts=0)
    assert not local.ok and local.reason in {"singular", "joint_limit", "stalled", "max_iterations"}
    assert local.detail.startswith("from the seed: ")


def test_joint_limit_reported_when_the_answer_lies_beyond_a_limit():
    """Joint 2 allowed only 2.8..3.0 rad while the answer from home's branch needs 3.4 rad."""
    narrow = JointLimits(lower_rad=np.array([-np.inf, 2.8, 0.33, -np.inf, -np.inf, -np.inf]),
                         upper_rad=np.array([np.inf, 3.0, 5.95, np.inf, np.inf, np.inf]),
                         speed_max_rad_s=JACO_LIMITS.speed_max_rad_s,
                         speed_default_rad_s=JACO_LIMITS.speed_default_rad_s,
                         accel_max_rad_s2=JACO_LIMITS.accel_max_rad_s2)
    answer = HOME_RAD + np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    target = ee_pose(answer)
    solution = solve_ik(target, HOME_RAD, limits=narrow, restarts=0)
    print(f"answer beyond joint 2's limit: {solution.reason}: {solution.detail}")
    assert not solution.ok and solution.reason == "joint_limit"
    assert "joint 2 at its upper limit" in solution.detail
    assert solution.q_rad[1] == pytest.approx(3.0)
    check_solution(solution, target, HOME_RAD)
    # With restarts another branch keeps joint 2 within 2.8..3.0 rad: a true answer, so it must be inside.
    with_restarts = solve_ik(target, HOME_RAD, limits=narrow)
    check_solution(with_restarts, target, HOME_RAD)
    if with_restarts.ok:
        assert 2.8 <= with_restarts.q_rad[1] <= 3.0


def test_max_iterations_reported():
    answer = random_configurations(1, seed=6)[0]
    solution = solve_ik(ee_pose(answer), HOME_RAD, max_iterations=2, restarts=0)
    assert not solution.ok and solution.iterations == 2
    assert solution.reason in {"max_iterations", "joint_limit", "singular"}


def test_seed_and_answer_continuity_and_determinism():
    answer = random_configurations(1, seed=7)[0]
    target = ee_pose(answer)
    first, second = solve_ik(target, HOME_RAD), solve_ik(target, HOME_RAD)
    np.testing.assert_array_equal(first.q_rad, second.q_rad)
    assert not first.q_rad.flags.writeable
    # A seed four turns away on the continuous joints gives the same pose, answered near that seed.
    turned = HOME_RAD + 8 * math.pi * np.array([1, 0, 0, 1, 1, 1])
    far = solve_ik(target, turned)
    assert far.ok
    assert np.all(np.abs(far.q_rad[~BOUNDED_JOINTS] - turned[~BOUNDED_JOINTS]) <= math.pi + 1e-9)


def test_accepts_a_transform_as_target():
    answer = random_configurations(1, seed=8)[0]
    solution = solve_ik(forward_kinematics(answer), HOME_RAD)
    assert solution.ok
    check_solution(solution, ee_pose(answer), HOME_RAD)


@pytest.mark.parametrize("target, seed, message", [
    (np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0, np.nan]), HOME_RAD, "target pose contains NaN"),
    (np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0]), HOME_RAD, "quaternion has zero length"),
    (np.zeros(6), HOME_RAD, "target must be a pose"),
    (np.eye(4) * 2, HOME_RAD, "not a rotation matrix"),
    (np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]), np.array([0.0, 2.9, np.nan, 4.2, 1.4, 0.0]), "q_seed contains"),
    (np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]), np.zeros(7), "q_seed must have shape"),
])
def test_malformed_input_is_rejected_with_a_message(target, seed, message):
    with pytest.raises(ValueError, match=message):
        solve_ik(target, seed)


def test_inconsistent_limits_are_rejected():
    bad = JointLimits(lower_rad=JACO_LIMITS.upper_rad, upper_rad=JACO_LIMITS.lower_rad,
                      speed_max_rad_s=JACO_LIMITS.speed_max_rad_s, speed_default_rad_s=JACO_LIMITS.speed_default_rad_s,
                      accel_max_rad_s2=JACO_LIMITS.accel_max_rad_s2)
    with pytest.raises(ValueError, match="lower <= upper"):
        solve_ik(ee_pose(HOME_RAD), HOME_RAD, limits=bad)


def test_compiled_kernel_agrees_with_numpy_forward_kinematics_and_jacobian():
    rotation, position, jac = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
    for q in random_configurations(50, seed=9):
        kinematics.fk_jacobian_kernel(q, *kinematics.DH_KERNEL_ARGS, rotation, position, jac)
        expected = forward_kinematics(q)
        np.testing.assert_allclose(rotation, expected[:3, :3], atol=1e-12)
        np.testing.assert_allclose(position, expected[:3, 3], atol=1e-12)
        np.testing.assert_allclose(jac, jacobian(q), atol=1e-12)


def test_kernel_rotation_error_is_the_log_map():
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(10)
    error = np.empty(6)
    near_half_turn = (math.pi - 0.05) / math.sqrt(2)
    rotvecs = [*Rotation.random(50, random_state=11).as_rotvec(), np.array([0.0, 0.0, math.pi - 1e-7]),
               np.array([1e-10, 0.0, 0.0]), np.array([0.0, near_half_turn, -near_half_turn])]
    for rotvec in rotvecs:
        current = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
        target = Rotation.from_rotvec(rotvec).as_matrix() @ current
        kinematics.pose_error_kernel(target, np.zeros(3), current, np.zeros(3), error)
        np.testing.assert_allclose(error[3:], rotvec, atol=1e-6)


def test_max_reach_constant_bounds_and_is_attained():
    q = random_configurations(20000, seed=12)
    q[:, 2:] = np.random.default_rng(13).uniform(-math.pi, math.pi, size=(20000, 4))  # reach ignores limits
    shoulder = np.array(kinematics.SHOULDER_M)
    distances = np.linalg.norm(forward_kinematics(q)[:, :3, 3] - shoulder, axis=1)
    assert distances.max() <= kinematics.MAX_REACH_FROM_SHOULDER_M
    stretched = np.array([0.0, 0.0, 2.99511, 1.73311, 0.0, 4.72809])
    reach = np.linalg.norm(forward_kinematics(stretched)[:3, 3] - shoulder)
    assert kinematics.MAX_REACH_FROM_SHOULDER_M - 1e-5 < reach <= kinematics.MAX_REACH_FROM_SHOULDER_M
