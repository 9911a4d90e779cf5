"""learning.dmp.CartesianDMP: pose (x y z qx qy qz qw, scalar-last) plus extra channels on one phase."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.dmp import DMP, CartesianDMP
from learning.dmp import quaternion


def progress(t, duration):
    p = t / duration
    return p**3 * (10 - 15 * p + 6 * p**2)


def pose_demo(n=1000, duration=2.0):
    """A reach that turns the hand 0.9 rad and closes the fingers, starting and ending at rest."""
    t = np.linspace(0.0, duration, n)
    u = progress(t, duration)
    P = np.stack([0.3 * u, 0.1 * np.sin(np.pi * u), 0.05 * np.sin(2 * np.pi * u)], axis=1)
    Q = Rotation.from_rotvec(np.stack([0.8 * u, 0.3 * np.sin(np.pi * u), -0.5 * u], axis=1)).as_quat()
    fingers = np.stack([0.6 * u, 0.4 * u**2], axis=1)
    return t, np.concatenate([P, Q, fingers], axis=1)


def angles_between(Qa, Qb):
    return np.linalg.norm(quaternion.rotation_vectors_between(Qa, Qb), axis=1)


@pytest.fixture(scope="module")
def fitted():
    t, Y = pose_demo()
    dmp = CartesianDMP(n_extra=2)
    dmp.fit(t, Y)
    return dmp, t, Y


def test_reproduces_pose_and_fingers(fitted):
    dmp, t, Y = fitted
    t2, Y2 = dmp.rollout()
    assert Y2.shape == (len(t), 9) and np.array_equal(t2, t)
    assert np.sqrt(np.mean(np.sum((Y2[:, :3] - Y[:, :3]) ** 2, axis=1))) < 1e-3
    assert np.sqrt(np.mean(angles_between(Y2[:, 3:7], Y[:, 3:7]) ** 2)) < 5e-3
    assert np.abs(Y2[:, 7:] - Y[:, 7:]).max() < 2e-3
    np.testing.assert_allclose(np.linalg.norm(Y2[:, 3:7], axis=1), 1.0, atol=1e-12)
    residual = dmp.fit_residual
    assert residual.channels == ("x", "y", "z", "orientation", "extra0", "extra1")
    assert residual.rmse.shape == (1, 6) and residual.forcing_rms.shape == (8,)
    assert dmp.n_columns == 9 and dmp.n_extra == 2


def test_columns_are_scalar_last():
    """A quarter turn about z ends at (0, 0, sin 45, cos 45): scalar last, not first."""
    t = np.linspace(0.0, 1.0, 400)
    u = progress(t, 1.0)
    Q = np.stack([np.zeros_like(u), np.zeros_like(u), np.sin(np.pi / 4 * u), np.cos(np.pi / 4 * u)], axis=1)
    Y = np.concatenate([np.zeros((len(t), 3)), Q], axis=1)
    dmp = CartesianDMP()
    dmp.fit(t, Y)
    dmp.reset()
    for _ in range(3000):
        y, _ = dmp.step(0.001)
    np.testing.assert_allclose(y[3:7], [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)], atol=1e-4)


def test_sign_flips_in_the_demonstration_change_nothing(fitted):
    dmp, t, Y = fitted
    flipped = Y.copy()
    flipped[::3, 3:7] *= -1.0
    flipped[500:, 3:7] *= -1.0
    other = CartesianDMP(n_extra=2)
    other.fit(t, flipped)
    np.testing.assert_allclose(other.weights, dmp.weights, atol=1e-9)
    _, Y2 = other.rollout()
    dots = np.einsum("ij,ij->i", Y2[1:, 3:7], Y2[:-1, 3:7])
    assert dots.min() > 0.999
    assert np.sqrt(np.mean(angles_between(Y2[:, 3:7], Y[:, 3:7]) ** 2)) < 5e-3


def test_sign_continuity_helper():
    Q = Rotation.from_rotvec(np.linspace(0, 3, 50)[:, None] * np.array([[0.0, 1.0, 0.0]])).as_quat()
    mixed = Q * np.where(np.arange(50) % 4 == 1, -1.0, 1.0)[:, None]
    np.testing.assert_array_equal(quaternion.sign_continuous(mixed), Q)


def test_a_new_orientation_goal_and_position_goal_are_reached(fitted):
    dmp, _, Y = fitted
    goal = Y[-1].copy()
    goal[:3] += [0.05, -0.1, 0.08]
    goal[3:7] = (Rotation.from_quat(goal[3:7]) * Rotation.from_rotvec([0.0, 0.0, 0.7])).as_quat()
    goal[7:] = [0.2, 0.9]
    dmp.reset(goal=-goal * np.r_[-1, -1, -1, 1, 1, 1, 1, -1, -1])  # the same goal with q -> -q
    for _ in range(round(3 * dmp.tau / 0.005)):
        y, yd = dmp.step(0.005)
    assert np.linalg.norm(y[:3] - goal[:3]) < 1e-3
    assert angles_between(y[None, 3:7], goal[None, 3:7])[0] < 1e-3
    np.testing.assert_allclose(y[7:], goal[7:], atol=1e-3)
    assert yd.shape == (8,) and np.linalg.norm(yd) < 1e-2


def test_step_velocity_columns_hold_the_angular_velocity(fitted):
    dmp, _, _ = fitted
    dmp.reset()
    dt = 0.001
    rows = [dmp.step(dt) for _ in range(1500)]
    ys = np.array([r[0] for r in rows])
    yds = np.array([r[1] for r in rows])
    omega = quaternion.angular_velocity(np.arange(len(ys)) * dt, ys[:, 3:7])
    np.testing.assert_allclose(yds[5:-5, 3:6], omega[5:-5], atol=1e-4)
    np.testing.assert_allclose(yds[5:-5, 6:], np.gradient(ys[:, 7:], dt, axis=0)[5:-5], atol=1e-4)
    np.testing.assert_allclose(yds[5:-5, :3], np.gradient(ys[:, :3], dt, axis=0)[5:-5], atol=1e-4)


def test_fingers_wait_with_the_hand_when_the_phase_stops(fitted):
    dmp, _, _ = fitted
    dmp.reset()
    for _ in range(400):
        free, _ = dmp.step(0.002)
    dmp.reset()
    for _ in range(400):
        held, _ = dmp.step(0.002, y_measured=dmp.start)
    start = dmp.start
    hand_ratio = np.linalg.norm(held[:3] - start[:3]) / np.linalg.norm(free[:3] - start[:3])
    finger_ratio = (held[7] - start[7]) / (free[7] - start[7])
    assert hand_ratio < 0.6 and finger_ratio < 0.6
    assert abs(hand_ratio - finger_ratio) < 0.25


def test_start_equal_to_goal_orientation_never_explodes():
    t = np.linspace(0.0, 1.5, 600)
    u = progress(t, 1.5)
    Q = Rotation.from_rotvec(0.6 * np.sin(np.pi * u)[:, None] * np.array([[1.0, 0.0, 0.0]])).as_quat()
    Y = np.concatenate([np.zeros((len(t), 3)), Q], axis=1)
    Y[-1] = Y[0]
    dmp = CartesianDMP(n_basis=30)
    dmp.fit(t, Y)
    _, Y2 = dmp.rollout()
    assert np.all(np.isfinite(Y2))
    assert np.sqrt(np.mean(angles_between(Y2[:, 3:7], Y[:, 3:7]) ** 2)) < 5e-3


def test_fit_many_on_poses():
    demos = []
    for duration, shift in [(2.0, 0.0), (1.6, 0.05)]:
        t, Y = pose_demo(n=700, duration=duration)
        Y[:, :3] += shift
        demos.append((t, Y))
    dmp = CartesianDMP(n_extra=2)
    residual = dmp.fit_many(demos)
    assert residual.rmse.shape == (2, 6)
    assert residual.rmse[:, :3].max() < 1e-3 and residual.rmse[:, 3].max() < 5e-3


def straight_reach(start, goal, n=300, duration=3.0):
    t = np.linspace(0.0, duration, n)
    u = progress(t, duration)[:, None]
    P = np.asarray(start) + u * (np.asarray(goal) - np.asarray(start))
    Q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return t, np.concatenate([P, Q, np.zeros((n, 1))], axis=1)


def off_line_m(Y, start, goal):
    """The largest distance of the path from the segment start -> goal, and how far it goes back behind start."""
    d = np.asarray(goal) - np.asarray(start)
    rel = Y[:, :3] - start
    along = rel @ d / np.dot(d, d)
    perpendicular = rel - along[:, None] * d
    return float(np.linalg.norm(perpendicular, axis=1).max()), float(-along.min() * np.linalg.norm(d))


def test_a_reach_learned_over_other_lengths_and_headings_replays_straight():
    # Reaches of 38-54 cm towards three headings; the replay goes 15 cm towards a fourth.
    starts = [[-0.27, -0.23, 0.62]] * 3
    goals = [[0.10, -0.40, 0.32], [0.25, -0.50, 0.30], [0.0, -0.55, 0.35]]
    dmp = CartesianDMP(n_basis=30, n_extra=1)
    dmp.fit_many([straight_reach(s, g) for s, g in zip(starts, goals)])
    start, goal = np.array([-0.27, -0.23, 0.62]), np.array([-0.14, -0.30, 0.55])
    pose = lambda p: np.concatenate([p, [0.0, 0.0, 0.0, 1.0, 0.0]])  # noqa: E731
    _, Y = dmp.rollout(pose(start), pose(goal), tau=3.0, dt=0.01)
    wide, behind = off_line_m(Y, start, goal)
    assert wide < 2e-3 and behind < 1e-3
    assert np.linalg.norm(Y[-1, :3] - goal) < 1e-3
    # Pastor's forcing term alone (DMP, no travel profile) learned from the same reaches swings out.
    pastor = DMP(3, n_basis=30)
    pastor.fit_many([(t, Y0[:, :3]) for t, Y0 in (straight_reach(s, g) for s, g in zip(starts, goals))])
    _, P = pastor.rollout(start, goal, tau=3.0, dt=0.01)
    wide, behind = off_line_m(P, start, goal)
    assert wide > 0.01 and behind > 0.01


def test_moves_shorter_than_the_floor_learn_no_travel_profile():
    dmp = CartesianDMP(n_basis=20, n_extra=1)
    dmp.fit(*straight_reach([0.0, 0.0, 0.3], [0.01, 0.005, 0.3]))
    assert not np.any(dmp.travel_profile)
    dmp.fit(*straight_reach([0.0, 0.0, 0.3], [0.2, 0.0, 0.3]))
    assert np.any(dmp.travel_profile)


def test_an_out_and_back_motion_learns_no_travel_profile():
    # 20 cm out and 17 cm back: its shape must not grow with its 3 cm of net travel.
    t = np.linspace(0.0, 3.0, 300)
    x = 0.2 * np.sin(np.pi * progress(t, 3.0)) + 0.03 * progress(t, 3.0)
    Y = np.concatenate([np.stack([x, 0 * x, 0 * x + 0.3], axis=1), np.tile([0.0, 0.0, 0.0, 1.0, 0.0], (300, 1))],
                       axis=1)
    dmp = CartesianDMP(n_basis=30, n_extra=1)
    dmp.fit(t, Y)
    assert not np.any(dmp.travel_profile)


def even_turn(rotvec, n=400, duration=4.0):
    """A hand that stays put while turning by `rotvec` (rad, world frame) with a smooth start and stop."""
    from scipy.spatial.transform import Rotation
    t = np.linspace(0.0, duration, n)
    Q = Rotation.from_rotvec(np.outer(progress(t, duration), rotvec)).as_quat()
    return t, np.concatenate([np.tile([0.3, -0.3, 0.3], (n, 1)), Q, np.zeros((n, 1))], axis=1)


def test_a_turn_learned_over_other_angles_and_axes_ends_on_its_goal_at_tau():
    from scipy.spatial.transform import Rotation
    dmp = CartesianDMP(n_basis=30, n_extra=1)
    dmp.fit_many([even_turn(r) for r in ([0.0, 0.0, 0.5], [0.0, 0.45, 0.2], [0.4, 0.0, 0.3])])
    assert np.any(dmp.turn_profile)
    start = np.array([0.3, -0.3, 0.3, 0.0, 0.0, 0.0, 1.0, 0.0])
    for rotvec in ([0.0, 0.0, 0.15], [0.0, -1.0, 0.0]):   # smaller, larger, another axis
        goal = start.copy()
        goal[3:7] = Rotation.from_rotvec(rotvec).as_quat()
        _, Y = dmp.rollout(start, goal, tau=4.0, dt=0.01)
        lag = (Rotation.from_quat(Y[-1, 3:7]).inv() * Rotation.from_quat(goal[3:7])).magnitude()
        assert lag < 0.003, (rotvec, lag)
        # the turn stays about the goal's axis (no swing out to other orientations on the way)
        axis = np.asarray(rotvec) / np.linalg.norm(rotvec)
        turned = Rotation.from_quat(Y[:, 3:7]).as_rotvec()
        assert np.max(np.linalg.norm(turned - np.outer(turned @ axis, axis), axis=1)) < 0.01
    # without the turn profile (the same primitive as format version 3 had it), it lags the larger turn at tau
    import json
    document = json.loads(dmp.to_bytes())
    document["format_version"] = 3
    document.pop("turn_profile")
    old = CartesianDMP.from_bytes(json.dumps(document).encode())
    goal = start.copy()
    goal[3:7] = Rotation.from_rotvec([0.0, -1.0, 0.0]).as_quat()
    _, Y = old.rollout(start, goal, tau=4.0, dt=0.01)
    assert (Rotation.from_quat(Y[-1, 3:7]).inv() * Rotation.from_quat(goal[3:7])).magnitude() > 0.02


def test_turns_under_the_floor_learn_no_turn_profile():
    dmp = CartesianDMP(n_basis=20, n_extra=1)
    dmp.fit(*even_turn([0.0, 0.0, 0.02]))
    assert not np.any(dmp.turn_profile)
