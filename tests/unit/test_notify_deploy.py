"""deploy/: the systemd unit (Type=notify with the loop-fed watchdog, restart, hardening), the udev rule, the
install script and the example configuration."""

import configparser
import shutil
import subprocess
from pathlib import Path

import pytest

from controller.config import load_config

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def unit():
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str
    parser.read(DEPLOY / "wmra.service")
    return parser


def test_unit_is_notify_with_watchdog_restart_and_hardening():
    u = unit()
    service = u["Service"]
    assert service["Type"] == "notify" and service["NotifyAccess"] == "main"
    assert service["ExecStart"].split()[1:3] == ["serve", "--config"]
    assert float(service["WatchdogSec"]) > 0 and service["Restart"] == "on-failure"
    for key, value in [("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
                       ("PrivateTmp", "yes"), ("IPAddressDeny", "any"), ("IPAddressAllow", "localhost"),
                       ("DevicePolicy", "closed")]:
        assert service[key] == value, key
    assert service["User"] == "wmra" and "CAP_SYS_NICE" in service["AmbientCapabilities"]
    assert u["Install"]["WantedBy"] == "multi-user.target"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_knows_every_directive(tmp_path):
    # systemd-analyze exits 0 even for unknown keys, so read what it says
    copy = tmp_path / "wmra.service"
    copy.write_text((DEPLOY / "wmra.service").read_text())
    out = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True, timeout=60)
    text = out.stdout + out.stderr
    assert "Unknown key" not in text and "Unknown section" not in text and "Invalid" not in text, text


def test_udev_rule_matches_the_kinova_vendor_and_tags_systemd():
    rule = [line for line in (DEPLOY / "99-kinova.rules").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    assert len(rule) == 1
    assert 'ATTRS{idVendor}=="22cd"' in rule[0] and 'GROUP="plugdev"' in rule[0] and 'TAG+="systemd"' in rule[0]


def test_install_script_is_valid_shell_and_installs_every_part():
    script = DEPLOY / "install.sh"
    assert subprocess.run(["sh", "-n", str(script)], timeout=30).returncode == 0
    text = script.read_text()
    assert "analytics disable" in text and "wmra.service" in text and "99-kinova.rules" in text


def test_example_configuration_is_valid_and_set_up_for_a_real_arm():
    config = load_config(DEPLOY / "wmra.toml")
    assert config["driver"]["name"] == "kinova"
    assert config["zenoh"]["listen"] == ["tcp/127.0.0.1:7447"] and config["zenoh"]["remote_access"] is False
    assert config["safety"]["ee_speed_max_m_s"] == 0.2 and config["safety"]["mouth_m"] == []
