"""Editing a library (learning.library_edit, `wmra library remove-task|remove-demonstration|add-phrase|
remove-phrase`): each edit one transaction on the real SQLite file, what stays is unchanged, errors name what is
missing, and phrase edits survive a re-learn."""

import json
import sqlite3

import numpy as np
import pytest

from controller.cli import main
from learning.frames import FrameChoice
from learning.library import (Library, LibraryContent, LibraryError, Primitive, StoredDemonstration, StoredSegment,
                              Task, TaskStep, read_library, write_library)
from learning.library_edit import PHRASE_EDITS, add_phrases, apply_phrase_edits, remove_demonstration, remove_task


def _step(pid: int) -> TaskStep:
    return TaskStep(pid, FrameChoice("robot", np.array([0.1 * pid, 0, 0, 0, 0, 0, 1.0]), "largest-cluster"), 0.5,
                    1.0, {"n_segments": 2})


def _content() -> LibraryContent:
    demos = [StoredDemonstration(f"{task[:4]}_{k}", task, f"t,x\n0,{k}\n", json.dumps({"task": task}))
             for task in ("drink water", "pour water") for k in range(2)]
    prims = {i: Primitive(i, FrameChoice("robot", np.zeros(7) + [0, 0, 0, 0, 0, 0, 1], "largest-cluster"), "json",
                          f"dmp-{i}".encode(), {"duration_s": 1.0}) for i in range(3)}
    segs = [StoredSegment(d.name, 0, 5, 0.0, 0.5, 0) for d in demos]
    segs += [StoredSegment(d.name, 5, 9, 0.5, 0.9, 1 if d.task == "drink water" else 2) for d in demos]
    tasks = {"drink water": Task("drink water", ("drink", "I am thirsty"), (_step(0), _step(1)), np.zeros(8),
                                 {"n_demonstrations": 2}),
             "pour water": Task("pour water", ("pour",), (_step(0), _step(2)), np.zeros(8), {"n_demonstrations": 2})}
    return LibraryContent(demos, segs, prims, tasks, {"rate_hz": 10.0}, np.array([0, 0, 0, 1.0]), 3,
                          {"n_primitives": 3})


def _library(tmp_path):
    path = tmp_path / "lib.sqlite"
    write_library(path, _content())
    return path


def _runs(path) -> int:
    """The learns the library's history records (read with sqlite3 itself)."""
    conn = sqlite3.connect(path)
    try:
        return conn.execute("SELECT COUNT(*) FROM learn_runs").fetchone()[0]
    finally:
        conn.close()


def test_removing_a_task_leaves_the_other_task_exactly_as_it_was(tmp_path, capsys):
    path = _library(tmp_path)
    before = read_library(path)
    runs = _runs(path)
    assert main(["library", "remove-task", str(path), "pour water", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["removed_demonstrations"] == ["pour_0", "pour_1"] and report["removed_primitives"] == [2]
    after = read_library(path)
    assert set(after.tasks) == {"drink water"} and sorted(after.primitives) == [0, 1]
    assert {d.name for d in after.demonstrations} == {"drin_0", "drin_1"}
    assert all(s.demonstration.startswith("drin") for s in after.segments)
    kept, was = after.tasks["drink water"], before.tasks["drink water"]
    assert kept.phrases == was.phrases and [s.to_json_dict() for s in kept.steps] == \
        [s.to_json_dict() for s in was.steps]
    assert after.next_primitive_id == 3 and _runs(path) == runs   # ids never reused; an edit is not a learn


def test_removing_a_demonstration_keeps_its_tasks_steps_and_says_so(tmp_path, capsys):
    path = _library(tmp_path)
    assert main(["library", "remove-demonstration", str(path), "pour_1"]) == 0
    assert main(["tasks", "--library", str(path)]) == 0
    assert "learned with pour_1, removed since" in capsys.readouterr().out
    after = read_library(path)
    assert {d.name for d in after.demonstrations} == {"drin_0", "drin_1", "pour_0"}
    assert not after.segments_of("pour_1") and sorted(after.primitives) == [0, 1, 2]
    assert after.tasks["pour water"].info["removed_demonstrations"] == ["pour_1"]
    with pytest.raises(LibraryError, match="'pour_0' is the last demonstration of task 'pour water': remove the task"):
        remove_demonstration(after, "pour_0", "lib")


@pytest.mark.parametrize("args, needle", [
    (["remove-task", "{lib}", "wave"], "no task 'wave' (tasks: drink water, pour water)"),
    (["remove-demonstration", "{lib}", "nope"], "no demonstration 'nope' (demonstrations: drin_0, drin_1"),
    (["add-phrase", "{lib}", "drink water", "pour"], "the phrase 'pour' already names task 'pour water'"),
    (["remove-phrase", "{lib}", "drink water", "sip"], "task 'drink water' has no phrase 'sip'"),
    (["remove-task", "{missing}", "pour water"], "no such library"),
])
def test_an_edit_that_cannot_be_made_is_refused_in_one_line_and_changes_nothing(tmp_path, capsys, args, needle):
    path = _library(tmp_path)
    before = path.read_bytes()
    code = main(["library", *[a.format(lib=path, missing=tmp_path / "none.sqlite") for a in args]])
    err = capsys.readouterr().err
    assert code != 0 and needle in err and len(err.strip().splitlines()) == 1, err
    assert path.read_bytes() == before


def test_phrases_added_and_removed_name_the_task_and_survive_a_relearn(tmp_path):
    path = _library(tmp_path)
    assert main(["library", "add-phrase", str(path), "drink water", "Give me a drink", "sip"]) == 0
    assert main(["library", "remove-phrase", str(path), "drink water", "i am THIRSTY"]) == 0
    after = read_library(path)
    assert after.tasks["drink water"].phrases == ("drink", "give me a drink", "sip")
    edits = after.settings[PHRASE_EDITS]["drink water"]
    assert edits == {"added": ["give me a drink", "sip"], "removed": ["i am thirsty"]}
    # a later learn takes the demonstrated phrases and applies the edits again
    assert apply_phrase_edits("drink water", ("drink", "I am thirsty", "sip"), after.settings[PHRASE_EDITS]) == \
        ("drink", "sip", "give me a drink")
    assert apply_phrase_edits("pour water", ("pour",), after.settings[PHRASE_EDITS]) == ("pour",)


def test_a_phrase_edit_is_kept_by_a_real_learn(tmp_path):
    """learn_library with the previous library's phrase edits: the learned task has them."""
    from synthetic_tasks import write_demos
    from learning.learn import learn
    from learning.settings import LearnSettings

    demos = tmp_path / "demos"
    write_demos(demos, per_location=1)
    path = tmp_path / "lib.sqlite"
    settings = LearnSettings(chains=1, iterations=20, seed=0, workers=1)
    learn(path, [demos], settings)
    task = next(iter(read_library(path).tasks))
    content, _ = add_phrases(read_library(path), task, ["put it there"], str(path))
    with Library.open(path) as lib:
        lib.replace(content, learned=False)
    learn(path, [demos], settings, relearn=True)
    assert "put it there" in read_library(path).tasks[task].phrases
    # with no folder, wmra learn re-learns what the library stores (and a missing library is refused)
    assert main(["learn", "--library", str(path), "--chains", "1", "--iterations", "20"]) == 0
    assert "put it there" in read_library(path).tasks[task].phrases
    assert main(["learn", "--library", str(tmp_path / "none.sqlite")]) != 0
    content, _ = remove_task(read_library(path), task, str(path))
    assert not content.tasks and PHRASE_EDITS in content.settings and task not in content.settings[PHRASE_EDITS]
