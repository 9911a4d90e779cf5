"""rerun telemetry: measured, commanded and sent joint values, the end-effector path, modes, tasks, primitives and
safety-filter interventions on one timeline (`time`, unix seconds).

It runs in its own process (`TelemetryProcess`), a zenoh client of the service that subscribes to `state` and
`events`, so logging never costs the control loop anything beyond publishing what it publishes anyway. It writes
an .rrd file by default and streams to a viewer only when asked, on 127.0.0.1 (a viewer started with
`rerun --bind 127.0.0.1`). rerun's usage analytics are turned off (`rerun analytics disable`, which writes the
opt-out to the user's rerun configuration) before the first recording stream is made, as the project's set-up
also does.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from controller.errors import WmraError
from controller.recorder import writable_directory_problem

log = logging.getLogger("wmra.telemetry")

_VIEWER = re.compile(r"^127\.0\.0\.1:(\d{1,5})$")
PATH_POINTS = 500   # the recent end-effector path drawn as a line (5 s at 100 Hz)
PATH_EVERY = 100    # states between two path drawings


def check_viewer(address: str) -> str:
    if address and not _VIEWER.match(address):
        raise ValueError(f"[telemetry] viewer {address!r} must be 127.0.0.1:PORT (loopback only)")
    return address


def check_rrd(path: str) -> None:
    """Refuse, at start-up, an .rrd path the telemetry process could not write (it would die with it)."""
    if not path:
        return
    rrd = Path(path)
    what = f"--rrd / [telemetry] rrd {rrd}"
    if rrd.is_dir():
        raise WmraError(f"{what}: is a directory, not an .rrd file")
    if rrd.exists():
        if not os.access(rrd, os.W_OK):
            raise WmraError(f"{what}: cannot be written ({rrd} is not writable)")
        return
    problem = writable_directory_problem(rrd.parent)
    if problem is not None:
        raise WmraError(f"{what}: cannot be written ({problem})")


def rrd_for_run(directory: str | os.PathLike, keep: int, now: float | None = None) -> Path:
    """A new .rrd file in `directory` for this service start, `wmra-YYYYmmdd-HHMMSS.rrd` (local time; -2, -3, ...
    when taken): never an existing file. The oldest earlier `wmra-*.rrd` there are removed so that `keep` remain
    with the new one; no other file is touched. Refuses a directory that cannot be written, with one line."""
    folder = Path(directory)
    what = f"[telemetry] rrd_dir {folder}"
    if folder.exists() and not folder.is_dir():
        raise WmraError(f"{what}: is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WmraError(f"{what}: cannot be created ({e.strerror})") from None
    problem = writable_directory_problem(folder)
    if problem is not None:
        raise WmraError(f"{what}: cannot be written ({problem})")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    # after the highest number this second has used, so that a name is never used twice (even once removed)
    used = [1 if f.stem == f"wmra-{stamp}" else int(f.stem.rsplit("-", 1)[1])
            for f in folder.glob(f"wmra-{stamp}*.rrd") if re.fullmatch(rf"wmra-{stamp}(-\d+)?", f.stem)]
    k = max(used, default=0) + 1
    while True:
        path = folder / (f"wmra-{stamp}.rrd" if k == 1 else f"wmra-{stamp}-{k}.rrd")
        try:
            path.touch(exist_ok=False)   # the name is this run's from now on
            break
        except FileExistsError:
            k += 1
    earlier = sorted((f for f in folder.glob("wmra-*.rrd") if f != path), key=lambda f: (f.stat().st_mtime, f.name))
    for old in earlier[:max(0, len(earlier) - (keep - 1))]:
        old.unlink(missing_ok=True)
    return path


class TelemetryLogger:
    """Turns state and event messages into rerun entities. Pure logging, no zenoh: tests feed it directly."""

    def __init__(self, rrd_path: str = "", viewer: str = "", application: str = "wmra") -> None:
        import rerun as rr

        self.rr = rr
        self.stream = rr.RecordingStream(application)
        check_viewer(viewer)
        if rrd_path:
            Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(rrd_path)
        if viewer:
            self.stream.connect_grpc(f"rerun+http://{viewer}/proxy")
        self._mode = None
        self._primitive = None
        self._path: list[list[float]] = []
        self._count = 0
        self.logged = 0

    def state(self, s) -> None:
        rr, rec = self.rr, self.stream
        rec.set_time("time", timestamp=s.t)
        for name, values in (("measured", s.q), ("commanded", s.cmd), ("sent", s.sent)):
            if values:
                rec.log(f"joints/q/{name}" if name == "measured" else f"joints/dq/{name}", rr.Scalars(values))
        rec.log("joints/dq/measured", rr.Scalars(s.dq))
        self._path.append(s.pose[:3])
        del self._path[:-PATH_POINTS]
        self._count += 1
        if self._count % PATH_EVERY == 0:  # the recent path as a line strip, once a second (the points
            rec.log("world/end_effector/path", rr.LineStrips3D([self._path]))  # are on the timeline anyway)
        rec.log("world/end_effector", rr.Points3D([s.pose[:3]], radii=[0.01]))
        if s.mode != self._mode:
            self._mode = s.mode
            rec.log("modes", rr.TextLog(f"mode {s.mode}"))
        if s.primitive != self._primitive:
            self._primitive = s.primitive
            rec.log("tasks/primitive", rr.TextLog(f"primitive {s.primitive} ({s.task})"))
        if s.limits:
            rec.log("safety/limited", rr.TextLog(", ".join(s.limits)))
        if s.loop and "jitter_ms_p99" in s.loop:
            rec.log("loop/jitter_ms_p99", rr.Scalars([s.loop["jitter_ms_p99"]]))
            rec.log("loop/tick_ms_p99", rr.Scalars([s.loop["tick_ms_p99"]]))
        self.logged += 1

    def event(self, data: dict[str, Any]) -> None:
        rec = self.stream
        rec.set_time("time", timestamp=float(data.get("t", 0.0)))
        kind = data.get("event", "?")
        detail = ", ".join(f"{k}={v}" for k, v in data.items() if k not in ("v", "t", "event"))
        rec.log("events", self.rr.TextLog(f"{kind}: {detail}"))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


def disable_rerun_analytics() -> bool:
    """Run `rerun analytics disable` (the rerun command installed next to this Python); True if it succeeded."""
    import subprocess

    cli = Path(sys.executable).with_name("rerun")
    if not cli.exists():
        log.warning("telemetry: %s not found; could not turn rerun's analytics off", cli)
        return False
    try:
        done = subprocess.run([str(cli), "analytics", "disable"], capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        log.warning("telemetry: `rerun analytics disable` failed: %s", e)
        return False
    return done.returncode == 0


def run_telemetry(connect: str, arm: str, rrd_path: str, viewer: str, stop_event=None,
                  parent_pid: int | None = None) -> None:
    """The telemetry process's main: subscribe and log until told to stop, SIGTERM, or (given `parent_pid`) the
    service that started it is gone (killed, crashed): the recording is closed properly either way, and no
    orphan is left subscribing."""
    disable_rerun_analytics()
    from controller.api import messages as msg
    from controller.api.keys import ArmKeys
    from controller.api.session import SessionSettings, open_session

    keys = ArmKeys(arm)
    logger = TelemetryLogger(rrd_path, viewer)
    lock = threading.Lock()
    terminated: list[int] = []
    # Only a list append in the handler: a lock it took (threading.Event.set) could deadlock with this thread
    # holding it inside Event.wait when the signal lands.
    signal.signal(signal.SIGTERM, lambda signum, _frame: terminated.append(signum))

    def on_state(sample) -> None:
        try:
            s = msg.parse_state(sample.payload.to_bytes())
        except msg.MessageError:
            return
        with lock:
            logger.state(s)

    def on_event(sample) -> None:
        try:
            data = msg.decode(sample.payload.to_bytes(), "events")
        except msg.MessageError:
            return
        with lock:
            logger.event(data)

    try:  # the recording is closed however this ends, a failed or skipped connection included
        if terminated or (stop_event is not None and stop_event.is_set()):
            return  # stopped while starting up
        session = open_session(SessionSettings(mode="client", connect=(connect,)))
        # zenoh-python's own callback thread, not `subscribe`: writing to rerun may take long, and zenoh's receive
        # thread must not wait on it.
        subscribers = [session.declare_subscriber(keys.state, on_state),
                       session.declare_subscriber(keys.events, on_event)]
        try:
            while not terminated:
                if stop_event is not None:
                    if stop_event.wait(0.2):
                        break
                else:
                    time.sleep(0.2)
                if parent_pid is not None and os.getppid() != parent_pid:
                    break
        finally:
            for s in subscribers:
                s.undeclare()
            session.close()
    finally:
        with lock:
            logger.close()


def _telemetry_main(report, *args) -> None:
    """The telemetry process's entry: a failure goes back to the service as one line on `report` (the service
    logs it), not as a traceback on the service's stderr."""
    # A Ctrl-C reaches the whole process group: the service's close ends this process after its last state.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    code = 0
    try:
        run_telemetry(*args)
    except Exception as e:  # noqa: BLE001 - whatever it was, one line for the service's log
        report.send(f"{type(e).__name__}: {str(e).split(' at /')[0]}"[:500])  # zenoh appends its source path
        code = 1
    # The recording is flushed and closed by now; the interpreter's own exit after rerun and zenoh takes seconds
    # beside busy cores, which the service's stop would wait for: end at once.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


class TelemetryProcess:
    def __init__(self, connect: str, arm: str, rrd_path: str, viewer: str) -> None:
        check_viewer(viewer)
        context = multiprocessing.get_context("spawn")
        self._stop = context.Event()
        self._closing = threading.Event()
        self._report, report = context.Pipe(duplex=False)
        self._process = context.Process(target=_telemetry_main,
                                        args=(report, connect, arm, rrd_path, viewer, self._stop, os.getpid()),
                                        name="wmra-telemetry", daemon=True)

    def start(self) -> None:
        self._process.start()
        threading.Thread(target=self._watch, name="wmra-telemetry-watch", daemon=True).start()

    def _watch(self) -> None:
        """A telemetry process that ends before `close` asked it to is reported, once, in one line."""
        multiprocessing.connection.wait([self._process.sentinel])
        if self._closing.is_set():
            return
        self._process.join(1.0)
        reason = ""
        try:
            if self._report.poll():
                reason = f": {self._report.recv()}"
        except (EOFError, OSError):
            pass
        log.error("telemetry process ended%s (exit code %s); wmra serve goes on without telemetry", reason,
                  self._process.exitcode)

    def stop(self) -> None:
        """Ask the process to close its recording and end, without waiting (`close` waits). SIGTERM as well: once
        it logs it closes its recording on SIGTERM too, and before that (seconds of imports beside busy cores,
        where it never looks at the stop event) it has nothing to save."""
        self._closing.set()
        self._stop.set()
        if self._process.is_alive():
            self._process.terminate()

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop, wait up to `timeout_s`, then kill it."""
        self.stop()
        self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(0.5)
