"""`wmra plan`: a task and new object poses -> a Cartesian plan at 100 Hz (CSV), checked against the arm's reach.

The columns are the demonstration's `t x y z qx qy qz qw fingers` plus `primitive` (integer id). An unknown task,
an object the task needs but the request lacks, or a pose the JACO cannot reach (the project's IK) is an error,
and nothing is written.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from controller.commands.learn import library_path

log = logging.getLogger("wmra.plan")


def register(sub, common) -> None:
    p = sub.add_parser("plan", parents=[common], help="plan a learned task for new object poses",
                       description=__doc__.splitlines()[0])
    p.add_argument("task", metavar="TASK", help="task name or one of its phrases, e.g. \"drink water\"")
    p.add_argument("--objects", required=True, metavar="OBJECTS.json",
                   help='object poses {"bottle": [x, y, z, qx, qy, qz, qw], ...} in the robot base frame')
    p.add_argument("--library", metavar="LIB", help="library file (default [replay] library)")
    p.add_argument("--start", metavar="x,y,z,qx,qy,qz,qw",
                   help="start pose (optionally ,fingers); default the demonstrated start")
    p.add_argument("--out", required=True, metavar="PLAN.csv", help="where to write the plan")
    p.add_argument("--plot", metavar="PNG", help="also draw demonstrated and replayed trajectories")
    p.set_defaults(func=run)


def read_objects(path: str) -> dict:
    from learning.demonstrations import parse_objects
    from learning.textfiles import read_json

    p = Path(path)
    try:
        data = read_json(p)
    except FileNotFoundError:
        raise ValueError(f"{p}: objects file not found") from None
    return parse_objects(data, str(p), key="objects")


def parse_start(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--start: expected 7 numbers x,y,z,qx,qy,qz,qw (optionally ,fingers), got {text!r}") from None
    if len(values) not in (7, 8):
        raise ValueError(f"--start: expected 7 numbers x,y,z,qx,qy,qz,qw (optionally ,fingers), got {len(values)}")
    return values


def run(args, config) -> int:
    from controller.trajectory import IKReach
    from drivers.jaco.limits import HOME_RAD
    from learning.library import read_library
    from learning.planner import plan_task, write_plan_csv

    lib = library_path(args, config)
    objects = read_objects(args.objects)
    start = parse_start(args.start)
    content = read_library(lib)
    plan = plan_task(content, args.task, objects, start=start, arm=IKReach([HOME_RAD], chain=True))
    summary = plan.to_json_dict()
    if args.plot:
        from learning.plan_plot import plot_plan
        from learning.skills import parse_stored

        names = set(content.tasks[plan.task].info.get("demonstrations", []))
        demos = parse_stored([d for d in content.demonstrations if d.name in names])
        summary["plot"] = str(plot_plan(args.plot, plan, demos, objects))
        log.info("drew %s", summary["plot"])
    out = write_plan_csv(plan, args.out)
    summary["out"] = str(out)
    log.info("task %r: %d steps, %.1f s, wrote %s", plan.task, len(plan.steps), plan.duration_s, out)
    if args.json:
        print(json.dumps(summary))
    return 0
