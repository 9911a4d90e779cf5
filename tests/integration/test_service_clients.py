"""`wmra serve` as a real process (as systemd runs it: sd_notify on a local socket, telemetry to an .rrd file),
driven by the real clients: `wmra say` (one-shot: its exit does not stop the replay it started; "stop" stops),
and the joystick client's session (its token going away stops the arm). Plus the clients' pure parts."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from controller.api.keypoints import KeypointsRequest
from controller.api.keys import ArmKeys
from controller.api.session import SessionSettings, open_session
from controller.clients.joystick import JS_EVENT, JoystickClient, Keys, decode_js_event
from controller.clients.say import match_instruction
from controller.teleop import JoystickMode, twist_from_axes

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from processes import still_running_after  # noqa: E402
from test_service import Client, free_port, planner, running  # noqa: E402,F401  (planner, running: fixtures)
from test_service_replay import NEW_MARKER, build_library  # noqa: E402

TASKS = [{"name": "drink water", "phrases": ["drink", "i am thirsty"]},
         {"name": "pour water", "phrases": ["pour", "fill the cup"]}]


def test_keys_latch_and_a_mode_switch_releases_them():
    keys = Keys()
    keys.press("w")
    keys.press("d")
    assert keys.axes.tolist() == [1.0, -1.0, 0.0]
    keys.press("s")
    assert keys.axes[0] == -1.0  # the opposite key reverses, it does not add
    assert keys.press("m") == "mode" and keys.mode is JoystickMode.WRIST and not np.any(keys.axes)
    keys.press("r")
    linear, angular, fingers = twist_from_axes(keys.mode, keys.axes, 0.05, 0.3, 0.5)
    assert not np.any(linear) and angular.tolist() == [0.0, 0.0, 0.3]
    keys.press("\t")
    assert keys.mode is JoystickMode.FINGERS
    keys.press("a")  # only w / s mean something for the fingers
    keys.press("w")
    assert twist_from_axes(keys.mode, keys.axes, 0.05, 0.3, 0.5)[2] == 0.5
    keys.press(" ")
    assert not np.any(keys.axes)
    assert [keys.press(k) for k in "x!ucq"] == ["stop", "estop", "resume", "record", "quit"]


def test_gamepad_events_decode_from_the_kernel_layout():
    # struct js_event {u32 time; s16 value; u8 type; u8 number}, little endian, written out by hand
    assert decode_js_event(bytes([0x10, 0, 0, 0, 0xFF, 0x7F, 0x02, 0x01])) == ("axis", 1, 1.0)
    assert decode_js_event(bytes([0x10, 0, 0, 0, 0x01, 0x00, 0x01, 0x03])) == ("button", 3, 1.0)
    assert decode_js_event(bytes([0, 0, 0, 0, 0x00, 0x80, 0x82, 0x00])) == ("axis", 0, -1.0)  # init event
    assert decode_js_event(b"\x00" * 7) is None and JS_EVENT.size == 8


def test_say_matches_phrases_and_asks_when_unclear():
    assert match_instruction("Drink!", TASKS).task == "drink water"
    assert match_instruction("I am thirsty", TASKS).task == "drink water"
    assert match_instruction("could you fill the cup please", TASKS).task == "pour water"
    unclear = match_instruction("drink and pour", TASKS)
    assert unclear.task is None and set(unclear.candidates) == {"drink water", "pour water"}
    nothing = match_instruction("dance", TASKS)
    assert nothing.task is None and not nothing.clear and set(nothing.candidates) == {"drink water", "pour water"}
    assert match_instruction("STOP", TASKS).stop and match_instruction("stop now", []).stop


class NotifyReader:
    """Collects sd_notify datagrams in a thread."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self.messages, self._running = sock, [], True
        sock.settimeout(0.2)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while self._running:
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except socket.timeout:
                continue
            except OSError:
                return

    def wait_for(self, message: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if message in self.messages:
                return True
            time.sleep(0.02)
        return False

    def stop(self) -> None:
        self._running = False
        self._thread.join(2.0)


@contextlib.contextmanager
def served_process(tmp_path, ready_timeout_s: float, env: dict | None = None, args: tuple[str, ...] = ()):
    """`wmra serve` in its own process on a free loopback port, its library and recordings under tmp_path,
    telemetry to tmp_path/telemetry.rrd and its log to tmp_path/serve.log (a pipe nobody reads fills up and blocks
    the service mid-log); READY=1 awaited on a systemd-style notify socket. Yields (process, endpoint, config,
    notify socket); the process is killed at the end if it still runs."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "wmra.toml"
    config.write_text(f'[zenoh]\nlisten = ["{endpoint}"]\nconnect = ["{endpoint}"]\n'
                      f'[replay]\nlibrary = "{tmp_path / "library.sqlite"}"\n'
                      f'[teleop]\nrecordings_dir = "{tmp_path / "recordings"}"\n')
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(ready_timeout_s)
    log = open(tmp_path / "serve.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "serve", "--config", str(config), "--rrd",
                             str(tmp_path / "telemetry.rrd"), *args],
                            env=dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify.sock"), **(env or {})),
                            stderr=log)
    log.close()
    try:
        try:
            first = notify.recv(4096).decode()
        except TimeoutError:
            raise AssertionError("wmra serve never said READY=1; its log ends:\n" + serve_log_tail(tmp_path)) from None
        assert first.startswith("READY=1"), first
        yield proc, endpoint, config, notify
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        notify.close()


@pytest.fixture
def served(tmp_path):
    """`wmra serve` in its own process, with a systemd-style notify socket and a library."""
    build_library(tmp_path / "demos", tmp_path / "library.sqlite")
    with served_process(tmp_path, 60.0, {"WATCHDOG_USEC": "1000000"}) as (proc, endpoint, config, notify):
        received = NotifyReader(notify)  # read continuously, as systemd does
        yield proc, endpoint, config, received, tmp_path
        received.stop()


def exit_code(proc: subprocess.Popen, tmp_path, timeout_s: float) -> int:
    """The served process's exit code; if it does not end in time, a failure that shows the end of its log."""
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"wmra serve still running {timeout_s} s after the signal; its log ends:\n"
                             + serve_log_tail(tmp_path)) from None


def serve_log_tail(tmp_path, lines: int = 30) -> str:
    return "\n".join((tmp_path / "serve.log").read_text().splitlines()[-lines:])


def wmra(*args, timeout=90):
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_served_process_replays_a_spoken_task_and_shuts_down_cleanly(served):
    proc, endpoint, config, notify, tmp_path = served
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
        # the watchdog is fed by the control loop at half of WATCHDOG_USEC
        assert notify.wait_for("WATCHDOG=1", 3.0)
        client.session.put(ArmKeys().objects, json.dumps({"v": 1, "objects": {"marker": NEW_MARKER.tolist()}}))
        time.sleep(0.2)
        unclear = wmra("say", "make coffee", "--yes", "--connect", endpoint, "--config", str(config))
        assert unclear.returncode == 1 and "touch marker" in unclear.stderr
        said = wmra("say", "please touch the marker", "--yes", "--json", "--connect", endpoint,
                    "--config", str(config))
        assert said.returncode == 0, said.stderr
        run = json.loads(said.stdout)["run"]
        # the say process has exited; the replay it started goes on
        client.wait_for(lambda s: s.mode == "replaying" and s.run == run and s.primitive is not None, 5.0)
        time.sleep(0.5)
        assert client.state.mode == "replaying"
        stop = wmra("say", "stop", "--connect", endpoint, "--config", str(config))
        assert stop.returncode == 0, stop.stderr
        client.wait_for(lambda s: s.mode == "idle", 5.0)
    finally:
        client.close()
    proc.send_signal(signal.SIGTERM)
    assert exit_code(proc, tmp_path, 20.0) == 0
    assert notify.wait_for("STOPPING=1", 2.0)
    rrd = tmp_path / "telemetry.rrd"
    assert rrd.exists() and rrd.stat().st_size > 1000
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.path.exists(rerun):
        verified = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
        assert verified.returncode == 0, verified.stderr


def children_of(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(entry))
            except OSError:
                pass
    return out


def test_a_killed_service_leaves_no_process_behind(served):
    # Outside systemd (which kills the whole unit) nothing else would end the planner and telemetry processes of
    # a service that is killed or crashes: they must notice by themselves, the recording closed properly.
    proc, endpoint, _, _, tmp_path = served
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
    finally:
        client.close()
    deadline = time.monotonic() + 30.0
    while len(children_of(proc.pid)) < 2 and time.monotonic() < deadline:  # planner and telemetry
        time.sleep(0.1)
    children = children_of(proc.pid)
    assert len(children) >= 2, children
    proc.kill()
    proc.wait(10)
    left = still_running_after(children, 20.0)
    assert not left, f"processes of the killed service still running: {left}"
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.path.exists(rerun):   # the telemetry process closed its recording on the way out
        verified = subprocess.run([rerun, "rrd", "verify", str(tmp_path / "telemetry.rrd")], capture_output=True,
                                  text=True, timeout=60)
        assert verified.returncode == 0, verified.stderr


def test_joystick_client_session_moves_the_arm_and_its_departure_stops_it(served):
    proc, endpoint, config, notify, tmp_path = served
    watcher = Client(endpoint)
    session = open_session(SessionSettings(mode="client", connect=(endpoint,)))
    joystick = JoystickClient(session, ArmKeys())
    try:
        watcher.wait_for(lambda s: s.mode == "idle", 10.0)
        start = np.array(watcher.state.pose[:3])
        end = time.monotonic() + 0.8
        while time.monotonic() < end:
            joystick.send(np.array([0.0, 0.0, 0.04]), np.zeros(3), 0.0)
            time.sleep(0.05)
        assert watcher.state.mode == "teaching" and watcher.state.pose[2] > start[2] + 0.01
        assert joystick.mode == "teaching"  # the client sees the state too
        joystick.close()
        session.close()
        watcher.wait_for(lambda s: s.mode == "idle", 3.0)
        kinds = [e["event"] for e in watcher.events]
        assert "watchdog" in kinds
    finally:
        watcher.close()


def test_terminal_joystick_client_in_a_pseudo_terminal(tmp_path, planner):
    """`wmra joystick` as a user runs it: keys typed into its terminal move the arm; quitting releases it."""
    import pty

    from controller.service import ControllerService
    from drivers.registry import create_driver
    from test_service import service_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = ControllerService(service_config(tmp_path), create_driver("sim"), listen=[endpoint],
                                planner=planner)
    service.start()
    watcher = Client(endpoint)
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "joystick", "--connect", endpoint,
                             "--no-gamepad"], stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    try:
        watcher.wait_for(lambda s: s.mode == "idle", 10.0)
        start = np.array(watcher.state.pose[:3])
        # Keys typed before the client takes the terminal are discarded (cbreak mode flushes them), as a user's
        # would be: type once its status line shows (it starts with imports and a session, seconds beside busy cores).
        screen = b""
        deadline = time.monotonic() + 60.0
        while b"arm:" not in screen and time.monotonic() < deadline:
            if select.select([master], [], [], 0.5)[0]:
                screen += os.read(master, 4096)
        assert b"arm:" in screen, screen
        os.write(master, b"r")  # +z, latched
        watcher.wait_for(lambda s: s.mode == "teaching", 10.0)
        time.sleep(0.8)
        assert watcher.state.pose[2] > start[2] + 0.01
        os.write(master, b" ")  # release
        time.sleep(0.5)
        os.write(master, b"q")
        assert proc.wait(10) == 0
        watcher.wait_for(lambda s: s.mode == "idle", 3.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        os.close(master)
        watcher.close()
        service.close()


def test_record_command_starts_and_stops_a_named_recording(running):
    service, client, endpoint = running
    start = wmra("record", "start", "wave-1", "--task", "wave", "--phrase", "say hello", "--connect", endpoint,
                 "--json")
    assert start.returncode == 0, start.stderr
    path = json.loads(start.stdout)["path"]
    assert path.endswith("/wave-1.csv")
    client.wait_for(lambda s: s.mode == "recording" and s.recording == path, 2.0)
    client.stream(0.6, linear=(0.0, 0.03, 0.0))
    again = wmra("record", "start", "--task", "wave", "--connect", endpoint)
    assert again.returncode != 0 and "a recording is already running" in again.stderr, again.stderr
    stop = wmra("record", "stop", "--connect", endpoint, "--json")
    assert stop.returncode == 0, stop.stderr
    stopped = json.loads(stop.stdout)
    assert stopped["path"] == path and stopped["rows"] > 30
    from learning.demonstrations import read_demonstration

    demo = read_demonstration(path)
    assert demo.task == "wave" and demo.phrases == ("say hello",) and demo.n_samples == stopped["rows"]
    assert np.ptp(demo.pose[:, 1]) > 0.01   # the hand moved along y while recorded
    for args, needle in ((("stop",), "no recording is running"),
                         (("start", "wave-1", "--task", "wave"), "a recording named 'wave-1' already exists"),
                         (("start", "../elsewhere", "--task", "wave"), "field 'name' must be a file name"),
                         (("start",), "--task TASK is required")):
        refused = wmra("record", *args, "--connect", endpoint)
        assert refused.returncode != 0 and needle in refused.stderr, (args, refused.stderr)
    client.wait_for(lambda s: s.mode in ("idle", "teaching") and s.recording is None, 2.0)


def test_the_joystick_client_records_with_its_key(running):
    service, client, endpoint = running
    session = open_session(SessionSettings(mode="client", connect=(endpoint,)))
    try:
        joystick = JoystickClient(session, ArmKeys("jaco"))
        deadline = time.monotonic() + 3.0
        while joystick.mode == "?" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert joystick.toggle_recording(None) == "to record, start wmra joystick with --record-task TASK"
        started = joystick.toggle_recording("wave", ("say hello",))
        assert started.startswith("recording to ") and started.endswith(".csv"), started
        client.wait_for(lambda s: s.recording is not None, 2.0)
        deadline = time.monotonic() + 2.0
        while joystick.recording is None and time.monotonic() < deadline:
            time.sleep(0.02)
        stopped = joystick.toggle_recording("wave")
        assert stopped.startswith("recorded ") and started.removeprefix("recording to ") in stopped, stopped
        assert joystick.add_keypoint() == "key point 1 stored"      # key k
        assert Keys().press("k") == "keypoint"
        assert service.keypoints.handle(KeypointsRequest("list"))["keypoints"][0]["label"] == ""
        joystick.close()
    finally:
        session.close()


def test_serve_puts_the_demos_scene_in_the_simulator_and_replays_from_the_library_given(tmp_path):
    """`wmra serve --scene pouring --spot 5 --library LIB`: the bottle where the demo puts it at the new spot, the
    pose the service plans with reported as the simulated arm perceives it, the tasks from LIB; `wmra say` replays
    one to its end and task_finished carries the pouring scene's figures (this task pours nothing)."""
    from controller.experiments import scenes

    library = tmp_path / "elsewhere" / "lib.sqlite"
    build_library(tmp_path / "demos", library)
    scene = scenes.scene_named("pouring")
    with served_process(tmp_path, 60.0, args=("--scene", "pouring", "--spot", "5", "--library", str(library))) as \
            (proc, endpoint, config, notify):
        client = Client(endpoint)
        try:
            status = client.query("status")
            expected = scenes.object_poses_base(scene, scenes.spot_xy_m(scene, 5))
            for name in ("bottle", "cup"):
                assert np.linalg.norm(np.array(status["objects"][name][:3]) - expected[name][:3]) < 0.005, name
                assert status["object_sources"][name] == "perceived"
            assert status["object_sources"]["mouth"] == "perceived at start"
            assert [t["name"] for t in client.query("tasks")["tasks"]] == ["touch marker"]
            client.session.put(ArmKeys().objects, json.dumps({"v": 1, "objects": {"marker": NEW_MARKER.tolist()}}))
            time.sleep(0.2)
            said = wmra("say", "touch the marker", "--yes", "--connect", endpoint, "--json")
            assert said.returncode == 0, said.stderr
            run = json.loads(said.stdout)["run"]
            finished = client.wait_event("task_finished", json.loads(said.stdout)["duration_s"] + 15.0)
            assert finished["run"] == run and finished["scene"]["scene"] == "pouring"
            assert finished["scene"]["success"] is False and finished["scene"]["poured"] is False
            assert finished["scene"]["bottle_upright_on_table"]
        finally:
            client.close()
    for args, needle in ((("--scene", "pouring", "--spot", "9"), "scene 'pouring' has spots 1..5"),
                         (("--spot", "2"), "--spot N places the bottle of a --scene"),
                         (("--driver", "kinova", "--scene", "drinking"), "the 'kinova' driver has none")):
        refused = wmra("serve", "--config", str(config), *args, timeout=60)
        assert refused.returncode != 0 and needle in refused.stderr, (args, refused.stderr)
