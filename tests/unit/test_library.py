"""The SQLite library: round trip, schema version, foreign and corrupt files reported and left untouched,
transactions that survive SIGKILL, export/import as plain files, task lookup by name or phrase."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dataclasses import replace

from learning.frames import AlongMove, FrameChoice
from learning.library import (APPLICATION_ID, SCHEMA_VERSION, Library, LibraryContent, LibraryError, Primitive,
                              StoredDemonstration, StoredSegment, Task, TaskStep, export_library, find_task,
                              import_library, read_library, read_tasks, write_library)


def step(pid, frame="robot", x=0.0, fingers=0.5, duration_s=1.0, path="cartesian"):
    return TaskStep(pid, FrameChoice(frame, np.array([x, 0, 0, 0, 0, 0, 1.0]), "largest-cluster"), fingers,
                    duration_s, {"n_segments": 1}, path)


def assert_same_steps(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert (g.primitive, g.frame.frame, g.frame.method, g.fingers_goal, g.duration_s, dict(g.stats), g.path) == \
            (w.primitive, w.frame.frame, w.frame.method, w.fingers_goal, w.duration_s, dict(w.stats), w.path)
        np.testing.assert_array_equal(g.frame.goal_in_frame, w.frame.goal_in_frame)


def content(n_prims=2, tag="v1"):
    demo = StoredDemonstration("demo_00", "drink water", "t,x\n0,1\n", json.dumps({"task": "drink water"}))
    prims = {i: Primitive(i, FrameChoice("bottle" if i else "robot", np.array([0.1 * i, 0, 0, 0, 0, 0, 1.0]),
                                         "largest-cluster"), "json", f"{tag}-dmp-{i}".encode(),
                          {"duration_s": 1.0 + i, "fingers_goal": 0.5})
             for i in range(n_prims)}
    segs = [StoredSegment("demo_00", 0, 5, 0.0, 0.5, 0), StoredSegment("demo_00", 5, 9, 0.5, 0.9, n_prims - 1)]
    # primitive 0 recurs in "drink water" with another frame, goal, finger goal and duration
    drink = tuple(step(i, "bottle" if i else "robot", 0.1 * i, duration_s=1.0 + i, path="joint" if i == 0 else
                       "cartesian") for i in range(n_prims))
    drink += (step(0, "mouth", 0.05, fingers=1.0, duration_s=2.5),)
    tasks = {"drink water": Task("drink water", ("drink", "I am thirsty!"), drink,
                                 np.array([0.3, 0, 0.4, 0, 0, 0, 1, 0.0]), {"n_demonstrations": 1}),
             "pour water": Task("pour water", ("pour",), (step(0),), np.zeros(8), {})}
    return LibraryContent([demo], segs, prims, tasks, {"rate_hz": 10.0, "tag": tag}, np.array([0, 0, 0, 1.0]),
                          n_prims, {"tag": tag})


def test_create_read_replace_roundtrip(tmp_path):
    path = tmp_path / "lib.sqlite"
    write_library(path, content())
    got = read_library(path)
    assert sorted(got.primitives) == [0, 1] and got.primitives[1].dmp_data == b"v1-dmp-1"
    assert got.primitives[1].frame.frame == "bottle" and got.tasks["drink water"].primitives == (0, 1, 0)
    assert_same_steps(got.tasks["drink water"].steps, content().tasks["drink water"].steps)
    assert got.tasks["drink water"].objects == ("bottle", "mouth") and got.tasks["pour water"].objects == ()
    assert got.settings["tag"] == "v1" and got.next_primitive_id == 2
    assert got.segments[1].primitive_id == 1 and got.demonstrations[0].csv_text == "t,x\n0,1\n"
    write_library(path, content(n_prims=3, tag="v2"))
    got = read_library(path)
    assert sorted(got.primitives) == [0, 1, 2] and got.settings["tag"] == "v2"
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 4
        assert conn.execute("SELECT COUNT(*) FROM learn_runs").fetchone()[0] == 2
    with pytest.raises(LibraryError, match="exists"):
        Library.create(path, content())


def test_the_tasks_alone_read_as_in_the_whole_library(tmp_path):
    path = tmp_path / "lib.sqlite"
    write_library(path, content(n_prims=3))
    whole, tasks = read_library(path).tasks, read_tasks(path)
    assert list(tasks) == list(whole) == ["drink water", "pour water"]
    for name, task in tasks.items():
        assert (task.name, task.phrases, task.primitives, task.objects, dict(task.info)) == \
            (whole[name].name, whole[name].phrases, whole[name].primitives, whole[name].objects, dict(whole[name].info))
        assert_same_steps(task.steps, whole[name].steps)
        np.testing.assert_array_equal(task.start, whole[name].start)
    with sqlite3.connect(path) as conn:   # what a task list does not need is not read
        conn.execute("UPDATE primitives SET stats = 'not json'")
        conn.execute("UPDATE demonstrations SET metadata = 'not json'")
        conn.execute("UPDATE meta SET value = 'not json' WHERE key = 'settings'")
    assert list(read_tasks(path)) == ["drink water", "pour water"]
    with pytest.raises(LibraryError, match="corrupt library content"):
        read_library(path)
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE tasks SET phrases = 'not json' WHERE name = 'pour water'")
    with pytest.raises(LibraryError, match="corrupt library content"):
        read_tasks(path)


def test_inconsistent_content_is_refused(tmp_path):
    bad = content()
    bad.segments.append(StoredSegment("demo_00", 9, 10, 0.9, 1.0, 7))
    with pytest.raises(LibraryError, match="unknown primitive 7"):
        write_library(tmp_path / "lib.sqlite", bad)
    for wrong, needle in ((step(5), "step 0 refers to unknown primitive 5"), (step(0, duration_s=0.0), "duration_s"),
                          (step(0, fingers=1.5), "fingers_goal"), (step(0, x=float("nan")), "goal_in_frame")):
        bad = content()
        bad.tasks["pour water"] = Task("pour water", ("pour",), (wrong,), np.zeros(8), {})
        with pytest.raises(LibraryError, match=f"task 'pour water' {needle}" if "refers" in needle else needle):
            write_library(tmp_path / "lib.sqlite", bad)
    # a goal along a move must lie between an earlier and a later step placed by their frames
    drink = content().tasks["drink water"].steps
    for between in ((0, 1), (-1, 3), (-2, 2), (0, 2, float("nan"))):
        bad = content()
        along = AlongMove(between[0], between[1], between[2] if len(between) > 2 else 0.5, np.zeros(3))
        steps = list(drink)
        steps[1] = replace(steps[1], frame=replace(steps[1].frame, along=along))
        bad.tasks["drink water"] = replace(bad.tasks["drink water"], steps=tuple(steps))
        with pytest.raises(LibraryError, match="step 1: its goal along a move must lie between"):
            write_library(tmp_path / "lib.sqlite", bad)
    assert not (tmp_path / "lib.sqlite").exists()


def _sqlite_of_another_app(path):
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE notes(x)")


def _newer_schema(path):
    write_library(path, content())
    with sqlite3.connect(path) as conn:
        conn.execute("PRAGMA user_version = 99")


def _older_schema(path):
    write_library(path, content())
    with sqlite3.connect(path) as conn:
        conn.execute("PRAGMA user_version = 1")


def _corrupt_pages(path):
    write_library(path, content())
    data = bytearray(path.read_bytes())
    data[100:] = b"\xff" * (len(data) - 100)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("make,needle", [
    (lambda p: p.write_text("x,y\n1,2\n"), "not an SQLite database"),
    (lambda p: p.write_bytes(b""), "empty file"),
    (_sqlite_of_another_app, "another application"),
    (_newer_schema, "schema version 99 (newer)"),
    (_older_schema, "schema version 1 (older); this wmra reads version 4 (tasks as steps"),
    (_corrupt_pages, "corrupt"),
])
def test_foreign_or_corrupt_files_are_reported_and_never_overwritten(tmp_path, make, needle):
    path = tmp_path / "lib.sqlite"
    make(path)
    before = path.read_bytes()
    with pytest.raises(LibraryError) as e:
        read_library(path)
    assert needle in str(e.value) and str(path) in str(e.value)
    with pytest.raises(LibraryError):
        write_library(path, content())
    assert path.read_bytes() == before
    with pytest.raises(LibraryError, match="no such library"):
        read_library(tmp_path / "missing.sqlite")


def test_sigkill_inside_a_write_transaction_leaves_the_old_library(tmp_path):
    path = tmp_path / "lib.sqlite"
    write_library(path, content(tag="old"))
    script = textwrap.dedent(f"""
        import sys, time
        from learning.library import Library
        lib = Library.open({str(path)!r})
        with lib.transaction() as conn:
            conn.execute("DELETE FROM task_steps")
            conn.execute("DELETE FROM tasks")
            conn.execute("UPDATE meta SET value = '\\"new\\"' WHERE key = 'updated_at'")
            for i in range(2000):
                conn.execute("INSERT INTO learn_runs(at, settings, summary) VALUES ('x', ?, '{{}}')", ("y" * 500,))
            print("inside", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "inside"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    got = read_library(path)
    assert got.settings["tag"] == "old" and set(got.tasks) == {"drink water", "pour water"}
    with sqlite3.connect(path) as conn:
        assert conn.execute("SELECT COUNT(*) FROM learn_runs").fetchone()[0] == 1


def test_a_version_3_library_reads_its_steps_as_cartesian_and_its_next_write_stores_their_paths(tmp_path):
    path = tmp_path / "lib.sqlite"
    write_library(path, content())
    assert read_library(path).tasks["drink water"].steps[0].path == "joint"
    with sqlite3.connect(path) as conn:      # as version 3 stored it: no path column
        conn.execute("ALTER TABLE task_steps DROP COLUMN path")
        conn.execute("PRAGMA user_version = 3")
    assert {s.path for t in read_library(path).tasks.values() for s in t.steps} == {"cartesian"}
    assert read_tasks(path)["drink water"].steps[0].path == "cartesian"
    write_library(path, content(tag="v2"))
    assert [s.path for s in read_library(path).tasks["drink water"].steps] == ["joint", "cartesian", "cartesian"]
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    # an export of version 3, whose steps have no path: imported as Cartesian; a path that is not one is refused
    out = export_library(read_library(path), tmp_path / "export")
    manifest = json.loads((out / "library.json").read_text())
    manifest["schema_version"] = 3
    for t in manifest["tasks"]:
        for s in t["steps"]:
            del s["path"]
    (out / "library.json").write_text(json.dumps(manifest))
    assert {s.path for t in import_library(out).tasks.values() for s in t.steps} == {"cartesian"}
    manifest["tasks"][0]["steps"][0]["path"] = None
    (out / "library.json").write_text(json.dumps(manifest))
    with pytest.raises(LibraryError, match="library.json: task '.*' step 0: path must be one of cartesian, joint "
                                           "\\(got None\\)"):
        import_library(out)
    bad = content()
    bad.tasks["pour water"] = replace(bad.tasks["pour water"], steps=(replace(bad.tasks["pour water"].steps[0],
                                                                              path="teleport"),))
    with pytest.raises(LibraryError, match="step 0: path must be one of cartesian, joint \\(got 'teleport'\\)"):
        write_library(tmp_path / "bad.sqlite", bad)


def test_export_import_roundtrip_and_checks(tmp_path):
    lib = tmp_path / "lib.sqlite"
    write_library(lib, content())
    out = export_library(read_library(lib), tmp_path / "export")
    assert (out / "library.json").exists() and (out / "demonstrations" / "demo_00.csv").read_text() == "t,x\n0,1\n"
    assert (out / "primitives" / "1.dmp.json").read_bytes() == b"v1-dmp-1"
    back = import_library(out)
    assert back.tasks["drink water"].phrases == ("drink", "I am thirsty!")
    assert_same_steps(back.tasks["drink water"].steps, content().tasks["drink water"].steps)
    assert_same_steps(read_library(lib).tasks["pour water"].steps, back.tasks["pour water"].steps)
    assert back.primitives[1].frame.frame == "bottle" and back.next_primitive_id == 2
    write_library(tmp_path / "lib2.sqlite", back)
    assert read_library(tmp_path / "lib2.sqlite").primitives[0].dmp_data == b"v1-dmp-0"
    with pytest.raises(LibraryError, match="not an empty directory"):
        export_library(back, out)
    (out / "primitives" / "1.dmp.json").write_bytes(b"tampered")
    with pytest.raises(LibraryError, match="1.dmp.json: content differs"):
        import_library(out)
    with pytest.raises(LibraryError, match="no library.json"):
        import_library(tmp_path)
    manifest = json.loads((out / "library.json").read_text())
    manifest["schema_version"] = 7
    (out / "library.json").write_text(json.dumps(manifest))
    with pytest.raises(LibraryError, match="schema_version 7"):
        import_library(out)
    manifest["schema_version"] = 1
    (out / "library.json").write_text(json.dumps(manifest))
    with pytest.raises(LibraryError, match="schema_version 1 \\(older\\).*re-learn"):
        import_library(out)


def test_find_task_by_name_phrase_or_contained_phrase():
    c = content()
    assert find_task(c, "drink water").name == "drink water"
    assert find_task(c, "  I AM thirsty ").name == "drink water"
    assert find_task(c, "please pour, now").name == "pour water"
    with pytest.raises(LibraryError, match="unknown task 'dance'.*'drink water'"):
        find_task(c, "dance")
    with pytest.raises(LibraryError, match="ambiguous"):
        find_task(c, "drink and pour")
    with pytest.raises(LibraryError, match="empty"):
        find_task(c, " ? ")


def test_application_id_marks_the_file(tmp_path):
    path = tmp_path / "lib.sqlite"
    write_library(path, content())
    assert int.from_bytes(path.read_bytes()[68:72], "big") == APPLICATION_ID


def test_temporary_of_a_killed_create_is_cleaned_and_never_becomes_the_library(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".lib.sqlite.tmp{dead.pid}"
    stale.write_bytes(b"half a library")
    alive = tmp_path / f".lib.sqlite.tmp{os.getpid() + 0}"
    path = tmp_path / "lib.sqlite"
    write_library(path, content())
    assert not stale.exists() and read_library(path).settings["tag"] == "v1"
    assert not alive.exists()      # our own temporary was linked into place and removed


def test_import_refuses_demonstration_names_that_are_paths(tmp_path):
    out = export_library(content(), tmp_path / "export")
    manifest = json.loads((out / "library.json").read_text())
    manifest["demonstrations"][0]["name"] = "../escape"
    (out / "library.json").write_text(json.dumps(manifest))
    with pytest.raises(LibraryError, match="cannot be a file name"):
        import_library(out)


def test_sigkill_at_any_moment_of_repeated_replaces_leaves_one_whole_library(tmp_path):
    """A writer replacing the whole content over and over is killed at several moments; every time the file
    reads back as exactly the old or exactly the new content, never a mix."""
    path = tmp_path / "lib.sqlite"
    write_library(path, content(tag="old"))
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_library import content
        from learning.library import write_library
        import dataclasses
        new = content(n_prims=150, tag="new")
        new.primitives = {{k: dataclasses.replace(p, dmp_data=p.dmp_data * 2000) for k, p in new.primitives.items()}}
        old = content(tag="old")
        print("ready", flush=True)
        while True:
            write_library({str(path)!r}, new)
            write_library({str(path)!r}, old)
    """)
    seen, hot_journals = set(), 0
    for delay in (0.05, 0.13, 0.29, 0.41):
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "ready"
            time.sleep(delay)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        hot_journals += (tmp_path / "lib.sqlite-journal").exists()   # killed inside a transaction
        got = read_library(path)
        tag = got.settings["tag"]
        assert tag in ("old", "new") and got.last_run["tag"] == tag
        assert len(got.primitives) == (2 if tag == "old" else 150)
        assert all(p.dmp_data.startswith(f"{tag}-dmp-".encode()) for p in got.primitives.values())
        seen.add(tag)
    print(f"killed inside a transaction {hot_journals} of 4 times; contents seen: {sorted(seen)}")
