"""The recorder: states from the loop become a demonstration in the library's format, written by an I/O thread
with learning.demonstrations.DemonstrationWriter; a killed process loses at most the last second."""

import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from controller.recorder import COLUMNS, Recorder, file_stem, row_from_state
from drivers.base import ArmState, ControlMode
from learning.demonstrations import read_demonstration

POSE = np.array([0.3, -0.2, 0.5, 0.0, 0.0, 0.6, 0.8])


def state(stamp, seq=0, x=0.3, fingers=(0.2, 0.2, 0.3)):
    pose = POSE.copy()
    pose[0] = x
    return ArmState(stamp_s=stamp, seq=seq, q_rad=np.arange(6) * 0.1, dq_rad_s=np.zeros(6), ee_pose=pose,
                    fingers=np.array(fingers), mode=ControlMode.JOINT_VELOCITY)


def test_row_has_the_demonstration_columns():
    row = row_from_state(state(101.5), 100.0)
    assert len(row) == len(COLUMNS) and COLUMNS[:9] == ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "fingers")
    values = dict(zip(COLUMNS, row))
    assert values["t"] == 1.5 and values["x"] == 0.3 and np.isclose(values["fingers"], 0.7 / 3)
    assert values["finger3"] == 0.3 and np.isclose(values["q6"], 0.5)
    nan_state = state(101.0)
    nan_state.ee_pose[1] = np.nan
    assert row_from_state(nan_state, 100.0) is None


def test_joint_torques_are_recorded_where_the_arm_reports_them(tmp_path):
    recorder = Recorder(tmp_path / "rec")
    path = recorder.start("wave", (), {}, torques=True)
    tau = np.array([0.5, -3.5, 6.5, -1.5, -0.25, 0.0])
    for k in range(20):
        s = state(1000.0 + k * 0.01, k, x=0.3 + k * 0.001)
        recorder.sample(ArmState(**{**s.__dict__, "tau_nm": tau + k * 0.01}) if k != 7 else s)  # one without
    info = recorder.stop()
    assert info.rows == 19 and info.dropped == 1
    demo = read_demonstration(path)
    np.testing.assert_allclose(demo.extra["tau3"], 6.5 + np.delete(np.arange(20), 7) * 0.01)
    assert row_from_state(state(101.0), 100.0, torques=False) is not None


def test_file_names_are_slugs_with_the_start_time():
    stem = file_stem("Drink water, please!", time.mktime((2026, 12, 13, 1, 2, 3, 0, 0, -1)))
    assert stem == "drink-water-please-20261213-010203"


def test_recording_round_trip(tmp_path):
    recorder = Recorder(tmp_path / "rec")
    objects = {"bottle": np.array([0.25, -0.25, 0.0, 0, 0, 0, 1.0])}
    path = recorder.start("drink water", ("drink",), objects, {"arm": "j2n6s300"})
    assert path.with_suffix(".json").exists()  # the side file exists from the first moment
    for k in range(150):
        recorder.sample(state(1000.0 + k * 0.01, k, x=0.3 + k * 0.001))
        if k % 10 == 0:
            recorder.sample(state(1000.0 + k * 0.01, k))  # the same reading twice is not a new sample
    info = recorder.stop()
    assert info.rows == 150 and info.dropped == 15 and not recorder.active
    demo = read_demonstration(path)
    assert demo.task == "drink water" and demo.phrases == ("drink",) and np.allclose(demo.objects["bottle"][:3],
                                                                                      [0.25, -0.25, 0.0])
    assert demo.n_samples == 150 and np.isclose(demo.duration_s, 1.49)
    assert np.isclose(demo.pose[-1, 0], 0.3 + 0.149)
    assert demo.meta["arm"] == "j2n6s300" and demo.meta["recorded_by"] == "wmra serve"
    assert np.allclose(demo.extra["q6"], 0.5) and np.allclose(demo.extra["finger3"], 0.3)
    second = recorder.start("drink water", (), {})
    assert second != path  # never overwritten
    recorder.stop()
    recorder.start("a", (), {})
    with pytest.raises(ValueError, match="already running"):
        recorder.start("b", (), {})
    recorder.stop()


def test_a_killed_recording_loses_at_most_the_last_second(tmp_path):
    script = textwrap.dedent(f"""
        import os, signal, time
        import numpy as np
        from controller.recorder import Recorder
        from drivers.base import ArmState, ControlMode
        rec = Recorder({str(tmp_path)!r})
        path = rec.start("pour", (), {{}})
        print(path, flush=True)
        for k in range(250):
            rec.sample(ArmState(stamp_s=k * 0.01, seq=k, q_rad=np.zeros(6), dq_rad_s=np.zeros(6),
                                ee_pose=np.array([0.3, 0, 0.5, 0, 0, 0, 1.0]), fingers=np.zeros(3),
                                mode=ControlMode.IDLE))
        while rec.rows < 250:
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -9
    path = proc.stdout.strip()
    demo = read_demonstration(path)
    assert demo.t[-1] >= 2.49 - 1.0  # at most the last second is lost
    with open(path) as f:
        assert f.read().endswith("\n")  # never half a line


def test_a_new_rrd_per_run_never_reuses_a_name_and_keeps_the_newest(tmp_path):
    import os

    from controller.errors import WmraError
    from controller.telemetry import rrd_for_run

    folder = tmp_path / "telemetry"
    (folder).mkdir()
    (folder / "notes.txt").write_text("mine")
    paths = []
    for k in range(5):
        p = rrd_for_run(folder, keep=3, now=1_700_000_000.0)   # the same second every time
        os.utime(p, (1000.0 + k, 1000.0 + k))
        paths.append(p)
    assert len(set(paths)) == 5 and paths[0].name.startswith("wmra-") and paths[1].name.endswith("-2.rrd")
    assert sorted(folder.glob("wmra-*.rrd")) == sorted(paths[2:])          # the three newest remain
    assert (folder / "notes.txt").read_text() == "mine"                   # nothing else is touched
    blocker = tmp_path / "a file"
    blocker.write_text("")
    with pytest.raises(WmraError, match=r"\[telemetry\] rrd_dir .*a file: is not a directory"):
        rrd_for_run(blocker, keep=3)
