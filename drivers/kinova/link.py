"""Request/reply over a transport: write one packet, read one, and check that the reply echoes the command id
(docs/reference.md, section 4; libkindrv's `_cmd_out_in`). Typed errors, no retries, no threads: the driver
decides what a failure means.
"""

from __future__ import annotations

from drivers.kinova.commands import QUERY_DATA_SIZE
from drivers.kinova.errors import CommandMismatch, MalformedPacket, ReplyTimeout
from drivers.kinova.packets import MessageAssembler, Packet, decode_packet, encode_packet, make_packet
from drivers.kinova.transports.base import Transport


class KinovaLink:
    def __init__(self, transport: Transport, reply_timeout_s: float = 0.1) -> None:
        if not reply_timeout_s > 0:
            raise ValueError(f"reply_timeout_s must be positive, got {reply_timeout_s}")
        self.transport = transport
        self.reply_timeout_s = reply_timeout_s
        self.round_trips = 0
        self.stale_replies_dropped = 0

    def request(self, command_id: int, payload: bytes = b"", *, data_size: int | None = None,
                packet_id: int = 1) -> Packet:
        """Send one packet and return the arm's reply packet."""
        # A reply that arrived after an earlier request timed out would otherwise be taken for this one's.
        self.stale_replies_dropped += self.transport.discard_pending()
        request = make_packet(command_id, payload, data_size=data_size, packet_id=packet_id)
        self.transport.write(encode_packet(request), self.reply_timeout_s)
        raw = self.transport.read(self.reply_timeout_s)
        if raw is None:
            raise ReplyTimeout(f"no reply to command {command_id} within {self.reply_timeout_s * 1000:.0f} ms")
        reply = decode_packet(raw)
        if reply.command_id != command_id:
            raise CommandMismatch(f"reply carries command id {reply.command_id}, the request was {command_id}")
        if reply.packet_id != packet_id:
            raise MalformedPacket(f"reply is packet {reply.packet_id} of command {command_id}, "
                                  f"packet {packet_id} was asked for")
        self.round_trips += 1
        return reply

    def send_only(self, command_id: int, payload: bytes = b"") -> None:
        """Write one packet without waiting for its reply (for a best-effort stop after a fault); the next
        `request` discards the reply if one comes."""
        self.transport.write(encode_packet(make_packet(command_id, payload)), self.reply_timeout_s)

    def query(self, command_id: int) -> bytes:
        """A single-packet query (data size 1, empty body, as libkindrv sends them); the reply's data."""
        return self.request(command_id, data_size=QUERY_DATA_SIZE).data

    def query_message(self, command_id: int) -> bytes:
        """A multi-packet query, read packet by packet (assumption A2: the host polls packet id 1..count)."""
        assembler = MessageAssembler(command_id)
        while True:
            reply = self.request(command_id, data_size=QUERY_DATA_SIZE, packet_id=assembler.next_packet_id)
            message = assembler.add(reply)
            if message is not None:
                return message
