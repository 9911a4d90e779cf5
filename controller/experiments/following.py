"""The arm follows the teacher's key points (`controller.experiments.teacher`) on the service's own path, as
`wmra keypoints follow --record` does: `controller.keypoints.follow_trajectory` plans the ruckig moves within the
safety profile, the control loop streams them in mode `following` through its one safety filter, and the service's
recorder writes what the simulated arm measured, each key point's label as the `phase`. The settings are the
packaged defaults (the `[safety]` profile a new arm has) and the clock is the simulator's batch clock.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from controller.experiments.scenes import ExperimentScene
from controller.keypoints import KeyPoint

FOLLOW_SPEED = 1.0                  # the follow's speed where a key point gives none (the teacher's always do)
# A teacher's recording's mode changes and the recorder's close: the demo's summary has what matters.
QUIET_LOGGERS = ("wmra.loop", "wmra.recorder")


@contextmanager
def _quiet():
    loggers = [logging.getLogger(name) for name in QUIET_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(lg.getEffectiveLevel(), logging.WARNING))
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


@dataclass(frozen=True)
class RecordedDemonstration:
    path: str                           # the CSV written
    n_samples: int
    duration_s: float                   # the follow's, as the task monitor sampled it (the recording's)
    outcome: dict                       # the task monitor's verdict on what the arm really did


def record_demonstration(scene: ExperimentScene, spot_xy_m: tuple[float, float], keypoints: Sequence[KeyPoint],
                         csv_path: str | Path, name: str) -> RecordedDemonstration:
    """Run one demonstration on a fresh simulated arm (batch clock) with the objects at `spot_xy_m`, from home,
    and record it to `csv_path` (which must not exist): the service's columns and `phase`; the JSON gives the task,
    its phrases and the object poses at the start (base frame). ReplayError where the key points cannot be
    followed (controller.keypoints names the point)."""
    from controller.config import load_config
    from controller.experiments.scene_arm import SceneArm
    from controller.experiments.scenes import object_poses_base
    from controller.experiments.scoring import TaskMonitor
    from controller.keypoints import follow_trajectory
    from controller.modes import Mode
    from controller.recorder import Recorder

    csv_path = Path(csv_path)
    recorder = Recorder(csv_path.parent)
    try:
        with _quiet(), SceneArm(scene, spot_xy_m, load_config(None), record_sample=recorder.sample) as arm:
            loop = arm.loop
            arm.step()                                   # disconnected -> idle
            state = loop.state
            trajectory = follow_trajectory(keypoints, np.asarray(state.q_rad, float), float(np.mean(state.fingers)),
                                           arm.limits, FOLLOW_SPEED, f"teacher-{name}", mouth_m=loop.mouth_m)
            recorder.start(scene.task, tuple(scene.phrases), object_poses_base(scene, spot_xy_m),
                           {"recorded_by": "wmra keypoints follow",
                            "source": f"simulated teacher, {scene.name} scene, bottle spot {name}"},
                           name=csv_path.stem, phases=True)
            loop.begin_follow(trajectory, len(keypoints), str(csv_path))
            monitor = TaskMonitor(scene.task, arm.driver.timing.control_period_s)
            arm.run(Mode.FOLLOWING, monitor)
            info = recorder.stop()
            outcome = arm.verdict(monitor)
            failures = [e.get("error") for e in arm.events if e["event"] == "follow_failed"]
            if failures or loop.mode is not Mode.IDLE:
                outcome = {**outcome, "success": False,
                           "follow": failures[0] if failures else f"ended in mode '{loop.mode.value}'"}
        return RecordedDemonstration(str(csv_path), info.rows if info else 0, float(outcome["duration_s"]), outcome)
    finally:
        recorder.stop()
