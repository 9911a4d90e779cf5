"""Unit quaternions for orientation DMPs, scalar-last (x, y, z, w), as Ude, Nemec, Petric, Morimoto (2014),
"Orientation in Cartesian space dynamic movement primitives", ICRA, Sec. II.

The scalar functions take and return tuples so that numba keeps them in registers (the closed-loop step calls
them several times per control period); the `*_rows` functions apply them to (N, 4) arrays.

log and exp are the half-angle maps of Ude et al. Eq. (15)-(16): for q = (sin(phi/2) u, cos(phi/2)),
log(q) = (phi/2) u, so the rotation vector of q is 2 log(q). log takes the shortest way (it flips q to w >= 0
first: q and -q are the same rotation), which is also what keeps a goal error 2 log(g * conj(q)) at most pi.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: How far from 1 the norm of a quaternion given as input may be (sensor and float round-off) before it is
#: rejected as "not a unit quaternion". Accepted quaternions are renormalised.
UNIT_NORM_TOLERANCE = 1e-3

_SMALL = 1e-12


@njit(cache=True, inline="always")
def multiply(a, b):
    """Hamilton product a * b of scalar-last quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@njit(cache=True, inline="always")
def conjugate(q):
    return (-q[0], -q[1], -q[2], q[3])


@njit(cache=True, inline="always")
def log(q):
    """Half-angle logarithm (phi/2) u of the shortest rotation equal to q (Ude et al. 2014, Eq. 15)."""
    x, y, z, w = q
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z)
    if n < _SMALL:
        k = 1.0 / w  # atan2(n, w) / n -> 1 / w as n -> 0
    else:
        k = math.atan2(n, w) / n
    return (k * x, k * y, k * z)


@njit(cache=True, inline="always")
def exp(r):
    """Inverse of `log`: the unit quaternion (sin|r| r/|r|, cos|r|) (Ude et al. 2014, Eq. 16)."""
    n = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if n < _SMALL:
        k = 1.0 - n * n / 6.0
    else:
        k = math.sin(n) / n
    return (k * r[0], k * r[1], k * r[2], math.cos(n))


@njit(cache=True, inline="always")
def rotation_vector_between(target, q):
    """2 log(target * conj(q)): the world-frame rotation vector (rad) that turns q into target."""
    r = log(multiply(target, conjugate(q)))
    return (2.0 * r[0], 2.0 * r[1], 2.0 * r[2])


@njit(cache=True)
def _rotation_vectors_between_rows(targets, rows, out):
    for k in range(rows.shape[0]):
        t = (targets[k, 0], targets[k, 1], targets[k, 2], targets[k, 3])
        q = (rows[k, 0], rows[k, 1], rows[k, 2], rows[k, 3])
        r = rotation_vector_between(t, q)
        out[k, 0], out[k, 1], out[k, 2] = r


def rotation_vectors_between(targets: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Row-wise 2 log(targets[k] * conj(rows[k])), shape (N, 3); targets may be one quaternion (4,)."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    targets = np.ascontiguousarray(np.broadcast_to(targets, rows.shape), dtype=np.float64)
    out = np.empty((rows.shape[0], 3))
    _rotation_vectors_between_rows(targets, rows, out)
    return out


def angular_velocity(t: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """World-frame angular velocity (rad/s), shape (N, 3), of a sign-continuous quaternion series.

    From q' = 1/2 omega * q (Ude et al. 2014, Eq. 13): omega_k = 2 log(q_{k+1} conj(q_{k-1})) / (t_{k+1} - t_{k-1})
    inside, one-sided differences at the two ends (the same stencil as numpy.gradient's edges).
    """
    after = np.concatenate([Q[1:], Q[-1:]])
    before = np.concatenate([Q[:1], Q[:-1]])
    t_after = np.concatenate([t[1:], t[-1:]])
    t_before = np.concatenate([t[:1], t[:-1]])
    return rotation_vectors_between(after, before) / (t_after - t_before)[:, None]


def sign_continuous(Q: np.ndarray) -> np.ndarray:
    """Copy of Q with rows negated where needed so that consecutive rows have a non-negative dot product.

    q and -q are the same orientation; trackers and IK flip between them. Differentiating across a flip would
    read as a 2 pi turn, so learning always works on the continuous series (the first row keeps its sign)."""
    Q = np.array(Q, dtype=np.float64, copy=True)
    if Q.shape[0] < 2:
        return Q
    flips = np.einsum("ij,ij->i", Q[1:], Q[:-1]) < 0.0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return Q * sign[:, None]


def mean_orientation(Q: np.ndarray) -> np.ndarray:
    """Normalised sum of the rows after aligning their signs with the first row: the mean orientation of
    nearby orientations (the chordal mean; adequate for demonstrations of one primitive, which start and end
    at similar orientations)."""
    Q = np.asarray(Q, dtype=np.float64)
    aligned = Q * np.where(Q @ Q[0] < 0.0, -1.0, 1.0)[:, None]
    m = aligned.sum(axis=0)
    return m / np.linalg.norm(m)
