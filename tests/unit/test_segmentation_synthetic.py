"""The synthetic generators of learning.segmentation.synthetic: labels as documented, data following the stated
model, and the robot-like set's channels and phases."""

from __future__ import annotations

import numpy as np
import pytest

from learning.segmentation.preprocess import constant_channels
from learning.segmentation.synthetic import (ROBOT_CHANNELS, ROBOT_PHASES, dwell_labels, minimum_jerk, robot_like,
                                             stable_dynamics, switching_affine_var, switching_var)


def runs(z: np.ndarray) -> list[tuple[int, int]]:
    """(label, length) of each maximal run."""
    cuts = np.flatnonzero(np.diff(z)) + 1
    starts, ends = np.r_[0, cuts], np.r_[cuts, z.size]
    return [(int(z[a]), int(b - a)) for a, b in zip(starts, ends)]


def test_dwell_labels_keep_the_minimum_never_repeat_and_have_the_mean():
    rng = np.random.default_rng(0)
    z = dwell_labels(20000, [3, 5, 7], mean_dwell=12, min_dwell=5, rng=rng)
    r = runs(z)
    assert set(z.tolist()) == {3, 5, 7}
    assert all(n >= 5 for _, n in r[:-1])                      # the last run may be cut short
    assert all(a != b for (a, _), (b, _) in zip(r, r[1:]))
    assert np.mean([n for _, n in r[:-1]]) == pytest.approx(12, rel=0.05)


def test_dwell_labels_with_one_behaviour_is_one_run():
    z = dwell_labels(50, [2], mean_dwell=10, min_dwell=3, rng=np.random.default_rng(1))
    assert (z == 2).all()


@pytest.mark.parametrize("mean_dwell, min_dwell", [(5, 0), (4, 5)])
def test_dwell_labels_refuse_an_impossible_dwell(mean_dwell, min_dwell):
    with pytest.raises(ValueError, match="min_dwell"):
        dwell_labels(10, [0, 1], mean_dwell, min_dwell, np.random.default_rng(0))


def test_switching_affine_var_follows_its_equation_with_shared_means():
    rng = np.random.default_rng(3)
    d, noise = 3, 0.05
    dynamics = stable_dynamics(3, d, rng, radius=0.7)
    means = [np.array([2.0, 0.0, 0.0]), np.array([0.0, -2.0, 1.0]), np.array([-1.0, 1.0, -2.0])]
    uses = [[0, 1], [1, 2], [0, 2], [0, 1, 2]]
    series, labels = switching_affine_var([400] * 4, dynamics, means, noise, 25, uses, rng, min_dwell=8)
    assert [y.shape for y in series] == [(400, d)] * 4
    for y, z, allowed in zip(series, labels, uses):
        assert set(z.tolist()) <= set(allowed)
        assert all(n >= 8 for _, n in runs(z)[:-1])
        # the residual of the stated model is the noise, nothing else
        mu = np.array(means)[z[1:]]
        resid = y[1:] - mu - np.einsum("tij,tj->ti", np.array(dynamics)[z[1:]], y[:-1] - mu)
        assert resid.std() == pytest.approx(noise, rel=0.1)
        assert np.abs(resid.mean(axis=0)).max() < 0.02
    # every series pulls to the same mean under the same behaviour: late in a run the level is that mean
    for k, mu in enumerate(means):
        late = np.vstack([y[t] for y, z in zip(series, labels) for t in range(10, len(z))
                          if (z[t - 10:t + 1] == k).all()])
        assert np.abs(late.mean(axis=0) - mu).max() < 0.05


def test_switching_var_is_unchanged():
    """The first generator's draws for a given generator state (benchmarks and recovery tests rely on them)."""
    rng = np.random.default_rng(7)
    series, labels = switching_var([6], [0.5 * np.eye(2), -0.5 * np.eye(2)], 0.1, 3, [[0, 1]], rng)
    again = np.random.default_rng(7)
    k = int(again.choice([0, 1]))
    y = again.standard_normal(2)
    expect_z, expect_y = [k], [y]
    for _ in range(1, 6):
        if again.random() < 1 / 3:
            k = int(again.choice([1 - k]))
        y = (0.5 if k == 0 else -0.5) * y + 0.1 * again.standard_normal(2)
        expect_z.append(k)
        expect_y.append(y)
    assert labels[0].tolist() == expect_z
    np.testing.assert_allclose(series[0], np.array(expect_y))


def test_minimum_jerk_starts_and_ends_at_rest():
    path = minimum_jerk(np.array([0.0, 1.0]), np.array([1.0, -1.0]), 101)
    np.testing.assert_allclose(path[0], [0.0, 1.0])
    np.testing.assert_allclose(path[-1], [1.0, -1.0])
    v = np.diff(path[:, 0])
    assert v[0] < 1e-4 and v[-1] < 1e-4 and (v >= 0).all()
    assert path[50, 0] == pytest.approx(0.5)


def test_robot_like_channels_phases_and_rests():
    series, labels = robot_like(5, np.random.default_rng(11))
    assert len(series) == len(labels) == 5
    assert ROBOT_CHANNELS[3:7] == ("qx", "qy", "qz", "qw")
    # the quaternion is the same constant everywhere: exactly the four channels the preprocessing drops
    assert constant_channels(series) == (3, 4, 5, 6)
    order = [ROBOT_PHASES.index(p) for p in ("rest", "reach", "rest", "grasp", "rest", "carry", "rest", "release",
                                             "rest", "return", "rest")]
    for y, z in zip(series, labels):
        assert y.shape == (z.size, len(ROBOT_CHANNELS))
        assert [k for k, _ in runs(z)] == order
        assert all(n >= 5 for _, n in runs(z))                 # at least 0.5 s at 10 Hz
        hand_step = np.linalg.norm(np.diff(y[:, :3], axis=0), axis=1)
        finger_step = np.abs(np.diff(y[:, 7]))
        rest = (z[1:] == 0) & (z[:-1] == 0)
        assert hand_step[rest].max() < 0.005                  # still but for sensor noise (0.5 mm)
        assert hand_step[(z[1:] == ROBOT_PHASES.index("reach"))].max() > 0.02
        assert finger_step[rest].max() < 0.05
        fingers = y[:, 7]
        assert np.abs(fingers[z == ROBOT_PHASES.index("carry")] - 1.0).max() < 0.05
        assert np.abs(fingers[z == ROBOT_PHASES.index("reach")]).max() < 0.05
        assert np.linalg.norm(y[0, :3] - y[-1, :3]) < 0.01    # back home


def test_robot_like_scales_with_the_rate_and_repeats_with_the_seed():
    a, _ = robot_like(3, np.random.default_rng(5), rate_hz=10.0)
    b, _ = robot_like(3, np.random.default_rng(5), rate_hz=20.0)
    c, _ = robot_like(3, np.random.default_rng(5), rate_hz=10.0)
    # the first series draws its timings before any noise, so at twice the rate it is the same motion
    assert 1.9 < len(b[0]) / len(a[0]) < 2.1
    assert all(np.array_equal(ya, yc) for ya, yc in zip(a, c))
