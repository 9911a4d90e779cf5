"""The Kinova driver's settings, typed: what `[kinova]` in the configuration holds, nested by transport.

The TOML keys stay flat (`usb_vendor_id`, `can_channel`, ...), as users' files have them; `KinovaConfig.from_options`
reads them into this shape and refuses a key it does not know, naming it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from drivers.kinova import units

TRANSPORTS = ("usb", "can", "emulator")


@dataclass(frozen=True)
class UsbSettings:
    vendor_id: int = 0x22CD
    product_id: int = 0x0000


@dataclass(frozen=True)
class CanSettings:
    """The CAN bus of a CAN-FD bridge (python-can's interface and channel) and the arm's two frame ids."""

    interface: str = "socketcan"
    channel: str = "can0"
    host_to_arm_id: int = 0x100
    arm_to_host_id: int = 0x101
    extended_id: bool = False


@dataclass(frozen=True)
class KinovaConfig:
    transport: str = "usb"                       # one of TRANSPORTS
    rate_hz: float = 100.0                       # the link thread's control rate
    reply_timeout_s: float = 0.1
    command_timeout_s: float = 0.1               # a velocity command holds this long without a new one
    finger_closed_units: float = units.FINGER_CLOSED_UNITS
    usb: UsbSettings = field(default_factory=UsbSettings)
    can: CanSettings = field(default_factory=CanSettings)
    emulator_channel: str = "wmra-kinova-emulator"   # python-can virtual channel prefix of the emulated arm

    def __post_init__(self) -> None:
        if self.transport not in TRANSPORTS:
            raise ValueError(f"[kinova] transport {self.transport!r} is not one of {', '.join(TRANSPORTS)}")
        for key in ("reply_timeout_s", "rate_hz", "command_timeout_s", "finger_closed_units"):
            value = getattr(self, key)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"[kinova] {key} must be a positive number, got {value!r}")

    @property
    def period_s(self) -> float:
        return 1.0 / float(self.rate_hz)

    @classmethod
    def from_options(cls, **options: Any) -> "KinovaConfig":
        """From the flat `[kinova]` keys (`usb_*` and `can_*` nest under `usb` and `can`)."""
        nested: dict[str, dict[str, Any]] = {"usb": {}, "can": {}}
        flat: dict[str, Any] = {}
        own = {f.name for f in dataclasses.fields(cls)} - set(nested)
        for key, value in options.items():
            group, _, name = key.partition("_")
            if group in nested and name in {f.name for f in dataclasses.fields(_GROUPS[group])}:
                nested[group][name] = value
            elif key in own:
                flat[key] = value
            else:
                raise ValueError(f"[kinova] has no key {key!r}")
        return cls(**flat, usb=UsbSettings(**nested["usb"]), can=CanSettings(**nested["can"]))


_GROUPS = {"usb": UsbSettings, "can": CanSettings}
