"""The 100 Hz control loop: read the state, take the one pending command, filter it, send it, publish.

It runs in its own thread, paced by absolute deadlines (`controller.pacing`), and does nothing CPU-heavy (planning
runs in another process, file writing on an I/O thread): a CPU-bound Python thread delays a sleep-paced loop by
about 5 ms (docs/reference.md, section 6). Other threads reach it through cheap, non-blocking doors
(`controller.inbox`): the joystick's size-one mailbox (a newer command replaces an unread one), stop and e-stop
flags that wake it at once (the e-stop sends zero and stops the driver before anything else; a soft stop's first
decelerating command goes out at once), and requests run between periods with a reply. One motion object at a
time moves the arm (`controller.motions`), its target sent through `controller.safety.filter_velocity`; every mode
change goes through `controller.modes`; recording observes the published state (`controller.recording_tap`).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import numpy as np

from controller import safety
from controller.api.messages import JoystickCommand, StateMessage
from controller.modes import (ACCEPTS_JOYSTICK, ACCEPTS_RECORD_START, ACCEPTS_TASK, RUNS, Event, Mode, ModeMachine,
                              Transition, TransitionError)
from controller.motions.joystick import JoystickInput, JoystickMotion
from controller.motions.keypoints import KeypointMotion
from controller.motions.motion import Motion
from controller.motions.replay import ReplayMotion
from controller.inbox import Request, RequestQueue
from controller.loop_settings import LoopSettings, LoopStats
from controller.output import FilteredOutput
from controller.pacing import DeadlinePacer, PacedThread, PeriodLog
from controller.recording_tap import RecordingTap
from controller.state_report import loop_timing, state_message
from controller.trajectory import JointTrajectory
from drivers.base import ArmDriver, ArmState, StopKind

log = logging.getLogger("wmra.loop")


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
        self.recording_tap = RecordingTap(record_sample, on_recording_end)
        self.on_tick = on_tick
        self.clock = clock
        self.period_s = 1.0 / settings.rate_hz
        self.modes = ModeMachine()
        self.mouth_m: np.ndarray | None = None     # replaced atomically by the service
        self.stats = LoopStats()
        self.pacer = DeadlinePacer(self.period_s, settings.spin_max_s, self._serve_wake, clock)
        self.periods = PeriodLog(self.period_s)
        self.joystick_input = JoystickInput(settings.joystick_timeout_s, (settings.preempt_linear_m_s,
                                       settings.preempt_angular_rad_s, settings.preempt_fingers_1_s), clock)
        self._requests = RequestQueue()
        self._stop_reason: str | None = None
        self._estop_reason: str | None = None
        self._shutdown_reason: str | None = None    # set once by `shut_down`; the loop then never leaves stopping
        self._shutting_down = False                 # loop thread: the shutdown's soft stop was made
        self._paced = PacedThread("wmra-control", self.tick, self.pacer, settings.realtime_priority)
        self._running = self._paced.running
        # Loop-thread state.
        self.output = FilteredOutput(driver, limits)
        self._jacobian: np.ndarray | None = None
        self._motion: Motion | None = None
        # How long the driver goes on with its last velocity command: the most a late period moves a replay on.
        self._command_hold_s = float(driver.info.command_timeout_s)
        self.state: ArmState | None = None
        self._resuming = False

    # ----- doors for other threads ------------------------------------------------------------------------

    def offer_joystick(self, command: JoystickCommand) -> None:
        self.joystick_input.offer(command)

    def request_stop(self, reason: str = "stop") -> None:
        self._stop_reason = reason
        self.pacer.wake()

    def request_estop(self, reason: str = "estop") -> None:
        self._estop_reason = reason
        self.pacer.wake()

    def submit(self, action: Callable[[], dict]) -> Request:
        return self._requests.submit(action)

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
    def phase(self) -> str | None:
        """The label of the key point being followed, for the recording."""
        motion = self._motion
        return motion.phase if isinstance(motion, KeypointMotion) else None

    @property
    def recording(self) -> str | None:
        """The recording in progress, if any."""
        return self.recording_tap.name

    @property
    def primitive(self) -> int | None:
        """The learned primitive the active motion executes."""
        motion = self._motion
        return motion.primitive if motion is not None else None

    # ----- life cycle ---------------------------------------------------------------------------------------

    def start(self) -> None:
        if self.clock is not time.monotonic:
            raise ValueError("the loop thread paces itself on time.monotonic; a custom clock is for driving tick()")
        self._paced.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._paced.stop(timeout_s)
        self._safe_driver_stop(StopKind.SOFT)

    def shut_down(self, reason: str, rest_timeout_s: float = 1.0) -> None:
        """End the loop for good (the service is closing): a soft stop brings the arm to rest through the filter in
        mode `stopping` (for at most `rest_timeout_s`), the driver stops it, and `disconnected` is the last state
        published, with its `mode` event. Nothing is accepted meanwhile: `stopping` takes no joystick nor task."""
        if self._paced.thread is not None and self._running.is_set():
            self._shutdown_reason = reason
            self.pacer.wake()
            self._paced.thread.join(rest_timeout_s)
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

    def _serve_wake(self) -> bool:
        """The pacer was woken: an e-stop is handled now, a stop's first decelerating command goes out now (the
        period schedule is kept: drivers hold the latest command). Returns whether the loop goes on."""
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
        self._requests.run_all()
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
            self.joystick_input.neutral_needed = True

    def _end_motion(self) -> None:
        """Forget every motion and end a recording (no task_done transition: the caller's e-stop or fault sets
        the mode)."""
        self._drop_joystick(neutral_needed=True)
        if self._replay() is not None:
            self._finish_replay("cancelled", ok=False, done_event=False)
        self.recording_tap.close("motion ended")

    def _soft_stop(self, reason: str) -> None:
        self._drop_joystick(neutral_needed=True)
        if self.run_id is not None:
            self._finish_replay(f"stopped: {reason}", ok=False, done_event=False)
        self.recording_tap.close(f"stopped: {reason}")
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

    def _take_joystick(self) -> None:
        mode = self.mode
        taken = self.joystick_input.take(mode in ACCEPTS_JOYSTICK)
        if taken is None:
            return
        command, arrived, active = taken
        if (mode is Mode.IDLE or mode in RUNS) and not active:
            return  # zeros neither start teaching nor preempt a replay or a follow
        if mode in RUNS:
            self._finish_replay("preempted by the joystick", ok=False, done_event=False)
        if mode is Mode.IDLE or mode in RUNS:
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
        self.recording_tap.observe(state, self.primitive, self.phase)
        if self.publish_state is None:
            return
        try:
            self.publish_state(state_message(self, state))
        except Exception:  # noqa: BLE001 - a publishing failure must not stop the control loop
            log.exception("state publish failed")

    # ----- requests (run on the loop thread through `call`) ---------------------------------------------

    def resume(self, timeout_s: float = 2.0) -> dict:
        """Leave `estopped` or `fault` for `idle`; never moves. Called from a thread other than the loop's: the
        driver's reconnect (a link re-opened, or a simulator started again: 0.1-1 s) runs on the caller's thread
        while the loop goes on publishing. An e-stop or fault that comes meanwhile wins: the resume is refused."""
        if threading.current_thread() is self._paced.thread:
            raise RuntimeError("resume waits on the loop: it is called from another thread")
        on_loop = self.call if self._paced.thread is not None else (lambda action, timeout_s: action())
        ticket = on_loop(self._begin_resume, timeout_s)
        if "note" in ticket:
            return ticket
        failed = None
        try:
            self.driver.reconnect()
        except Exception as e:  # noqa: BLE001 - the reply carries it
            failed = f"reconnect failed: {e}"
        return on_loop(lambda: self._finish_resume(ticket["stops"], failed), timeout_s)

    def _begin_resume(self) -> dict:
        if self.mode not in (Mode.ESTOPPED, Mode.FAULT):
            return {"mode": self.mode.value, "note": "nothing to resume"}
        if self._resuming:
            raise RuntimeError("a resume is already in progress")
        self._resuming = True
        return {"stops": self.stats.stops}

    def _finish_resume(self, stops: int, failed: str | None) -> dict:
        self._resuming = False
        if failed is not None:
            raise RuntimeError(failed)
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
        try:
            self._replay().start(trajectory, self.state.q_rad, self.settings.replay_start_tolerance_rad)
        except ValueError as e:
            self._finish_replay(str(e), ok=False)
            raise RuntimeError("the arm moved since planning") from None
        self.publish_event("task_started", run=trajectory.run, task=trajectory.task,
                           duration_s=float(trajectory.t_s[-1] - trajectory.t_s[0]))
        return {"run": trajectory.run}

    def begin_follow(self, trajectory: JointTrajectory, n_keypoints: int, recording: str | None = None) -> dict:
        """Enter `following` and stream a key-point trajectory (controller.keypoints), if the arm is where it was
        planned from; `recording`: a recording the service has opened, which ends with the follow."""
        if self.mode not in ACCEPTS_TASK:
            raise RuntimeError(f"cannot follow key points in mode '{self.mode.value}' (possible in idle, teaching)")
        motion = KeypointMotion(trajectory.run, n_keypoints, recording, self.period_s, self._command_hold_s,
                                self.settings.tracking_gain_1_s)
        try:
            motion.start(trajectory, self.state.q_rad, self.settings.replay_start_tolerance_rad)
        except ValueError as e:
            raise RuntimeError(f"{e}: plan the follow again") from None
        self._drop_joystick(neutral_needed=False)
        self._transition(Event.FOLLOW, f"following {n_keypoints} key points")
        self._motion = motion
        if recording is not None:
            self.recording_tap.begin(recording)
        self.publish_event("follow_started", run=trajectory.run, keypoints=n_keypoints,
                           duration_s=float(trajectory.t_s[-1] - trajectory.t_s[0]))
        return {"run": trajectory.run, "duration_s": float(trajectory.t_s[-1] - trajectory.t_s[0])}

    def fail_task(self, run_id: str, error: str) -> dict:
        if self.run_id == run_id:
            self._finish_replay(error, ok=False)
        return {}

    def _finish_replay(self, how: str, ok: bool, done_event: bool = True) -> None:
        replay = self._replay()
        if replay is not None:
            self._motion = None
            prefix = replay.event_prefix
            self.publish_event(f"{prefix}_finished" if ok else f"{prefix}_failed", **({} if ok else {"error": how}),
                               **replay.report())
            if isinstance(replay, KeypointMotion) and replay.recording is not None:
                self.recording_tap.close(how)   # the follow's recording ends with it
        if done_event and self.mode in RUNS:
            self._transition(Event.TASK_DONE, how)

    def begin_recording(self, name: str) -> dict:
        if self.mode not in ACCEPTS_RECORD_START:
            raise RuntimeError(f"cannot start recording in mode '{self.mode.value}' (possible in idle, teaching)")
        self._transition(Event.RECORD_START, f"recording {name}")
        self.recording_tap.begin(name)
        return {}

    def end_recording(self) -> dict:
        name = self.recording_tap.end()
        if self.mode is Mode.RECORDING:
            self._transition(Event.RECORD_STOP, "recording stopped")
        return {"recording": name}

    def timing(self) -> dict:
        """The loop's timing and counters (`srv/status`, and once a second in the state)."""
        return loop_timing(self)
