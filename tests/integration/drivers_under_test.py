"""The drivers the behavioural contract (test_driver_contract.py) runs against: name -> factory.

A factory returns a `DriverUnderTest`, not yet connected: the driver and how to let time pass on its clock
(`wait(seconds)`): a batch simulator steps its physics, every real-time driver just sleeps. A backend joins the
contract by adding one line here (the Kinova driver on its emulator: `"kinova": ...`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.base import ArmDriver


@dataclass
class DriverUnderTest:
    driver: ArmDriver
    wait: Callable[[float], None]     # let this many seconds of the driver's time pass
    realtime: bool                    # whether wait() is wall-clock time (for pacing a 100 Hz stream)

    def stream_velocity(self, dq_rad_s, duration_s: float, rate_hz: float = 100.0) -> None:
        """Send the same velocity command at `rate_hz` for `duration_s`, as the controller's loop does."""
        period = 1.0 / rate_hz
        dq = np.asarray(dq_rad_s, dtype=float)
        if not self.realtime:
            for _ in range(int(round(duration_s * rate_hz))):
                self.driver.send_joint_velocity(dq)
                self.wait(period)
            return
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < duration_s:
            self.driver.send_joint_velocity(dq)
            k += 1
            time.sleep(max(0.0, start + k * period - time.monotonic()))


def _sim_batch(**options) -> DriverUnderTest:
    from drivers.sim.driver import SimDriver
    driver = SimDriver(clock="batch", **options)
    return DriverUnderTest(driver, driver.advance, realtime=False)


def _sim_realtime(**options) -> DriverUnderTest:
    from drivers.sim.driver import SimDriver
    return DriverUnderTest(SimDriver(clock="realtime", **options), time.sleep, realtime=True)


def _sim_process(**options) -> DriverUnderTest:
    """The real-time simulator in a process of its own (what `wmra serve --driver sim` runs)."""
    from drivers.sim.process import SimProcessDriver
    return DriverUnderTest(SimProcessDriver(**options), time.sleep, realtime=True)


def _kinova_emulator(**options) -> DriverUnderTest:
    """The Kinova protocol driver against the emulated JACO on python-can's virtual bus (real time)."""
    from drivers.kinova.driver import kinova_driver
    # In-process replies take well under a millisecond; the generous timeout rides out a busy CI machine.
    return DriverUnderTest(kinova_driver(transport="emulator", reply_timeout_s=0.5, **options), time.sleep,
                           realtime=True)


# Each factory takes the driver's own options (keyword arguments of its constructor), e.g. command_timeout_s.
DRIVERS: dict[str, Callable[..., DriverUnderTest]] = {
    "sim": _sim_batch,
    "sim_realtime": _sim_realtime,
    "sim_process": _sim_process,
    "kinova": _kinova_emulator,
}
