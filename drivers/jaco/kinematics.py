"""Forward kinematics, the geometric Jacobian and inverse kinematics of the JACO2 6-DOF, from the DH table.

- `forward_kinematics`, `link_frames`, `ee_pose`: vectorised numpy over any leading batch shape.
- `jacobian`: the geometric Jacobian at one configuration.
- `solve_ik`: damped least squares with joint limits, compiled with numba (see the section below for why), with
  deterministic restarts when the seed's basin does not lead to the target; failures come back with a reason.

Frames (all transforms map frame coordinates to base coordinates):
- DH frame i (i = 0..6): the product A_1 ... A_i of `drivers.jaco.dh`; frame 6 is the end effector.
- Joint frame i (i = 1..6) = DH frame i-1 rotated by Rz(theta_i): its origin lies on joint i's axis, its z axis
  is that axis (the joint turns the frame about its own +z by sign_i * q_i), and it moves with link i. These are
  exactly the link frames of the URDF that `drivers.jaco.urdf` generates, so pybullet's link frames equal
  `link_frames(q)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from drivers.base import JointLimits
from drivers.jaco.dh import JACO2_6DOF, DHTable
from drivers.jaco.limits import JACO_LIMITS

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


# ---------------------------------------------------------------------------------------------------------------
# Inverse kinematics: damped least squares (Levenberg-Marquardt) with joint limits, compiled with numba.
#
# Why numba: a solve is tens of iterations on 6x6 matrices; numpy spends ~50 us of call overhead per iteration
# where compiled explicit loops spend ~1.5 us (docs/reference.md, section 6: explicit loops beat array expressions).
# ---------------------------------------------------------------------------------------------------------------

_STATUS_CONVERGED = 0
_STATUS_MAX_ITERATIONS = 1
_STATUS_STALLED = 2


@numba.njit(cache=True)
def fk_jacobian_kernel(q, a, d, cos_alpha, sin_alpha, sign, offset, rotation, position, jac):
    """End-effector rotation (3x3), position (3) and geometric Jacobian (6x6) at q, written into the outputs.
    The same DH chain as `link_frames`, as explicit scalar loops."""
    for r in range(3):
        position[r] = 0.0
        for c in range(3):
            rotation[r, c] = 1.0 if r == c else 0.0
    axes = np.empty((6, 3))
    origins = np.empty((6, 3))
    for i in range(6):
        for r in range(3):
            axes[i, r] = sign[i] * rotation[r, 2]
            origins[i, r] = position[r]
        theta = sign[i] * q[i] + offset[i]
        ct, st, ca, sa = math.cos(theta), math.sin(theta), cos_alpha[i], sin_alpha[i]
        tx, ty, tz = a[i] * ct, a[i] * st, d[i]
        for r in range(3):
            r0, r1, r2 = rotation[r, 0], rotation[r, 1], rotation[r, 2]
            position[r] += r0 * tx + r1 * ty + r2 * tz
            rotation[r, 0] = r0 * ct + r1 * st
            rotation[r, 1] = -r0 * st * ca + r1 * ct * ca + r2 * sa
            rotation[r, 2] = r0 * st * sa - r1 * ct * sa + r2 * ca
    for i in range(6):
        dx = position[0] - origins[i, 0]
        dy = position[1] - origins[i, 1]
        dz = position[2] - origins[i, 2]
        zx, zy, zz = axes[i, 0], axes[i, 1], axes[i, 2]
        jac[0, i] = zy * dz - zz * dy
        jac[1, i] = zz * dx - zx * dz
        jac[2, i] = zx * dy - zy * dx
        jac[3, i] = zx
        jac[4, i] = zy
        jac[5, i] = zz


@numba.njit(cache=True)
def pose_error_kernel(target_rotation, target_position, rotation, position, error):
    """error[:3] = target - current position; error[3:] = rotation vector of target * current^T (the rotation,
    in the base frame, that takes the current orientation to the target: the log map of SO(3))."""
    for r in range(3):
        error[r] = target_position[r] - position[r]
    m = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            m[r, c] = (target_rotation[r, 0] * rotation[c, 0] + target_rotation[r, 1] * rotation[c, 1]
                       + target_rotation[r, 2] * rotation[c, 2])
    vx, vy, vz = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
    cos_angle = 0.5 * (m[0, 0] + m[1, 1] + m[2, 2] - 1.0)
    sin_angle = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    angle = math.atan2(sin_angle, cos_angle)
    if sin_angle < 1e-9 and cos_angle > 0.0:  # no rotation: first order is exact enough
        error[3], error[4], error[5] = 0.5 * vx, 0.5 * vy, 0.5 * vz
    elif cos_angle < -0.99:  # near a half turn the antisymmetric part vanishes: take the axis from R + R^T
        k = 0
        for j in range(1, 3):
            if m[j, j] > m[k, k]:
                k = j
        axis = np.empty(3)
        for j in range(3):
            axis[j] = 0.5 * (m[j, k] + m[k, j])
        axis[k] = m[k, k] - cos_angle
        norm = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        if axis[0] * vx + axis[1] * vy + axis[2] * vz < 0.0:
            norm = -norm
        for j in range(3):
            error[3 + j] = angle * axis[j] / norm
    else:
        scale = angle / (2.0 * sin_angle)
        error[3], error[4], error[5] = scale * vx, scale * vy, scale * vz


@numba.njit(cache=True)
def _solve_spd(matrix, rhs, out):
    """out = matrix^-1 rhs for a symmetric positive definite 6x6 matrix (Cholesky, in place of a copy)."""
    n = rhs.shape[0]
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = matrix[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = math.sqrt(s) if s > 0.0 else 1e-300
            else:
                low[i, j] = s / low[j, j]
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s -= low[i, k] * out[k]
        out[i] = s / low[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= low[k, i] * out[k]
        out[i] = s / low[i, i]


@numba.njit(cache=True)
def _weighted_energy(error, orientation_weight):
    e = 0.0
    for r in range(3):
        e += error[r] * error[r] + orientation_weight * orientation_weight * error[3 + r] * error[3 + r]
    return 0.5 * e


@numba.njit(cache=True)
def _damped_least_squares(target_rotation, target_position, q, lower, upper, tol_position, tol_orientation,
                          max_iterations, stall_window, orientation_weight, damping_floor, a, d, cos_alpha,
                          sin_alpha, sign, offset):
    """Levenberg-Marquardt on the pose error with the damping of Sugihara (IEEE T-RO 27(5), 2011, eq. 20):
    dq = (J^T W J + (mu E + lambda_bar) I)^-1 J^T W e, E = e^T W e / 2, W = diag(1, 1, 1, w^2, w^2, w^2). A step
    is kept only if it lowers E (else mu grows tenfold and the step is retried; mu above 1e12 means no descent
    is left: stalled; so does E falling by less than 1% over `stall_window` iterations). Joints that a step
    would push through a position limit are held at the limit and the step is recomputed without them (an
    active set). q (6,) is updated in place from its starting value.
    Returns (iterations, status, position error (m), orientation error (rad))."""
    n = 6
    for i in range(n):
        q[i] = min(max(q[i], lower[i]), upper[i])
    rotation, position = np.empty((3, 3)), np.empty(3)
    jac, trial_jac = np.empty((6, n)), np.empty((6, n))
    error, trial_error = np.empty(6), np.empty(6)
    trial_q, step, gradient, rhs = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    normal, matrix = np.empty((n, n)), np.empty((n, n))
    held = np.zeros(n, dtype=np.bool_)
    w2 = orientation_weight * orientation_weight
    fk_jacobian_kernel(q, a, d, cos_alpha, sin_alpha, sign, offset, rotation, position, jac)
    pose_error_kernel(target_rotation, target_position, rotation, position, error)
    energy = _weighted_energy(error, orientation_weight)
    mu = 1.0
    status = _STATUS_MAX_ITERATIONS
    iterations = 0
    checkpoint_energy = energy
    while True:
        position_error = math.sqrt(error[0] ** 2 + error[1] ** 2 + error[2] ** 2)
        orientation_error = math.sqrt(error[3] ** 2 + error[4] ** 2 + error[5] ** 2)
        if position_error < tol_position and orientation_error < tol_orientation:
            status = _STATUS_CONVERGED
            break
        if iterations >= max_iterations:
            break
        if iterations > 0 and iterations % stall_window == 0:
            # Converging solves shrink E by orders of magnitude per window; one that has not lost 1% is stuck.
            if energy > 0.99 * checkpoint_energy:
                status = _STATUS_STALLED
                break
            checkpoint_energy = energy
        iterations += 1
        for i in range(n):
            s = 0.0
            for r in range(6):
                s += jac[r, i] * (1.0 if r < 3 else w2) * error[r]
            gradient[i] = s
            for j in range(i + 1):
                s = 0.0
                for r in range(6):
                    s += jac[r, i] * (1.0 if r < 3 else w2) * jac[r, j]
                normal[i, j] = s
                normal[j, i] = s
        damping = mu * energy + damping_floor
        for i in range(n):
            held[i] = False
        for _ in range(n + 1):  # active set: each pass holds at least one more joint, or ends
            for i in range(n):
                rhs[i] = 0.0 if held[i] else gradient[i]
                for j in range(n):
                    matrix[i, j] = 0.0 if (held[i] or held[j]) else normal[i, j]
                matrix[i, i] = 1.0 if held[i] else normal[i, i] + damping
            _solve_spd(matrix, rhs, step)
            newly_held = False
            for i in range(n):
                # Hold a joint that sits on a limit and would be pushed through it; one inside moves up to it.
                if not held[i] and ((q[i] >= upper[i] and step[i] > 0.0) or (q[i] <= lower[i] and step[i] < 0.0)):
                    held[i] = True
                    newly_held = True
            if not newly_held:
                break
        for i in range(n):
            trial_q[i] = min(max(q[i] + step[i], lower[i]), upper[i])
        fk_jacobian_kernel(trial_q, a, d, cos_alpha, sin_alpha, sign, offset, rotation, position, trial_jac)
        pose_error_kernel(target_rotation, target_position, rotation, position, trial_error)
        trial_energy = _weighted_energy(trial_error, orientation_weight)
        if trial_energy < energy:
            q[:] = trial_q
            error[:] = trial_error
            jac[:, :] = trial_jac
            energy = trial_energy
            mu = max(mu * 0.5, 1e-3)
        else:
            mu *= 10.0
            if mu > 1e12:
                status = _STATUS_STALLED
                break
    return iterations, status, position_error, orientation_error


@numba.njit(cache=True)
def _ik_kernel(target_rotation, target_position, q_seed, lower, upper, tol_position, tol_orientation,
               max_iterations, stall_window, restart_fractions, orientation_weight, damping_floor, a, d,
               cos_alpha, sin_alpha, sign, offset):
    """`_damped_least_squares` from q_seed, then, while it fails, from each row of the restart table: fractions
    u in [0, 1) become lower + u (upper - lower) for a bounded joint and seed + (2u - 1) pi for a continuous one.
    Continuous joints of the answer are wrapped to within pi of the seed (the same pose, the shortest turn).
    Returns (q, total iterations, status, position error, orientation error, attempts, q and status of the
    attempt from the seed itself)."""
    n = 6
    q_first = q_seed.copy()
    iterations, status, position_error, orientation_error = _damped_least_squares(
        target_rotation, target_position, q_first, lower, upper, tol_position, tol_orientation, max_iterations,
        stall_window, orientation_weight, damping_floor, a, d, cos_alpha, sin_alpha, sign, offset)
    first_status = status
    q = q_first.copy()
    attempts = 1
    candidate = np.empty(n)
    for k in range(restart_fractions.shape[0]):
        if status == _STATUS_CONVERGED:
            break
        for i in range(n):
            u = restart_fractions[k, i]
            if math.isfinite(lower[i]) and math.isfinite(upper[i]):
                candidate[i] = lower[i] + u * (upper[i] - lower[i])
            else:
                candidate[i] = q_seed[i] + (2.0 * u - 1.0) * math.pi
        it, st, pe, oe = _damped_least_squares(
            target_rotation, target_position, candidate, lower, upper, tol_position, tol_orientation,
            max_iterations, stall_window, orientation_weight, damping_floor, a, d, cos_alpha, sin_alpha, sign, offset)
        iterations += it
        attempts += 1
        if st == _STATUS_CONVERGED:
            q[:] = candidate
            status, position_error, orientation_error = st, pe, oe
    if status == _STATUS_CONVERGED:
        for i in range(n):
            if not (math.isfinite(lower[i]) or math.isfinite(upper[i])):
                turns = math.floor((q[i] - q_seed[i] + math.pi) / (2.0 * math.pi))
                q[i] -= 2.0 * math.pi * turns
    return q, iterations, status, position_error, orientation_error, attempts, q_first, first_status


@dataclass(frozen=True)
class IKSolution:
    """The result of `solve_ik`. `ok` is True only when the pose reached is within both tolerances, and then
    `reason` is "converged" and `q_rad` the answer. Otherwise `q_rad` is where the solve from the seed ended (never
    an answer to send to the arm), the errors are those of that configuration, and `reason` says why:
    - "unreachable": the target position lies beyond the arm's reach, or neither the seed nor any restart led
      to it (over 1000 random reachable poses every one was found, tests/benchmarks/bench_ik.py);
    - with restarts=0, how the solve from the seed ended: "singular" (at a singular configuration),
      "joint_limit" (against a position limit), "max_iterations" (still improving when its budget ran out),
      "stalled" (a local minimum away from limits and singularities).
    `detail` says the same in words, for a log or a person. `iterations` counts the iterations of every attempt;
    `attempts` is 1 when the seed itself led to the answer, more when restarts were needed."""

    q_rad: np.ndarray
    ok: bool
    position_error_m: float
    orientation_error_rad: float
    iterations: int
    reason: str
    attempts: int = 1
    detail: str = ""


ORIENTATION_WEIGHT_M = 0.3
"""W's orientation weight (m per rad): 1 rad of orientation error weighs as much as 0.3 m of position error, a
third of the arm's reach, so neither dominates the early steps (0.1 to 1.0 converge about equally well)."""
DAMPING_FLOOR = 1e-6
"""lambda_bar of Sugihara's damping (m^2): keeps J^T W J + lambda I invertible at singular configurations; small
enough for Gauss-Newton's quadratic convergence near the answer."""
SINGULAR_VALUE_TOLERANCE = 1e-3
"""Smallest singular value of the Jacobian below which a configuration counts as singular."""
STALL_WINDOW = 10
"""Iterations over which an attempt must lower E by 1% or count as stalled (and give way to a restart)."""
DEFAULT_RESTARTS = 32
"""Restarts after a failed solve from the seed. From home, the seed alone reaches about 77% of random reachable
poses (local minima against joint limits and singularities); with restarts, all of them
(tests/benchmarks/bench_ik.py)."""

RESTART_FRACTIONS = np.random.default_rng(20261213).random((DEFAULT_RESTARTS, 6))
"""The fixed restart table (fractions of each joint's range, see `_ik_kernel`): deterministic, so the same target
and seed always give the same answer."""
RESTART_FRACTIONS.setflags(write=False)

SHOULDER_M = (0.0, 0.0, float(JACO2_6DOF.d_m[0]))
"""The shoulder (joint 2's origin) in the base frame, m: where the reach below is measured from."""
MAX_REACH_FROM_SHOULDER_M = 0.91128
"""The greatest distance from the shoulder (joint 2's origin) to the end effector, over all configurations, m.
Joints 1 and 2 turn about axes through the shoulder, so it depends on q3..q6 only; the maximum 0.911271 m is at
q3..q6 = (2.99511, 1.73311, 0.0, 4.72809) rad (found by optimisation; tests check it bounds and is attained)."""

DH_KERNEL_ARGS = (np.ascontiguousarray(JACO2_6DOF.a_m), np.ascontiguousarray(JACO2_6DOF.d_m),
                  np.cos(JACO2_6DOF.alpha_rad), np.sin(JACO2_6DOF.alpha_rad),
                  np.ascontiguousarray(JACO2_6DOF.sign), np.ascontiguousarray(JACO2_6DOF.offset_rad))
"""The JACO2 6-DOF's DH parameters as the compiled kernels take them: `fk_jacobian_kernel(q, *DH_KERNEL_ARGS, ...)`."""


def _target_rotation_position(target_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    target = np.asarray(target_pose, dtype=float)
    if target.shape == (4, 4):
        if not np.all(np.isfinite(target)):
            raise ValueError("solve_ik: target transform contains NaN or infinite values")
        rotation = np.ascontiguousarray(target[:3, :3])
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
            raise ValueError("solve_ik: the target transform's upper-left 3x3 block is not a rotation matrix")
        return rotation, np.ascontiguousarray(target[:3, 3])
    if target.shape != (7,):
        raise ValueError(f"solve_ik: target must be a pose (7,) [x, y, z, qx, qy, qz, qw] or a (4, 4) transform, "
                         f"got shape {target.shape}")
    # Scalar Python here: for one pose it is several times faster than numpy's small-array calls.
    values = target.tolist()
    if not all(map(math.isfinite, values)):
        raise ValueError(f"solve_ik: target pose contains NaN or infinite values: {values}")
    x, y, z, w = values[3:]
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-9:
        raise ValueError(f"solve_ik: target pose quaternion has zero length: {values}")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return rotation, np.ascontiguousarray(target[:3])


def solve_ik(target_pose: np.ndarray, q_seed: np.ndarray, *, limits: JointLimits = JACO_LIMITS,
             tol_position_m: float = 1e-4, tol_orientation_rad: float = 1e-3, max_iterations: int = 100,
             restarts: int = DEFAULT_RESTARTS) -> IKSolution:
    """Joint angles (rad) that put the end effector at `target_pose` ([x, y, z, qx, qy, qz, qw] or a 4x4
    transform, in the base frame) within `tol_position_m` and `tol_orientation_rad`, inside the position limits
    of `limits`, by damped least squares (`_damped_least_squares`) from `q_seed`, the current configuration.

    When the solve from the seed fails, up to `restarts` more start from the fixed restart table, and the first
    success is returned: then the answer may lie far from the seed in joint space (`attempts` > 1 tells), so a
    caller tracking a path point by point passes restarts=0. Continuous joints come back within pi of the seed.
    `max_iterations` bounds each attempt. Failure is reported, never hidden: `ok` is False and `reason` names
    the cause, judged from the solve that started at the seed (see `IKSolution`)."""
    rotation, position = _target_rotation_position(target_pose)
    seed = np.asarray(q_seed, dtype=float)
    if seed.shape != (DOF,):
        raise ValueError(f"solve_ik: q_seed must have shape ({DOF},), got {seed.shape}")
    if not all(map(math.isfinite, seed.tolist())):
        raise ValueError(f"solve_ik: q_seed contains NaN or infinite values: {seed.tolist()}")
    if max_iterations < 1:
        raise ValueError(f"solve_ik: max_iterations must be at least 1, got {max_iterations}")
    if not (0 <= restarts <= DEFAULT_RESTARTS):
        raise ValueError(f"solve_ik: restarts must be within 0..{DEFAULT_RESTARTS}, got {restarts}")
    if not (tol_position_m > 0 and tol_orientation_rad > 0):
        raise ValueError(f"solve_ik: tolerances must be positive, got {tol_position_m} m, {tol_orientation_rad} rad")
    lower = np.ascontiguousarray(limits.lower_rad, dtype=float)
    upper = np.ascontiguousarray(limits.upper_rad, dtype=float)
    if lower.shape != (DOF,) or upper.shape != (DOF,) or not np.all(lower <= upper):
        raise ValueError(f"solve_ik: limits must give {DOF} lower <= upper position bounds, got "
                         f"{lower.tolist()} .. {upper.tolist()}")
    distance_m = math.dist(position.tolist(), SHOULDER_M)
    if distance_m > MAX_REACH_FROM_SHOULDER_M:
        q = np.clip(seed, lower, upper)
        reached = forward_kinematics(q)
        return _solution(q, False, float(np.linalg.norm(position - reached[:3, 3])),
                         _rotation_angle(rotation @ reached[:3, :3].T), 0, "unreachable", 0,
                         f"target position is {distance_m:.3f} m from the shoulder; the arm reaches "
                         f"{MAX_REACH_FROM_SHOULDER_M:.3f} m")
    q, iterations, status, position_error, orientation_error, attempts, q_first, first_status = _ik_kernel(
        rotation, position, seed, lower, upper, float(tol_position_m), float(tol_orientation_rad),
        int(max_iterations), STALL_WINDOW, RESTART_FRACTIONS[:restarts], ORIENTATION_WEIGHT_M, DAMPING_FLOOR,
        *DH_KERNEL_ARGS)
    if status == _STATUS_CONVERGED:
        return _solution(q, True, position_error, orientation_error, iterations, "converged", attempts, "")
    reached = forward_kinematics(q_first)
    position_error = float(np.linalg.norm(position - reached[:3, 3]))
    orientation_error = _rotation_angle(rotation @ reached[:3, :3].T)
    seed_reason, seed_detail = _failure_reason(q_first, lower, upper, first_status)
    detail = (f"from the seed: {seed_detail}, {position_error * 1e3:.2f} mm and {orientation_error * 1e3:.2f} mrad "
              f"from the target")
    if restarts > 0:
        return _solution(q_first, False, position_error, orientation_error, iterations, "unreachable", attempts,
                         f"no solution from the seed nor from {restarts} restarts ({detail})")
    return _solution(q_first, False, position_error, orientation_error, iterations, seed_reason, attempts, detail)


def _rotation_angle(rotation: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))


def _failure_reason(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, status: int) -> tuple[str, str]:
    """Why a solve ended at q without converging: (reason, words)."""
    smallest = float(np.linalg.svd(jacobian(q), compute_uv=False)[-1])
    if smallest < SINGULAR_VALUE_TOLERANCE:
        return "singular", f"stuck at a singular configuration (smallest singular value {smallest:.1e})"
    at_lower, at_upper = np.flatnonzero(q <= lower), np.flatnonzero(q >= upper)
    if at_lower.size or at_upper.size:
        where = [f"joint {i + 1} at its lower limit {math.degrees(lower[i]):.1f} deg" for i in at_lower]
        where += [f"joint {i + 1} at its upper limit {math.degrees(upper[i]):.1f} deg" for i in at_upper]
        return "joint_limit", "stuck with " + ", ".join(where)
    if status == _STATUS_MAX_ITERATIONS:
        return "max_iterations", "still improving when max_iterations ran out"
    return "stalled", "stuck in a local minimum"


def _solution(q: np.ndarray, ok: bool, position_error: float, orientation_error: float, iterations: int,
              reason: str, attempts: int, detail: str) -> IKSolution:
    q = np.array(q, dtype=float)
    q.setflags(write=False)
    return IKSolution(q, bool(ok), float(position_error), float(orientation_error), int(iterations), reason,
                      int(attempts), detail)
