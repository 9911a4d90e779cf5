"""The Python client (controller.api.client.ArmClient) as a user's script uses it, against the real service on the
simulated arm over zenoh on loopback: state, jogging, key points, recording, a refusal, e-stop and resume."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from test_service import planner, running  # noqa: E402,F401  (fixtures)

from controller.api.client import ArmClient, ServiceError  # noqa: E402
from controller.config import parse_config_text  # noqa: E402


def test_a_script_jogs_teaches_key_points_records_and_stops(running):
    service, _, endpoint = running
    with ArmClient.connect(endpoint, config=parse_config_text("")) as arm:
        start = arm.wait_for(lambda s: s.mode == "idle")
        arm.jog_for(0.6, linear=(0.0, 0.03, 0.0))
        moved = arm.wait_for(lambda s: s.pose[1] - start.pose[1] > 0.005, 3.0)
        assert moved.mode == "teaching"
        arm.wait_for(lambda s: s.mode == "idle", 5.0)   # zeros, then the joystick timeout: at rest
        path = arm.record_start("wave", ["say hello"], name="api-1")
        assert path.endswith("/api-1.csv")
        point = arm.keypoints_add(label="back")
        assert point["index"] == 1 and arm.keypoints()[0]["label"] == "back"
        arm.record_stop()
        here = np.array(arm.state.pose)
        up = here.copy()
        up[2] += 0.03
        from controller.keypoints import KeyPoint

        started = arm.follow([KeyPoint(up, 0.0, label="up")], speed=1.0, record_task="lift")
        done = arm.wait_event("follow_finished", started["duration_s"] * 3 + 10.0, run=started["run"])
        assert done["keypoints"] == 1 and done["recording"] == started["recording"]
        assert abs(arm.state.pose[2] - up[2]) < 0.01
        with pytest.raises(ServiceError, match="task library .* does not exist"):   # the refusal, in words
            arm.task("make coffee")
        arm.estop()
        arm.wait_for(lambda s: s.mode == "estopped", 2.0)
        assert arm.resume() == "idle" and arm.keypoints_clear() == 1
        assert arm.status()["mode"] == "idle"
