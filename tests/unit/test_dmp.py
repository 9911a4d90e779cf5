"""learning.dmp.DMP: reproduction, generalisation (goal, start, tau), the pitfalls (forcing after tau, start ==
goal, sample counts), the closed-loop step with phase stopping and goal changes, fit_many."""

import math
import warnings

import numpy as np
import pytest

from learning.dmp import DMP, FitResidual
from learning.dmp import canonical, forcing

K, D = 100.0, 20.0


def smooth_demo(n=1000, duration=1.0, scale=1.0):
    """A smooth 3-D reach that starts and ends at rest (minimum-jerk progress along a curved path), metres."""
    t = np.linspace(0.0, duration, n)
    u = (t / duration) ** 3 * (10 - 15 * (t / duration) + 6 * (t / duration) ** 2)
    Y = np.stack([0.3 * u, 0.1 * np.sin(np.pi * u), 0.05 * np.sin(2 * np.pi * u)], axis=1) * scale
    return t, Y


def moving_end_demo(n=1000, duration=1.0):
    """A 3-D demonstration that is still moving fast when it ends (half a period of a sine, cut at its peak
    speed in x)."""
    t = np.linspace(0.0, duration, n)
    p = t / duration
    Y = np.stack([0.2 * np.sin(0.5 * np.pi * p) + 0.1 * p, 0.05 * np.sin(np.pi * p), 0.08 * p**2], axis=1)
    return t, Y


def rmse(A, B):
    return float(np.sqrt(np.mean(np.sum((A - B) ** 2, axis=1))))


def w_demo(n=1000, duration=4.0, radius=1.5e-3):
    """A handwritten-like 2-D W (four strokes, 40 mm wide, metres): the polyline's corners rounded by a Gaussian
    of `radius` along the path, slower at each corner (speed ~ curvature^(-1/3)), minimum-jerk overall, at rest at
    both ends."""
    corners = np.array([[-40, 30], [-30, -10], [-20, 20], [-10, -10], [0, 30]]) * 1e-3
    lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))])
    arc = np.linspace(0.0, lengths[-1], 20000)
    step = arc[1] - arc[0]
    path = np.stack([np.interp(arc, lengths, corners[:, j]) for j in range(2)], axis=1)
    half = int(4 * radius / step)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) * step / radius) ** 2)
    padded = np.concatenate([np.repeat(path[:1], half, 0), path, np.repeat(path[-1:], half, 0)])
    path = np.stack([np.convolve(padded[:, j], kernel / kernel.sum(), "valid") for j in range(2)], axis=1)
    d1 = np.gradient(path, step, axis=0)
    d2 = np.gradient(d1, step, axis=0)
    curvature = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    law_time = np.concatenate([[0.0], np.cumsum(step * (curvature[1:] + 20.0) ** (1.0 / 3.0))])
    t = np.linspace(0.0, duration, n)
    p = t / duration
    progress = p**3 * (10 - 15 * p + 6 * p**2) * law_time[-1]
    return t, np.stack([np.interp(progress, law_time, path[:, j]) for j in range(2)], axis=1)


@pytest.fixture(scope="module")
def fitted():
    t, Y = smooth_demo()
    dmp = DMP(3)
    dmp.fit(t, Y)
    return dmp, t, Y


def test_reproduces_a_smooth_demonstration_within_a_millimetre(fitted):
    dmp, t, Y = fitted
    t2, Y2 = dmp.rollout()
    assert t2.shape == t.shape and Y2.shape == Y.shape
    np.testing.assert_allclose(t2, t, rtol=0, atol=1e-15)
    assert rmse(Y2, Y) < 1e-3
    np.testing.assert_array_equal(Y2[0], Y[0])
    assert np.linalg.norm(Y2[-1] - Y[-1]) < 1e-3


def test_reproduces_the_sharp_turns_of_a_w_within_a_tenth_of_a_millimetre():
    # Format version 1's locally weighted regression blurred the forcing term: 0.39 mm on this W, 0.30 mm at
    # the corner (0.057 and 0.050 mm now).
    t, Y = w_demo()
    dmp = DMP(2)
    dmp.fit(t, Y)
    _, Y2 = dmp.rollout()
    assert rmse(Y2, Y) < 1e-4
    at_corner = np.argmin(Y[:, 1])  # the first bottom corner, where the W turns fastest
    assert np.linalg.norm(Y2[at_corner] - Y[at_corner]) < 2e-4


@pytest.mark.parametrize("demo", [w_demo, smooth_demo])
def test_the_integrated_motion_reaches_the_goal_at_tau_within_a_micrometre(demo):
    # Nothing snaps the last sample to the goal: rollout and step integrate to it (version 1: 2.6 um on the W,
    # 5.3 um on the smooth reach; now 0.14 and 0.47 um).
    t, Y = demo()
    dmp = DMP(Y.shape[1])
    dmp.fit(t, Y)
    _, Y2 = dmp.rollout()
    assert 0.0 < np.linalg.norm(Y2[-1] - Y[-1]) < 1e-6
    dmp.reset()
    for dt in np.diff(t):
        y, _ = dmp.step(dt)
    assert 0.0 < np.linalg.norm(y - Y[-1]) < 1e-6


def test_the_fit_recovers_any_forcing_term_the_basis_can_represent():
    # Least squares over all basis functions at once: a target that is exactly a weighted sum of them gives back
    # those weights (LWR fits each alone and returns a blurred copy).
    s = np.exp(-canonical.ALPHA * np.linspace(0.0, 1.0, 700))
    centres, widths = forcing.basis(30)
    truth = np.random.default_rng(3).normal(0.0, 1.0, (2, 30))
    targets = np.zeros((len(s), 2))
    for k in range(len(s)):  # the forcing term as the integration evaluates it
        forcing.evaluate_into(s[k], truth, centres, widths, targets[k])
    weights, fitted = forcing.fit_weights(s, targets, centres, widths)
    np.testing.assert_allclose(fitted, targets, rtol=0, atol=1e-8)
    np.testing.assert_allclose(weights, truth, rtol=0, atol=1e-6)


def test_a_basis_function_that_sees_no_sample_keeps_weight_zero():
    # All samples but the last in the first 5 % of the time: the basis functions of the rest see none of them.
    t = np.concatenate([np.linspace(0.0, 0.05, 60), [1.0]])
    Y = np.stack([np.sin(3 * t), t**2], axis=1)
    dmp = DMP(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dmp.fit(t, Y)
        _, Y2 = dmp.rollout(dt=0.01)
    weights = dmp.weights
    assert np.isfinite(weights).all() and np.isfinite(Y2).all()
    assert np.all(weights[:, 15:] == 0.0) and np.any(weights[:, :3] != 0.0)


def test_fit_reports_its_residual(fitted):
    dmp, t, Y = fitted
    residual = dmp.fit_residual
    assert isinstance(residual, FitResidual)
    assert residual.channels == ("y0", "y1", "y2")
    assert residual.rmse.shape == (1, 3) and residual.forcing_rms.shape == (3,)
    _, Y2 = dmp.rollout()
    np.testing.assert_allclose(residual.rmse[0], np.sqrt(np.mean((Y2 - Y) ** 2, axis=0)), rtol=1e-12)
    # A demonstration the basis cannot follow (a 40 Hz wiggle with 10 basis functions) shows a large residual.
    wiggly = Y + 0.01 * np.sin(2 * np.pi * 40 * t)[:, None]
    coarse = DMP(3, n_basis=10).fit(t, wiggly)
    assert coarse.rmse.max() > 5 * residual.rmse.max()


def test_exposes_the_demonstration_start_goal_and_duration(fitted):
    dmp, t, Y = fitted
    np.testing.assert_array_equal(dmp.demo_start, Y[0])
    np.testing.assert_array_equal(dmp.demo_goal, Y[-1])
    assert dmp.demo_duration == t[-1] - t[0]
    np.testing.assert_array_equal(dmp.start, Y[0])
    np.testing.assert_array_equal(dmp.goal, Y[-1])
    assert dmp.tau == dmp.demo_duration and dmp.n_dims == 3 and dmp.n_basis == 50


def test_demonstration_time_may_start_anywhere():
    t, Y = smooth_demo()
    a = DMP(3)
    a.fit(t, Y)
    b = DMP(3)
    b.fit(t + 12.5, Y)
    np.testing.assert_allclose(b.rollout()[1], a.rollout()[1], atol=1e-9)
    assert b.rollout()[0][0] == 0.0


@pytest.mark.parametrize(
    "tau, dt, expected",
    [(1.0, 0.01, 101), (0.3, 0.1, 4), (1.0, 0.003, 334), (2.0, 0.001, 2001), (0.999, 0.001, 1000), (1.0, 0.6, 3)],
)
def test_uniform_grid_has_round_tau_over_dt_plus_one_samples(fitted, tau, dt, expected):
    dmp = fitted[0]
    t2, Y2 = dmp.rollout(tau=tau, dt=dt)
    assert len(t2) == expected == round(tau / dt) + 1 and Y2.shape == (expected, 3)
    assert t2[0] == 0.0 and t2[-1] == tau
    np.testing.assert_allclose(np.diff(t2), tau / (expected - 1), rtol=1e-9)


def test_temporal_scaling_keeps_the_path_and_stretches_the_time(fitted):
    dmp, t, Y = fitted
    _, Y1 = dmp.rollout()
    t2, Y2 = dmp.rollout(tau=2.5 * dmp.demo_duration)
    assert len(t2) == len(t) and t2[-1] == 2.5 * dmp.demo_duration
    np.testing.assert_allclose(t2, 2.5 * t, rtol=1e-12)
    np.testing.assert_allclose(Y2, Y1, atol=1e-10)
    # On a uniform grid the slower run passes the same points at 2.5 times the time.
    t3, Y3 = dmp.rollout(tau=2.5 * dmp.demo_duration, dt=0.0025)
    np.testing.assert_allclose(np.interp(t, t3 / 2.5, Y3[:, 0]), Y1[:, 0], atol=2e-5)


def test_a_translated_start_and_goal_translate_the_whole_motion(fitted):
    dmp, _, Y = fitted
    offset = np.array([0.12, -0.4, 0.25])
    _, Y1 = dmp.rollout()
    _, Y2 = dmp.rollout(start=Y[0] + offset, goal=Y[-1] + offset)
    np.testing.assert_allclose(Y2 - offset, Y1, atol=1e-12)


def test_a_new_goal_changes_every_shape_by_the_same_smooth_transition(fitted):
    """Pastor's form is linear in (g, x0): the change a new goal makes does not depend on the learned shape, so
    after subtracting it (the affine change) each shape is exactly its demonstrated one."""
    dmp_a, t, Y = fitted
    other = np.stack([0.3 * t**2, -0.2 * np.sin(3 * np.pi * t) * t, 0.02 * np.cos(5 * t) - 0.02], axis=1)
    other[:, 1] += Y[-1, 1] * t  # same start and goal as the first demonstration
    other[0], other[-1] = Y[0], Y[-1]
    dmp_b = DMP(3)
    dmp_b.fit(t, other)
    new_goal = Y[-1] + np.array([0.1, 0.2, -0.15])
    change_a = dmp_a.rollout(goal=new_goal)[1] - dmp_a.rollout()[1]
    change_b = dmp_b.rollout(goal=new_goal)[1] - dmp_b.rollout()[1]
    np.testing.assert_allclose(change_a, change_b, atol=1e-12)
    assert np.abs(change_a[0]).max() == 0.0
    # At tau the transition has covered most of the way (the spring-damper finishes it after tau).
    assert np.linalg.norm(change_a[-1] - (new_goal - Y[-1])) < 0.05 * np.linalg.norm(new_goal - Y[-1])
    assert np.abs(np.diff(change_a, 2, axis=0)).max() < 1e-5  # smooth: no shape of its own


def test_forcing_term_is_exactly_zero_from_tau_on():
    assert canonical.gate(canonical.PHASE_AT_TAU) == 0.0
    assert canonical.gate(canonical.PHASE_AT_TAU * 0.5) == 0.0
    assert canonical.gate(1.0) == 1.0
    assert canonical.gate(canonical.PHASE_AT_TAU * 1.01) > 0.0
    centres, widths = forcing.basis(50)
    out = np.empty(3)
    weights = np.full((3, 50), 1e6)
    forcing.evaluate_into(math.exp(-canonical.ALPHA), weights, centres, widths, out)
    assert np.all(out == 0.0)


def test_after_tau_the_motion_is_the_plain_spring_damper_for_a_demo_that_ends_moving():
    t, Y = moving_end_demo()
    dmp = DMP(3)
    dmp.fit(t, Y)
    tau = dmp.demo_duration
    dt = 0.001
    dmp.reset()
    n = round(tau / dt)
    for _ in range(n):
        y, yd = dmp.step(dt)
    assert abs(dmp.time - tau) < 1e-9
    g = dmp.goal
    e0, ed0 = y - g, yd
    omega = math.sqrt(K) / tau  # critically damped: D / tau = 2 omega
    worst = 0.0
    for k in range(1, 2 * n + 1):
        y, _ = dmp.step(dt)
        s = k * dt
        expected = g + (e0 + (ed0 + omega * e0) * s) * math.exp(-omega * s)
        worst = max(worst, float(np.abs(y - expected).max()))
    assert worst < 1e-8, worst
    assert np.linalg.norm(y - g) < np.linalg.norm(e0) + 1e-12


def test_a_demo_that_ends_at_rest_stays_within_a_millimetre_of_the_goal_until_three_tau(fitted):
    dmp = fitted[0]
    dmp.reset()
    dt = 0.002
    distances = []
    for _ in range(round(3 * dmp.tau / dt)):
        y, _ = dmp.step(dt)
        if dmp.time >= dmp.tau - 1e-12:
            distances.append(np.linalg.norm(y - dmp.goal))
    assert max(distances) < 1e-3


def test_start_equal_to_goal_never_explodes():
    t = np.linspace(0.0, 2.0, 800)
    u = (t / 2) ** 3 * (10 - 15 * (t / 2) + 6 * (t / 2) ** 2)
    loop = np.stack([0.1 * np.sin(np.pi * u) ** 2, 0.05 * np.sin(2 * np.pi * u), np.zeros_like(t)], axis=1)
    loop[-1] = loop[0]
    dmp = DMP(3)
    dmp.fit(t, loop)
    _, Y = dmp.rollout()
    assert np.all(np.isfinite(Y)) and rmse(Y, loop) < 1e-3
    # And a 0.3 m reach replayed with start == goal: bounded by the demonstrated excursion, and back home.
    reach = DMP(3)
    reach.fit(*smooth_demo())
    _, Z = reach.rollout(start=np.zeros(3), goal=np.zeros(3))
    assert np.all(np.isfinite(Z)) and np.abs(Z).max() < 0.3 and np.linalg.norm(Z[-1]) < 0.01
    reach.reset(start=np.zeros(3), goal=np.zeros(3))
    for _ in range(3000):
        z, _ = reach.step(0.001)
    assert np.linalg.norm(z) < 1e-3


def test_step_integrates_the_same_motion_as_rollout(fitted):
    dmp = fitted[0]
    t2, Y2 = dmp.rollout(dt=0.01)
    dmp.reset()
    stepped = np.array([dmp.step(dt)[0] for dt in np.diff(t2)])
    np.testing.assert_allclose(stepped, Y2[1:], atol=1e-13)
    # At the control rate (10 ms steps) it stays within 0.05 mm of a fine rollout.
    _, fine = dmp.rollout(dt=0.0005)
    np.testing.assert_allclose(Y2, fine[::20], atol=5e-5)


def test_step_returns_the_velocity(fitted):
    dmp = fitted[0]
    dmp.reset()
    ys, yds = zip(*(dmp.step(0.001) for _ in range(1000)))
    ys, yds = np.array(ys), np.array(yds)
    np.testing.assert_allclose(np.gradient(ys, 0.001, axis=0)[5:-5], yds[5:-5], atol=2e-4)


def test_phase_stops_while_the_arm_lags_and_resumes_when_it_catches_up(fitted):
    dmp = fitted[0]
    dmp.reset()
    stuck = dmp.start
    for _ in range(300):
        y, _ = dmp.step(0.001, y_measured=stuck)
    held_phase = dmp.phase
    free_phase = math.exp(-canonical.ALPHA * 0.3 / dmp.tau)
    assert held_phase > free_phase * 1.5
    lead = np.linalg.norm(y - stuck)
    dmp.reset()
    for _ in range(300):
        y_free, _ = dmp.step(0.001)
    assert lead < 0.5 * np.linalg.norm(y_free - stuck)
    # Tracking it exactly is the same as not measuring at all.
    dmp.reset()
    y = dmp.start
    for _ in range(300):
        y, _ = dmp.step(0.001, y_measured=y)
    np.testing.assert_allclose(y, y_free, atol=1e-12)


def test_goal_changed_during_execution_is_reached_smoothly(fitted):
    dmp = fitted[0]
    dmp.reset()
    dt = 0.002
    for _ in range(250):
        y_before, yd_before = dmp.step(dt)
    new_goal = dmp.goal + np.array([0.05, -0.08, 0.1])
    dmp.goal = new_goal
    np.testing.assert_array_equal(dmp.goal, new_goal)
    y_after, yd_after = dmp.step(dt)
    assert np.linalg.norm(y_after - y_before) < 2 * np.linalg.norm(yd_before) * dt + 1e-4
    for _ in range(round(3 * dmp.tau / dt)):
        y, yd = dmp.step(dt)
    assert np.linalg.norm(y - new_goal) < 1e-3 and np.linalg.norm(yd) < 1e-2


def test_fit_many_learns_one_primitive_from_several_demonstrations():
    rng = np.random.default_rng(4)
    demos = []
    for duration, offset in [(1.0, [0, 0, 0]), (1.4, [0.1, -0.05, 0.02]), (0.8, [-0.03, 0.02, 0.1])]:
        t, Y = smooth_demo(n=int(900 * duration), duration=duration)
        demos.append((t, Y + np.array(offset) + rng.normal(0, 1e-5, Y.shape)))
    dmp = DMP(3)
    residual = dmp.fit_many(demos)
    assert residual.rmse.shape == (3, 3) and residual.rmse.max() < 1e-3
    assert dmp.demo_duration == pytest.approx(np.mean([t[-1] for t, _ in demos]))
    np.testing.assert_allclose(dmp.demo_start, np.mean([Y[0] for _, Y in demos], axis=0))
    assert len(dmp.rollout()[0]) == len(demos[0][0])
    for t, Y in demos:  # rollouts lie on the first demonstration's grid, stretched: compare by interpolation
        t2, Y2 = dmp.rollout(start=Y[0], goal=Y[-1], tau=t[-1])
        Yi = np.stack([np.interp(t2, t, Y[:, j]) for j in range(3)], axis=1)
        assert rmse(Y2, Yi) < 1e-3
    single = DMP(3)
    single.fit(*demos[0])
    assert rmse(dmp.rollout(start=demos[0][1][0], goal=demos[0][1][-1], tau=1.0)[1], single.rollout()[1]) < 5e-4


def test_a_segment_cut_while_moving_is_reproduced_from_its_start_velocity():
    t, Y = moving_end_demo()
    cut = slice(300, None)  # starts moving too
    t, Y = t[cut] - t[300], Y[cut]
    dmp = DMP(3)
    dmp.fit(t, Y)
    velocity = np.gradient(Y, t, axis=0)[0]
    _, at_rest = dmp.rollout()
    _, moving = dmp.rollout(start_velocity=velocity)
    assert rmse(moving, Y) < 1e-3 < rmse(at_rest, Y)
    dmp.reset(start_velocity=velocity)
    _, yd = dmp.step(1e-4)
    np.testing.assert_allclose(yd, velocity, atol=1e-2)
    with pytest.raises(ValueError, match=r"start_velocity: shape \(2,\), expected \(3,\)"):
        dmp.rollout(start_velocity=[0.0, 0.0])
