"""Primitives fitted in their moves' headings (learning.heading): moves of one primitive towards other headings
share one shape, and a replay in any heading keeps it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.dmp import CartesianDMP
from learning.heading import heading, turned
from learning.planner import roll_out
from learning.skills import fit_primitive_dmp


def carry(start, yaw: float, length: float = 0.4, rise: float = 0.05, seconds: float = 3.0, rate: float = 100.0):
    """A carry of `length` towards heading `yaw` that rises by `rise` in its middle, turning the hand by 0.3 rad
    about z on the way; fingers closed."""
    t = np.linspace(0.0, seconds, int(seconds * rate) + 1)
    s = t / seconds
    m = 10 * s**3 - 15 * s**4 + 6 * s**5
    direction = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    pos = np.asarray(start, float) + length * m[:, None] * direction + rise * np.sin(np.pi * s)[:, None] * [0, 0, 1]
    q = (Rotation.from_rotvec(np.outer(0.3 * m, [0, 0, 1])) * Rotation.from_euler("x", np.pi)).as_quat()
    return t, np.column_stack([pos, q, np.ones(t.size)])


def test_turning_is_exact_and_a_vertical_move_has_no_heading():
    Y = carry([0.3, -0.2, 0.3], 1.0)[1]
    np.testing.assert_allclose(turned(turned(Y, 0.7), -0.7), Y, atol=1e-12)
    assert heading(Y[0], Y[-1]) == pytest.approx(1.0)
    assert heading([0.1, 0.2, 0.3], [0.1, 0.2, 0.5]) == 0.0


def test_a_primitive_of_moves_in_opposite_headings_replays_their_shape_in_a_third():
    """Two carries the opposite way, each rising 5 cm in its middle: one DMP fitted in their headings replays a
    carry towards a third heading with the same rise; in base coordinates their forcing terms would cancel."""
    data, info = fit_primitive_dmp([carry([0.2, -0.3, 0.3], 0.0), carry([0.6, -0.3, 0.3], math.pi)], 40)
    assert info["shape_frame"] == "heading"
    dmp = CartesianDMP.from_bytes(data)
    t, want = carry([0.1, 0.2, 0.25], 2.0)
    got = roll_out(dmp, want[0], want[-1], 3.0, 0.01, in_heading=True)
    n = min(len(got), len(want))
    assert np.abs(got[:n, :3] - want[:n, :3]).max() < 0.01
    assert got[:, 2].max() - want[0, 2] == pytest.approx(0.05, abs=0.003)
    plain = roll_out(dmp, want[0], want[-1], 3.0, 0.01)     # the same DMP, not turned: the rise is lost
    assert np.abs(plain[:n, :3] - want[:n, :3]).max() > 0.02
