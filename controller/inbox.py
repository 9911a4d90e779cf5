"""The control loop's inbound doors, cheap and non-blocking for the caller: a size-one mailbox (a newer item
replaces an unread one) and requests run on the loop thread with a reply."""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Callable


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


class RequestQueue:
    """Requests from any thread, run in arrival order by the loop thread (`run_all`, once a period)."""

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[Request] = queue.SimpleQueue()

    def submit(self, action: Callable[[], dict]) -> Request:
        request = Request(action)
        self._queue.put(request)
        return request

    def run_all(self) -> None:
        while True:
            try:
                request = self._queue.get_nowait()
            except queue.Empty:
                return
            try:
                request.result = request.action()
            except BaseException as e:  # noqa: BLE001 - handed back to the requester
                request.error = e
            request.done.set()
