"""`SimProcessDriver`: the simulated JACO in a process of its own, as a real arm is hardware of its own.

The control loop's driver calls then cost what a real arm's do (a copy from shared memory, a write to a pipe),
not a pybullet physics step: in the caller's process `SimDriver(clock="realtime")` steps the physics inside
`read_state`, about 1.1 ms of every 10 ms period with the GIL held, and a stop that arrives meanwhile waits.

The simulator's process runs a `SimDriver(clock="realtime")` (the same firmware model, physics and world) and
wakes at every control period, or at once when a command arrives. Between the two processes:
- the state, after every control period: a record in shared memory (`StateBlock` over `SharedRecord`, two
  slots each guarded by versions and a CRC), written by the simulator, copied by `read_state` without waiting;
- velocity commands: a mailbox in shared memory that holds the latest (the latest wins, as with the firmware),
  and a wake-up on the command pipe;
- every other command (stop, positions, fingers, home, fault injection) and every query (`world`, `held_object`,
  ...): framed messages on one pipe, written without blocking; queries are answered on a second pipe. All
  commands carry one sequence number, so a velocity sent after a stop acts after it and one sent before it
  never undoes it.
The simulator's process ignores SIGINT (a Ctrl-C in the controller's terminal reaches the whole process group; a
real arm does not die with it) and exits when its command pipe closes: on `disconnect`, or when the controller's
process ends however it ends (SIGTERM, as systemd sends the whole service, ends it too).
If it dies, `read_state` reports a fault and `reconnect` starts a new one where the arm was last seen.
"""

from __future__ import annotations

import itertools
import logging
import math
import multiprocessing
import os
import pickle
import signal
import struct
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from drivers.base import ArmDriver, ArmInfo, ArmState, ControlMode, StopKind, stop_kind
from drivers.sim.driver import SimDriver, disconnected_state
from drivers.sim.shared_record import SharedRecord
from drivers.targets import checked_finger_targets, checked_joint_targets, checked_joint_velocities

log = logging.getLogger("wmra.sim")

MODES = tuple(ControlMode)
FAULTS_BYTES = 1024
# A message no longer than PIPE_BUF goes into a pipe whole or not at all, even without blocking (POSIX).
MESSAGE_BYTES_MAX = 4096 - 4
START_TIMEOUT_S = 30.0        # the first start imports pybullet in the fork server; a loaded CI machine is slow
QUERY_TIMEOUT_S = 5.0
SILENT_FAULT_S = 1.0          # no new state for this long: the simulator's process is reported not responding
# The simulator's process steps at most this long (wall time) to catch up before it publishes; the rest is skipped
# (`SimDriver.catch_up_wall_s`). Unbounded, a simulator starved to a tenth of a CPU beside busy work stepped the
# whole 0.5 s catch-up budget (50 periods, 60 ms of its CPU) in 0.5-1 s of wall time without publishing: "no
# state for 1.0 s".
CATCH_UP_WALL_S = 0.02
STOP_WAIT_S = 2.0
NON_FINITE_FAULT = "the simulated physics produced non-finite values; stopped"
_FRAME = struct.Struct("!i")  # the length prefix of multiprocessing.Connection's messages


class StateBlock:
    """One `ArmState` in shared memory (a `SharedRecord`), written by the simulator, read by the driver.

    Values: [stamp_s, published_s, mode, q (dof), dq (dof), ee_pose (7), fingers (n), faults' length in bytes,
    the faults (NUL-separated UTF-8, FAULTS_BYTES at most)]. `published_s` is when it was written, on
    CLOCK_MONOTONIC (one clock for every process), so that a reader can tell a simulator that stopped publishing."""

    def __init__(self, dof: int, n_fingers: int, record: SharedRecord | None = None) -> None:
        self.dof, self.n_fingers = dof, n_fingers
        self._text_at = 3 + 2 * dof + 7 + n_fingers
        self.record = record or SharedRecord(self._text_at + 1 + FAULTS_BYTES // 8)

    def __reduce__(self):
        return StateBlock, (self.dof, self.n_fingers, self.record)

    def write(self, state: ArmState, published_s: float) -> None:
        text = "\0".join(state.faults).encode("utf-8", "replace")[:FAULTS_BYTES]
        d, n = self.dof, self.n_fingers
        values = np.zeros(self.record.size)
        values[0:3] = (state.stamp_s, published_s, MODES.index(state.mode))
        values[3:3 + d] = state.q_rad
        values[3 + d:3 + 2 * d] = state.dq_rad_s
        values[3 + 2 * d:10 + 2 * d] = state.ee_pose
        values[10 + 2 * d:10 + 2 * d + n] = state.fingers
        values[self._text_at] = len(text)
        values[self._text_at + 1:].view(np.uint8)[:len(text)] = np.frombuffer(text, dtype=np.uint8)
        self.record.write(values)

    def read(self) -> tuple[ArmState, float] | None:
        """The state last written (its `seq` 0: the reader numbers its reads) and when it was published."""
        values = self.record.read()
        if values is None:
            return None
        d, n = self.dof, self.n_fingers
        length = int(values[self._text_at])
        text = values[self._text_at + 1:].view(np.uint8)[:length].tobytes()
        faults = tuple(text.decode("utf-8", "replace").split("\0")) if text else ()
        state = ArmState(stamp_s=float(values[0]), seq=0, q_rad=values[3:3 + d], dq_rad_s=values[3 + d:3 + 2 * d],
                         ee_pose=values[3 + 2 * d:10 + 2 * d], fingers=values[10 + 2 * d:10 + 2 * d + n],
                         mode=MODES[int(values[2])], faults=faults)
        return state, float(values[1])


class VelocityMailbox:
    """The latest velocity command, its sequence number and when it was sent (CLOCK_MONOTONIC), in shared memory
    (a `SharedRecord`, written by the driver, read by the simulator): [seq, sent_s, dq (dof)]. The send time lets
    the simulator age a command it reads late (after a stall), as the arm's own command timeout would."""

    def __init__(self, dof: int, record: SharedRecord | None = None) -> None:
        self.dof = dof
        self.record = record or SharedRecord(dof + 2)

    def __reduce__(self):
        return VelocityMailbox, (self.dof, self.record)

    def write(self, seq: int, dq: np.ndarray, sent_s: float) -> None:
        self.record.write(np.concatenate(([seq, sent_s], dq)))

    def read(self) -> tuple[int, float, np.ndarray] | None:
        """(seq, sent_s, dq) of the latest command, or None."""
        values = self.record.read()
        return None if values is None else (int(values[0]), float(values[1]), values[2:])


class _WorldProxy:
    """`driver.world` of the simulator's process: each public method call is a query answered there."""

    def __init__(self, driver: "SimProcessDriver") -> None:
        self._driver = driver

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args, **kwargs: self._driver._query("world", name, args, kwargs)


class SimProcessDriver(ArmDriver):
    """The simulated JACO2 6-DOF on the real-time clock, its physics in a process of its own. Options are
    `SimDriver`'s (the `[sim]` configuration section) except `clock`, which is always "realtime".

    The simulator's process runs at normal priority. At nice 10 it starved beside CPU-bound work (a state every
    15 ms at the median and gaps of 240 ms with three busy processes on two cores, against 20 ms at most at nice 0),
    and a real arm, computing on hardware of its own, never lags; nor did nice 10 improve the state latency to a
    subscriber in the benchmark (p99 median 1.83 ms over 16 runs, against 1.57 ms over 9 at nice 0)."""

    name = "sim"

    def __init__(self, **options: Any) -> None:
        clock = options.pop("clock", "realtime")
        if clock != "realtime":
            raise ValueError(f"the simulator in a process of its own runs clock='realtime', got {clock!r} "
                             f"(the batch clock is stepped by its caller: SimDriver(clock='batch'))")
        # The options are checked here, where the caller can see the error; the simulator's process gets the same.
        self._spec = SimDriver(clock="realtime", **options)
        self._options = options
        self._info = self._spec.info
        self._period_s = self._spec.timing.control_period_s
        # What one simulator's process is reached by; swapped whole, under `_send_lock`, by connect and disconnect,
        # so that a command in flight goes to the process it was meant for or nowhere.
        self._process = None
        self._cmd_conn = None
        self._replies = None
        self._block: StateBlock | None = None
        self._mailbox: VelocityMailbox | None = None
        self._seq = itertools.count(1)
        self._send_lock = threading.Lock()
        self._query_lock = threading.Lock()
        self._life_lock = threading.RLock()   # connect, disconnect, reconnect: one at a time
        self._read_seq = 0
        self._last_state = self._spec.initial_state()
        self._last_published_s = -math.inf  # CLOCK_MONOTONIC of the last state read whole
        self._resume: dict | None = None
        self.dropped_commands = 0     # commands that found the pipe full (the simulator's process is stuck)

    # -- life cycle --------------------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._process is not None

    @property
    def pid(self) -> int | None:
        """The simulator's process id while it runs."""
        process = self._process
        return None if process is None else process.pid

    def connect(self) -> None:
        with self._life_lock:
            if self._process is not None:
                return
            ctx = _context()
            # Fresh blocks for every process: a velocity sent to one that died must never reach its successor.
            block = StateBlock(self._info.dof, self._info.n_fingers)
            mailbox = VelocityMailbox(self._info.dof)
            cmd_read, cmd_write = ctx.Pipe(duplex=False)
            reply_read, reply_write = ctx.Pipe(duplex=False)
            process = ctx.Process(target=serve, name="wmra-sim",
                                  args=(self._options, self._resume, cmd_read, reply_write, block, mailbox),
                                  daemon=True)
            try:
                process.start()
            finally:
                cmd_read.close()
                reply_write.close()
            os.set_blocking(cmd_write.fileno(), False)
            try:
                _await_reply(reply_read, 0, START_TIMEOUT_S, "starting the simulator")
            except BaseException:
                _end(process, (cmd_write, reply_read))
                raise
            with self._send_lock:
                self._process, self._cmd_conn, self._replies = process, cmd_write, reply_read
                self._block, self._mailbox = block, mailbox
                self._last_published_s = time.monotonic()
            self.read_state()  # the state the simulator published before it answered: the fallback from now on

    def disconnect(self) -> None:
        with self._life_lock:
            if self._process is None:
                return
            try:
                resume = self._query("disconnect", "", (), {}, timeout_s=STOP_WAIT_S)
                if resume is not None:
                    self._resume = resume
            except Exception:  # noqa: BLE001 - never raises: the process goes either way
                pass
            self._last_state = disconnected_state(self._last_state, self._read_seq)
            self._end_process()

    def reconnect(self) -> None:
        """Clear injected faults and hold where the arm is (never moves). Starts the simulator's process again if
        it has died or has published nothing for `SILENT_FAULT_S` (then killed): the arm where it was last seen,
        the objects where the scene puts them. A restart takes a fork and a world build, some 0.1-1 s."""
        with self._life_lock:
            process = self._process
            silent = time.monotonic() - self._last_published_s > SILENT_FAULT_S
            if process is not None and (not process.is_alive() or silent):
                lim = self._info.limits
                q = np.clip(self._last_state.q_rad, lim.lower_rad, lim.upper_rad)
                self._end_process(hung=silent)
                self._resume = None  # an older disconnect's snapshot: the arm has moved since
                self._options = {**self._options, "start_q_rad": [float(x) for x in q]}
            if self._process is None:
                self.connect()
                return
            self._query("driver", "reconnect", (), {})

    def _end_process(self, *, hung: bool = False) -> None:
        with self._send_lock:  # no command is being written while the pipe goes
            process, conns = self._process, (self._cmd_conn, self._replies)
            self._process = self._cmd_conn = self._replies = None
            self._mailbox = None
        _end(process, conns, hung=hung)

    def __del__(self) -> None:
        try:
            self.disconnect()
        except Exception:  # noqa: BLE001
            pass

    # -- what callers use --------------------------------------------------------------------------------------
    @property
    def info(self) -> ArmInfo:
        return self._info

    @property
    def world(self) -> _WorldProxy:
        """The simulated world (see `drivers.sim.world`): each method call is answered by the simulator's process."""
        if self._process is None:
            raise RuntimeError("the sim driver is not connected: call connect() before using its world")
        return _WorldProxy(self)

    def object_poses(self) -> dict[str, np.ndarray]:
        """`drivers.base.PerceivesObjects`, answered by the simulator's process in one query."""
        if self._process is None:
            raise RuntimeError("the sim driver is not connected: call connect() before asking for its objects")
        return self._query("driver", "object_poses", (), {})

    @property
    def held_object(self) -> str | None:
        return self._query("attr", "held_object", (), {})

    @property
    def watchdog_stops(self) -> int:
        return self._query("attr", "watchdog_stops", (), {})

    @property
    def lagged_s(self) -> float:
        return self._query("attr", "lagged_s", (), {})

    def read_state(self) -> ArmState:
        self._read_seq += 1
        process, block = self._process, self._block
        if process is None:
            return disconnected_state(self._last_state, self._read_seq)
        # The clock first: a reader held up after its read (its own CPU taken, or the GIL) must not count its
        # lateness as the simulator's silence.
        now = time.monotonic()
        got = block.read()
        if got is not None:
            state, self._last_published_s = got
            state = replace(state, seq=self._read_seq)
        else:  # the writer lapped this reader on every attempt: the last state, judged below
            state = replace(self._last_state, seq=self._read_seq)
        silent_s = now - self._last_published_s
        # A late period is the machine's; a process that ended, or a second of silence, is a fault.
        code = _exit_code(process) if silent_s > 3 * self._period_s else None
        if code is not None or silent_s > SILENT_FAULT_S:
            fault = (f"the simulator's process exited (code {code}); reconnect starts it again" if code is not None
                     else f"the simulator's process sent no state for {silent_s:.1f} s; reconnect restarts it")
            state = replace(state, dq_rad_s=np.zeros(self._info.dof), mode=ControlMode.FAULT,
                            faults=(*self._simulator_faults(state), fault))
        elif state.faults:
            state = replace(state, mode=ControlMode.FAULT)
        self._last_state = state
        return state

    @staticmethod
    def _simulator_faults(state: ArmState) -> tuple[str, ...]:
        """The simulator's own faults, without one this driver added earlier (each read says it afresh)."""
        return tuple(f for f in state.faults if not f.startswith("the simulator's process"))

    def send_joint_velocity(self, dq_rad_s: np.ndarray) -> None:
        dq = checked_joint_velocities(dq_rad_s, self._info)
        with self._send_lock:
            if self._mailbox is None:
                return
            self._mailbox.write(next(self._seq), dq, time.monotonic())
            self._write(b"")  # a wake-up; if the pipe is full the mailbox still holds the command

    def send_joint_position(self, q_rad: np.ndarray) -> None:
        self._command("send_joint_position", checked_joint_targets(q_rad, self._info))

    def send_fingers(self, position: np.ndarray) -> None:
        self._command("send_fingers", checked_finger_targets(position, self._info))

    def home(self) -> None:
        self._command("home")

    def stop(self, kind: StopKind = StopKind.SOFT) -> None:
        try:
            with self._send_lock:
                if self._mailbox is None:
                    return
                # A zero velocity first, with its own sequence number: should the pipe be full and the stop
                # itself be dropped, no older velocity can win when the simulator reads its mailbox again.
                self._mailbox.write(next(self._seq), np.zeros(self._info.dof), time.monotonic())
                self._write(pickle.dumps(("command", next(self._seq), "stop", (stop_kind(kind),))))
        except Exception:  # noqa: BLE001 - stop never raises
            pass

    def inject_fault(self, fault: str) -> None:
        """As `SimDriver.inject_fault`; returns once the simulator has it."""
        self._query("driver", "inject_fault", (str(fault),), {})

    # -- the pipes ---------------------------------------------------------------------------------------------
    def _command(self, method: str, *args: Any) -> None:
        """A command without an answer, in order with every other."""
        with self._send_lock:
            if self._cmd_conn is not None:
                self._write(pickle.dumps(("command", next(self._seq), method, args)))

    def _query(self, kind: str, name: str, args: tuple, kwargs: dict, timeout_s: float = QUERY_TIMEOUT_S) -> Any:
        with self._query_lock:
            with self._send_lock:
                if self._cmd_conn is None:
                    raise RuntimeError("the sim driver is not connected: call connect() first")
                seq, replies = next(self._seq), self._replies
                sent = self._write(pickle.dumps(("query", seq, kind, name, args, kwargs)))
            if sent is not True:
                raise RuntimeError(f"the simulator's process {sent}; {kind} {name} was not asked")
            return _await_reply(replies, seq, timeout_s, f"{kind} {name}")

    def _write(self, payload: bytes) -> bool | str:
        """Write one message (under `_send_lock`); True, or why not."""
        if len(payload) > MESSAGE_BYTES_MAX:
            raise ValueError(f"a message to the simulator's process is {len(payload)} bytes, over "
                             f"{MESSAGE_BYTES_MAX}")
        try:
            os.write(self._cmd_conn.fileno(), _FRAME.pack(len(payload)) + payload)
            return True
        except BlockingIOError:
            self.dropped_commands += 1
            return "takes no commands (its pipe is full)"
        except OSError:  # the process is gone: read_state says so
            return "is gone"


def _exit_code(process) -> int | None:
    """The process's exit code, None while it runs; a process object closed meanwhile (a disconnect on another
    thread) counts as ended."""
    try:
        return process.exitcode
    except ValueError:
        return -1


def _await_reply(replies, seq: int, timeout_s: float, what: str) -> Any:
    """The answer to query `seq` from the reply pipe (a late answer to an earlier query that timed out is skipped);
    the simulator's exception is raised here."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        try:
            if left <= 0 or not replies.poll(left):
                raise TimeoutError(f"the simulator's process did not answer {what} within {timeout_s:g} s")
            got, ok, value = pickle.loads(replies.recv_bytes())
        except (EOFError, OSError):
            raise RuntimeError(f"the simulator's process ended before it answered {what}") from None
        if got != seq:
            continue
        if ok:
            return value
        raise value


def _end(process, conns, *, hung: bool = False) -> None:
    """Close the pipes (the simulator's process ends when its command pipe closes) and reap the process; never
    raises. A `hung` one (silent for SILENT_FAULT_S: stopped, deadlocked, or starved that long) is killed at once:
    it would not read the closed pipe in time, and waiting for it held `reconnect` (on the control loop's thread)
    2.1 s, past the unit's 2 s watchdog. Nothing of it is kept: the next one starts where the arm was last seen."""
    for conn in conns:
        if conn is not None:
            try:
                conn.close()
            except OSError:
                pass
    if process is None:
        return
    try:
        if not hung:
            process.join(STOP_WAIT_S)
        if process.is_alive():
            process.kill()
            process.join(STOP_WAIT_S)
        if not process.is_alive():
            process.close()
    except Exception:  # noqa: BLE001 - nothing more can be done for it
        log.exception("ending the simulator's process failed")


def sim_driver(process: bool = True, **options: Any) -> ArmDriver:
    """The `sim` backend of the registry: `[sim] process` (default true) puts the real-time simulator in a process
    of its own (`SimProcessDriver`); false, or the batch clock (stepped by its caller), keeps it in the caller's
    (`SimDriver`)."""
    if not isinstance(process, bool):
        raise ValueError(f"sim process must be true or false, got {process!r}")
    if process and options.get("clock", "realtime") == "realtime":
        return SimProcessDriver(**options)
    return SimDriver(**options)


_CONTEXT = None


def _context():
    """A fork server that has imported the simulator already, so that a start costs a fork, not an interpreter
    with pybullet (forking the controller itself is unsafe: it has threads)."""
    global _CONTEXT
    if _CONTEXT is None:
        if "forkserver" in multiprocessing.get_all_start_methods():
            _CONTEXT = multiprocessing.get_context("forkserver")
            _CONTEXT.set_forkserver_preload(["drivers.sim.process"])
        else:
            _CONTEXT = multiprocessing.get_context("spawn")
    return _CONTEXT


# -- the simulator's process -----------------------------------------------------------------------------------
def serve(options: dict, resume: dict | None, commands, replies, block: StateBlock,
          mailbox: VelocityMailbox) -> None:
    """The simulator's process: run the arm, publish its state every control period, obey commands at once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    answers = _Answers(replies)
    try:
        engine = SimDriver(clock="realtime", **options)
        engine.resume_snapshot = resume  # a reconnect finds the arm as the last connection left it
        engine.catch_up_wall_s = CATCH_UP_WALL_S  # never long without publishing, however little CPU it gets
        engine.connect()
    except Exception as e:  # noqa: BLE001 - the caller's connect raises it
        answers.put(0, False, e)
        answers.close()
        return
    period = engine.timing.control_period_s
    last_finite: list[ArmState] = []

    def publish() -> None:
        state = engine.read_state()
        if not all(np.all(np.isfinite(x)) for x in (state.stamp_s, state.q_rad, state.dq_rad_s, state.ee_pose,
                                                     state.fingers)):
            # The physics blew up: a NaN pose or angle must not reach the controller as if measured. The arm is
            # stopped and the last finite state goes out with the fault, so that the controller sees one.
            if NON_FINITE_FAULT not in engine.read_state().faults:
                engine.inject_fault(NON_FINITE_FAULT)
            base = last_finite[0] if last_finite else state
            state = replace(base, mode=ControlMode.FAULT, dq_rad_s=np.zeros_like(base.dq_rad_s),
                            faults=(*engine.read_state().faults,))
        else:
            last_finite[:] = [state]
        block.write(state, time.monotonic())

    publish()
    answers.put(0, True, None)
    motion_seq = 0
    next_tick = time.monotonic() + period
    try:
        while True:
            commands.poll(max(0.0, next_tick - time.monotonic()))
            # The mailbox before the pipe: any message sent before the velocity read here is in the pipe by now.
            latest = mailbox.read()
            messages = []
            while commands.poll(0):
                frame = commands.recv_bytes()
                if frame:
                    messages.append(pickle.loads(frame))
            pending, motion_seq = in_order(latest, messages, motion_seq)
            changed = False
            for message in pending:
                if message[0] == "velocity":
                    _, _, dq, sent_s = message
                    _obey(engine, ("command", 0, "send_joint_velocity", (dq,),
                                   {"sent_s_ago": time.monotonic() - sent_s}))
                elif message[0] == "command":
                    _obey(engine, message)
                    changed = True
                elif not _answer(engine, message, answers, publish):
                    return
            now = time.monotonic()
            if now >= next_tick or changed:
                # A stop or a fault shows in the next read at once, as the in-process simulator's would.
                publish()
            if now >= next_tick:
                next_tick += period
                if now > next_tick:
                    next_tick = now + period
    except EOFError:  # the controller closed the pipe or ended
        pass
    finally:
        engine.disconnect()
        answers.close()


# Commands that end a velocity command's effect: a velocity older than one of these is stale.
SUPERSEDE_VELOCITY = frozenset({("command", "stop"), ("command", "send_joint_position"), ("command", "home"),
                                ("query", "reconnect"), ("query", "inject_fault")})


def in_order(latest_velocity: tuple[int, float, np.ndarray] | None, messages: list[tuple], motion_seq: int
             ) -> tuple[list[tuple], int]:
    """The commands of one round in the order they were sent, and the new `motion_seq`.

    `latest_velocity` is the mailbox's (seq, sent_s, dq), handed on as ("velocity", seq, dq, sent_s); `messages`
    came off the pipe, each (kind, seq, ...); `motion_seq` is the sequence number of the newest velocity or
    command that ends one (`SUPERSEDE_VELOCITY`) obeyed so far. A velocity not newer than that is stale: it was
    written after the mailbox was read but before, say, a stop that the same round took off the pipe, and obeying
    it now would undo that stop."""
    pending = list(messages)
    if latest_velocity is not None and latest_velocity[0] > motion_seq:
        seq, sent_s, dq = latest_velocity
        pending.append(("velocity", seq, dq, sent_s))
    pending.sort(key=lambda m: m[1])
    for m in pending:
        name = m[2] if m[0] == "command" else m[3] if m[0] == "query" else None
        if m[0] == "velocity" or (m[0], name) in SUPERSEDE_VELOCITY:
            motion_seq = max(motion_seq, m[1])
    return pending, motion_seq


def _obey(engine: SimDriver, message: tuple) -> None:
    _, _, method, args, *kwargs = message
    try:
        if method == "stop":
            engine.stop(StopKind(args[0]))
        else:
            getattr(engine, method)(*args, **(kwargs[0] if kwargs else {}))
    except Exception:  # noqa: BLE001 - checked by the caller; a bug here must not end the arm
        log.exception("simulated arm: %s failed", method)


def _answer(engine: SimDriver, message: tuple, answers: "_Answers", publish) -> bool:
    """Answer one query; False when it was the last (disconnect). A driver call's effect (a fault, a reconnect)
    is published before the answer, so that the caller's next `read_state` shows it."""
    _, seq, kind, name, args, kwargs = message
    if kind == "disconnect":
        engine.disconnect()
        answers.put(seq, True, engine.resume_snapshot)
        return False
    try:
        if kind == "world":
            value = getattr(engine.world, name)(*args, **kwargs)
        elif kind == "attr":
            value = getattr(engine, name)
        else:
            value = getattr(engine, name)(*args, **kwargs)
            publish()
        answers.put(seq, True, value)
    except Exception as e:  # noqa: BLE001 - goes back to the caller
        answers.put(seq, False, e)
    return True


class _Answers:
    """Answers go out from a thread of their own: an answer nobody reads any more (a query that timed out, an
    image) must not hold up the arm."""

    def __init__(self, conn) -> None:
        import queue
        self._conn = conn
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="wmra-sim-answers", daemon=True)
        self._thread.start()

    def put(self, seq: int, ok: bool, value: Any) -> None:
        try:
            payload = pickle.dumps((seq, ok, value))
        except Exception as e:  # noqa: BLE001 - an answer that cannot travel still answers
            payload = pickle.dumps((seq, False, RuntimeError(f"the answer could not be sent: {e!r}")))
        self._queue.put(payload)

    def _run(self) -> None:
        while True:
            payload = self._queue.get()
            if payload is None:
                return
            try:
                self._conn.send_bytes(payload)
            except OSError:
                return

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(STOP_WAIT_S)
        self._conn.close()
