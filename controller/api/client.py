"""A small Python client of `wmra serve`: the arm's state and events, jogging, stop and e-stop, tasks, recordings
and key points, over the service's zenoh API (controller.api.messages). `wmra joystick`, `wmra say`, `wmra record`
and `wmra keypoints` are built on it; a script of your own is as short as they are:

    from controller.api.client import ArmClient

    with ArmClient.connect("tcp/127.0.0.1:7447") as arm:
        arm.wait_for(lambda s: s.mode == "idle")
        arm.jog_for(1.0, linear=(0.0, 0.02, 0.0))      # 2 cm/s along y for a second, then the arm comes to rest
        arm.keypoints_add(label="here")
        run = arm.task("drink water")["run"]
        print(arm.wait_event("task_finished", 180.0, run=run))

Every reply of the service is a dict of its fields; a refusal raises ServiceError with the service's one line.
While jogging the client holds a liveliness token, so the service stops the arm if this process dies.
"""

from __future__ import annotations

import json
import os
import threading
import time
import uuid
from typing import Any, Callable, Sequence

import numpy as np

from controller.api import messages as msg
from controller.api.keys import ArmKeys
from controller.errors import WmraError

JOG_HZ = 20.0          # how often jog_for repeats its command (the service wants 10 Hz or faster)


class ServiceError(WmraError):
    """The service refused a request; the message is its reason."""


class ArmClient:
    def __init__(self, session, arm: str = "jaco", client_id: str | None = None, own_session: bool = False) -> None:
        from controller.api.session import subscribe

        self.session = session
        self.keys = ArmKeys(arm)
        self.client_id = client_id or f"client-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._own_session = own_session
        self._lock = threading.Lock()
        self._state: msg.StateMessage | None = None
        self._events: list[dict] = []
        self._token = session.liveliness().declare_token(self.keys.client_token(self.client_id))
        self._subs = [subscribe(session, self.keys.state, self._on_state),
                      subscribe(session, self.keys.events, self._on_event)]

    @classmethod
    def connect(cls, endpoint: str | None = None, arm: str | None = None, config=None,
                client_id: str | None = None) -> "ArmClient":
        """A client session to `endpoint` (default the configuration's) with the configuration's zenoh settings
        (TLS and login where remote access is configured)."""
        from controller.api.session import open_session, settings_from_config
        from controller.config import load_config

        config = config or load_config(None)
        zenoh = config.settings.zenoh
        session = open_session(settings_from_config(zenoh, "client", connect=[endpoint] if endpoint else None))
        return cls(session, arm or zenoh.arm, client_id, own_session=True)

    # ----- what the service publishes -------------------------------------------------------------------------
    def _on_state(self, sample) -> None:
        try:
            state = msg.parse_state(sample.payload.to_bytes())
        except msg.MessageError:
            return
        with self._lock:
            self._state = state

    def _on_event(self, sample) -> None:
        try:
            event = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self._events.append(event)
            del self._events[:-1000]

    @property
    def state(self) -> msg.StateMessage | None:
        """The latest state (None before the first arrives)."""
        with self._lock:
            return self._state

    def wait_for(self, predicate: Callable[[msg.StateMessage], bool], timeout_s: float = 5.0) -> msg.StateMessage:
        """The first state for which `predicate` holds; TimeoutError after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state
            if state is not None and predicate(state):
                return state
            time.sleep(0.005)
        raise TimeoutError(f"no such state within {timeout_s:g} s (mode: {self.state.mode if self.state else None})")

    def events(self, kind: str | None = None) -> list[dict]:
        """The events received so far (the latest 1000), of one kind if given."""
        with self._lock:
            return [e for e in self._events if kind is None or e.get("event") == kind]

    def wait_event(self, kind: str, timeout_s: float = 5.0, run: str | None = None) -> dict:
        """The latest event of `kind` (of that run, if given), waiting up to `timeout_s`; TimeoutError else."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = [e for e in self.events(kind) if run is None or e.get("run") == run]
            if found:
                return found[-1]
            time.sleep(0.01)
        raise TimeoutError(f"no {kind} event within {timeout_s:g} s")

    # ----- motion ---------------------------------------------------------------------------------------------
    def jog(self, linear: Sequence[float] = (0.0, 0.0, 0.0), angular: Sequence[float] = (0.0, 0.0, 0.0),
            fingers: float = 0.0) -> None:
        """One joystick command: m/s and rad/s about the base frame's axes, fingers 1/s (+ closes). The service
        holds it for its joystick timeout (200 ms): repeat it, or use jog_for."""
        command = msg.JoystickCommand(np.asarray(linear, float), np.asarray(angular, float), float(fingers),
                                      time.time(), self.client_id)
        self.session.put(self.keys.joystick, command.encode())

    def jog_for(self, seconds: float, **twist: Any) -> None:
        """Jog for `seconds` at JOG_HZ, then send zeros (the arm comes to rest)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.jog(**twist)
            time.sleep(1.0 / JOG_HZ)
        self.jog()

    def stop(self) -> None:
        """A soft stop (cmd/stop): any motion decelerates to rest."""
        self.session.put(self.keys.stop, msg.encode({}))

    def estop(self) -> None:
        """The emergency stop (latched until resume)."""
        self.session.put(self.keys.estop, msg.encode({}))

    # ----- queryables -----------------------------------------------------------------------------------------
    def ask(self, service: str, payload: bytes, timeout_s: float = 5.0) -> dict:
        """One of the service's queryables: its reply's fields, or ServiceError with its reason."""
        from controller.api.session import ask_service

        reply = ask_service(self.session, self.keys.srv(service), payload, timeout_s)
        if not reply["ok"]:
            raise ServiceError(reply["error"])
        return {k: v for k, v in reply.items() if k not in ("ok", "v")}

    def resume(self) -> str:
        """Leave estopped or fault for idle (never moves); the mode after."""
        return self.ask("resume", msg.encode({}), 10.0).get("mode", "")

    def status(self) -> dict:
        return self.ask("status", msg.encode({}))

    def tasks(self) -> list[dict]:
        """The library's tasks: name, phrases, objects, primitives."""
        return self.ask("tasks", msg.encode({}))["tasks"]

    def task(self, instruction: str, objects: dict | None = None, timeout_s: float = 65.0) -> dict:
        """Plan and start a task (its name or a phrase); returns run, task, duration_s once it has started."""
        return self.ask("task", msg.TaskRequest(instruction, objects or {}).encode(), timeout_s)

    def record_start(self, task: str, phrases: Sequence[str] = (), name: str | None = None) -> str:
        """Start recording a demonstration of `task`; the recording's path."""
        return self.ask("record", msg.RecordRequest("start", task, tuple(phrases), name=name).encode())["path"]

    def record_stop(self) -> dict:
        """Stop the recording: its path and rows."""
        return self.ask("record", msg.RecordRequest("stop").encode())

    def keypoints_add(self, label: str = "", hold_s: float = 0.0, speed: float | None = None, through: bool = False,
                      straight: bool = False) -> dict:
        """Store the arm's current hand pose and fingers as a key point (`through`: a via point the follow passes
        without stopping; `straight`: reached along a straight line): its index and the point."""
        from controller.api.keypoints import KeypointsRequest

        request = KeypointsRequest("add", label, hold_s, speed, through=through, straight=straight)
        return self.ask("keypoints", request.encode())

    def keypoints(self) -> list[dict]:
        from controller.api.keypoints import KeypointsRequest

        return self.ask("keypoints", KeypointsRequest("list").encode())["keypoints"]

    def keypoints_clear(self) -> int:
        from controller.api.keypoints import KeypointsRequest

        return self.ask("keypoints", KeypointsRequest("clear").encode())["cleared"]

    def follow(self, keypoints: Sequence | None = None, speed: float | None = None, record_task: str | None = None,
               record_name: str | None = None, phrases: Sequence[str] = ()) -> dict:
        """Follow the stored key points, or `keypoints` (controller.keypoints.KeyPoint), optionally recorded as a
        demonstration of `record_task`; run, duration_s, keypoints (and recording) once it has started."""
        from controller.api.keypoints import FollowRecording, KeypointsRequest

        record = FollowRecording(record_task, tuple(phrases), record_name) if record_task else None
        request = KeypointsRequest("follow", speed=speed, keypoints=tuple(keypoints or ()), record=record)
        return self.ask("keypoints", request.encode(), 15.0)

    # ----- life cycle -----------------------------------------------------------------------------------------
    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._token.undeclare()
        if self._own_session:
            self.session.close()

    def __enter__(self) -> "ArmClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
