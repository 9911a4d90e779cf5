"""`wmra learn`, `tasks`, `plan` and `library export|import` end to end, as subprocesses, with the real BP-AR-HMM
(a tiny budget), real SQLite files and the JACO's IK for reachability; a learn killed with SIGKILL."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
from synthetic_tasks import object_pose, write_demos, write_objects  # noqa: E402

BUDGET = ["--chains", "1", "--iterations", "20", "--seed", "3", "--workers", "1"]
# This test checks the commands end to end with the real segmenter; how well a tiny budget segments is not its
# concern (tests/benchmarks/bench_segmentation.py measures that), and such a segmentation may end a step mid-air
# and give it any frame its end points tie in. So the objects stand within a few centimetres (and 0.15 rad of
# yaw) of each other in every demonstration, and the new poses among them: whatever frame a step is given, its
# goal moves by at most ~0.1 m and stays within the arm's reach. (Frames are still told apart: the locations
# differ by more than the 3 cm cluster distance.) Replay far from the demonstrations with known frames is
# tests/unit/test_planner*.py.
LOCATIONS = [(object_pose([0.45, -0.10, 0.05], 0.0), object_pose([0.30, 0.35, 0.05], 0.0)),
             (object_pose([0.52, -0.05, 0.05], 0.15), object_pose([0.36, 0.40, 0.05], 0.12)),
             (object_pose([0.40, -0.03, 0.05], -0.15), object_pose([0.25, 0.31, 0.05], -0.12))]
NEW_BOTTLE = object_pose([0.47, -0.05, 0.05], 0.06)
NEW_CUP = object_pose([0.31, 0.37, 0.05], -0.05)


def wmra(*args, timeout=240):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "controller.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env)


def one_line_error(result, needle):
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wmra: error:") and needle in lines[0], result.stderr


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    write_demos(root / "demos", locations=LOCATIONS)
    lib = root / "lib.sqlite"
    result = wmra("learn", root / "demos", "--library", lib, *BUDGET, "--json")
    assert result.returncode == 0, result.stderr
    return root, lib, json.loads(result.stdout)


def test_learn_stores_demonstrations_primitives_and_tasks(learned):
    root, lib, summary = learned
    assert summary["n_demonstrations"] == 6 and len(summary["added"]) == 6
    assert summary["n_primitives"] >= 1 and list(summary["tasks"]) == ["place bottle"]
    assert set(summary["frames"].values()) <= {"robot", "bottle", "cup"}
    result = wmra("tasks", "--library", lib, "--json")
    assert result.returncode == 0, result.stderr
    listing = json.loads(result.stdout)
    task = listing["tasks"][0]
    assert task["name"] == "place bottle" and task["phrases"] == ["place", "put the bottle by the cup"]
    assert [p["id"] for p in task["primitives"]] == summary["tasks"]["place bottle"]
    # one entry per task step, each with the step's own frame (as `learn` reported it)
    assert [p["step"] for p in task["primitives"]] == list(range(len(task["primitives"])))
    assert [p["frame"] for p in task["primitives"]] == [s["frame"] for s in summary["steps"]["place bottle"]]
    assert all(p["placed"] == "by frame" or p["placed"] == "held" or p["placed"].startswith("along the move from")
               for p in task["primitives"])
    assert {p["path"] for p in task["primitives"]} == {"cartesian"}    # no joint angles in these demonstrations
    text = wmra("tasks", "--library", lib)
    assert text.returncode == 0 and "place bottle" in text.stdout and "primitive" in text.stdout
    # the library keeps what it was learned with: the model, every setting it resolved to, the preprocessing
    from learning.library import read_library

    stored = read_library(lib)
    assert stored.settings["channel_groups"] == ["position", "orientation", "fingers"]
    assert stored.settings["channels"] == ["x", "y", "z", "rx", "ry", "rz", "fingers"]
    run = stored.last_run["segmentation"]
    assert run["model"] == "strokes" and summary["segmentation"]["model"] == "strokes"
    assert run["settings"]["chains"] == 1 and run["settings"]["seed"] == 3
    assert run["preprocessing"]["kept_channels"] and "dropped_channels" in run["preprocessing"]


def test_plan_reaches_every_goal_and_draws_the_figure(learned):
    root, lib, _ = learned
    objects = write_objects(root / "objects.json", NEW_BOTTLE, NEW_CUP)
    out, png = root / "plan.csv", root / "plan.png"
    result = wmra("plan", "put the bottle by the cup", "--objects", objects, "--library", lib, "--out", out,
                  "--plot", png, "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    header, *rows = out.read_text().splitlines()
    assert header == "t,x,y,z,qx,qy,qz,qw,fingers,primitive"
    data = np.array([[float(v) for v in r.split(",")] for r in rows])
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.01, atol=1e-9)
    assert summary["n_samples"] == len(rows) and abs(summary["duration_s"] - data[-1, 0]) < 1e-9
    assert [g["step"] for g in summary["goals"]] == list(range(len(summary["primitives"])))
    for goal in summary["goals"]:
        end = int(round(goal["t_end"] * 100))   # the step's last sample (a primitive may fill several steps)
        assert data[end, 9] == goal["primitive"]
        assert np.linalg.norm(data[end, 1:4] - goal["goal"][:3]) < 0.005
    # the plan starts at the demonstrated start (no --start given): the mean of the demonstrations' first poses
    np.testing.assert_allclose(data[0, 1:4], [0.25, -0.30, 0.45], atol=1e-6)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_errors_write_nothing(learned):
    root, lib, _ = learned
    objects = write_objects(root / "objects2.json", NEW_BOTTLE, NEW_CUP)
    out = root / "never.csv"
    one_line_error(wmra("plan", "juggle", "--objects", objects, "--library", lib, "--out", out), "unknown task")
    from learning.library import read_library
    needed = read_library(lib).tasks["place bottle"].objects   # what the segmentation made the task follow
    for name in needed:
        (root / "partial.json").write_text(json.dumps({k: v for k, v in
                                                       (("bottle", NEW_BOTTLE), ("cup", NEW_CUP)) if k != name}))
        one_line_error(wmra("plan", "place", "--objects", root / "partial.json", "--library", lib, "--out", out),
                       "lacks")
    far = write_objects(root / "far.json", object_pose([2.5, 0.0, 0.05], 0.0), object_pose([0.0, 2.5, 0.05], 0.0))
    one_line_error(wmra("plan", "place", "--objects", far, "--library", lib, "--out", out,
                        "--start", "2.5,0,0.3,0,0,0,1"), "reach")
    (root / "bad.json").write_text("{nope")
    one_line_error(wmra("plan", "place", "--objects", root / "bad.json", "--library", lib, "--out", out),
                   "not valid JSON")
    one_line_error(wmra("plan", "place", "--objects", objects, "--library", lib, "--out", out, "--start", "1,2"),
                   "--start")
    one_line_error(wmra("plan", "place", "--objects", objects, "--library", root / "none.sqlite", "--out", out),
                   "no such library")
    assert not out.exists()


def test_foreign_library_file_is_reported_and_left_untouched(learned, tmp_path):
    root, _, _ = learned
    foreign = tmp_path / "notes.sqlite"
    foreign.write_text("my shopping list\n")
    one_line_error(wmra("learn", root / "demos", "--library", foreign, *BUDGET), "not a wmra library")
    assert foreign.read_text() == "my shopping list\n"
    bad_demo = tmp_path / "bad"
    bad_demo.mkdir()
    (bad_demo / "a.csv").write_text("t,x\n0,1\n")
    (bad_demo / "a.json").write_text(json.dumps({"task": "x"}))
    lib = tmp_path / "new.sqlite"
    one_line_error(wmra("learn", bad_demo, "--library", lib, *BUDGET), "missing column(s)")
    assert not lib.exists()


def test_export_import_gives_the_same_plan(learned, tmp_path):
    root, lib, _ = learned
    objects = write_objects(tmp_path / "objects.json", NEW_BOTTLE, NEW_CUP)
    assert wmra("library", "export", lib, tmp_path / "export").returncode == 0
    assert (tmp_path / "export" / "demonstrations" / "demo_00.csv").exists()
    result = wmra("library", "import", tmp_path / "export", tmp_path / "copy.sqlite", "--json")
    assert result.returncode == 0, result.stderr
    one_line_error(wmra("library", "import", tmp_path / "export", tmp_path / "copy.sqlite"), "--replace")
    for name, library in (("a.csv", lib), ("b.csv", tmp_path / "copy.sqlite")):
        assert wmra("plan", "place", "--objects", objects, "--library", library, "--out",
                    tmp_path / name).returncode == 0
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


def _library_state(lib):
    from learning.library import read_library
    content = read_library(lib)
    return len(content.demonstrations), sorted(content.primitives)


def test_sigkilled_learn_leaves_the_old_library_readable(learned, tmp_path):
    root, lib, _ = learned
    copy = tmp_path / "lib.sqlite"
    copy.write_bytes(lib.read_bytes())
    before = _library_state(copy)
    more = tmp_path / "more"
    write_demos(more, per_location=1, seed=11, locations=LOCATIONS)
    # kill at different stages: while segmenting, and once primitives are being fitted (just before the write)
    for stage in ("segmenting", "primitive"):
        proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "learn", str(more), "--library",
                                 str(copy), *BUDGET, "-v"], stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, MPLBACKEND="Agg"))
        try:
            deadline = time.monotonic() + 200
            while time.monotonic() < deadline:
                line = proc.stderr.readline()
                if not line or line.startswith(stage):
                    break
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        state = _library_state(copy)   # readable, and the old library; only a learn that raced past the last
        # log line before the kill (milliseconds from its commit) may have left the complete new one
        assert state == before or (stage == "primitive" and state[0] == 9), (stage, state, before)
    # and a learn that runs to the end adds the demonstrations
    result = wmra("learn", more, "--library", copy, *BUDGET, "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["n_demonstrations"] == 9
