"""The 100 Hz control loop: read the state, take the one pending command, filter it, send it, publish.

It runs in its own thread and does nothing CPU-heavy: planning, IK of whole plans and file writing happen
elsewhere (another process, or an I/O thread fed through a queue), because a CPU-bound Python thread delays a
sleep-paced loop by about 5 ms (docs/reference.md, section 6). It is paced by absolute deadlines
(`controller.pacing`).

Inputs arrive from other threads through three doors, all cheap and non-blocking for the caller:
- `offer_joystick`: a size-one mailbox; a newer command replaces an unread one (stale commands are dropped,
  never queued), and the loop keeps the last one it read until the joystick timeout.
- `request_stop` / `request_estop`: flags that also wake the loop at once. The e-stop sends zero and tells the
  driver to stop before anything else; a soft stop runs one extra period straight away, so the first
  decelerating command does not wait for the next period.
- `submit`: a request (resume, record, replay, ...) executed by the loop between periods, with a reply.

What moves the arm is one motion object at a time (`controller.motions`: the joystick, a replay); the loop asks it
for its target each period, in the modes it runs in, and sends that through `controller.safety.filter_velocity`.
Every state change goes through `controller.modes`; recording observes the published state.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from controller import safety
from controller.api.messages import JoystickCommand, StateMessage
from controller.modes import (ACCEPTS_JOYSTICK, ACCEPTS_RECORD_START, ACCEPTS_TASK, Event, Mode, ModeMachine,
                              Transition, TransitionError)
from controller.motions.joystick import JoystickInput, JoystickMotion
from controller.motions.motion import Motion
from controller.motions.replay import ReplayMotion
from controller.inbox import Request
from controller.output import FilteredOutput
from controller.pacing import DeadlinePacer, PeriodLog, use_realtime_priority
from controller.trajectory import JointTrajectory, wrap_angle
from drivers.base import ArmDriver, ArmState, StopKind

log = logging.getLogger("wmra.loop")

@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 100.0
    joystick_timeout_s: float = 0.2
    stopped_speed_rad_s: float = math.radians(0.5)
    teleop_damping: float = 0.03
    preempt_linear_m_s: float = 0.01
    preempt_angular_rad_s: float = 0.05
    preempt_fingers_1_s: float = 0.05
    tracking_gain_1_s: float = 4.0
    replay_start_tolerance_rad: float = 0.05
    realtime_priority: int = 0   # SCHED_FIFO priority of the loop thread; 0: normal scheduling
    spin_max_s: float = 0.0      # cap of the learned wake margin spun before each deadline; 0: sleep only

    def __post_init__(self) -> None:
        # Bounded: the spin takes a CPU that the service's other threads (zenoh's, the planner's result thread) need
        # on a small machine, so at least three quarters of every period stay free of it.
        quarter_period_s = 0.25 / self.rate_hz
        if not 0.0 <= self.spin_max_s <= quarter_period_s:
            raise ValueError(f"[control] spin_max_ms must be between 0 and a quarter of the period "
                             f"({quarter_period_s * 1e3:g} ms at {self.rate_hz:g} Hz), got {self.spin_max_s * 1e3:g}")

    @classmethod
    def from_config(cls, config) -> "LoopSettings":
        c, t, r = config.settings.control, config.settings.teleop, config.settings.replay
        return cls(rate_hz=float(c.rate_hz), joystick_timeout_s=float(c.joystick_timeout_ms) / 1000.0,
                   stopped_speed_rad_s=math.radians(float(c.stopped_speed_deg_s)),
                   teleop_damping=float(t.damping), preempt_linear_m_s=float(t.preempt_linear_m_s),
                   preempt_angular_rad_s=float(t.preempt_angular_rad_s),
                   preempt_fingers_1_s=float(t.preempt_fingers_1_s),
                   tracking_gain_1_s=float(r.tracking_gain_1_s),
                   realtime_priority=int(c.realtime_priority),
                   spin_max_s=float(c.spin_max_ms) / 1000.0)


@dataclass
class LoopStats:
    periods: int = 0
    wakeups_for_estop: int = 0
    wakeups_for_stop: int = 0
    driver_errors: int = 0
    stops: int = 0          # e-stops and faults handled: a resume under way is refused when this changes


class ControlLoop:
    """The loop; `start` runs it in a thread, `stop` ends it (sending zero and stopping the arm first)."""

    def __init__(self, driver: ArmDriver, limits: safety.SafetyLimits, settings: LoopSettings,
                 jacobian: Callable[[np.ndarray], np.ndarray], *,
                 publish_state: Callable[[StateMessage], None] | None = None,
                 publish_event: Callable[..., None] | None = None,
                 record_sample: Callable[[ArmState, dict], None] | None = None,
                 on_recording_end: Callable[[str], None] | None = None,
                 on_tick: Callable[[], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.driver = driver
        self.limits = limits
        self.settings = settings
        self.jacobian = jacobian
        self.publish_state = publish_state
        self.publish_event = publish_event or (lambda kind, **fields: None)
        self.record_sample = record_sample
        self.on_recording_end = on_recording_end
        self.on_tick = on_tick
        self.clock = clock
        self.period_s = 1.0 / settings.rate_hz
        self.modes = ModeMachine()
        self.mouth_m: np.ndarray | None = None     # replaced atomically by the service
        self.stats = LoopStats()
        self.pacer = DeadlinePacer(self.period_s, settings.spin_max_s, self._serve_wake, clock)
        self.periods = PeriodLog(self.period_s)
        self._joystick = JoystickInput(settings.joystick_timeout_s, (settings.preempt_linear_m_s,
                                       settings.preempt_angular_rad_s, settings.preempt_fingers_1_s), clock)
        self._requests: queue.SimpleQueue[Request] = queue.SimpleQueue()
        self._stop_reason: str | None = None
        self._estop_reason: str | None = None
        self._shutdown_reason: str | None = None    # set once by `shut_down`; the loop then never leaves stopping
        self._shutting_down = False                 # loop thread: the shutdown's soft stop was made
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        # Loop-thread state.
        self.output = FilteredOutput(driver, limits)
        self._jacobian: np.ndarray | None = None
        self._motion: Motion | None = None
        # How long the driver goes on with the last velocity command when no new one comes: the most a late period
        # can have moved the arm along a replay.
        self._command_hold_s = float(driver.info.command_timeout_s)
        self.recording: str | None = None
        self.state: ArmState | None = None
        self._resuming = False

    # ----- doors for other threads ------------------------------------------------------------------------

    def offer_joystick(self, command: JoystickCommand) -> None:
        self._joystick.offer(command)

    def request_stop(self, reason: str = "stop") -> None:
        self._stop_reason = reason
        self.pacer.wake()

    def request_estop(self, reason: str = "estop") -> None:
        self._estop_reason = reason
        self.pacer.wake()

    def submit(self, action: Callable[[], dict]) -> Request:
        request = Request(action)
        self._requests.put(request)
        return request

    def call(self, action: Callable[[], dict], timeout_s: float = 2.0) -> dict:
        """Run `action` on the loop thread and return its reply."""
        if not self._running.is_set():
            raise RuntimeError("the control loop is not running")
        return self.submit(action).wait(timeout_s)

    def client_lost(self, client_id: str) -> None:
        """A joystick client's liveliness token disappeared: if it owns the motion, stop now."""
        def action() -> dict:
            if self.owner == client_id:
                self._soft_stop_teleop(f"joystick client {client_id} lost")
            return {}
        self.submit(action)

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    @property
    def owner(self) -> str | None:
        """The client id of the joystick that owns the motion, if a joystick drives it."""
        motion = self._motion
        return motion.owner if isinstance(motion, JoystickMotion) else None

    @property
    def run_id(self) -> str | None:
        """The task run in progress (planning or replaying), if any."""
        replay = self._replay()
        return replay.run if replay is not None else None

    @property
    def task(self) -> str | None:
        replay = self._replay()
        return replay.task if replay is not None else None

    def _replay(self) -> ReplayMotion | None:
        return self._motion if isinstance(self._motion, ReplayMotion) else None

    @property
    def primitive(self) -> int | None:
        """The learned primitive the active motion executes."""
        motion = self._motion
        return motion.primitive if motion is not None else None

    # ----- life cycle ---------------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        if self.clock is not time.monotonic:
            raise ValueError("the loop thread paces itself on time.monotonic; a custom clock is for driving tick()")
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="wmra-control", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._running.clear()
        self.pacer.wake()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        try:
            self.driver.stop(StopKind.SOFT)
        except Exception:  # noqa: BLE001 - stop never raises by contract; be sure anyway
            log.exception("driver stop failed")

    def shut_down(self, reason: str, rest_timeout_s: float = 1.0) -> None:
        """End the loop for good (the service is closing): a soft stop brings the arm to rest through the filter in
        mode `stopping` (for at most `rest_timeout_s`), the driver stops it, and `disconnected` is the last state
        published, with its `mode` event. Nothing is accepted meanwhile: `stopping` takes no joystick nor task."""
        if self._thread is not None and self._running.is_set():
            self._shutdown_reason = reason
            self.pacer.wake()
            self._thread.join(rest_timeout_s)
        self.stop()
        # The loop thread has ended (or is stuck in a driver call, where nothing better can be done): from here on
        # this thread owns the mode machine.
        try:
            state = self.driver.read_state()
        except Exception:  # noqa: BLE001 - the last measured state will do
            state = self.state
        self.output.reset()
        self.output.hold(np.zeros_like(self.output.sent))
        self._transition(Event.DISCONNECTED, reason)
        if state is not None:
            self.state = state
            self._publish(state)

    def _run(self) -> None:
        use_realtime_priority(self.settings.realtime_priority)
        deadline = self.clock()
        while self._running.is_set():
            self.tick()
            if not self._running.is_set():
                break
            deadline = self.pacer.next_deadline(deadline)
            self.pacer.wait_until(deadline)

    def _serve_wake(self) -> bool:
        """The pacer was woken: an e-stop is handled now; a stop's first decelerating command goes out now, not at
        the next period (the period schedule itself is kept: drivers hold the latest command, so nothing queues up).
        Returns whether the loop goes on."""
        if self._estop_reason is not None:
            self.stats.wakeups_for_estop += 1
            self._handle_estop()
        elif self._stop_reason is not None or (self._shutdown_reason is not None and not self._shutting_down):
            self.stats.wakeups_for_stop += 1
            self.tick(extra=True)
        return self._running.is_set()

    # ----- one period ---------------------------------------------------------------------------------------

    def tick(self, extra: bool = False) -> None:
        """One control period (`extra`: an out-of-schedule one for a stop, left out of the period statistics)."""
        start = self.clock()
        if not extra:
            self.periods.start(start)
            self.stats.periods += 1

        state = self._read_state()
        if state is None:
            return
        self.state = state
        if self._estop_reason is not None:
            self._handle_estop()
        self._check_faults(state)
        self._run_requests()
        if self._stop_reason is not None:
            reason, self._stop_reason = self._stop_reason, None
            self._soft_stop(reason)
        if self._shutdown_reason is not None:
            self._shut_down_tick()
        self._take_joystick()
        self._watchdog(start)

        self._jacobian = None
        target, fingers = self._target(state, start)
        self._send(state, target, fingers)
        self._publish(state)
        if self.on_tick is not None:
            self.on_tick()
        self.periods.busy(self.clock() - start)

    def _read_state(self) -> ArmState | None:
        try:
            return self.driver.read_state()
        except Exception as e:  # noqa: BLE001 - the contract says it never raises; a driver bug must not kill us
            self.stats.driver_errors += 1
            log.error("driver read_state failed: %s", e)
            self._enter_fault(f"driver read_state failed: {e}")
            return None

    def _transition(self, event: Event, reason: str = "") -> Transition | None:
        try:
            t = self.modes.handle(event, reason)
        except TransitionError:
            return None
        if t.previous is not t.mode:
            log.info("mode %s -> %s (%s)", t.previous.value, t.mode.value, t.reason)
            self.publish_event("mode", mode=t.mode.value, previous=t.previous.value, reason=t.reason)
        return t

    def _check_faults(self, state: ArmState) -> None:
        if state.faults:
            if self.mode not in (Mode.FAULT, Mode.ESTOPPED, Mode.DISCONNECTED):
                self._enter_fault("; ".join(state.faults))
        elif self.mode is Mode.DISCONNECTED:
            self._transition(Event.CONNECTED, "driver connected")

    def _enter_fault(self, reason: str) -> None:
        self.stats.stops += 1
        self._safe_driver_stop(StopKind.QUICK)
        self._end_motion()
        self.output.reset()
        if self.mode is not Mode.FAULT and self.mode is not Mode.ESTOPPED:
            self._transition(Event.FAULT, reason)
            self.publish_event("fault", faults=list(self.state.faults) if self.state else [], reason=reason)

    def _handle_estop(self) -> None:
        reason, self._estop_reason = self._estop_reason, None
        if reason is None:
            return
        self.stats.stops += 1
        # Zero at once, then the driver's own emergency stop (drops any queued trajectory).
        try:
            self.driver.send_joint_velocity(np.zeros_like(self.output.sent))
        except Exception:  # noqa: BLE001
            self.stats.driver_errors += 1
        self._safe_driver_stop(StopKind.EMERGENCY)
        self.output.reset()
        self.output.hold(np.zeros_like(self.output.sent))
        self._end_motion()
        self._transition(Event.ESTOP, reason)
        self.publish_event("estop", reason=reason)

    def _safe_driver_stop(self, kind: StopKind) -> None:
        try:
            self.driver.stop(kind)
        except Exception:  # noqa: BLE001 - stop never raises by contract
            self.stats.driver_errors += 1
            log.exception("driver stop failed")

    def _drop_joystick(self, neutral_needed: bool) -> None:
        """The joystick no longer drives the arm; with `neutral_needed`, a joystick still held must return to
        neutral (or go silent for the timeout) before it moves the arm again."""
        if isinstance(self._motion, JoystickMotion):
            self._motion = None
        if neutral_needed:
            self._joystick.neutral_needed = True

    def _end_motion(self) -> None:
        """Forget every motion: the joystick's, a replay's (no task_done transition: the caller's e-stop or fault
        sets the mode); a recording ends."""
        self._drop_joystick(neutral_needed=True)
        if self._replay() is not None:
            self._finish_replay("cancelled", ok=False, done_event=False)
        self._close_recording("motion ended")

    def _soft_stop(self, reason: str) -> None:
        self._drop_joystick(neutral_needed=True)
        if self.run_id is not None:
            self._finish_replay(f"stopped: {reason}", ok=False, done_event=False)
        self._close_recording(f"stopped: {reason}")
        t = self._transition(Event.STOP, reason)
        if t is not None:
            self.publish_event("stop", reason=reason)

    def _shut_down_tick(self) -> None:
        """The service is ending: one soft stop, then the loop ends once the arm is at rest (`_maybe_stopped`), or
        now where it is not in `stopping` (estopped, fault, disconnected: no motion to bring to rest)."""
        if not self._shutting_down:
            self._shutting_down = True
            self._soft_stop(self._shutdown_reason)
        if self.mode is not Mode.STOPPING:
            self._running.clear()

    def _soft_stop_teleop(self, reason: str) -> None:
        """The watchdog or a lost client: decelerate to rest. Teaching goes to stopping; a recording keeps
        recording (a teacher may pause) with the arm coming to rest."""
        self._drop_joystick(neutral_needed=False)
        self.publish_event("watchdog", reason=reason)
        if self.mode is Mode.TEACHING:
            self._transition(Event.STOP, reason)

    def _run_requests(self) -> None:
        while True:
            try:
                request = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                request.result = request.action()
            except BaseException as e:  # noqa: BLE001 - handed back to the requester
                request.error = e
            request.done.set()

    def _take_joystick(self) -> None:
        mode = self.mode
        taken = self._joystick.take(mode in ACCEPTS_JOYSTICK)
        if taken is None:
            return
        command, arrived, active = taken
        if mode in (Mode.IDLE, Mode.REPLAYING) and not active:
            return  # zeros neither start teaching nor preempt a replay
        if mode is Mode.REPLAYING:
            self._finish_replay("preempted by the joystick", ok=False, done_event=False)
        if mode in (Mode.IDLE, Mode.REPLAYING):
            self._transition(Event.JOYSTICK, "joystick input")
        if not isinstance(self._motion, JoystickMotion):
            self._motion = JoystickMotion(self.settings.teleop_damping, self.period_s)
        self._motion.take(command, arrived)

    def _watchdog(self, now: float) -> None:
        motion = self._motion
        if isinstance(motion, JoystickMotion) and motion.silent_for(now) > self.settings.joystick_timeout_s:
            self._soft_stop_teleop(f"joystick silent for more than {self.settings.joystick_timeout_s * 1e3:.0f} ms")

    # ----- what to send -------------------------------------------------------------------------------------

    def _target(self, state: ArmState, now: float) -> tuple[np.ndarray, np.ndarray | None]:
        motion = self._motion
        if motion is None or self.mode not in motion.modes:
            return np.zeros_like(self.output.sent), None
        dq, fingers = motion.target(state, now, lambda: self._jacobian_at(state))
        if motion.outcome is not None:
            self._finish_replay(motion.outcome.how, ok=motion.outcome.ok)
        return dq, fingers

    def _jacobian_at(self, state: ArmState) -> np.ndarray:
        """The Jacobian at this period's state, computed at most once per period."""
        if self._jacobian is None:
            self._jacobian = self.jacobian(np.asarray(state.q_rad, float))
        return self._jacobian

    def _send(self, state: ArmState, target: np.ndarray, fingers: np.ndarray | None) -> None:
        if self.mode in (Mode.ESTOPPED, Mode.FAULT, Mode.DISCONNECTED):
            self.output.hold(target)
            return
        try:
            self.output.send(state, target, fingers, lambda: self._jacobian_at(state), self.mouth_m)
        except Exception as e:  # noqa: BLE001 - never raises by contract
            self.stats.driver_errors += 1
            self._enter_fault(f"driver send_joint_velocity failed: {e}")
            return
        self._maybe_stopped(state)

    def _maybe_stopped(self, state: ArmState) -> None:
        if self.mode is Mode.STOPPING and self.output.at_rest(state, self.settings.stopped_speed_rad_s):
            if self._shutting_down:
                self._running.clear()  # at rest for good: this period's state, in `stopping`, is the loop's last
            else:
                self._transition(Event.STOPPED, "arm at rest")

    def _publish(self, state: ArmState) -> None:
        if self.publish_state is None:
            return
        if self.record_sample is not None and self.recording is not None:
            self.record_sample(state, {"primitive": self.primitive})
        # Every field is built before `t` is stamped (the loop statistics, once a second, take about 0.5 ms), so
        # `t` is the moment the message leaves the loop: only its encoding and zenoh's delivery follow it.
        fields = dict(
            seq=int(state.seq), mode=self.mode.value, q=_list(state.q_rad), dq=_list(state.dq_rad_s),
            pose=_list(state.ee_pose), fingers=_list(state.fingers), task=self.task, primitive=self.primitive,
            run=self.run_id, recording=self.recording, faults=list(state.faults), cmd=_list(self.output.command),
            sent=_list(self.output.sent), limits=list(self.output.limited),
            loop=self.timing() if self.stats.periods % int(round(self.settings.rate_hz)) == 0 else None)
        message = StateMessage(t=time.time(), **fields)
        try:
            self.publish_state(message)
        except Exception:  # noqa: BLE001 - a publishing failure must not stop the control loop
            log.exception("state publish failed")

    # ----- requests (run on the loop thread through `call`) ---------------------------------------------

    def resume(self, timeout_s: float = 2.0) -> dict:
        """Leave `estopped` or `fault` for `idle`; never moves. Called from a thread other than the loop's: the
        driver's reconnect (a link re-opened, or a simulator started again: 0.1-1 s) runs on the caller's thread
        while the loop goes on publishing. An e-stop or fault that comes meanwhile wins: the resume is refused."""
        if threading.current_thread() is self._thread:
            raise RuntimeError("resume waits on the loop: it is called from another thread")
        on_loop = self.call if self._thread is not None else (lambda action, timeout_s: action())
        ticket = on_loop(self._begin_resume, timeout_s)
        if "note" in ticket:
            return ticket
        try:
            self.driver.reconnect()
        except Exception as e:  # noqa: BLE001
            on_loop(self._abandon_resume, timeout_s)
            raise RuntimeError(f"reconnect failed: {e}") from None
        return on_loop(lambda: self._finish_resume(ticket["stops"]), timeout_s)

    def _begin_resume(self) -> dict:
        mode = self.mode
        if mode not in (Mode.ESTOPPED, Mode.FAULT):
            return {"mode": mode.value, "note": "nothing to resume"}
        if self._resuming:
            raise RuntimeError("a resume is already in progress")
        self._resuming = True
        return {"stops": self.stats.stops}

    def _abandon_resume(self) -> dict:
        self._resuming = False
        return {}

    def _finish_resume(self, stops: int) -> dict:
        self._resuming = False
        if self.stats.stops != stops or self.mode not in (Mode.ESTOPPED, Mode.FAULT):
            raise RuntimeError(f"an e-stop or fault came during the resume: the arm stays in mode '{self.mode.value}'")
        state = self._read_state()
        if state is None:
            raise RuntimeError("the driver failed after reconnecting")
        self.state = state
        if state.faults:
            raise RuntimeError(f"the arm still reports faults: {'; '.join(state.faults)}")
        self.output.reset()
        self._transition(Event.RESUME, "resume requested")
        return {"mode": self.mode.value}

    def begin_task(self, run_id: str, task: str) -> dict:
        """Enter `replaying` (the arm holds still while the plan is computed elsewhere)."""
        if self.mode not in ACCEPTS_TASK:
            raise RuntimeError(f"cannot start a task in mode '{self.mode.value}'")
        self._drop_joystick(neutral_needed=False)
        self._transition(Event.TASK, f"task {task!r}")
        self._motion = ReplayMotion(run_id, task, self.period_s, self._command_hold_s,
                                    self.settings.tracking_gain_1_s)
        self.publish_event("task_planning", run=run_id, task=task)
        return {"run": run_id}

    def start_trajectory(self, trajectory: JointTrajectory) -> dict:
        """Begin streaming a planned trajectory, if its run is still the one in progress and the arm has not
        moved since planning."""
        if self.mode is not Mode.REPLAYING or self.run_id != trajectory.run:
            raise RuntimeError(f"run {trajectory.run} is no longer in progress (mode '{self.mode.value}')")
        q = np.asarray(self.state.q_rad, float)
        offset = float(np.max(np.abs(wrap_angle(trajectory.q_rad[0] - q))))
        if offset > self.settings.replay_start_tolerance_rad:
            self._finish_replay(f"the arm moved {offset:.3f} rad since planning", ok=False)
            raise RuntimeError("the arm moved since planning")
        self._replay().start(trajectory)
        self.publish_event("task_started", run=trajectory.run, task=trajectory.task,
                           duration_s=float(trajectory.t_s[-1] - trajectory.t_s[0]))
        return {"run": trajectory.run}

    def fail_task(self, run_id: str, error: str) -> dict:
        if self.run_id == run_id:
            self._finish_replay(error, ok=False)
        return {}

    def _finish_replay(self, how: str, ok: bool, done_event: bool = True) -> None:
        replay = self._replay()
        if replay is not None:
            self._motion = None
            self.publish_event("task_finished" if ok else "task_failed", **({} if ok else {"error": how}),
                               **replay.report())
        if done_event and self.mode is Mode.REPLAYING:
            self._transition(Event.TASK_DONE, how)

    def begin_recording(self, name: str) -> dict:
        if self.mode not in ACCEPTS_RECORD_START:
            raise RuntimeError(f"cannot start recording in mode '{self.mode.value}' (possible in idle, teaching)")
        self._transition(Event.RECORD_START, f"recording {name}")
        self.recording = name
        return {}

    def end_recording(self) -> dict:
        name = self.recording
        self.recording = None  # the caller closes the recorder (an explicit stop, not an implicit end)
        if self.mode is Mode.RECORDING:
            self._transition(Event.RECORD_STOP, "recording stopped")
        return {"recording": name}

    def _close_recording(self, reason: str) -> None:
        if self.recording is None:
            return
        self.recording = None
        if self.on_recording_end is not None:
            try:
                self.on_recording_end(reason)
            except Exception:  # noqa: BLE001 - the recorder's trouble must not stop the loop
                log.exception("closing the recording failed")

    def timing(self) -> dict:
        summary = self.periods.summary()
        if not summary:
            return {"periods": self.stats.periods}
        pacer = self.pacer
        return {"periods": self.stats.periods, **summary,
                "wake_margin_ms": pacer.margin.margin_s * 1e3, "spin_ms_mean": pacer.spin_ms_mean(),
                "overruns": pacer.overruns, "estop_wakeups": self.stats.wakeups_for_estop,
                "stop_wakeups": self.stats.wakeups_for_stop,
                "joystick_dropped": self._joystick.dropped, "joystick_ignored": self._joystick.ignored,
                "driver_errors": self.stats.driver_errors + self.output.finger_errors, "spin_stalls": pacer.spin_stalls}


def _list(values: Any) -> list[float]:
    return [float(x) for x in np.asarray(values, dtype=float).ravel()]
