"""Silence pybullet's C-level chatter ("pybullet build time", per-link inertia warnings, connect banners).

pybullet writes straight to file descriptors 1 and 2 from C, so `sys.stdout` redirection does not catch it; the
descriptors themselves are pointed at /dev/null for the duration and restored afterwards. A lock keeps two
threads from interleaving their redirections (the second would restore the first's /dev/null); it is reentrant
because a garbage-collected driver may disconnect (and redirect) inside another redirection on the same thread.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

_redirect_lock = threading.RLock()


@contextlib.contextmanager
def quiet_fds() -> Iterator[None]:
    """Send fds 1 and 2 to /dev/null inside the block (Python's own buffers are flushed first so nothing of
    ours is lost)."""
    with _redirect_lock:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        saved = [os.dup(1), os.dup(2)]
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            yield
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in (*saved, devnull):
                os.close(fd)


def import_pybullet():
    """Import pybullet (and its client wrapper) without the build-time banner on stderr."""
    with quiet_fds():
        import pybullet
        from pybullet_utils import bullet_client
    return pybullet, bullet_client
