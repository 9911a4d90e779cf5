"""Key points on the service (`wmra keypoints`): stored from the arm's pose, followed within the safety profile in
mode 'following', recorded as a demonstration with the labels as phases, preempted by the joystick, bad key points
refused in one line. The real service on the simulated arm, the real zenoh (loopback), the real CLI."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from test_service import Client, free_port, planner, running  # noqa: E402,F401  (planner, running: fixtures)
from test_service_clients import wmra  # noqa: E402

from controller.api import messages as msg  # noqa: E402
from controller.api.keypoints import KeypointsRequest  # noqa: E402
from controller.keypoints import KeyPoint  # noqa: E402


def test_key_points_are_followed_within_the_safety_profile_and_recorded(running, tmp_path):
    service, client, endpoint = running
    start = np.array(client.state.pose)
    added = wmra("keypoints", "add", "--label", "start", "--connect", endpoint, "--json")
    assert added.returncode == 0, added.stderr
    stored = json.loads(added.stdout)
    assert stored["index"] == 1 and np.allclose(stored["keypoint"]["pose"], start, atol=1e-3)
    up = start.copy()
    up[2] += 0.04
    aside = up.copy()
    aside[1] += 0.04
    points = [{"pose": up.tolist(), "fingers": 0.0, "label": "lift"},
              {"pose": up.tolist(), "fingers": 0.6, "hold_s": 0.3, "label": "close"},
              {"pose": aside.tolist(), "fingers": 0.6, "speed": 1.0, "label": "carry", "straight": True}]
    file = tmp_path / "points.json"
    file.write_text(json.dumps(points))
    follow = wmra("keypoints", "follow", "--file", str(file), "--speed", "1.0", "--record", "kp-1", "--task", "lift",
                  "--phrase", "lift it", "--connect", endpoint, "--json")
    assert follow.returncode == 0, follow.stderr
    reply = json.loads(follow.stdout)
    assert reply["keypoints"] == 3 and reply["recording"].endswith("/kp-1.csv") and reply["duration_s"] > 1.0
    following = client.wait_for(lambda s: s.mode == "following", 2.0)
    assert following.run == reply["run"] and following.task is None and following.primitive is None
    done = client.wait_event("follow_finished", reply["duration_s"] * 3 + 10.0)
    assert done["keypoints"] == 3 and done["max_path_error_m"] < 0.02
    client.wait_for(lambda s: s.mode == "idle" and s.recording is None, 3.0)
    assert np.linalg.norm(np.array(client.state.pose[:3]) - aside[:3]) < 0.01
    stopped = client.wait_event("recording_stopped", 5.0)
    from learning.demonstrations import read_demonstration

    demo = read_demonstration(stopped["path"])
    assert demo.task == "lift" and demo.phrases == ("lift it",)
    assert all(np.all(np.isfinite(demo.extra[f"tau{i}"])) for i in range(1, 7))   # the simulated arm's torques
    phases = [p for p in dict.fromkeys(demo.phase) if p]
    assert phases == ["lift", "close", "carry"]
    # the arm kept within the safety profile the service reports (measured from the recorded joint angles)
    safety = client.query("status")["safety"]
    q = np.column_stack([demo.extra[f"q{i}"] for i in range(1, 7)])
    speed = np.abs(np.diff(q, axis=0)) / np.diff(demo.t)[:, None]
    assert np.all(speed.max(axis=0) <= np.radians(safety["joint_speed_deg_s"]) * 1.1)
    hand = np.linalg.norm(np.diff(demo.pose[:, :3], axis=0), axis=1) / np.diff(demo.t)
    assert hand.max() <= safety["ee_speed_max_m_s"] * 1.1
    assert demo.fingers[-1] > 0.4 and demo.fingers[0] < 0.1   # the fingers closed on the way
    via = wmra("keypoints", "add", "--through", "--straight", "--label", "via", "--connect", endpoint, "--json")
    assert via.returncode == 0 and json.loads(via.stdout)["keypoint"]["through"] is True, via.stderr
    listed = wmra("keypoints", "list", "--connect", endpoint)
    assert listed.returncode == 0 and "'start'" in listed.stdout, listed.stdout
    assert "hold 0 s, through, straight, 'via'" in listed.stdout, listed.stdout
    cleared = wmra("keypoints", "clear", "--connect", endpoint)
    assert cleared.returncode == 0 and "cleared 2 key points" in cleared.stdout


def test_the_joystick_preempts_a_follow_and_bad_key_points_are_refused(running, tmp_path):
    service, client, endpoint = running
    none = wmra("keypoints", "follow", "--connect", endpoint)
    assert none.returncode != 0 and "no key points to follow" in none.stderr, none.stderr
    far = np.array(client.state.pose)
    far[0] += 2.0
    reply = client.query("keypoints", KeypointsRequest("follow", keypoints=(KeyPoint(far, 0.0),)).encode())
    assert not reply["ok"] and "key point 1" in reply["error"] and "reach" in reply["error"], reply
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"pose": [0.3, 0.0, 0.3, 0, 0, 0, 1], "fingers": 1.5}]))
    refused = wmra("keypoints", "follow", "--file", str(bad), "--connect", endpoint)
    assert refused.returncode != 0 and f"{bad}: key point 1: field 'fingers'" in refused.stderr, refused.stderr
    assert "does not take --file" in wmra("keypoints", "add", "--file", str(bad), "--connect", endpoint).stderr
    assert not client.query("keypoints", msg.encode({"action": "list", "speed": 2}))["ok"]
    # a long follow, preempted by the joystick: teaching, the follow failed with the reason, no motion left
    slow = np.array(client.state.pose)
    slow[2] += 0.06
    follow = client.query("keypoints", msg.encode({"action": "follow", "speed": 0.2, "keypoints": [
        {"pose": slow.tolist(), "fingers": 0.0, "hold_s": 5.0}]}), timeout_s=10.0)
    assert follow["ok"], follow
    client.wait_for(lambda s: s.mode == "following", 2.0)
    time.sleep(0.5)
    client.stream(0.3, linear=(0.0, 0.02, 0.0))
    client.wait_for(lambda s: s.mode == "teaching", 2.0)
    failed = client.wait_event("follow_failed", 2.0)
    assert "preempted by the joystick" in failed["error"] and failed["run"] == follow["run"]
