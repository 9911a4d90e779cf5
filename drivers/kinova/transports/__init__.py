"""How packets reach the arm: one small `Transport` interface, a USB and a CAN-FD implementation."""

from drivers.kinova.transports.base import Transport

__all__ = ["Transport"]
