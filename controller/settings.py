"""Typed settings: one frozen dataclass per configuration section, each field carrying what values it allows.

The fields are the schema of the configuration: their names are the TOML keys, their annotations the types and
their `rule` the allowed values (a range, a list of choices, a length, per-element bounds). `controller/defaults.toml`
holds the default values and is checked against these fields like any user's file. Every number must be finite.
Protective settings (timeouts, speeds, margins, boxes) are bounded on both sides, so that no value switches a
protection off: a watchdog that never fires, a margin of nan, a speed cap of inf are refused at load.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any

from drivers.jaco.limits import ACCEL_MAX_DEG_S2, SPEED_MAX_DEG_S
from learning.demonstrations import check_channels
from learning.segmentation.models import MODELS


class SettingError(ValueError):
    """A value a field does not allow; `key` is the dotted key, the message names the value and what is allowed."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class Rule:
    """What a field allows. Bounds apply to a number or to each element of a list of numbers."""

    ge: float | None = None          # value >= ge
    gt: float | None = None          # value > gt
    le: float | None = None          # value <= le
    lt: float | None = None          # value < lt
    element_le: tuple[float, ...] = ()   # per-element upper bounds of a list (joint i at most element_le[i])
    lengths: tuple[int, ...] = ()    # allowed lengths of a list (empty: any)
    choices: tuple[str, ...] = ()    # allowed strings (empty: any)
    non_empty: bool = False          # a string or list that must not be empty
    unit: str = ""

    def describe(self) -> str:
        """The allowed values in words, e.g. '0 < value <= 1000 ms'."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        low = f"{_g(self.gt)} < " if self.gt is not None else f"{_g(self.ge)} <= " if self.ge is not None else ""
        high = f" < {_g(self.lt)}" if self.lt is not None else f" <= {_g(self.le)}" if self.le is not None else ""
        text = f"{low}value{high}" if low or high else "any finite value"
        if self.element_le:
            text += " and at most [" + ", ".join(_g(x) for x in self.element_le) + "] element by element"
        return text + (f" {self.unit}" if self.unit else "")

    def check_number(self, value: float, where: str, key: str) -> None:
        ok = math.isfinite(value)
        ok = ok and (self.ge is None or value >= self.ge) and (self.gt is None or value > self.gt)
        ok = ok and (self.le is None or value <= self.le) and (self.lt is None or value < self.lt)
        if not ok:
            raise SettingError(key, f"{where} = {_g(value)} is not allowed: {self.describe()}")


def _g(x: float | None) -> str:
    return "" if x is None else format(x, "g")


def setting(**rule: Any) -> Any:
    """A field with the given Rule (see `Rule` for the keywords); it has no default: defaults.toml gives it."""
    return field(metadata={"rule": Rule(**rule)})


# --- sections ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DriverSettings:
    name: str = setting(non_empty=True)


@dataclass(frozen=True)
class ZenohSettings:
    listen: tuple[str, ...] = setting(non_empty=True)
    connect: tuple[str, ...] = setting(non_empty=True)
    arm: str = setting(non_empty=True)
    remote_access: bool = setting()
    tls_root_ca_certificate: str = setting()
    tls_listen_certificate: str = setting()
    tls_listen_private_key: str = setting()
    auth_dictionary_file: str = setting()
    auth_user: str = setting()
    auth_password_file: str = setting()


@dataclass(frozen=True)
class LearningSettings:
    rate_hz: float = setting(gt=0.0, le=1000.0, unit="Hz")
    chains: int = setting(ge=1, le=1000)
    iterations: int = setting(ge=1, le=1_000_000)
    seed: int = setting(ge=0, le=2**32 - 1)
    workers: int = setting(ge=0, le=1024)
    model: str = setting(choices=tuple(MODELS))
    channels: tuple[str, ...] = setting(non_empty=True)

    def check(self) -> None:
        try:
            check_channels(self.channels)
        except ValueError as e:
            raise SettingError("learning.channels", f"key 'learning.channels' = {list(self.channels)} is not "
                               f"allowed: {str(e).removeprefix('channels: ')}") from None


@dataclass(frozen=True)
class ControlSettings:
    rate_hz: float = setting(ge=10.0, le=1000.0, unit="Hz")
    joystick_timeout_ms: float = setting(ge=10.0, le=1000.0, unit="ms")
    stopped_speed_deg_s: float = setting(gt=0.0, le=5.0, unit="deg/s")
    publish_state: bool = setting()
    realtime_priority: int = setting(ge=0, le=99)
    transmit_realtime_priority: int = setting(ge=0, le=99)
    spin_max_ms: float = setting(ge=0.0, le=250.0, unit="ms")

    def check(self) -> None:
        # The spin takes a CPU the service's other threads need: at most a quarter of each period.
        quarter_ms = 250.0 / self.rate_hz
        if self.spin_max_ms > quarter_ms:
            raise SettingError("control.spin_max_ms", f"key 'control.spin_max_ms' = {self.spin_max_ms:g} is not allowed: "
                               f"at most a quarter of the period, {quarter_ms:g} ms at {self.rate_hz:g} Hz")


# A bound of this project's, not a hardware figure: the firmware states no jerk limit.
JOINT_JERK_MAX_DEG_S3 = 5000.0
BOX_LENGTHS = (6,)
BOX_RANGE = dict(ge=-3.0, le=3.0, unit="m")


@dataclass(frozen=True)
class SafetySettings:
    joint_speed_deg_s: tuple[float, ...] = setting(gt=0.0, element_le=tuple(SPEED_MAX_DEG_S), lengths=(6,),
                                                   unit="deg/s")
    joint_accel_deg_s2: tuple[float, ...] = setting(gt=0.0, element_le=tuple(ACCEL_MAX_DEG_S2), lengths=(6,),
                                                    unit="deg/s^2")
    joint_jerk_deg_s3: tuple[float, ...] = setting(gt=0.0, le=JOINT_JERK_MAX_DEG_S3, lengths=(6,), unit="deg/s^3")
    joint_margin_deg: float = setting(ge=0.5, le=30.0, unit="deg")
    ee_speed_max_m_s: float = setting(gt=0.0, le=0.25, unit="m/s")
    face_speed_max_m_s: float = setting(gt=0.0, le=0.25, unit="m/s")
    face_radius_m: float = setting(ge=0.05, le=1.0, unit="m")
    cartesian_accel_m_s2: float = setting(gt=0.0, le=1.0, unit="m/s^2")
    mouth_m: tuple[float, ...] = setting(ge=-3.0, le=3.0, lengths=(0, 3), unit="m")
    workspace: tuple[float, ...] = setting(lengths=BOX_LENGTHS, **BOX_RANGE)
    keep_out: tuple[tuple[float, ...], ...] = setting(lengths=BOX_LENGTHS, **BOX_RANGE)

    def check(self) -> None:
        if self.face_speed_max_m_s > self.ee_speed_max_m_s:
            raise SettingError("safety.face_speed_max_m_s",
                               f"key 'safety.face_speed_max_m_s' = {self.face_speed_max_m_s:g} is not allowed: at most "
                               f"ee_speed_max_m_s ({self.ee_speed_max_m_s:g} m/s)")
        boxes = [("workspace", "", self.workspace)] + [("keep_out", f"[{i}]", b) for i, b in enumerate(self.keep_out)]
        for key, index, box in boxes:
            for axis, (low, high) in enumerate(zip(box[:3], box[3:])):
                if not low < high:
                    raise SettingError(f"safety.{key}",
                                       f"key 'safety.{key}'{index} = {list(box)} is not allowed: its {'xyz'[axis]}min "
                                       f"({low:g}) must be below its {'xyz'[axis]}max ({high:g})")


@dataclass(frozen=True)
class TeleopSettings:
    damping: float = setting(gt=0.0, le=1.0)
    preempt_linear_m_s: float = setting(gt=0.0, le=0.05, unit="m/s")
    preempt_angular_rad_s: float = setting(gt=0.0, le=0.3, unit="rad/s")
    preempt_fingers_1_s: float = setting(gt=0.0, le=0.3, unit="1/s")
    recordings_dir: str = setting(non_empty=True)


@dataclass(frozen=True)
class ReplaySettings:
    library: str = setting(non_empty=True)
    plan_timeout_s: float = setting(gt=0.0, le=600.0, unit="s")
    keypoint_interval_s: float = setting(ge=0.01, le=5.0, unit="s")
    path_tolerance_m: float = setting(gt=0.0, le=0.05, unit="m")
    tracking_gain_1_s: float = setting(gt=0.0, le=20.0, unit="1/s")
    limit_fraction: float = setting(gt=0.0, le=1.0)
    planner_policy: str = setting(choices=("idle", "normal"))


@dataclass(frozen=True)
class TelemetrySettings:
    enabled: bool = setting()
    rrd: str = setting()                       # one fixed file ("": a new one per start in rrd_dir)
    rrd_dir: str = setting()                   # a new timestamped .rrd per service start ("": none)
    keep_rrd: int = setting(ge=1, le=100_000)  # of those, how many remain
    viewer: str = setting()


@dataclass(frozen=True)
class KinovaSettings:
    transport: str = setting(choices=("usb", "can", "emulator"))
    rate_hz: float = setting(ge=10.0, le=1000.0, unit="Hz")
    reply_timeout_s: float = setting(gt=0.0, le=1.0, unit="s")
    command_timeout_s: float = setting(gt=0.0, le=0.5, unit="s")
    finger_closed_units: float = setting(gt=0.0, le=100_000.0)
    usb_vendor_id: int = setting(ge=0, le=0xFFFF)
    usb_product_id: int = setting(ge=0, le=0xFFFF)
    can_interface: str = setting(non_empty=True)
    can_channel: str = setting(non_empty=True)
    can_host_to_arm_id: int = setting(ge=0, le=0x1FFFFFFF)
    can_arm_to_host_id: int = setting(ge=0, le=0x1FFFFFFF)
    can_extended_id: bool = setting()
    emulator_channel: str = setting(non_empty=True)

    def check(self) -> None:
        id_max = 0x1FFFFFFF if self.can_extended_id else 0x7FF
        for key in ("can_host_to_arm_id", "can_arm_to_host_id"):
            value = getattr(self, key)
            if value > id_max:
                raise SettingError(f"kinova.{key}", f"key 'kinova.{key}' = {value:#x} is not allowed: at most "
                                   f"{id_max:#x} with can_extended_id = {str(self.can_extended_id).lower()}")


@dataclass(frozen=True)
class SimSettings:
    clock: str = setting(choices=("realtime", "batch"))
    process: bool = setting()
    scene: str = setting(choices=("drinking", "pouring"))
    base_pose: tuple[float, ...] = setting(ge=-10.0, le=10.0, lengths=(0, 3, 7))
    start_q_rad: tuple[float, ...] = setting(ge=-4.0 * math.pi, le=4.0 * math.pi, lengths=(0, 6), unit="rad")
    command_timeout_s: float = setting(gt=0.0, le=0.5, unit="s")
    control_period_s: float = setting(ge=0.001, le=0.1, unit="s")
    physics_step_s: float = setting(ge=0.0001, le=0.1, unit="s")
    finger_close_time_s: float = setting(gt=0.0, le=10.0, unit="s")

    def check(self) -> None:
        steps = self.control_period_s / self.physics_step_s
        if self.physics_step_s > self.control_period_s or abs(steps - round(steps)) > 1e-6:
            raise SettingError("sim.physics_step_s", f"key 'sim.physics_step_s' = {self.physics_step_s:g} is not allowed: "
                               f"it must divide control_period_s ({self.control_period_s:g} s)")


@dataclass(frozen=True)
class Settings:
    """Every section of the configuration, typed and checked."""

    driver: DriverSettings
    zenoh: ZenohSettings
    learning: LearningSettings
    control: ControlSettings
    safety: SafetySettings
    teleop: TeleopSettings
    replay: ReplaySettings
    telemetry: TelemetrySettings
    kinova: KinovaSettings
    sim: SimSettings


SECTIONS: dict[str, type] = {f.name: typing.get_type_hints(Settings)[f.name] for f in dataclasses.fields(Settings)}


def section_fields(section: str) -> dict[str, tuple[Any, Rule]]:
    """A section's keys with their types and rules, in the order of the dataclass."""
    cls = SECTIONS[section]
    hints = typing.get_type_hints(cls)
    return {f.name: (hints[f.name], f.metadata["rule"]) for f in dataclasses.fields(cls)}


def _type_words(hint: Any) -> str:
    if hint is bool:
        return "a boolean"
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    args = typing.get_args(hint)
    return "a list of lists of numbers" if typing.get_origin(args[0]) is tuple else f"a list of {_type_words(args[0])}s"


def _value_words(value: Any) -> str:
    kinds = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
             dict: "a table"}
    return f"{kinds.get(type(value), type(value).__name__)} ({value!r})"


def _is_number(value: Any) -> bool:
    return type(value) in (int, float)


def check_value(section: str, key: str, hint: Any, rule: Rule, value: Any) -> Any:
    """The value converted to the field's type (lists to tuples, integers to floats where a number is asked),
    or SettingError naming the key, the value and what is allowed."""
    dotted = f"{section}.{key}"
    where = f"key '{dotted}'"
    wrong = SettingError(dotted, f"{where} must be {_type_words(hint)}, got {_value_words(value)}")
    if hint is bool:
        if type(value) is not bool:
            raise wrong
        return value
    if hint is int:
        if type(value) is not int:
            raise wrong
        rule.check_number(value, where, dotted)
        return value
    if hint is float:
        if not _is_number(value):
            raise wrong
        rule.check_number(float(value), where, dotted)
        return float(value)
    if hint is str:
        if type(value) is not str:
            raise wrong
        if rule.non_empty and not value.strip():
            raise SettingError(dotted, f"{where} must not be empty")
        if rule.choices and value not in rule.choices:
            raise SettingError(dotted, f"{where} = {value!r} is not allowed: {rule.describe()}")
        return value
    element = typing.get_args(hint)[0]
    if not isinstance(value, list):
        raise wrong
    if rule.non_empty and not value:
        raise SettingError(dotted, f"{where} must not be empty")
    if typing.get_origin(element) is tuple:  # a list of boxes: the length rule applies to each
        return tuple(_check_list(f"{where}[{i}]", dotted, typing.get_args(element)[0], rule, item, wrong)
                     for i, item in enumerate(value))
    return _check_list(where, dotted, element, rule, value, wrong)


def _check_list(where: str, dotted: str, element: Any, rule: Rule, value: Any, wrong: SettingError) -> tuple:
    if not isinstance(value, list):
        raise wrong
    if rule.lengths and len(value) not in rule.lengths:
        counts = " or ".join(str(n) for n in rule.lengths)
        raise SettingError(dotted, f"{where} must hold {counts} values, got {len(value)}")
    if element is str:
        if not all(type(v) is str for v in value):
            raise wrong
        return tuple(value)
    if not all(_is_number(v) for v in value):
        raise wrong
    for i, v in enumerate(value):
        rule.check_number(float(v), f"{where}[{i}]", dotted)
        if i < len(rule.element_le) and v > rule.element_le[i]:
            raise SettingError(dotted, f"{where}[{i}] = {float(v):g} is not allowed: {rule.describe()}")
    return tuple(float(v) for v in value)


def build_section(section: str, table: dict[str, Any]) -> Any:
    """The typed section from a complete table (every key present, no other), or SettingError for the first bad
    value."""
    fields = section_fields(section)
    missing = [k for k in fields if k not in table]
    if missing:
        raise SettingError(f"{section}.{missing[0]}", f"key '{section}.{missing[0]}' is missing")
    unknown = [k for k in table if k not in fields]
    if unknown:
        raise SettingError(f"{section}.{unknown[0]}", f"unknown key '{section}.{unknown[0]}' (known here: "
                           f"{', '.join(sorted(fields))}; a new key needs its field in controller/settings.py)")
    values = {k: check_value(section, k, hint, rule, table[k]) for k, (hint, rule) in fields.items()}
    built = SECTIONS[section](**values)
    check = getattr(built, "check", None)
    if check is not None:
        check()
    return built


def build_settings(data: dict[str, Any]) -> Settings:
    """Settings from the merged configuration tables (every section present, no other)."""
    unknown = [name for name in data if name not in SECTIONS]
    if unknown:
        raise SettingError(unknown[0], f"unknown key '{unknown[0]}' (known here: {', '.join(sorted(SECTIONS))})")
    return Settings(**{name: build_section(name, data.get(name, {})) for name in SECTIONS})
