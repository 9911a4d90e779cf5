"""The planning process: `plan_trajectory` runs in one separate process (spawned, so it shares no locks with the
service) at SCHED_IDLE by default, with a guard that lifts it to normal priority when other work starves it, and
one thread for every plan's timeout. The service hands it the loop's safety limits.
"""

from __future__ import annotations

import atexit
import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from controller.safety import SafetyLimits
from controller.trajectory import JointTrajectory, PlanJob, PlanSettings, ReplayError, plan_trajectory

log = logging.getLogger("wmra.planning")


def _warm_up() -> bool:
    """Import and compile what planning needs, so the first request does not pay for it."""
    from drivers.jaco.kinematics import solve_ik, ee_pose
    from drivers.jaco.limits import HOME_RAD

    solve_ik(ee_pose(np.asarray(HOME_RAD)), np.asarray(HOME_RAD) + 0.1)
    import learning.planner  # noqa: F401

    return True


# The starvation guard of a SCHED_IDLE planner: every GUARD_PERIOD_S it looks at the planning thread; runnable
# but given under STARVED_SHARE of a core for STARVED_PERIODS periods in a row means normal-priority work fills the
# machine (a learn run on every core, say), and the job goes on at normal priority until the thread next sleeps.
GUARD_PERIOD_S = 0.2
STARVED_SHARE = 0.2
STARVED_PERIODS = 2


def _prepare_planner_process(policy: str, parent_pid: int) -> None:
    """Runs first in the planning process: it ends when the service that started it is gone (killed, crashed),
    and plans at `policy`."""
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), name="planner-parent", daemon=True).start()
    _set_planner_policy(policy)


def _exit_with_parent(parent_pid: int) -> None:
    # A worker blocked on its job queue does not always notice the service's death; nothing here needs saving.
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os._exit(0)


def _set_planner_policy(policy: str) -> None:
    """Runs in the planning process, in the thread that then runs every job. SCHED_IDLE there means any
    normal thread that wakes (zenoh's receive threads in clients, the service's own threads, the telemetry
    process) preempts the planner as soon as the planner is in user space, instead of waiting for its time slice
    or the scheduler's next tick: on two cores a CPU-bound planner at normal priority delays the state's delivery
    to a subscriber by up to 4 ms (docs/benchmarks.md). The planner still gets every cycle nobody else wants,
    which is most of them; where normal work leaves it none, the guard thread lifts it back to normal priority
    for the rest of that job, so a replay is never starved of its plan."""
    if policy != "idle" or not hasattr(os, "SCHED_IDLE"):
        return
    if not _can_leave_idle():
        log.warning("planner process: a thread cannot return from SCHED_IDLE here (that needs CAP_SYS_NICE, which "
                    "the systemd unit grants, or RLIMIT_NICE 20), so the starvation guard could not work; "
                    "planning at normal priority")
        return
    tid, cpu_clock = threading.get_native_id(), time.pthread_getcpuclockid(threading.get_ident())
    ending, policy_lock = threading.Event(), threading.Lock()
    threading.Thread(target=_guard_against_starvation, args=(tid, cpu_clock, ending, policy_lock),
                     name="planner-guard", daemon=True).start()
    atexit.register(_leave_idle_to_end, tid, ending, policy_lock)
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))   # this thread only: the guard stays normal


def _leave_idle_to_end(tid: int, ending: threading.Event, policy_lock: threading.Lock) -> None:
    """At the planning process's exit: normal priority for the planning thread `tid` (the worker's main thread,
    which ran the initializer and every job, and which, ending, runs atexit and the interpreter's finalization).

    The interpreter's finalization (garbage collection of everything the planner imported) is CPU work done by
    this thread, and the guard, a daemon thread, is frozen by then: at SCHED_IDLE beside busy cores the process
    would never end, nor would the service's exit, which waits for it."""
    with policy_lock:   # the guard must not put it back
        ending.set()
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def _can_leave_idle() -> bool:
    """Whether a thread of this process may go from SCHED_IDLE back to normal (tried on a throwaway thread)."""
    result = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            result.append(True)
        except OSError:
            result.append(False)

    thread = threading.Thread(target=probe, name="planner-probe")
    thread.start()
    thread.join()
    return result[0]


def _thread_is_runnable(tid: int) -> bool:
    try:
        with open(f"/proc/self/task/{tid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "R"
    except OSError:
        return False


def _guard_against_starvation(tid: int, cpu_clock: int, ending: threading.Event,
                              policy_lock: threading.Lock) -> None:
    """The planner process's guard thread (see GUARD_PERIOD_S): it runs at normal priority and sleeps almost
    always. Once the process is `ending`, the planning thread stays at normal priority."""
    promoted, strikes = False, 0
    cpu, wall = time.clock_gettime(cpu_clock), time.monotonic()
    while not ending.wait(GUARD_PERIOD_S):
        cpu_now, wall_now = time.clock_gettime(cpu_clock), time.monotonic()
        share = (cpu_now - cpu) / max(wall_now - wall, 1e-9)
        cpu, wall = cpu_now, wall_now
        runnable = _thread_is_runnable(tid)
        if promoted:
            if not runnable:   # the job is done (waiting for the next one): back to idle
                with policy_lock:
                    if ending.is_set():
                        return
                    os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
                promoted = False
            continue
        strikes = strikes + 1 if runnable and share < STARVED_SHARE else 0
        if strikes >= STARVED_PERIODS:
            with policy_lock:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            promoted, strikes = True, 0
            log.info("planner starved (%.0f%% of a core): normal priority until this job ends", 100 * share)


class Timeouts:
    """Calls each registered callback once its delay has passed, unless it was cancelled first: plan timeouts on one
    thread for all plans. A thread started per plan (threading.Timer) would add its start, its wake-up and its end
    to the GIL traffic of the control loop's process; this thread wakes only when a live deadline falls due."""

    def __init__(self) -> None:
        self._live: dict[int, tuple[float, Callable[[], None]]] = {}
        self._next_id = 0
        self._wake_at = float("inf")      # when the thread will next look
        self._changed = threading.Condition()
        self._thread: threading.Thread | None = None

    def add(self, delay_s: float, callback: Callable[[], None]) -> int:
        deadline = time.monotonic() + delay_s
        with self._changed:
            handle, self._next_id = self._next_id, self._next_id + 1
            self._live[handle] = (deadline, callback)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="wmra-plan-timeouts", daemon=True)
                self._thread.start()
            elif deadline < self._wake_at:
                self._changed.notify()
        return handle

    def cancel(self, handle: int) -> None:
        # No notify: the thread, when it wakes for a cancelled deadline, just looks again.
        with self._changed:
            self._live.pop(handle, None)

    def _run(self) -> None:
        while True:
            with self._changed:
                now = time.monotonic()
                due = [h for h, (deadline, _) in self._live.items() if deadline <= now]
                callbacks = [self._live.pop(h)[1] for h in due]
                if not callbacks:
                    self._wake_at = min((d for d, _ in self._live.values()), default=float("inf"))
                    self._changed.wait(None if self._wake_at == float("inf") else self._wake_at - now)
                    continue
            for callback in callbacks:
                try:
                    callback()
                except Exception:  # noqa: BLE001 - one failing callback must not end the others' timeouts
                    log.exception("plan timeout callback failed")


class PlanningProcess:
    """Runs `plan_trajectory` in one separate process, at SCHED_IDLE by default (`PlanSettings.planner_policy`),
    within `limits` (the control loop's)."""

    def __init__(self, settings: PlanSettings, limits: SafetyLimits) -> None:
        self.settings = settings
        self.limits = limits
        self._executor: ProcessPoolExecutor | None = None
        self._leftovers: list = []
        self._lock = threading.Lock()
        self._timeouts = Timeouts()

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_prepare_planner_process,
                                   initargs=(self.settings.planner_policy, os.getpid()))

    def start(self) -> None:
        with self._lock:
            if self._executor is None:
                self._executor = self._new_executor()
                self._executor.submit(_warm_up)

    def close(self) -> None:
        """Stop taking jobs; a job in progress runs on until `kill_leftovers`."""
        with self._lock:
            if self._executor is not None:
                # (a ProcessPoolExecutor keeps its processes in `_processes`; they are ours to end)
                self._leftovers = list((getattr(self._executor, "_processes", None) or {}).values())
                self._executor.shutdown(wait=False, cancel_futures=True)
                self._executor = None

    def kill_leftovers(self, timeout_s: float = 1.0) -> None:
        """End a planning process still alive after `close`: a plan in progress would run to its end (seconds) and
        the interpreter's exit wait for it. It holds nothing that needs saving."""
        for process in self._leftovers:
            if process.is_alive():
                process.kill()  # (SIGTERM waits while a process is stopped; SIGKILL never waits)
                process.join(timeout_s)
        self._leftovers = []

    def call(self, fn: Callable, *args) -> Future:
        """Run `fn(*args)` in the planning process, at its scheduling policy (`fn` must pickle by reference)."""
        with self._lock:
            if self._executor is None:
                raise RuntimeError("the planner is not running")
            try:
                return self._executor.submit(fn, *args)
            except BrokenProcessPool:
                # The planning process died (killed, out of memory): start a new one, once.
                log.warning("planner process lost; starting a new one")
                self._executor = self._new_executor()
                return self._executor.submit(fn, *args)

    def list_tasks(self) -> list[dict]:
        # Runs in the service's process (srv/tasks): the tasks alone, not the whole library, so that the GIL is not
        # held from the control loop for the tens of milliseconds that decoding the demonstrations takes.
        from learning.library import read_tasks

        library = Path(self.settings.library)
        if not library.exists():
            return []
        return [{"name": t.name, "phrases": list(t.phrases), "objects": list(t.objects),
                 "primitives": list(t.primitives)} for t in read_tasks(library).values()]

    def job(self, run: str, instruction: str, objects: Mapping[str, np.ndarray], q_start: np.ndarray,
            ee_start: np.ndarray, fingers_start: float) -> PlanJob:
        """The planning job for a request, with this planner's limits and settings."""
        return PlanJob(run, instruction, {k: np.asarray(v, float) for k, v in objects.items()}, q_start, ee_start,
                       fingers_start, self.limits, self.settings)

    def submit(self, run: str, instruction: str, objects: Mapping[str, np.ndarray], q_start: np.ndarray,
               ee_start: np.ndarray, fingers_start: float,
               done: Callable[[JointTrajectory | None, str | None], None]) -> None:
        future = self.call(plan_trajectory, self.job(run, instruction, objects, q_start, ee_start, fingers_start))
        finished = threading.Event()

        def on_done(f: Future) -> None:
            if finished.is_set():
                return
            finished.set()
            self._timeouts.cancel(timeout)
            if f.cancelled():
                done(None, "planning was cancelled")
                return
            error = f.exception()
            if error is None:
                done(f.result(), None)
            elif isinstance(error, ReplayError):
                done(None, str(error))
            else:
                done(None, f"planning failed: {type(error).__name__}: {error}")

        def on_timeout() -> None:
            if not finished.is_set():
                finished.set()
                done(None, f"planning took longer than {self.settings.plan_timeout_s:g} s")

        timeout = self._timeouts.add(self.settings.plan_timeout_s, on_timeout)
        future.add_done_callback(on_done)
