"""Benchmark: the simulated arm's silence check beside CPU-bound work (issue 19: a service that faulted by itself,
"the simulator's process sent no state for 1.0 s", with the machine's load average near 3).

The controller service (`ControllerService`, as `wmra serve` runs it, telemetry included) on the simulated arm,
moved by a joystick client in a process of its own (the hand up and down, a velocity every period; --idle: still),
the simulator in a process of its own (`SimProcessDriver`, the default), the loop and zenoh's transmit thread at
normal scheduling ([control] realtime_priority = 0 and transmit_realtime_priority = 0, as a service without
CAP_SYS_NICE runs), the silence timeout `drivers.sim.process.SILENT_FAULT_S` (1.0 s). Beside it, --busy (3)
CPU-bound processes (`while True: pass`), each in a session of its own, as other people's work is: with autogroup
scheduling (Linux's default for desktops and most servers) each session gets an equal share, so the service's
session (the loop, the simulator, the planner) gets no more CPU than one busy loop. `--same-session` puts them in
this benchmark's session instead (a milder contention: the simulator then competes with each one alone).

Prints, as JSON and as two lines:
- faults the service raised during --minutes (default 10) beside the busy processes, with their reasons (each is
  cleared at once, as a user would, so that every later one counts too); and the margin: the longest silence the
  driver judged (from its clock, read before each copy, to when the state copied was published) and how many of
  the loop's reads saw a silence over 0.1, 0.25 and 0.5 s; the longest gap between the publication times of two
  states the loop read one after the other (a loop held up skips states: its own longest gap between reads is
  given beside it);
- SIGSTOP detection, --stops (3) times, beside the busy processes: the simulator's process is stopped; the silence
  when the loop reads its first faulted state (from the last state published) is the timeout + how late the check
  came (target: within 0.1 s), given with the time from the signal (the timeout less the last state's age then,
  plus that lateness); then SIGCONT and the service's resume, which starts a new simulator.
Exit status (beyond --tiny) 0 when no fault came in the soak and every stop was reported within the timeout
+ 0.1 s.

Other work on the machine changes every figure: the result gives the load averages and the CPU count; say what
else was running.

Run: .venv/bin/python tests/benchmarks/bench_sim_load.py [--minutes 10] [--busy 3] [--stops 3] [--same-session]
    [--idle]

    .venv/bin/python tests/benchmarks/bench_sim_load.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
the same code path, the service and the busy processes included, with a 5 s soak and one SIGSTOP (some 20 s with
the service's start). Its exit status is 0 whatever the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from controller.config import load_config  # noqa: E402
from controller.service import ControllerService  # noqa: E402
from drivers.sim.process import SILENT_FAULT_S, SimProcessDriver  # noqa: E402

SILENCES_S = (0.1, 0.25, 0.5)
# A joystick client in a process of its own: the hand up and down 6 cm (3 cm/s, 2 s each way, neutral at each turn),
# commands at 50 Hz, so that the arm moves and the loop sends a velocity every period.
JOYSTICK = textwrap.dedent("""
    import sys, time
    import numpy as np
    from controller.api import messages as msg
    from controller.api.keys import ArmKeys
    from controller.api.session import SessionSettings, open_session
    endpoint, arm, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    session = open_session(SessionSettings(mode="client", connect=(endpoint,)))
    key = ArmKeys(arm).joystick
    def put(z):
        session.put(key, msg.JoystickCommand(np.array([0.0, 0.0, z]), np.zeros(3), 0.0, time.time(), None).encode())
    print("ready", flush=True)
    end, k = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        put(0.0 if k % 100 == 0 else 0.03 if (k // 100) % 2 == 0 else -0.03)
        k += 1
        time.sleep(0.02)
    put(0.0)
    session.close()
""")
STOP_WAIT_S = SILENT_FAULT_S + 4.0  # a stopped simulator not reported by then counts as never reported


class ProbeDriver(SimProcessDriver):
    """The service's simulated arm, recording what its silence check saw at every read of the control loop."""

    def __init__(self, **options) -> None:
        super().__init__(**options)
        self.lock = threading.Lock()
        self.silence_s: list[float] = []   # per read: the clock before the copy minus the publication time read
        self.published_s: list[float] = []  # each new publication time seen
        self.read_at: list[float] = []  # when each read began
        # Each read that began a fault: (monotonic time, faults, when the last state it had was published).
        self.faults: list[tuple[float, tuple[str, ...], float]] = []
        self._faulted = False
        self.moving_reads = 0

    def read_state(self):
        before = time.monotonic()
        state = super().read_state()
        with self.lock:
            published = self.last_published_s
            self.silence_s.append(before - published)
            self.read_at.append(before)
            if not self.published_s or published != self.published_s[-1]:
                self.published_s.append(published)
            if state.faulted and not self._faulted:
                self.faults.append((time.monotonic(), state.faults, published))
            self._faulted = state.faulted
            self.moving_reads += bool(np.max(np.abs(state.dq_rad_s)) > 1e-3)
        return state

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The silences, publication times and read times recorded since the last call."""
        with self.lock:
            silence, published, read_at = (np.array(x) for x in (self.silence_s, self.published_s, self.read_at))
            self.silence_s.clear()
            self.published_s[:-1] = []
            self.read_at.clear()
        return silence, published, read_at


def busy_processes(n: int, own_sessions: bool) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=own_sessions)
            for _ in range(n)]


def wait_mode(service: ControllerService, mode: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while service.loop.mode.value != mode:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the service did not reach {mode} (is {service.loop.mode.value})")
        time.sleep(0.01)


RESUMES_S: list[float] = []  # how long each resume took (srv/resume answers within 2 s)


def resume(service: ControllerService) -> None:
    """Clear a fault as a user would (srv/resume): the driver's reconnect restarts a silent simulator (a fork and a
    world build, off the loop's thread: seconds on a loaded machine, so each loop request is waited for longer)."""
    started = time.monotonic()
    service.loop.resume(timeout_s=60.0)
    wait_mode(service, "idle", 30.0)
    RESUMES_S.append(time.monotonic() - started)


def settle(service: ControllerService, timeout_s: float = 30.0) -> None:
    """Idle again after the soak: a fault that came at its end cleared, the joystick's teleoperation ended."""
    deadline = time.monotonic() + timeout_s
    while service.loop.mode.value != "idle":
        if time.monotonic() > deadline:
            raise RuntimeError(f"the service did not settle to idle (is {service.loop.mode.value})")
        if service.loop.mode.value == "fault":
            try:
                resume(service)
            except Exception:  # noqa: BLE001 - tried again until the deadline
                pass
        time.sleep(0.05)


def soak(service: ControllerService, driver: ProbeDriver, seconds: float) -> dict:
    driver.take()
    moving_before = driver.moving_reads
    faults: list[dict] = []
    start = time.monotonic()
    end = start + seconds
    seen = len(driver.faults)
    while time.monotonic() < end:
        time.sleep(0.2)
        if len(driver.faults) > seen:
            for at, reasons, _ in driver.faults[seen:]:
                faults.append({"after_s": round(at - start, 2), "faults": list(reasons)})
            seen = len(driver.faults)
            try:
                resume(service)
            except Exception as e:  # noqa: BLE001 - counted; the soak goes on
                faults.append({"after_s": round(time.monotonic() - start, 2), "resume_failed": str(e)})
    silence, published, read_at = driver.take()
    gaps, read_gaps = np.diff(published), np.diff(read_at)
    return {"seconds": round(time.monotonic() - start, 1), "faults": len(faults), "fault_list": faults[:20],
            "loop_reads": int(silence.size), "reads_of_a_moving_arm": driver.moving_reads - moving_before,
            "longest_silence_judged_s": round(float(silence.max()), 3) if silence.size else None,
            "silence_p99_s": round(float(np.percentile(silence, 99)), 3) if silence.size else None,
            "reads_with_silence_over_s": {f"{s:g}": int(np.sum(silence > s)) for s in SILENCES_S},
            # Between the publication times of the states the loop read: a loop that reads late skips states, so
            # its own gaps (next) are in this too; the silence judged above is what the timeout is held against.
            "states_read": int(published.size),
            "longest_gap_between_states_read_s": round(float(gaps.max()), 3) if gaps.size else None,
            "longest_gap_between_loop_reads_s": round(float(read_gaps.max()), 3) if read_gaps.size else None}


def stop_trial(service: ControllerService, driver: ProbeDriver) -> tuple[float, float] | None:
    """SIGSTOP of the simulator's process: seconds from the signal to the loop's first faulted state, and the
    silence then (from the last state the simulator published: the timeout + how late the check came); None if
    never reported."""
    time.sleep(1.0)  # steady, not just resumed
    pid, seen = driver.pid, len(driver.faults)
    stopped = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    try:
        while len(driver.faults) == seen and time.monotonic() - stopped < STOP_WAIT_S:
            time.sleep(0.002)
    finally:
        os.kill(pid, signal.SIGCONT)
    if len(driver.faults) == seen:
        return None
    at, reasons, published = driver.faults[seen]
    if not any("no state" in r for r in reasons):
        raise RuntimeError(f"a stopped simulator was reported otherwise: {reasons}")
    resume(service)
    return at - stopped, at - published


def wait_for_telemetry(rrd: Path, timeout_s: float) -> bool:
    """Whether the telemetry process (spawned, rerun imported: slow on a loaded machine) logs states by then: it
    is part of the service's load, and one still starting when the service closes fails to connect."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if rrd.exists() and rrd.stat().st_size > 10_000:
            return True
        time.sleep(0.1)
    return False


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="soak time beside the busy processes")
    parser.add_argument("--busy", type=int, default=3, help="CPU-bound processes beside the service")
    parser.add_argument("--stops", type=int, default=3, help="SIGSTOP trials (after the soak)")
    parser.add_argument("--same-session", action="store_true",
                        help="the busy processes in this benchmark's session (one autogroup with the service)")
    parser.add_argument("--idle", action="store_true", help="no joystick client: the arm holds still in the soak")
    parser.add_argument("--tiny", action="store_true", help="a 5 s soak and one SIGSTOP: the code path, quickly")
    args = parser.parse_args()
    if args.tiny:
        args.minutes, args.stops = 5.0 / 60.0, 1
    if args.minutes <= 0 or args.busy < 0 or args.stops < 0:
        parser.error("--minutes must be > 0, --busy and --stops >= 0")

    tmp = Path(tempfile.mkdtemp(prefix="wmra-bench-sim-load-"))
    config = load_config(None)
    for key, value in {"control.realtime_priority": 0, "control.transmit_realtime_priority": 0,
                       "telemetry.rrd": str(tmp / "telemetry.rrd"), "teleop.recordings_dir": str(tmp / "recordings"),
                       "replay.library": str(tmp / "library.sqlite")}.items():
        config.override(key, value)
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    sim_options = {k: v for k, v in config["sim"].items() if k != "process"}
    driver = ProbeDriver(**sim_options)
    service = ControllerService(config, driver, listen=[endpoint])
    load_at_start = os.getloadavg()
    busy: list[subprocess.Popen] = []
    try:
        service.start()
        wait_mode(service, "idle", 60.0)
        telemetry = wait_for_telemetry(tmp / "telemetry.rrd", 60.0)
        busy = busy_processes(args.busy, not args.same_session)
        time.sleep(1.0)  # the busy processes running
        joystick = None
        if not args.idle:
            joystick = subprocess.Popen([sys.executable, "-c", JOYSTICK, endpoint, config["zenoh"]["arm"],
                                         str(args.minutes * 60.0 + 2.0)], stdout=subprocess.PIPE, text=True,
                                        cwd=ROOT)
            if joystick.stdout.readline().strip() != "ready":
                raise RuntimeError("the joystick client did not start")
        soaked = soak(service, driver, args.minutes * 60.0)
        if joystick is not None:
            joystick.wait(60.0)
        settle(service)
        trials = [stop_trial(service, driver) for _ in range(args.stops)]
    finally:
        for p in busy:
            p.kill()
            p.wait()
        service.close()
    found = [x for x in trials if x is not None]
    result = {
        "machine": f"{os.cpu_count()} CPUs, shared with other work; simulated arm in a process of its own",
        "busy_processes": args.busy,
        "busy_in_sessions_of_their_own": not args.same_session,
        "arm": "still" if args.idle else "moved by a joystick client",
        "telemetry_logging": telemetry,
        "load_average_1_5_15min_at_start": load_at_start,
        "load_average_1_5_15min_at_end": os.getloadavg(),
        "silence_timeout_s": SILENT_FAULT_S,
        "soak": soaked,
        "sigstop_reported_after_the_signal_s": [round(after, 3) for after, _ in found],
        "sigstop_silence_when_reported_s": [round(silence, 3) for _, silence in found],
        "sigstop_past_timeout_s_max": round(max(s for _, s in found) - SILENT_FAULT_S, 3) if found else None,
        "sigstop_never_reported": len(trials) - len(found),
        "resume_s (each fault cleared; a silent simulator is restarted)": [round(x, 2) for x in RESUMES_S],
    }
    print(json.dumps(result, indent=2))
    print(f"faults in {soaked['seconds'] / 60:.1f} min beside {args.busy} CPU-bound processes: {soaked['faults']} "
          f"(longest silence judged {soaked['longest_silence_judged_s']} s, longest gap between states "
          f"{soaked['longest_gap_between_states_read_s']} s as the loop read them, its own longest gap "
          f"{soaked['longest_gap_between_loop_reads_s']} s; timeout {SILENT_FAULT_S:g} s)")
    if found:
        print(f"SIGSTOP reported at a silence of the timeout ({SILENT_FAULT_S:g} s) + "
              f"{', '.join(f'{s - SILENT_FAULT_S:.3f}' for _, s in found)} s "
              f"({', '.join(f'{a:.3f}' for a, _ in found)} s after the signal)"
              + (f"; {len(trials) - len(found)} never reported" if len(found) < len(trials) else ""))
    elif args.stops:
        print(f"SIGSTOP: never reported within {STOP_WAIT_S:g} s")
    if args.tiny:
        print("bench_sim_load --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")
        return 0
    ok = (soaked["faults"] == 0 and len(found) == len(trials)
          and all(s <= SILENT_FAULT_S + 0.1 and a <= SILENT_FAULT_S + 0.1 for a, s in found))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
