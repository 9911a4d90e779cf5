"""The thin USB transport: without pyusb it fails with an install hint; with a stand-in for pyusb (the hardware
boundary) it uses the documented endpoints, sizes and timeouts and maps USB errors to link faults."""

import errno
import sys
import types

import pytest

from drivers.kinova.errors import LinkClosed, TransportError
from drivers.kinova.transports.usb import UsbTransport


def test_without_pyusb_open_is_a_link_fault_with_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "usb", None)    # import usb -> ImportError, whether installed or not
    with pytest.raises(LinkClosed, match=r"pip install 'wmra\[kinova\]'"):
        UsbTransport().open()


class FakeDevice:
    def __init__(self):
        self.calls = []
        self.read_error = None

    def is_kernel_driver_active(self, interface):
        return False

    def write(self, endpoint, data, timeout_ms):
        self.calls.append(("write", endpoint, bytes(data), timeout_ms))
        return len(data)

    def read(self, endpoint, size, timeout_ms):
        self.calls.append(("read", endpoint, size, timeout_ms))
        if self.read_error:
            raise self.read_error
        return bytearray(64)


@pytest.fixture
def fake_pyusb(monkeypatch):
    device = FakeDevice()
    core = types.ModuleType("usb.core")
    util = types.ModuleType("usb.util")

    class USBError(IOError):
        def __init__(self, message, errno_=None):
            super().__init__(message)
            self.errno = errno_

    class USBTimeoutError(USBError):
        pass

    core.USBError, core.USBTimeoutError = USBError, USBTimeoutError
    found = {}

    def find(idVendor, idProduct):
        found["ids"] = (idVendor, idProduct)
        return device

    core.find = find
    util.claim_interface = lambda dev, interface: found.setdefault("claimed", interface)
    util.release_interface = lambda dev, interface: found.setdefault("released", interface)
    util.dispose_resources = lambda dev: None
    usb = types.ModuleType("usb")
    usb.core, usb.util = core, util
    for name, module in (("usb", usb), ("usb.core", core), ("usb.util", util)):
        monkeypatch.setitem(sys.modules, name, module)
    return device, core, found


def test_endpoints_sizes_timeouts_and_error_mapping(fake_pyusb):
    device, core, found = fake_pyusb
    transport = UsbTransport()
    transport.open()
    assert found["ids"] == (0x22CD, 0x0000) and found["claimed"] == 0
    transport.write(bytes(64), 1.0)
    assert device.calls[-1] == ("write", 0x02, bytes(64), 1000)
    assert transport.read(0.1) == bytes(64)
    assert device.calls[-1] == ("read", 0x82, 64, 100)
    with pytest.raises(ValueError, match="64 bytes"):
        transport.write(bytes(10), 1.0)
    device.read_error = core.USBTimeoutError("timeout", errno.ETIMEDOUT)
    assert transport.read(0.1) is None
    device.read_error = core.USBError("pipe", errno.EOVERFLOW)
    with pytest.raises(TransportError):
        transport.read(0.1)
    device.read_error = core.USBError("no such device", errno.ENODEV)
    with pytest.raises(LinkClosed, match="left the USB bus"):
        transport.read(0.1)
    assert not transport.is_open and found["released"] == 0
    with pytest.raises(LinkClosed, match="not open"):
        transport.write(bytes(64), 1.0)
