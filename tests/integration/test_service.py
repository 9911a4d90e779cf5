"""The real controller service on the simulated arm (pybullet, real time), with real zenoh sessions on loopback:
joystick motion and stop, the watchdog, a killed client, the e-stop latch, recording, the safety limits as seen
from a client, and thousands of fuzzed payloads. Every test uses its own free port on 127.0.0.1."""

from __future__ import annotations

import gc
import json
import logging
import os
import random
import re
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from controller.api import messages as msg
from controller.api.keys import ArmKeys
from controller.api.session import SessionSettings, open_session, raise_transmit_priority, subscribe
from controller.config import load_config
from controller.planning import PlanningProcess
from controller.trajectory import PlanSettings
from controller.safety import limits_from_config
from controller.service import ControllerService
from drivers.jaco.limits import arm_info
from drivers.registry import create_driver

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
KEYS = ArmKeys("jaco")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def service_config(tmp_path, **overrides):
    config = load_config(None)
    config.override("telemetry.enabled", False)
    config.override("teleop.recordings_dir", str(tmp_path / "recordings"))
    config.override("replay.library", str(tmp_path / "library.sqlite"))
    for key, value in overrides.items():
        config.override(key, value)
    return config


@pytest.fixture(scope="module")
def planner():
    config = load_config(None)
    limits = limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1), 100.0)
    p = PlanningProcess(PlanSettings.from_config(config), limits)
    p.start()
    yield p
    p.close()


class Client:
    """A zenoh client of the service, as the joystick and voice clients are."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(SessionSettings(mode="client", connect=(endpoint,)))
        self.states: list[msg.StateMessage] = []
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self._subs = [subscribe(self.session, KEYS.state, self._on_state),
                      subscribe(self.session, KEYS.events, self._on_event)]

    def _on_state(self, sample) -> None:
        s = msg.parse_state(sample.payload.to_bytes())
        with self._lock:
            self.states.append(s)
            del self.states[:-3000]

    def _on_event(self, sample) -> None:
        with self._lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    @property
    def state(self) -> msg.StateMessage:
        with self._lock:
            return self.states[-1]

    def states_since(self, t: float) -> list[msg.StateMessage]:
        with self._lock:
            return [s for s in self.states if s.t >= t]

    def wait_for(self, predicate, timeout_s: float = 3.0) -> msg.StateMessage:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self.states and predicate(self.states[-1]):
                    return self.states[-1]
            time.sleep(0.005)
        raise AssertionError(f"timed out; last state mode {self.states[-1].mode if self.states else None}")

    def joystick(self, linear=(0, 0, 0), angular=(0, 0, 0), fingers=0.0, client=None) -> None:
        cmd = msg.JoystickCommand(np.array(linear, float), np.array(angular, float), fingers, time.time(), client)
        self.session.put(KEYS.joystick, cmd.encode())

    def stream(self, seconds: float, **kw) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.joystick(**kw)
            time.sleep(0.02)

    def query(self, name: str, payload: bytes | None = None, timeout_s: float = 5.0) -> dict:
        replies = list(self.session.get(KEYS.srv(name), payload=payload, timeout=timeout_s))
        assert len(replies) == 1, f"{len(replies)} replies from srv/{name}"
        assert replies[0].ok is not None, f"srv/{name}: zenoh error reply"
        return msg.parse_reply(replies[0].ok.payload.to_bytes())

    def event_kinds(self) -> list[str]:
        with self._lock:
            return [e["event"] for e in self.events]

    def wait_event(self, kind: str, timeout_s: float, run: str | None = None) -> dict:
        """The latest event of this kind (of this run, if given), waiting for one up to `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                found = [e for e in self.events if e["event"] == kind and run in (None, e.get("run"))]
            if found:
                return found[-1]
            time.sleep(0.02)
        raise AssertionError(f"no {kind} event in {timeout_s} s (events: {self.event_kinds()})")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


@pytest.fixture
def running(tmp_path, planner, request):
    """A started service on the simulated arm plus one connected client."""
    overrides = getattr(request, "param", {})
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    driver = create_driver("sim")
    service = ControllerService(service_config(tmp_path, **overrides), driver, listen=[endpoint], planner=planner)
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 5.0)
        yield service, client, endpoint
    finally:
        client.close()
        service.close()


def position(state: msg.StateMessage) -> np.ndarray:
    return np.array(state.pose[:3])


def test_state_is_published_at_100_hz_with_the_documented_fields(running):
    service, client, _ = running
    time.sleep(1.0)
    states = client.states_since(time.time() - 0.9)
    assert 70 <= len(states) <= 100  # at 100 Hz over 0.9 s, allowing for a loaded 2-core machine
    seqs = [s.seq for s in states]
    assert seqs == sorted(seqs)
    s = states[-1]
    assert s.mode == "idle" and len(s.q) == 6 and len(s.pose) == 7 and len(s.fingers) == 3
    assert s.task is None and s.primitive is None and s.faults == []
    timing = [m.loop for m in states if m.loop is not None]  # loop statistics, once a second
    assert 0 <= len(timing) <= 2 and all(t["periods"] > 0 and "jitter_ms_p99" in t for t in timing)
    time.sleep(2.2)
    # Once every `rate_hz` periods (a second at 100 Hz): counted in periods, not seconds, since a loaded machine
    # stretches a second of periods (the window is wide enough for three and a stretch).
    periods = [m.loop["periods"] for m in client.states_since(time.time() - 3.1) if m.loop is not None]
    # (a multiple of 100 apart: a state message lost on the way would skip one)
    assert len(periods) >= 2 and all(b > a and (b - a) % 100 == 0 for a, b in zip(periods, periods[1:])), periods
    status = client.query("status")
    assert status["ok"] and status["mode"] == "idle" and status["loop"]["periods"] > 50
    assert status["safety"]["ee_speed_max_m_s"] == 0.2 and status["safety"]["mouth_m"] is not None


def test_the_start_up_heap_is_frozen_while_the_service_runs(tmp_path, planner):
    """What start-up made (the loop among it) sits in the permanent generation while the service runs, so no
    collection walks it (a full collection of it held the GIL for tens of milliseconds: README, "The peer
    alongside, garbage collection"); once closed, it can be collected again."""
    service = ControllerService(service_config(tmp_path), create_driver("sim"), listen=[f"tcp/127.0.0.1:{free_port()}"],
                                planner=planner)
    frozen_before = gc.get_freeze_count()
    service.start()
    try:
        assert gc.get_freeze_count() > frozen_before + 1000
        assert not any(o is service.loop for o in gc.get_objects())
    finally:
        service.close()
    assert gc.get_freeze_count() == 0
    assert any(o is service.loop for o in gc.get_objects())


def test_joystick_moves_the_arm_and_stop_brings_it_to_rest(running):
    service, client, _ = running
    start = position(client.state)
    client.stream(1.0, linear=(0.0, 0.04, 0.0))
    moving = client.state
    assert moving.mode == "teaching"
    moved = position(moving) - start
    assert moved[1] > 0.02 and abs(moved[0]) < 0.01 and abs(moved[2]) < 0.01  # it went along +y
    client.session.put(KEYS.stop, b"")
    t_stop = time.time()
    client.wait_for(lambda s: s.mode == "idle", 2.0)
    after = client.states_since(t_stop)
    assert after[0].mode in ("teaching", "stopping")
    assert any(s.mode == "stopping" for s in after)
    rest = position(client.state)
    time.sleep(0.3)
    assert np.linalg.norm(position(client.state) - rest) < 0.002
    assert "stop" in client.event_kinds()


def test_a_joystick_held_through_a_stop_must_return_to_neutral_first(running):
    service, client, _ = running
    client.stream(0.5, linear=(0.0, 0.04, 0.0))
    client.session.put(KEYS.stop, b"")
    client.stream(1.0, linear=(0.0, 0.04, 0.0))  # still held: the stop wins, and it stays stopped
    assert client.state.mode == "idle"
    held = position(client.state)
    client.stream(0.3, linear=(0.0, 0.04, 0.0))
    assert np.linalg.norm(position(client.state) - held) < 0.002
    client.stream(0.1)  # back to neutral
    client.stream(0.5, linear=(0.0, 0.04, 0.0))
    assert client.state.mode == "teaching" and position(client.state)[1] > held[1] + 0.005


def test_watchdog_stops_the_arm_when_the_client_goes_silent(running):
    service, client, _ = running
    client.stream(0.6, linear=(0.04, 0.0, 0.0))
    t_silent = time.time()
    assert client.state.mode == "teaching"
    client.wait_for(lambda s: s.mode == "stopping", 1.0)
    detected = client.state.t - t_silent
    assert detected < 0.45  # 200 ms timeout plus delivery on a loaded machine
    client.wait_for(lambda s: s.mode == "idle", 2.0)
    assert "watchdog" in client.event_kinds()
    rest = position(client.state)
    time.sleep(0.3)
    assert np.linalg.norm(position(client.state) - rest) < 0.002


@pytest.mark.parametrize("running", [{"control.joystick_timeout_ms": 1000.0}], indirect=True)
def test_a_killed_client_loses_its_token_and_the_arm_stops(running):
    service, client, endpoint = running
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from controller.api import messages as msg
        from controller.api.keys import ArmKeys
        from controller.api.session import SessionSettings, open_session
        keys = ArmKeys("jaco")
        s = open_session(SessionSettings(mode="client", connect=("{endpoint}",)))
        token = s.liveliness().declare_token(keys.client_token("doomed"))
        print("ready", flush=True)
        while True:
            cmd = msg.JoystickCommand(np.array([0.0, -0.04, 0.0]), np.zeros(3), 0.0, time.time(), "doomed")
            s.put(keys.joystick, cmd.encode())
            time.sleep(0.02)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        client.wait_for(lambda s: s.mode == "teaching", 5.0)
        time.sleep(0.3)
        assert service.loop.owner == "doomed"
        os.kill(proc.pid, signal.SIGKILL)
        t_kill = time.time()
        # The joystick timeout is at its longest allowed here (1 s): the watchdog event says which of the two
        # stopped the arm.
        client.wait_for(lambda s: s.mode in ("stopping", "idle"), 3.0)
        assert client.state.t - t_kill < 2.0
        client.wait_for(lambda s: s.mode == "idle", 2.0)
        reasons = [e.get("reason", "") for e in client.events if e["event"] == "watchdog"]
        assert any("doomed lost" in r for r in reasons)
    finally:
        proc.kill()
        proc.wait(5)


def test_estop_is_latched_until_resume(running):
    service, client, _ = running
    client.stream(0.5, linear=(0.0, 0.0, 0.04))
    client.session.put(KEYS.estop, b"")
    client.wait_for(lambda s: s.mode == "estopped", 1.0)
    latched = position(client.state)
    client.stream(0.5, linear=(0.0, 0.0, 0.04))  # ignored while latched
    assert client.state.mode == "estopped"
    assert np.linalg.norm(position(client.state) - latched) < 0.005
    reply = client.query("resume", msg.encode({}))
    assert reply["ok"] and reply["mode"] == "idle"
    time.sleep(0.3)
    assert client.state.mode == "idle"  # resuming never moves by itself
    assert np.linalg.norm(position(client.state) - latched) < 0.005
    client.stream(0.5, linear=(0.0, 0.0, 0.04))
    assert client.state.mode == "teaching"
    assert position(client.state)[2] > latched[2] + 0.005


def test_streaming_zeros_does_not_start_teaching(running):
    service, client, _ = running
    client.stream(0.4)
    assert client.state.mode == "idle"


def test_end_effector_speed_stays_within_the_limit(running):
    service, client, _ = running
    # far from the mouth, pushing at five times the limit
    client.stream(1.5, linear=(-0.9, 0.0, 0.0))
    states = client.states_since(time.time() - 1.2)
    p = np.array([s.pose[:3] for s in states])
    t = np.array([s.t for s in states])
    speeds = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.maximum(np.diff(t), 1e-3)
    assert np.percentile(speeds, 95) < 0.2 * 1.15  # measured by the client from the simulator's state
    assert any("ee_speed" in s.limits or "joint_speed" in s.limits for s in states)
    client.session.put(KEYS.stop, b"")
    client.wait_for(lambda s: s.mode == "idle", 3.0)


def test_recording_writes_a_demonstration_the_library_can_read(running, tmp_path):
    from learning.demonstrations import read_demonstration

    service, client, _ = running
    reply = client.query("record", msg.RecordRequest("start", "wave", ("say hello",)).encode())
    assert reply["ok"], reply
    client.wait_for(lambda s: s.mode == "recording", 1.0)
    client.stream(1.0, linear=(0.0, 0.03, 0.0))
    time.sleep(0.5)  # the watchdog decelerates the arm; the recording goes on
    assert client.state.mode == "recording"
    stop = client.query("record", msg.RecordRequest("stop").encode())
    assert stop["ok"] and stop["rows"] > 100
    client.wait_for(lambda s: s.mode in ("teaching", "stopping", "idle"), 1.0)
    demo = read_demonstration(stop["path"])
    assert demo.task == "wave" and demo.phrases == ("say hello",)
    assert {"bottle", "cup"} <= set(demo.objects)
    assert 1.2 < demo.duration_s < 2.5
    assert demo.pose[-1, 1] - demo.pose[0, 1] > 0.015
    assert "recording_started" in client.event_kinds()


def test_errors_are_replied_not_raised(running):
    service, client, _ = running
    for name, payload, message in [
        ("task", b'{"v": 1}', "instruction"),
        ("record", b'{"v": 1, "action": "pause"}', "action"),
        ("record", msg.RecordRequest("stop").encode(), "no recording"),
        ("resume", b"not json", "JSON"),
        ("status", b'{"v": 7}', "version"),
        ("task", msg.TaskRequest("drink water").encode(), "library"),
    ]:
        reply = client.query(name, payload)
        assert reply["ok"] is False and message in reply["error"], (name, reply)
    assert client.query("tasks")["tasks"] == []


def _fuzz_payloads(rng: random.Random, n: int) -> list[bytes]:
    """Malformed, unknown-version, stale, non-finite, out-of-range and random payloads (never a valid command)."""
    now = time.time()
    templates = [
        lambda: bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))),
        lambda: json.dumps(rng.choice([None, 1, "x", [1, 2], {"a": 1}])).encode(),
        lambda: json.dumps({"v": rng.choice([0, 2, "1", None, 1.5]), "linear": [0.05, 0, 0]}).encode(),
        lambda: json.dumps({"v": 1, "linear": [0.05, 0, 0], "t": now - rng.uniform(0.3, 1e6)}).encode(),
        lambda: json.dumps({"v": 1, "linear": [0.05, 0, 0], "t": now + rng.uniform(1, 1e6)}).encode(),
        lambda: b'{"v": 1, "linear": [%s, 0, 0]}' % rng.choice([b"NaN", b"Infinity", b"-Infinity", b"1e999"]),
        lambda: json.dumps({"v": 1, "linear": [rng.uniform(1.01, 1e9), 0, 0]}).encode(),
        lambda: json.dumps({"v": 1, "angular": [0, 0, rng.uniform(7, 1e9)]}).encode(),
        lambda: json.dumps({"v": 1, "fingers": rng.uniform(2.01, 1e9)}).encode(),
        lambda: json.dumps({"v": 1, "linear": [0.05] * rng.choice([0, 1, 2, 4, 7])}).encode(),
        lambda: json.dumps({"v": 1, "linear": ["0.05", 0, 0]}).encode(),
        lambda: json.dumps({"v": 1, "linear": [True, 0, 0]}).encode(),
        lambda: json.dumps({"v": 1, "objects": {"mouth": [0, 0, 0, 0, 0, 0, rng.uniform(2, 9)]}}).encode(),
        lambda: b"[" * rng.randint(1000, 20000),
        lambda: json.dumps({"v": 1, "linear": [0.05, 0, 0], "client": rng.choice([1, [], ""])}).encode(),
        *(lambda t=t: rng.choice(t) for t in BEYOND_A_FLOAT.values()),
    ]
    return [rng.choice(templates)() for _ in range(n)]


BIG = b"1" + b"0" * 400  # an integer no float holds: float() of it raises OverflowError
# Per key: payloads whose numbers no float holds (a big integer, a literal overflowing to inf) or are out of range.
BEYOND_A_FLOAT = {
    "cmd/joystick": [b'{"v": 1, "linear": [%s, 0, 0]}' % BIG, b'{"v": 1, "angular": [0, 0, -%s]}' % BIG,
                     b'{"v": 1, "fingers": 1e400}', b'{"v": 1, "linear": [0.05, 0, 0], "t": %s}' % BIG,
                     b'{"v": 1, "linear": [1e308, 1e308, 0]}'],
    "objects": [b'{"v": 1, "objects": {"mouth": [0, 0, %s, 0, 0, 0, 1]}}' % BIG,
                b'{"v": 1, "objects": {"mouth": [1e400, 0, 0, 0, 0, 0, 1]}}',
                b'{"v": 1, "objects": {"mouth": [0, 0, 0, 1e308, 1e308, 0, 1]}}'],
    "srv/task": [b'{"v": 1, "instruction": "drink water", "objects": {"cup": [%s, 0, 0, 0, 0, 0, 1]}}' % BIG,
                 b'{"v": 1, "instruction": "drink water", "objects": {"cup": [0, 0, -1e400, 0, 0, 0, 1]}}'],
    "srv/record": [b'{"v": 1, "action": "start", "task": "wave", "objects": {"cup": [0, 0, 0, 0, 0, 0, %s]}}' % BIG,
                   b'{"v": 1, "action": "start", "task": "wave", "objects": {"cup": [1e400, 0, 0, 0, 0, 0, 1]}}'],
}


def test_fuzzed_payloads_never_move_the_arm_and_never_stop_the_service(running, caplog):
    caplog.set_level(logging.WARNING)
    service, client, _ = running
    rng = random.Random(1234)
    before = np.array(client.state.q)
    objects_before = service.objects.published()
    keys = [KEYS.joystick, KEYS.objects]
    payloads = _fuzz_payloads(rng, 3000)
    for i, payload in enumerate(payloads):
        client.session.put(keys[i % 2], payload)
        if i % 300 == 0:
            for name in ("task", "record", "resume", "status", "tasks"):
                if name in ("status", "tasks", "resume"):
                    continue  # these accept an empty request; fuzz the ones that need fields
                reply = client.query(name, payloads[(i + 1) % len(payloads)])
                assert reply["ok"] is False and "internal error" not in reply["error"], reply
        if i % 50 == 0:
            time.sleep(0.005)
    time.sleep(0.5)
    status = client.query("status")
    assert status["ok"] and status["mode"] == "idle"
    rejected = sum(status["messages"]["rejected"].values())
    assert rejected >= 2900  # every one refused and counted (a few may still be in flight)
    after = np.array(client.state.q)
    assert np.max(np.abs(after - before)) < 1e-3
    assert all(s.mode == "idle" for s in client.states_since(time.time() - 2.0))
    for name, pose in objects_before.items():
        assert np.allclose(service.objects.published()[name], pose)
    # valid commands interleaved with garbage still work
    start = position(client.state)
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        client.joystick(linear=(0.0, 0.04, 0.0))
        client.session.put(KEYS.joystick, rng.choice(payloads))
        time.sleep(0.02)
    assert client.state.mode == "teaching"
    assert position(client.state)[1] - start[1] > 0.01
    assert not [r for r in caplog.records if r.exc_info or r.name.startswith("zenoh")], caplog.text


def wait_received(client: Client, key: str, count: int, timeout_s: float = 5.0) -> dict:
    """The status's message counters once `count` messages on `key` have arrived."""
    deadline = time.monotonic() + timeout_s
    while True:
        messages = client.query("status")["messages"]
        if messages["received"].get(key, 0) >= count or time.monotonic() > deadline:
            return messages
        time.sleep(0.05)


def test_numbers_beyond_a_float_are_rejected_counted_and_logged_once_without_a_traceback(running, caplog):
    caplog.set_level(logging.WARNING)
    service, client, _ = running
    before = np.array(client.state.q)
    objects_before = service.objects.published()
    repeats = 40
    for key in ("cmd/joystick", "objects"):
        payloads = BEYOND_A_FLOAT[key] * repeats
        for payload in payloads:
            client.session.put(KEYS.joystick if key == "cmd/joystick" else KEYS.objects, payload)
        messages = wait_received(client, key, len(payloads))
        assert messages["received"].get(key) == len(payloads)
        assert messages["rejected"].get(key) == len(payloads), messages  # every one counted
        assert "field '" in messages["last_error"], messages
    for key in ("srv/task", "srv/record"):
        for payload in BEYOND_A_FLOAT[key]:
            reply = client.query(key.split("/")[1], payload)
            assert reply["ok"] is False and re.search(r"field 'objects'\['cup'\]\[\d\]", reply["error"]), reply
            assert "internal error" not in reply["error"]
    messages = client.query("status")["messages"]
    assert messages["rejected"]["srv/task"] == messages["received"]["srv/task"] == len(BEYOND_A_FLOAT["srv/task"])
    assert messages["rejected"]["srv/record"] == len(BEYOND_A_FLOAT["srv/record"])
    assert np.max(np.abs(np.array(client.state.q) - before)) < 1e-3 and client.state.mode == "idle"
    for name, pose in objects_before.items():
        assert np.allclose(service.objects.published()[name], pose)
    # No traceback, and one line per key for its kind of error (MessageError) within the 10 s.
    assert not [r for r in caplog.records if r.exc_info or r.name.startswith("zenoh")], caplog.text
    assert "Traceback" not in caplog.text
    for key in BEYOND_A_FLOAT:
        assert sum(r.getMessage().startswith(f"rejected {key}:") for r in caplog.records) == 1, caplog.text


def test_an_exception_in_a_subscriber_is_counted_and_logged_once_never_raised_into_zenoh(running, caplog,
                                                                                        monkeypatch):
    caplog.set_level(logging.WARNING)
    service, client, _ = running

    def broken(*args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(service.loop, "offer_joystick", broken)
    monkeypatch.setattr(service.objects, "update", broken)
    monkeypatch.setattr(service.loop, "client_lost", broken)
    for _ in range(30):
        client.session.put(KEYS.joystick, b'{"v": 1, "linear": [0, 0.01, 0]}')  # no `t`: never stale
        client.session.put(KEYS.objects, msg.ObjectsMessage({"cup": np.array([0.5, 0, 0, 0, 0, 0, 1.0])}).encode())
    token = client.session.liveliness().declare_token(KEYS.client_token("doomed"))
    time.sleep(0.2)
    token.undeclare()                                  # the service hears the token go: client_lost raises
    messages = wait_received(client, "objects", 30)
    deadline = time.monotonic() + 5.0
    while "liveliness" not in messages["rejected"] and time.monotonic() < deadline:
        time.sleep(0.05)
        messages = client.query("status")["messages"]
    assert messages["rejected"] == {"cmd/joystick": 30, "objects": 30, "liveliness": 1}, messages
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert sorted(r.getMessage().split(" (at ")[0] for r in errors) == [
        "cmd/joystick failed: ZeroDivisionError: a bug", "liveliness failed: ZeroDivisionError: a bug",
        "objects failed: ZeroDivisionError: a bug"], caplog.text
    assert not [r for r in caplog.records if r.exc_info or r.name.startswith("zenoh")], caplog.text


def test_a_driver_fault_stops_everything_and_resume_never_moves(running):
    service, client, _ = running
    client.stream(0.5, linear=(0.0, 0.04, 0.0))
    assert client.state.mode == "teaching"
    service.driver.inject_fault("motor overheated")
    state = client.wait_for(lambda s: s.mode == "fault", 1.0)
    assert "motor overheated" in state.faults
    assert "fault" in client.event_kinds()
    time.sleep(0.2)  # the simulated arm settles after its emergency stop
    faulted = position(client.state)
    client.stream(0.4, linear=(0.0, 0.04, 0.0))  # refused while in fault
    assert client.state.mode == "fault" and np.linalg.norm(position(client.state) - faulted) < 0.003
    assert client.query("task", msg.TaskRequest("anything").encode())["ok"] is False
    time.sleep(0.3)  # release the joystick (silence counts as neutral)
    before = position(client.state)
    reply = client.query("resume")
    assert reply["ok"] and reply["mode"] == "idle", reply
    time.sleep(0.3)
    assert client.state.mode == "idle" and client.state.faults == []
    assert np.linalg.norm(position(client.state) - before) < 0.002


def slow_reconnect(driver, seconds: float) -> None:
    """The driver's reconnect takes `seconds` longer, as a simulator started again or a USB link re-opened does."""
    reconnect = driver.reconnect

    def slow() -> None:
        time.sleep(seconds)
        reconnect()

    driver.reconnect = slow


def test_the_state_stream_goes_on_while_resume_reconnects(running):
    service, client, _ = running
    service.driver.inject_fault("motor overheated")
    client.wait_for(lambda s: s.mode == "fault", 1.0)
    slow_reconnect(service.driver, 0.6)
    asked = time.time()
    reply = client.query("resume")
    answered = time.time()
    assert reply["ok"] and reply["mode"] == "idle", reply
    during = [s.t for s in client.states_since(asked) if s.t <= answered]
    assert answered - asked >= 0.6 and len(during) >= 30, (answered - asked, len(during))  # 100 Hz: about 60
    assert max(np.diff([asked, *during, answered])) < 0.3  # no stall the length of the reconnect


def test_an_estop_during_a_resume_wins(running):
    service, client, _ = running
    client.session.put(KEYS.estop, b"")
    client.wait_for(lambda s: s.mode == "estopped", 1.0)
    slow_reconnect(service.driver, 0.6)
    resumed: list[dict] = []
    asking = threading.Thread(target=lambda: resumed.append(client.query("resume")))
    asking.start()
    time.sleep(0.2)
    client.session.put(KEYS.estop, b"")
    asking.join(5.0)
    assert resumed and resumed[0]["ok"] is False and "e-stop or fault came during the resume" in resumed[0]["error"]
    time.sleep(0.2)
    assert client.state.mode == "estopped"
    assert client.query("resume")["mode"] == "idle"  # a resume of its own clears it


def _can_use_sched_fifo() -> bool:
    result = []

    def attempt():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except (OSError, AttributeError):
            result.append(False)

    t = threading.Thread(target=attempt)
    t.start()
    t.join()
    return result[0]


def test_zenoh_transmit_thread_gets_the_configured_real_time_priority(running):
    """[control] transmit_realtime_priority: zenoh's transmit thread ("tx-N"), started with the first link,
    is made SCHED_FIFO at that priority (the state's way out on a busy machine)."""
    if not _can_use_sched_fifo():
        pytest.skip("this process may not use SCHED_FIFO (needs CAP_SYS_NICE)")
    service, client, _ = running
    expected = int(service.config["control"]["transmit_realtime_priority"])
    assert expected > 0

    def transmit_threads():
        out = []
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/comm") as f:
                    if re.fullmatch(r"tx-\d+", f.read().strip()):
                        out.append((os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority))
            except (FileNotFoundError, ProcessLookupError):
                pass
        return out

    deadline = time.monotonic() + 5.0
    threads = transmit_threads()
    while not (threads and all(t == (os.SCHED_FIFO, expected) for t in threads)) and time.monotonic() < deadline:
        time.sleep(0.1)
        threads = transmit_threads()
    assert threads, "zenoh started no transmit thread"
    assert all(t == (os.SCHED_FIFO, expected) for t in threads), threads


def test_a_thread_that_ends_meanwhile_does_not_stop_the_transmit_priority(running, monkeypatch, caplog):
    """A thread listed in /proc/self/task may be gone when its name is read (FileNotFoundError): that is no reason
    to give up on zenoh's transmit thread (a `wmra serve` start once logged exactly that and stayed at normal
    priority)."""
    if not _can_use_sched_fifo():
        pytest.skip("this process may not use SCHED_FIFO (needs CAP_SYS_NICE)")
    service, _, _ = running
    real_listdir = os.listdir
    monkeypatch.setattr(os, "listdir", lambda path: ["999999999", *real_listdir(path)])  # a tid that is gone
    with caplog.at_level(logging.INFO, logger="wmra.zenoh"):
        raise_transmit_priority(service.config.settings.control.transmit_realtime_priority, threading.Event())
    assert "no real-time priority" not in caplog.text
    assert "SCHED_FIFO priority" in caplog.text


def test_subscribers_receive_on_zenohs_one_receive_thread(running):
    """`subscribe` callbacks run on zenoh's receive thread, and that thread is the application runtime's (the
    receive runtime handed over to it by `open_session`'s ZENOH_RUNTIME): one thread wake-up per sample, not
    four. With zenoh-python's default the callback runs on a Python thread of its own; without the hand-over,
    on an "rx-N" thread."""
    from controller.api.session import RUNTIME_PARAMETERS

    runtime = os.environ.get("ZENOH_RUNTIME")
    if runtime is not None and runtime != RUNTIME_PARAMETERS:
        pytest.skip(f"ZENOH_RUNTIME is set in the environment ({runtime!r}): zenoh's threads are arranged by it")
    assert runtime == RUNTIME_PARAMETERS, "open_session did not set ZENOH_RUNTIME"
    service, client, _ = running
    session = open_session(SessionSettings(mode="client", connect=tuple(service.listen)))
    names: list[str] = []
    got = threading.Event()

    def on_state(sample) -> None:
        with open(f"/proc/self/task/{threading.get_native_id()}/comm") as f:
            names.append(f.read().strip())
        got.set()

    sub = subscribe(session, KEYS.state, on_state)
    try:
        assert got.wait(5.0), "no state arrived"
        time.sleep(0.1)
    finally:
        sub.undeclare()
        session.close()
    assert names and all(re.fullmatch(r"app-\d+", n) for n in names), sorted(set(names))
