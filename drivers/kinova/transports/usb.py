"""Kinova packets over USB with pyusb: the arm's own host link (vendor 0x22CD, product 0x0000, interface 0,
interrupt endpoints 0x02 out and 0x82 in, 64-byte packets; docs/reference.md, section 4).

Deliberately thin, because it cannot be tested without an arm: everything it does is one pyusb call. pyusb is
imported only when a USB link is opened (`pip install 'wmra[kinova]'`), so the rest of the driver needs nothing
beyond python-can.
"""

from __future__ import annotations

import errno

from drivers.kinova.errors import LinkClosed, TransportError
from drivers.kinova.packets import PACKET_SIZE
from drivers.kinova.transports.base import Transport

VENDOR_ID = 0x22CD
PRODUCT_ID = 0x0000
INTERFACE = 0
ENDPOINT_OUT = 0x02
ENDPOINT_IN = 0x82


class UsbTransport(Transport):
    def __init__(self, vendor_id: int = VENDOR_ID, product_id: int = PRODUCT_ID) -> None:
        self.vendor_id = vendor_id
        self.product_id = product_id
        self._device = None
        self._usb = None

    @property
    def is_open(self) -> bool:
        return self._device is not None

    def open(self) -> None:
        if self._device is not None:
            return
        try:
            import usb.core
            import usb.util
        except ImportError:
            raise LinkClosed("the USB transport needs pyusb: pip install 'wmra[kinova]'") from None
        self._usb = usb
        try:
            device = usb.core.find(idVendor=self.vendor_id, idProduct=self.product_id)
            if device is None:
                raise LinkClosed(f"no Kinova arm on USB (vendor {self.vendor_id:#06x}, product "
                                 f"{self.product_id:#06x}); is it powered and is the udev rule installed?")
            if device.is_kernel_driver_active(INTERFACE):
                device.detach_kernel_driver(INTERFACE)
            usb.util.claim_interface(device, INTERFACE)
        except usb.core.USBError as e:
            raise LinkClosed(f"cannot open the Kinova arm on USB: {e}") from None
        self._device = device

    def close(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            try:
                self._usb.util.release_interface(device, INTERFACE)
                self._usb.util.dispose_resources(device)
            except Exception:  # noqa: BLE001 - closing must never raise
                pass

    def _require(self):
        if self._device is None:
            raise LinkClosed("the USB link to the Kinova arm is not open")
        return self._device

    def write(self, packet: bytes, timeout_s: float) -> None:
        if len(packet) != PACKET_SIZE:
            raise ValueError(f"a Kinova packet is {PACKET_SIZE} bytes, got {len(packet)}")
        try:
            written = self._require().write(ENDPOINT_OUT, packet, int(timeout_s * 1000))
        except self._usb.core.USBError as e:
            raise self._classify(e) from None
        if written != PACKET_SIZE:
            raise TransportError(f"short USB write: {written} of {PACKET_SIZE} bytes")

    def read(self, timeout_s: float) -> bytes | None:
        try:
            # pyusb treats timeout 0 as "forever"; the shortest real wait is 1 ms.
            data = self._require().read(ENDPOINT_IN, PACKET_SIZE, max(1, int(timeout_s * 1000)))
        except self._usb.core.USBTimeoutError:
            return None
        except self._usb.core.USBError as e:
            raise self._classify(e) from None
        return bytes(data)

    def _classify(self, error: Exception) -> Exception:
        if getattr(error, "errno", None) in (errno.ENODEV, errno.EPIPE, errno.EIO):
            self.close()
            return LinkClosed(f"the Kinova arm left the USB bus: {error}")
        return TransportError(f"USB: {error}")
