"""`SimProcessDriver`: the simulated JACO in a process of its own, as a real arm is hardware of its own.

The control loop's driver calls then cost what a real arm's do (a copy from shared memory, a write to a pipe),
not a pybullet physics step: in the caller's process `SimDriver(clock="realtime")` steps the physics inside
`read_state`, about 1.1 ms of every 10 ms period with the GIL held, and a stop that arrives meanwhile waits.

The simulator runs in `drivers.sim.server`; the two processes share the state and the latest velocity in shared
memory and talk over pipes (`drivers.sim.link`). The simulator's process exits when its command pipe closes: on
`disconnect`, or when the controller's process ends however it ends (SIGTERM, as systemd sends the whole service,
ends it too).
If it dies, `read_state` reports a fault and `reconnect` starts a new one where the arm was last seen.
"""

from __future__ import annotations

import itertools
import logging
import math
import multiprocessing
import os
import pickle
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from drivers.base import ArmDriver, ArmInfo, ArmState, ControlMode, StopKind, stop_kind
from drivers.sim.driver import SimDriver, disconnected_state
from drivers.sim.link import FRAME, MESSAGE_BYTES_MAX, Command, Query, StateBlock, VelocityMailbox
from drivers.sim.server import STOP_WAIT_S, serve

log = logging.getLogger("wmra.sim")

START_TIMEOUT_S = 30.0        # the first start imports pybullet in the fork server; a loaded CI machine is slow
QUERY_TIMEOUT_S = 5.0
SILENT_FAULT_S = 1.0          # no new state for this long: the simulator's process is reported not responding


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

    @property
    def state_block(self) -> StateBlock | None:
        """Where the latest simulator's process publishes its state (None before a connect); tests, diagnostics."""
        return self._block

    @property
    def last_published_s(self) -> float:
        """When the simulator published the latest state read whole (CLOCK_MONOTONIC); -inf before any."""
        return self._last_published_s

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

    def _command_lock(self):
        return self._send_lock

    def _accepts_motion(self) -> bool:
        """Connected (the simulator's process drops what its arm does not accept, and its state says why)."""
        return self._mailbox is not None

    def _send_joint_velocity(self, dq_rad_s: np.ndarray, sent_s_ago: float) -> None:
        self._mailbox.write(next(self._seq), dq_rad_s, time.monotonic() - sent_s_ago)
        self._write(b"")  # a wake-up; if the pipe is full the mailbox still holds the command

    def _send_joint_position(self, q_rad: np.ndarray) -> None:
        self._command("send_joint_position", q_rad)

    def _send_fingers(self, position: np.ndarray) -> None:
        self._command("send_fingers", position)

    def stop(self, kind: StopKind = StopKind.SOFT) -> None:
        try:
            with self._send_lock:
                if self._mailbox is None:
                    return
                # A zero velocity first, with its own sequence number: should the pipe be full and the stop
                # itself be dropped, no older velocity can win when the simulator reads its mailbox again.
                self._mailbox.write(next(self._seq), np.zeros(self._info.dof), time.monotonic())
                self._write(pickle.dumps(Command(next(self._seq), "stop", (stop_kind(kind),))))
        except Exception:  # noqa: BLE001 - stop never raises
            pass

    def inject_fault(self, fault: str) -> None:
        """As `SimDriver.inject_fault`; returns once the simulator has it."""
        self._query("driver", "inject_fault", (str(fault),), {})

    # -- the pipes ---------------------------------------------------------------------------------------------
    def _command(self, method: str, *args: Any) -> None:
        """A command without an answer, in order with every other (under `_send_lock`)."""
        if self._cmd_conn is not None:
            self._write(pickle.dumps(Command(next(self._seq), method, args)))

    def _query(self, kind: str, name: str, args: tuple, kwargs: dict, timeout_s: float = QUERY_TIMEOUT_S) -> Any:
        with self._query_lock:
            with self._send_lock:
                if self._cmd_conn is None:
                    raise RuntimeError("the sim driver is not connected: call connect() first")
                seq, replies = next(self._seq), self._replies
                sent = self._write(pickle.dumps(Query(seq, kind, name, args, kwargs)))
            if sent is not True:
                raise RuntimeError(f"the simulator's process {sent}; {kind} {name} was not asked")
            return _await_reply(replies, seq, timeout_s, f"{kind} {name}")

    def _write(self, payload: bytes) -> bool | str:
        """Write one message (under `_send_lock`); True, or why not."""
        if len(payload) > MESSAGE_BYTES_MAX:
            raise ValueError(f"a message to the simulator's process is {len(payload)} bytes, over "
                             f"{MESSAGE_BYTES_MAX}")
        try:
            os.write(self._cmd_conn.fileno(), FRAME.pack(len(payload)) + payload)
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
            _CONTEXT.set_forkserver_preload(["drivers.sim.server"])
        else:
            _CONTEXT = multiprocessing.get_context("spawn")
    return _CONTEXT
