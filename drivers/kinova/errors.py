"""What can go wrong on the link to a Kinova arm, one exception per fault the driver reports.

Each carries a short `fault` code; the driver turns a caught error into `"<code>: <detail>"` in
`ArmState.faults` and never lets it reach the control loop.
"""

from __future__ import annotations

from typing import ClassVar


class KinovaLinkError(Exception):
    """A failure of the link or of the arm's reply; the base of every fault below."""

    fault: ClassVar[str] = "link_error"


class ReplyTimeout(KinovaLinkError):
    """No reply within the reply timeout (an arm that hangs, or one that is gone)."""

    fault = "reply_timeout"


class CommandMismatch(KinovaLinkError):
    """The reply did not echo the command id of the request."""

    fault = "command_mismatch"


class MalformedPacket(KinovaLinkError):
    """A packet that is not 64 bytes, or whose header or payload cannot be what the protocol allows."""

    fault = "malformed_packet"


class LinkClosed(KinovaLinkError):
    """The bus or device is closed or gone (CAN bus shut down, USB device unplugged)."""

    fault = "link_closed"


class TransportError(KinovaLinkError):
    """Any other failure of the transport underneath (a USB or CAN error while the link is still open)."""

    fault = "transport_error"
