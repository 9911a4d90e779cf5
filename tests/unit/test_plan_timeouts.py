"""Plan timeouts on one thread (controller.planning.Timeouts): each fires once after its delay unless cancelled, and a
nearer deadline added while the thread waits for a farther one is not held up by it."""

import threading
import time

from controller.planning import Timeouts


def test_a_timeout_fires_once_after_its_delay_and_a_cancelled_one_never():
    timeouts = Timeouts()
    fired, cancelled = [], threading.Event()
    start = time.monotonic()
    timeouts.add(0.05, lambda: fired.append(time.monotonic() - start))
    handle = timeouts.add(0.05, cancelled.set)
    timeouts.cancel(handle)
    time.sleep(0.4)
    assert len(fired) == 1 and fired[0] >= 0.05
    assert not cancelled.is_set()


def test_a_nearer_deadline_is_not_held_up_by_a_farther_one_and_one_failing_callback_spares_the_rest():
    timeouts = Timeouts()
    far, near = threading.Event(), threading.Event()
    timeouts.add(30.0, far.set)  # the thread now waits for this one
    time.sleep(0.05)
    start = time.monotonic()
    timeouts.add(0.05, lambda: 1 / 0)
    timeouts.add(0.05, near.set)
    assert near.wait(5.0), "the nearer deadline waited for the farther one"
    assert time.monotonic() - start >= 0.05 and not far.is_set()
    assert [t.name for t in threading.enumerate()].count("wmra-plan-timeouts") >= 1
