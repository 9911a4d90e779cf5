"""The service's count of received and rejected messages, and its rate-limited log of rejections.

A client that floods the service with bad messages must not flood its log: each (key, kind of error) gets at
most one line every LOG_INTERVAL_S, and the next line says how many were left out since the last one. A
rejection's kind is its exception's class (MessageError, RuntimeError, ...); an unexpected exception is logged at
ERROR with where it was raised, in one line, never a traceback per message.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

LOG_INTERVAL_S = 10.0
# Distinct (key, kind) pairs remembered; past that, further kinds share one entry (memory stays bounded).
MAX_KINDS = 256
MAX_MESSAGE_CHARS = 500


class RateLimitedLog:
    """At most one line per (key, kind) every `interval_s` on `clock`; a line counts those suppressed before it."""

    def __init__(self, logger: logging.Logger, interval_s: float = LOG_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.interval_s = interval_s
        self.clock = clock
        self._lock = threading.Lock()
        self._last: dict[tuple[str, str], tuple[float, int]] = {}  # (key, kind) -> (time logged, suppressed since)

    @property
    def remembered(self) -> int:
        """How many (key, kind) pairs the log remembers now (past MAX_KINDS, a key's further kinds share one)."""
        with self._lock:
            return len(self._last)

    def log(self, level: int, key: str, kind: str, message: str) -> bool:
        """Log `message` unless a line of this key and kind went out less than `interval_s` ago; True if logged."""
        now = self.clock()
        with self._lock:
            if (key, kind) not in self._last and len(self._last) >= MAX_KINDS:
                kind = "other"
            last = self._last.get((key, kind))
            if last is not None and now - last[0] < self.interval_s:
                self._last[(key, kind)] = (last[0], last[1] + 1)
                return False
            suppressed = 0 if last is None else last[1]
            self._last[(key, kind)] = (now, 0)
        more = f" ({suppressed} more like it since the last line, not logged)" if suppressed else ""
        # One line, of bounded length, whatever the error's text holds.
        self.logger.log(level, "%s%s", message.replace("\n", "\\n")[:MAX_MESSAGE_CHARS], more)
        return True


@dataclass
class Counters:
    """Messages received per key, and those rejected (malformed, stale, out of range, failed) or ignored."""

    received: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    last_error: str = ""
    log: RateLimitedLog = field(default_factory=lambda: RateLimitedLog(logging.getLogger("wmra.service")))
    # zenoh calls the handlers on several threads: the counts are read-modify-write.
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def got(self, key: str) -> None:
        with self._lock:
            self.received[key] = self.received.get(key, 0) + 1

    def reject(self, key: str, error: BaseException | str) -> None:
        """A refused message or request (bad input, not possible now): counted, logged at WARNING, rate-limited."""
        text = str(error)
        self._count(key, text)
        kind = type(error).__name__ if isinstance(error, BaseException) else "refused"
        # MessageError's text starts with the key already ("cmd/joystick: field 'linear'[0] ...").
        detail = text if text.startswith(f"{key}:") else f"{key}: {text}"
        self.log.log(logging.WARNING, key, kind, f"rejected {detail}")

    def failed(self, key: str, error: BaseException) -> None:
        """An unexpected exception while handling a message (a bug): counted as rejected, logged at ERROR in one
        line with where it was raised, rate-limited."""
        self._count(key, f"{type(error).__name__}: {error}")
        tb = error.__traceback__
        while tb is not None and tb.tb_next is not None:  # the innermost frame: where it was raised
            tb = tb.tb_next
        code = None if tb is None else tb.tb_frame.f_code
        where = "" if tb is None else f" (at {code.co_filename}:{tb.tb_lineno} in {code.co_name})"
        self.log.log(logging.ERROR, key, type(error).__name__, f"{key} failed: {type(error).__name__}: {error}{where}")

    def _count(self, key: str, error: str) -> None:
        with self._lock:
            self.rejected[key] = self.rejected.get(key, 0) + 1
            self.last_error = error[:300]

    def as_dict(self) -> dict[str, Any]:
        with self._lock:
            return {"received": dict(self.received), "rejected": dict(self.rejected), "last_error": self.last_error}
