"""`wmra keypoints add|list|clear|follow`: teach by key points on the service (the seed paper's interface)."""

from __future__ import annotations

import json
import logging

from controller.commands.client_options import add_client_options
from controller.errors import WmraError

log = logging.getLogger("wmra.keypoints")


def register(sub, common) -> None:
    p = sub.add_parser("keypoints", parents=[common], help="store key points and have the arm follow them",
                       description=__doc__.splitlines()[0] + " add stores the arm's current hand pose and fingers "
                       "(move it there with wmra joystick first); follow has the arm move through the key points, "
                       "one smooth move each (from rest to rest, passing via points without stopping), within the "
                       "safety profile, in mode 'following' "
                       "(the joystick or wmra stop preempts it), and with --record writes the motion as a "
                       "demonstration whose phase column is each key point's label.")
    p.add_argument("action", choices=("add", "list", "clear", "follow"))
    p.add_argument("--label", default="", help="add: the key point's label (the recording's phase)")
    p.add_argument("--hold", type=float, default=0.0, metavar="S", help="add: hold still at the point for S s")
    p.add_argument("--through", action="store_true",
                   help="add: a via point, which the follow passes without stopping (unless it has a hold)")
    p.add_argument("--straight", action="store_true",
                   help="add: the hand gets to this point along a straight line, turning evenly (default: joint "
                        "by joint)")
    p.add_argument("--speed", type=float, metavar="F",
                   help="add: this point's speed; follow: the speed of every point without its own "
                        "(a fraction of the safety profile, default 0.5)")
    p.add_argument("--file", metavar="FILE.json",
                   help="follow: these key points instead of the stored ones (a JSON list of {pose, fingers, "
                        "hold_s, speed, label, through, straight})")
    p.add_argument("--record", metavar="NAME", help="follow: record the motion as the demonstration NAME")
    p.add_argument("--task", help="follow --record: the task demonstrated (required with --record)")
    p.add_argument("--phrase", action="append", default=[], metavar="P",
                   help="follow --record: a phrase that asks for the task (repeatable)")
    add_client_options(p)
    p.set_defaults(func=run)


def _request(args):
    from controller.api.keypoints import FollowRecording, KeypointsRequest
    from controller.keypoints import read_keypoints_file

    accepts = {"add": {"label", "hold", "speed", "through", "straight"}, "list": set(), "clear": set(),
               "follow": {"speed", "file", "record", "task", "phrase"}}[args.action]
    given = [name for name, unset in (("label", ""), ("hold", 0.0), ("speed", None), ("through", False),
                                      ("straight", False), ("file", None), ("record", None), ("task", None),
                                      ("phrase", []))
             if getattr(args, name) != unset and name not in accepts]
    if given:
        raise ValueError(f"wmra keypoints {args.action} does not take --{given[0]}")
    if args.action == "add":
        return KeypointsRequest("add", args.label, args.hold, args.speed, through=args.through,
                                straight=args.straight)
    if args.action != "follow":
        return KeypointsRequest(args.action)
    if (args.record is None) != (args.task is None):
        raise ValueError("wmra keypoints follow: --record NAME and --task TASK go together")
    if args.phrase and args.record is None:
        raise ValueError("wmra keypoints follow: --phrase needs --record NAME --task TASK")
    points = tuple(read_keypoints_file(args.file)) if args.file else ()
    record = FollowRecording(args.task, tuple(args.phrase), args.record) if args.record else None
    return KeypointsRequest("follow", speed=args.speed, keypoints=points, record=record)


def run(args, config) -> int:
    from controller.api.client import ArmClient

    request = _request(args)
    with ArmClient.connect(args.connect, args.arm, config) as arm:
        try:
            fields = arm.ask("keypoints", request.encode(), 15.0)
        except WmraError as e:
            raise WmraError(f"keypoints {args.action}: {e}") from None
    if args.json:
        print(json.dumps(fields))
    elif args.action == "add":
        k = fields["keypoint"]
        print(f"key point {fields['index']}: position {[round(v, 3) for v in k['pose'][:3]]} m, fingers "
              f"{k['fingers']:.2f}" + (f", {k['label']!r}" if k["label"] else ""))
    elif args.action == "list":
        for i, k in enumerate(fields["keypoints"], 1):
            flags = "".join(f", {flag}" for flag in ("through", "straight") if k.get(flag))
            print(f"{i}: position {[round(v, 3) for v in k['pose'][:3]]} m, fingers {k['fingers']:.2f}, hold "
                  f"{k['hold_s']:g} s" + flags + (f", {k['label']!r}" if k["label"] else ""))
        if not fields["keypoints"]:
            print("no key points stored")
    elif args.action == "clear":
        print(f"cleared {fields['cleared']} key points")
    else:
        print(f"following {fields['keypoints']} key points ({fields['duration_s']:.1f} s, run {fields['run']})"
              + (f", recording to {fields['recording']}" if "recording" in fields else ""))
    return 0
