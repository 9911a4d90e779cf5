"""The service's start and end: SIGTERM of a real `wmra serve` (the arm stopped first, a last `stopping` then
`disconnected` state with its event, a pending srv/task answered with an error, the process gone within 3 s), the
paths refused at start-up before the arm is connected, and a telemetry process that dies reported in one line."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from controller.api import messages as msg
from controller.errors import WmraError
from controller.service import ControllerService
from drivers.registry import create_driver

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from processes import process_is_running, still_running_after  # noqa: E402
from test_service import KEYS, Client, free_port, planner, running, service_config  # noqa: E402,F401  (fixtures)
from test_service_clients import children_of, exit_code, serve_log_tail, served_process  # noqa: E402
from waiting import wait_until  # noqa: E402

SIGTERM_EXIT_S = 3.0


def spawned_children(pid: int) -> list[int]:
    """`pid`'s children started by multiprocessing's spawn (the planner, telemetry), oldest first."""
    found = []
    for child in children_of(pid):
        try:
            with open(f"/proc/{child}/cmdline", "rb") as f:
                if b"spawn_main" not in f.read():
                    continue
            with open(f"/proc/{child}/stat") as f:
                found.append((int(f.read().rsplit(")", 1)[1].split()[19]), child))  # field 22: start time
        except OSError:
            continue
    return [child for _, child in sorted(found)]


@pytest.fixture
def served(tmp_path):
    """`wmra serve` in its own process with telemetry to an .rrd file and no library; READY=1 awaited."""
    with served_process(tmp_path, 90.0) as (proc, endpoint, _, notify):
        yield proc, endpoint, notify


def test_sigterm_stops_the_arm_publishes_the_last_state_answers_a_pending_task_and_ends_within_3_s(served, tmp_path):
    proc, endpoint, notify = served
    client = Client(endpoint)
    planning = None
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
        rrd = tmp_path / "telemetry.rrd"  # telemetry logging (its start takes seconds beside busy cores)
        assert wait_until(lambda: rrd.exists() and rrd.stat().st_size > 1000, 90.0), "telemetry never logged"
        # The planning process is the first one the service spawns (telemetry follows): stopped, the plan of the
        # task below never comes, as with a long plan in progress.
        spawned = spawned_children(proc.pid)
        assert len(spawned) == 2, f"expected the planner and telemetry processes, found {spawned}"
        planning = spawned[0]
        os.kill(planning, signal.SIGSTOP)
        replies: list = []
        asking = threading.Thread(target=lambda: replies.extend(client.session.get(
            KEYS.srv("task"), payload=json.dumps({"v": 1, "instruction": "touch the marker"}), timeout=30.0)))
        asking.start()
        planning_state = client.wait_for(lambda s: s.mode == "replaying", 5.0)
        time.sleep(0.3)
        assert not replies  # still waiting on its plan
        children = children_of(proc.pid)
        t_signal = time.time()
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert exit_code(proc, tmp_path, 20.0) == 0
        took_s = time.monotonic() - sent
        asking.join(10.0)
    finally:
        if planning is not None and process_is_running(planning):
            os.kill(planning, signal.SIGKILL)
        client.close()
    print(f"wmra serve ended {took_s:.2f} s after SIGTERM")
    assert took_s < SIGTERM_EXIT_S, f"wmra serve took {took_s:.2f} s to end; its log ends:\n{serve_log_tail(tmp_path)}"
    assert not still_running_after(children, 5.0), "the service's processes (the stopped planner too) must end"

    assert len(replies) == 1 and replies[0].ok is not None
    reply = msg.parse_reply(replies[0].ok.payload.to_bytes())
    assert reply["ok"] is False and reply["run"] == planning_state.run
    assert "shutting down" in reply["error"] and "SIGTERM" in reply["error"]

    after = [s.mode for s in client.states_since(t_signal)]
    assert after[-1] == "disconnected" and after.count("disconnected") == 1, after
    assert after[-2] == "stopping" and set(after) <= {"replaying", "stopping", "disconnected"}, after
    last = client.states[-1]
    assert not np.any(last.sent) and np.all(np.abs(last.dq) < np.radians(0.5))  # at rest, nothing sent
    modes = [(e["mode"], e["reason"]) for e in client.events if e["event"] == "mode" and e["t"] >= t_signal]
    assert [m for m, _ in modes] == ["stopping", "disconnected"] and all("SIGTERM" in r for _, r in modes), modes
    failed = [e for e in client.events if e["event"] == "task_failed"]
    assert [e["run"] for e in failed] == [planning_state.run]
    notify.settimeout(2.0)
    assert notify.recv(4096).decode().startswith("STOPPING=1")
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.path.exists(rerun):  # telemetry closed its recording on the way out
        verified = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
        assert verified.returncode == 0, verified.stderr


def test_closing_brings_a_moving_arm_to_rest_before_the_last_state(running):
    service, client, _ = running
    client.stream(0.8, linear=(0.0, 0.04, 0.0))
    assert client.state.mode == "teaching" and np.any(client.state.sent)
    held = threading.Event()

    def keep_pushing() -> None:  # a joystick still held while the service ends never moves the arm again
        while not held.is_set():
            client.joystick(linear=(0.0, 0.04, 0.0))
            time.sleep(0.02)

    pusher = threading.Thread(target=keep_pushing)
    pusher.start()
    t_close = time.time()
    try:
        service.close("test")
    finally:
        held.set()
        pusher.join(2.0)
    time.sleep(0.3)
    after = client.states_since(t_close)
    modes = [s.mode for s in after]
    first_stopping = modes.index("stopping")
    assert set(modes[:first_stopping]) <= {"teaching"} and modes[-1] == "disconnected", modes
    assert set(modes[first_stopping:-1]) == {"stopping"}, modes  # never back to idle or teaching
    speeds = [float(np.max(np.abs(s.sent))) for s in after[first_stopping:-1]]
    assert speeds[0] > 0.0 and speeds[-1] < np.radians(0.5), speeds  # decelerated through the filter to rest
    assert np.all(np.abs(after[-1].dq) < np.radians(0.5)) and not np.any(after[-1].sent)
    kinds = client.event_kinds()
    assert "stop" in kinds and kinds[-1] == "mode" and client.events[-1]["mode"] == "disconnected"


# ----- start-up refusals ------------------------------------------------------------------------------------

def _sqlite_of_another_application(path) -> None:
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE notes(text TEXT)")
    conn.close()


def _refusal_cases():
    def rrd_directory(tmp_path):
        (tmp_path / "rrd").mkdir()
        return {"rrd": str(tmp_path / "rrd")}, ["rrd", str(tmp_path / "rrd"), "is a directory"]

    def rrd_under_a_file(tmp_path):
        (tmp_path / "file").write_text("x")
        path = tmp_path / "file" / "t.rrd"
        return {"rrd": str(path)}, [str(path), f"{tmp_path / 'file'} is not a directory"]

    def recordings_under_a_file(tmp_path):
        (tmp_path / "file").write_text("x")
        path = tmp_path / "file" / "recordings"
        return {"teleop.recordings_dir": str(path)}, ["[teleop] recordings_dir", str(path), "is not a directory"]

    def library_of_text(tmp_path):
        (tmp_path / "lib.sqlite").write_text("tasks: none\n")
        return {"replay.library": str(tmp_path / "lib.sqlite")}, ["[replay] library", "not a wmra library"]

    def library_of_another_application(tmp_path):
        _sqlite_of_another_application(tmp_path / "lib.sqlite")
        return {"replay.library": str(tmp_path / "lib.sqlite")}, ["[replay] library", "another application"]

    return [rrd_directory, rrd_under_a_file, recordings_under_a_file, library_of_text, library_of_another_application]


@pytest.mark.parametrize("case", _refusal_cases(), ids=lambda c: c.__name__)
def test_start_up_refuses_an_unusable_path_in_one_line_before_connecting_the_arm(tmp_path, case):
    overrides, needles = case(tmp_path)
    rrd = overrides.pop("rrd", str(tmp_path / "telemetry.rrd"))
    paths = sorted(tmp_path.rglob("*"))
    files = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in paths if p.is_file()}
    driver = create_driver("sim")
    connects = []
    driver.connect = lambda: connects.append(1)  # noqa: E731 - the arm must not be touched
    service = ControllerService(service_config(tmp_path, **overrides), driver, listen=[f"tcp/127.0.0.1:{free_port()}"],
                                telemetry=True, rrd=rrd)  # (refused before any planner is made)
    with pytest.raises(WmraError) as refused:
        service.start()
    service.close()
    message = str(refused.value)
    assert "\n" not in message and all(n in message for n in needles), message
    assert not connects
    assert sorted(tmp_path.rglob("*")) == paths  # nothing created (no recordings directory, no .rrd)
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in files} == files  # nothing written


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes to a read-only directory anyway")
def test_start_up_refuses_a_read_only_recordings_directory(tmp_path):
    (tmp_path / "ro").mkdir(mode=0o555)
    service = ControllerService(service_config(tmp_path, **{"teleop.recordings_dir": str(tmp_path / "ro" / "r")}),
                                create_driver("sim"), listen=[f"tcp/127.0.0.1:{free_port()}"])
    with pytest.raises(WmraError, match="is not writable"):
        service.start()
    service.close()


def test_a_wmra_library_is_accepted_and_left_untouched(tmp_path, planner):
    from learning.library import LibraryContent, write_library

    write_library(tmp_path / "lib.sqlite", LibraryContent())
    before = ((tmp_path / "lib.sqlite").read_bytes(), (tmp_path / "lib.sqlite").stat().st_mtime_ns)
    listing = sorted(tmp_path.iterdir())
    service = ControllerService(service_config(tmp_path, **{"replay.library": str(tmp_path / "lib.sqlite")}),
                                create_driver("sim"), listen=[f"tcp/127.0.0.1:{free_port()}"], planner=planner)
    service.start()
    service.close()
    assert ((tmp_path / "lib.sqlite").read_bytes(), (tmp_path / "lib.sqlite").stat().st_mtime_ns) == before
    assert sorted(tmp_path.iterdir()) == listing  # no journal or other file left


def test_a_missing_library_still_starts_and_each_task_is_refused_with_the_reason(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    missing = tmp_path / "missing.sqlite"
    service = ControllerService(service_config(tmp_path, **{"replay.library": str(missing)}), create_driver("sim"),
                                listen=[endpoint])  # its own planner, reading [replay] library
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
        reply = client.query("task", json.dumps({"v": 1, "instruction": "drink"}).encode(), timeout_s=120.0)
        assert reply["ok"] is False and str(missing) in reply["error"] and "does not exist" in reply["error"]
        assert client.query("tasks")["tasks"] == []
    finally:
        client.close()
        service.close()
    assert not missing.exists()


def test_serve_with_an_rrd_directory_exits_with_one_line_naming_it(tmp_path):
    (tmp_path / "rrd").mkdir()
    config = tmp_path / "wmra.toml"
    config.write_text(f'[replay]\nlibrary = "{tmp_path / "library.sqlite"}"\n'
                      f'[teleop]\nrecordings_dir = "{tmp_path / "recordings"}"\n')
    done = subprocess.run([sys.executable, "-m", "controller.cli", "serve", "--config", str(config), "--listen",
                           f"tcp/127.0.0.1:{free_port()}", "--rrd", str(tmp_path / "rrd")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert done.stderr.splitlines() == [f"wmra: error: --rrd / [telemetry] rrd {tmp_path / 'rrd'}: is a directory, "
                                        f"not an .rrd file"], done.stderr


# ----- telemetry dying later --------------------------------------------------------------------------------

def _telemetry_errors(caplog) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name == "wmra.telemetry" and r.levelno >= logging.ERROR]


def test_a_telemetry_process_killed_later_is_reported_in_one_line_and_the_service_runs_on(tmp_path, planner,
                                                                                           caplog):
    caplog.set_level(logging.INFO, logger="wmra")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = ControllerService(service_config(tmp_path), create_driver("sim"), listen=[endpoint], planner=planner,
                                telemetry=True, rrd=str(tmp_path / "t.rrd"))
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
        telemetry = [p for p in multiprocessing.active_children() if p.name == "wmra-telemetry"]
        assert len(telemetry) == 1
        os.kill(telemetry[0].pid, signal.SIGKILL)
        assert wait_until(lambda: _telemetry_errors(caplog), 10.0), "the telemetry process's end was not reported"
        t_reported = time.time()
        time.sleep(0.3)
        assert client.states_since(t_reported) and client.state.mode == "idle"  # the service runs on
    finally:
        client.close()
        service.close()
    errors = _telemetry_errors(caplog)
    assert len(errors) == 1 and errors[0].exc_info is None
    line = errors[0].getMessage()
    assert "\n" not in line and "telemetry process ended" in line and f"exit code {-signal.SIGKILL}" in line, line


def test_a_failing_telemetry_process_reports_its_error_in_one_line_not_a_traceback(tmp_path, caplog, capfd):
    from controller.telemetry import TelemetryProcess

    caplog.set_level(logging.INFO, logger="wmra")
    (tmp_path / "rrd").mkdir()  # what the start-up check refuses, given to the process itself
    telemetry = TelemetryProcess(f"tcp/127.0.0.1:{free_port()}", "jaco", str(tmp_path / "rrd"), "")
    telemetry.start()
    try:
        assert wait_until(lambda: _telemetry_errors(caplog), 120.0), "the telemetry process's end was not reported"
    finally:
        telemetry.close(1.0)
    errors = _telemetry_errors(caplog)
    assert len(errors) == 1 and errors[0].exc_info is None
    line = errors[0].getMessage()
    assert "\n" not in line and "exit code 1" in line and "goes on without telemetry" in line, line
    assert "Traceback" not in capfd.readouterr().err


def test_every_start_writes_a_new_rrd_and_a_second_start_leaves_the_first_intact(tmp_path, planner):
    """Without --rrd, [telemetry] rrd_dir: each service start writes its own timestamped .rrd (never an earlier
    one's name), and a second start leaves the first one's recording as it was."""
    folder = tmp_path / "telemetry"
    written = []
    for _ in range(2):
        config = service_config(tmp_path, **{"telemetry.enabled": True, "telemetry.rrd": "",
                                             "telemetry.rrd_dir": str(folder), "telemetry.keep_rrd": 5})
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        service = ControllerService(config, create_driver("sim"), listen=[endpoint], planner=planner)
        service.start()
        try:
            rrd = service.rrd
            assert rrd and os.path.dirname(rrd) == str(folder) and rrd not in written
            assert wait_until(lambda: os.path.getsize(rrd) > 1000, 90.0), "telemetry never logged"
        finally:
            service.close()
        written.append(rrd)
        if len(written) == 1:
            first_bytes = open(written[0], "rb").read()
    assert open(written[0], "rb").read() == first_bytes
    assert sorted(str(p) for p in folder.glob("wmra-*.rrd")) == sorted(written)
