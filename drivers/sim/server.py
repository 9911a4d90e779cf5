"""The simulator's process: a `SimDriver(clock="realtime")` (the same firmware model, physics and world) that
wakes at every control period, or at once when a command arrives, publishes its state into shared memory and obeys
the driver's messages in order (`drivers.sim.link`). It ignores SIGINT (a Ctrl-C in the controller's terminal
reaches the whole process group; a real arm does not die with it) and exits when its command pipe closes.
"""

from __future__ import annotations

import logging
import pickle
import signal
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from drivers.base import ArmState, ControlMode, StopKind
from drivers.sim.driver import SimDriver
from drivers.sim.link import Command, Query, StateBlock, Velocity, VelocityMailbox, in_order

log = logging.getLogger("wmra.sim")

# The simulator steps at most this long (wall time) to catch up before it publishes; the rest is skipped
# (`SimDriver.catch_up_wall_s`), so that however little CPU it gets it is never long without publishing.
CATCH_UP_WALL_S = 0.02
STOP_WAIT_S = 2.0
NON_FINITE_FAULT = "the simulated physics produced non-finite values; stopped"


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
                if isinstance(message, Velocity):
                    _obey(engine, Command(message.seq, "send_joint_velocity", (message.dq,),
                                          {"sent_s_ago": time.monotonic() - message.sent_s}))
                elif isinstance(message, Command):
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


def _obey(engine: SimDriver, command: Command) -> None:
    try:
        if command.method == "stop":
            engine.stop(StopKind(command.args[0]))
        else:
            getattr(engine, command.method)(*command.args, **command.kwargs)
    except Exception:  # noqa: BLE001 - checked by the caller; a bug here must not end the arm
        log.exception("simulated arm: %s failed", command.method)


def _answer(engine: SimDriver, query: Query, answers: "_Answers", publish) -> bool:
    """Answer one query; False when it was the last (disconnect). A driver call's effect (a fault, a reconnect)
    is published before the answer, so that the caller's next `read_state` shows it."""
    seq, kind, name, args, kwargs = query.seq, query.kind, query.name, query.args, query.kwargs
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
