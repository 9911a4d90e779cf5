"""The motion-primitive and task library: one SQLite file (seed paper, "Learning from demonstration", Figure 4:
a task library of ordered primitive ids and a motion primitive library), plus export/import as plain files.

A task is an ordered list of steps. A step is one occurrence of a primitive in the task, with its own frame,
goal in that frame, finger goal and duration: one primitive (one DMP, one shape) recurs within a task with
different goals in different frames (the seed paper's "Robot experiment": reach, pick up and put down are one
vertical-move primitive, "even if they are allocated to similar motion primitives, they may occur in different
frames of reference"; Niekum et al. 2012 split skills by frame the same way).

Safety of the store:
- The file is recognised by SQLite's `application_id` (0x574D5241, "WMRA") and its schema by `user_version`
  (`SCHEMA_VERSION`). Anything else - not SQLite, another application's database, a newer schema, a failed
  integrity check - is reported with the path and never written to.
- A new library is built in a temporary file next to the target and renamed into place; an update replaces the
  content in one transaction (rollback journal), so a crash or SIGKILL at any point leaves either the previous
  library or the new one, never a mix.
- One writer at a time: every write holds `.LIB.lock` (fcntl.flock; `writing`), which a killed process releases
  with its last descriptor; a second writer is refused. The writer that takes the lock removes what a killed one
  left: `.LIB.tmpPID` and its -journal/-wal/-shm (never `LIB-journal`: SQLite rolls that hot journal back).

Schema (version 4; versions 2 and 3 are read and migrated by the next write, version 1 stored a task as primitive
ids only and is refused with a request to re-learn):
  meta(key, value)                       JSON values: format, schema_version, created_at, updated_at, settings,
                                         orientation_reference, next_primitive_id; from version 3 settings carry
                                         segmentation.preprocessing, the scaling the stored behaviours were learned
                                         in (what a library grows with; version 2 kept it in last_run only)
  demonstrations(id, name, task, csv, metadata, sha256, added_at)   the raw files, verbatim
  segments(demonstration_id, position, start_row, end_row, t_start, t_end, primitive_id)
  primitives(id, frame, frame_choice, dmp_format, dmp, stats)       the DMP as its serialized file (JSON text)
  tasks(id, name, phrases, start, info)
  task_steps(task_id, position, primitive_id, frame, frame_choice, fingers_goal, duration_s, stats, path)
                                         path (from version 4; before: "cartesian"): how the step's hand gets to
                                         its goal, "cartesian" along its DMP or "joint" (learning.joint_lines)
  learn_runs(id, at, settings, summary)  one row per learn, with the primitive id mapping it applied
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import hashlib
import json
import math
import os
import re
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from learning.phrases import matching_tasks, normalise_phrase
from learning.frames import ROBOT_FRAME, FrameChoice
from learning.textfiles import read_json, read_text

SCHEMA_VERSION = 4
MIGRATED_VERSIONS = (2, 3)   # read as they are; the next write makes them SCHEMA_VERSION
APPLICATION_ID = 0x574D5241  # "WMRA"
FORMAT_NAME = "wmra-library"
EXPORT_FORMAT = "wmra-library-export"
EXPORT_MANIFEST = "library.json"
SQLITE_MAGIC = b"SQLite format 3\x00"

_SCHEMA = """
CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE demonstrations(
    id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, task TEXT NOT NULL, csv TEXT NOT NULL,
    metadata TEXT NOT NULL, sha256 TEXT NOT NULL UNIQUE, added_at TEXT NOT NULL);
CREATE TABLE primitives(
    id INTEGER PRIMARY KEY, frame TEXT NOT NULL, frame_choice TEXT NOT NULL, dmp_format TEXT NOT NULL,
    dmp BLOB NOT NULL, stats TEXT NOT NULL);
CREATE TABLE segments(
    demonstration_id INTEGER NOT NULL REFERENCES demonstrations(id), position INTEGER NOT NULL,
    start_row INTEGER NOT NULL, end_row INTEGER NOT NULL, t_start REAL NOT NULL, t_end REAL NOT NULL,
    primitive_id INTEGER NOT NULL REFERENCES primitives(id), PRIMARY KEY(demonstration_id, position));
CREATE TABLE tasks(id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, phrases TEXT NOT NULL, start TEXT NOT NULL,
    info TEXT NOT NULL);
CREATE TABLE task_steps(
    task_id INTEGER NOT NULL REFERENCES tasks(id), position INTEGER NOT NULL,
    primitive_id INTEGER NOT NULL REFERENCES primitives(id), frame TEXT NOT NULL, frame_choice TEXT NOT NULL,
    fingers_goal REAL NOT NULL, duration_s REAL NOT NULL, stats TEXT NOT NULL, path TEXT NOT NULL,
    PRIMARY KEY(task_id, position));
CREATE TABLE learn_runs(id INTEGER PRIMARY KEY, at TEXT NOT NULL, settings TEXT NOT NULL, summary TEXT NOT NULL);
"""


class LibraryError(ValueError):
    """A library file that is missing, foreign, corrupt, of another schema, or inconsistent; names the path."""


def sha256_of(csv_text: str, metadata_text: str) -> str:
    h = hashlib.sha256()
    h.update(csv_text.encode())
    h.update(b"\0")
    h.update(metadata_text.encode())
    return h.hexdigest()


@dataclass(frozen=True)
class StoredDemonstration:
    """A demonstration as stored: its two files verbatim."""

    name: str
    task: str
    csv_text: str
    metadata_text: str

    @property
    def sha256(self) -> str:
        return sha256_of(self.csv_text, self.metadata_text)


@dataclass(frozen=True)
class StoredSegment:
    demonstration: str       # StoredDemonstration.name
    start_row: int           # rows of the demonstration resampled at the library's rate, end exclusive
    end_row: int
    t_start: float           # s, the demonstration's own clock
    t_end: float
    primitive_id: int


@dataclass(frozen=True)
class Primitive:
    """A motion primitive: its DMP (serialized as learning.dmp saves it), frame, and statistics."""

    id: int
    frame: FrameChoice
    dmp_format: str          # how dmp_data is encoded: "json" (learning.dmp.io), the only one this wmra reads
    dmp_data: bytes
    stats: Mapping[str, Any] = field(default_factory=dict)  # duration_s, n_segments, fit residual, fingers goal


# How a step's hand gets to its goal: along its DMP's Cartesian path, or joint by joint along a straight line in
# joint space to the arm's configuration at the goal, where every demonstration of the step moved so.
STEP_PATHS = ("cartesian", "joint")


@dataclass(frozen=True)
class TaskStep:
    """One occurrence of a primitive in a task: the primitive's DMP gives the shape; the frame, the goal in that
    frame, the finger goal and the duration are this step's own, learned from the segments that fill this step
    in the task's demonstrations (learning.skills)."""

    primitive: int
    frame: FrameChoice       # frame, goal_in_frame (x y z qx qy qz qw), how it was chosen, ties
    fingers_goal: float      # 0 open .. 1 closed, mean of the step's segments' final fingers
    duration_s: float        # mean duration of the step's segments
    stats: Mapping[str, Any] = field(default_factory=dict)  # n_segments, duration_range_s, demonstrations
    path: str = "cartesian"  # one of STEP_PATHS: along the DMP's Cartesian path, or joint by joint to the goal

    def to_json_dict(self) -> dict:
        return {"primitive": int(self.primitive), "frame_choice": self.frame.to_json_dict(),
                "fingers_goal": float(self.fingers_goal), "duration_s": float(self.duration_s),
                "stats": _plain(self.stats), "path": self.path}

    @classmethod
    def from_json_dict(cls, d: Mapping) -> "TaskStep":
        return cls(int(d["primitive"]), FrameChoice.from_json_dict(d["frame_choice"]), float(d["fingers_goal"]),
                   float(d["duration_s"]), dict(d.get("stats", {})), d.get("path", "cartesian"))


@dataclass(frozen=True)
class Task:
    """A task: name, phrases, and its ordered steps (seed paper Figure 4; one primitive may fill several)."""

    name: str
    phrases: tuple[str, ...]
    steps: tuple[TaskStep, ...]
    start: np.ndarray        # demonstrated start: x y z qx qy qz qw fingers (mean over its demonstrations)
    info: Mapping[str, Any] = field(default_factory=dict)  # variants of the order, alignment, n_demonstrations

    @property
    def primitives(self) -> tuple[int, ...]:
        """The primitive id of every step, in order (a primitive recurs where the task repeats it)."""
        return tuple(s.primitive for s in self.steps)

    @property
    def objects(self) -> tuple[str, ...]:
        """The objects the task's steps are relative to: a plan needs their poses."""
        return tuple(sorted({s.frame.frame for s in self.steps} - {ROBOT_FRAME}))


@dataclass
class LibraryContent:
    demonstrations: list[StoredDemonstration] = field(default_factory=list)
    segments: list[StoredSegment] = field(default_factory=list)
    primitives: dict[int, Primitive] = field(default_factory=dict)
    tasks: dict[str, Task] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)   # rate_hz, segmentation, frames, dmp settings
    orientation_reference: np.ndarray | None = None
    next_primitive_id: int = 0
    last_run: dict[str, Any] = field(default_factory=dict)  # the summary of the learn that wrote this content

    def check(self, where: str = "library") -> None:
        """Internal consistency: every reference resolves."""
        names = {d.name for d in self.demonstrations}
        if len(names) != len(self.demonstrations):
            raise LibraryError(f"{where}: duplicate demonstration names")
        for s in self.segments:
            if s.demonstration not in names:
                raise LibraryError(f"{where}: a segment refers to unknown demonstration '{s.demonstration}'")
            if s.primitive_id not in self.primitives:
                raise LibraryError(f"{where}: a segment refers to unknown primitive {s.primitive_id}")
        for t in self.tasks.values():
            for k, step in enumerate(t.steps):
                if step.primitive not in self.primitives:
                    raise LibraryError(f"{where}: task '{t.name}' step {k} refers to unknown primitive "
                                       f"{step.primitive}")
                goal = np.asarray(step.frame.goal_in_frame, dtype=float)
                if goal.shape != (7,) or not np.all(np.isfinite(goal)):
                    raise LibraryError(f"{where}: task '{t.name}' step {k}: goal_in_frame must be 7 finite numbers")
                if not (step.duration_s > 0 and math.isfinite(step.duration_s)):
                    raise LibraryError(f"{where}: task '{t.name}' step {k}: duration_s must be > 0 "
                                       f"(got {step.duration_s!r})")
                if not 0.0 <= step.fingers_goal <= 1.0:
                    raise LibraryError(f"{where}: task '{t.name}' step {k}: fingers_goal must be in 0..1 "
                                       f"(got {step.fingers_goal!r})")
                if step.path not in STEP_PATHS:
                    raise LibraryError(f"{where}: task '{t.name}' step {k}: path must be one of "
                                       f"{', '.join(STEP_PATHS)} (got {step.path!r})")
                along = step.frame.along
                if along is not None and not (
                        not step.frame.holds and -1 <= along.from_step < k < along.to_step < len(t.steps)
                        and t.steps[along.to_step].frame.by_frame
                        and math.isfinite(along.fraction) and np.asarray(along.offset_m).shape == (3,)
                        and np.all(np.isfinite(along.offset_m))):
                    raise LibraryError(f"{where}: task '{t.name}' step {k}: its goal along a move must lie between "
                                       f"an earlier step and a later one placed by its frame, with a finite "
                                       f"fraction and a 3-number offset")
        if self.primitives and self.next_primitive_id <= max(self.primitives):
            raise LibraryError(f"{where}: next_primitive_id {self.next_primitive_id} is not above every id")

    def segments_of(self, demonstration: str) -> list[StoredSegment]:
        return [s for s in self.segments if s.demonstration == demonstration]


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------------------------- the file

def _check_file(path: Path) -> None:
    """Refuse anything that is not a wmra library of a schema this code reads (never modifies the file)."""
    try:
        with open(path, "rb") as f:
            head = f.read(100)
    except IsADirectoryError:
        raise LibraryError(f"{path}: is a directory, not a library file") from None
    except OSError as e:
        raise LibraryError(f"{path}: cannot read: {e.strerror}") from None
    if len(head) == 0:
        raise LibraryError(f"{path}: empty file, not a wmra library (left untouched)")
    if not head.startswith(SQLITE_MAGIC):
        raise LibraryError(f"{path}: not a wmra library (not an SQLite database; left untouched)")
    if len(head) < 100:
        raise LibraryError(f"{path}: corrupt SQLite file (truncated header; left untouched)")
    app_id = int.from_bytes(head[68:72], "big")
    if app_id != APPLICATION_ID:
        raise LibraryError(f"{path}: an SQLite database of another application (application_id {app_id:#x}), "
                           f"not a wmra library; left untouched")


class Library:
    """An open library file. `Library.open` for an existing one, `Library.create` for a new one."""

    def __init__(self, path: Path, conn: sqlite3.Connection, version: int = SCHEMA_VERSION) -> None:
        self.path = path
        self._conn = conn
        self.version = version

    # -- opening

    @classmethod
    def open(cls, path: str | os.PathLike) -> "Library":
        path = Path(path)
        if not path.exists():
            raise LibraryError(f"{path}: no such library (create one with `wmra learn DEMO_DIR --library {path}`)")
        _check_file(path)
        conn = None
        try:
            # isolation_level=None: transactions are explicit (BEGIN IMMEDIATE ... COMMIT) in `transaction`.
            conn = sqlite3.connect(path, isolation_level=None, timeout=30.0)
            conn.execute("PRAGMA foreign_keys = ON")
            conn.execute("PRAGMA journal_mode = DELETE")
            conn.execute("PRAGMA synchronous = FULL")
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version != SCHEMA_VERSION and version not in MIGRATED_VERSIONS:
                raise LibraryError(f"{path}: library schema version {version} {_version_advice(version)}; left "
                                   f"untouched")
            result = conn.execute("PRAGMA quick_check").fetchone()[0]
            if result != "ok":
                raise LibraryError(f"{path}: corrupt library (SQLite quick_check: {result}); left untouched")
            fmt = conn.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
            if fmt is None or json.loads(fmt[0]) != FORMAT_NAME:
                raise LibraryError(f"{path}: not a wmra library (no format marker); left untouched")
        except sqlite3.DatabaseError as e:
            if conn is not None:
                conn.close()
            raise LibraryError(f"{path}: corrupt library ({e}); left untouched") from None
        except LibraryError:
            conn.close()
            raise
        return cls(path, conn, version)

    @classmethod
    def create(cls, path: str | os.PathLike, content: LibraryContent, *,
               before_commit: Callable[[], None] | None = None) -> "Library":
        """Write a new library file holding `content`; refuses an existing path of any kind. `before_commit`, if
        given, is called inside the write transaction after every row, before COMMIT (a test kills a writer there)."""
        path = Path(path)
        if path.exists():
            raise LibraryError(f"{path}: exists; a new library is never written over an existing file")
        content.check(str(path))
        with writing(path):
            _create(path, content, before_commit)
        return cls.open(path)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "Library":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- transactions

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: everything inside is committed together or not at all."""
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            yield self._conn
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        self._conn.execute("COMMIT")

    def replace(self, content: LibraryContent, learned: bool = True) -> None:
        """Replace the whole content in one transaction (the previous content survives any crash before commit);
        `learned`: the content comes from a learn, which the history records (an edit is not a learn)."""
        content.check(str(self.path))
        with writing(self.path), self.transaction() as conn:
            for table in ("task_steps", "tasks", "segments", "primitives", "demonstrations"):
                conn.execute(f"DELETE FROM {table}")
            if not _has_step_paths(conn):   # versions 2 and 3
                conn.execute("ALTER TABLE task_steps ADD COLUMN path TEXT NOT NULL DEFAULT 'cartesian'")
            _write_content(conn, content, learned)
            if self.version != SCHEMA_VERSION:   # the content read from an older schema is this one's
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                _write_meta(conn, "schema_version", SCHEMA_VERSION)
        self.version = SCHEMA_VERSION

    # -- reading

    def read(self) -> LibraryContent:
        return self._reading(self._read)

    def read_tasks(self) -> dict[str, Task]:
        """The tasks alone, without the demonstrations and primitives: what a task list needs. The demo's library
        (13 MB, mostly demonstrations) reads whole in 18-28 ms of Python, its tasks in about 1 ms."""
        return self._reading(self._read_tasks)

    def _reading(self, read):
        try:
            return read()
        except (sqlite3.DatabaseError, KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
            if isinstance(e, LibraryError):
                raise
            raise LibraryError(f"{self.path}: corrupt library content ({type(e).__name__}: {e})") from None

    def _read_tasks(self) -> dict[str, Task]:
        c = self._conn
        tasks = {}
        path_column = "path" if _has_step_paths(c) else "'cartesian'"
        for tid, name, phrases, start, info in c.execute(
                "SELECT id, name, phrases, start, info FROM tasks ORDER BY id"):
            steps = tuple(TaskStep(p, FrameChoice.from_json_dict(json.loads(choice)), float(fingers),
                                   float(duration), json.loads(stats), path)
                          for p, choice, fingers, duration, stats, path in
                          c.execute(f"SELECT primitive_id, frame_choice, fingers_goal, duration_s, stats, "
                                    f"{path_column} FROM task_steps WHERE task_id = ? ORDER BY position", (tid,)))
            tasks[name] = Task(name, tuple(json.loads(phrases)), steps, np.asarray(json.loads(start), dtype=float),
                               json.loads(info))
        return tasks

    def _read(self) -> LibraryContent:
        c = self._conn
        meta = {k: json.loads(v) for k, v in c.execute("SELECT key, value FROM meta")}
        demos, names = [], {}
        for did, name, task, csv_text, metadata in c.execute(
                "SELECT id, name, task, csv, metadata FROM demonstrations ORDER BY id"):
            demos.append(StoredDemonstration(name, task, csv_text, metadata))
            names[did] = name
        segments = [StoredSegment(names[d], s, e, ts, te, p) for d, s, e, ts, te, p in c.execute(
            "SELECT demonstration_id, start_row, end_row, t_start, t_end, primitive_id FROM segments "
            "ORDER BY demonstration_id, position")]
        primitives = {}
        for pid, choice, fmt, blob, stats in c.execute(
                "SELECT id, frame_choice, dmp_format, dmp, stats FROM primitives ORDER BY id"):
            primitives[pid] = Primitive(pid, FrameChoice.from_json_dict(json.loads(choice)), fmt, bytes(blob),
                                        json.loads(stats))
        tasks = self._read_tasks()
        ref = meta.get("orientation_reference")
        last_run = dict(meta.get("last_run", {}))
        content = LibraryContent(demos, segments, primitives, tasks,
                                 _migrated_settings(dict(meta.get("settings", {})), last_run),
                                 None if ref is None else np.asarray(ref, dtype=float),
                                 int(meta.get("next_primitive_id", 0)), last_run)
        content.check(str(self.path))
        return content


def _migrated_settings(settings: dict, last_run: Mapping) -> dict:
    """Settings as version 3 keeps them: a version 2 library's segmentation preprocessing is taken from the
    summary of the learn that wrote it (where that learn recorded one)."""
    seg = settings.get("segmentation")
    if isinstance(seg, dict) and "preprocessing" not in seg:
        pre = (last_run.get("segmentation") or {}).get("preprocessing")
        if isinstance(pre, dict) and "scale" in pre:
            settings = {**settings, "segmentation": {**seg, "preprocessing": pre}}
    return settings


def _version_advice(version: Any) -> str:
    """Why a library or export of another schema version is refused, and what to do."""
    if isinstance(version, int) and version > SCHEMA_VERSION:
        return f"(newer); this wmra reads version {SCHEMA_VERSION}: update wmra"
    if isinstance(version, int) and version >= 1:
        return (f"(older); this wmra reads version {SCHEMA_VERSION} (tasks as steps, each with its own frame and "
                f"goal): re-learn it from its demonstrations with `wmra learn DEMO_DIR --library NEW_LIB`")
    return f"(unknown); this wmra reads version {SCHEMA_VERSION}"


def _create(path: Path, content: LibraryContent, before_commit: Callable[[], None] | None = None) -> None:
    """Build the library in `temporary_path(path)` and link it into place (the caller holds the writer's lock)."""
    tmp = temporary_path(path)
    tmp.unlink(missing_ok=True)
    conn = sqlite3.connect(tmp, isolation_level=None)
    try:
        conn.execute("PRAGMA journal_mode = DELETE")
        conn.execute("PRAGMA foreign_keys = ON")
        conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        conn.execute("BEGIN IMMEDIATE")
        for statement in _SCHEMA.split(";"):
            if statement.strip():
                conn.execute(statement)
        _write_meta(conn, "format", FORMAT_NAME)
        _write_meta(conn, "schema_version", SCHEMA_VERSION)
        _write_meta(conn, "created_at", _now())
        _write_content(conn, content)
        if before_commit is not None:
            before_commit()
        conn.execute("COMMIT")
    except BaseException:
        conn.close()
        tmp.unlink(missing_ok=True)
        raise
    conn.close()
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    # A link, not a rename: it fails if someone created the target meanwhile instead of replacing it.
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise LibraryError(f"{path}: appeared while the library was being written; left untouched") from None
    except OSError:
        # A file system without hard links: rename, after checking again that nothing appeared there.
        if path.exists():
            raise LibraryError(f"{path}: appeared while the library was being written; left untouched") from None
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# ----------------------------------------------------------------------------------------------- one writer

# The paths whose writer's lock this thread holds (a nested `writing` of the same library passes through), and the
# descriptors of every lock this process holds (closed in a forked child, which must not keep the lock alive).
_held = threading.local()
_lock_fds: set[int] = set()


def _forget_locks_in_child() -> None:
    for fd in _lock_fds:
        with contextlib.suppress(OSError):
            os.close(fd)      # a close, never LOCK_UN: that would release the parent's lock too
    _lock_fds.clear()
    _held.__dict__.clear()


os.register_at_fork(after_in_child=_forget_locks_in_child)


def lock_path(path: str | os.PathLike) -> Path:
    """The writer's lock file of a library: `.LIB.lock` next to it (it stays there; only the flock on it counts)."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


def temporary_path(path: str | os.PathLike, pid: int | None = None) -> Path:
    """Where `create` in process `pid` (default: this one) builds a new library before linking it into place."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp{os.getpid() if pid is None else pid}")


def _leftovers(path: Path) -> list[Path]:
    """The temporaries of earlier creates and their SQLite journals; only a lock holder may call them leftovers."""
    name = re.compile(re.escape(f".{path.name}.tmp") + r"\d+(-journal|-wal|-shm)?")
    return sorted(p for p in path.parent.glob(f".{path.name}.tmp*") if name.fullmatch(p.name))


@contextlib.contextmanager
def writing(path: str | os.PathLike) -> Iterator[list[Path]]:
    """Hold the library's writer lock for the block; yields the leftovers of killed writers it removed.

    Refused with a LibraryError while another process (or thread) holds it; nested in the same thread it passes
    through. Holding it, no other writer is alive, so every temporary next to the library is a killed one's."""
    path = Path(path)
    key = os.path.abspath(path)
    held = _held.__dict__.setdefault("paths", set())
    if key in held:
        yield []
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = lock_path(path)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise LibraryError(f"{path}: another wmra process is writing this library (it holds the lock {lock}); "
                               f"try again when it has finished") from None
        _lock_fds.add(fd)
        held.add(key)
        try:
            removed = _leftovers(path)
            for p in removed:
                p.unlink(missing_ok=True)
            yield removed
        finally:
            held.discard(key)
            _lock_fds.discard(fd)
    finally:
        os.close(fd)          # releases the lock


def _write_meta(conn: sqlite3.Connection, key: str, value: Any) -> None:
    conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, json.dumps(value)))


def _write_content(conn: sqlite3.Connection, content: LibraryContent, learned: bool = True) -> None:
    now = _now()
    demo_ids = {}
    for d in content.demonstrations:
        cur = conn.execute("INSERT INTO demonstrations(name, task, csv, metadata, sha256, added_at) "
                           "VALUES (?, ?, ?, ?, ?, ?)", (d.name, d.task, d.csv_text, d.metadata_text, d.sha256, now))
        demo_ids[d.name] = cur.lastrowid
    for p in content.primitives.values():
        conn.execute("INSERT INTO primitives(id, frame, frame_choice, dmp_format, dmp, stats) "
                     "VALUES (?, ?, ?, ?, ?, ?)",
                     (p.id, p.frame.frame, json.dumps(p.frame.to_json_dict()), p.dmp_format,
                      sqlite3.Binary(p.dmp_data), json.dumps(_plain(p.stats))))
    position: dict[str, int] = {}
    for s in content.segments:
        k = position.get(s.demonstration, 0)
        position[s.demonstration] = k + 1
        conn.execute("INSERT INTO segments VALUES (?, ?, ?, ?, ?, ?, ?)",
                     (demo_ids[s.demonstration], k, s.start_row, s.end_row, s.t_start, s.t_end, s.primitive_id))
    for t in content.tasks.values():
        cur = conn.execute("INSERT INTO tasks(name, phrases, start, info) VALUES (?, ?, ?, ?)",
                           (t.name, json.dumps(list(t.phrases)), json.dumps([float(v) for v in t.start]),
                            json.dumps(_plain(t.info))))
        for k, step in enumerate(t.steps):
            conn.execute("INSERT INTO task_steps(task_id, position, primitive_id, frame, frame_choice, fingers_goal, "
                         "duration_s, stats, path) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                         (cur.lastrowid, k, step.primitive, step.frame.frame, json.dumps(step.frame.to_json_dict()),
                          float(step.fingers_goal), float(step.duration_s), json.dumps(_plain(step.stats)),
                          step.path))
    _write_meta(conn, "settings", _plain(content.settings))
    _write_meta(conn, "orientation_reference",
                None if content.orientation_reference is None else [float(v) for v in content.orientation_reference])
    _write_meta(conn, "next_primitive_id", int(content.next_primitive_id))
    _write_meta(conn, "last_run", _plain(content.last_run))
    _write_meta(conn, "updated_at", now)
    if content.last_run and learned:
        conn.execute("INSERT INTO learn_runs(at, settings, summary) VALUES (?, ?, ?)",
                     (now, json.dumps(_plain(content.settings)), json.dumps(_plain(content.last_run))))


def _has_step_paths(conn: sqlite3.Connection) -> bool:
    """Whether the task_steps table has its `path` column (version 4 on)."""
    return any(row[1] == "path" for row in conn.execute("PRAGMA table_info(task_steps)"))


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy scalars and arrays become Python numbers and lists."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_library(path: str | os.PathLike) -> LibraryContent:
    with Library.open(path) as lib:
        return lib.read()


def read_tasks(path: str | os.PathLike) -> dict[str, Task]:
    """The library's tasks by name (`Library.read_tasks`)."""
    with Library.open(path) as lib:
        return lib.read_tasks()


def write_library(path: str | os.PathLike, content: LibraryContent) -> None:
    """Create `path` with `content`, or replace the content of the wmra library already there (one transaction)."""
    path = Path(path)
    if path.exists():
        with Library.open(path) as lib:
            lib.replace(content)
    else:
        Library.create(path, content).close()


# ----------------------------------------------------------------------------------------------- export / import

def _safe_file_name(name: str) -> str:
    if not name or name.startswith(".") or any(ch in name for ch in "/\\\0") or name != name.strip():
        raise LibraryError(f"demonstration name {name!r} cannot be a file name")
    return name


def export_library(content: LibraryContent, directory: str | os.PathLike) -> Path:
    """Write a library as plain files: `library.json` (manifest: tasks with their steps, primitives with frames,
    segments, settings), `demonstrations/NAME.csv` + `.json` (the demonstration format, verbatim) and
    `primitives/ID.dmp.FORMAT` (each DMP as learning.dmp saves it). The directory must be new or empty."""
    root = Path(directory)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise LibraryError(f"{root}: exists and is not an empty directory; export writes only into a new one")
    (root / "demonstrations").mkdir(parents=True, exist_ok=True)
    (root / "primitives").mkdir(exist_ok=True)
    demos = []
    for d in content.demonstrations:
        stem = _safe_file_name(d.name)
        (root / "demonstrations" / f"{stem}.csv").write_text(d.csv_text, encoding="utf-8")   # as import reads
        (root / "demonstrations" / f"{stem}.json").write_text(d.metadata_text, encoding="utf-8")
        demos.append({"name": d.name, "task": d.task, "csv": f"demonstrations/{stem}.csv",
                      "json": f"demonstrations/{stem}.json", "sha256": d.sha256})
    prims = []
    for p in content.primitives.values():
        rel = f"primitives/{p.id}.dmp.{p.dmp_format}"
        (root / rel).write_bytes(p.dmp_data)
        prims.append({"id": p.id, "frame_choice": p.frame.to_json_dict(), "dmp_format": p.dmp_format, "dmp": rel,
                      "dmp_sha256": hashlib.sha256(p.dmp_data).hexdigest(), "stats": _plain(p.stats)})
    manifest = {
        "format": EXPORT_FORMAT, "schema_version": SCHEMA_VERSION, "exported_at": _now(),
        "settings": _plain(content.settings), "next_primitive_id": content.next_primitive_id,
        "orientation_reference": None if content.orientation_reference is None
        else [float(v) for v in content.orientation_reference],
        "last_run": _plain(content.last_run),
        "demonstrations": demos, "primitives": prims,
        "segments": [{"demonstration": s.demonstration, "start_row": s.start_row, "end_row": s.end_row,
                      "t_start": s.t_start, "t_end": s.t_end, "primitive": s.primitive_id} for s in content.segments],
        "tasks": [{"name": t.name, "phrases": list(t.phrases), "steps": [s.to_json_dict() for s in t.steps],
                   "start": [float(v) for v in t.start], "info": _plain(t.info)} for t in content.tasks.values()],
    }
    (root / EXPORT_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return root


def import_library(directory: str | os.PathLike) -> LibraryContent:
    """Read an exported library directory back (checksums verified); errors name the file and key."""
    root = Path(directory)
    mpath = root / EXPORT_MANIFEST
    try:
        manifest = read_json(mpath, error=LibraryError)
    except FileNotFoundError:
        raise LibraryError(f"{root}: not an exported wmra library (no {EXPORT_MANIFEST})") from None
    except OSError as e:
        raise LibraryError(f"{mpath}: cannot read: {e.strerror}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != EXPORT_FORMAT:
        raise LibraryError(f"{mpath}: key 'format' must be '{EXPORT_FORMAT}'")
    if manifest.get("schema_version") != SCHEMA_VERSION and manifest.get("schema_version") not in MIGRATED_VERSIONS:
        raise LibraryError(f"{mpath}: schema_version {manifest.get('schema_version')!r} "
                           f"{_version_advice(manifest.get('schema_version'))}")

    def read(rel: str, key: str, binary: bool = False):
        p = (root / rel).resolve()
        if root.resolve() not in p.parents:
            raise LibraryError(f"{mpath}: {key} path {rel!r} leaves the export directory")
        try:
            return p.read_bytes() if binary else read_text(p, error=LibraryError)
        except OSError as e:
            raise LibraryError(f"{p}: cannot read ({key}): {e.strerror}") from None

    try:
        demos = []
        for i, d in enumerate(manifest["demonstrations"]):
            _safe_file_name(d["name"])
            sd = StoredDemonstration(d["name"], d["task"], read(d["csv"], f"demonstrations[{i}].csv"),
                                     read(d["json"], f"demonstrations[{i}].json"))
            if sd.sha256 != d["sha256"]:
                raise LibraryError(f"{root / d['csv']}: content differs from the exported checksum")
            demos.append(sd)
        prims = {}
        for i, p in enumerate(manifest["primitives"]):
            data = read(p["dmp"], f"primitives[{i}].dmp", binary=True)
            if hashlib.sha256(data).hexdigest() != p["dmp_sha256"]:
                raise LibraryError(f"{root / p['dmp']}: content differs from the exported checksum")
            pid = int(p["id"])
            prims[pid] = Primitive(pid, FrameChoice.from_json_dict(p["frame_choice"]), str(p["dmp_format"]), data,
                                   dict(p.get("stats", {})))
        segments = [StoredSegment(s["demonstration"], int(s["start_row"]), int(s["end_row"]), float(s["t_start"]),
                                  float(s["t_end"]), int(s["primitive"])) for s in manifest["segments"]]
        tasks = {t["name"]: Task(t["name"], tuple(t["phrases"]),
                                 tuple(TaskStep.from_json_dict(step) for step in t["steps"]),
                                 np.asarray(t["start"], dtype=float), dict(t.get("info", {})))
                 for t in manifest["tasks"]}
        ref = manifest.get("orientation_reference")
        last_run = dict(manifest.get("last_run", {}))
        content = LibraryContent(demos, segments, prims, tasks,
                                 _migrated_settings(dict(manifest.get("settings", {})), last_run),
                                 None if ref is None else np.asarray(ref, dtype=float),
                                 int(manifest["next_primitive_id"]), last_run)
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, LibraryError):
            raise
        raise LibraryError(f"{mpath}: malformed manifest ({type(e).__name__}: {e})") from None
    content.check(str(mpath))
    return content


def find_task(content: LibraryContent, instruction: str) -> Task:
    """The task an instruction names (learning.phrases: its name or one of its phrases, else the one task whose name
    or a phrase appears in the instruction as whole words)."""
    if not normalise_phrase(instruction):
        raise LibraryError("empty task instruction")
    matches = matching_tasks(instruction, {t.name: t.phrases for t in content.tasks.values()})
    known = ", ".join(repr(t.name) for t in content.tasks.values()) or "none"
    if len(matches) > 1:
        raise LibraryError(f"task instruction {instruction!r} is ambiguous: it matches "
                           f"{', '.join(repr(name) for name in matches)}")
    if not matches:
        raise LibraryError(f"unknown task {instruction!r} (tasks in the library: {known})")
    return content.tasks[matches[0]]
