"""A growing library (learning.learn with `hold`): `wmra learn NEW_DIR --library LIB` learns only the tasks with new
demonstrations, segmenting them with the stored ones held as stored. The real sampler, real SQLite files: the
stored task's rows stay byte-identical, a stored primitive the new task makes keeps its id, new demonstrations of a
stored task re-learn that task alone, `--relearn` re-segments everything, and an older library is migrated."""

import json
import sqlite3

import pytest

from synthetic_tasks import write_demos, write_move_demos

from controller.cli import main
from learning.learn import learn
from learning.library import SCHEMA_VERSION, read_library
from learning.settings import LearnSettings

# var1, whose behaviours are pieces of moves, so that the new task makes behaviours of its own beside the stored
# ones; a strokes library grows too (the last test).
SETTINGS = LearnSettings(chains=2, iterations=100, seed=0, workers=1, model="var1")


def rows(path, table: str) -> list[tuple]:
    with sqlite3.connect(path) as conn:
        return conn.execute(f"SELECT * FROM {table} ORDER BY 1, 2").fetchall()


def task_rows(path, name: str) -> tuple[list, list]:
    """The task's row (without its id) and its steps' rows (without the task id)."""
    with sqlite3.connect(path) as conn:
        tid, *task = conn.execute("SELECT id, name, phrases, start, info FROM tasks WHERE name = ?", (name,)).fetchone()
        steps = conn.execute("SELECT position, primitive_id, frame, frame_choice, fingers_goal, duration_s, stats, "
                             "path FROM task_steps WHERE task_id = ? ORDER BY position", (tid,)).fetchall()
    return task, steps


def dmps(path) -> dict[int, bytes]:
    with sqlite3.connect(path) as conn:
        return dict(conn.execute("SELECT id, dmp FROM primitives").fetchall())


@pytest.fixture(scope="module")
def grown(tmp_path_factory):
    """A library of "place bottle", then grown by "move bottle" (which grasps the same bottle)."""
    root = tmp_path_factory.mktemp("grow")
    write_demos(root / "place", per_location=1)
    write_move_demos(root / "move", per_location=1)
    lib = root / "lib.sqlite"
    learn(lib, [root / "place"], SETTINGS)
    before = {"place": task_rows(lib, "place bottle"), "dmps": dmps(lib), "segments": rows(lib, "segments"),
              "content": read_library(lib)}
    summary = learn(lib, [root / "move"], SETTINGS)
    return root, lib, before, summary


def test_adding_a_task_leaves_the_stored_task_and_its_primitives_as_they_were(grown):
    root, lib, before, summary = grown
    assert summary["held"] == ["place bottle"] and summary["learned"] == ["move bottle"]
    assert task_rows(lib, "place bottle") == before["place"]
    now = dmps(lib)
    assert all(now[pid] == data for pid, data in before["dmps"].items())   # none retired, none refitted
    assert set(rows(lib, "segments")) >= set(before["segments"])            # the stored segments as they were
    assert read_library(lib).last_run["held"]["primitives"] == sorted(before["dmps"])


def test_the_new_task_reuses_the_stored_grasp_and_its_own_primitives_are_new(grown):
    root, lib, before, _ = grown
    content = read_library(lib)
    place, move = content.tasks["place bottle"], content.tasks["move bottle"]
    # place bottle's step 1 closes the fingers at the bottle; move bottle closes them there too, and opens them at
    # the cup: the one stored primitive
    grasp = place.steps[1].primitive
    assert place.steps[1].fingers_goal > 0.9 and place.steps[1].frame.frame == "bottle"
    closing = [s for s in move.steps if s.primitive == grasp]
    assert {s.frame.frame for s in closing} >= {"bottle", "cup"}, [(s.primitive, s.frame.frame) for s in move.steps]
    assert content.primitives[grasp].stats["tasks"] == ["move bottle", "place bottle"]
    new = set(move.primitives) - set(place.primitives) - set(before["dmps"])
    assert new and min(new) >= before["content"].next_primitive_id


def test_new_demonstrations_of_a_stored_task_re_learn_that_task_alone(grown, tmp_path):
    root, lib, _, _ = grown
    copy = tmp_path / "lib.sqlite"
    copy.write_bytes(lib.read_bytes())
    move = task_rows(copy, "move bottle")
    write_demos(tmp_path / "more", per_location=1, seed=5)
    summary = learn(copy, [tmp_path / "more"], SETTINGS)
    assert summary["held"] == ["move bottle"] and summary["learned"] == ["place bottle"]
    assert task_rows(copy, "move bottle") == move
    assert read_library(copy).tasks["place bottle"].info["n_demonstrations"] == 6
    # the same folders again add nothing and leave the file as it is
    data = copy.read_bytes()
    assert learn(copy, [tmp_path / "more", root / "move"], SETTINGS)["unchanged"]
    assert copy.read_bytes() == data


def test_relearn_segments_every_task_again(grown, tmp_path):
    root, lib, _, _ = grown
    copy = tmp_path / "lib.sqlite"
    copy.write_bytes(lib.read_bytes())
    assert main(["learn", str(root / "move"), "--library", str(copy), "--relearn", "--model", "var1", "--chains", "2",
                 "--iterations", "100", "--json"]) == 0
    last = read_library(copy).last_run
    assert "held" not in last and set(last["tasks"]) == {"place bottle", "move bottle"}


def test_a_library_grows_only_with_the_settings_it_was_learned_with(grown, tmp_path, capsys):
    root, lib, _, _ = grown
    copy = tmp_path / "lib.sqlite"
    copy.write_bytes(lib.read_bytes())
    write_demos(tmp_path / "more", per_location=1, seed=6, task="other")
    data = copy.read_bytes()
    code = main(["learn", str(tmp_path / "more"), "--library", str(copy), "--model", "moves", "--chains", "1",
                 "--iterations", "5"])
    err = capsys.readouterr().err.strip().splitlines()[-1]    # the error's one line, after the learn's log
    assert code != 0 and "learned with model 'var1', these settings ask for 'moves'" in err and "--relearn" in err
    assert copy.read_bytes() == data
    with pytest.raises(ValueError, match="learned with model 'var1'"):     # folders that add nothing: said too
        learn(copy, [root / "move"], LearnSettings(chains=1, iterations=5, seed=0, workers=1, model="moves"))


def test_an_older_library_is_read_migrated_by_its_next_write_or_asked_to_re_learn(grown, tmp_path):
    root, lib, _, _ = grown
    old = tmp_path / "v2.sqlite"
    old.write_bytes(lib.read_bytes())
    with sqlite3.connect(old) as conn:    # as version 2 stored it: the scaling only in the last learn's summary
        settings = json.loads(conn.execute("SELECT value FROM meta WHERE key = 'settings'").fetchone()[0])
        del settings["segmentation"]["preprocessing"]
        conn.execute("UPDATE meta SET value = ? WHERE key = 'settings'", (json.dumps(settings),))
        conn.execute("PRAGMA user_version = 2")
    assert "preprocessing" in read_library(old).settings["segmentation"]     # migrated on reading
    write_demos(tmp_path / "more", per_location=1, seed=7, task="other")
    learn(old, [tmp_path / "more"], SETTINGS)
    with sqlite3.connect(old) as conn:
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 4
    # a version 2 library whose learn kept no scaling cannot grow: it says how to re-learn it
    older = tmp_path / "older.sqlite"
    older.write_bytes(lib.read_bytes())
    with sqlite3.connect(older) as conn:
        for key in ("settings", "last_run"):
            value = json.loads(conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()[0])
            value["segmentation"].pop("preprocessing", None)
            conn.execute("UPDATE meta SET value = ? WHERE key = ?", (json.dumps(value), key))
        conn.execute("PRAGMA user_version = 2")
    with pytest.raises(ValueError, match=r"does not keep the scaling .* \(wmra learn --relearn\)"):
        learn(older, [tmp_path / "more"], SETTINGS)


def test_a_strokes_library_grows_keeping_the_stored_task_and_reusing_its_behaviours(tmp_path):
    """The default model: the new task's strokes are segmented with the stored ones held, so the stored task's rows
    and primitives stay as they were and the new task's grasp at the bottle is a stored behaviour."""
    settings = LearnSettings(chains=2, iterations=100, seed=0, workers=1, model="strokes")
    write_demos(tmp_path / "place", per_location=1)
    write_move_demos(tmp_path / "move", per_location=1)
    lib = tmp_path / "lib.sqlite"
    learn(lib, [tmp_path / "place"], settings)
    place, stored = task_rows(lib, "place bottle"), dmps(lib)
    summary = learn(lib, [tmp_path / "move"], settings)
    assert summary["held"] == ["place bottle"] and task_rows(lib, "place bottle") == place
    assert all(dmps(lib)[pid] == data for pid, data in stored.items())
    content = read_library(lib)
    assert content.last_run["segmentation"]["preprocessing"]["strokes"]["moves"] > 0
    move = content.tasks["move bottle"]
    closes = [s for s in move.steps if s.frame.frame == "bottle" and s.fingers_goal > 0.9]
    assert closes and closes[0].primitive in stored, [(s.primitive, s.frame.frame) for s in move.steps]
    # a library whose strokes an older wmra cut (no version stored) cannot grow: it says how to re-learn it
    older = tmp_path / "older.sqlite"
    older.write_bytes(lib.read_bytes())
    with sqlite3.connect(older) as conn:
        value = json.loads(conn.execute("SELECT value FROM meta WHERE key = 'settings'").fetchone()[0])
        del value["segmentation"]["preprocessing"]["strokes"]["version"]
        conn.execute("UPDATE meta SET value = ? WHERE key = 'settings'", (json.dumps(value),))
    write_demos(tmp_path / "again", per_location=1, seed=7, task="other")
    with pytest.raises(ValueError, match=r"strokes were cut by an older wmra \(strokes version None, now \d+\); "
                                         r"re-learn every task once \(wmra learn --relearn\)"):
        learn(older, [tmp_path / "again"], settings)
