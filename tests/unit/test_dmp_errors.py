"""Every bad input to learning.dmp raises ValueError naming the argument and the problem."""

import numpy as np
import pytest

from learning.dmp import DMP, CartesianDMP, NotFittedError


def demo(n=200):
    t = np.linspace(0.0, 1.0, n)
    return t, np.stack([t**2, np.sin(t), 0.5 * t], axis=1)


def pose_demo(n=200):
    t, P = demo(n)
    a = 0.5 * t
    Q = np.stack([np.zeros_like(a), np.sin(a / 2), np.zeros_like(a), np.cos(a / 2)], axis=1)
    return t, np.concatenate([P, Q, t[:, None]], axis=1)


def with_value(array, index, value):
    array = np.array(array, dtype=float)
    array[index] = value
    return array


@pytest.fixture
def dmp():
    d = DMP(3, n_basis=20)
    d.fit(*demo())
    return d


@pytest.fixture
def cdmp():
    d = CartesianDMP(n_basis=20, n_extra=1)
    d.fit(*pose_demo())
    return d


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_dims": 0}, "n_dims: must be at least 1"),
        ({"n_dims": 2.5}, "n_dims: expected an integer"),
        ({"n_dims": 3, "n_basis": 1}, "n_basis: must be at least 2"),
        ({"n_dims": 3, "K": -1.0}, "K: must be a finite number > 0"),
        ({"n_dims": 3, "D": float("nan")}, "D: must be a finite number > 0"),
        ({"n_dims": 3, "phase_stop_gain": -1.0}, "phase_stop_gain"),
    ],
)
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DMP(**kwargs)


def test_bad_cartesian_constructor_arguments():
    with pytest.raises(ValueError, match="n_extra: must be at least 0"):
        CartesianDMP(n_extra=-1)


T, Y = demo()


@pytest.mark.parametrize(
    "t, Y, message",
    [
        (with_value(T, 7, np.nan), Y, r"t: element 7 is NaN"),
        (T, with_value(Y, (12, 2), np.inf), r"Y: row 12 column 2 is infinite"),
        (with_value(T, 50, T[49]), Y, r"t: not strictly increasing at index 50"),
        (T[::-1], Y, r"t: not strictly increasing at index 1"),
        (T[:10], Y[:10], r"t: 10 samples, need at least 20"),
        (T, Y[:, :2], r"Y: shape \(200, 2\), expected \(200, 3\)"),
        (T, Y[:-1], r"Y: shape \(199, 3\), expected \(200, 3\)"),
        (T[:, None], Y, r"t: shape \(200, 1\), expected \(N,\)"),
        (T, "text", r"Y: expected an array of numbers"),
    ],
)
def test_bad_demonstrations(t, Y, message):
    with pytest.raises(ValueError, match=message):
        DMP(3, n_basis=20).fit(t, Y)


def test_bad_demonstration_quaternion_names_row_and_columns():
    t, Y = pose_demo()
    Y[30, 3:7] *= 1.1
    with pytest.raises(ValueError, match=r"Y: row 30 columns 3\.\.6 \(qx qy qz qw\) is not a unit quaternion"):
        CartesianDMP(n_basis=20, n_extra=1).fit(t, Y)


def test_bad_fit_many_arguments():
    t, Y = demo()
    with pytest.raises(ValueError, match="demonstrations: empty"):
        DMP(3, n_basis=20).fit_many([])
    with pytest.raises(ValueError, match=r"demonstrations\[1\]: expected a \(t, Y\) pair"):
        DMP(3, n_basis=20).fit_many([(t, Y), t])
    with pytest.raises(ValueError, match=r"demonstrations\[1\]\.Y: row 3 column 0 is NaN"):
        DMP(3, n_basis=20).fit_many([(t, Y), (t, with_value(Y, (3, 0), np.nan))])
    with pytest.raises(ValueError, match="demonstrations: expected a sequence"):
        DMP(3, n_basis=20).fit_many(5)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"start": [0.0, np.nan, 0.0]}, r"start: element 1 is NaN"),
        ({"goal": [0.0, 0.0]}, r"goal: shape \(2,\), expected \(3,\)"),
        ({"goal": [0.0, np.inf, 1.0]}, r"goal: element 1 is infinite"),
        ({"tau": 0.0}, r"tau: must be a finite number > 0"),
        ({"tau": np.nan}, r"tau: must be a finite number > 0"),
        ({"tau": "1"}, r"tau: expected a number"),
        ({"dt": -0.01}, r"dt: must be a finite number > 0"),
        ({"dt": 2.0}, r"dt: 2.0 s is longer than tau"),
    ],
)
def test_bad_rollout_arguments(dmp, kwargs, message):
    with pytest.raises(ValueError, match=message):
        dmp.rollout(**kwargs)


def test_bad_reset_step_and_goal_arguments(dmp):
    with pytest.raises(ValueError, match=r"start: element 0 is NaN"):
        dmp.reset(start=[np.nan, 0, 0])
    with pytest.raises(ValueError, match=r"tau: must be a finite number > 0"):
        dmp.reset(tau=-2.0)
    dmp.reset()
    for bad_dt in (0.0, -1e-3, np.nan, np.inf):
        with pytest.raises(ValueError, match=r"dt: must be a finite number > 0"):
            dmp.step(bad_dt)
    with pytest.raises(ValueError, match=r"dt: expected a number"):
        dmp.step(None)
    with pytest.raises(ValueError, match=r"y_measured: element 2 is not finite"):
        dmp.step(0.01, y_measured=[0.0, 0.0, np.nan])
    with pytest.raises(ValueError, match=r"y_measured: shape \(4,\), expected \(3,\)"):
        dmp.step(0.01, y_measured=np.zeros(4))
    with pytest.raises(ValueError, match=r"goal: element 0 is infinite"):
        dmp.goal = [np.inf, 0.0, 0.0]
    # Nothing moved: a rejected input loses nothing.
    assert dmp.time == 0.0 and dmp.phase == 1.0
    np.testing.assert_array_equal(dmp.goal, dmp.demo_goal)


def test_bad_quaternions_in_start_goal_and_measurement(cdmp):
    start = cdmp.demo_start
    start[3:7] = [0.0, 0.0, 0.0, 0.5]
    with pytest.raises(ValueError, match=r"start: columns 3\.\.6 \(qx qy qz qw\) is not a unit quaternion"):
        cdmp.rollout(start=start)
    with pytest.raises(ValueError, match=r"goal: columns 3\.\.6 .* not a unit quaternion"):
        cdmp.reset(goal=start)
    cdmp.reset()
    with pytest.raises(ValueError, match=r"goal: columns 3\.\.6 .* not a unit quaternion"):
        cdmp.goal = start
    with pytest.raises(ValueError, match=r"y_measured: columns 3\.\.6 .* not a unit quaternion"):
        cdmp.step(0.01, y_measured=start)
    assert cdmp.time == 0.0
    with pytest.raises(ValueError, match=r"goal: shape \(7,\), expected \(8,\)"):
        cdmp.rollout(goal=np.zeros(7))


def test_using_a_primitive_before_fitting():
    for call in (lambda d: d.rollout(), lambda d: d.reset(), lambda d: d.step(0.01), lambda d: d.save("x.json")):
        with pytest.raises(NotFittedError, match="call fit or fit_many first"):
            call(DMP(2))
