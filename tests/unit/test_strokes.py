"""Strokes (learning.strokes) and the `strokes` model: moves and holds cut from demonstrations, described by what
they do wherever they happen, segmented by the BP-HMM over strokes (AR order 0: Gaussian emissions)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.demonstrations import Demonstration, moving_samples
from learning.segmentation import SegmentationSettings, segment
from learning.settings import LearnSettings
from learning.skills import bparhmm_segmenter, segment_strokes
from learning.strokes import (StrokeRule, Stroke, hand_speed, sample_labels, stroke_descriptors, stroke_labels,
                              strokes_of)

RATE = 10.0
DOWN = Rotation.from_euler("x", np.pi)


def _min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def demo(legs, start=(0.3, -0.2, 0.4), rate=RATE, noise=0.0, seed=0, name="d") -> Demonstration:
    """legs: (travel xyz (m), turn about z (rad), fingers to, seconds, rest after (s)), each a minimum-jerk leg."""
    rng = np.random.default_rng(seed)
    p = np.array(start, dtype=float)
    yaw, f = 0.0, 0.0
    P, Y, Fg = [p.copy()], [yaw], [f]
    for travel, turn, fingers, seconds, rest in [((0, 0, 0), 0.0, 0.0, 0.0, 0.8)] + list(legs):
        n = int(round(seconds * rate))
        p0, y0, f0 = p.copy(), yaw, f
        for k in range(1, n + 1):
            s = _min_jerk(k / n)
            P.append(p0 + s * np.asarray(travel, float))
            Y.append(y0 + s * turn)
            Fg.append(f0 + s * (fingers - f0))
        p, yaw, f = p0 + np.asarray(travel, float), y0 + turn, fingers
        for _ in range(int(round(rest * rate))):
            P.append(p.copy())
            Y.append(yaw)
            Fg.append(f)
    P = np.array(P) + noise * rng.standard_normal((len(P), 3))
    q = (Rotation.from_euler("z", np.array(Y)[:, None]) * DOWN).as_quat()
    return Demonstration(name, np.arange(len(P)) / rate, np.column_stack([P, q]), np.array(Fg), "task")


REACH = ((0.2, 0.1, -0.15), 0.5, 0.0, 2.0, 0.3)
CLOSE = ((0, 0, 0), 0.0, 1.0, 0.8, 0.3)
LIFT = ((0, 0, 0.08), 0.0, 1.0, 1.0, 0.3)
CARRY = ((-0.1, 0.35, 0.0), 0.0, 1.0, 2.5, 0.3)


def test_strokes_tile_the_demonstration_and_a_short_pause_belongs_to_the_move_before():
    d = demo([REACH, CLOSE, LIFT, CARRY])
    strokes = strokes_of(d, StrokeRule(), RATE)
    assert [s.hold for s in strokes] == [False] * 4
    assert strokes[0].start == 0 and strokes[-1].end == d.n_samples
    assert all(a.end == b.start for a, b in zip(strokes, strokes[1:]))
    # the 0.3 s pause after a move is that move's end: the next stroke starts where the hand starts again
    speed = hand_speed(d, StrokeRule())
    assert speed[strokes[1].start] < 0.01 and speed[strokes[2].start - 1] < 0.01


def test_a_rest_of_at_least_hold_s_between_two_moves_is_a_hold_but_not_at_either_end():
    lift_then_rest = ((0, 0, 0.08), 0.0, 0.0, 1.0, 1.5)
    d = demo([REACH, lift_then_rest, CARRY[:4] + (2.0,)])
    strokes = strokes_of(d, StrokeRule(hold_s=1.0), RATE)
    assert [s.hold for s in strokes] == [False, False, True, False]     # the rest at the end is the carry's
    assert [s.hold for s in strokes_of(d, StrokeRule(hold_s=2.0), RATE)] == [False, False, False]
    assert not stroke_descriptors(d, strokes, StrokeRule())[2].any()   # a hold does nothing


def test_a_run_that_gets_nowhere_is_part_of_the_rest_and_a_still_demonstration_is_one_hold():
    d = demo([REACH, LIFT], noise=0.0)
    pose = d.pose.copy()
    pose[30, 0] += 0.004          # a 4 mm twitch during the rest after the reach
    blip = Demonstration("b", d.t, pose, d.fingers, "task")
    assert len(strokes_of(blip, StrokeRule(), RATE)) == len(strokes_of(d, StrokeRule(), RATE)) == 2
    still = Demonstration("s", d.t, np.repeat(d.pose[:1], d.n_samples, axis=0), np.zeros(d.n_samples), "task")
    assert strokes_of(still, StrokeRule(), RATE) == [Stroke(0, d.n_samples, True)]


def test_a_move_that_slows_almost_to_rest_between_two_speed_peaks_is_two_moves():
    """A lift straight into a carry, the hand never quite still between them (under 1 cm/s is still)."""
    t = np.arange(0.0, 5.0, 1.0 / RATE)
    lift = _min_jerk(np.clip((t - 0.5) / 1.0, 0, 1))[:, None] * [0.0, 0.0, 0.08]
    carry = _min_jerk(np.clip((t - 1.33) / 2.5, 0, 1))[:, None] * [0.3, 0.2, 0.0]   # starts before the lift ends
    q = np.tile(DOWN.as_quat(), (t.size, 1))
    d = Demonstration("dip", t, np.column_stack([0.3 + lift + carry, q]), np.zeros(t.size), "task")
    rule = StrokeRule()
    speed = hand_speed(d, rule)
    strokes = strokes_of(d, rule, RATE)
    assert len(strokes) == 2
    assert moving_samples(d, rule.still)[8:35].all()    # never still between them
    assert speed[strokes[1].start] < 0.1 * speed.max()
    assert len(strokes_of(d, StrokeRule(dip_fraction=1e-9, corner_fraction=1e-9), RATE)) == 1


def test_the_same_move_anywhere_in_either_direction_has_the_same_description():
    rule = StrokeRule()
    lift, carry = ((0, 0, 0.08), 0.0, 0.0, 1.0, 0.3), ((-0.1, 0.35, 0.0), 0.0, 0.0, 2.5, 0.3)
    here = stroke_descriptors(d := demo([REACH, lift, carry]), strokes_of(d, rule, RATE), rule)
    there = demo([REACH, lift, carry], start=(0.1, 0.3, 0.5))
    np.testing.assert_allclose(stroke_descriptors(there, strokes_of(there, rule, RATE), rule), here, atol=1e-12)
    down = ((0, 0, -0.08), 0.0, 0.0, 1.0, 0.3)
    back = ((0.1, -0.35, 0.0), 0.0, 0.0, 2.5, 0.3)
    e = demo([REACH, down, back])
    desc = stroke_descriptors(e, strokes_of(e, rule, RATE), rule)
    np.testing.assert_allclose(desc[1:], here[1:], atol=1e-12)   # a put-down is a lift, the way back a carry
    # the first centimetre gets nowhere: 7 cm of travel at the 2 cm scale
    assert desc[1, 2] == pytest.approx(0.07 / 0.09, rel=3e-3) and desc[1, [0, 1, 3, 4, 5, 6]].max() < 0.01
    assert here[0, 5] > 0.5 and here[0, 3:5].max() < 1e-9           # the reach turns about z


def test_labels_go_between_strokes_and_samples():
    strokes = [Stroke(0, 3, False), Stroke(3, 5, True), Stroke(5, 9, False)]
    lab = sample_labels(np.array([4, 0, 4]), strokes, 9)
    assert lab.tolist() == [4, 4, 4, 0, 0, 4, 4, 4, 4]
    assert stroke_labels(lab, strokes).tolist() == [4, 0, 4]
    with pytest.raises(ValueError, match="2 labels for 3 strokes"):
        sample_labels(np.array([1, 2]), strokes, 9)


def test_rule_values_must_be_positive():
    with pytest.raises(ValueError, match="hold_s must be a positive number"):
        StrokeRule(hold_s=0.0)


def _task_demos(seed: int, n: int) -> list[Demonstration]:
    """`n` demonstrations of reach, close, lift, carry (with a hold), put down, open, each from another place, at
    another speed, a little different in size."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        k = rng.uniform(0.85, 1.15)
        legs = [((0.2 * k, 0.1, -0.15), 0.5, 0.0, 2.0 * k, 0.4), ((0, 0, 0), 0.0, 1.0, 0.8, 0.4),
                ((0, 0, 0.08 * k), 0.0, 1.0, 1.0, 0.4), ((-0.1, 0.35 * k, 0.0), 0.0, 1.0, 2.5 * k, 1.8),
                ((0.1, -0.35 * k, 0.0), 0.0, 1.0, 2.5, 0.4), ((0, 0, -0.08 * k), 0.0, 1.0, 1.0, 0.4),
                ((0, 0, 0), 0.0, 0.0, 0.8, 0.5)]
        start = (rng.uniform(0.0, 0.4), rng.uniform(-0.4, 0.0), rng.uniform(0.3, 0.5))
        out.append(demo(legs, start=start, noise=2e-4, seed=seed * 100 + i, name=f"d{i}"))
    return out


def test_the_strokes_model_gives_a_repeated_move_one_behaviour_wherever_it_happens():
    """Six demonstrations from six places: every one gets the same sequence of behaviours, the lift and the
    put-down one behaviour, the fingers' closing and opening one, the way to the hold and back one, and the reach,
    the fingers, the vertical moves, the carries and the hold five different ones."""
    demos = _task_demos(3, 6)
    settings = LearnSettings(model="strokes", chains=2, iterations=300, seed=0, workers=2)
    out = segment_strokes(demos, settings, StrokeRule(), bparhmm_segmenter(settings))
    rule = StrokeRule()
    sequences = [tuple(stroke_labels(lab, strokes_of(d, rule, RATE))) for lab, d in zip(out.labels, demos)]
    assert len(set(sequences)) == 1, sequences
    r, f, v, c, h, c2, v2, f2 = sequences[0]
    assert (v, f, c) == (v2, f2, c2) and len({r, f, v, c, h}) == 5
    assert out.summary["preprocessing"]["strokes"]["holds"] == 6


def test_a_constant_descriptor_column_is_dropped_and_changes_no_label():
    """Turning about x and y never happens in these demonstrations: those columns are constant, dropped before
    scaling; adding another constant column to every series leaves the labels identical."""
    rule = StrokeRule()
    series = [stroke_descriptors(d, strokes_of(d, rule, RATE), rule) for d in _task_demos(4, 4)]
    settings = SegmentationSettings(ar_order=0, intercept=True, sticky_kappa=0.0, sample_sticky_kappa=False,
                                    chains=1, iterations=60, seed=2, workers=1)
    a = segment(series, settings)
    b = segment([np.column_stack([y, np.full(len(y), 0.7)]) for y in series], settings)
    assert {3, 4}.issubset(set(a.preprocessing["dropped_channels"]))
    assert [x.tolist() for x in a.labels] == [x.tolist() for x in b.labels]


def test_a_mixture_needs_its_intercept_and_a_single_stroke_series_is_segmented():
    with pytest.raises(ValueError, match="ar_order 0 needs the intercept"):
        SegmentationSettings(ar_order=0)
    rng = np.random.default_rng(0)
    series = [rng.normal(size=(1, 2)), rng.normal(size=(4, 2)) + 3.0]
    r = segment(series, SegmentationSettings(ar_order=0, intercept=True, chains=1, iterations=20, seed=0,
                                             workers=1))
    assert [len(x) for x in r.labels] == [1, 4]


def test_the_strokes_model_refuses_channels_it_does_not_read():
    settings = LearnSettings(model="strokes", channels=("position", "velocity"))
    with pytest.raises(ValueError, match="strokes model describes the hand's pose and fingers itself"):
        segment_strokes(_task_demos(1, 2), settings, StrokeRule(), bparhmm_segmenter(settings))


def _trapezoid(t, start, duration, ramp=0.25):
    """Progress 0..1 of a move from rest to rest with smooth ramps of `ramp` s and a steady middle (as ruckig's)."""
    u = np.clip(t - start, 0.0, duration)
    speed = lambda x: 0.5 - 0.5 * np.cos(np.pi * np.minimum(1.0, np.minimum(x, duration - x) / ramp))  # noqa: E731
    grid = np.linspace(0.0, duration, 2001)
    progress = np.concatenate([[0.0], np.cumsum((speed(grid)[1:] + speed(grid)[:-1]) / 2)])
    return np.interp(u, grid, progress / progress[-1])


def test_a_move_that_stops_for_an_instant_and_goes_on_another_way_is_two_moves():
    """A carry at about 6 cm/s, then the slow descent onto the table (2 cm/s) starting as the carry's last 0.15 s
    runs (as the arm's tracking blends a stop): at 10 Hz the hand is never still and dips to about 60% of the
    descent's speed only; but it turns."""
    t = np.arange(0.0, 12.0, 1.0 / RATE)
    carry = _trapezoid(t, 0.5, 4.05)[:, None] * [0.2, 0.1, 0.0]
    descent = _trapezoid(t, 4.4, 3.0)[:, None] * [0.0, 0.0, -0.06]
    q = np.tile(DOWN.as_quat(), (t.size, 1))
    d = Demonstration("corner", t, np.column_stack([0.3 + carry + descent, q]), np.zeros(t.size), "task")
    rule = StrokeRule()
    assert moving_samples(d, rule.still)[8:74].all()               # never still between them
    speed = hand_speed(d, rule)
    assert speed[46] > rule.dip_fraction * speed[50:70].max()      # no dip as the dip rule sees one
    strokes = strokes_of(d, rule, RATE)
    assert [s.hold for s in strokes] == [False, False] and abs(strokes[1].start - 46) <= 1
    assert len(strokes_of(d, StrokeRule(corner_fraction=1e-9), RATE)) == 1    # the dip rule alone: one move
    # the same slow-down with the way on along the carry stays one move
    on = _trapezoid(t, 4.4, 3.0)[:, None] * [0.04, 0.02, 0.0]
    d2 = Demonstration("on", t, np.column_stack([0.3 + carry + on, q]), np.zeros(t.size), "task")
    assert len(strokes_of(d2, rule, RATE)) == 1


def test_a_sensors_noise_while_the_fingers_move_makes_no_corner():
    """The hand still at a grasp (0.5 mm of noise per axis, its path turning every way) while the fingers close and
    open: no corner, where ways in and out of 1 mm would find one or two."""
    d = demo([CLOSE, ((0, 0, 0), 0.0, 0.0, 1.2, 0.3), CLOSE], noise=5e-4, seed=4)
    assert strokes_of(d, StrokeRule(), RATE) == strokes_of(d, StrokeRule(corner_fraction=1e-9), RATE)
    assert len(strokes_of(d, StrokeRule(corner_min_m=0.001), RATE)) > len(strokes_of(d, StrokeRule(), RATE))


def test_a_descent_that_runs_on_into_the_fingers_closing_is_two_strokes():
    """The hand arrives at the bottle and the fingers start closing at once, with no rest between: the stroke
    changes where what moves changes, at the first sample the fingers move; the hand's settling while they close
    (noise of 0.02 mm) neither cuts the closing nor counts as travel."""
    descent = ((0.0, 0.0, -0.06), 0.0, 0.0, 1.5, 0.0)
    d = demo([REACH, descent, CLOSE, LIFT], noise=2e-5, seed=1)
    rule = StrokeRule()
    strokes = strokes_of(d, rule, RATE)
    assert [s.hold for s in strokes] == [False] * 4
    close_start = int(round((0.8 + 2.0 + 0.3 + 1.5) * RATE)) + 1     # the first sample of the closing leg
    assert close_start - 1 <= strokes[2].start <= close_start        # (a move's window looks a sample ahead)
    desc = stroke_descriptors(d, strokes, rule)
    assert desc[2, :6].max() == 0.0 and desc[2, 6] > 0.9             # the closing: the fingers alone
    assert desc[1, 6] == 0.0 and desc[1, 2] > 0.6                      # the descent: the hand alone
    # a closing while the hand rests, after a pause, is the same stroke
    paused = demo([REACH, descent[:4] + (0.3,), CLOSE, LIFT], noise=2e-5, seed=1)
    again = stroke_descriptors(paused, strokes_of(paused, rule, RATE), rule)
    np.testing.assert_allclose(again, desc, atol=0.02)


def test_a_few_millimetres_of_travel_are_no_travel():
    """What does not get somewhere (under min_span_m, min_turn_rad, min_fingers) is taken off each magnitude:
    a 4 mm settling as the fingers open adds no travel, an 11 mm move a little."""
    rule = StrokeRule()
    for travel, expected in ((0.004, 0.0), (0.011, 0.001 / 0.021)):
        d = demo([((0.0, 0.0, -travel), 0.0, 1.0, 0.8, 0.5)])
        desc = stroke_descriptors(d, strokes_of(d, rule, RATE), rule)
        assert desc[-1, 2] == pytest.approx(expected, abs=1e-9)
        assert desc[-1, 6] == pytest.approx(0.95 / 1.0, rel=1e-9)
