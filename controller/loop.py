"""The 100 Hz control loop: read the state, take the one pending command, filter it, send it, publish.

It runs in its own thread and does nothing CPU-heavy: planning, IK of whole plans and file writing happen
elsewhere (another process, or an I/O thread fed through a queue), because a CPU-bound Python thread delays a
sleep-paced loop by about 5 ms (docs/reference.md, section 6). It is paced by absolute deadlines: it sleeps
until each one or, where `[control] spin_max_ms` allows it, until a learned margin before it, spinning the rest
without the GIL (`controller.pacing`; off by default: measured in docs/benchmarks.md).

Inputs arrive from other threads through three doors, all cheap and non-blocking for the caller:
- `offer_joystick`: a size-one mailbox; a newer command replaces an unread one (stale commands are dropped,
  never queued), and the loop keeps the last one it read until the joystick timeout.
- `request_stop` / `request_estop`: flags that also wake the loop at once. The e-stop sends zero and tells the
  driver to stop before anything else; a soft stop runs one extra period straight away, so the first
  decelerating command does not wait for the next period.
- `submit`: a request (resume, record, replay, ...) executed by the loop between periods, with a reply.

Every motion goes through `controller.safety.filter_velocity`; every state change through `controller.modes`.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from controller import safety
from controller.pacing import Spinner, WakeMargin
from controller.api.messages import JoystickCommand, StateMessage
from controller.modes import (ACCEPTS_JOYSTICK, ACCEPTS_RECORD_START, ACCEPTS_TASK, Event, Mode, ModeMachine,
                              Transition, TransitionError)
from controller.teleop import joint_velocity_from_twist
from drivers.base import ArmDriver, ArmState, StopKind

log = logging.getLogger("wmra.loop")

SPIN_STALL_S = 0.5e-3
# A replay's plan runs at most REPLAY_LEAD_PERIODS control periods ahead of where the arm was last measured along it
# (`ControlLoop._replay_target`); one whose arm gets no further along it for REPLAY_STALLED_S while the plan waits
# fails. The rows next to the arm's nearest one and within PROGRESS_TIE_RAD (joint space) of it count too: where the
# plan is at rest (its start, its end, a hold) the arm is at all of them; the plan waits on the last of them and
# never falls behind the first.
REPLAY_LEAD_PERIODS = 3
REPLAY_STALLED_S = 1.0
PROGRESS_TIE_RAD = 1e-4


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
        c, t, r = config["control"], config["teleop"], config["replay"]
        return cls(rate_hz=float(c["rate_hz"]), joystick_timeout_s=float(c["joystick_timeout_ms"]) / 1000.0,
                   stopped_speed_rad_s=math.radians(float(c["stopped_speed_deg_s"])),
                   teleop_damping=float(t["damping"]), preempt_linear_m_s=float(t["preempt_linear_m_s"]),
                   preempt_angular_rad_s=float(t["preempt_angular_rad_s"]),
                   preempt_fingers_1_s=float(t["preempt_fingers_1_s"]),
                   tracking_gain_1_s=float(r["tracking_gain_1_s"]),
                   realtime_priority=int(c["realtime_priority"]),
                   spin_max_s=float(c["spin_max_ms"]) / 1000.0)


@dataclass(frozen=True)
class JointTrajectory:
    """A replay ready to stream: one row per control period (q, dq in rad and rad/s, fingers 0..1, the plan's
    primitive id, and the planned end-effector position for checking the executed path)."""

    run: str
    task: str
    t_s: np.ndarray
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    fingers: np.ndarray
    primitive: np.ndarray
    ee_position_m: np.ndarray


class Mailbox:
    """A size-one mailbox: `put` replaces what was not taken yet (counted as dropped)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._item: Any = None
        self.dropped = 0

    def put(self, item: Any) -> None:
        with self._lock:
            if self._item is not None:
                self.dropped += 1
            self._item = item

    def take(self) -> Any:
        with self._lock:
            item, self._item = self._item, None
            return item


@dataclass
class Request:
    """Work for the loop thread; `wait` returns its reply (a dict) or raises what it raised."""

    action: Callable[[], dict]
    done: threading.Event = field(default_factory=threading.Event)
    result: dict | None = None
    error: BaseException | None = None

    def wait(self, timeout_s: float = 2.0) -> dict:
        if not self.done.wait(timeout_s):
            raise TimeoutError("the control loop did not answer in time")
        if self.error is not None:
            raise self.error
        return self.result or {}


@dataclass
class LoopStats:
    periods: int = 0
    overruns: int = 0          # periods that started more than one period late
    period_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wakeups_for_estop: int = 0
    wakeups_for_stop: int = 0
    joystick_dropped: int = 0
    joystick_ignored: int = 0  # arrived in a mode that does not accept it
    driver_errors: int = 0
    spin_stalls: int = 0       # spins before a deadline in which the thread lost its CPU for over SPIN_STALL_S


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
        self._joystick = Mailbox()
        self._requests: queue.SimpleQueue[Request] = queue.SimpleQueue()
        self._stop_reason: str | None = None
        self._estop_reason: str | None = None
        self._shutdown_reason: str | None = None    # set once by `shut_down`; the loop then never leaves stopping
        self._shutting_down = False                 # loop thread: the shutdown's soft stop was made
        self._wake = threading.Event()
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        # Loop-thread state.
        self._dq_sent = np.zeros(limits.speed_rad_s.shape[0])
        self._ddq_sent = np.zeros_like(self._dq_sent)
        self._dq_cmd = np.zeros_like(self._dq_sent)
        self._limited: tuple[str, ...] = ()
        self._jacobian: np.ndarray | None = None
        self._joystick_arrival = -math.inf
        self._neutral_needed = False
        self._teleop: JoystickCommand | None = None
        self._teleop_time = -math.inf
        self.owner: str | None = None               # client id of the joystick that owns the motion
        self._finger_target: np.ndarray | None = None
        self._finger_sent: np.ndarray | None = None
        self._replay: JointTrajectory | None = None
        self._replay_last: float | None = None      # loop clock at the replay's latest period
        self._replay_time_s = 0.0                   # how far along its plan the arm has been driven
        # How long the driver goes on with the last velocity command when no new one comes: the most a late period
        # can have moved the arm along a replay.
        self._command_hold_s = float(driver.info.command_timeout_s)
        self._replay_max_error_m = 0.0
        # The first and the last plan row where the arm was last measured (`_arm_rows`), and the loop clock when the
        # last one last moved on.
        self._replay_row = self._replay_row_last = 0
        self._replay_row_since = 0.0
        self._replay_waited_s = 0.0                 # how long the plan has waited for the arm, in all
        # How far past the plan's row the arm can be found: the lead, plus what its last command carries it on.
        self._progress_rows = REPLAY_LEAD_PERIODS + int(math.ceil(self._command_hold_s * settings.rate_hz)) + 1
        self.run_id: str | None = None
        self.task: str | None = None
        self.primitive: int | None = None
        self.recording: str | None = None
        self.state: ArmState | None = None
        self._margin = WakeMargin(settings.spin_max_s)
        self._spinner = Spinner() if settings.spin_max_s > 0 else None
        self._spin_log = np.zeros(1000)         # time spun before each period's deadline (ms)
        self._period_log = np.zeros(1000)
        self._busy_log = np.zeros(1000)         # time spent inside tick (ms)
        self._period_count = 0
        self._last_tick: float | None = None
        self._recent_periods: list[float] = []

    # ----- doors for other threads ------------------------------------------------------------------------

    def offer_joystick(self, command: JoystickCommand) -> None:
        self._joystick.put((command, self.clock()))

    def request_stop(self, reason: str = "stop") -> None:
        self._stop_reason = reason
        self._wake_up()

    def request_estop(self, reason: str = "estop") -> None:
        self._estop_reason = reason
        self._wake_up()

    def _wake_up(self) -> None:
        self._wake.set()
        if self._spinner is not None:
            self._spinner.wake()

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
        self._wake_up()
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
            self._wake_up()
            self._thread.join(rest_timeout_s)
        self.stop()
        # The loop thread has ended (or is stuck in a driver call, where nothing better can be done): from here on
        # this thread owns the mode machine.
        try:
            state = self.driver.read_state()
        except Exception:  # noqa: BLE001 - the last measured state will do
            state = self.state
        self._reset_filter()
        self._dq_cmd = np.zeros_like(self._dq_sent)
        self._limited = ()
        self._transition(Event.DISCONNECTED, reason)
        if state is not None:
            self.state = state
            self._publish(state)

    def _raise_priority(self) -> None:
        """SCHED_FIFO for this thread only: other processes' load must not delay the loop (it sleeps most of
        each period, so it cannot starve the machine). Needs CAP_SYS_NICE (the systemd unit grants it)."""
        priority = self.settings.realtime_priority
        if priority <= 0:
            return
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(priority))
            log.info("control loop: SCHED_FIFO priority %d", priority)
        except (OSError, AttributeError) as e:
            log.warning("control loop: no real-time priority (%s); running with normal scheduling", e)

    def _run(self) -> None:
        self._raise_priority()
        next_deadline = self.clock()
        while self._running.is_set():
            self.tick()
            next_deadline += self.period_s
            now = self.clock()
            if now > next_deadline + self.period_s:
                # Far behind (a stall, or periods that take longer than a period): start a fresh schedule one
                # period from now instead of bursting to catch up, so that this real-time thread always sleeps.
                self.stats.overruns += 1
                next_deadline = now + self.period_s
            self._wait_until(next_deadline)

    def _wait_until(self, deadline: float) -> None:
        """Sleep until `deadline` (less the wake margin, if spinning), serving stop wakes meanwhile; spin the rest."""
        timed_out = False
        while self._running.is_set():
            wake_at = deadline - self._margin.margin_s
            now = self.clock()
            if now >= wake_at:
                if timed_out:
                    self._margin.observe(now - wake_at)
                break
            timed_out = not self._wake.wait(wake_at - now)
            if not timed_out:
                self._serve_wake()
        if self._spinner is None:
            return
        spin_start = self.clock()
        longest_gap = 0.0
        while self._running.is_set():
            now, gap = self._spinner.spin_until(deadline)
            longest_gap = max(longest_gap, gap)
            if now >= deadline:
                break
            self._serve_wake()  # woken: a stop does not wait for the spin to end
        if longest_gap > SPIN_STALL_S:
            # Between two clock reads of a busy real-time thread that holds no lock: its CPU was taken from it (an
            # interrupt, or the hypervisor running something else). Counted because no code of ours prevents it.
            self.stats.spin_stalls += 1
        self._spin_log[self.stats.periods % self._spin_log.size] = (self.clock() - spin_start) * 1e3

    def _serve_wake(self) -> None:
        self._wake.clear()
        if self._spinner is not None:
            self._spinner.clear()
        if self._estop_reason is not None:
            self.stats.wakeups_for_estop += 1
            self._handle_estop()
        elif self._stop_reason is not None or (self._shutdown_reason is not None and not self._shutting_down):
            # The first decelerating command goes out now, not at the next period; the period schedule itself is
            # kept (drivers hold the latest command, so nothing queues up).
            self.stats.wakeups_for_stop += 1
            self.tick(extra=True)

    # ----- one period ---------------------------------------------------------------------------------------

    def tick(self, extra: bool = False) -> None:
        """One control period (`extra`: an out-of-schedule one for a stop, left out of the period statistics)."""
        start = self.clock()
        if not extra:
            if self._last_tick is not None:
                self._period_log[self._period_count % self._period_log.size] = (start - self._last_tick) * 1e3
                self._period_count += 1
            self._last_tick = start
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
        self._take_joystick(start)
        self._watchdog(start)

        self._jacobian = None
        target, fingers = self._target(state, start)
        self._send(state, target, fingers)
        self._publish(state)
        if self.on_tick is not None:
            self.on_tick()
        self._busy_log[self.stats.periods % self._busy_log.size] = (self.clock() - start) * 1e3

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
        self._safe_driver_stop(StopKind.QUICK)
        self._end_motion()
        self._reset_filter()
        if self.mode is not Mode.FAULT and self.mode is not Mode.ESTOPPED:
            self._transition(Event.FAULT, reason)
            self.publish_event("fault", faults=list(self.state.faults) if self.state else [], reason=reason)

    def _handle_estop(self) -> None:
        reason, self._estop_reason = self._estop_reason, None
        if reason is None:
            return
        # Zero at once, then the driver's own emergency stop (drops any queued trajectory).
        try:
            self.driver.send_joint_velocity(np.zeros_like(self._dq_sent))
        except Exception:  # noqa: BLE001
            self.stats.driver_errors += 1
        self._safe_driver_stop(StopKind.EMERGENCY)
        self._dq_cmd = np.zeros_like(self._dq_sent)
        self._reset_filter()
        self._end_motion()
        self._transition(Event.ESTOP, reason)
        self.publish_event("estop", reason=reason)

    def _safe_driver_stop(self, kind: StopKind) -> None:
        try:
            self.driver.stop(kind)
        except Exception:  # noqa: BLE001 - stop never raises by contract
            self.stats.driver_errors += 1
            log.exception("driver stop failed")

    def _reset_filter(self) -> None:
        self._dq_sent = np.zeros_like(self._dq_sent)
        self._ddq_sent = np.zeros_like(self._dq_sent)

    def _end_motion(self) -> None:
        """Forget every motion source: teleop, replay (and the finger targets)."""
        self._teleop = None
        self.owner = None
        self._neutral_needed = True
        self._finger_target = None
        if self._replay is not None or self.run_id is not None:
            # (no task_done transition: the caller's e-stop or fault sets the mode)
            self._finish_replay("cancelled", ok=False, done_event=False)
        self._close_recording("motion ended")

    def _soft_stop(self, reason: str) -> None:
        self._teleop = None
        self.owner = None
        self._neutral_needed = True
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
        self._teleop = None
        self.owner = None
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

    def _take_joystick(self, now: float) -> None:
        item = self._joystick.take()
        self.stats.joystick_dropped = self._joystick.dropped
        if item is None:
            return
        command, arrived = item
        previous_arrival, self._joystick_arrival = self._joystick_arrival, arrived
        mode = self.mode
        if mode not in ACCEPTS_JOYSTICK:
            self.stats.joystick_ignored += 1
            return
        linear, angular, fingers = command.magnitude()
        s = self.settings
        active = linear > s.preempt_linear_m_s or angular > s.preempt_angular_rad_s or fingers > s.preempt_fingers_1_s
        if self._neutral_needed:
            # After a stop, an e-stop or a fault, a joystick still held must return to neutral (or go silent
            # for the timeout) before it moves the arm again: a stuck key never restarts a motion.
            if active and arrived - previous_arrival <= s.joystick_timeout_s:
                self.stats.joystick_ignored += 1
                return
            self._neutral_needed = False
        if mode in (Mode.IDLE, Mode.REPLAYING) and not active:
            return  # zeros neither start teaching nor preempt a replay
        if mode is Mode.REPLAYING:
            self._finish_replay("preempted by the joystick", ok=False, done_event=False)
        if mode in (Mode.IDLE, Mode.REPLAYING):
            self._transition(Event.JOYSTICK, "joystick input")
        self._teleop = command
        self._teleop_time = arrived
        if command.client is not None:
            self.owner = command.client

    def _watchdog(self, now: float) -> None:
        if self._teleop is not None and now - self._teleop_time > self.settings.joystick_timeout_s:
            self._soft_stop_teleop(f"joystick silent for more than {self.settings.joystick_timeout_s * 1e3:.0f} ms")

    # ----- what to send -------------------------------------------------------------------------------------

    def _target(self, state: ArmState, now: float) -> tuple[np.ndarray, np.ndarray | None]:
        n = self._dq_sent.shape[0]
        mode = self.mode
        zero = np.zeros(n)
        if mode in (Mode.TEACHING, Mode.RECORDING):
            command = self._teleop
            if command is None:
                return zero, None
            jac = self._jacobian_at(state)
            dq = joint_velocity_from_twist(jac, command.linear_m_s, command.angular_rad_s,
                                           self.settings.teleop_damping)
            fingers = None
            if command.fingers_1_s != 0.0:
                base = self._finger_target if self._finger_target is not None else np.asarray(state.fingers, float)
                fingers = np.clip(base + command.fingers_1_s * self.period_s, 0.0, 1.0)
                self._finger_target = fingers
            return dq, fingers
        if mode is Mode.REPLAYING and self._replay is not None:
            return self._replay_target(state, now)
        return zero, None

    def _replay_target(self, state: ArmState, now: float) -> tuple[np.ndarray, np.ndarray | None]:
        """The plan's row for how long the arm has been driven along it, not for the count of periods. Drivers hold
        the last command until their command timeout (`ArmInfo.command_timeout_s`), so through a late period the arm
        goes on along the plan for the period's length, up to that timeout, and then stops. A count of periods would
        fall behind the arm, and the tracking term would pull it back; the wall clock would run ahead of an arm that
        stopped (tests/unit/test_modes_loop.py, 90 ms and 0.3 s stalls, before the bound below: 0.35 and 0.83 mm
        off the plan; counting periods 3.5 and 4.0 mm; the wall clock 0.35 and 6.9 mm).

        That time is bounded by where the arm is measured along the plan (`_arm_rows`): at most REPLAY_LEAD_PERIODS
        ahead of it, and never behind it. An arm that does not move in time with its commands (a simulator short of
        CPU that skips time or publishes late, a link that stalls, a limit of the safety filter) has the plan wait for
        it instead of running away from it, which left the tracking term to catch up at the joint-speed limit,
        centimetres behind (tests/unit/test_modes_loop.py, an arm paused 0.3 s: 0.79 mm off the plan as without the
        pause, 10.4 mm without the bound); an arm that went on while its state came late, or braked on after its
        command timeout, is picked up where it is (the 0.3 s stall: 0.47 mm, 0.83 mm without). One that gets no
        further for REPLAY_STALLED_S while the plan waits fails the task."""
        trajectory = self._replay
        period = self.period_s
        n = self._dq_sent.shape[0]
        if self._replay_last is None:
            self._replay_row_since = now
        else:
            self._replay_time_s += min(now - self._replay_last, self._command_hold_s)
        self._replay_last = now
        first, last = self._arm_rows(trajectory, np.asarray(state.q_rad, float))
        self._replay_row = max(self._replay_row, first)
        if last > self._replay_row_last:
            self._replay_row_last, self._replay_row_since = last, now
        lead_s = (self._replay_row_last + REPLAY_LEAD_PERIODS) * period
        if self._replay_time_s > lead_s:
            self._replay_waited_s += self._replay_time_s - lead_s
            self._replay_time_s = lead_s
            if now - self._replay_row_since > REPLAY_STALLED_S:
                self._finish_replay(f"the arm stopped following its plan at t = {lead_s:.2f} s (no further along "
                                    f"it for {REPLAY_STALLED_S:g} s)", ok=False)
                return np.zeros(n), None
        self._replay_time_s = max(self._replay_time_s, self._replay_row * period)
        k = int(math.floor(self._replay_time_s / period + 0.5))
        if k >= len(trajectory.t_s):
            self._finish_replay("finished", ok=True)
            return np.zeros(n), None
        error_m = float(np.linalg.norm(np.asarray(state.ee_pose[:3]) - trajectory.ee_position_m[max(k - 1, 0)]))
        self._replay_max_error_m = max(self._replay_max_error_m, error_m)
        dq = trajectory.dq_rad_s[k] + self.settings.tracking_gain_1_s * _wrap(trajectory.q_rad[k] - state.q_rad)
        self.primitive = int(trajectory.primitive[k])
        f = float(trajectory.fingers[k])
        fingers = np.full(len(state.fingers), f) if len(state.fingers) else None
        return dq, fingers

    def _arm_rows(self, trajectory: JointTrajectory, q_rad: np.ndarray) -> tuple[int, int]:
        """The first and the last plan row where the arm can be, for its measured configuration: the nearest row
        (joint space) and its neighbours within PROGRESS_TIE_RAD of it (more than one where the plan is at rest).
        Searched around the plan's present row, from the first row found last time (never backwards) to what the
        arm's last command can have carried it past that row (not onto a later pass of the path)."""
        row = int(self._replay_time_s / self.period_s + 0.5)
        start = max(self._replay_row, row - self._progress_rows)
        end = min(len(trajectory.t_s), max(start, row) + self._progress_rows)
        if end - start <= 1:
            return start, start
        d = np.linalg.norm(_wrap(trajectory.q_rad[start:end] - q_rad), axis=1)
        first = last = int(np.argmin(d))
        near = d[first] + PROGRESS_TIE_RAD
        while first > 0 and d[first - 1] <= near:
            first -= 1
        while last + 1 < d.size and d[last + 1] <= near:
            last += 1
        return start + first, start + last

    def _jacobian_at(self, state: ArmState) -> np.ndarray:
        """The Jacobian at this period's state, computed at most once per period."""
        if self._jacobian is None:
            self._jacobian = self.jacobian(np.asarray(state.q_rad, float))
        return self._jacobian

    def _send(self, state: ArmState, target: np.ndarray, fingers: np.ndarray | None) -> None:
        self._dq_cmd = target
        if self.mode in (Mode.ESTOPPED, Mode.FAULT, Mode.DISCONNECTED):
            self._limited = ()
            return
        if fingers is not None:
            self._send_fingers(state, fingers)
        moving_before = bool(np.any(self._dq_sent != 0))
        if not moving_before and not np.any(target != 0):
            self._limited = ()
            self._maybe_stopped(state)
            return
        jac = self._jacobian_at(state)
        pose = np.asarray(state.ee_pose, float)
        result = safety.filter_velocity(self.limits, np.asarray(state.q_rad, float), pose[:3], jac[:3], target,
                                        self._dq_sent, self._ddq_sent, self.mouth_m)
        self._limited = result.limited
        try:
            self.driver.send_joint_velocity(result.dq_rad_s)
        except Exception as e:  # noqa: BLE001 - never raises by contract
            self.stats.driver_errors += 1
            self._enter_fault(f"driver send_joint_velocity failed: {e}")
            return
        self._dq_sent, self._ddq_sent = result.dq_rad_s, result.ddq_rad_s2
        self._maybe_stopped(state)

    def _send_fingers(self, state: ArmState, fingers: np.ndarray) -> None:
        f = safety.filter_fingers(fingers, np.asarray(state.fingers, float))
        if self._finger_sent is None or np.max(np.abs(f - self._finger_sent)) > 1e-3:
            try:
                self.driver.send_fingers(f)
            except Exception:  # noqa: BLE001 - never raises by contract
                self.stats.driver_errors += 1
            self._finger_sent = f

    def _maybe_stopped(self, state: ArmState) -> None:
        if self.mode is not Mode.STOPPING:
            return
        threshold = self.settings.stopped_speed_rad_s
        if np.all(np.abs(self._dq_sent) < threshold) and np.all(np.abs(np.asarray(state.dq_rad_s)) < threshold):
            self._dq_sent = np.zeros_like(self._dq_sent)
            self._ddq_sent = np.zeros_like(self._dq_sent)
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
            run=self.run_id, recording=self.recording, faults=list(state.faults), cmd=_list(self._dq_cmd),
            sent=_list(self._dq_sent), limits=list(self._limited),
            loop=self.timing() if self.stats.periods % int(round(self.settings.rate_hz)) == 0 else None)
        message = StateMessage(t=time.time(), **fields)
        try:
            self.publish_state(message)
        except Exception:  # noqa: BLE001 - a publishing failure must not stop the control loop
            log.exception("state publish failed")

    # ----- requests (run on the loop thread through `call`) ---------------------------------------------

    def resume(self) -> dict:
        """Leave `estopped` or `fault` for `idle`: never moves; a fault that persists after reconnecting stays."""
        mode = self.mode
        if mode not in (Mode.ESTOPPED, Mode.FAULT):
            return {"mode": mode.value, "note": "nothing to resume"}
        # Re-establish control after the driver's emergency or quick stop (on a real arm the stop may have
        # released API control); reconnecting never moves the arm.
        try:
            self.driver.reconnect()
            state = self.driver.read_state()
        except Exception as e:  # noqa: BLE001
            raise RuntimeError(f"reconnect failed: {e}") from None
        self.state = state
        if state.faults:
            raise RuntimeError(f"the arm still reports faults: {'; '.join(state.faults)}")
        self._reset_filter()
        self._transition(Event.RESUME, "resume requested")
        return {"mode": self.mode.value}

    def begin_task(self, run_id: str, task: str) -> dict:
        """Enter `replaying` (the arm holds still while the plan is computed elsewhere)."""
        if self.mode not in ACCEPTS_TASK:
            raise RuntimeError(f"cannot start a task in mode '{self.mode.value}'")
        self._teleop = None
        self.owner = None
        self._transition(Event.TASK, f"task {task!r}")
        self.run_id, self.task, self.primitive = run_id, task, None
        self.publish_event("task_planning", run=run_id, task=task)
        return {"run": run_id}

    def start_trajectory(self, trajectory: JointTrajectory) -> dict:
        """Begin streaming a planned trajectory, if its run is still the one in progress and the arm has not
        moved since planning."""
        if self.mode is not Mode.REPLAYING or self.run_id != trajectory.run:
            raise RuntimeError(f"run {trajectory.run} is no longer in progress (mode '{self.mode.value}')")
        q = np.asarray(self.state.q_rad, float)
        offset = float(np.max(np.abs(_wrap(trajectory.q_rad[0] - q))))
        if offset > self.settings.replay_start_tolerance_rad:
            self._finish_replay(f"the arm moved {offset:.3f} rad since planning", ok=False)
            raise RuntimeError("the arm moved since planning")
        self._replay = trajectory
        self._replay_last, self._replay_time_s = None, 0.0
        self._replay_max_error_m = 0.0
        self._replay_row = self._replay_row_last = 0
        self._replay_waited_s = 0.0
        self.publish_event("task_started", run=trajectory.run, task=trajectory.task,
                           duration_s=float(trajectory.t_s[-1] - trajectory.t_s[0]))
        return {"run": trajectory.run}

    def fail_task(self, run_id: str, error: str) -> dict:
        if self.run_id == run_id:
            self._finish_replay(error, ok=False)
        return {}

    def _finish_replay(self, how: str, ok: bool, done_event: bool = True) -> None:
        run, task = self.run_id, self.task
        trajectory = self._replay
        self._replay = None
        self.run_id, self.task, self.primitive = None, None, None
        if run is not None:
            fields: dict[str, Any] = {"run": run, "task": task}
            if trajectory is not None:
                fields["max_path_error_m"] = self._replay_max_error_m
                fields["waited_s"] = round(self._replay_waited_s, 3)
            if ok:
                self.publish_event("task_finished", **fields)
            else:
                self.publish_event("task_failed", error=how, **fields)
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
        n = min(self._period_count, self._period_log.size)
        if n == 0:
            return {"periods": self.stats.periods}
        p = self._period_log[:n] if self._period_count < self._period_log.size else self._period_log
        jitter = np.abs(p - self.period_s * 1e3)
        busy = self._busy_log[:min(self.stats.periods, self._busy_log.size)]
        return {"periods": self.stats.periods, "period_ms_mean": float(np.mean(p)),
                "period_ms_p50": float(np.percentile(p, 50)), "period_ms_p99": float(np.percentile(p, 99)),
                "jitter_ms_p99": float(np.percentile(jitter, 99)), "jitter_ms_max": float(np.max(jitter)),
                "tick_ms_p50": float(np.percentile(busy, 50)), "tick_ms_p99": float(np.percentile(busy, 99)),
                "wake_margin_ms": self._margin.margin_s * 1e3,
                "spin_ms_mean": float(np.mean(self._spin_log[:min(self.stats.periods, self._spin_log.size)])),
                "overruns": self.stats.overruns, "estop_wakeups": self.stats.wakeups_for_estop,
                "stop_wakeups": self.stats.wakeups_for_stop,
                "joystick_dropped": self.stats.joystick_dropped, "joystick_ignored": self.stats.joystick_ignored,
                "driver_errors": self.stats.driver_errors, "spin_stalls": self.stats.spin_stalls}


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angle differences into (-pi, pi] (the continuous joints turn without end)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _list(values: Any) -> list[float]:
    return [float(x) for x in np.asarray(values, dtype=float).ravel()]
