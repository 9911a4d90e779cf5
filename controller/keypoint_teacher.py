"""The service's key points (`srv/keypoints`): a teacher moves the arm with the joystick and stores its pose and
fingers as key points, then has the arm follow them (controller.keypoints plans, KeypointMotion streams, through
the one safety filter), optionally recording the motion as a demonstration with each key point's label as its
`phase`."""

from __future__ import annotations

import logging
import threading
import uuid
from typing import Any, Callable

import numpy as np

from controller.api.keypoints import DEFAULT_SPEED, KeypointsRequest
from controller.keypoints import KeyPoint, follow_trajectory
from controller.modes import ACCEPTS_TASK
from controller.trajectory import ReplayError

log = logging.getLogger("wmra.keypoints")


class KeypointTeacher:
    def __init__(self, loop, recorder, known_objects: Callable[[], dict], recording_meta: dict) -> None:
        self.loop = loop
        self.recorder = recorder
        self.known_objects = known_objects
        self.recording_meta = dict(recording_meta)
        self._points: list[KeyPoint] = []
        self._lock = threading.Lock()

    def handle(self, request: KeypointsRequest) -> dict[str, Any]:
        """add, list, clear (quick); follow plans first (up to a second): call it off zenoh's thread."""
        if request.action == "add":
            return self.add(request)
        if request.action == "list":
            with self._lock:
                return {"keypoints": [k.to_dict() for k in self._points]}
        if request.action == "clear":
            with self._lock:
                n, self._points = len(self._points), []
            return {"cleared": n}
        return self.follow(request)

    def add(self, request: KeypointsRequest) -> dict[str, Any]:
        state = self.loop.state
        if state is None or len(state.fingers) == 0:
            raise RuntimeError("no arm state yet: the arm is not connected")
        point = KeyPoint(np.asarray(state.ee_pose, float).copy(), float(np.clip(np.mean(state.fingers), 0.0, 1.0)),
                         request.hold_s, request.speed, request.label, request.through, request.straight)
        with self._lock:
            self._points.append(point)
            n = len(self._points)
        return {"index": n, "keypoint": point.to_dict()}

    def follow(self, request: KeypointsRequest) -> dict[str, Any]:
        with self._lock:
            points = list(request.keypoints) or list(self._points)
        if not points:
            raise RuntimeError("no key points to follow: add some (wmra keypoints add) or give a file")
        if self.loop.mode not in ACCEPTS_TASK:   # before planning; the loop checks again when it starts
            raise RuntimeError(f"cannot follow key points in mode '{self.loop.mode.value}' (possible in idle, "
                               f"teaching)")
        if request.record is not None and self.recorder.active:
            raise RuntimeError(f"a recording is already running ({self.recorder.path}): stop it first")
        state = self.loop.state
        run = f"follow-{uuid.uuid4().hex[:12]}"
        try:
            trajectory = follow_trajectory(points, np.asarray(state.q_rad, float), float(np.mean(state.fingers)),
                                           self.loop.limits, request.speed or DEFAULT_SPEED, run,
                                           mouth_m=self.loop.mouth_m)
        except ReplayError as e:
            raise RuntimeError(f"cannot follow the key points: {e}") from None
        path = None
        if request.record is not None:
            r = request.record
            path = self.recorder.start(r.task, r.phrases, self.known_objects(),
                                       {**self.recording_meta, "recorded_by": "wmra keypoints follow"},
                                       name=r.name, phases=True, torques=state.tau_nm is not None)
        try:
            reply = self.loop.call(lambda: self.loop.begin_follow(trajectory, len(points),
                                                                 str(path) if path else None))
        except Exception:
            if path is not None:
                self.recorder.stop()
            raise
        if path is not None:
            self.loop.publish_event("recording_started", path=str(path), task=request.record.task)
        log.info("following %d key points (%.1f s)%s", len(points), reply["duration_s"],
                 f", recording to {path}" if path else "")
        return {**reply, "keypoints": len(points), **({"recording": str(path)} if path else {})}
