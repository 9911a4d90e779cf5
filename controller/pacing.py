"""The control loop's clock: absolute deadlines (`DeadlinePacer`), the learned wake margin before each, the spin
for the rest, the paced thread (`PacedThread`) and the log of its periods (`PeriodLog`).

A sleep-paced loop starts each period when the kernel wakes it, later than asked by a varying amount: the timer's
slack, an idle CPU's way back from its sleep state and, in a virtual machine, the host scheduling the virtual CPU
again (figures in docs/benchmarks.md). So the loop may sleep until `margin` before the deadline and spin for the
rest. The margin is a high quantile of the loop's own recent lateness plus a small allowance, bounded by `max_s`:
where wakes are prompt the spin is short, and only where they are not does the loop buy its timing with CPU.

The spin runs compiled, without the GIL (`spin_until`): a spin in Python would hold it, and every other thread that
wanted it (zenoh callbacks, the planner's result handling) would take it by a forced switch and hand it back through
a wake-up of the loop's thread. Off by default (`[control] spin_max_ms = 0`): on a 2-core machine the spinning CPU
is missing to the service's other threads (docs/benchmarks.md, "Controller service").
"""

from __future__ import annotations

import ctypes
import logging
import os
import threading
import time
from typing import Callable

import numba
import numpy as np

log = logging.getLogger("wmra.loop")

_clock_gettime = ctypes.CDLL(None, use_errno=True).clock_gettime
_clock_gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
_clock_gettime.restype = ctypes.c_int
_CLOCK_MONOTONIC = time.CLOCK_MONOTONIC  # the clock of time.monotonic()


@numba.njit(nogil=True, cache=False)  # not cacheable: it calls a C function by address
def _spin_until_ns(deadline_ns: int, wake: np.ndarray, timespec: np.ndarray) -> tuple[int, int]:
    _clock_gettime(_CLOCK_MONOTONIC, timespec.ctypes)
    now = timespec[0] * 1_000_000_000 + timespec[1]
    longest_gap = 0
    while now < deadline_ns and wake[0] == 0:
        _clock_gettime(_CLOCK_MONOTONIC, timespec.ctypes)
        later = timespec[0] * 1_000_000_000 + timespec[1]
        longest_gap = max(longest_gap, later - now)
        now = later
    return now, longest_gap


class Spinner:
    """Busy-waits on the monotonic clock without holding the GIL, until a deadline or until woken.

    `wake()` may be called from any thread; the spin returns within microseconds of it, and the flag stays set
    until `clear()`. One Spinner belongs to one waiting thread (the clock buffer is its own).
    """

    def __init__(self) -> None:
        self._wake = np.zeros(1, np.int64)
        self._timespec = np.zeros(2, np.int64)   # struct timespec: seconds, nanoseconds
        _spin_until_ns(0, self._wake, self._timespec)  # compiles (about 0.6 s, once per process)

    def wake(self) -> None:
        self._wake[0] = 1

    def clear(self) -> None:
        self._wake[0] = 0

    def spin_until(self, deadline_s: float) -> tuple[float, float]:
        """Spin until time.monotonic() reaches `deadline_s` (or a wake). Returns the time it stopped and the longest
        gap between two of its clock reads, the time its CPU was taken from it (seconds)."""
        now_ns, gap_ns = _spin_until_ns(int(deadline_s * 1e9), self._wake, self._timespec)
        return now_ns * 1e-9, gap_ns * 1e-9


class WakeMargin:
    """The learned margin (seconds): `quantile` of the last `window` sleep latenesses plus `allowance_s`, capped at
    `max_s` (0 disables spinning), recomputed every `update_every` observations so the per-period cost is a store.

    Starts at `max_s`: a fresh loop, which knows nothing of the machine yet, keeps its timing while it learns.
    """

    def __init__(self, max_s: float, *, quantile: float = 99.5, allowance_s: float = 1e-4, window: int = 1000,
                 update_every: int = 100) -> None:
        if not (max_s >= 0.0 and np.isfinite(max_s)):
            raise ValueError(f"spin margin cap must be a finite number of seconds >= 0, got {max_s!r}")
        self.max_s = float(max_s)
        self.quantile = quantile
        self.allowance_s = allowance_s
        self._lateness = np.zeros(window)
        self._count = 0
        self._update_every = update_every
        self.margin_s = self.max_s

    def observe(self, lateness_s: float) -> None:
        """One sleep's lateness: when it woke minus when it asked to (negative values count as prompt)."""
        if self.max_s == 0.0:
            return
        self._lateness[self._count % self._lateness.size] = max(lateness_s, 0.0)
        self._count += 1
        if self._count % self._update_every == 0:
            seen = self._lateness[:min(self._count, self._lateness.size)]
            learned = float(np.percentile(seen, self.quantile)) + self.allowance_s
            self.margin_s = min(self.max_s, learned)


SPIN_STALL_S = 0.5e-3


class DeadlinePacer:
    """Paces one thread on absolute deadlines `period_s` apart: it sleeps until each deadline (less the learned
    margin where spinning is on, `spin_max_s` > 0) and spins the rest. `wake()`, from any thread, interrupts the
    sleep or the spin and calls `on_wake` on the paced thread; the wait goes on while `on_wake` returns True."""

    def __init__(self, period_s: float, spin_max_s: float, on_wake: Callable[[], bool],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self.margin = WakeMargin(spin_max_s)
        self.on_wake = on_wake
        self.clock = clock
        self._event = threading.Event()
        self._spinner = Spinner() if spin_max_s > 0 else None
        self.overruns = 0          # periods that started more than one period late
        self.spin_stalls = 0       # spins in which the thread lost its CPU for over SPIN_STALL_S
        self.spin_log_ms = np.zeros(1000)   # time spun before each deadline
        self._spins = 0

    def wake(self) -> None:
        self._event.set()
        if self._spinner is not None:
            self._spinner.wake()

    def next_deadline(self, deadline: float) -> float:
        """The deadline after `deadline`. Far behind it (a stall, or periods longer than a period), a fresh
        schedule starts one period from now instead of bursting to catch up, so the real-time thread always sleeps."""
        deadline += self.period_s
        now = self.clock()
        if now > deadline + self.period_s:
            self.overruns += 1
            deadline = now + self.period_s
        return deadline

    def wait_until(self, deadline: float) -> None:
        """Sleep until `deadline` (less the wake margin, if spinning), serving wakes meanwhile; spin the rest."""
        timed_out = False
        while True:
            wake_at = deadline - self.margin.margin_s
            now = self.clock()
            if now >= wake_at:
                if timed_out:
                    self.margin.observe(now - wake_at)
                break
            timed_out = not self._event.wait(wake_at - now)
            if not timed_out and not self._serve_wake():
                return
        if self._spinner is None:
            return
        spin_start = self.clock()
        longest_gap = 0.0
        while True:
            now, gap = self._spinner.spin_until(deadline)
            longest_gap = max(longest_gap, gap)
            if now >= deadline:
                break
            if not self._serve_wake():   # woken: a stop does not wait for the spin to end
                break
        if longest_gap > SPIN_STALL_S:
            # Between two clock reads of a busy real-time thread that holds no lock: its CPU was taken from it (an
            # interrupt, or the hypervisor running something else). Counted because no code of ours prevents it.
            self.spin_stalls += 1
        self.spin_log_ms[self._spins % self.spin_log_ms.size] = (self.clock() - spin_start) * 1e3
        self._spins += 1

    def _serve_wake(self) -> bool:
        self._event.clear()
        if self._spinner is not None:
            self._spinner.clear()
        return self.on_wake()

    def spin_ms_mean(self) -> float:
        return float(np.mean(self.spin_log_ms[:min(self._spins, self.spin_log_ms.size)])) if self._spins else 0.0


class PacedThread:
    """Calls `tick` on a thread of its own, once per period on the pacer's deadlines, while `running` is set (the
    thread clears it to end itself); at `realtime_priority` (SCHED_FIFO, 0: normal scheduling)."""

    def __init__(self, name: str, tick: Callable[[], None], pacer: DeadlinePacer, realtime_priority: int) -> None:
        self.name = name
        self.tick = tick
        self.pacer = pacer
        self.realtime_priority = realtime_priority
        self.running = threading.Event()
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        if self.thread is None:
            self.running.set()
            self.thread = threading.Thread(target=self._run, name=self.name, daemon=True)
            self.thread.start()

    def stop(self, timeout_s: float) -> None:
        self.running.clear()
        self.pacer.wake()
        if self.thread is not None:
            self.thread.join(timeout_s)
            self.thread = None

    def _run(self) -> None:
        use_realtime_priority(self.realtime_priority)
        deadline = self.pacer.clock()
        while self.running.is_set():
            self.tick()
            if not self.running.is_set():
                break
            deadline = self.pacer.next_deadline(deadline)
            self.pacer.wait_until(deadline)


class PeriodLog:
    """The last 1000 period lengths (from one period's start to the next) and busy times (inside the period's
    work), in milliseconds, and their summary."""

    def __init__(self, period_s: float, size: int = 1000) -> None:
        self.period_s = period_s
        self._periods = np.zeros(size)
        self._busy = np.zeros(size)
        self.count = 0            # periods measured (each start after the first)
        self._busy_count = 0
        self._last_start: float | None = None

    def start(self, now: float) -> None:
        if self._last_start is not None:
            self._periods[self.count % self._periods.size] = (now - self._last_start) * 1e3
            self.count += 1
        self._last_start = now

    def busy(self, seconds: float) -> None:
        self._busy[self._busy_count % self._busy.size] = seconds * 1e3
        self._busy_count += 1

    def summary(self) -> dict:
        """Period mean and percentiles, jitter (distance from the nominal period), busy time; {} before any."""
        n = min(self.count, self._periods.size)
        if n == 0:
            return {}
        p = self._periods[:n]
        jitter = np.abs(p - self.period_s * 1e3)
        busy = self._busy[:min(self._busy_count, self._busy.size)]
        return {"period_ms_mean": float(np.mean(p)),
                "period_ms_p50": float(np.percentile(p, 50)), "period_ms_p99": float(np.percentile(p, 99)),
                "jitter_ms_p99": float(np.percentile(jitter, 99)), "jitter_ms_max": float(np.max(jitter)),
                "tick_ms_p50": float(np.percentile(busy, 50)), "tick_ms_p99": float(np.percentile(busy, 99))}


def use_realtime_priority(priority: int) -> None:
    """SCHED_FIFO at `priority` for the calling thread only (0: normal scheduling): other processes' load must not
    delay the loop (it sleeps most of each period, so it cannot starve the machine). Needs CAP_SYS_NICE (the
    systemd unit grants it)."""
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(priority))
        log.info("control loop: SCHED_FIFO priority %d", priority)
    except (OSError, AttributeError) as e:
        log.warning("control loop: no real-time priority (%s); running with normal scheduling", e)
