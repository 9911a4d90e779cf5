"""Recording demonstrations during teleoperation, in the library's demonstration format (learning.demonstrations).

The control loop hands every period's state to `Recorder.sample`, which only puts it on a queue; an I/O thread
turns samples into rows and writes them with `learning.demonstrations.DemonstrationWriter`, which syncs to disk
at least once a second: a crash loses at most the last second, the JSON side file (task, phrases, object poses
at the start) exists from the first moment, and no half line is ever left.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from controller.errors import WmraError
from drivers.base import ArmState

log = logging.getLogger("wmra.recorder")

COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "fingers", "finger1", "finger2", "finger3",
           "q1", "q2", "q3", "q4", "q5", "q6")
_STOP = object()


def file_stem(task: str, when: float) -> str:
    """`drink-water-20261213-010203`: the task as a file-name-safe slug, then the local start time."""
    slug = re.sub(r"[^a-z0-9]+", "-", task.lower()).strip("-") or "task"
    return f"{slug[:60]}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(when))}"


TORQUE_COLUMNS = tuple(f"tau{i}" for i in range(1, 7))


def row_from_state(state: ArmState, t0_s: float, torques: bool = False) -> list[float] | None:
    """One CSV row (COLUMNS, then TORQUE_COLUMNS with `torques`) of a state, or None where it cannot be a sample
    (no fingers, no torques where they are recorded, non-finite)."""
    pose = np.asarray(state.ee_pose, dtype=float)
    fingers = np.asarray(state.fingers, dtype=float)
    q = np.asarray(state.q_rad, dtype=float)
    if pose.shape != (7,) or q.shape != (6,) or fingers.size == 0:
        return None
    tau: tuple | np.ndarray = ()
    if torques:
        if state.tau_nm is None or np.shape(state.tau_nm) != (6,):
            return None
        tau = np.asarray(state.tau_nm, dtype=float)
    f3 = np.resize(np.clip(fingers, 0.0, 1.0), 3)
    values = [state.stamp_s - t0_s, *pose, float(np.mean(f3)), *f3, *q, *tau]
    return values if np.all(np.isfinite(values)) else None


def writable_directory_problem(directory: str | os.PathLike) -> str | None:
    """Why files cannot be written in `directory` (it, or its nearest existing parent that would hold it, is not
    a writable directory), or None. Looks only: nothing is created."""
    existing = Path(directory)
    try:
        while not existing.exists() and existing.parent != existing:
            existing = existing.parent
        if not existing.is_dir():
            return f"{existing} is not a directory"
    except OSError as e:
        return f"{existing}: {e.strerror}"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"{existing} is not writable"
    return None


@dataclass(frozen=True)
class RecordingInfo:
    path: Path
    rows: int
    dropped: int


class Recorder:
    """One recording at a time. `start` and `stop` are called from the service, `sample` from the loop."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._writer = None
        self._phases = False          # whether the recording has a phase column
        self._torques = False         # and the joint torques
        self._lock = threading.Lock()
        self.path: Path | None = None
        self.rows = 0
        self.skipped = 0
        self.error: str | None = None

    @property
    def active(self) -> bool:
        return self._thread is not None

    def check(self) -> None:
        """Refuse, at start-up, a recordings directory that no recording could be written to."""
        problem = writable_directory_problem(self.directory)
        if problem is not None:
            raise WmraError(f"[teleop] recordings_dir {self.directory}: recordings cannot be written ({problem})")

    def start(self, task: str, phrases: tuple[str, ...], objects: Mapping[str, np.ndarray],
              extra_meta: Mapping[str, Any] | None = None, name: str | None = None, phases: bool = False,
              torques: bool = False) -> Path:
        """Open a new demonstration (the JSON side file is written now), named `name` (default the task and the
        time); `phases`: with a `phase` column (each sample's `phase` extra: a key point's label); `torques`: with
        the joint torques tau1..tau6 (N m; the arm must report them). Raises ValueError if it cannot. Never writes
        over an earlier recording."""
        from learning.demonstrations import DemonstrationWriter

        with self._lock:
            if self._thread is not None:
                raise ValueError(f"a recording is already running ({self.path})")
            if name is not None:
                path = self.directory / f"{name}.csv"
                if path.exists() or path.with_suffix(".json").exists():
                    raise ValueError(f"a recording named {name!r} already exists in {self.directory}")
            else:
                stem = file_stem(task, time.time())
                path = self.directory / f"{stem}.csv"
                n = 1
                while path.exists() or path.with_suffix(".json").exists():
                    n += 1
                    path = self.directory / f"{stem}-{n}.csv"
            meta = {"task": task, "phrases": list(phrases),
                    "objects": {k: [float(v) for v in p] for k, p in objects.items()},
                    "recorded_by": "wmra serve", **(extra_meta or {})}
            try:
                columns = COLUMNS + (TORQUE_COLUMNS if torques else ()) + (("phase",) if phases else ())
                self._writer = DemonstrationWriter(path, meta, columns=columns)
                self._phases, self._torques = phases, torques
            except OSError as e:
                raise ValueError(f"{path}: cannot create the recording: {e.strerror}") from None
            self.path, self.rows, self.skipped, self.error = path, 0, 0, None
            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._write_loop, args=(self._writer, self._queue),
                                            name="wmra-recorder", daemon=True)
            self._thread.start()
            return path

    def sample(self, state: ArmState, extra: Mapping[str, Any] | None = None) -> None:
        """Queue one state (cheap: called from the control loop)."""
        if self._thread is not None:
            self._queue.put((state, (extra or {}).get("phase") or "") if self._phases else (state, None))

    def stop(self, timeout_s: float = 5.0) -> RecordingInfo | None:
        """Close the recording (flushes what is queued); None if none was running."""
        with self._lock:
            thread, q = self._thread, self._queue
            if thread is None:
                return None
            q.put(_STOP)
            thread.join(timeout_s)
            self._thread = None
            info = RecordingInfo(self.path, self.rows, self.skipped)
            log.info("recording %s closed: %d rows", self.path, self.rows)
            return info

    def _write_loop(self, writer, q: queue.SimpleQueue) -> None:
        t0: float | None = None
        last_t = -1.0
        try:
            while True:
                item = q.get()
                if item is _STOP:
                    break
                item, phase = item
                if t0 is None:
                    t0 = item.stamp_s
                row = row_from_state(item, t0, self._torques)
                if row is not None and phase is not None:
                    row.append(phase)
                if row is None or row[0] <= last_t:  # the same state twice (no new reading) is not a sample
                    self.skipped += 1
                    continue
                try:
                    writer.append(row)
                except ValueError as e:
                    self.skipped += 1
                    log.warning("recording: sample skipped: %s", e)
                    continue
                last_t = row[0]
                self.rows += 1
        except Exception as e:  # noqa: BLE001 - keep what was written, say why it ended
            self.error = str(e)
            log.exception("recording failed")
        finally:
            try:
                writer.close()
            except OSError as e:
                self.error = f"closing failed: {e.strerror}"
