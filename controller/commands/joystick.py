"""`wmra joystick`: teleoperate the arm from a terminal (Kinova-style translation, wrist and fingers modes)."""

from __future__ import annotations

import logging
import sys

from controller.commands.client_options import add_client_options
from controller.errors import WmraError

log = logging.getLogger("wmra.joystick")


def register(sub, common) -> None:
    p = sub.add_parser("joystick", parents=[common], help="teleoperate the arm from the terminal (or a gamepad)",
                       description=__doc__.splitlines()[0])
    add_client_options(p)
    p.add_argument("--speed", type=float, default=0.05, metavar="M_S", help="hand speed in m/s (default 0.05)")
    p.add_argument("--turn", type=float, default=0.3, metavar="RAD_S", help="wrist speed in rad/s (default 0.3)")
    p.add_argument("--no-gamepad", action="store_true", help="ignore /dev/input/js0")
    p.add_argument("--record-task", metavar="TASK", help="the task that key c records (start, then stop)")
    p.add_argument("--phrase", action="append", default=[], metavar="P",
                   help="a phrase that asks for the recorded task (repeatable)")
    p.set_defaults(func=run)


def run(args, config) -> int:
    from controller.api.keys import ArmKeys
    from controller.api.session import open_session, settings_from_config
    from controller.clients.joystick import Gamepad, JoystickClient, run_terminal

    if not sys.stdin.isatty():
        raise WmraError("wmra joystick needs a terminal (stdin is not a tty)")
    if not (0 < args.speed <= 0.2 and 0 < args.turn <= 1.0):
        raise ValueError("--speed must be in (0, 0.2] m/s and --turn in (0, 1] rad/s")
    keys = ArmKeys(args.arm or config.settings.zenoh.arm)
    settings = settings_from_config(config.settings.zenoh, "client", connect=[args.connect] if args.connect else None)
    session = open_session(settings)
    gamepad = None
    if not args.no_gamepad:
        gamepad = Gamepad()
        if not gamepad.open():
            gamepad = None
    client = JoystickClient(session, keys)
    log.info("wmra joystick: %s as %s%s", ", ".join(settings.connect), client.client_id,
             " (gamepad found)" if gamepad else "")
    try:
        return run_terminal(client, args.speed, args.turn, 0.5, gamepad, record_task=args.record_task,
                            record_phrases=tuple(args.phrase))
    finally:
        if gamepad is not None:
            gamepad.close()
        client.close()
        session.close()
