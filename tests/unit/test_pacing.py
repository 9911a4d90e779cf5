"""The loop's pacing: the wake margin it learns (pure) and its sleep-then-spin wait (on the real clock, checked
only for what cannot depend on the machine's speed: a period never starts before its deadline)."""

import math
import sys
import threading
import time

import pytest

from controller.config import load_config
from controller.loop import ControlLoop
from controller.loop_settings import LoopSettings
from controller.pacing import Spinner, WakeMargin
from controller.safety import limits_from_config
from drivers.jaco.kinematics import jacobian

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from drivers.registry import create_driver  # noqa: E402


def test_a_fresh_margin_is_the_cap_and_learns_the_quantile_of_lateness_plus_the_allowance():
    margin = WakeMargin(0.002, quantile=99.0, allowance_s=1e-4, window=200, update_every=100)
    assert margin.margin_s == 0.002  # knows nothing of the machine yet: keeps its timing while it learns
    for _ in range(99):
        margin.observe(0.3e-3)
    assert margin.margin_s == 0.002  # recomputed every 100 observations, not at each
    margin.observe(0.3e-3)
    assert math.isclose(margin.margin_s, 0.4e-3)
    for _ in range(100):  # the window now holds 100 of 0.3 ms and 100 of 0.8 ms: its p99 is 0.8 ms
        margin.observe(0.8e-3)
    assert math.isclose(margin.margin_s, 0.9e-3)
    for _ in range(200):  # only the window counts: the older, smaller lateness is forgotten
        margin.observe(0.05e-3)
    assert math.isclose(margin.margin_s, 0.15e-3)


def test_the_margin_never_exceeds_its_cap_and_early_wakes_count_as_prompt():
    margin = WakeMargin(0.001, window=100, update_every=100)
    for _ in range(100):
        margin.observe(0.005)  # a machine that wakes 5 ms late: spinning all that would cost half a core
    assert margin.margin_s == 0.001
    for _ in range(100):
        margin.observe(-0.002)
    assert math.isclose(margin.margin_s, 1e-4)


def test_a_zero_cap_never_spins_and_a_bad_cap_is_refused():
    margin = WakeMargin(0.0)
    for _ in range(1000):
        margin.observe(0.004)
    assert margin.margin_s == 0.0
    for bad in (-1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="spin margin cap"):
            WakeMargin(bad)


def test_the_configured_cap_is_at_most_a_quarter_of_the_period():
    config = load_config(None)
    assert LoopSettings.from_config(config).spin_max_s == pytest.approx(float(config["control"]["spin_max_ms"]) / 1e3)
    with pytest.raises(ValueError, match=r"\[control\] spin_max_ms must be between 0 and a quarter of the period "
                                         r"\(2.5 ms at 100 Hz\), got 2.6"):
        LoopSettings(spin_max_s=0.0026)
    assert LoopSettings(rate_hz=50.0, spin_max_s=0.005).spin_max_s == 0.005
    with pytest.raises(ValueError, match="got -1"):
        LoopSettings(spin_max_s=-0.001)


@pytest.mark.parametrize("spin_max_s", [0.0, 0.002])
def test_a_period_never_starts_before_its_deadline(spin_max_s):
    config = load_config(None)
    driver = create_driver("sim", clock="batch")
    driver.connect()
    try:
        loop = ControlLoop(driver, limits_from_config(config.settings.safety, driver.info, 100.0),
                           LoopSettings(spin_max_s=spin_max_s), jacobian)
        early = []
        for _ in range(50):
            deadline = time.monotonic() + 0.004
            loop.pacer.wait_until(deadline)
            early.append(deadline - time.monotonic())
        assert max(early) <= 0.0
        assert loop.pacer.margin.margin_s == spin_max_s  # 50 sleeps: too few to have learned anything yet
    finally:
        driver.disconnect()


def test_a_stop_during_the_spin_is_served_at_once_not_after_it():
    config = load_config(None)
    driver = create_driver("sim", clock="batch")
    driver.connect()
    try:
        loop = ControlLoop(driver, limits_from_config(config.settings.safety, driver.info, 100.0),
                           LoopSettings(spin_max_s=0.002), jacobian)
        loop.tick()
        loop.request_estop("test")
        # The deadline is nearer than the margin: no sleep, straight into the spin, with the e-stop already waiting.
        loop.pacer.wait_until(time.monotonic() + 0.001)
        assert loop.stats.wakeups_for_estop == 1 and loop.mode.value == "estopped"
        loop.request_stop("test")
        loop.pacer.wait_until(time.monotonic() + 0.001)
        assert loop.stats.wakeups_for_stop == 1
    finally:
        driver.disconnect()


def test_the_spin_leaves_the_gil_to_other_threads_and_ends_when_woken():
    spinner = Spinner()
    seen, stop = [], threading.Event()

    def other_thread():
        while not stop.is_set():
            seen.append(time.monotonic())

    old_interval = sys.getswitchinterval()
    # With a long switch interval, a spin that held the GIL would leave the other thread 0.1 s gaps.
    sys.setswitchinterval(0.1)
    try:
        worker = threading.Thread(target=other_thread)
        worker.start()
        time.sleep(0.01)
        start = time.monotonic()
        now, _ = spinner.spin_until(start + 0.3)
        stop.set()
        worker.join()
    finally:
        sys.setswitchinterval(old_interval)
    assert now >= start + 0.3
    during = [t for t in seen if start <= t <= now]
    assert len(during) > 1000 and max(b - a for a, b in zip(during, during[1:])) < 0.05

    waker = threading.Timer(0.02, spinner.wake)
    waker.start()
    start = time.monotonic()
    now, _ = spinner.spin_until(start + 5.0)
    assert now < start + 5.0  # woken, not timed out
    now, _ = spinner.spin_until(time.monotonic() + 5.0)
    assert now < start + 5.0  # the wake stays set until cleared
    spinner.clear()
    now, _ = spinner.spin_until(time.monotonic() + 0.01)
    assert now >= start + 0.01
