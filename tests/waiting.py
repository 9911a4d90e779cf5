"""Waiting in real time for something the code under test does on another thread or in another process."""

from __future__ import annotations

import time


def wait_until(predicate, timeout_s: float, period_s: float = 0.01) -> bool:
    """Whether `predicate()` became true within `timeout_s` (polled every `period_s`, and once more at the end)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())
