"""Following key points: a teacher's key points (controller.keypoints) streamed as a replay is, in their own mode.
Joystick input or a stop preempts it; what it reports and records names the key point being followed."""

from __future__ import annotations

import numpy as np

from controller.modes import Mode
from controller.motions.motion import Jacobian
from controller.motions.replay import ReplayMotion
from drivers.base import ArmState


class KeypointMotion(ReplayMotion):
    """`start(trajectory)` as a replay (controller.keypoints.follow_trajectory gives it); `phase` is the label of
    the key point it moves to or holds at, for the recording."""

    modes = frozenset({Mode.FOLLOWING})
    event_prefix = "follow"

    def __init__(self, run: str, n_keypoints: int, recording: str | None, period_s: float, command_hold_s: float,
                 tracking_gain_1_s: float) -> None:
        super().__init__(run, "", period_s, command_hold_s, tracking_gain_1_s)
        self.task = None                 # no task: the state says none (its run is the follow's)
        self.n_keypoints = n_keypoints
        self.recording = recording
        self.phase: str | None = None

    def report(self) -> dict:
        fields = super().report()
        fields.pop("task", None)
        fields.update(keypoints=self.n_keypoints, **({"recording": self.recording} if self.recording else {}))
        return fields

    def target(self, state: ArmState, now: float, jacobian: Jacobian) -> tuple[np.ndarray, np.ndarray | None]:
        dq, fingers = super().target(state, now, jacobian)
        self.primitive = None            # no learned primitive: the teacher's own points
        labels = self.trajectory.label if self.trajectory is not None else None
        if labels:
            self.phase = labels[min(self.row, len(labels) - 1)]
        return dq, fingers
