"""Other processes as the tests see them: whether one still runs, and normal-priority busy work on every core
this process may use (a `wmra learn` run beside the service, say)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator


def process_is_running(pid: int) -> bool:
    """Alive and not a zombie (an ended child waits as one until its parent reaps it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def still_running_after(pids: Iterable[int], timeout_s: float) -> list[int]:
    """Waits up to `timeout_s` for the processes `pids` to end; those still running then."""
    pids = list(pids)
    deadline = time.monotonic() + timeout_s
    while any(process_is_running(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in pids if process_is_running(p)]


@contextlib.contextmanager
def busy_cores() -> Iterator[None]:
    """One busy process per CPU this process may run on (its affinity, not the host's core count, which in a
    container with a CPU quota can be dozens)."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in os.sched_getaffinity(0)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
