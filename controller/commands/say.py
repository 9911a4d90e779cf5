"""`wmra say "TEXT"`: ask the arm for a task in words (the voice client's text path); "stop" stops at once."""

from __future__ import annotations

import json
import logging
import sys

from controller.commands.client_options import add_client_options
from controller.errors import WmraError

log = logging.getLogger("wmra.say")


def register(sub, common) -> None:
    p = sub.add_parser("say", parents=[common], help="ask for a task in words (\"drink water\", \"stop\")",
                       description=__doc__.splitlines()[0])
    p.add_argument("text", help="what the user said (a transcript)")
    add_client_options(p)
    p.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    p.set_defaults(func=run)


def _ask(prompt: str) -> str | None:
    print(prompt, end=" ", file=sys.stderr, flush=True)
    line = sys.stdin.readline()
    return line.strip() if line else None


def run(args, config) -> int:
    from controller.api.client import ArmClient, ServiceError
    from controller.clients.say import match_instruction

    with ArmClient.connect(args.connect, args.arm, config) as arm:
        text = args.text
        if match_instruction(text, []).stop:  # "stop" needs neither the task list nor a confirmation
            arm.stop()
            log.info("stop sent")
            if args.json:
                print(json.dumps({"stopped": True}))
            return 0
        try:
            tasks = arm.tasks()
        except ServiceError as e:
            raise WmraError(f"srv/tasks: {e}") from None
        for attempt in range(3):
            match = match_instruction(text, tasks)
            if match.task is not None:
                break
            options = ", ".join(repr(c) for c in match.candidates) or "none learned yet"
            if args.yes or not sys.stdin.isatty() or attempt == 2:
                raise WmraError(f"did not understand {text!r} as a task (tasks: {options})")
            answer = _ask(f"I did not understand {text!r}. Which task? ({options})")
            if not answer:
                return 1
            text = answer
            if match_instruction(text, []).stop:
                arm.stop()
                return 0
        if not args.yes:
            answer = _ask(f"Start {match.task!r}? [y/N]")
            if answer is None or answer.strip().lower() not in ("y", "yes"):
                log.info("not started")
                return 1
        try:
            reply = arm.task(match.task, timeout_s=config.settings.replay.plan_timeout_s + 5.0)
        except ServiceError as e:
            raise WmraError(f"task {match.task!r} refused: {e}") from None
        log.info("task %r started (run %s, %.1f s)", match.task, reply.get("run"), reply.get("duration_s", 0.0))
        if args.json:
            print(json.dumps({"task": match.task, "run": reply.get("run"), "duration_s": reply.get("duration_s")}))
        return 0
