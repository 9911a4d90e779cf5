"""The recording in progress, as the control loop sees it: an observer of the published state, never a motion."""

from __future__ import annotations

import logging
from typing import Callable

from drivers.base import ArmState

log = logging.getLogger("wmra.loop")


class RecordingTap:
    """While a recording runs, each published state goes to `sample` (which only queues it); an end the loop
    makes (a stop, a fault, an e-stop) calls `on_end` with its reason. The loop owns the mode changes."""

    def __init__(self, sample: Callable[[ArmState, dict], None] | None,
                 on_end: Callable[[str], None] | None) -> None:
        self.sample = sample
        self.on_end = on_end
        self.name: str | None = None

    def begin(self, name: str) -> None:
        self.name = name

    def end(self) -> str | None:
        """An explicit stop: the caller closes the recorder. Returns the recording's name."""
        name, self.name = self.name, None
        return name

    def close(self, reason: str) -> None:
        """An end the loop made: the recorder is told why."""
        if self.name is None:
            return
        self.name = None
        if self.on_end is not None:
            try:
                self.on_end(reason)
            except Exception:  # noqa: BLE001 - the recorder's trouble must not stop the loop
                log.exception("closing the recording failed")

    def observe(self, state: ArmState, primitive: int | None, phase: str | None = None) -> None:
        if self.name is not None and self.sample is not None:
            self.sample(state, {"primitive": primitive, "phase": phase})
