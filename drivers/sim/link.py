"""The wire between `SimProcessDriver` and the simulator's process (`drivers.sim.server`): the state and the
latest velocity in shared memory, and the messages on the command pipe, in the order they must act.

- the state, after every control period: a record in shared memory (`StateBlock` over `SharedRecord`, two slots
  each guarded by versions and a CRC), written by the simulator, copied by `read_state` without waiting;
- velocity commands: a mailbox in shared memory that holds the latest (`VelocityMailbox`; the latest wins, as with
  the firmware), and a wake-up on the command pipe;
- every other command (`Command`: stop, positions, fingers, home) and every query (`Query`: world, driver and
  attribute queries, answered on a second pipe): framed messages on one pipe, written without blocking. All carry
  one sequence number, so a velocity sent after a stop acts after it and one sent before it never undoes it
  (`in_order`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from drivers.base import ArmState, ControlMode
from drivers.sim.shared_record import SharedRecord

MODES = tuple(ControlMode)
FAULTS_BYTES = 1024
# A message no longer than PIPE_BUF goes into a pipe whole or not at all, even without blocking (POSIX).
MESSAGE_BYTES_MAX = 4096 - 4
FRAME = struct.Struct("!i")  # the length prefix of multiprocessing.Connection's messages


@dataclass(frozen=True)
class Command:
    """A driver call without an answer (`SimDriver.<method>(*args, **kwargs)` in the simulator)."""

    seq: int
    method: str
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Query:
    """A question answered on the reply pipe by `seq`: kind "world" (a `World` method), "driver" (a `SimDriver`
    method), "attr" (a `SimDriver` attribute) or "disconnect" (the last message)."""

    seq: int
    kind: str
    name: str = ""
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Velocity:
    """The mailbox's latest velocity command, handed on in order with the pipe's messages."""

    seq: int
    dq: np.ndarray
    sent_s: float


Message = Command | Query | Velocity

# What ends a velocity command's effect: a velocity older than one of these is stale.
SUPERSEDE_VELOCITY = frozenset({("command", "stop"), ("command", "send_joint_position"), ("command", "home"),
                                ("query", "reconnect"), ("query", "inject_fault")})


def supersedes_velocity(message: Message) -> bool:
    if isinstance(message, Velocity):
        return True
    if isinstance(message, Command):
        return ("command", message.method) in SUPERSEDE_VELOCITY
    return ("query", message.name) in SUPERSEDE_VELOCITY


def in_order(latest_velocity: tuple[int, float, np.ndarray] | None, messages: list[Message], motion_seq: int
             ) -> tuple[list[Message], int]:
    """The messages of one round in the order they were sent, and the new `motion_seq`.

    `latest_velocity` is the mailbox's (seq, sent_s, dq), handed on as a `Velocity`; `messages` came off the pipe;
    `motion_seq` is the sequence number of the newest velocity or message that ends one (`SUPERSEDE_VELOCITY`)
    obeyed so far. A velocity not newer than that is stale: it was written after the mailbox was read but before,
    say, a stop that the same round took off the pipe, and obeying it now would undo that stop."""
    pending: list[Message] = list(messages)
    if latest_velocity is not None and latest_velocity[0] > motion_seq:
        seq, sent_s, dq = latest_velocity
        pending.append(Velocity(seq, dq, sent_s))
    pending.sort(key=lambda m: m.seq)
    for m in pending:
        if supersedes_velocity(m):
            motion_seq = max(motion_seq, m.seq)
    return pending, motion_seq


class StateBlock:
    """One `ArmState` in shared memory (a `SharedRecord`), written by the simulator, read by the driver.

    Values: [stamp_s, published_s, mode, q (dof), dq (dof), ee_pose (7), fingers (n), whether torques follow,
    tau (dof), faults' length in bytes, the faults (NUL-separated UTF-8, FAULTS_BYTES at most)]. `published_s` is when it was written, on
    CLOCK_MONOTONIC (one clock for every process), so that a reader can tell a simulator that stopped publishing."""

    def __init__(self, dof: int, n_fingers: int, record: SharedRecord | None = None) -> None:
        self.dof, self.n_fingers = dof, n_fingers
        self._tau_at = 3 + 2 * dof + 7 + n_fingers
        self._text_at = self._tau_at + 1 + dof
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
        if state.tau_nm is not None:
            values[self._tau_at] = 1.0
            values[self._tau_at + 1:self._tau_at + 1 + d] = state.tau_nm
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
        tau = values[self._tau_at + 1:self._tau_at + 1 + d] if values[self._tau_at] else None
        state = ArmState(stamp_s=float(values[0]), seq=0, q_rad=values[3:3 + d], dq_rad_s=values[3 + d:3 + 2 * d],
                         ee_pose=values[3 + 2 * d:10 + 2 * d], fingers=values[10 + 2 * d:10 + 2 * d + n],
                         mode=MODES[int(values[2])], faults=faults, tau_nm=tau)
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
