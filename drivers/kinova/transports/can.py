"""Kinova packets over CAN FD through python-can: THIS PROJECT'S OWN BRIDGE CONVENTION, not a Kinova protocol.

No public CAN protocol for the JACO exists (inside the arm the actuators talk RS-485). This transport is for a
USB/CAN bridge, or for the in-process emulator on python-can's virtual bus: one 64-byte host packet travels as
exactly one CAN-FD frame (64 data bytes, bit-rate switch on), host -> arm on `host_to_arm_id` and arm -> host on
`arm_to_host_id`, standard 11-bit ids unless `extended_id` (python-can defaults `is_extended_id` to True, so it
is always set explicitly here). Frames with other ids are filtered out.
"""

from __future__ import annotations

from typing import Any

import can

from drivers.kinova.errors import LinkClosed, TransportError
from drivers.kinova.packets import PACKET_SIZE
from drivers.kinova.transports.base import Transport

HOST_TO_ARM_ID = 0x100
ARM_TO_HOST_ID = 0x101
_STANDARD_MASK = 0x7FF
_EXTENDED_MASK = 0x1FFFFFFF


class CanTransport(Transport):
    def __init__(self, interface: str = "socketcan", channel: str = "can0", *, host_to_arm_id: int = HOST_TO_ARM_ID,
                 arm_to_host_id: int = ARM_TO_HOST_ID, extended_id: bool = False, **bus_options: Any) -> None:
        mask = _EXTENDED_MASK if extended_id else _STANDARD_MASK
        for name, value in (("host_to_arm_id", host_to_arm_id), ("arm_to_host_id", arm_to_host_id)):
            if not 0 <= value <= mask:
                raise ValueError(f"CAN {name} {value:#x} does not fit a {'29' if extended_id else '11'}-bit id")
        if host_to_arm_id == arm_to_host_id:
            raise ValueError(f"CAN host_to_arm_id and arm_to_host_id are both {host_to_arm_id:#x}; they must differ")
        self.interface = interface
        self.channel = channel
        self.host_to_arm_id = host_to_arm_id
        self.arm_to_host_id = arm_to_host_id
        self.extended_id = extended_id
        self._mask = mask
        self._bus_options = bus_options
        self.bus: can.BusABC | None = None

    @property
    def is_open(self) -> bool:
        return self.bus is not None

    def open(self) -> None:
        if self.bus is not None:
            return
        filters = [{"can_id": self.arm_to_host_id, "can_mask": self._mask, "extended": self.extended_id}]
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, fd=True, can_filters=filters,
                               **self._bus_options)
        except (can.CanError, OSError, ImportError) as e:
            raise LinkClosed(f"cannot open CAN {self.interface} channel {self.channel!r}: {e}") from None

    def close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # noqa: BLE001 - closing must never raise
                pass

    def _require_bus(self) -> can.BusABC:
        if self.bus is None:
            raise LinkClosed(f"CAN channel {self.channel!r} is not open")
        return self.bus

    def write(self, packet: bytes, timeout_s: float) -> None:
        if len(packet) != PACKET_SIZE:
            raise ValueError(f"a Kinova packet is {PACKET_SIZE} bytes, got {len(packet)}")
        frame = can.Message(arbitration_id=self.host_to_arm_id, is_extended_id=self.extended_id, is_fd=True,
                            bitrate_switch=True, data=packet)
        try:
            self._require_bus().send(frame, timeout=timeout_s)
        except can.CanOperationError as e:
            raise self._classify(e) from None

    def read(self, timeout_s: float) -> bytes | None:
        bus = self._require_bus()
        try:
            frame = bus.recv(timeout=timeout_s)
        except can.CanOperationError as e:
            raise self._classify(e) from None
        if frame is None and _is_shut_down(bus):
            # Shut down while we waited (python-can does not wake a blocked recv): closed, not silent.
            raise LinkClosed(f"CAN channel {self.channel!r}: the bus was shut down")
        return None if frame is None else bytes(frame.data)

    def _classify(self, error: can.CanError) -> Exception:
        # python-can says "closed" for a bus that was shut down (by us, another thread, or a vanished adapter).
        if "closed" in str(error).lower() or (self.bus is not None and _is_shut_down(self.bus)):
            return LinkClosed(f"CAN channel {self.channel!r}: {error}")
        return TransportError(f"CAN channel {self.channel!r}: {error}")


def _is_shut_down(bus: can.BusABC) -> bool:
    # python-can 4 keeps this flag on every bus (BusABC.shutdown sets it); no public accessor exists.
    return bool(getattr(bus, "_is_shutdown", False))
