"""sd_notify against a real AF_UNIX datagram socket standing in for systemd's (systemd does not run here)."""

import os
import socket

import pytest

from controller.notify import Notifier


@pytest.fixture
def systemd_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.settimeout(2.0)
    yield path, server
    server.close()


def receive(server):
    return server.recv(4096).decode().split("\n")


def test_ready_status_stopping(systemd_socket):
    path, server = systemd_socket
    n = Notifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("control loop at 100 Hz")
    assert receive(server) == ["READY=1", "STATUS=control loop at 100 Hz"]
    assert n.status("replaying")
    assert receive(server) == ["STATUS=replaying"]
    assert n.stopping()
    assert receive(server) == ["STOPPING=1"]
    n.close()


def test_watchdog_is_fed_at_half_the_interval(systemd_socket):
    path, server = systemd_socket
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())})
    assert n.watchdog_interval_s == 1.0
    assert not n.tick(99.0)  # nothing before READY=1
    assert n.ready()
    assert receive(server) == ["READY=1"]
    assert n.tick(100.0)
    assert receive(server) == ["WATCHDOG=1"]
    assert not n.tick(100.5)  # not yet due
    assert n.tick(101.0)
    assert receive(server) == ["WATCHDOG=1"]
    server.setblocking(False)
    with pytest.raises(BlockingIOError):
        server.recv(4096)


def test_no_watchdog_before_ready_even_when_the_loop_ticks_while_ready_is_sent(systemd_socket):
    """The loop's thread may run between any two lines of `ready`: its tick must not overtake READY=1 (systemd
    would see a watchdog ping from a service that never said it was ready; CI once saw exactly that)."""
    path, server = systemd_socket

    class LoopTicksFirst:  # the loop's thread gets its turn just as READY=1 is about to go out
        def __init__(self, sock):
            self.sock, self.ticked = sock, None

        def settimeout(self, timeout_s):
            self.sock.settimeout(timeout_s)

        def sendto(self, data, address):
            self.ticked = n.tick(100.0)
            return self.sock.sendto(data, address)

        def close(self):
            self.sock.close()

    sock = LoopTicksFirst(socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC))
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}, send_socket=sock)
    assert n.ready()
    assert sock.ticked is False
    assert receive(server) == ["READY=1"]
    assert n.tick(100.0)
    assert receive(server) == ["WATCHDOG=1"]
    n.close()


def test_watchdog_for_another_pid_is_not_ours(systemd_socket):
    path, _ = systemd_socket
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_interval_s is None and not n.tick(5.0)


def test_abstract_namespace_socket():
    name = f"wmra-test-{os.getpid()}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind("\0" + name)
    server.settimeout(2.0)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert receive(server) == ["READY=1"]
    finally:
        server.close()


def test_without_systemd_nothing_happens_and_nothing_raises(tmp_path):
    n = Notifier({})
    assert not n.enabled and not n.ready() and not n.tick(1.0)
    gone = Notifier({"NOTIFY_SOCKET": str(tmp_path / "missing.sock")})
    assert not gone.ready() and gone.errors == 1


def test_a_full_queue_never_blocks_the_watchdog_and_stopping_still_arrives(systemd_socket):
    import threading
    import time

    path, server = systemd_socket
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2", "WATCHDOG_PID": str(os.getpid())})
    n.ready()
    start = time.monotonic()
    for k in range(200):  # far more than a datagram queue holds, nobody reading
        n.tick(float(k))
    assert time.monotonic() - start < 0.5 and n.errors > 0  # dropped, never waited for
    received = []

    def read() -> None:
        try:
            while True:
                received.append(server.recv(4096))
        except OSError:  # socket.timeout once drained
            pass

    reader = threading.Thread(target=read, daemon=True)
    server.settimeout(0.5)
    threading.Timer(0.1, reader.start).start()  # systemd gets round to reading a moment later
    assert n.stopping()
    reader.join(3.0)
    assert b"STOPPING=1" in received
