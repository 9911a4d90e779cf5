"""Payload schemas of the wmra zenoh API: the single definition used by the service, the clients and the tests.

Every payload is a UTF-8 JSON object with `"v": 1` (API_VERSION). Parsing is strict about what it reads and
lenient about what it does not: unknown extra fields are ignored, but a missing or mistyped field, another
version, a non-finite number or a value out of range raises MessageError naming the field. Units are SI: m/s,
rad/s, 1/s for the fingers (0 open .. 1 closed), poses `[x, y, z, qx, qy, qz, qw]` in the robot base frame with
scalar-last quaternions, times in unix seconds.

Numbers: `decode` refuses, anywhere in a payload (read fields or not), NaN, Infinity, a literal that overflows a
float (1e400) and an integer beyond +-2**53 (MAX_EXACT_INT, what a float holds exactly); each parser then checks
its fields against their documented ranges. Nothing is clamped: a value out of range refuses the whole message.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

API_VERSION = 1
MAX_PAYLOAD_BYTES = 65536

# Physically meaningful bounds for joystick input: anything beyond is a broken client, not a fast user. The
# safety filter applies the real (much lower) limits to what passes.
JOYSTICK_LINEAR_MAX_M_S = 1.0
JOYSTICK_ANGULAR_MAX_RAD_S = 2.0 * math.pi
JOYSTICK_FINGERS_MAX_1_S = 2.0
# A joystick message older than this (by its optional `t`) is stale; one further in the future means the sender's
# clock is wrong, which makes its staleness unknowable.
JOYSTICK_MAX_AGE_S = 0.2
JOYSTICK_MAX_FUTURE_S = 0.2
# How far a position may be from the arm's base and still be a pose (m); quaternions must be unit within this.
POSE_MAX_RADIUS_M = 10.0
QUATERNION_NORM_TOLERANCE = 1e-2
NAME_MAX_CHARS = 200
# Integers beyond this magnitude have no exact float: refused rather than rounded (or, past 1e308, overflowing).
MAX_EXACT_INT = 2 ** 53
# Most numbers a list field of `state` holds (fingers, cmd, sent); the JACO has 6 joints and 3 fingers.
STATE_LIST_MAX = 16

MODES = ("disconnected", "idle", "teaching", "recording", "replaying", "following", "stopping", "estopped", "fault")


class MessageError(ValueError):
    """A payload that must not be acted on; the message names the field and what was wrong."""


# --- decoding helpers ---------------------------------------------------------------------------------------

class _Unusable:
    """Stands in, while parsing, for a JSON number no field may hold; `decode` then refuses it by its path."""

    __slots__ = ("why",)

    def __init__(self, why: str) -> None:
        self.why = why


def decode(payload: bytes | bytearray | memoryview | str, what: str) -> dict[str, Any]:
    """The JSON object of a payload with `"v": 1`, or MessageError.

    Refuses NaN, Infinity, float literals that overflow (1e400) and integers beyond +-MAX_EXACT_INT wherever they
    are, naming where (`field 'linear'[0]`)."""
    if isinstance(payload, str):
        payload = payload.encode()
    data_bytes = bytes(payload)
    if len(data_bytes) > MAX_PAYLOAD_BYTES:
        raise MessageError(f"{what}: payload of {len(data_bytes)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    unusable: list[_Unusable] = []

    def refuse(why: str) -> _Unusable:
        marker = _Unusable(why)
        if not unusable:
            unusable.append(marker)  # the first one is named
        return marker

    def parse_int(text: str) -> int | _Unusable:
        digits = text.lstrip("-")
        # 17 digits or more is past 2**53 (16 digits): refused without converting (a 60 000-digit int is slow).
        if len(digits) > 16:
            return refuse(f"an integer of {len(digits)} digits, beyond +-2**53 (what a float holds exactly)")
        value = int(text)
        if abs(value) > MAX_EXACT_INT:
            return refuse(f"{value}, beyond +-2**53 (what a float holds exactly)")
        return value

    def parse_float(text: str) -> float | _Unusable:
        value = float(text)
        return value if math.isfinite(value) else refuse(f"non-finite ({text[:20]} overflows a float)")

    try:
        data = json.loads(data_bytes.decode("utf-8"), parse_int=parse_int, parse_float=parse_float,
                          parse_constant=lambda name: refuse(f"non-finite ({name})"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise MessageError(f"{what}: not a UTF-8 JSON object ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise MessageError(f"{what}: payload must be a JSON object, got {type(data).__name__}")
    if unusable:
        raise MessageError(f"{what}: field {_path_of(data, unusable[0])} is {unusable[0].why}")
    if "v" not in data:
        raise MessageError(f"{what}: missing field 'v' (the API version, {API_VERSION})")
    version = data["v"]
    if type(version) is not int or version != API_VERSION:
        raise MessageError(f"{what}: field 'v' is {version!r}; this service speaks version {API_VERSION}")
    return data


def _path_of(data: dict[str, Any], target: _Unusable) -> str:
    """Where `target` sits in `data`, as `'key'[0]['name']` (iterative: the nesting may be deep)."""
    stack: list[tuple[Any, str]] = [(v, f"'{k}'") for k, v in data.items()]
    while stack:
        value, path = stack.pop()
        if value is target:
            return path
        if isinstance(value, dict):
            stack.extend((v, f"{path}['{k}']") for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{path}[{i}]") for i, v in enumerate(value))
    return "?"


def _number(data: dict[str, Any], key: str, what: str, *, required: bool = True, default: float | None = None,
            low: float = -math.inf, high: float = math.inf) -> float | None:
    """A finite number within [low, high] (refused, not clamped, outside)."""
    if key not in data or (data[key] is None and not required):
        if required:
            raise MessageError(f"{what}: missing field '{key}'")
        return default
    value = data[key]
    if type(value) not in (int, float):
        raise MessageError(f"{what}: field '{key}' must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise MessageError(f"{what}: field '{key}' is not finite")
    if not low <= value <= high:
        raise MessageError(f"{what}: field '{key}' is {value:.6g}, out of range ({low:g} .. {high:g})")
    return value


def _integer(data: dict[str, Any], key: str, what: str, *, low: int = 0, required: bool = True) -> int | None:
    """An integer (not a bool, not 3.0) of at least `low`; decode has refused those beyond +-MAX_EXACT_INT."""
    value = data.get(key)
    if value is None and not required:
        return None
    if type(value) is not int:
        raise MessageError(f"{what}: field '{key}' must be an integer")
    if value < low:
        raise MessageError(f"{what}: field '{key}' is {value}, out of range (at least {low})")
    return value


def _vector(data: dict[str, Any], key: str, n: int, what: str, *, required: bool = True, limit: float = math.inf,
            unit: str = "") -> np.ndarray | None:
    if key not in data:
        if required:
            raise MessageError(f"{what}: missing field '{key}' (a list of {n} numbers)")
        return None
    return vector(data[key], n, f"{what}: field '{key}'", limit=limit, unit=unit)


def vector(value: Any, n: int, where: str, *, limit: float = math.inf, unit: str = "") -> np.ndarray:
    """A list of `n` finite numbers, each at most `limit` in magnitude, as a float array."""
    return _numbers(value, where, n=n, limit=limit, unit=unit)


def _numbers(value: Any, where: str, *, n: int | None = None, max_len: int = 0, limit: float = math.inf,
             unit: str = "") -> np.ndarray:
    """A list of finite numbers (exactly `n`, or at most `max_len`), each at most `limit` in magnitude."""
    if not isinstance(value, list) or (len(value) != n if n is not None else len(value) > max_len):
        raise MessageError(f"{where} must be a list of {n if n is not None else f'at most {max_len}'} numbers")
    for i, x in enumerate(value):
        if type(x) not in (int, float):
            raise MessageError(f"{where}[{i}] must be a number, got {type(x).__name__}")
    out = np.array(value, dtype=float)
    if not np.all(np.isfinite(out)):
        raise MessageError(f"{where} holds a non-finite number")
    if limit < math.inf and np.any(np.abs(out) > limit):
        i = int(np.flatnonzero(np.abs(out) > limit)[0])
        raise MessageError(f"{where}[{i}] is {out[i]:.6g}{unit}, out of range (at most {limit:g}{unit} in magnitude)")
    return out


def _string(data: dict[str, Any], key: str, what: str, *, required: bool = True) -> str | None:
    if key not in data or data[key] is None:
        if required:
            raise MessageError(f"{what}: missing field '{key}' (a string)")
        return None
    value = data[key]
    if not isinstance(value, str) or not value.strip():
        raise MessageError(f"{what}: field '{key}' must be a non-empty string")
    if len(value) > NAME_MAX_CHARS:
        raise MessageError(f"{what}: field '{key}' is longer than {NAME_MAX_CHARS} characters")
    return value


def encode(data: dict[str, Any]) -> bytes:
    """JSON bytes of a payload; `allow_nan=False` so a bug never puts NaN on the wire."""
    return json.dumps({"v": API_VERSION, **data}, allow_nan=False, separators=(",", ":")).encode()


def _floats(array: Any) -> list[float]:
    return [float(x) for x in np.asarray(array, dtype=float).ravel()]


# --- poses and objects --------------------------------------------------------------------------------------

def pose(value: Any, where: str) -> np.ndarray:
    """A pose `[x, y, z, qx, qy, qz, qw]`: finite, within POSE_MAX_RADIUS_M, unit quaternion (renormalised)."""
    p = vector(value, 7, where)
    # Component bounds first: the norms of components near 1e308 would overflow to inf.
    if np.any(np.abs(p[:3]) > POSE_MAX_RADIUS_M) or np.linalg.norm(p[:3]) > POSE_MAX_RADIUS_M:
        raise MessageError(f"{where}: position is more than {POSE_MAX_RADIUS_M} m from the arm's base")
    largest = float(np.max(np.abs(p[3:])))
    if largest > 1.0 + QUATERNION_NORM_TOLERANCE:
        raise MessageError(f"{where}: quaternion [qx, qy, qz, qw] has a component of magnitude {largest:.4g}, "
                           f"so its norm is not 1")
    norm = float(np.linalg.norm(p[3:]))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise MessageError(f"{where}: quaternion [qx, qy, qz, qw] has norm {norm:.4f}, not 1")
    p[3:] /= norm
    return p


def object_poses(value: Any, where: str) -> dict[str, np.ndarray]:
    """The demonstration JSON's `objects` shape: {name: pose}."""
    if not isinstance(value, dict):
        raise MessageError(f"{where} must be an object of name: [x, y, z, qx, qy, qz, qw]")
    out: dict[str, np.ndarray] = {}
    for name, p in value.items():
        if not name or len(name) > NAME_MAX_CHARS:
            raise MessageError(f"{where}: object name {name[:40]!r} is empty or too long")
        out[name] = pose(p, f"{where}['{name}']")
    return out


@dataclass(frozen=True)
class ObjectsMessage:
    """`wmra/<arm>/objects`: poses from a perception client, merged into what the service knows (latest wins)."""

    objects: dict[str, np.ndarray]

    def encode(self) -> bytes:
        return encode({"objects": {k: _floats(v) for k, v in self.objects.items()}})


def parse_objects(payload: bytes) -> ObjectsMessage:
    """Each pose as `pose` checks it: position within POSE_MAX_RADIUS_M of the base, unit quaternion."""
    data = decode(payload, "objects")
    if "objects" not in data:
        raise MessageError("objects: missing field 'objects'")
    return ObjectsMessage(object_poses(data["objects"], "objects: field 'objects'"))


# --- joystick -----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JoystickCommand:
    """`wmra/<arm>/cmd/joystick`: a Cartesian velocity in the robot base frame, refreshed at 10 Hz or faster.

    `angular` is the end effector's angular velocity (base-frame axes) about its own origin. `fingers` > 0 closes.
    `t` is the sender's unix time (optional); `client` the id of the sender's liveliness token (optional, see
    keys.ArmKeys.client_token): with it, losing that token stops the arm at once instead of after the timeout.
    """

    linear_m_s: np.ndarray
    angular_rad_s: np.ndarray
    fingers_1_s: float = 0.0
    t: float | None = None
    client: str | None = None

    def encode(self) -> bytes:
        data: dict[str, Any] = {"linear": _floats(self.linear_m_s), "angular": _floats(self.angular_rad_s),
                                "fingers": float(self.fingers_1_s)}
        if self.t is not None:
            data["t"] = float(self.t)
        if self.client is not None:
            data["client"] = self.client
        return encode(data)

    def magnitude(self) -> tuple[float, float, float]:
        return (float(np.linalg.norm(self.linear_m_s)), float(np.linalg.norm(self.angular_rad_s)),
                abs(self.fingers_1_s))


def parse_joystick(payload: bytes, now_s: float, max_age_s: float = JOYSTICK_MAX_AGE_S) -> JoystickCommand:
    """Ranges: |linear| <= JOYSTICK_LINEAR_MAX_M_S, |angular| <= JOYSTICK_ANGULAR_MAX_RAD_S (each component and
    the norm), |fingers| <= JOYSTICK_FINGERS_MAX_1_S, `t` within [now - max_age_s, now + JOYSTICK_MAX_FUTURE_S]."""
    what = "cmd/joystick"
    data = decode(payload, what)
    # Each component within the norm's bound first, so that the norm below never overflows.
    linear = _vector(data, "linear", 3, what, required=False, limit=JOYSTICK_LINEAR_MAX_M_S, unit=" m/s")
    angular = _vector(data, "angular", 3, what, required=False, limit=JOYSTICK_ANGULAR_MAX_RAD_S, unit=" rad/s")
    if linear is None and angular is None and "fingers" not in data:
        raise MessageError(f"{what}: needs at least one of 'linear', 'angular', 'fingers'")
    linear = np.zeros(3) if linear is None else linear
    angular = np.zeros(3) if angular is None else angular
    fingers = _number(data, "fingers", what, required=False, default=0.0)
    if np.linalg.norm(linear) > JOYSTICK_LINEAR_MAX_M_S:
        raise MessageError(f"{what}: 'linear' speed {np.linalg.norm(linear):.3g} m/s is out of range "
                           f"(at most {JOYSTICK_LINEAR_MAX_M_S} m/s)")
    if np.linalg.norm(angular) > JOYSTICK_ANGULAR_MAX_RAD_S:
        raise MessageError(f"{what}: 'angular' speed {np.linalg.norm(angular):.3g} rad/s is out of range "
                           f"(at most {JOYSTICK_ANGULAR_MAX_RAD_S:.3g} rad/s)")
    if abs(fingers) > JOYSTICK_FINGERS_MAX_1_S:
        raise MessageError(f"{what}: 'fingers' {fingers:.3g} 1/s is out of range (at most "
                           f"{JOYSTICK_FINGERS_MAX_1_S} 1/s)")
    t = _number(data, "t", what, required=False)
    if t is not None:
        if now_s - t > max_age_s:
            raise MessageError(f"{what}: stale: sent {now_s - t:.3f} s ago (at most {max_age_s} s)")
        if t - now_s > JOYSTICK_MAX_FUTURE_S:
            raise MessageError(f"{what}: field 't' is {t - now_s:.3f} s in the future (sender's clock is wrong)")
    client = data.get("client")
    if client is not None and (not isinstance(client, str) or not client or len(client) > NAME_MAX_CHARS):
        raise MessageError(f"{what}: field 'client' must be a non-empty string")
    return JoystickCommand(linear, angular, float(fingers), t, client)


# --- state and events (published by the service) ------------------------------------------------------------

@dataclass(frozen=True)
class StateMessage:
    """`wmra/<arm>/state`, published every control period.

    `cmd` is the joint velocity the active source asked for, `sent` what the safety filter let through (both
    rad/s), `limits` the names of the filter rules that changed it this period.
    """

    t: float
    seq: int
    mode: str
    q: list[float]
    dq: list[float]
    pose: list[float]
    fingers: list[float]
    task: str | None = None
    primitive: int | None = None
    run: str | None = None
    recording: str | None = None
    faults: list[str] = field(default_factory=list)
    cmd: list[float] = field(default_factory=list)
    sent: list[float] = field(default_factory=list)
    limits: list[str] = field(default_factory=list)
    loop: dict[str, Any] | None = None  # once a second: the loop's timing statistics (else absent)
    tau: list[float] | None = None      # measured joint torques (N m), where the arm reports them (else absent)

    def encode(self) -> bytes:
        data = {"t": self.t, "seq": self.seq, "mode": self.mode, "q": self.q, "dq": self.dq, "pose": self.pose,
                "fingers": self.fingers, "task": self.task, "primitive": self.primitive, "run": self.run,
                "recording": self.recording, "faults": self.faults, "cmd": self.cmd, "sent": self.sent,
                "limits": self.limits}
        if self.tau is not None:
            data["tau"] = self.tau
        if self.loop is not None:
            data["loop"] = self.loop
        return encode(data)


def parse_state(payload: bytes) -> StateMessage:
    """Ranges: `t` >= 0 (unix s), `seq` an integer >= 0, `primitive` an integer >= 0 or null; q, dq (6), pose (7)
    and fingers, cmd, sent (at most STATE_LIST_MAX each) finite numbers."""
    what = "state"
    data = decode(payload, what)
    mode = _string(data, "mode", what)
    if mode not in MODES:
        raise MessageError(f"{what}: unknown mode {mode!r}")

    def numbers(key: str) -> list[float]:
        return _floats(_numbers(data.get(key, []), f"{what}: field '{key}'", max_len=STATE_LIST_MAX))

    return StateMessage(
        t=_number(data, "t", what, low=0.0), seq=_integer(data, "seq", what), mode=mode,
        q=_floats(_vector(data, "q", 6, what)), dq=_floats(_vector(data, "dq", 6, what)),
        pose=_floats(_vector(data, "pose", 7, what)), fingers=numbers("fingers"),
        task=data.get("task"), primitive=_integer(data, "primitive", what, required=False), run=data.get("run"),
        recording=data.get("recording"), faults=list(data.get("faults", [])),
        cmd=numbers("cmd"), sent=numbers("sent"),
        limits=list(data.get("limits", [])), loop=data.get("loop") if isinstance(data.get("loop"), dict) else None,
        tau=_floats(_vector(data, "tau", 6, what)) if data.get("tau") is not None else None)


def event(kind: str, t: float, **fields: Any) -> bytes:
    """`wmra/<arm>/events`: `{"v": 1, "t": unix_s, "event": kind, ...}`. Kinds: `mode` (mode, previous, reason),
    `task_planning` (run, task), `task_started` (run, task, duration_s), `task_finished` (run, task,
    max_path_error_m, waited_s), `task_failed` (run, task, error), `recording_started` (path, task) /
    `recording_stopped` (path, rows, reason), `stop`, `estop`, `watchdog` (reason), `fault` (faults)."""
    return encode({"t": t, "event": kind, **fields})


# --- queryables ---------------------------------------------------------------------------------------------

def reply_ok(**fields: Any) -> bytes:
    return encode({"ok": True, **fields})


def reply_error(error: str, **fields: Any) -> bytes:
    return encode({"ok": False, "error": error, **fields})


def parse_reply(payload: bytes, what: str = "reply") -> dict[str, Any]:
    """The reply's object with a boolean `ok`; its other numbers only as `decode` checks them (finite, exact)."""
    data = decode(payload, what)
    if type(data.get("ok")) is not bool:
        raise MessageError(f"{what}: missing boolean field 'ok'")
    return data


@dataclass(frozen=True)
class TaskRequest:
    """`srv/task`: an instruction (a task name or one of its phrases); objects are optional (latest known)."""

    instruction: str
    objects: dict[str, np.ndarray] = field(default_factory=dict)

    def encode(self) -> bytes:
        data: dict[str, Any] = {"instruction": self.instruction}
        if self.objects:
            data["objects"] = {k: _floats(v) for k, v in self.objects.items()}
        return encode(data)


def parse_task_request(payload: bytes) -> TaskRequest:
    """`instruction` a non-empty string; `objects` (optional) poses as `pose` checks them."""
    what = "srv/task"
    data = decode(payload, what)
    instruction = _string(data, "instruction", what)
    objects = object_poses(data["objects"], f"{what}: field 'objects'") if data.get("objects") is not None else {}
    return TaskRequest(instruction.strip(), objects)


RECORD_ACTIONS = ("start", "stop")
# A recording's name is its file name in the recordings folder: no path, no leading dot or dash.
RECORDING_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


@dataclass(frozen=True)
class RecordRequest:
    """`srv/record`: start a recording of a task (optionally with its phrases, object poses and the recording's
    file name, without .csv), or stop it."""

    action: str
    task: str | None = None
    phrases: tuple[str, ...] = ()
    objects: dict[str, np.ndarray] = field(default_factory=dict)
    name: str | None = None

    def encode(self) -> bytes:
        data: dict[str, Any] = {"action": self.action}
        if self.task is not None:
            data["task"] = self.task
        if self.name is not None:
            data["name"] = self.name
        if self.phrases:
            data["phrases"] = list(self.phrases)
        if self.objects:
            data["objects"] = {k: _floats(v) for k, v in self.objects.items()}
        return encode(data)


def parse_record_request(payload: bytes) -> RecordRequest:
    """`action` start or stop; for start, `task` a non-empty string, `phrases` strings, `objects` checked poses,
    `name` (optional) a file name (RECORDING_NAME)."""
    what = "srv/record"
    data = decode(payload, what)
    action = _string(data, "action", what)
    if action not in RECORD_ACTIONS:
        raise MessageError(f"{what}: field 'action' must be one of {', '.join(RECORD_ACTIONS)}, got {action!r}")
    if action == "stop":
        return RecordRequest("stop")
    task = _string(data, "task", what)
    phrases = data.get("phrases", [])
    if not isinstance(phrases, list) or not all(isinstance(p, str) and p.strip() for p in phrases):
        raise MessageError(f"{what}: field 'phrases' must be a list of non-empty strings")
    objects = object_poses(data["objects"], f"{what}: field 'objects'") if data.get("objects") is not None else {}
    name = data.get("name")
    if name is not None and not (isinstance(name, str) and RECORDING_NAME.fullmatch(name)):
        raise MessageError(f"{what}: field 'name' must be a file name of letters, digits, '_', '.' and '-' (at most "
                           f"100, no path), got {name!r}")
    return RecordRequest("start", task.strip(), tuple(p.strip() for p in phrases), objects, name)


def parse_empty_request(payload: bytes | None, what: str) -> dict[str, Any]:
    """Requests without parameters (`resume`, `tasks`, `status`): no payload, or a `{"v": 1}` object."""
    if payload is None or len(bytes(payload)) == 0:
        return {"v": API_VERSION}
    return decode(payload, what)
