"""`wmra record start [NAME] --task TASK` / `wmra record stop`: record a demonstration on the service."""

from __future__ import annotations

import json
import logging

from controller.commands.client_options import add_client_options
from controller.errors import WmraError

log = logging.getLogger("wmra.record")


def register(sub, common) -> None:
    p = sub.add_parser("record", parents=[common], help="start or stop recording a demonstration on the service",
                       description=__doc__.splitlines()[0] + " The recording goes to the service's [teleop] "
                       "recordings_dir in the demonstration format, with the objects where the service sees them "
                       "at the start; the name defaults to the task and the time.")
    p.add_argument("action", choices=("start", "stop"))
    p.add_argument("name", nargs="?", help="start: the recording's file name, without .csv (default: the task and "
                                           "the time)")
    p.add_argument("--task", help="start: the task demonstrated (required)")
    p.add_argument("--phrase", action="append", default=[], metavar="P",
                   help="start: a phrase that asks for the task (repeatable)")
    add_client_options(p)
    p.set_defaults(func=run)


def run(args, config) -> int:
    from controller.api.client import ArmClient

    if args.action == "start" and not (args.task and args.task.strip()):
        raise ValueError("wmra record start: --task TASK is required (the task this demonstration shows)")
    if args.action == "stop" and (args.name or args.task or args.phrase):
        raise ValueError("wmra record stop takes no name, --task or --phrase")
    with ArmClient.connect(args.connect, args.arm, config) as arm:
        try:
            reply = ({"path": arm.record_start(args.task, args.phrase, args.name)} if args.action == "start"
                     else arm.record_stop())
        except WmraError as e:
            raise WmraError(f"record {args.action}: {e}") from None
    if args.json:
        print(json.dumps(reply))
    elif args.action == "start":
        print(f"recording to {reply['path']}")
    else:
        print(f"recorded {reply['rows']} rows to {reply['path']}")
    return 0
