"""Forward kinematics, the geometric Jacobian and inverse kinematics of the JACO2 6-DOF, from the DH table.

Frames (all transforms map frame coordinates to base coordinates):
- DH frame i (i = 0..6): the product A_1 ... A_i of `drivers.jaco.dh`; frame 6 is the end effector.
- Joint frame i (i = 1..6) = DH frame i-1 rotated by Rz(theta_i): its origin lies on joint i's axis, its z axis
  is that axis (the joint turns the frame about its own +z by sign_i * q_i), and it moves with link i. These are
  exactly the link frames of the URDF that `drivers.jaco.urdf` generates, so pybullet's link frames equal
  `link_frames(q)`.
"""

from __future__ import annotations

import numpy as np

from drivers.jaco.dh import JACO2_6DOF, DHTable

DOF = 6


def _as_joint_array(q_rad: np.ndarray, where: str) -> np.ndarray:
    q = np.asarray(q_rad, dtype=float)
    if q.ndim == 0 or q.shape[-1] != DOF:
        raise ValueError(f"{where}: joint angles must have shape (..., {DOF}), got {q.shape}")
    return q


def _joint_rotations(theta: np.ndarray) -> np.ndarray:
    """Rz(theta) as (..., 6, 4, 4) homogeneous matrices."""
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(theta.shape + (4, 4))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    out[..., 3, 3] = 1.0
    return out


def link_offsets(dh: DHTable = JACO2_6DOF) -> np.ndarray:
    """The constant part Tz(d_i) Tx(a_i) Rx(alpha_i) of each DH link transform, (6, 4, 4)."""
    out = np.zeros((dh.dof, 4, 4))
    ca, sa = np.cos(dh.alpha_rad), np.sin(dh.alpha_rad)
    out[:, 0, 0] = 1.0
    out[:, 1, 1] = ca
    out[:, 1, 2] = -sa
    out[:, 2, 1] = sa
    out[:, 2, 2] = ca
    out[:, 0, 3] = dh.a_m
    out[:, 2, 3] = dh.d_m
    out[:, 3, 3] = 1.0
    return out


_LINK_OFFSETS = link_offsets()


def link_frames(q_rad: np.ndarray) -> np.ndarray:
    """Base-to-frame transforms (..., 7, 4, 4) of joint frames 1..6 (see the module docstring) and, last, the end
    effector, for joint angles q (..., 6) in rad. Vectorised over the leading dimensions."""
    q = _as_joint_array(q_rad, "link_frames")
    rotations = _joint_rotations(JACO2_6DOF.theta_rad(q))
    frames = np.empty(q.shape[:-1] + (DOF + 1, 4, 4))
    dh_frame = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    for i in range(DOF):
        frames[..., i, :, :] = dh_frame @ rotations[..., i, :, :]
        dh_frame = frames[..., i, :, :] @ _LINK_OFFSETS[i]
    frames[..., DOF, :, :] = dh_frame
    return frames


def forward_kinematics(q_rad: np.ndarray) -> np.ndarray:
    """End-effector transform (..., 4, 4) in the base frame for joint angles q (..., 6) in rad."""
    return link_frames(q_rad)[..., DOF, :, :]


def _quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4), scalar last, of rotation matrices (..., 3, 3) (Shepperd's method: the branch
    with the largest of w^2, x^2, y^2, z^2 keeps the division well conditioned). Sign fixed to w >= 0."""
    m = rotation
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], trace], axis=-1)
    branch = np.argmax(candidates, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    # x largest
    x = 1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2]
    qx = np.stack([x, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] - m[..., 1, 2]], -1)
    y = 1.0 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2]
    qy = np.stack([m[..., 0, 1] + m[..., 1, 0], y, m[..., 1, 2] + m[..., 2, 1], m[..., 0, 2] - m[..., 2, 0]], -1)
    z = 1.0 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]
    qz = np.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], z, m[..., 1, 0] - m[..., 0, 1]], -1)
    w = 1.0 + trace
    qw = np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], w], -1)
    for index, candidate in enumerate((qx, qy, qz, qw)):
        chosen = branch == index
        q[chosen] = candidate[chosen]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def pose_from_transform(transform: np.ndarray) -> np.ndarray:
    """[x, y, z, qx, qy, qz, qw] (..., 7) of homogeneous transforms (..., 4, 4)."""
    t = np.asarray(transform, dtype=float)
    return np.concatenate([t[..., :3, 3], _quaternion_xyzw(t[..., :3, :3])], axis=-1)


def transform_from_pose(pose: np.ndarray) -> np.ndarray:
    """Homogeneous transforms (..., 4, 4) of poses [x, y, z, qx, qy, qz, qw] (..., 7); quaternions are
    normalised. Raises ValueError for a wrong shape, a non-finite value or a zero quaternion."""
    p = np.asarray(pose, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 7:
        raise ValueError(f"pose must have shape (..., 7) [x, y, z, qx, qy, qz, qw], got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("pose contains NaN or infinite values")
    norm = np.linalg.norm(p[..., 3:], axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("pose quaternion has zero length")
    x, y, z, w = np.moveaxis(p[..., 3:] / norm, -1, 0)
    out = np.zeros(p.shape[:-1] + (4, 4))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    out[..., :3, 3] = p[..., :3]
    out[..., 3, 3] = 1.0
    return out


def ee_pose(q_rad: np.ndarray) -> np.ndarray:
    """End-effector pose (..., 7) [x, y, z, qx, qy, qz, qw] (scalar-last, w >= 0) for q (..., 6) in rad."""
    return pose_from_transform(forward_kinematics(q_rad))


def jacobian(q_rad: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (6, 6) in the base frame at q (6,): rows are the end-effector's linear velocity (3) then
    angular velocity (3) per unit joint rate. Column i = sign_i [z_i x (p_ee - o_i); z_i], with z_i and o_i the
    axis and origin of joint frame i (Siciliano et al., Robotics, eq. 3.30 for revolute joints)."""
    q = _as_joint_array(q_rad, "jacobian")
    if q.shape != (DOF,):
        raise ValueError(f"jacobian: q must have shape ({DOF},), got {q.shape}")
    frames = link_frames(q)
    axes = frames[:DOF, :3, 2] * JACO2_6DOF.sign[:, None]
    origins = frames[:DOF, :3, 3]
    p_ee = frames[DOF, :3, 3]
    jac = np.empty((6, DOF))
    jac[:3] = np.cross(axes, p_ee - origins).T
    jac[3:] = axes.T
    return jac
