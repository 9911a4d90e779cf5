"""The demonstration format: reading, validation (errors name file, line, column, key), writing, resampling,
the continuous orientation vector, and the crash-safe incremental writer."""

import json
import os
import signal
import subprocess
import sys
import textwrap

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from learning.demonstrations import (Demonstration, DemonstrationWriter, orientation_vector, read_demonstration,
                                     read_demonstration_dir, resample, segmentation_channels, write_demonstration)

META = {"task": "drink water", "phrases": ["drink", "i am thirsty"],
        "objects": {"bottle": [0.4, 0.1, 0.05, 0, 0, 0, 1], "mouth": [0.1, -0.3, 0.6, 0, 0, 0, 1]},
        "operator": "kept"}
HEADER = "t,x,y,z,qx,qy,qz,qw,fingers"


def write_pair(tmp_path, rows, meta=META, header=HEADER, name="d"):
    csv_path = tmp_path / f"{name}.csv"
    csv_path.write_text(header + "\n" + "\n".join(rows) + "\n")
    (tmp_path / f"{name}.json").write_text(json.dumps(meta) if isinstance(meta, dict) else meta)
    return csv_path


def good_rows(n=20):
    return [f"{0.1 * i:.1f},{0.3 + 0.01 * i},0.1,0.2,0,0,0,1,{min(1.0, 0.05 * i)}" for i in range(n)]


def test_read_roundtrip_keeps_metadata_and_optional_columns(tmp_path):
    rows = [r + f",{0.1 * i},grasp" for i, r in enumerate(good_rows())]
    path = write_pair(tmp_path, rows, header=HEADER + ",q1,phase")
    demo = read_demonstration(path)
    assert demo.task == "drink water" and demo.phrases == ("drink", "i am thirsty")
    assert demo.meta["operator"] == "kept"
    assert set(demo.objects) == {"bottle", "mouth"}
    assert demo.n_samples == 20 and demo.phase[0] == "grasp"
    np.testing.assert_allclose(demo.extra["q1"], 0.1 * np.arange(20))
    out = write_demonstration(demo, tmp_path / "copy" / "d2.csv")
    again = read_demonstration(out)
    np.testing.assert_array_equal(again.pose, demo.pose)
    np.testing.assert_array_equal(again.extra["q1"], demo.extra["q1"])
    assert again.phase == demo.phase and again.meta == demo.meta


@pytest.mark.parametrize("header,rows,needle", [
    ("t,x,y,z,qx,qy,qz,qw", ["0,0,0,0,0,0,0,1"] * 3, "missing column(s) fingers"),
    (HEADER + ",wrist", [r + ",1" for r in good_rows(3)], "unknown column(s) wrist"),
    (HEADER, good_rows(3)[:2] + ["0.2,0.3,0.1,,0,0,0,1,0"], "line 4, column 'z'"),
    (HEADER, good_rows(3)[:2] + ["0.2,0.3,0.1,abc,0,0,0,1,0"], "line 4, column 'z'"),
    (HEADER, good_rows(3)[:2] + ["0.2,0.3,0.1,nan,0,0,0,1,0"], "line 4, column 'z'"),
    (HEADER, good_rows(3) + ["0.1,0.3,0.1,0.2,0,0,0,1,0"], "line 5: column 't' must increase"),
    (HEADER, good_rows(3) + ["0.5,0.3,0.1,0.2,0,0,0,2,0"], "line 5: quaternion"),
    (HEADER, good_rows(3) + ["0.5,0.3,0.1,0.2,0,0,0,1,1.5"], "line 5: column 'fingers'"),
    (HEADER, good_rows(1), "at least 2 samples"),
])
def test_bad_csv_is_an_error_naming_file_line_column(tmp_path, header, rows, needle):
    path = write_pair(tmp_path, rows, header=header)
    with pytest.raises(ValueError) as e:
        read_demonstration(path)
    assert needle in str(e.value) and "d.csv" in str(e.value)


@pytest.mark.parametrize("meta,needle", [
    ("{not json", "not valid JSON"),
    ({"phrases": []}, "key 'task'"),
    ({"task": "x", "phrases": "drink"}, "key 'phrases'"),
    ({"task": "x", "objects": {"bottle": [1, 2, 3]}}, "objects.bottle: must be a list of 7"),
    ({"task": "x", "objects": {"bottle": [0, 0, 0, 0, 0, 0, 3]}}, "objects.bottle: quaternion"),
    ({"task": "x", "objects": {"robot": [0, 0, 0, 0, 0, 0, 1]}}, "'robot' is the name"),
    ({"task": "x", "objects": [1]}, "key 'objects'"),
])
def test_bad_metadata_is_an_error_naming_the_key(tmp_path, meta, needle):
    path = write_pair(tmp_path, good_rows(), meta=meta)
    with pytest.raises(ValueError) as e:
        read_demonstration(path)
    assert needle in str(e.value) and "d.json" in str(e.value)


def test_missing_metadata_file_and_empty_directory(tmp_path):
    (tmp_path / "a.csv").write_text(HEADER + "\n" + "\n".join(good_rows()) + "\n")
    with pytest.raises(ValueError, match="a.json is missing"):
        read_demonstration_dir(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="holds no demonstration"):
        read_demonstration_dir(empty)
    with pytest.raises(ValueError, match="not a directory"):
        read_demonstration_dir(tmp_path / "nope")


def _demo(t, quats, fingers=None):
    n = t.shape[0]
    pose = np.column_stack([np.linspace(0, 1, n), np.zeros(n), np.zeros(n), quats])
    return Demonstration("d", t, pose, np.zeros(n) if fingers is None else fingers, "task")


def test_resample_uniform_grid_slerp_and_sign_continuity():
    t = np.array([0.0, 0.03, 0.5, 1.0, 1.27])
    rot = Rotation.from_euler("z", np.array([0.0, 0.05, 0.6, 1.2, 1.5])[:, None])
    q = rot.as_quat()
    q[2] *= -1   # a sign flip in the input: the same orientation
    demo = _demo(t, q)
    r = resample(demo, 10.0)
    np.testing.assert_allclose(r.t, np.arange(13) / 10.0)
    np.testing.assert_allclose(r.pose[:, 0], np.interp(r.t, t, demo.pose[:, 0]))
    yaw = Rotation.from_quat(r.pose[:, 3:7]).as_euler("xyz")[:, 2]
    assert np.all(np.diff(yaw) > 0)
    assert np.all(np.sum(r.pose[1:, 3:7] * r.pose[:-1, 3:7], axis=1) > 0)
    with pytest.raises(ValueError, match="rate_hz"):
        resample(demo, 0.0)


def test_orientation_vector_is_continuous_through_pi():
    angles = np.linspace(2.8, 3.5, 50)       # crosses pi about z
    q = Rotation.from_euler("z", angles[:, None]).as_quat()
    v = orientation_vector(q, np.array([0, 0, 0, 1.0]))
    assert np.max(np.abs(np.diff(v, axis=0))) < 0.05
    np.testing.assert_allclose(np.linalg.norm(v, axis=1)[[0, -1]], [2.8, 3.5], atol=1e-9)
    demo = _demo(np.linspace(0, 1, 50), q)
    ch = segmentation_channels(demo, np.array([0, 0, 0, 1.0]))
    assert ch.shape == (50, 7)


def test_writer_refuses_bad_rows_and_existing_files(tmp_path):
    path = tmp_path / "rec.csv"
    with DemonstrationWriter(path, META) as w:
        w.append({"t": 0.0, "x": 0.1, "y": 0, "z": 0, "qx": 0, "qy": 0, "qz": 0, "qw": 1, "fingers": 0})
        with pytest.raises(ValueError, match="does not increase"):
            w.append([0.0, 0.1, 0, 0, 0, 0, 0, 1, 0])
        with pytest.raises(ValueError, match="finite"):
            w.append([0.1, float("nan"), 0, 0, 0, 0, 0, 1, 0])
        with pytest.raises(ValueError, match="9 columns"):
            w.append([0.1, 0.1])
        with pytest.raises(ValueError, match="quaternion"):
            w.append([0.1, 0.1, 0, 0, 0, 0, 0, 0.5, 0])
        w.append([0.1, 0.1, 0, 0, 0, 0, 0, 1, 0])
    assert read_demonstration(path).n_samples == 2
    with pytest.raises(ValueError, match="never overwritten"):
        DemonstrationWriter(path, META)
    with pytest.raises(ValueError, match="key 'task'"):
        DemonstrationWriter(tmp_path / "other.csv", {"objects": {}})
    assert not (tmp_path / "other.csv").exists()


def test_writer_crash_loses_at_most_the_last_second(tmp_path):
    """A recorder SIGKILLed mid-recording leaves a readable demonstration missing at most the last second."""
    path = tmp_path / "rec.csv"
    script = textwrap.dedent(f"""
        import sys, time
        from learning.demonstrations import DemonstrationWriter
        w = DemonstrationWriter({str(path)!r}, {META!r}, flush_interval_s=1.0)
        i = 0
        while True:
            w.append([i * 0.01, 0.3, 0.1, 0.2, 0, 0, 0, 1, 0.0])
            if i == 250:
                print("ready", flush=True)
            i += 1
            time.sleep(0.002)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    demo = read_demonstration(path)    # whole lines only: no partial row
    # 2.5 s of data (251 rows) were appended before the kill; unflushed data never exceeds 1 s (100 rows)
    assert demo.n_samples >= 151
    assert path.read_text().endswith("\n")


def test_segmentation_channel_groups_in_the_order_given():
    from learning.demonstrations import channel_names

    t = np.linspace(0.0, 2.0, 21)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (21, 1))
    demo = Demonstration("d", t, np.column_stack([0.3 * t, np.zeros(21), 0.1 + 0.0 * t, q]), np.linspace(0, 1, 21),
                         "task", objects={"bottle": np.array([0.5, 0.2, 0.0, 0, 0, 0, 1.0])})
    groups = ("velocity", "fingers", "relative:bottle")
    ch = segmentation_channels(demo, np.array([0, 0, 0, 1.0]), groups)
    assert channel_names(groups) == ("vx", "vy", "vz", "fingers", "dx_bottle", "dy_bottle", "dz_bottle")
    assert ch.shape == (21, 7)
    np.testing.assert_allclose(ch[:, 0], 0.3)                      # the hand's speed along x, m/s
    np.testing.assert_allclose(ch[:, 3], demo.fingers)
    np.testing.assert_allclose(ch[:, 4:], demo.pose[:, :3] - [0.5, 0.2, 0.0])
    default = segmentation_channels(demo, np.array([0, 0, 0, 1.0]))
    assert channel_names() == ("x", "y", "z", "rx", "ry", "rz", "fingers") and default.shape == (21, 7)


@pytest.mark.parametrize("groups,message", [((), "at least one group"), (("speed",), "unknown group 'speed'"),
                                            (("fingers", "fingers"), "given twice"),
                                            (("relative:",), "unknown group 'relative:'")])
def test_unknown_channel_groups_are_refused(groups, message):
    from learning.demonstrations import check_channels

    with pytest.raises(ValueError, match=message):
        check_channels(groups)


def test_the_torque_channels_are_the_recorded_joint_torques_and_need_them():
    from learning.demonstrations import channel_names

    t = np.linspace(0.0, 1.0, 11)
    tau = {f"tau{i}": np.sin(t * i) for i in range(1, 7)}
    demo = Demonstration("d", t, np.column_stack([0.3 * t, np.zeros(11), np.zeros(11),
                                                  np.tile([0.0, 0.0, 0.0, 1.0], (11, 1))]), np.zeros(11), "task",
                         extra=tau)
    ch = segmentation_channels(demo, np.array([0, 0, 0, 1.0]), ("position", "torque"))
    assert channel_names(("torque",)) == tuple(tau) and ch.shape == (11, 9)
    np.testing.assert_allclose(ch[:, 3:], np.column_stack(list(tau.values())))
    with pytest.raises(ValueError, match="d: channel group 'torque' needs the columns tau1..tau6"):
        segmentation_channels(replace(demo, extra={}), np.array([0, 0, 0, 1.0]), ("torque",))


def test_a_relative_channel_needs_its_object():
    demo = _demo(np.linspace(0, 1, 5), np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)))
    with pytest.raises(ValueError, match="d: channel group 'relative:cup' needs the object 'cup'"):
        segmentation_channels(demo, np.array([0, 0, 0, 1.0]), ("position", "relative:cup"))


def test_a_stored_demonstration_is_parsed_from_its_text_and_errors_name_it(tmp_path):
    from learning.library import StoredDemonstration
    from learning.skills import parse_stored

    rows = good_rows()
    csv_text = HEADER + "\n" + "\n".join(rows) + "\n"
    demo, = parse_stored([StoredDemonstration("kept", "drink water", csv_text, json.dumps(META))])
    assert demo.name == "kept" and demo.n_samples == 20 and demo.source == ""
    assert demo.pose.tobytes() == read_demonstration(write_pair(tmp_path, rows)).pose.tobytes()
    bad = HEADER + "\n" + "\n".join(rows[:2] + ["0.2,0.3,0.1,abc,0,0,0,1,0"]) + "\n"
    with pytest.raises(ValueError, match=r"^stored demonstration 'kept': csv: line 4, column 'z'"):
        parse_stored([StoredDemonstration("kept", "drink water", bad, json.dumps(META))])
    with pytest.raises(ValueError, match=r"^stored demonstration 'kept': metadata: line 1, column 2"):
        parse_stored([StoredDemonstration("kept", "drink water", csv_text, "{nope")])


def _moves_with_a_pause(pause_s=2.0, rate=10.0):
    """Rest, a 0.2 m move along x, a pause, the same move again from where the first ended, fingers closing."""
    from learning.segmentation.synthetic import minimum_jerk

    a, b, c = np.array([0.3, 0.1, 0.2]), np.array([0.5, 0.1, 0.2]), np.array([0.7, 0.1, 0.2])
    n_move, n_pause = int(2.0 * rate), int(pause_s * rate)
    pos = np.vstack([np.repeat(a[None], 5, 0), minimum_jerk(a, b, n_move + 1)[1:], np.repeat(b[None], n_pause, 0),
                     minimum_jerk(b, c, n_move + 1)[1:], np.repeat(c[None], 5, 0)])
    n = pos.shape[0]
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (n, 1))
    return Demonstration(name="p", t=np.arange(n) / rate, pose=np.hstack([pos, quat]), fingers=np.zeros(n),
                         task="t", phrases=("t",), objects={}), n_move, n_pause


def test_still_samples_are_found_and_take_the_label_of_the_move_they_end():
    from learning.demonstrations import StillRule, fill_still_labels, moving_samples

    demo, n_move, n_pause = _moves_with_a_pause()
    moving = moving_samples(demo, StillRule())
    # the rests and the pause are still; each minimum-jerk move is moving but for its slow first and last steps
    assert not moving[:5].any() and not moving[5 + n_move:5 + n_move + n_pause].any() and not moving[-5:].any()
    assert moving[5 + 2:5 + n_move - 2].all() and moving[5 + n_move + n_pause + 2:-5 - 2].all()
    runs = np.concatenate([[1], np.flatnonzero(np.diff(moving.astype(int)) == 1) + 1])
    labels = fill_still_labels(np.cumsum(np.isin(np.flatnonzero(moving), runs)), moving)
    assert labels[0] == labels[5 + n_move // 2] == labels[5 + n_move + n_pause - 1] == 1   # the pause: move 1's
    assert labels[-1] == 2
    # a finger change alone is a motion; a demonstration still throughout keeps every sample
    closing = Demonstration(name="f", t=demo.t, pose=np.tile(demo.pose[:1], (demo.n_samples, 1)),
                            fingers=np.clip((demo.t - 1.0) / 1.0, 0.0, 1.0), task="t", phrases=("t",), objects={})
    assert moving_samples(closing, StillRule())[12:19].all()
    still = Demonstration(name="s", t=demo.t, pose=np.tile(demo.pose[:1], (demo.n_samples, 1)),
                          fingers=np.zeros(demo.n_samples), task="t", phrases=("t",), objects={})
    assert moving_samples(still, StillRule()).all()
    with pytest.raises(ValueError, match="3 labels for 2 moving samples"):
        fill_still_labels(np.zeros(3, int), np.array([True, False, True]))
