"""The one interface every Kinova transport implements: move whole 64-byte packets, nothing else.

A transport neither parses nor checks packets (that is `packets.py`); it reports a closed or vanished link as
`LinkClosed` and any other failure as `TransportError`, and a read that times out as None.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


class Transport(ABC):
    """A packet pipe to one arm. Not thread-safe: the driver serialises access."""

    @abstractmethod
    def open(self) -> None:
        """Open the link. Idempotent. Raises `LinkClosed` when the device or bus is not there."""

    @abstractmethod
    def close(self) -> None:
        """Release the link. Idempotent; never raises."""

    @property
    @abstractmethod
    def is_open(self) -> bool: ...

    @abstractmethod
    def write(self, packet: bytes, timeout_s: float) -> None:
        """Send one packet (64 bytes)."""

    @abstractmethod
    def read(self, timeout_s: float) -> bytes | None:
        """The next packet from the arm as received (any length: the codec judges it), or None on timeout."""

    def discard_pending(self) -> int:
        """Drop packets already received (late replies to an earlier, timed-out request); how many were dropped."""
        dropped = 0
        while self.read(0.0) is not None:
            dropped += 1
        return dropped

    def __enter__(self) -> "Transport":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
