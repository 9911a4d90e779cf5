import re
import subprocess
import sys

import pytest

from controller.cli import COMMANDS, build_parser, main, present_commands


def run_wmra(*args, env=None):
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_help_lists_present_subcommands(capsys):
    result = run_wmra("--help")
    assert result.returncode == 0
    section = result.stdout.split("\ncommands:\n", 1)[1]
    listed = re.findall(r"^    ([a-z][\w-]*)(?:\s|$)", section, flags=re.MULTILINE)
    assert listed == list(present_commands()) and set(listed) <= set(COMMANDS) and listed
    # The parser takes exactly the listed ones of COMMANDS (one registered without help= would be missing above).
    parser = build_parser()
    for name in COMMANDS:
        with pytest.raises(SystemExit) as done:
            parser.parse_args([name, "--help"])
        assert done.value.code == (0 if name in listed else 2), name
    capsys.readouterr()


def test_version():
    result = run_wmra("--version")
    assert result.returncode == 0 and result.stdout.startswith("wmra ")


def test_no_command_is_an_error(capsys):
    assert main([]) == 2


def test_bad_config_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[nope]\n")
    result = run_wmra("demo", "--config", str(bad), "--out", str(tmp_path / "out"))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "unknown key 'nope'" in lines[0] and "bad.toml" in lines[0]
    assert not (tmp_path / "out").exists()


def test_config_before_or_after_the_subcommand_is_the_one_used(tmp_path, capsys):
    path = tmp_path / "site.toml"
    path.write_text("[control]\njoystick_timeout_ms = 150\n")
    for argv in (["--config", str(path), "config", "show"], ["config", "show", "--config", str(path)]):
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert f"# configuration: {path}" in out
        assert "control.joystick_timeout_ms" in out and f"= 150.0    # {path}" in out
        assert 'control.rate_hz                    = 100.0    # built-in defaults' in out


def test_config_show_json_names_every_key_and_its_source(capsys):
    import json

    from controller.config import load_defaults

    assert main(["config", "show", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)["settings"]
    expected = {f"{s}.{k}" for s, table in load_defaults().items() for k in table}
    assert set(shown) == expected
    assert shown["safety.joint_margin_deg"] == {"value": 5.0, "from": "built-in defaults"}


def test_config_check_refuses_an_unsafe_file_in_one_line(tmp_path):
    bad = tmp_path / "unsafe.toml"
    bad.write_text("[safety]\njoint_margin_deg = nan\n")
    result = run_wmra("config", "check", str(bad))
    assert result.returncode == 1 and result.stdout == ""
    assert result.stderr.strip() == (f"wmra: error: {bad}: key 'safety.joint_margin_deg' = nan is not allowed: "
                                     "0.5 <= value <= 30 deg")
    good = tmp_path / "good.toml"
    good.write_text("[safety]\njoint_margin_deg = 8\n")
    result = run_wmra("config", "check", str(good))
    assert result.returncode == 0 and result.stdout.startswith(f"{good}: ok (1 key set")


def test_the_log_follows_stderr_when_it_is_replaced(monkeypatch, capsys):
    import io
    import logging

    assert main(["config", "show"]) == 0           # sets up the `wmra` log handler on today's stderr
    capsys.readouterr()
    old = io.StringIO()
    monkeypatch.setattr("sys.stderr", old)
    old.close()                                    # what a finished capture or a closed redirection leaves
    new = io.StringIO()
    monkeypatch.setattr("sys.stderr", new)
    logging.getLogger("wmra.test").warning("to the current stderr")
    assert new.getvalue() == "to the current stderr\n"
