"""Learning a library from demonstrations with known structure, and replay planning for new object poses.

Segmentation is given here (the known labels of the synthetic motion) so that these tests check frames, DMPs and
planning exactly; tests/integration/test_learn_plan_cli.py runs the whole chain with the real BP-AR-HMM."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.demonstrations import read_demonstration, read_demonstration_dir
from learning.library import read_library, write_library
from learning.planner import PLAN_COLUMNS, PlanningError, plan_task, write_plan_csv
from learning.settings import LearnSettings
from learning.skills import SegmentationOutcome, learn_library, merge_demonstrations, stored_from_files
from synthetic_tasks import EXPECTED_FRAMES, goals, object_pose, true_labels, write_demos

SETTINGS = LearnSettings(chains=1, iterations=1, model="var1")   # labels given per sample: var1 takes every sample
NEW_BOTTLE = object_pose([0.50, 0.02, 0.05], 0.3)    # at least 10 cm from every demonstrated location
NEW_CUP = object_pose([0.35, 0.45, 0.05], -0.6)


def known_segmenter(demos, relabel=None):
    labels = [true_labels(d) for d in demos]
    if relabel:
        labels = [np.array([relabel[v] for v in lab]) for lab in labels]

    def run(series):
        assert [s.shape[0] for s in series] == [lab.shape[0] for lab in labels]
        return SegmentationOutcome(labels, {"n_primitives": 5, "given": True})
    return run


def learn_dir(directory, previous=None, relabel=None):
    demos = read_demonstration_dir(directory)
    stored, kept, _, _ = merge_demonstrations(previous.demonstrations if previous else [],
                                              [(d, stored_from_files(d)) for d in demos])
    from learning.skills import parse_stored
    all_demos = parse_stored(stored)
    return learn_library(stored, all_demos, SETTINGS, previous, segmenter=known_segmenter(all_demos, relabel))


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("planner")
    write_demos(root / "demos", cup_moves=True)
    content = learn_dir(root / "demos")
    write_library(root / "lib.sqlite", content)
    return root, read_library(root / "lib.sqlite")


def test_learned_library_has_the_known_structure(library):
    _, content = library
    task = content.tasks["place bottle"]
    assert task.primitives == (0, 1, 2, 3, 4)
    assert [content.primitives[p].frame.frame for p in task.primitives] == EXPECTED_FRAMES
    # each step (here each primitive occurs once) has the same frame, and its own finger goal and duration
    assert [s.frame.frame for s in task.steps] == EXPECTED_FRAMES
    assert all(s.stats["n_segments"] == 6 for s in task.steps)
    np.testing.assert_allclose([s.fingers_goal for s in task.steps], [0, 1, 1, 0, 0], atol=0.02)
    assert [a["unmatched_segments"] + a["missing_steps"] for a in task.info["alignment"]] == [[]] * 6
    assert task.objects == ("bottle", "cup") and task.phrases == ("place", "put the bottle by the cup")
    assert all(content.primitives[p].stats["n_segments"] == 6 for p in task.primitives)
    assert content.primitives[0].stats["fit_rmse"]["x"] < 0.02   # one weight set for six amplitudes (Pastor 2009)
    assert len(content.demonstrations) == 6 and len(content.segments) == 30


def test_plan_for_new_object_poses_reaches_every_goal_within_5_mm(library, tmp_path):
    root, content = library
    plan = plan_task(content, "Put the bottle by the cup", {"bottle": np.array(NEW_BOTTLE), "cup": np.array(NEW_CUP)})
    truth = goals(NEW_BOTTLE, NEW_CUP)
    assert [s.primitive for s in plan.steps] == [0, 1, 2, 3, 4]
    for step, (p, q, f) in zip(plan.steps, truth):
        end = np.flatnonzero(plan.primitive == step.primitive)[-1]
        # the plan's sample at the end of the step against the true goal for the new poses
        assert np.linalg.norm(plan.pose[end, :3] - p) < 0.005, step
        assert (Rotation.from_quat(plan.pose[end, 3:7]).inv() * q).magnitude() < 0.05
        assert abs(plan.fingers[end] - f) < 0.05
    np.testing.assert_allclose(np.diff(plan.t), 0.01, atol=1e-12)
    # chained without jumps: never faster than the demonstrations were, at rest where one primitive hands over
    speed = np.linalg.norm(np.diff(plan.pose[:, :3], axis=0), axis=1) / 0.01
    demo_speed = max(np.max(np.linalg.norm(np.diff(d.pose[:, :3], axis=0), axis=1) / np.diff(d.t))
                     for d in read_demonstration_dir(root / "demos"))
    assert speed.max() < 1.1 * demo_speed
    for step in plan.steps[1:]:
        i = int(round(step.t_start * 100))
        assert speed[i - 1] < 0.05 and speed[i] < 0.05
    # the retreat primitive is in the robot frame: its goal is the demonstrated one, whatever the objects
    assert plan.steps[4].frame == "robot"
    np.testing.assert_allclose(plan.steps[4].goal[:3], truth[4][0], atol=0.004)
    out = write_plan_csv(plan, tmp_path / "plan.csv")
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(PLAN_COLUMNS) and len(lines) == plan.t.shape[0] + 1
    summary = plan.to_json_dict()
    assert summary["primitives"] == [0, 1, 2, 3, 4] and summary["duration_s"] > 5


def test_plan_start_defaults_to_the_demonstrated_start_and_can_be_given(library):
    _, content = library
    objects = {"bottle": np.array(NEW_BOTTLE), "cup": np.array(NEW_CUP)}
    plan = plan_task(content, "place", objects)
    np.testing.assert_allclose(plan.pose[0, :3], [0.25, -0.30, 0.45], atol=1e-9)
    start = [0.2, -0.25, 0.5] + list(Rotation.from_euler("xyz", [np.pi, 0, 0.2]).as_quat())
    plan = plan_task(content, "place", objects, start=start)
    np.testing.assert_allclose(plan.pose[0, :3], start[:3], atol=1e-12)
    end = np.flatnonzero(plan.primitive == 0)[-1]
    assert np.linalg.norm(plan.pose[end, :3] - goals(NEW_BOTTLE, NEW_CUP)[0][0]) < 0.005


class SphereArm:
    """A reach sphere: the simplest ArmModel (the controller passes one built on the JACO's IK)."""

    def __init__(self, radius):
        self.radius = radius

    def reachable(self, pose):
        return float(np.linalg.norm(pose[:3])) <= self.radius


def test_planning_errors_are_clear(library):
    _, content = library
    objects = {"bottle": np.array(NEW_BOTTLE), "cup": np.array(NEW_CUP)}
    with pytest.raises(PlanningError, match="unknown task 'fly'.*'place bottle'"):
        plan_task(content, "fly", objects)
    with pytest.raises(PlanningError, match="needs the pose of object.*cup.*given: bottle"):
        plan_task(content, "place", {"bottle": objects["bottle"]})
    far = dict(objects, bottle=np.array(object_pose([1.5, 0.0, 0.05], 0.0)))
    with pytest.raises(PlanningError, match="goal of primitive 0 .*bottle.*out of the arm's reach"):
        plan_task(content, "place", far, arm=SphereArm(0.9))
    plan = plan_task(content, "place", objects, arm=SphereArm(0.9))
    assert plan.steps
    with pytest.raises(PlanningError, match="start quaternion"):
        plan_task(content, "place", objects, start=[0, 0, 0.5, 0, 0, 0, 2])


class ArmWithAHole(SphereArm):
    """Reaches everything within its sphere except a ball around `hole`."""

    def __init__(self, radius, hole, hole_radius):
        super().__init__(radius)
        self.hole, self.hole_radius = np.asarray(hole), hole_radius

    def reachable(self, pose):
        return super().reachable(pose) and float(np.linalg.norm(pose[:3] - self.hole)) > self.hole_radius


def test_the_path_of_a_joint_step_is_not_checked_by_its_poses_and_a_cartesian_one_is(library):
    from dataclasses import replace

    _, content = library
    objects = {"bottle": np.array(NEW_BOTTLE), "cup": np.array(NEW_CUP)}
    plan = plan_task(content, "place", objects)
    rows = np.flatnonzero(plan.step == 0)
    checked = rows[len(rows) // 2] // 10 * 10       # a pose half way along step 0 that the 0.1 s check looks at
    assert plan.step[checked] == 0
    arm = ArmWithAHole(0.9, plan.pose[checked, :3], 0.005)
    with pytest.raises(PlanningError, match="leaves the arm's reach .*step 0"):
        plan_task(content, "place", objects, arm=arm)
    task = content.tasks["place bottle"]
    joint_first = replace(task, steps=(replace(task.steps[0], path="joint"), *task.steps[1:]))
    planned = plan_task(replace(content, tasks={**content.tasks, "place bottle": joint_first}), "place", objects,
                        arm=arm)
    assert planned.steps[0].path == "joint" and {s.path for s in planned.steps[1:]} == {"cartesian"}
    assert planned.to_json_dict()["goals"][0]["path"] == "joint"      # as `wmra plan --json` gives it


def test_relearning_with_added_demonstrations_keeps_primitive_ids(library, tmp_path):
    root, first = library
    # the segmenter of the second run numbers the same primitives differently (ids 0..4 permuted)
    perm = {0: 3, 1: 0, 2: 4, 3: 1, 4: 2}
    more = tmp_path / "more"
    write_demos(more, per_location=1, seed=7)
    for p in sorted((root / "demos").glob("*.csv")):
        (more / f"old_{p.name}").write_text(p.read_text())
        (more / f"old_{p.stem}.json").write_text(p.with_suffix(".json").read_text())
    second = learn_dir(more, previous=first, relabel=perm)
    assert len(second.demonstrations) == 6 + 3        # identical files are stored once
    assert second.tasks["place bottle"].primitives == (0, 1, 2, 3, 4)
    assert second.last_run["ids"]["retired"] == [] and second.last_run["ids"]["new"] == []
    assert [second.primitives[p].frame.frame for p in range(5)] == EXPECTED_FRAMES
    assert all(second.primitives[p].stats["n_segments"] == 9 for p in range(5))
    # carry and release merged into one primitive: it keeps the id of the larger overlap (carry, 2); release's
    # id 3 is retired and never reused; retreat keeps 4
    merged = {0: 0, 1: 1, 2: 2, 3: 2, 4: 3}
    third = learn_dir(more, previous=second, relabel=merged)
    assert sorted(third.primitives) == [0, 1, 2, 4]
    assert third.tasks["place bottle"].primitives == (0, 1, 2, 4)
    assert third.last_run["ids"]["retired"] == [3] and third.next_primitive_id == 5
    # split again: the new part gets an id never used before (5, not the retired 3)
    fourth = learn_dir(more, previous=third)
    assert sorted(fourth.primitives) == [0, 1, 2, 4, 5]
    assert fourth.tasks["place bottle"].primitives == (0, 1, 2, 5, 4)
    assert fourth.last_run["ids"]["new"] == [5] and fourth.next_primitive_id == 6


def test_short_demonstration_is_refused(tmp_path):
    from learning.demonstrations import DemonstrationWriter
    with DemonstrationWriter(tmp_path / "a.csv", {"task": "x", "objects": {}}) as w:
        for i in range(5):
            w.append([0.1 * i, 0.3, 0, 0.3, 0, 0, 0, 1, 0])
    demo = read_demonstration(tmp_path / "a.csv")
    with pytest.raises(ValueError, match="fewer than 10 samples"):
        learn_library([stored_from_files(demo)], [demo], SETTINGS, segmenter=known_segmenter([]))


def test_a_last_segment_of_no_duration_is_merged_into_its_predecessor():
    from learning.skills import segments_from_labels
    grid = np.arange(12) / 10.0
    labels = np.array([0] * 5 + [1] * 6 + [7])
    segs = segments_from_labels(labels, grid, t_end=1.1, demo=0)
    assert [(s.start_row, s.end_row, s.label) for s in segs] == [(0, 5, 0), (5, 12, 1)]
    assert segs[-1].t_end == 1.1 and segs[0].t_end == segs[1].t_start == 0.5
    with pytest.raises(ValueError, match="12 rows"):
        segments_from_labels(labels[:-1], grid, 1.1, 0)


def test_learning_survives_a_one_row_blip_at_the_end(tmp_path):
    write_demos(tmp_path, per_location=1)
    demos = read_demonstration_dir(tmp_path)
    inner = known_segmenter(demos)

    def blip(series):
        out = inner(series)
        out.labels[0][-1] = 9      # a label seen on the very last row only: a segment of no duration
        return out
    content = learn_library([stored_from_files(d) for d in demos], demos, SETTINGS, segmenter=blip)
    assert sorted(content.primitives) == [0, 1, 2, 3, 4]
