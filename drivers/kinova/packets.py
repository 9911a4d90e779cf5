"""The 64-byte packet of the Kinova host command layer, and messages that span several packets.

Wire format (docs/reference.md, section 4; libkindrv's `usb_packet_t`): a header of four little-endian uint16

    packet id | packet count | command id | data size

followed by a 56-byte body (14 float32 in most commands). A message longer than one body is carried by packets
with ids 1..count, each body holding the next 56 bytes of the message.

This module knows nothing about what a command means (see `commands.py`); it only frames bytes and refuses
frames that cannot be packets.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.kinova.errors import MalformedPacket

PACKET_SIZE = 64
HEADER_SIZE = 8
BODY_SIZE = PACKET_SIZE - HEADER_SIZE  # 56
_HEADER = struct.Struct("<4H")

# ASSUMPTION (A1): in a multi-packet message every packet's "data size" is the size of the whole message in
# bytes (libkindrv's header comment: "the total size of the command data that is transmitted"), so it may be up
# to count * 56. For a single packet it is at most 56.
MAX_PACKET_COUNT = 0xFFFF


@dataclass(frozen=True)
class Packet:
    """One packet as on the wire. `body` is always exactly 56 bytes (`make_packet` pads a shorter payload)."""

    packet_id: int
    packet_count: int
    command_id: int
    data_size: int
    body: bytes

    @property
    def data(self) -> bytes:
        """The meaningful bytes of a single-packet message: the body cut to `data_size`."""
        return self.body[: min(self.data_size, BODY_SIZE)]


def make_packet(command_id: int, payload: bytes = b"", *, data_size: int | None = None, packet_id: int = 1,
                packet_count: int = 1) -> Packet:
    """A packet carrying `payload` (at most 56 bytes, zero-padded); `data_size` defaults to the payload length."""
    if len(payload) > BODY_SIZE:
        raise ValueError(f"packet payload is {len(payload)} bytes; a packet body holds at most {BODY_SIZE}")
    size = len(payload) if data_size is None else data_size
    packet = Packet(packet_id, packet_count, command_id, size, bytes(payload).ljust(BODY_SIZE, b"\0"))
    _check_header(packet)
    return packet


def _check_header(p: Packet) -> None:
    for name in ("packet_id", "packet_count", "command_id", "data_size"):
        value = getattr(p, name)
        if not 0 <= value <= 0xFFFF:
            raise MalformedPacket(f"header field {name} = {value} does not fit a uint16")
    if p.packet_count < 1:
        raise MalformedPacket(f"packet count is {p.packet_count}; it must be at least 1")
    # Not `packet_id <= packet_count`: a multi-packet read polls packet i with a count of 1 (assumption A2);
    # `MessageAssembler` checks the ids of a message's packets.
    if p.packet_id < 1:
        raise MalformedPacket(f"packet id is {p.packet_id}; ids start at 1")
    if p.data_size > p.packet_count * BODY_SIZE:
        raise MalformedPacket(f"data size {p.data_size} exceeds what {p.packet_count} packet(s) can carry "
                              f"({p.packet_count * BODY_SIZE} bytes)")
    if len(p.body) != BODY_SIZE:
        raise MalformedPacket(f"packet body is {len(p.body)} bytes, not {BODY_SIZE}")


def encode_packet(packet: Packet) -> bytes:
    """The 64 bytes on the wire."""
    _check_header(packet)
    return _HEADER.pack(packet.packet_id, packet.packet_count, packet.command_id, packet.data_size) + packet.body


def decode_packet(raw: bytes | bytearray | memoryview) -> Packet:
    """Parse 64 bytes from the wire; raises `MalformedPacket` naming what is wrong."""
    raw = bytes(raw)
    if len(raw) != PACKET_SIZE:
        kind = "short" if len(raw) < PACKET_SIZE else "long"
        raise MalformedPacket(f"{kind} packet: {len(raw)} bytes, a packet is exactly {PACKET_SIZE}")
    packet_id, packet_count, command_id, data_size = _HEADER.unpack_from(raw, 0)
    packet = Packet(packet_id, packet_count, command_id, data_size, raw[HEADER_SIZE:])
    _check_header(packet)
    return packet


def split_message(command_id: int, payload: bytes) -> list[Packet]:
    """The packets that carry `payload` as one message: ids 1..count, data size = the whole length (A1)."""
    count = max(1, -(-len(payload) // BODY_SIZE))
    if count > MAX_PACKET_COUNT:
        raise ValueError(f"a message of {len(payload)} bytes needs {count} packets; at most {MAX_PACKET_COUNT}")
    return [make_packet(command_id, payload[i * BODY_SIZE:(i + 1) * BODY_SIZE], data_size=len(payload),
                        packet_id=i + 1, packet_count=count) for i in range(count)]


class MessageAssembler:
    """Collects the packets of one multi-packet message in order and returns the message bytes when complete.

    It refuses (with `MalformedPacket`) a packet out of sequence, of another command, or whose count or data size
    differs from the first packet's: a message is never assembled from pieces of two.
    """

    def __init__(self, command_id: int) -> None:
        self.command_id = command_id
        self._bodies: list[bytes] = []
        self._count = 0
        self._size = 0

    @property
    def next_packet_id(self) -> int:
        return len(self._bodies) + 1

    @property
    def complete(self) -> bool:
        return self._count > 0 and len(self._bodies) == self._count

    def add(self, packet: Packet) -> bytes | None:
        """Add the next packet; the whole message once its last packet is in, else None."""
        if packet.command_id != self.command_id:
            raise MalformedPacket(f"packet of command {packet.command_id} inside a message of command "
                                  f"{self.command_id}")
        if self.complete:
            raise MalformedPacket(f"packet {packet.packet_id} after the message was complete")
        if packet.packet_id != self.next_packet_id:
            raise MalformedPacket(f"packet {packet.packet_id} where packet {self.next_packet_id} was expected")
        if not self._bodies:
            self._count, self._size = packet.packet_count, packet.data_size
        elif (packet.packet_count, packet.data_size) != (self._count, self._size):
            raise MalformedPacket(f"packet {packet.packet_id} says {packet.packet_count} packets / "
                                  f"{packet.data_size} bytes, the message began with {self._count} / {self._size}")
        self._bodies.append(packet.body)
        if self.complete:
            return b"".join(self._bodies)[: self._size]
        return None


def join_packets(packets: list[Packet]) -> bytes:
    """The message carried by a complete, ordered list of packets."""
    if not packets:
        raise MalformedPacket("no packets to join")
    assembler = MessageAssembler(packets[0].command_id)
    message = None
    for packet in packets:
        message = assembler.add(packet)
    if message is None:
        raise MalformedPacket(f"message incomplete: {len(packets)} of {packets[0].packet_count} packets")
    return message
