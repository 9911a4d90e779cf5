"""The controller service behind `wmra serve`: it owns the arm, runs the control loop, serves the zenoh API.

Start-up order: driver (connect, never moves), safety limits, control loop (mode `disconnected`, then `idle`
once the driver reports a healthy state), zenoh (router mode, loopback unless remote access is enabled), the
planner process, telemetry, one garbage collection and a freeze of the start-up heap, the loop's thread, then
READY=1 to systemd. Shutdown (SIGTERM): STOPPING=1, the loop brings the arm to rest and the driver stops it (a
last `stopping` state, then `disconnected` with its `mode` event), every pending query gets an error reply, zenoh
closes, the planner and telemetry processes end. Paths that cannot work are refused before the arm is connected.

Threads: the control loop has its own; zenoh calls the handlers below on its own threads; they parse, validate
and hand over to the loop (never blocking it). Planning (learning.planner, IK of the whole plan, ruckig) runs in a
separate process (`controller.planning.PlanningProcess`); rerun logging in another (`controller.telemetry`).
"""

from __future__ import annotations

import gc
import itertools
import logging
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from controller import safety
from controller.api import messages as msg
from controller.api.keys import ArmKeys
from controller.api.session import config_dict, open_session, raise_transmit_priority, settings_from_config, subscribe
from controller.api.keypoints import parse_keypoints_request
from controller.errors import WmraError
from controller.keypoint_teacher import KeypointTeacher
from controller.loop import ControlLoop
from controller.loop_settings import LoopSettings
from controller.trajectory import JointTrajectory
from controller.notify import Notifier
from controller.objects import ObjectPoses
from controller.recorder import Recorder
from controller.rejections import Counters
from drivers.base import ArmDriver

log = logging.getLogger("wmra.service")
SWITCH_INTERVAL_S = 0.0005


def jacobian_for(info) -> Any:
    if info.model != "j2n6s300":
        raise ValueError(f"no kinematic model for arm model {info.model!r} (wmra knows j2n6s300)")
    from drivers.jaco.kinematics import jacobian

    return jacobian


class ControllerService:
    def __init__(self, config, driver: ArmDriver, *, listen: list[str] | None = None, arm: str | None = None,
                 rrd: str | None = None, viewer: str | None = None, planner: Any = None,
                 telemetry: bool | None = None) -> None:
        self.config = config
        self.driver = driver
        s = config.settings
        self.keys = ArmKeys(arm or s.zenoh.arm)
        self.listen = list(listen if listen is not None else s.zenoh.listen)
        # --rrd FILE (or [telemetry] rrd) is that file; else a new one per start in [telemetry] rrd_dir; "" none
        self.rrd = s.telemetry.rrd if rrd is None else rrd
        self._rrd_per_run = rrd is None and not self.rrd and bool(s.telemetry.rrd_dir)
        self.viewer = s.telemetry.viewer if viewer is None else viewer
        self.telemetry_enabled = s.telemetry.enabled if telemetry is None else telemetry
        self.counters = Counters()
        self.objects: ObjectPoses | None = None
        self._planner = planner
        self._owns_planner = planner is None
        self._telemetry = None
        self.session = None
        self._declared: list[Any] = []
        self._events = None
        self._state_pub = None
        self._event_seq = itertools.count()
        self.notifier = Notifier()
        self.recorder = Recorder(Path(s.teleop.recordings_dir))
        self.loop: ControlLoop | None = None
        self._stopped = threading.Event()
        self._pending: dict[str, tuple] = {}  # deferred queries (srv/task waiting on its plan, srv/resume), by key
        self._pending_lock = threading.Lock()
        self._scores = None                    # SceneScores where the arm is simulated in one of the demo's scenes

    # ----- life cycle ---------------------------------------------------------------------------------------

    def start(self) -> None:
        # A thread that wants the GIL waits at most this long for another to hand it over (the default 5 ms
        # would cost the control loop half a period whenever a zenoh callback holds it).
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        # Refuse a bad endpoint or remote-access setting before touching the arm.
        s = self.config.settings
        settings = settings_from_config(s.zenoh, "service", listen=self.listen)
        config_dict(settings)
        self._check_paths()
        self.driver.connect()
        info = self.driver.info
        limits = safety.limits_from_config(s.safety, info, s.control.rate_hz)
        self.objects = ObjectPoses(self.driver, s.safety.mouth_m)
        self.loop = ControlLoop(self.driver, limits, LoopSettings.from_config(self.config), jacobian_for(info),
                                publish_state=self._publish_state, publish_event=self._publish_event,
                                record_sample=self.recorder.sample, on_recording_end=self._recording_ended,
                                on_tick=self.notifier.tick)
        self._update_mouth()
        self.keypoints = KeypointTeacher(self.loop, self.recorder, self.objects.known,
                                         {"arm": info.model, "rate_hz": s.control.rate_hz})
        if "world" in info.capabilities:   # a simulated arm in one of the demo's scenes: scored as the demo does
            from controller.scene_score import SceneScores

            self._scores = SceneScores(self.driver, s.sim.scene)
        try:
            self.session = open_session(settings)
        except Exception as e:  # zenoh.ZError: the port is taken, a certificate is unreadable, ...
            raise WmraError(f"zenoh: cannot open the service's session on {', '.join(self.listen)}: "
                            f"{str(e).split(' at /')[0]}") from None
        self._declare()
        if self._planner is None:
            from controller.planning import PlanningProcess
            from controller.trajectory import PlanSettings

            self._planner = PlanningProcess(PlanSettings.from_config(self.config), limits)
        self._planner.start()
        if self.telemetry_enabled and (self.rrd or self.viewer):
            from controller.telemetry import TelemetryProcess

            local = self._telemetry_endpoint()
            if local:
                self._telemetry = TelemetryProcess(local, self.keys.arm, self.rrd, self.viewer)
                self._telemetry.start()
            else:
                log.warning("telemetry off: the service listens on no tcp/127.0.0.1 endpoint")
        # What the request handlers import on first use, imported now so that it is frozen below.
        import learning.library  # noqa: F401  (srv/tasks)

        # A full collection of the start-up heap (80 000 objects) holds the GIL for 34-117 ms (docs/benchmarks.md,
        # "Controller service"): one falling in a replay would cost the loop several periods, and a stop
        # as long. So collect once now, before the loop runs, and freeze what is left: later collections walk only
        # the objects made after start-up. `close` unfreezes it.
        gc.collect()
        gc.freeze()
        self.loop.start()
        transmit_priority = s.control.transmit_realtime_priority
        if transmit_priority > 0:
            threading.Thread(target=raise_transmit_priority, args=(transmit_priority, self._stopped),
                             name="wmra-transmit-priority", daemon=True).start()
        self.notifier.ready(f"arm {self.keys.arm} on {', '.join(self.listen)}")
        log.info("wmra serve: arm %s (%s, driver %s) on %s", self.keys.arm, info.model, self.driver.name,
                 ", ".join(self.listen))

    def close(self, reason: str = "closed") -> None:
        """Stop the arm first (to rest, mode `stopping`, then `disconnected` as the last state, with its event),
        answer every pending query with an error, then release zenoh, the planner, telemetry and the driver."""
        if self._stopped.is_set():
            return
        started = time.monotonic()
        self._stopped.set()
        self.notifier.stopping()
        why = f"service shutting down ({reason})"
        if self.loop is not None:
            self.loop.shut_down(why)
        self._answer_pending(why)
        info = self.recorder.stop()
        if info is not None:  # the loop's stop ended it; whichever closed it, subscribers hear of it
            self._publish_event("recording_stopped", path=str(info.path), rows=info.rows, reason=why)
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._declared.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        if self._telemetry is not None:
            self._telemetry.stop()  # it can receive nothing more: it closes its recording meanwhile
        if self._planner is not None and self._owns_planner:
            self._planner.close()
        self.driver.disconnect()
        if self._telemetry is not None:
            self._telemetry.close(TELEMETRY_CLOSE_S)
        if self._planner is not None and self._owns_planner:
            self._planner.kill_leftovers()
        self.notifier.close()
        # What start-up froze can be collected again once the service is gone (a process that starts services one
        # after another, as the tests do, would otherwise keep every closed one).
        gc.unfreeze()
        if self.loop is not None:  # (a start refused before the arm was connected says only why)
            log.info("wmra serve: closed in %.2f s", time.monotonic() - started)

    def _check_paths(self) -> None:
        """Refuse, before the arm is connected, the files the service could not use: an unwritable recordings
        directory or telemetry .rrd file, an existing [replay] library that is not a wmra library (a missing one is
        fine: tasks are then refused, each with the reason). Without a fixed .rrd, this is where the start takes its
        new one in [telemetry] rrd_dir (`rrd_for_run`)."""
        self.recorder.check()
        if self.telemetry_enabled and self._telemetry_endpoint():
            from controller.telemetry import check_rrd, rrd_for_run

            if self._rrd_per_run:
                t = self.config.settings.telemetry
                self.rrd = str(rrd_for_run(t.rrd_dir, t.keep_rrd))
            check_rrd(self.rrd)
        library = Path(self.config.settings.replay.library)
        if library.exists():
            from learning.library import Library, LibraryError

            try:
                Library.open(library).close()  # reads the header and schema; never writes
            except LibraryError as e:
                raise WmraError(f"[replay] library: {e}") from None

    def _telemetry_endpoint(self) -> str | None:
        """The telemetry process is a local client: it needs a loopback endpoint among those listened on."""
        return next((e for e in self.listen if e.startswith("tcp/127.0.0.1:")), None)

    def _hold_query(self, key: str, query, **fields: Any) -> None:
        """Keep a deferred query until its answer (or the service's close, replying an error with `fields`)
        takes it."""
        with self._pending_lock:
            if self._stopped.is_set():
                raise RuntimeError("the service is shutting down")
            self._pending[key] = (query, fields)

    def _take_query(self, key: str):
        with self._pending_lock:
            query, _ = self._pending.pop(key, (None, None))
            return query

    def _answer_pending(self, error: str) -> None:
        with self._pending_lock:
            pending, self._pending = self._pending, {}
        for query, fields in pending.values():
            _reply(query, msg.reply_error(error, **fields))

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._stopped.wait(timeout_s)

    def __enter__(self) -> "ControllerService":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- zenoh --------------------------------------------------------------------------------------------

    def _declare(self) -> None:
        s, k = self.session, self.keys
        self._state_pub = s.declare_publisher(k.state)
        self._events = s.declare_publisher(k.events)
        self._declared += [self._state_pub, self._events]
        # Each callback only parses and hands over (a mailbox, an event, a lock held for a dict update): short
        # enough to run on zenoh's receive thread, which saves a thread wake-up on the way to a stop.
        self._declared.append(subscribe(s, k.joystick, self._on_joystick))
        self._declared.append(subscribe(s, k.stop, self._on_stop))
        self._declared.append(subscribe(s, k.estop, self._on_estop))
        self._declared.append(subscribe(s, k.objects, self._on_objects))
        self._declared.append(subscribe(s, k.client_tokens, self._on_liveliness, liveliness=True))
        handlers = {"resume": self._srv_resume, "task": self._srv_task, "record": self._srv_record,
                    "tasks": self._srv_tasks, "status": self._srv_status, "keypoints": self._srv_keypoints}
        for name, handler in handlers.items():
            self._declared.append(s.declare_queryable(k.srv(name), self._query_handler(name, handler)))

    def _publish_state(self, state: msg.StateMessage) -> None:
        if self._state_pub is not None and self.config.settings.control.publish_state:
            self._state_pub.put(state.encode())

    def _publish_event(self, kind: str, **fields: Any) -> None:
        if self._events is None:
            return
        if kind in ("task_finished", "task_failed") and self._scores is not None:
            score = self._scores.end(fields.get("run"))
            if score is not None and self._stopped.is_set():
                score.cancel()       # shutting down: the event goes out now, without the figures
            elif score is not None:  # the world is read off the loop's thread, then the event goes out
                threading.Thread(target=lambda: self._publish_event(kind, **fields, scene=score.finish()),
                                 name="wmra-scene-score-end", daemon=True).start()
                return
        try:
            self._events.put(msg.event(kind, time.time(), **fields))
        except Exception:  # noqa: BLE001 - an event that cannot be sent must not stop whoever sent it
            log.exception("event publish failed")

    @staticmethod
    def _payload(sample_or_query) -> bytes:
        payload = sample_or_query.payload
        return b"" if payload is None else payload.to_bytes()

    def _on_joystick(self, sample) -> None:
        key = "cmd/joystick"
        self.counters.got(key)
        try:
            command = msg.parse_joystick(self._payload(sample), time.time(),
                                         self.config.settings.control.joystick_timeout_ms / 1000.0)
            self.loop.offer_joystick(command)
        except msg.MessageError as e:
            self.counters.reject(key, e)
        except Exception as e:  # noqa: BLE001 - counted and logged (rate-limited), never raised into zenoh
            self.counters.failed(key, e)

    def _on_stop(self, sample) -> None:
        # Any payload stops: a stop never waits on a well-formed message.
        self.counters.got("cmd/stop")
        self.loop.request_stop("cmd/stop")

    def _on_estop(self, sample) -> None:
        self.counters.got("cmd/estop")
        self.loop.request_estop("cmd/estop")

    def _on_objects(self, sample) -> None:
        key = "objects"
        self.counters.got(key)
        try:
            update = msg.parse_objects(self._payload(sample))
            self.objects.update(update.objects)
            self._update_mouth()
        except msg.MessageError as e:
            self.counters.reject(key, e)
        except Exception as e:  # noqa: BLE001 - counted and logged (rate-limited), never raised into zenoh
            self.counters.failed(key, e)

    def _on_liveliness(self, sample) -> None:
        import zenoh

        try:
            client = self.keys.client_id_of(str(sample.key_expr))
            if client is not None and sample.kind == zenoh.SampleKind.DELETE:
                log.info("joystick client %s lost its liveliness token", client)
                self.loop.client_lost(client)
        except Exception as e:  # noqa: BLE001 - counted and logged (rate-limited), never raised into zenoh
            self.counters.failed("liveliness", e)

    def _query_handler(self, name: str, handler):
        key = f"srv/{name}"

        def on_query(query) -> None:
            self.counters.got(key)
            reply = self._reply_of(key, lambda: handler(query, self._payload(query)))
            if reply is not _DEFERRED:   # else the handler replies later (and drops the query then)
                _reply(query, reply)

        return on_query

    def _reply_of(self, key: str, work):
        """The reply to a query: its fields as reply_ok, or the refusal or bug `work` raised as reply_error, counted
        under `key`; _DEFERRED passes through."""
        try:
            fields = work()
            return fields if fields is _DEFERRED else msg.reply_ok(**fields)
        except (msg.MessageError, ValueError, RuntimeError, TimeoutError) as e:
            self.counters.reject(key, e)
            return msg.reply_error(str(e))
        except Exception as e:  # noqa: BLE001 - a bug answers with an error, never kills the service
            self.counters.failed(key, e)
            return msg.reply_error(f"internal error: {type(e).__name__}: {e}")

    # ----- queryables ---------------------------------------------------------------------------------------

    def _srv_resume(self, query, payload: bytes):
        """The driver's reconnect takes up to a second: it runs on a thread of its own, so that neither the loop
        nor zenoh's thread (which may carry the next stop) waits for it."""
        msg.parse_empty_request(payload, "srv/resume")
        return self._answer_later("resume", query, self.loop.resume)

    def _answer_later(self, name: str, query, work) -> object:
        """Run `work` on a thread of its own and answer `query` with its result then (_DEFERRED for now)."""
        key = f"{name}-{uuid.uuid4().hex[:12]}"
        self._hold_query(key, query)

        def run() -> None:
            reply = self._reply_of(f"srv/{name}", work)
            query_now = self._take_query(key)
            if query_now is not None:  # else answered already: the service is shutting down
                _reply(query_now, reply)

        threading.Thread(target=run, name=f"wmra-{name}", daemon=True).start()
        return _DEFERRED

    def _srv_keypoints(self, query, payload: bytes):
        """add, list and clear answer at once; a follow is planned (up to a second) on a thread of its own."""
        request = parse_keypoints_request(payload)
        if request.action != "follow":
            return self.keypoints.handle(request)
        return self._answer_later("keypoints", query, lambda: self.keypoints.follow(request))

    def _srv_status(self, query, payload: bytes) -> dict:
        msg.parse_empty_request(payload, "srv/status")
        info = self.driver.info
        limits = self.loop.limits
        known = self.objects.known()   # one look at the world for both fields
        objects = {k: [float(x) for x in v] for k, v in known.items()}
        return {"mode": self.loop.mode.value, "arm": self.keys.arm, "model": info.model, "driver": self.driver.name,
                "loop": self.loop.timing(), "messages": self.counters.as_dict(), "objects": objects,
                "object_sources": self.objects.sources(known),
                "owner": self.loop.owner, "run": self.loop.run_id, "task": self.loop.task,
                "recording": str(self.recorder.path) if self.recorder.active else None,
                "safety": {"joint_speed_deg_s": np.degrees(limits.speed_rad_s).round(3).tolist(),
                           "ee_speed_max_m_s": limits.ee_speed_m_s, "face_speed_max_m_s": limits.face_speed_m_s,
                           "face_radius_m": limits.face_radius_m,
                           "mouth_m": None if self.loop.mouth_m is None else self.loop.mouth_m.tolist()}}

    def _srv_tasks(self, query, payload: bytes) -> dict:
        msg.parse_empty_request(payload, "srv/tasks")
        return {"tasks": self._planner.list_tasks()}

    def _srv_record(self, query, payload: bytes) -> dict:
        request = msg.parse_record_request(payload)
        if request.action == "stop":
            if not self.recorder.active:
                raise RuntimeError("no recording is running")
            self.loop.call(self.loop.end_recording)
            info = self.recorder.stop()
            if info is None:
                raise RuntimeError("no recording is running")
            self._publish_event("recording_stopped", path=str(info.path), rows=info.rows, reason="srv/record stop")
            return {"path": str(info.path), "rows": info.rows}
        if self.recorder.active:
            raise RuntimeError(f"a recording is already running ({self.recorder.path}): stop it first")
        if self.loop.mode.value not in ("idle", "teaching"):
            raise RuntimeError(f"cannot start recording in mode '{self.loop.mode.value}' (possible in idle, "
                               f"teaching)")
        objects = dict(request.objects) or self.objects.known()
        path = self.recorder.start(request.task, request.phrases, objects,
                                   {"arm": self.driver.info.model, "rate_hz": self.config.settings.control.rate_hz},
                                   name=request.name, torques=self.loop.state.tau_nm is not None)
        try:
            self.loop.call(lambda: self.loop.begin_recording(str(path)))
        except Exception:
            self.recorder.stop()
            raise
        self._publish_event("recording_started", path=str(path), task=request.task)
        return {"path": str(path)}

    def _recording_ended(self, reason: str) -> None:
        # Called on the loop thread: closing joins the writer thread, so do it elsewhere.
        def close() -> None:
            info = self.recorder.stop()
            if info is not None:
                self._publish_event("recording_stopped", path=str(info.path), rows=info.rows, reason=reason)
        threading.Thread(target=close, name="wmra-recorder-close", daemon=True).start()

    def _srv_task(self, query, payload: bytes):
        request = msg.parse_task_request(payload)
        objects = self.objects.known()
        objects.update(request.objects)
        run_id = uuid.uuid4().hex[:12]
        self.loop.call(lambda: self.loop.begin_task(run_id, request.instruction))
        state = self.loop.state
        log.info("task %r (run %s): planning", request.instruction, run_id)

        def planned(trajectory: JointTrajectory | None, error: str | None) -> None:
            if self._take_query(run_id) is None:
                return  # answered already: the service is shutting down
            try:
                if error is not None:
                    self.loop.call(lambda: self.loop.fail_task(run_id, error))
                    _reply(query, msg.reply_error(error, run=run_id))
                    return
                self.loop.call(lambda: self.loop.start_trajectory(trajectory))
                if self._scores is not None:
                    self._scores.begin(run_id, lambda: self.loop.run_id == run_id)
                _reply(query, msg.reply_ok(run=run_id, task=trajectory.task,
                                           duration_s=float(trajectory.t_s[-1])))
            except Exception as e:  # noqa: BLE001 - the reply carries it
                _reply(query, msg.reply_error(str(e), run=run_id))

        self._hold_query(run_id, query, run=run_id)
        try:
            self._planner.submit(run_id, request.instruction, objects, np.asarray(state.q_rad, float),
                                 np.asarray(state.ee_pose, float),
                                 float(np.mean(state.fingers)) if len(state.fingers) else 0.0, planned)
        except Exception as e:  # noqa: BLE001 - the run must not stay in `replaying` without a planner
            self._take_query(run_id)  # the handler answers it
            error = f"planner unavailable: {e}"
            self.loop.call(lambda: self.loop.fail_task(run_id, error))
            raise RuntimeError(error) from None
        return _DEFERRED

    def _update_mouth(self) -> None:
        mouth = self.objects.mouth_m()
        if self.loop is not None and mouth is not None:
            self.loop.mouth_m = mouth


_DEFERRED = object()
TELEMETRY_CLOSE_S = 1.0   # the telemetry process's time to close its .rrd (tens of ms) before it is ended


def _reply(query, payload: bytes) -> None:
    try:
        query.reply(query.key_expr, payload)
    except Exception:  # noqa: BLE001 - the asker may be gone
        log.debug("reply to %s failed", query.key_expr, exc_info=True)
    finally:
        try:
            query.drop()
        except Exception:  # noqa: BLE001
            pass
