"""The `wmra` command: global conventions and the list of subcommands, nothing else.

Conventions every subcommand shares: `--help`, `--version`, exit 0 on success, non-zero with a one-line error on
stderr on failure (the traceback only with `--debug`), `--quiet` / `-v`, progress on stderr (the `wmra` logger),
JSON on stdout with `--json` where a command has a result to print, and `--config FILE`.
Each subcommand lives in its own module of `controller.commands` and keeps heavy imports inside its function, so
that `wmra --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from importlib.metadata import PackageNotFoundError, version

from controller.config import load_config
from controller.errors import WmraError

# Subcommands in the order --help lists them; a module that is not (yet) present is simply not offered.
COMMANDS = ("segment", "learn", "plan", "tasks", "library", "serve", "joystick", "record", "keypoints", "say", "demo",
            "config")

log = logging.getLogger("wmra")


def _version() -> str:
    try:
        return version("wmra")
    except PackageNotFoundError:
        return "unknown"


def _common_options() -> argparse.ArgumentParser:
    # SUPPRESS lets the same options appear before and after the subcommand without one clobbering the other.
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("common options")
    g.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS,
                   help="configuration file (else $WMRA_CONFIG, /etc/wmra/wmra.toml, built-in defaults)")
    g.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks on errors")
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress, only errors")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more detail on stderr")
    g.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help="print the result as JSON")
    return common


# Given here, not with set_defaults: that would also set the shared actions' defaults, and a subcommand's parser
# would then overwrite an option given before the subcommand (`wmra --config FILE serve`) with its default.
COMMON_DEFAULTS = {"config": None, "debug": False, "quiet": False, "verbose": 0, "json": False}


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    args = parser.parse_args(argv)
    for key, value in COMMON_DEFAULTS.items():
        if not hasattr(args, key):
            setattr(args, key, value)
    return args


def present_commands() -> tuple[str, ...]:
    """The subcommands this install offers: those of COMMANDS whose module is present, in COMMANDS' order."""
    present = []
    for name in COMMANDS:
        try:
            importlib.import_module(f"controller.commands.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"controller.commands.{name}":
                continue
            raise
        present.append(name)
    return tuple(present)


def build_parser() -> argparse.ArgumentParser:
    common = _common_options()
    parser = argparse.ArgumentParser(
        prog="wmra", parents=[common],
        description="Teach a wheelchair-mounted JACO arm daily-living tasks from a few demonstrations, "
                    "and replay them on command.")
    parser.add_argument("--version", action="version", version=f"wmra {_version()}")
    parser.set_defaults(func=None)
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for name in present_commands():
        importlib.import_module(f"controller.commands.{name}").register(sub, common)
    return parser


class _CurrentStderr(logging.StreamHandler):
    """Writes to sys.stderr as it is at each record, not as it was at set-up: whoever replaced it since (a test's
    capture, a daemon's redirection) has closed the old one, and a process forked later inherits this handler."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def _setup_logging(quiet: bool, verbose: int) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    handler = _CurrentStderr()
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("wmra")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(parser, argv)
    if args.func is None:
        parser.print_help(sys.stderr)
        return 2
    _setup_logging(args.quiet, args.verbose)
    try:
        config = load_config(args.config)
        code = args.func(args, config)
        return int(code or 0)
    except KeyboardInterrupt:
        print("wmra: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`wmra config show | head`): nothing left to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush does not fail again
        return 0
    except Exception as e:  # noqa: BLE001 - the one place that turns any failure into a one-line message
        if args.debug:
            raise
        kind = "" if isinstance(e, (WmraError, ValueError, OSError)) else f"{type(e).__name__}: "
        message = " ".join(str(e).split()) or type(e).__name__
        print(f"wmra: error: {kind}{message}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
