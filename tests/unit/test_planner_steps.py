"""Tasks as steps: one primitive recurring within a task with its own frame, goal, finger goal and duration at
every occurrence (seed paper, "Robot experiment": reach, pick up and put down are one primitive "even if ...
they may occur in different frames of reference"), and the alignment of every demonstration to the task's order.

Segmentation is given (the teacher's known labels), so these tests check the steps, the alignment and the plan
exactly."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.demonstrations import read_demonstration_dir
from learning.frames import goal_in_base
from learning.library import export_library, import_library, read_library, write_library
from learning.planner import plan_task
from learning.settings import LearnSettings
from learning.skills import SegmentationOutcome, align_to_order, learn_library, stored_from_files
from synthetic_tasks import (ABOVE_BOTTLE, ABOVE_CUP, ABOVE_CUP_HIGH, GRASP_IN_BOTTLE, MOVE_FINGERS, MOVE_FRAMES,
                             MOVE_LABELS, RETREAT, move_goals, move_labels, object_pose, write_move_demos)

SETTINGS = LearnSettings(chains=1, iterations=1, model="var1")   # labels given per sample: var1 takes every sample
NEW_BOTTLE = object_pose([0.50, 0.02, 0.05], 0.3)    # at least 10 cm from every demonstrated location
NEW_CUP = object_pose([0.35, 0.45, 0.05], -0.6)
OBJECTS = {"bottle": np.array(NEW_BOTTLE), "cup": np.array(NEW_CUP)}
KNOWN_IN_FRAME = [ABOVE_BOTTLE, GRASP_IN_BOTTLE, GRASP_IN_BOTTLE, ABOVE_BOTTLE, ABOVE_CUP_HIGH, ABOVE_CUP, ABOVE_CUP,
                  ABOVE_CUP_HIGH, RETREAT]


def learn(demos, edit=None):
    labels = [move_labels(d) for d in demos]
    if edit:
        labels = edit(labels)

    def known(series):
        assert [s.shape[0] for s in series] == [lab.shape[0] for lab in labels]
        return SegmentationOutcome(labels, {"given": True})
    return learn_library([stored_from_files(d) for d in demos], demos, SETTINGS, segmenter=known)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("move")
    write_move_demos(root)
    return read_demonstration_dir(root)


@pytest.fixture(scope="module")
def library(demos, tmp_path_factory):
    path = tmp_path_factory.mktemp("movelib") / "lib.sqlite"
    write_library(path, learn(demos))
    return read_library(path)


def assert_plan_reaches_every_step_goal(plan, truth):
    assert len(plan.steps) == len(truth)
    for step, (p, q, f) in zip(plan.steps, truth):
        end = int(round(step.t_end * plan.rate_hz))
        assert plan.step[end] == step.step and plan.primitive[end] == step.primitive
        # the plan's sample at the end of the step against the true goal for the new object poses
        assert np.linalg.norm(plan.pose[end, :3] - p) < 0.005, (step.step, plan.pose[end, :3], p)
        assert (Rotation.from_quat(plan.pose[end, 3:7]).inv() * q).magnitude() < 0.05, step.step
        assert abs(plan.fingers[end] - f) < 0.05, step.step


def test_align_to_order_pairs_equal_ids_in_order_with_repeats():
    order = (0, 1, 2, 3, 4, 1, 2, 3, 5)
    assert align_to_order(order, order) == list(range(9))
    # an extra segment (9) fills no step; the others keep their steps, repeats included
    assert align_to_order(order, (0, 1, 2, 3, 9, 4, 1, 2, 3, 5)) == [0, 1, 2, 3, None, 4, 5, 6, 7, 8]
    # a missing one: the second occurrence of 2 is skipped; the second 3 is still step 7, not step 3
    assert align_to_order(order, (0, 1, 2, 3, 4, 1, 3, 5)) == [0, 1, 2, 3, 4, 5, 7, 8]
    assert align_to_order(order, (7, 8)) == [None, None]
    assert align_to_order(order, ()) == []


def test_each_occurrence_of_a_primitive_gets_its_own_frame_goal_and_fingers(library):
    task = library.tasks["move bottle"]
    assert task.primitives == tuple(MOVE_LABELS) == (0, 1, 2, 3, 4, 1, 2, 3, 5)
    assert [s.frame.frame for s in task.steps] == MOVE_FRAMES
    assert all(s.frame.method == "largest-cluster" and not s.frame.tied_with for s in task.steps)
    assert all(s.stats["n_segments"] == 6 for s in task.steps)
    assert task.objects == ("bottle", "cup")
    for step, known in zip(task.steps, KNOWN_IN_FRAME):
        # the goal in the step's own frame is the known offset (end-point scatter 3 mm, six demonstrations)
        np.testing.assert_allclose(step.frame.goal_in_frame[:3], known, atol=0.004)
    # primitive 1 (descend) goes to the bottle, then to the cup; primitive 2 closes the fingers, then opens them
    descend_b, descend_c = task.steps[1], task.steps[5]
    assert descend_b.primitive == descend_c.primitive == 1
    assert (descend_b.frame.frame, descend_c.frame.frame) == ("bottle", "cup")
    close, release = task.steps[2], task.steps[6]
    assert close.primitive == release.primitive == 2
    assert close.fingers_goal > 0.98 and release.fingers_goal < 0.02
    np.testing.assert_allclose([s.fingers_goal for s in task.steps], MOVE_FINGERS, atol=0.02)
    # one DMP per primitive, fitted from every occurrence
    assert library.primitives[1].stats["n_segments"] == 12 and library.primitives[0].stats["n_segments"] == 6
    # durations per step: the carry (3 s demonstrated) is not the descend (1.5 s)
    assert 2.5 < task.steps[4].duration_s < 3.8 and 1.2 < task.steps[5].duration_s < 2.0


def test_plan_reaches_each_step_goal_for_new_object_poses(library):
    plan = plan_task(library, "move the bottle to the cup", OBJECTS)
    assert_plan_reaches_every_step_goal(plan, move_goals(NEW_BOTTLE, NEW_CUP))
    assert [s.frame for s in plan.steps] == MOVE_FRAMES
    assert list(plan.primitive[[int(round(s.t_end * 100)) for s in plan.steps]]) == MOVE_LABELS
    # fingers: closing during step 2, opening during step 6 (the same primitive)
    f2, f6 = plan.fingers[plan.step == 2], plan.fingers[plan.step == 6]
    assert f2[0] < 0.05 < 0.95 < f2[-1] and f6[0] > 0.95 > 0.05 > f6[-1]
    np.testing.assert_array_equal(np.diff(plan.step) >= 0, True)
    summary = plan.to_json_dict()
    assert [g["step"] for g in summary["goals"]] == list(range(9))
    assert [g["frame"] for g in summary["goals"]] == MOVE_FRAMES == summary["frames"]
    assert summary["primitives"] == MOVE_LABELS


def test_steps_survive_the_library_file_and_export_import(library, tmp_path):
    before = plan_task(library, "move bottle", OBJECTS)
    write_library(tmp_path / "a.sqlite", library)
    again = read_library(tmp_path / "a.sqlite")
    copy = import_library(export_library(again, tmp_path / "export"))
    for content in (again, copy):
        task = content.tasks["move bottle"]
        assert [s.frame.frame for s in task.steps] == MOVE_FRAMES
        after = plan_task(content, "move bottle", OBJECTS)
        np.testing.assert_array_equal(after.pose, before.pose)
        np.testing.assert_array_equal(after.fingers, before.fingers)


def test_a_demonstration_with_an_extra_and_one_with_a_missing_segment_still_fill_their_steps(demos):
    def edit(labels):
        labels = [lab.copy() for lab in labels]
        # demonstration 0: the first half of the carry becomes a primitive of its own (an extra segment)
        carry = np.flatnonzero(labels[0] == 4)
        labels[0][carry[: carry.size // 2]] = 9
        # demonstration 3: the release (second occurrence of primitive 2) merges into the lift after it
        twos = np.flatnonzero(labels[3] == 2)
        second = twos[np.flatnonzero(np.diff(twos) > 1)[0] + 1:]
        labels[3][second] = 3
        return labels
    content = learn(demos, edit)
    task = content.tasks["move bottle"]
    extra_id = max(content.primitives)
    assert task.primitives == (0, 1, 2, 3, 4, 1, 2, 3, 5) and extra_id not in task.primitives
    alignment = {a["demonstration"]: a for a in task.info["alignment"]}
    first, fourth = alignment[demos[0].name], alignment[demos[3].name]
    assert first["steps"] == [0, 1, 2, 3, None, 4, 5, 6, 7, 8] and first["unmatched_segments"] == [4]
    assert fourth["steps"] == [0, 1, 2, 3, 4, 5, 7, 8] and fourth["missing_steps"] == [6]
    assert [s.stats["n_segments"] for s in task.steps] == [6, 6, 6, 6, 6, 6, 5, 6, 6]
    assert demos[3].name not in task.steps[6].stats["demonstrations"]
    assert demos[0].name in task.steps[4].stats["demonstrations"]
    assert [s.frame.frame for s in task.steps] == MOVE_FRAMES
    np.testing.assert_allclose([s.fingers_goal for s in task.steps], MOVE_FINGERS, atol=0.02)
    plan = plan_task(content, "move bottle", OBJECTS)
    assert_plan_reaches_every_step_goal(plan, move_goals(NEW_BOTTLE, NEW_CUP))


def test_a_step_never_loosens_a_closed_hand():
    """A primitive learned from closing moves, replayed from closed to closed, keeps the hand closed (a DMP alone
    would replay the closing shape as a dip and drop what the hand holds); from open to closed it closes
    monotonically within [start, goal]."""
    from learning.dmp import CartesianDMP
    from learning.planner import roll_out

    t = np.linspace(0.0, 2.0, 201)
    s = 10 * (t / 2) ** 3 - 15 * (t / 2) ** 4 + 6 * (t / 2) ** 5
    pose = np.tile([0.3, -0.2, 0.25, 0.0, 0.0, 0.0, 1.0], (t.size, 1))
    pose[:, 2] += 0.05 * s
    dmp = CartesianDMP(n_basis=30, n_extra=1)
    dmp.fit(t, np.column_stack([pose, 0.9 * np.sin(np.pi * s) + s]))     # overshoots the closed value mid-way
    closed = np.array([0.3, -0.2, 0.25, 0.0, 0.0, 0.0, 1.0, 1.0])
    goal = closed.copy()
    goal[2] += 0.05
    held = roll_out(dmp, closed, goal, 2.0, 0.01)
    assert np.all(held[:, 7] == 1.0)
    opening = closed.copy()
    opening[7] = 0.0
    closing = roll_out(dmp, opening, goal, 2.0, 0.01)
    assert closing[0, 7] == 0.0 and closing[-1, 7] == pytest.approx(1.0, abs=0.02)
    assert closing[:, 7].min() >= 0.0 and closing[:, 7].max() <= 1.0
    unclamped = dmp.rollout(start=closed, goal=goal, tau=2.0, dt=0.01)[1][:, 7]
    assert np.abs(unclamped - 1.0).max() > 0.05             # what the clamp prevents is really there


def test_align_to_order_gives_a_recurring_primitive_to_the_step_at_the_same_point_of_the_task():
    """A rest (primitive 0) recurs; the demonstration made other moves (7, 8) than the order's (5, 6). By ids alone
    its last rest may fill step 4 or step 6 (both leave four segments matched); in relative time it is at the end,
    where step 6 is. A pair more than a quarter of a demonstration apart never forms."""
    order, order_times = (0, 4, 0, 5, 0, 6, 0), (0.0, 0.2, 0.35, 0.5, 0.65, 0.8, 0.95)
    sequence, times = (0, 4, 7, 0, 8, 0), (0.0, 0.2, 0.3, 0.5, 0.7, 0.95)
    assert align_to_order(order, sequence) == [0, 1, None, 2, None, 4]
    assert align_to_order(order, sequence, order_times, times) == [0, 1, None, 2, None, 6]
    assert align_to_order((0, 1), (1, 0), (0.0, 1.0), (0.0, 1.0)) == [None, None]


def split_the_carry(labels):
    """The carry (move 4, from above the bottle to above the cup) as two segments, cut half-way through it."""
    out = []
    for lab in labels:
        lab = lab.copy()
        rows = np.flatnonzero(lab == 4)
        lab[rows[rows.size // 2]:rows[-1] + 1] = 6
        out.append(lab)
    return out


def test_a_step_that_ends_mid_move_has_its_goal_placed_along_that_move(demos, tmp_path):
    content = learn(demos, split_the_carry)
    task = content.tasks["move bottle"]
    assert task.primitives == (0, 1, 2, 3, 4, 6, 1, 2, 3, 5)
    half = task.steps[4]
    along = half.frame.along
    assert along is not None and (along.from_step, along.to_step) == (3, 5) and half.stats["ends"] == "mid-move"
    assert 0.4 < along.fraction < 0.6 and np.linalg.norm(along.offset_m) < 0.01
    assert all(s.frame.along is None for k, s in enumerate(task.steps) if k != 4)   # the others end at rest
    # For new object poses the goal lies half-way between above the new bottle and above the new cup, where the
    # teacher's carry would pass; neither object's frame puts it there.
    plan = plan_task(content, "move bottle", OBJECTS)
    goals = move_goals(NEW_BOTTLE, NEW_CUP)
    start, end = goals[3][0], goals[4][0]
    truth = start + along.fraction * (end - start)
    assert np.linalg.norm(plan.steps[4].goal[:3] - truth) < 0.01
    by_frame = goal_in_base(replace(half.frame, along=None), OBJECTS)[:3]
    assert np.linalg.norm(by_frame - truth) > 0.05
    # the hand turned half-way from the new lift's orientation towards the new drop's, as the demonstrations did
    a = goals[3][1] * Rotation.from_rotvec(along.turn_from_start)
    b = goals[4][1] * Rotation.from_rotvec(along.turn_to_end)
    turned = a * Rotation.from_rotvec(along.fraction * (a.inv() * b).as_rotvec())
    assert_plan_reaches_every_step_goal(plan, [*goals[:4], (truth, turned, 1.0), *goals[4:]])
    # and it survives the library file
    write_library(tmp_path / "lib.sqlite", content)
    stored = read_library(tmp_path / "lib.sqlite").tasks["move bottle"].steps[4].frame.along
    assert stored.to_json_dict() == along.to_json_dict()


def test_a_step_whose_hand_does_not_move_holds_it_where_the_step_before_left_it(library):
    task = library.tasks["move bottle"]
    # the finger moves (close, release) keep the hand still; every other move goes somewhere
    assert [s.frame.holds for s in task.steps] == [f != g for f, g in zip(MOVE_FINGERS, [0.0, *MOVE_FINGERS])]
    plan = plan_task(library, "move bottle", OBJECTS)
    for k in (2, 6):
        rows = plan.step == k
        np.testing.assert_array_equal(plan.pose[rows], np.tile(plan.pose[np.flatnonzero(rows)[0] - 1], (rows.sum(), 1)))
        assert np.ptp(plan.fingers[rows]) > 0.9


def test_finger_commands_squeeze_a_grasp_and_never_loosen_it_on_the_recorded_jitter():
    """Recorded goals of a grasp on a bottle: open, closed on it at 0.27, 0.28 while lifting, 0.27 carrying, open.
    The grasp closes as demonstrated, and the steps after it command GRIP_SQUEEZE past the highest goal since (so
    the fingers press, and 0.28 to 0.27 never opens the hand); the release opens it."""
    from learning.planner import GRIP_SQUEEZE, finger_commands

    squeezed = finger_commands(0.0, [0.0, 0.27, 0.28, 0.27, 0.0], 0.0)
    assert squeezed == pytest.approx([0.0, 0.27, 0.28 + GRIP_SQUEEZE, 0.28 + GRIP_SQUEEZE, 0.0])
    assert finger_commands(0.0, [0.03, 0.01, 0.5, 0.5], 0.0) == pytest.approx([0.03, 0.01, 0.5, 0.5 + GRIP_SQUEEZE])
    assert finger_commands(0.0, [0.99, 1.0], 0.0) == [0.99, 1.0]                  # never past closed
    assert finger_commands(1.0, [0.6, 0.62, 0.0], 1.0) == [0.6, 0.62, 0.0]     # opening goes to the goal


def test_a_grasp_presses_with_the_hand_still_before_the_next_step_moves(library):
    """Fingers that stopped on an object at 0.6: the closing step closes them to 0.6, then the hand stays for
    GRIP_PRESS_S while they go GRIP_SQUEEZE further, and the lift starts with the hand pressing."""
    from learning.planner import GRIP_PRESS_S, GRIP_SQUEEZE

    task = library.tasks["move bottle"]
    stopped = replace(task, steps=tuple(replace(s, fingers_goal=0.6 * s.fingers_goal) for s in task.steps))
    content = replace(library, tasks={**library.tasks, "move bottle": stopped})
    plan = plan_task(content, "move bottle", OBJECTS)
    closing = np.flatnonzero(plan.step == 2)
    n = int(round(GRIP_PRESS_S * plan.rate_hz))
    press, before = closing[-n:], closing[-n - 1]
    np.testing.assert_array_equal(plan.pose[press], np.tile(plan.pose[before], (n, 1)))
    assert plan.fingers[before] == pytest.approx(0.6, abs=0.01)
    assert plan.fingers[press[-1]] == pytest.approx(0.6 + GRIP_SQUEEZE) and np.all(np.diff(plan.fingers[press]) > 0)
    assert np.all(plan.fingers[plan.step == 3] == pytest.approx(0.6 + GRIP_SQUEEZE))


def test_the_plan_figure_draws_the_executed_path_and_a_reference(library, demos, tmp_path):
    from learning.plan_plot import plot_plan

    plan = plan_task(library, "move the bottle to the cup", OBJECTS)
    executed = np.column_stack([plan.t, plan.pose[:, :3] + 0.01, plan.pose[:, 3:7], plan.fingers])
    path = plot_plan(tmp_path / "replay.png", plan, demos, OBJECTS, executed=executed, reference=demos[0])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
