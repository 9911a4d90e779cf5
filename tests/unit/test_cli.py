import subprocess
import sys

from controller.cli import COMMANDS, build_parser, main


def run_wmra(*args, env=None):
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_help_lists_present_subcommands():
    result = run_wmra("--help")
    assert result.returncode == 0
    assert "commands" in result.stdout
    choices = build_parser()._subparsers._group_actions[0].choices
    for name in choices:
        assert name in COMMANDS
        assert name in result.stdout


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
