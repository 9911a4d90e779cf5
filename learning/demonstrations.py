"""The demonstration format: a CSV file of samples plus a JSON file of the same name with the task and objects.

CSV (header row, one row per sample, any sampling rate):
- required: `t` (s from the start), `x y z` (m, robot base frame), `qx qy qz qw` (end-effector orientation,
  scalar-last unit quaternion), `fingers` (0 open .. 1 closed, the three fingers together);
- optional: `finger1 finger2 finger3`, joint angles `q1..q6` (rad), joint torques `tau1..tau6` (N m), and `phase`
  (a teacher's label, kept for scoring, never read by learning).
JSON: `{"task": "drink water", "phrases": ["drink", ...], "objects": {"bottle": [x, y, z, qx, qy, qz, qw], ...}}`,
object poses at the start of the demonstration in the robot base frame; other keys are kept in `meta`.

Learning reads a demonstration through `segmentation_channels`, after `resample` to one rate, as the groups of
channels `[learning] channels` names (CHANNEL_GROUPS): by default position, orientation as a continuous rotation
vector relative to one reference orientation shared by all demonstrations (seed paper, "Motion segmentation": the
segmenter sees only the Cartesian trajectory), and fingers; also the hand's velocity, and its position relative to
an object of the demonstration ("relative:bottle", the object where it stood at the start).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from learning.tabular import read_numeric_csv
from learning.textfiles import read_json, read_text, write_atomic

POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")
REQUIRED_COLUMNS = ("t",) + POSE_COLUMNS + ("fingers",)
JOINT_COLUMNS = tuple(f"q{i}" for i in range(1, 7))      # joint angles (rad)
OPTIONAL_NUMERIC_COLUMNS = (("finger1", "finger2", "finger3") + JOINT_COLUMNS
                            + tuple(f"tau{i}" for i in range(1, 7)))
LABEL_COLUMN = "phase"
KNOWN_COLUMNS = REQUIRED_COLUMNS + OPTIONAL_NUMERIC_COLUMNS + (LABEL_COLUMN,)
CHANNEL_GROUPS = {"position": ("x", "y", "z"), "velocity": ("vx", "vy", "vz"), "orientation": ("rx", "ry", "rz"),
                  "fingers": ("fingers",), "torque": tuple(f"tau{i}" for i in range(1, 7))}
RELATIVE_PREFIX = "relative:"       # "relative:OBJECT": x y z of the hand minus the object's position (m)
DEFAULT_CHANNELS = ("position", "orientation", "fingers")

# A recorded quaternion is normalised when its norm is within this of 1; anything further is a wrong column.
QUATERNION_NORM_TOLERANCE = 0.01
# Finger values a little outside 0..1 come from sensor noise and are clipped; further out is an error.
FINGERS_TOLERANCE = 0.05


@dataclass(frozen=True)
class Demonstration:
    """One demonstration: samples on an increasing time grid plus the JSON metadata.

    `pose` is (N, 7) x y z qx qy qz qw, unit quaternions made sign-continuous (q and -q are one orientation; a
    flip between samples would look like a jump). `extra` holds the optional numeric columns present.
    """

    name: str
    t: np.ndarray
    pose: np.ndarray
    fingers: np.ndarray
    task: str
    phrases: tuple[str, ...] = ()
    objects: Mapping[str, np.ndarray] = field(default_factory=dict)
    extra: Mapping[str, np.ndarray] = field(default_factory=dict)
    phase: tuple[str, ...] | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)  # other JSON keys, kept as they were
    source: str = ""

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def metadata_json(self) -> dict[str, Any]:
        """The JSON side file's content."""
        data = dict(self.meta)
        data["task"] = self.task
        data["phrases"] = list(self.phrases)
        data["objects"] = {k: [float(v) for v in pose] for k, pose in self.objects.items()}
        return data


# ----------------------------------------------------------------------------------------------- validation

def _normalise_quaternions(q: np.ndarray, where: str, first_line: int = 2) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{where}: line {i + first_line}: quaternion qx qy qz qw has norm {norm[i]:.4f}, "
                         f"not 1 (tolerance {QUATERNION_NORM_TOLERANCE})")
    return q / norm[:, None]


def make_sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternions so that each has a non-negative dot product with the previous one (q and -q are the same
    orientation; Ude et al. 2014 need a continuous sign for log maps)."""
    q = np.array(q, dtype=float, copy=True)
    for i in range(1, q.shape[0]):
        if float(np.dot(q[i], q[i - 1])) < 0.0:
            q[i] = -q[i]
    return q


def validate_metadata(data: Any, where: str) -> tuple[str, tuple[str, ...], dict[str, np.ndarray], dict]:
    """Check a demonstration's JSON content; returns (task, phrases, objects, other keys)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: must be a JSON object with keys task, phrases, objects")
    task = data.get("task")
    if not isinstance(task, str) or not task.strip():
        raise ValueError(f"{where}: key 'task' must be a non-empty string")
    phrases = data.get("phrases", [])
    if not isinstance(phrases, list) or not all(isinstance(p, str) and p.strip() for p in phrases):
        raise ValueError(f"{where}: key 'phrases' must be a list of non-empty strings")
    objects = parse_objects(data.get("objects", {}), where, key="objects")
    other = {k: v for k, v in data.items() if k not in ("task", "phrases", "objects")}
    return task.strip(), tuple(p.strip() for p in phrases), objects, other


def parse_objects(value: Any, where: str, key: str = "objects") -> dict[str, np.ndarray]:
    """Object poses `{"name": [x, y, z, qx, qy, qz, qw]}` (the demonstration JSON's `objects`, and the planner's
    request); quaternions are normalised, names must not be empty or 'robot' (the robot's own frame)."""
    if not isinstance(value, dict):
        raise ValueError(f"{where}: key '{key}' must be an object mapping names to [x, y, z, qx, qy, qz, qw]")
    objects: dict[str, np.ndarray] = {}
    for name, pose in value.items():
        label = f"{where}: {key}.{name}"
        if not name.strip():
            raise ValueError(f"{where}: key '{key}' has an empty object name")
        if name == "robot":
            raise ValueError(f"{label}: 'robot' is the name of the robot's own frame; rename the object")
        if (not isinstance(pose, list) or len(pose) != 7
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pose)):
            raise ValueError(f"{label}: must be a list of 7 numbers [x, y, z, qx, qy, qz, qw]")
        arr = np.asarray(pose, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{label}: contains NaN or inf")
        norm = float(np.linalg.norm(arr[3:]))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise ValueError(f"{label}: quaternion has norm {norm:.4f}, not 1")
        arr[3:] /= norm
        objects[name] = arr
    return objects


def validate_samples(t: np.ndarray, pose: np.ndarray, fingers: np.ndarray, where: str,
                     first_line: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check and normalise samples; `first_line` is the file line of row 0 (2 after the header)."""
    if t.shape[0] < 2:
        raise ValueError(f"{where}: needs at least 2 samples, has {t.shape[0]}")
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(f"{where}: line {i + first_line}: column 't' must increase strictly "
                         f"({t[i - 1]!r} then {t[i]!r})")
    q = make_sign_continuous(_normalise_quaternions(pose[:, 3:7], where, first_line))
    f = np.asarray(fingers, dtype=float)
    bad = np.flatnonzero((f < -FINGERS_TOLERANCE) | (f > 1 + FINGERS_TOLERANCE))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{where}: line {i + first_line}: column 'fingers' is {f[i]!r}, outside 0 (open) .. "
                         f"1 (closed)")
    return t, np.column_stack([pose[:, :3], q]), np.clip(f, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------- reading

def metadata_path(csv_path: str | os.PathLike) -> Path:
    return Path(csv_path).with_suffix(".json")


def _read_header(path: Path, text: str) -> list[str]:
    try:
        header = next(csv.reader(io.StringIO(text, newline="")), None)
    except csv.Error as e:
        raise ValueError(f"{path}: line 1: not a CSV header: {e}") from None
    if not header:
        raise ValueError(f"{path}: empty file (needs a header row: {' '.join(REQUIRED_COLUMNS)})")
    return [h.strip() for h in header]


def read_demonstration(csv_path: str | os.PathLike) -> Demonstration:
    """Read and validate one demonstration (the CSV and its JSON side file). Errors name file, line, column."""
    path = Path(csv_path)
    meta_file = metadata_path(path)
    try:
        meta = read_json(meta_file)
    except FileNotFoundError:
        raise ValueError(f"{path}: its metadata file {meta_file.name} is missing (task, phrases, objects)") from None
    except OSError as e:
        raise ValueError(f"{meta_file}: cannot read: {e.strerror}") from None
    try:
        text = read_text(path, newline="")
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror}") from None
    return parse_demonstration(text, meta, path, meta_file, source=str(path))


def parse_demonstration(csv_text: str, meta: Any, csv_where: str | os.PathLike, meta_where: str | os.PathLike,
                        name: str | None = None, source: str = "") -> Demonstration:
    """A demonstration from its CSV text and its parsed JSON metadata; errors name `csv_where` or `meta_where`
    (with line and column). `name` defaults to the CSV's file stem."""
    path = Path(csv_where)
    task, phrases, objects, other = validate_metadata(meta, str(meta_where))
    header = _read_header(path, csv_text)
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: line 1: missing column(s) {', '.join(missing)} "
                         f"(required: {' '.join(REQUIRED_COLUMNS)})")
    unknown = [c for c in header if c not in KNOWN_COLUMNS]
    if unknown:
        raise ValueError(f"{path}: line 1: unknown column(s) {', '.join(unknown)} "
                         f"(known: {' '.join(KNOWN_COLUMNS)})")
    numeric = [c for c in header if c != LABEL_COLUMN]
    keep = (LABEL_COLUMN,) if LABEL_COLUMN in header else ()
    names, data, *kept = read_numeric_csv(path, columns=numeric, keep=keep, text=csv_text)
    col = {n: data[:, i] for i, n in enumerate(names)}
    pose = np.column_stack([col[c] for c in POSE_COLUMNS])
    t, pose, fingers = validate_samples(col["t"], pose, col["fingers"], str(path))
    extra = {c: col[c] for c in OPTIONAL_NUMERIC_COLUMNS if c in col}
    phase = tuple(str(v) for v in kept[0][LABEL_COLUMN]) if keep else None
    return Demonstration(name=name or path.stem, t=t, pose=pose, fingers=fingers, task=task, phrases=phrases,
                         objects=objects, extra=extra, phase=phase, meta=other, source=source)


def read_demonstration_dir(directory: str | os.PathLike) -> list[Demonstration]:
    """Every demonstration (`*.csv` with its `.json`) in a directory, sorted by file name."""
    root = Path(directory)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory of demonstrations")
    files = sorted(root.glob("*.csv"))
    if not files:
        raise ValueError(f"{root}: holds no demonstration (*.csv with a .json of the same name)")
    return [read_demonstration(f) for f in files]


# ----------------------------------------------------------------------------------------------- writing

def _format_cell(value: Any) -> str:
    if isinstance(value, str):
        return value
    return repr(float(value))


class DemonstrationWriter:
    """Incremental, crash-safe writer of one demonstration (the controller's recorder and the demo generator).

    The JSON side file is written (atomically) when the writer opens, so a crash leaves a readable demonstration.
    Rows are buffered in memory as whole lines and written with one `os.write` per flush, followed by `fsync`,
    at least every `flush_interval_s` of wall time and of demonstration time: a crash loses at most the last
    second, and never leaves half a line. `close` flushes the rest.
    """

    def __init__(self, csv_path: str | os.PathLike, meta: Mapping[str, Any],
                 columns: Sequence[str] = REQUIRED_COLUMNS, flush_interval_s: float = 1.0,
                 overwrite: bool = False) -> None:
        self.path = Path(csv_path)
        self.columns = tuple(columns)
        self.flush_interval_s = float(flush_interval_s)
        missing = [c for c in REQUIRED_COLUMNS if c not in self.columns]
        unknown = [c for c in self.columns if c not in KNOWN_COLUMNS]
        if missing or unknown or len(set(self.columns)) != len(self.columns):
            raise ValueError(f"{self.path}: columns must include {' '.join(REQUIRED_COLUMNS)}, each once, and only "
                             f"known ones (missing: {missing or 'none'}, unknown: {unknown or 'none'})")
        self.meta_path = metadata_path(self.path)
        validate_metadata(dict(meta), f"{self.meta_path} (metadata given to the writer)")
        if not overwrite:
            for p in (self.path, self.meta_path):
                if p.exists():
                    raise ValueError(f"{p}: exists; a demonstration is never overwritten (choose another name)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.meta_path, json.dumps(dict(meta), indent=2) + "\n")
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
        self._fd: int | None = os.open(self.path, flags, 0o644)
        self._pending: list[str] = [",".join(self.columns) + "\n"]
        self._index = {c: i for i, c in enumerate(self.columns)}
        self._last_t: float | None = None
        self._flushed_t: float | None = None
        self._flushed_wall = time.monotonic()
        self.n_rows = 0
        self.flush()

    def append(self, row: Mapping[str, Any] | Sequence[Any]) -> None:
        """Add one sample: a mapping column -> value, or values in the writer's column order."""
        if self._fd is None:
            raise ValueError(f"{self.path}: writer is closed")
        if isinstance(row, Mapping):
            missing = [c for c in self.columns if c not in row]
            if missing:
                raise ValueError(f"{self.path}: row {self.n_rows + 1}: missing {', '.join(missing)}")
            values = [row[c] for c in self.columns]
        else:
            values = list(row)
            if len(values) != len(self.columns):
                raise ValueError(f"{self.path}: row {self.n_rows + 1}: {len(values)} values for "
                                 f"{len(self.columns)} columns")
        for c, v in zip(self.columns, values):
            if c == LABEL_COLUMN:
                if not isinstance(v, str) or any(ch in v for ch in ',"\n\r'):
                    raise ValueError(f"{self.path}: row {self.n_rows + 1}: 'phase' must be text without commas, "
                                     f"quotes or newlines")
            elif isinstance(v, (str, bool)) or not math.isfinite(float(v)):
                raise ValueError(f"{self.path}: row {self.n_rows + 1}: column '{c}' must be a finite number, "
                                 f"got {v!r}")
        t = float(values[self._index["t"]])
        if self._last_t is not None and not t > self._last_t:
            raise ValueError(f"{self.path}: row {self.n_rows + 1}: t = {t!r} does not increase "
                             f"(previous {self._last_t!r})")
        q = np.array([float(values[self._index[c]]) for c in ("qx", "qy", "qz", "qw")])
        if abs(float(np.linalg.norm(q)) - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise ValueError(f"{self.path}: row {self.n_rows + 1}: quaternion has norm {np.linalg.norm(q):.4f}")
        self._last_t = t
        self._pending.append(",".join(_format_cell(v) for v in values) + "\n")
        self.n_rows += 1
        if self._flushed_t is None:
            self._flushed_t = t
        if (t - self._flushed_t >= self.flush_interval_s
                or time.monotonic() - self._flushed_wall >= self.flush_interval_s):
            self.flush()

    def flush(self) -> None:
        """Write the buffered whole lines with one system call and sync them to disk."""
        if self._fd is None or not self._pending:
            return
        data = "".join(self._pending).encode()
        self._pending.clear()
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        os.fsync(self._fd)
        self._flushed_t = self._last_t
        self._flushed_wall = time.monotonic()

    def close(self) -> None:
        if self._fd is None:
            return
        try:
            self.flush()
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "DemonstrationWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def demonstration_rows(demo: Demonstration) -> tuple[tuple[str, ...], list[list[Any]]]:
    """The columns and rows of a demonstration as its CSV holds them."""
    columns = list(REQUIRED_COLUMNS) + [c for c in OPTIONAL_NUMERIC_COLUMNS if c in demo.extra]
    if demo.phase is not None:
        columns.append(LABEL_COLUMN)
    rows = []
    for i in range(demo.n_samples):
        row: list[Any] = [demo.t[i], *demo.pose[i], demo.fingers[i]]
        row += [demo.extra[c][i] for c in columns[len(REQUIRED_COLUMNS):] if c in demo.extra]
        if demo.phase is not None:
            row.append(demo.phase[i])
        rows.append(row)
    return tuple(columns), rows


def write_demonstration(demo: Demonstration, csv_path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write a demonstration as CSV + JSON (through `DemonstrationWriter`, the one writer of the format)."""
    columns, rows = demonstration_rows(demo)
    with DemonstrationWriter(csv_path, demo.metadata_json(), columns=columns, flush_interval_s=math.inf,
                             overwrite=overwrite) as w:
        for row in rows:
            w.append(row)
    return Path(csv_path)


def demonstration_csv_text(demo: Demonstration) -> str:
    """The CSV text `write_demonstration` would write (for storing a demonstration inside a library)."""
    columns, rows = demonstration_rows(demo)
    out = io.StringIO()
    out.write(",".join(columns) + "\n")
    for row in rows:
        out.write(",".join(_format_cell(v) for v in row) + "\n")
    return out.getvalue()


# ----------------------------------------------------------------------------------------------- numerics

def sample_at(demo: Demonstration, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose (N, 7) and fingers (N,) at the given times (clamped to the demonstration's span): positions and
    fingers interpolated linearly, orientations by slerp, signs continuous from the demonstration's first."""
    times = np.clip(np.asarray(times, dtype=float), demo.t[0], demo.t[-1])
    pos = np.column_stack([np.interp(times, demo.t, demo.pose[:, k]) for k in range(3)])
    quat = Slerp(demo.t, Rotation.from_quat(demo.pose[:, 3:7]))(times).as_quat()
    quat = make_sign_continuous(_align_first(quat, demo.pose[0, 3:7]))
    return np.column_stack([pos, quat]), np.clip(np.interp(times, demo.t, demo.fingers), 0.0, 1.0)


def resample(demo: Demonstration, rate_hz: float) -> Demonstration:
    """The demonstration on a uniform grid t0, t0 + 1/rate, ... (up to the last sample): positions, fingers and
    the optional numeric columns interpolated linearly, orientations by slerp, labels by the preceding sample."""
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    t0 = float(demo.t[0])
    n = int(math.floor(demo.duration_s * rate_hz + 1e-9)) + 1
    grid = t0 + np.arange(n) / rate_hz
    pose, fingers = sample_at(demo, grid)
    phase = None
    if demo.phase is not None:
        idx = np.clip(np.searchsorted(demo.t, grid, side="right") - 1, 0, demo.n_samples - 1)
        phase = tuple(demo.phase[i] for i in idx)
    return replace(demo, t=grid, pose=pose, fingers=fingers,
                   extra={k: np.interp(grid, demo.t, v) for k, v in demo.extra.items()}, phase=phase)


def _align_first(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return -q if float(np.dot(q[0], ref)) < 0 else q


def orientation_reference(demos: Iterable[Demonstration]) -> np.ndarray:
    """One reference orientation for all demonstrations (the chordal mean of every sample, scalar-last)."""
    quats = np.concatenate([d.pose[:, 3:7] for d in demos])
    return Rotation.from_quat(quats).mean().as_quat()


def orientation_vector(quat: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Orientation as a continuous 3-vector: the rotation vector (axis * angle, rad) of reference^-1 * q.

    The rotation vector is unique for angles below pi; where a path crosses pi the equivalent vector
    r - 2 pi r / |r| is taken when it is closer to the previous sample, so the channel never jumps.
    """
    rel = (Rotation.from_quat(reference).inv() * Rotation.from_quat(quat)).as_rotvec()
    out = np.array(rel, copy=True)
    for i in range(1, out.shape[0]):
        r = rel[i]
        angle = float(np.linalg.norm(r))
        if angle > 1e-9:
            alt = r - 2.0 * math.pi * r / angle
            if np.linalg.norm(alt - out[i - 1]) < np.linalg.norm(r - out[i - 1]):
                r = alt
        out[i] = r
    return out


def check_channels(channels: Sequence[str]) -> tuple[str, ...]:
    """The channel groups, or ValueError naming the first one that is unknown, repeated or empty."""
    groups = tuple(channels)
    if not groups:
        raise ValueError("channels: at least one group is needed (" + ", ".join(CHANNEL_GROUPS) + ")")
    for g in groups:
        known = g in CHANNEL_GROUPS or (g.startswith(RELATIVE_PREFIX) and len(g) > len(RELATIVE_PREFIX))
        if not known:
            raise ValueError(f"channels: unknown group {g!r} (known: {', '.join(CHANNEL_GROUPS)}, "
                             f"{RELATIVE_PREFIX}OBJECT)")
        if groups.count(g) > 1:
            raise ValueError(f"channels: group {g!r} given twice")
    return groups


def channel_names(channels: Sequence[str] = DEFAULT_CHANNELS) -> tuple[str, ...]:
    """The names of the columns `segmentation_channels` gives, in order."""
    names: list[str] = []
    for g in check_channels(channels):
        if g in CHANNEL_GROUPS:
            names += CHANNEL_GROUPS[g]
        else:
            obj = g[len(RELATIVE_PREFIX):]
            names += [f"{axis}_{obj}" for axis in ("dx", "dy", "dz")]
    return tuple(names)


def segmentation_channels(demo: Demonstration, reference: np.ndarray,
                          channels: Sequence[str] = DEFAULT_CHANNELS) -> np.ndarray:
    """The (N, d) array the segmenter sees, the groups in the order given: x y z (m), vx vy vz (m/s, central
    differences in time), rx ry rz (rad, `orientation_vector`), fingers, tau1..tau6 (N m, the recorded joint
    torques), dx dy dz of the hand from an object (m)."""
    columns = []
    for g in check_channels(channels):
        if g == "position":
            columns.append(demo.pose[:, :3])
        elif g == "velocity":
            columns.append(np.gradient(demo.pose[:, :3], demo.t, axis=0) if demo.n_samples > 1
                           else np.zeros((demo.n_samples, 3)))
        elif g == "orientation":
            columns.append(orientation_vector(demo.pose[:, 3:7], reference))
        elif g == "fingers":
            columns.append(demo.fingers[:, None])
        elif g == "torque":
            missing = [c for c in CHANNEL_GROUPS["torque"] if c not in demo.extra]
            if missing:
                raise ValueError(f"{demo.name}: channel group 'torque' needs the columns tau1..tau6, which the "
                                 f"demonstration does not have ({missing[0]} is missing)")
            columns.append(np.column_stack([demo.extra[c] for c in CHANNEL_GROUPS["torque"]]))
        else:
            obj = g[len(RELATIVE_PREFIX):]
            if obj not in demo.objects:
                raise ValueError(f"{demo.name}: channel group {g!r} needs the object {obj!r}, which the "
                                 f"demonstration does not have (it has: {', '.join(demo.objects) or 'none'})")
            columns.append(demo.pose[:, :3] - np.asarray(demo.objects[obj], dtype=float)[:3])
    return np.column_stack(columns)


@dataclass(frozen=True)
class StillRule:
    """When a sample is still: the hand slower than `speed_m_s` and turning slower than `turn_rad_s`, and the
    fingers changing slower than `fingers_1_s` (finger fraction per second), all over the step to the sample."""

    speed_m_s: float = 0.01
    turn_rad_s: float = 0.05
    fingers_1_s: float = 0.02

    def to_dict(self) -> dict:
        return {"speed_m_s": self.speed_m_s, "turn_rad_s": self.turn_rad_s, "fingers_1_s": self.fingers_1_s}


def moving_samples(demo: Demonstration, rule: StillRule) -> np.ndarray:
    """(N,) bool: the samples that are not still under `rule` (the first sample as its successor). A
    demonstration still throughout keeps every sample."""
    n = demo.n_samples
    if n < 2:
        return np.ones(n, dtype=bool)
    dt = np.diff(demo.t)
    speed = np.linalg.norm(np.diff(demo.pose[:, :3], axis=0), axis=1) / dt
    q = demo.pose[:, 3:7]
    turn = 2.0 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0.0, 1.0)) / dt
    fingers = np.abs(np.diff(demo.fingers)) / dt
    step = (speed >= rule.speed_m_s) | (turn >= rule.turn_rad_s) | (fingers >= rule.fingers_1_s)
    moving = np.concatenate([step[:1], step])
    return moving if moving.any() else np.ones(n, dtype=bool)


def move_starts(moving: np.ndarray) -> np.ndarray:
    """Where each move begins among the moving samples alone: the indices, in `moving`'s kept order, of the moving
    samples that follow a still one (the first moving sample always begins a move)."""
    moving = np.asarray(moving, dtype=bool)
    begins = moving & ~np.concatenate([[False], moving[:-1]])
    return np.flatnonzero(begins[moving]).astype(np.int64)


def fill_still_labels(moving_labels: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """Labels for every sample from the labels of the moving ones: a still sample takes the label of the moving
    sample before it (those before the first moving sample take its label), so a pause belongs to the move it
    ends."""
    moving_labels = np.asarray(moving_labels, dtype=int)
    if moving_labels.shape[0] != int(moving.sum()):
        raise ValueError(f"{moving_labels.shape[0]} labels for {int(moving.sum())} moving samples")
    index = np.maximum(np.cumsum(moving) - 1, 0)
    return moving_labels[index]
