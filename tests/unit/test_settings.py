"""The typed settings: every protective key refuses the values that would switch its protection off."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from controller.config import load_config, load_defaults, parse_config_text
from controller.errors import ConfigError
from controller.settings import SECTIONS, build_settings, section_fields

ROOT = Path(__file__).resolve().parents[2]
NAN, INF = float("nan"), float("inf")
HUGE = 1e300

# The protective keys, each with the values that must be refused: a watchdog that never fires, a margin or a cap
# that is not finite, a bound of zero or below, a speed above the hardware's, a box turned inside out.
SCALAR = {
    "control.joystick_timeout_ms": [NAN, INF, -INF, 0.0, -1.0, 5000.0],
    "control.stopped_speed_deg_s": [NAN, INF, -INF, 0.0, -0.5, 90.0],
    "control.rate_hz": [NAN, INF, 0.0, -100.0, HUGE],
    "safety.joint_margin_deg": [NAN, INF, -INF, 0.0, -5.0, 180.0],
    "safety.ee_speed_max_m_s": [NAN, INF, -INF, 0.0, -0.2, 1.0],
    "safety.face_speed_max_m_s": [NAN, INF, 0.0, -0.05, 0.5],
    "safety.face_radius_m": [NAN, INF, 0.0, -0.2, 10.0],
    "safety.cartesian_accel_m_s2": [NAN, INF, 0.0, -1.0, 100.0],
    "replay.limit_fraction": [NAN, INF, 0.0, -0.5, 1.01],
    "replay.tracking_gain_1_s": [NAN, INF, 0.0, -4.0, 1000.0],
    "replay.plan_timeout_s": [NAN, INF, 0.0, -1.0, HUGE],
    "sim.command_timeout_s": [NAN, INF, 0.0, -0.1, 60.0],
    "kinova.command_timeout_s": [NAN, INF, 0.0, -0.1, 60.0],
    "kinova.reply_timeout_s": [NAN, INF, 0.0, -0.1, 60.0],
}
PER_JOINT = {
    # (key, a value above the hardware's for joint 1, and for joint 4)
    "safety.joint_speed_deg_s": (37.0, 49.0),
    "safety.joint_accel_deg_s2": (201.0, 201.0),
    "safety.joint_jerk_deg_s3": (HUGE, HUGE),
}
BOXES = {
    "safety.workspace": [-0.9, -0.9, 0.02, 0.9, 0.9, 1.2],
    "safety.keep_out": [0.1, 0.1, 0.1, 0.3, 0.3, 0.3],
}


def toml_value(x: float) -> str:
    return "nan" if x != x else "inf" if x == INF else "-inf" if x == -INF else repr(x)


def text_for(dotted: str, value: str) -> str:
    section, key = dotted.split(".")
    return f"[{section}]\n{key} = {value}\n"


def refused(text: str, dotted: str) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config_text(text, "site.toml")
    message = str(info.value)
    assert message.startswith("site.toml: ") and f"'{dotted}'" in message, message
    return message


@pytest.mark.parametrize("dotted,value", [(k, v) for k, values in SCALAR.items() for v in values])
def test_a_protective_number_refuses_each_unsafe_value(dotted, value):
    message = refused(text_for(dotted, toml_value(value)), dotted)
    assert "not allowed" in message and "value" in message  # the value and the allowed range are named


@pytest.mark.parametrize("dotted", PER_JOINT)
@pytest.mark.parametrize("joint", range(6))
@pytest.mark.parametrize("bad", [NAN, INF, -INF, 0.0, -1.0, "over"])
def test_each_joint_of_a_profile_refuses_each_unsafe_value(dotted, joint, bad):
    default = list(load_defaults()[dotted.split(".")[0]][dotted.split(".")[1]])
    over_first, over_wrist = PER_JOINT[dotted]
    default[joint] = (over_first if joint < 3 else over_wrist) if bad == "over" else bad
    message = refused(text_for(dotted, "[" + ", ".join(toml_value(x) for x in default) + "]"), dotted)
    assert f"[{joint}]" in message


@pytest.mark.parametrize("dotted", ["safety.joint_speed_deg_s", "safety.joint_accel_deg_s2"])
def test_a_profile_at_the_hardware_maximum_is_accepted(dotted):
    top = "[36.0, 36.0, 36.0, 48.0, 48.0, 48.0]" if "speed" in dotted else "[200.0, 200.0, 200.0, 200.0, 200.0, 200.0]"
    parse_config_text(text_for(dotted, top))


@pytest.mark.parametrize("dotted", BOXES)
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "swap", "short"])
def test_a_box_is_finite_with_min_below_max(dotted, bad):
    box = list(BOXES[dotted])
    if bad == "swap":
        box[1], box[4] = box[4], box[1]
    elif bad == "short":
        box = box[:5]
    else:
        box[2] = float(bad)
    values = "[" + ", ".join(toml_value(x) for x in box) + "]"
    refused(text_for(dotted, f"[{values}]" if dotted.endswith("keep_out") else values), dotted)


def test_face_speed_may_not_exceed_the_hand_speed():
    message = refused("[safety]\nee_speed_max_m_s = 0.1\nface_speed_max_m_s = 0.15\n", "safety.face_speed_max_m_s")
    assert "ee_speed_max_m_s" in message


def test_an_override_is_checked_and_leaves_the_config_unchanged_when_refused():
    config = parse_config_text("")
    with pytest.raises(ConfigError, match=r"command line: key 'control.joystick_timeout_ms' = inf is not allowed"):
        config.override("control.joystick_timeout_ms", INF)
    assert config["control"]["joystick_timeout_ms"] == 200.0
    assert config.settings.control.joystick_timeout_ms == 200.0
    config.override("control.joystick_timeout_ms", 300)
    assert config.settings.control.joystick_timeout_ms == 300.0 and config.origin("control.joystick_timeout_ms") == \
        "command line"


def test_a_file_names_itself_in_the_error_and_origins_record_each_value(tmp_path):
    path = tmp_path / "wmra.toml"
    path.write_text("[control]\nstopped_speed_deg_s = nan\n")
    with pytest.raises(ConfigError, match=rf"^{path}: key 'control.stopped_speed_deg_s' = nan is not allowed: "
                                          r"0 < value <= 5 deg/s$"):
        load_config(path)
    path.write_text("[control]\nstopped_speed_deg_s = 1\n")
    config = load_config(path)
    assert config.origin("control.stopped_speed_deg_s") == str(path)
    assert config.origin("control.rate_hz") == "built-in defaults"


def test_a_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "latin.toml"
    path.write_bytes(b"[driver]\nname = \"caf\xe9\"\n")
    with pytest.raises(ConfigError, match=rf"^{path}: not UTF-8"):
        load_config(path)


def test_the_defaults_are_exactly_the_schema():
    defaults = load_defaults()
    assert set(defaults) == set(SECTIONS)
    for section in SECTIONS:
        assert list(defaults[section]) == list(section_fields(section)), section
    build_settings(defaults)  # and every default is allowed


def test_the_installed_example_holds_every_key_with_the_defaults_but_its_deployment_paths():
    example = tomllib.loads((ROOT / "deploy" / "wmra.toml").read_text())
    defaults = load_defaults()
    deployment = {"driver.name", "teleop.recordings_dir", "replay.library", "telemetry.rrd_dir"}
    for section, table in defaults.items():
        assert set(example.get(section, {})) == set(table), f"deploy/wmra.toml [{section}]"
        for key, value in table.items():
            if f"{section}.{key}" not in deployment:
                assert example[section][key] == value, f"deploy/wmra.toml {section}.{key}"


def test_the_learning_channels_are_checked_by_name():
    assert parse_config_text('[learning]\nchannels = ["velocity", "relative:bottle"]\n').settings.learning.channels \
        == ("velocity", "relative:bottle")
    message = refused('[learning]\nchannels = ["position", "speed"]\n', "learning.channels")
    assert "unknown group 'speed'" in message
    refused("[learning]\nchannels = []\n", "learning.channels")
