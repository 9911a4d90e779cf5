"""The service's explicit state machine. Mode strings are part of the public API (the `mode` field of `state`).

    disconnected --connected--> idle
    idle --joystick--> teaching --record_start--> recording --record_stop--> teaching
    idle --record_start--> recording
    idle / teaching --task--> replaying --task_done--> idle ; replaying --joystick--> teaching (preempted)
    idle / teaching --follow--> following --task_done--> idle ; following --joystick--> teaching (preempted)
    teaching --silence / stop--> stopping --stopped--> idle ; recording --stop--> stopping
    any --estop--> estopped (latched) --resume--> idle
    any but estopped --fault--> fault --resume (faults cleared)--> idle
    any --disconnected--> disconnected

Rules that the transitions encode: only `idle`, `teaching`, `recording`, `replaying` and `following` (key points)
can move the arm on a user's command; `stopping`, `estopped`, `fault` and `disconnected` never start a motion; the
e-stop is left only through an explicit resume; a fault is never left by itself; after a start (or restart) the
machine is in `disconnected` and then `idle`, so the arm never resumes a motion by itself.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Mode(str, enum.Enum):
    DISCONNECTED = "disconnected"
    IDLE = "idle"
    TEACHING = "teaching"
    RECORDING = "recording"
    REPLAYING = "replaying"
    FOLLOWING = "following"
    STOPPING = "stopping"
    ESTOPPED = "estopped"
    FAULT = "fault"


class Event(str, enum.Enum):
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    JOYSTICK = "joystick"          # joystick input above the deadband
    RECORD_START = "record_start"
    RECORD_STOP = "record_stop"
    TASK = "task"                  # a replay was accepted
    FOLLOW = "follow"              # a key-point follow was accepted
    TASK_DONE = "task_done"        # finished, failed or cancelled
    STOP = "stop"                  # cmd/stop, or the watchdog
    STOPPED = "stopped"            # the arm came to rest
    ESTOP = "estop"
    FAULT = "fault"
    RESUME = "resume"


M, E = Mode, Event
_ANY = tuple(Mode)

TRANSITIONS: dict[tuple[Mode, Event], Mode] = {
    (M.DISCONNECTED, E.CONNECTED): M.IDLE,
    (M.IDLE, E.JOYSTICK): M.TEACHING,
    (M.IDLE, E.RECORD_START): M.RECORDING,
    (M.IDLE, E.TASK): M.REPLAYING,
    (M.TEACHING, E.JOYSTICK): M.TEACHING,
    (M.TEACHING, E.RECORD_START): M.RECORDING,
    (M.TEACHING, E.TASK): M.REPLAYING,
    (M.TEACHING, E.STOP): M.STOPPING,
    (M.RECORDING, E.JOYSTICK): M.RECORDING,
    (M.RECORDING, E.RECORD_STOP): M.TEACHING,
    (M.RECORDING, E.STOP): M.STOPPING,
    (M.REPLAYING, E.JOYSTICK): M.TEACHING,
    (M.REPLAYING, E.TASK_DONE): M.IDLE,
    (M.REPLAYING, E.STOP): M.STOPPING,
    (M.IDLE, E.FOLLOW): M.FOLLOWING,
    (M.TEACHING, E.FOLLOW): M.FOLLOWING,
    (M.FOLLOWING, E.JOYSTICK): M.TEACHING,
    (M.FOLLOWING, E.TASK_DONE): M.IDLE,
    (M.FOLLOWING, E.STOP): M.STOPPING,
    (M.IDLE, E.STOP): M.STOPPING,
    (M.STOPPING, E.STOP): M.STOPPING,
    (M.STOPPING, E.STOPPED): M.IDLE,
    (M.ESTOPPED, E.RESUME): M.IDLE,
    (M.FAULT, E.RESUME): M.IDLE,
    (M.ESTOPPED, E.ESTOP): M.ESTOPPED,
}
for _mode in _ANY:
    if _mode is not M.ESTOPPED:
        TRANSITIONS[(_mode, E.ESTOP)] = M.ESTOPPED
        TRANSITIONS[(_mode, E.FAULT)] = M.FAULT
    TRANSITIONS[(_mode, E.DISCONNECTED)] = M.DISCONNECTED

MOVING_ON_COMMAND = frozenset({M.TEACHING, M.RECORDING, M.REPLAYING, M.FOLLOWING})
"""Modes in which the arm follows a source (joystick, replay, key points); in every other mode the command is zero."""
ACCEPTS_JOYSTICK = frozenset({M.IDLE, M.TEACHING, M.RECORDING, M.REPLAYING, M.FOLLOWING})
RUNS = frozenset({M.REPLAYING, M.FOLLOWING})
"""Modes of a planned motion that ends by itself (a task's replay, a key-point follow); the joystick preempts it."""
ACCEPTS_TASK = frozenset({M.IDLE, M.TEACHING})
ACCEPTS_RECORD_START = frozenset({M.IDLE, M.TEACHING})


class TransitionError(ValueError):
    """An event the current mode does not accept; the message says which modes would."""


@dataclass(frozen=True)
class Transition:
    previous: Mode
    event: Event
    mode: Mode
    reason: str


class ModeMachine:
    """Holds the mode; `handle` applies an event or raises TransitionError (the mode is then unchanged). Not
    thread-safe by itself: the control loop owns it."""

    def __init__(self, mode: Mode = Mode.DISCONNECTED) -> None:
        self.mode = mode

    def can(self, event: Event) -> bool:
        return (self.mode, event) in TRANSITIONS

    def handle(self, event: Event, reason: str = "") -> Transition:
        key = (self.mode, event)
        if key not in TRANSITIONS:
            accepting = sorted(m.value for (m, e) in TRANSITIONS if e is event)
            raise TransitionError(f"'{event.value}' is not possible in mode '{self.mode.value}' "
                                  f"(possible in: {', '.join(accepting)})")
        previous = self.mode
        self.mode = TRANSITIONS[key]
        return Transition(previous, event, self.mode, reason or event.value)
