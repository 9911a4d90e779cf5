"""Benchmark of the controller service on the simulated arm, measured while replays are being planned.

Prints, as JSON and as a table:
- loop period jitter at 100 Hz: |period - 10 ms| percentiles over the run (target p99 within 1 ms), over the
  periods that end while a request to the planner is open (from its submission to its answer), and over those that
  end within 50 ms after an answer reached the service's process (where the loop feels the answer's handling);
- state latency to a subscriber in another process: receive time minus the state's `t` stamp (target p99 < 2 ms);
- stop latency: from `cmd/stop` (and `cmd/estop`) leaving a client to the first decelerating (or zero / stop)
  command reaching the driver (target < 20 ms), over repeated stops of a joystick motion.
- the peer, side by side: the jitter of a bare 100 Hz loop in a process of its own, sharing nothing with the
  service, measured during the same seconds (what this machine allows a loop then), and for 5 s before the run;
  and how many of the service's periods late by over 1 ms the peer shared (late itself within 20 ms of them; and
  how many it shares by chance, shifted by 0.5 s), and how many of the rest followed an answer;
- how long a full garbage collection holds the GIL in the service's process after the run (the start-up heap is
  frozen, so it walks only what came after).

While it measures, the planner process plans a task over and over (the CPU-bound work the loop must not feel).
A service hands the planner one request per task and gets one plan back, which it then replays for seconds: so by
default the planning process plans again and again inside each request and answers every `--result-every` seconds
(2 s), and the service's process sees a request and a result that often. `--result-every 0` sends every plan's
result back to the service's process at once (about 20 a second here): a stress beyond what a service can meet,
since it gets one plan per replay, and where the loop feels the handling of those results (README, controller
section).

    .venv/bin/python tests/benchmarks/bench_service.py [--seconds 20] [--stops 20] [--result-every S]
        [--plan-interval S] [--no-planning] [--set control.spin_max_ms=0]
    .venv/bin/python tests/benchmarks/bench_service.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
1 s of measurement, 1 stop and 1 e-stop, answers every 0.5 s, a 0.5 s baseline; options given with it still apply.

tests/benchmarks/bench_machine.py measures what the computer itself allows a real-time loop.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))
from bench_machine import LOOP as BARE_LOOP  # noqa: E402
# The service tests' helpers (tests/integration) and what they import from tests/ (processes.py), as pytest finds them.
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "tests" / "integration"))

# Budgets: the full one (the defaults) and --tiny's; an option given on the command line wins over either.
FULL = {"seconds": 20.0, "stops": 20, "result_every": 2.0, "baseline_seconds": 5.0}
TINY = {"seconds": 1.0, "stops": 1, "result_every": 0.5, "baseline_seconds": 0.5}

SUBSCRIBER = textwrap.dedent("""
    import json, sys, time
    from controller.api import messages as msg
    from controller.api.keys import ArmKeys
    from controller.api.session import SessionSettings, open_session, subscribe
    endpoint, seconds = sys.argv[1], float(sys.argv[2])
    latencies, delivery = [], []
    def on_state(sample):
        now = time.time()
        latencies.append(now - msg.parse_state(sample.payload.to_bytes()).t)
        # The router (the service) stamps each sample at its put (microseconds, this machine's clock): receive
        # time minus that stamp is zenoh's delivery alone; the rest of the latency is the service's, t to put.
        stamp = sample.timestamp
        delivery.append(now - stamp.get_time().timestamp() if stamp is not None else float("nan"))
    s = open_session(SessionSettings(mode="client", connect=(endpoint,)))
    sub = subscribe(s, ArmKeys().state, on_state)  # as the project's own clients subscribe
    print("ready", flush=True)
    time.sleep(seconds)
    sub.undeclare()
    print(json.dumps({"latency": latencies, "delivery": delivery}))
    s.close()
""")


AFTER_ANSWER_S = 0.05
LATE_S = 0.001            # the jitter target
SHARED_WITHIN_S = 0.02    # a late period of the peer this close to one of the service's counts as the same hold-up
CHANCE_SHIFT_S = 0.5      # the peer's late periods moved this far: what matches then is chance


def plan_repeatedly(job, seconds: float):
    """Runs in the planning process: plan `job` over and over for `seconds` (at least once); the last plan and the
    count. The planning process works exactly as when it plans a replay, and answers once."""
    from controller.trajectory import plan_trajectory

    end, count = time.monotonic() + seconds, 0
    while True:
        trajectory, count = plan_trajectory(job), count + 1
        if time.monotonic() >= end:
            return trajectory, count


def percentiles(values, unit=1e3) -> dict:
    a = np.asarray(values, dtype=float) * unit
    found = a[np.isfinite(a)]
    if found.size == 0:   # every trial missed (a stop that never reached the driver): said, not a crash
        return {"n": int(a.size), "missed": int(a.size), "p50": math.nan, "p99": math.nan, "max": math.nan}
    return {"n": int(a.size), "missed": int(a.size - found.size), "p50": float(np.percentile(found, 50)),
            "p99": float(np.percentile(found, 99)), "max": float(np.max(found))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    parser.add_argument("--seconds", type=float, help="measurement time for jitter and latency (default 20)")
    parser.add_argument("--stops", type=int, help="number of stop and e-stop trials each (default 20)")
    parser.add_argument("--no-planning", action="store_true", help="leave the planner idle (for comparison)")
    parser.add_argument("--result-every", type=float, metavar="S",
                        help="the planning process plans over and over and answers the service's process every S "
                             "seconds (default 2, as a service gets one plan per replay); 0: every plan's result "
                             "goes to the service's process (about 20 a second: a stress)")
    parser.add_argument("--plan-interval", type=float, default=0.0, metavar="S",
                        help="seconds between one answer and the next request (default 0: the planner process "
                             "always busy)")
    from controller.trajectory import PLANNER_POLICIES

    parser.add_argument("--planner-policy", choices=PLANNER_POLICIES, default="idle",
                        help="CPU scheduling of the planning process ([replay] planner_policy; default idle)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a service configuration key (a TOML value), e.g. control.spin_max_ms=0")
    parser.add_argument("--sim-inline", action="store_true",
                        help="the simulated arm in the service's process ([sim] process = false), its physics "
                             "stepped in the loop's state reads, for comparison")
    args = parser.parse_args()
    for key, value in (TINY if args.tiny else FULL).items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    if args.tiny:
        print("bench_service --tiny: the smallest budget, a check that the benchmark runs; not figures to quote",
              flush=True)
    if args.result_every < 0 or args.plan_interval < 0:
        parser.error("--result-every and --plan-interval take seconds >= 0")

    from controller.api import messages as msg
    from controller.planning import PlanningProcess
    from controller.trajectory import PlanSettings
    from controller.safety import limits_from_config
    from controller.service import ControllerService
    from drivers.base import StopKind
    from drivers.jaco.limits import HOME_RAD, arm_info
    from drivers.jaco.kinematics import ee_pose
    from drivers.sim.driver import SimDriver
    from drivers.sim.process import SimProcessDriver
    from controller.api.session import SessionSettings, open_session
    from test_service import KEYS, free_port, service_config
    from test_service_replay import NEW_MARKER, build_library

    class Probe:
        """Records when each command reaches the driver, and when each state read starts a period."""

        def __init__(self, **kw):
            super().__init__(**kw)
            self.log: list[tuple[float, str, np.ndarray]] = []
            self.reads: list[float] = []  # monotonic time of each state read: the start of each period

        def read_state(self):
            self.reads.append(time.monotonic())
            return super().read_state()

        def send_joint_velocity(self, dq):
            self.log.append((time.time(), "velocity", np.array(dq, float)))
            super().send_joint_velocity(dq)

        def stop(self, kind=StopKind.SOFT):
            self.log.append((time.time(), f"stop:{kind.value}", np.zeros(6)))
            super().stop(kind)

    class ProbeDriver(Probe, SimProcessDriver):
        """The simulated arm in a process of its own, as `wmra serve` runs it."""

    class ProbeInlineDriver(Probe, SimDriver):
        """The simulated arm in the service's process, its physics stepped in the loop's state reads."""

    load_at_start = os.getloadavg()
    # A bare 100 Hz loop in its own process, sleep-paced (bench_machine's): what this machine allows.
    baseline = subprocess.run([sys.executable, "-c", BARE_LOOP, str(args.baseline_seconds), "0"],
                              capture_output=True, text=True, check=True)
    baseline_jitter = json.loads(baseline.stdout)
    tmp = Path(tempfile.mkdtemp(prefix="wmra-bench-"))
    build_library(tmp / "demos", tmp / "library.sqlite")
    config = service_config(tmp)
    config.override("replay.library", str(tmp / "library.sqlite"))
    for setting in args.set:
        key, _, value = setting.partition("=")
        config.override(key.strip(), tomllib.loads(f"v = {value}")["v"])
    limits = limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1), 100.0)
    planner = PlanningProcess(PlanSettings(library=str(tmp / "library.sqlite"), planner_policy=args.planner_policy),
                      limits)
    planner.start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    driver = ProbeInlineDriver() if args.sim_inline else ProbeDriver()
    service = ControllerService(config, driver, listen=[endpoint], planner=planner)
    service.start()
    # No state subscriber in this process: parsing 100 states a second here would compete with the loop for the
    # GIL, which a deployed service does not have to do. Commands go out on a bare session.
    session = open_session(SessionSettings(mode="client", connect=(endpoint,)))

    def wait_mode(mode: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while service.loop.mode.value != mode:
            if time.monotonic() > deadline:
                raise RuntimeError(f"service did not reach {mode} (is {service.loop.mode.value})")
            time.sleep(0.01)

    def joystick(linear) -> None:
        cmd = msg.JoystickCommand(np.array(linear, float), np.zeros(3), 0.0, time.time(), None)
        session.put(KEYS.joystick, cmd.encode())

    wait_mode("idle", 10.0)

    # Keep the planner busy: plan the task again as soon as the previous answer is in.
    planning = threading.Event()
    if not args.no_planning:
        planning.set()
    # Requests to the planner: (submitted, answered, plans made), all on the monotonic clock; `open_request` is the
    # submission time of the one not answered yet. Written from the planner's answer thread, read after the run.
    plans, requests, submit_errors = [], [], []
    open_request: list[float] = []
    lock = threading.Lock()
    q_home = np.array(HOME_RAD)
    ee_home = ee_pose(q_home)

    def submit():
        if not planning.is_set():
            return
        with lock:
            open_request[:] = [time.monotonic()]
        try:
            if args.result_every > 0:
                job = planner.job("bench", "touch", {"marker": NEW_MARKER}, q_home, ee_home, 0.0)
                planner.call(plan_repeatedly, job, args.result_every).add_done_callback(answered)
            else:
                planner.submit("bench", "touch", {"marker": NEW_MARKER}, q_home, ee_home, 0.0, plan_again)
        except Exception as e:  # noqa: BLE001 - planning stops; the result says so
            submit_errors.append(f"{type(e).__name__}: {e}")
            with lock:
                open_request.clear()

    def answered(future):
        try:
            _, count = future.result()
        except Exception as e:  # noqa: BLE001 - counted as a failed plan
            plan_again(error=str(e))
            return
        plan_again(count=count)

    def plan_again(trajectory=None, error=None, count=1):
        with lock:
            plans.extend([error or "ok"] * count)
            requests.append((open_request[0], time.monotonic(), count))
            open_request.clear()
        if args.plan_interval > 0:
            threading.Timer(args.plan_interval, submit).start()
        else:
            # Straight from the planner's result thread, as the service itself goes on from a plan: a thread
            # started per plan would add GIL traffic to the service process that the service does not have.
            submit()
    submit()

    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint, str(args.seconds)], stdout=subprocess.PIPE,
                           text=True, cwd=ROOT)
    assert sub.stdout.readline().strip() == "ready"
    # The peer, measured at the same time: a bare 100 Hz loop in a process of its own (SCHED_FIFO where permitted,
    # as the service's loop), which shares nothing with the service: what this machine allowed a loop during these
    # very seconds. The measurement starts once its loop runs, so that its start-up is not in the window.
    bare_alongside = subprocess.Popen([sys.executable, "-c", BARE_LOOP, str(args.seconds), "0", "stamps"],
                                      stdout=subprocess.PIPE, text=True)
    assert bare_alongside.stdout.readline().strip() == "ready"
    period_count_before, stalls_before = service.loop.periods.count, service.loop.pacer.spin_stalls
    reads_before = len(driver.reads)
    time.sleep(args.seconds)
    reads = np.array(driver.reads[reads_before:])
    with lock:   # what the planner had done by the end of the measurement
        answered_requests = list(requests)
        still_open = list(open_request)
    received = json.loads(sub.stdout.readline())
    bare_output = bare_alongside.communicate(timeout=30)[0]
    if bare_alongside.returncode != 0:
        raise RuntimeError(f"the bare loop alongside failed (exit {bare_alongside.returncode})")
    bare_alongside_run = json.loads(bare_output)
    bare_alongside_jitter = np.array(bare_alongside_run["jitter"])
    bare_alongside_ends = np.array(bare_alongside_run["ends"])
    latencies, delivery = received["latency"], received["delivery"]
    sub.wait(10)
    n = service.loop.periods.count - period_count_before
    spin_stalls = service.loop.pacer.spin_stalls - stalls_before
    # Every period of the measurement, from the driver's state reads (the loop's own log keeps only the last 1000).
    jitter_s = np.abs(np.diff(reads) - 0.01)

    # The periods that end while a request to the planner is open (from its submission to its answer), and those that
    # end within AFTER_ANSWER_S of an answer reaching this process: the answer's handling is what the loop feels.
    begin_s, end_s = reads[0], reads[-1]
    windows = [(b, a) for b, a, _ in answered_requests] + [(b, end_s) for b in still_open]
    windows = [(max(b, begin_s), min(a, end_s)) for b, a in windows if b <= end_s and a >= begin_s]
    period_ends = reads[1:]
    inside = np.zeros(period_ends.size, bool)
    for b, a in windows:
        inside |= (period_ends >= b) & (period_ends <= a)
    jitter_in_plans_s = jitter_s[inside]
    answers_s = [a for _, a, _ in answered_requests if begin_s <= a <= end_s]
    after = np.zeros(period_ends.size, bool)
    for a in answers_s:
        after |= (period_ends >= a) & (period_ends <= a + AFTER_ANSWER_S)
    jitter_after_answers_s = jitter_s[after]
    complete = [(b, a, n) for b, a, n in answered_requests if b >= begin_s and a <= end_s]

    # The service's late periods (longer than 10 ms by over the 1 ms target: a late start, not the short period
    # that follows it), and which of them the peer shared: a period of the bare loop alongside that was late too
    # (by over half the target) and ended within SHARED_WITHIN_S of it. A shared one is the machine's (the whole
    # virtual machine held up); one the peer did not share is the service's, or a hold-up of the loop's CPU alone.
    # The same count against the peer's periods shifted by CHANCE_SHIFT_S is what sharing by chance alone gives.
    late = np.flatnonzero(np.diff(reads) - 0.01 > LATE_S)
    peer_late_ends = bare_alongside_ends[1:][np.diff(bare_alongside_ends) - 0.01 > LATE_S / 2]

    def shared_with(peer_ends: np.ndarray) -> np.ndarray:
        return np.array([bool(np.any(np.abs(peer_ends - period_ends[i]) <= SHARED_WITHIN_S)) for i in late], bool)

    shared = shared_with(peer_late_ends)
    after_text = f"service_only_within_{AFTER_ANSWER_S * 1e3:g}ms_after_an_answer"
    late_periods = {"late_by_over_1ms": int(late.size), "shared_with_the_peer": int(shared.sum()),
                    f"shared_by_chance (the peer shifted {CHANCE_SHIFT_S:g} s)":
                        int(shared_with(peer_late_ends + CHANCE_SHIFT_S).sum()),
                    "service_only": int((~shared).sum()),
                    after_text: int(np.sum(after[late[~shared]])),
                    "service_only_worst_ms": sorted((round(float(jitter_s[i]) * 1e3, 2) for i in late[~shared]),
                                                    reverse=True)[:8]}

    def stop_trials(key: str) -> list[float]:
        out = []
        for _ in range(args.stops):
            wait_mode("idle", 5.0)
            joystick((0.0, 0.0, 0.0))  # neutral first: a joystick held through a stop is ignored until then
            time.sleep(0.03)
            end = time.monotonic() + 0.6
            while time.monotonic() < end:
                joystick((0.0, 0.0, 0.03) if len(out) % 2 == 0 else (0.0, 0.0, -0.03))
                time.sleep(0.02)
            mark = len(driver.log)
            previous = np.abs(driver.log[-1][2]).max()
            t_sent = time.time()
            session.put(key, msg.encode({}))
            deadline = time.monotonic() + 1.0
            found = None
            while found is None and time.monotonic() < deadline:
                time.sleep(0.002)
                for t, kind, dq in driver.log[mark:]:
                    if t < t_sent:
                        continue
                    if kind.startswith("stop") or np.abs(dq).max() < previous - 1e-12:
                        found = t
                        break
            out.append((found - t_sent) if found is not None else float("nan"))
            if key == KEYS.estop:
                wait_mode("estopped", 2.0)
                service.loop.resume()
        return out

    stops = stop_trials(KEYS.stop)
    estops = stop_trials(KEYS.estop)
    planning.clear()
    # The longest the garbage collector could hold the GIL from the loop now: a full collection, timed here.
    tracked_objects = len(gc.get_objects())
    collection_start = time.perf_counter()
    gc.collect()
    full_collection_s = time.perf_counter() - collection_start
    baseline_key = f"bare_loop_jitter_ms (machine baseline, {args.baseline_seconds:g} s)"
    result = {
        "machine": "shared 2-core machine (other work running); simulated arm in real time",
        "simulated_arm": "in the service's process" if args.sim_inline else "in a process of its own",
        "plans_completed_during_run": len(plans),
        "answers_to_the_service_process": len(requests),
        "answers_during_measurement": len(answers_s),
        "submit_errors": submit_errors,
        "result_every_s": args.result_every,
        "plan_interval_s": args.plan_interval,
        "planner_policy": args.planner_policy,
        "settings": args.set,
        "load_average_1_5_15min_at_start": load_at_start,
        "load_average_1_5_15min_at_end": os.getloadavg(),
        baseline_key: percentiles(baseline_jitter),
        "bare_loop_alongside_jitter_ms (the peer, same seconds)": percentiles(bare_alongside_jitter),
        "loop_jitter_ms": percentiles(jitter_s),
        "loop_periods_late_by_over_1ms": late_periods,
        "loop_jitter_during_plans_ms": percentiles(jitter_in_plans_s) if jitter_in_plans_s.size else None,
        f"loop_jitter_within_{AFTER_ANSWER_S * 1e3:g}ms_after_answers_ms":
            percentiles(jitter_after_answers_s) if jitter_after_answers_s.size else None,
        "request_to_answer_ms": percentiles([a - b for b, a, _ in complete]) if complete else None,
        "planning_ms_per_plan": (1e3 * sum(a - b for b, a, _ in complete) / sum(n for _, _, n in complete)
                                 if complete else None),
        "loop_overruns": service.loop.pacer.overruns,
        "loop_spin_stalls_during_measurement": spin_stalls,
        "loop_status": service.loop.timing(),
        "state_latency_ms": percentiles(latencies),
        "state_stamp_to_put_ms": percentiles(np.subtract(latencies, delivery)),
        "state_put_to_subscriber_ms": percentiles(delivery),
        "stop_to_driver_ms": percentiles(stops),
        "estop_to_driver_ms": percentiles(estops),
        "full_collection_after_run_ms": full_collection_s * 1e3,
        "objects_a_collection_walks": tracked_objects,
        "objects_frozen_at_start_up": gc.get_freeze_count(),
    }
    session.close()
    service.close()
    planner.close()
    print(json.dumps(result, indent=2))
    jitter, latency, stop = result["loop_jitter_ms"], result["state_latency_ms"], result["stop_to_driver_ms"]
    during = result["loop_jitter_during_plans_ms"]
    after_answers = result[f"loop_jitter_within_{AFTER_ANSWER_S * 1e3:g}ms_after_answers_ms"]
    during_text = (f"; in the {during['n']} periods ending during a plan p99 {during['p99']:.3f} ms" if during
                   else "")
    if after_answers:
        during_text += (f"; in the {after_answers['n']} ending within {AFTER_ANSWER_S * 1e3:g} ms after one of "
                        f"{len(answers_s)} answers p99 {after_answers['p99']:.3f}, max {after_answers['max']:.3f} ms")
    failed = f"; SUBMIT FAILED: {submit_errors[0]}" if submit_errors else ""
    print(f"loop jitter p50 {jitter['p50']:.3f} p99 {jitter['p99']:.3f} ms{during_text} (target 1 ms; a bare loop "
          f"alongside: p99 {result['bare_loop_alongside_jitter_ms (the peer, same seconds)']['p99']:.3f} ms, "
          f"before the run: {result[baseline_key]['p99']:.3f} ms; "
          f"{late_periods['late_by_over_1ms']} periods late by over 1 ms, {late_periods['shared_with_the_peer']} "
          f"shared with the peer (by chance "
          f"{late_periods[f'shared_by_chance (the peer shifted {CHANCE_SHIFT_S:g} s)']}), {late_periods[after_text]} "
          f"of the others within {AFTER_ANSWER_S * 1e3:g} ms after an answer; "
          f"spinning "
          f"{result['loop_status'].get('spin_ms_mean', 0.0):.2f} ms a period, margin "
          f"{result['loop_status'].get('wake_margin_ms', 0.0):.2f} ms, CPU lost while spinning "
          f"{spin_stalls} times in {n} periods), "
          f"state latency p50 {latency['p50']:.3f} p99 {latency['p99']:.3f} ms (target 2 ms; t to put p99 "
          f"{result['state_stamp_to_put_ms']['p99']:.3f}, put to subscriber p99 "
          f"{result['state_put_to_subscriber_ms']['p99']:.3f}), "
          f"stop p50 {stop['p50']:.1f} p99 {stop['p99']:.1f} ms, "
          f"e-stop p99 {result['estop_to_driver_ms']['p99']:.1f} ms "
          f"(target 20 ms); a full garbage collection {full_collection_s * 1e3:.1f} ms ({tracked_objects} objects, "
          f"{result['objects_frozen_at_start_up']} frozen); {len(plans)} plans made meanwhile, {len(requests)} "
          f"answers to the service's process{failed}; load {load_at_start[0]:.2f} -> {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
