"""The service's rejection counters and their rate-limited log: one line per key and kind of error every 10 s,
with the count of those left out, and never a traceback."""

import logging

from controller.api.messages import MessageError
from controller.rejections import MAX_KINDS, Counters, RateLimitedLog

LOGGER = "wmra.test.rejections"


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def counters(clock):
    return Counters(log=RateLimitedLog(logging.getLogger(LOGGER), 10.0, clock))


def lines(caplog):
    return [r.getMessage() for r in caplog.records if r.name == LOGGER]


def test_one_line_per_key_and_kind_every_interval_with_the_count_left_out(caplog):
    clock = Clock()
    c = counters(clock)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        for i in range(1000):
            c.reject("cmd/joystick", MessageError(f"cmd/joystick: field 'linear'[0] is bad {i}"))
            clock.now += 0.001  # 1000 messages in one second
        c.reject("objects", MessageError("objects: missing field 'objects'"))  # another key: its own line
        c.reject("cmd/joystick", RuntimeError("not now"))  # another kind: its own line
        assert lines(caplog) == ["rejected cmd/joystick: field 'linear'[0] is bad 0",
                                 "rejected objects: missing field 'objects'",
                                 "rejected cmd/joystick: not now"]
        clock.now = 1000.0 + 10.0  # 10 s after the first line: the next one goes out, counting the 999 left out
        c.reject("cmd/joystick", MessageError("cmd/joystick: late"))
        c.reject("cmd/joystick", MessageError("cmd/joystick: later"))
        clock.now = 1019.99  # still within 10 s of that line: left out
        c.reject("cmd/joystick", MessageError("cmd/joystick: left out"))
        clock.now = 1020.0
        c.reject("cmd/joystick", MessageError("cmd/joystick: much later"))
    assert lines(caplog)[3:] == [
        "rejected cmd/joystick: late (999 more like it since the last line, not logged)",
        "rejected cmd/joystick: much later (2 more like it since the last line, not logged)"]
    # every one counted, logged or not
    assert c.as_dict()["rejected"] == {"cmd/joystick": 1005, "objects": 1}
    assert c.last_error == "cmd/joystick: much later"


def test_an_unexpected_exception_is_one_error_line_saying_where_never_a_traceback(caplog):
    clock = Clock()
    c = counters(clock)

    def handler():
        float(10 ** 400)

    with caplog.at_level(logging.INFO, logger=LOGGER):
        for _ in range(50):
            try:
                handler()
            except Exception as e:  # noqa: BLE001 - as the service's callbacks catch it
                c.failed("objects", e)
    records = [r for r in caplog.records if r.name == LOGGER]
    assert len(records) == 1 and records[0].levelno == logging.ERROR
    assert records[0].exc_info is None and "Traceback" not in caplog.text
    line = records[0].getMessage()
    assert line.startswith("objects failed: OverflowError: int too large to convert to float (at ")
    assert "test_rejections.py" in line and "in handler)" in line and "\n" not in line
    assert c.rejected == {"objects": 50}


def test_a_line_is_one_line_of_bounded_length_and_the_kinds_remembered_are_bounded(caplog):
    clock = Clock()
    c = counters(clock)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        c.reject("srv/task", ValueError("first\nsecond" + "x" * 5000))
        for i in range(MAX_KINDS + 50):
            c.log.log(logging.WARNING, "srv/task", f"Kind{i}", "m")
    logged = lines(caplog)
    assert logged[0].startswith("rejected srv/task: first\\nsecond") and len(logged[0]) < 600
    assert c.log.remembered <= MAX_KINDS + 1  # past MAX_KINDS, further kinds share one entry
    assert len(logged) <= MAX_KINDS + 1
