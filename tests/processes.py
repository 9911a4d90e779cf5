"""Other processes as the tests see them: whether one still runs, and normal-priority busy work on every core
this process may use (a `wmra learn` run beside the service, say)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator


def process_is_running(pid: int) -> bool:
    """Alive and not a zombie (an ended child waits as one until its parent reaps it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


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
