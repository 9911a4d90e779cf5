"""Forward kinematics and the Jacobian of the JACO model against independent evaluations."""

import math

import numpy as np
import pytest

from drivers.jaco.dh import JACO2_6DOF
from drivers.jaco.kinematics import (ee_pose, forward_kinematics, jacobian, link_frames, pose_from_transform,
                                     transform_from_pose)
from drivers.jaco.limits import HOME_RAD

RNG_SEED = 20261213


def random_configurations(n: int) -> np.ndarray:
    return np.random.default_rng(RNG_SEED).uniform(-2 * math.pi, 2 * math.pi, size=(n, 6))


def dh_link_matrix(theta: float, d: float, a: float, alpha: float) -> list[list[float]]:
    """Written out from the classic DH definition Rz(theta) Tz(d) Tx(a) Rx(alpha), in plain Python floats."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return [[ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0]]


def matmul(x, y):
    return [[sum(x[i][k] * y[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def independent_fk(q) -> np.ndarray:
    t = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    for i in range(6):
        theta = float(JACO2_6DOF.sign[i]) * float(q[i]) + float(JACO2_6DOF.offset_rad[i])
        t = matmul(t, dh_link_matrix(theta, float(JACO2_6DOF.d_m[i]), float(JACO2_6DOF.a_m[i]),
                                     float(JACO2_6DOF.alpha_rad[i])))
    return np.array(t)


def test_fk_matches_an_independent_evaluation_of_the_dh_table():
    qs = random_configurations(200)
    batch = forward_kinematics(qs)
    for q, transform in zip(qs, batch):
        np.testing.assert_allclose(transform, independent_fk(q), atol=1e-12)


def test_fk_matches_kinovas_published_urdf_origins_to_a_tenth_of_a_millimetre():
    """Kinova's URDF joint origins (REFERENCE.md section 1) are a second, differently written description of the
    same arm: it checks our reading of the DH signs and offsets. Known to differ by about 0.07 mm."""
    from scipy.spatial.transform import Rotation

    def origin(xyz, rpy):
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
        t[:3, 3] = xyz
        return t

    pi = math.pi
    joints = [origin((0, 0, 0.15675), (0, pi, 0)), origin((0, 0.0016, -0.11875), (-pi / 2, 0, pi)),
              origin((0, -0.410, 0), (0, pi, 0)), origin((0, 0.2073, -0.0114), (-pi / 2, 0, pi)),
              origin((0, -0.03703, -0.06414), (pi / 3, 0, pi)), origin((0, -0.03703, -0.06414), (pi / 3, 0, pi))]
    end_effector = origin((0, 0, -0.16), (pi, 0, pi / 2))
    for q in [HOME_RAD, *random_configurations(20)]:
        t = np.eye(4)
        for joint_origin, qi in zip(joints, q):
            t = t @ joint_origin @ origin((0, 0, 0), (0, 0, qi))
        t = t @ end_effector
        ours = forward_kinematics(q)
        assert np.linalg.norm(ours[:3, 3] - t[:3, 3]) < 1e-4
        np.testing.assert_allclose(ours[:3, :3], t[:3, :3], atol=1e-9)


def test_link_frames_shapes_and_consistency():
    qs = random_configurations(24).reshape(2, 3, 4, 6)
    frames = link_frames(qs)
    assert frames.shape == (2, 3, 4, 7, 4, 4)
    np.testing.assert_allclose(frames[..., 6, :, :], forward_kinematics(qs), atol=1e-15)
    # Joint frame 1's axis is the base's z; its origin the base origin.
    np.testing.assert_allclose(frames[..., 0, :3, 2], np.broadcast_to([0, 0, 1.0], (2, 3, 4, 3)), atol=1e-15)
    # Consecutive joint frames: frame i+1 = frame i * Tz(d_i) Tx(a_i) Rx(alpha_i) * Rz(theta_{i+1}).
    q = qs[1, 2, 3]
    f = link_frames(q)
    theta = JACO2_6DOF.theta_rad(q)
    for i in range(5):
        link = np.array(dh_link_matrix(0.0, JACO2_6DOF.d_m[i], JACO2_6DOF.a_m[i], JACO2_6DOF.alpha_rad[i]))
        expected = f[i] @ link @ np.array(dh_link_matrix(theta[i + 1], 0.0, 0.0, 0.0))
        np.testing.assert_allclose(f[i + 1], expected, atol=1e-12)


def test_ee_pose_is_position_and_scalar_last_quaternion():
    from scipy.spatial.transform import Rotation

    qs = random_configurations(500)
    poses = ee_pose(qs)
    transforms = forward_kinematics(qs)
    assert poses.shape == (500, 7)
    np.testing.assert_allclose(poses[:, :3], transforms[:, :3, 3], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0, atol=1e-12)
    assert np.all(poses[:, 6] >= 0.0)
    np.testing.assert_allclose(Rotation.from_quat(poses[:, 3:]).as_matrix(), transforms[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(transform_from_pose(poses), transforms, atol=1e-12)
    np.testing.assert_allclose(pose_from_transform(transforms[7]), poses[7], atol=1e-15)


def rotation_vector(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(r).as_rotvec()


def test_jacobian_matches_finite_differences():
    h = 1e-6
    for q in [HOME_RAD, *random_configurations(30)]:
        jac = jacobian(q)
        numeric = np.empty((6, 6))
        for i in range(6):
            step = np.zeros(6)
            step[i] = h
            plus, minus = forward_kinematics(q + step), forward_kinematics(q - step)
            numeric[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            numeric[3:, i] = rotation_vector(plus[:3, :3] @ minus[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(jac, numeric, atol=1e-7)


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros((2, 7)), np.float64(1.0)])
def test_wrong_shapes_are_rejected(bad):
    with pytest.raises(ValueError, match=r"shape"):
        forward_kinematics(bad)


def test_jacobian_takes_one_configuration():
    with pytest.raises(ValueError, match=r"jacobian"):
        jacobian(np.zeros((2, 6)))


@pytest.mark.parametrize("pose, message", [(np.zeros(6), "shape"), (np.array([0, 0, 0, 0, 0, 0, 0.0]), "zero"),
                                           (np.array([np.nan, 0, 0, 0, 0, 0, 1.0]), "NaN")])
def test_bad_poses_are_rejected(pose, message):
    with pytest.raises(ValueError, match=message):
        transform_from_pose(pose)
