"""systemd's sd_notify protocol (sd_notify(3)): READY=1, WATCHDOG=1, STOPPING=1, STATUS=... as datagrams on the
AF_UNIX socket named by $NOTIFY_SOCKET (a leading '@' is the abstract namespace). Without $NOTIFY_SOCKET every
call does nothing, so the service runs the same outside systemd.

The watchdog is fed by the control loop itself (`Notifier.tick`), at half of $WATCHDOG_USEC, and only while the
loop keeps its period: a loop that stalls stops feeding it and systemd restarts the service (which then comes up
idle, never moving by itself).
"""

from __future__ import annotations

import os
import socket
import time

SEND_TIMEOUT_S = 0.5


class Notifier:
    """`send_socket`, where given, is the socket READY, STOPPING and STATUS go out on (used only with
    $NOTIFY_SOCKET set, closed by `close`) instead of a new AF_UNIX datagram one: a test may pass a wrapper."""

    def __init__(self, environ: dict[str, str] | None = None, send_socket: socket.socket | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address = ("\0" + address[1:]) if address.startswith("@") else address
        self._socket: socket.socket | None = None       # READY, STOPPING, STATUS: may wait a little
        self._watchdog_socket: socket.socket | None = None  # WATCHDOG, from the control loop: never waits
        if self._address:
            self._socket = send_socket if send_socket is not None else socket.socket(
                socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._socket.settimeout(SEND_TIMEOUT_S)
            self._watchdog_socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._watchdog_socket.setblocking(False)
        watchdog_usec = env.get("WATCHDOG_USEC", "")
        watchdog_pid = env.get("WATCHDOG_PID", "")
        self.watchdog_interval_s: float | None = None
        if watchdog_usec.isdigit() and int(watchdog_usec) > 0 and (not watchdog_pid or
                                                                   watchdog_pid == str(os.getpid())):
            self.watchdog_interval_s = int(watchdog_usec) / 1e6 / 2.0
        self._last_watchdog = 0.0
        self._ready = False
        self.sent = 0
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def notify(self, *fields: str, wait: bool = True) -> bool:
        """Send one datagram of newline-separated fields; never raises (a full or missing socket is counted).
        With `wait`, a full queue is waited on for at most SEND_TIMEOUT_S (a datagram socket's queue is short:
        net.unix.max_dgram_qlen, 10 by default)."""
        sock = self._socket if wait else self._watchdog_socket
        if sock is None:
            return False
        try:
            sock.sendto("\n".join(fields).encode(), self._address)
            self.sent += 1
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str = "") -> bool:
        sent = self.notify("READY=1", *([f"STATUS={status}"] if status else []))
        # Only now, and only if it went out, may the loop feed the watchdog: READY=1 is then already queued at
        # systemd, so no WATCHDOG=1 (sent on the other socket, from the loop's thread) can arrive before it.
        self._ready = sent
        return sent

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def tick(self, now_s: float | None = None) -> bool:
        """Feed the watchdog if it is due (cheap to call every control period); only after READY=1."""
        if self.watchdog_interval_s is None or self._socket is None or not self._ready:
            return False
        now = time.monotonic() if now_s is None else now_s
        if now - self._last_watchdog < self.watchdog_interval_s:
            return False
        self._last_watchdog = now
        return self.notify("WATCHDOG=1", wait=False)

    def close(self) -> None:
        for sock in (self._socket, self._watchdog_socket):
            if sock is not None:
                sock.close()
        self._socket = self._watchdog_socket = None

    def __del__(self) -> None:
        self.close()
