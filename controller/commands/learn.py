"""`wmra learn`: demonstrations -> the motion-primitive and task library (segment jointly, DMPs, frames).

Every demonstration in the given folders is added to the library (identical files are stored once) and the whole
library is re-learned jointly from all stored demonstrations, keeping primitive ids stable where a primitive
persists. Nothing is written until everything is learned; the write is one transaction. One learn writes a
library at a time (a second is refused), and it first removes what a killed learn left next to the library.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from controller.commands.segmentation_options import add_segmentation_options, segmentation_choice

log = logging.getLogger("wmra.learn")


def register(sub, common) -> None:
    p = sub.add_parser("learn", parents=[common], help="learn primitives and tasks from demonstrations",
                       description=__doc__.splitlines()[0])
    p.add_argument("demo_dirs", nargs="+", metavar="DEMO_DIR", help="folder of demonstrations (*.csv + *.json)")
    p.add_argument("--library", metavar="LIB", help="library file (created if missing; default [replay] library)")
    add_segmentation_options(p)
    p.add_argument("--rate-hz", type=float, help="segmentation rate (default [learning] rate_hz, 10 Hz)")
    p.add_argument("--cluster-distance-m", type=float, default=0.03,
                   help="frame inference: single-linkage distance threshold (default 0.03 m)")
    p.add_argument("--dmp-basis", type=int, default=50, help="basis functions per DMP (default 50)")
    p.set_defaults(func=run)


def library_path(args, config) -> Path:
    if getattr(args, "library", None):
        return Path(args.library)
    try:
        return Path(config.get("replay.library"))
    except KeyError:
        raise ValueError("--library LIB is required (no [replay] library in the configuration)") from None


def _progress_logger():
    def progress(*args, **kwargs):
        parts = [str(a) for a in args] + [f"{k}={v}" for k, v in kwargs.items()]
        log.info("segmentation: %s", " ".join(parts))
    return progress


def run(args, config) -> int:
    from learning.demonstrations import read_demonstration_dir
    from learning.frames import FrameSettings
    from learning.library import read_library, write_library, writing
    from learning.skills import (LearnSettings, bparhmm_segmenter, learn_library, merge_demonstrations,
                                 parse_stored, stored_from_files)

    lib = library_path(args, config)
    learning = config["learning"]
    model, overrides = segmentation_choice(args, config)
    settings = LearnSettings(
        rate_hz=float(args.rate_hz if args.rate_hz is not None else learning["rate_hz"]),
        chains=overrides.pop("chains"), iterations=overrides.pop("iterations"), seed=overrides.pop("seed"),
        workers=overrides.pop("workers"), model=model, channels=tuple(learning["channels"]),
        segmentation_overrides={k: v for k, v in overrides.items() if v is not None}, dmp_n_basis=args.dmp_basis,
        frames=FrameSettings(cluster_distance_m=args.cluster_distance_m))
    # The writer's lock from before the library is read until the new one is written: two learns would each
    # re-learn the old demonstrations, and the one that wrote last would drop the other's.
    with writing(lib) as leftovers:
        if leftovers:
            log.info("%s: removed %s, left by a learn that was killed", lib, ", ".join(p.name for p in leftovers))
        # A foreign or corrupt library file is reported before any work, and never written.
        previous = read_library(lib) if lib.exists() else None
        new = [(d, stored_from_files(d)) for folder in args.demo_dirs for d in read_demonstration_dir(folder)]
        stored, _, added, skipped = merge_demonstrations(previous.demonstrations if previous else [], new)
        log.info("%s: %d demonstrations (%d new, %d already stored)", lib, len(stored), len(added), len(skipped))
        demos = parse_stored(stored)
        content = learn_library(stored, demos, settings, previous,
                                segmenter=bparhmm_segmenter(settings, progress=_progress_logger()))
        write_library(lib, content)
    summary = {
        "library": str(lib), "n_demonstrations": len(stored), "added": added, "already_stored": skipped,
        "n_primitives": len(content.primitives),
        "tasks": {t.name: list(t.primitives) for t in content.tasks.values()},
        "frames": {str(p.id): p.frame.frame for p in content.primitives.values()},
        "steps": content.last_run.get("steps", {}),
        "frame_ties": content.last_run.get("frame_ties", []), "ids": content.last_run.get("ids", {}),
        "segmentation": content.last_run.get("segmentation", {}),
    }
    for tie in summary["frame_ties"]:
        log.info("task %r step %d (primitive %d): frame %s cannot be told apart from %s by the demonstrations "
                 "(went to the object)", tie["task"], tie["step"], tie["primitive"], tie["frame"],
                 ", ".join(tie["tied_with"]))
    for name, steps in summary["steps"].items():
        log.info("task %r: steps %s", name, " ".join(f"{s['primitive']}@{s['frame']}" for s in steps))
    log.info("wrote %s: %d primitives", lib, summary["n_primitives"])
    if args.json:
        print(json.dumps(summary))
    return 0
