"""`wmra learn`: demonstrations -> the motion-primitive and task library (segment, DMPs, frames;
`learning.learn.learn`): a library grows by the tasks given, the others held as stored."""

from __future__ import annotations

import json
from pathlib import Path

from controller.commands.segmentation_options import add_segmentation_options, segmentation_flags


def register(sub, common) -> None:
    p = sub.add_parser("learn", parents=[common], help="learn primitives and tasks from demonstrations",
                       description=__doc__.splitlines()[0])
    p.add_argument("demo_dirs", nargs="*", metavar="DEMO_DIR",
                   help="folder of demonstrations (*.csv + *.json); none: re-learn what the library stores")
    p.add_argument("--library", metavar="LIB", help="library file (created if missing; default [replay] library)")
    p.add_argument("--relearn", action="store_true",
                   help="re-segment every stored demonstration with the new ones (default: learn only the tasks "
                        "with new demonstrations, the others held as stored)")
    add_segmentation_options(p)
    p.add_argument("--rate-hz", type=float, help="segmentation rate (default [learning] rate_hz, 10 Hz)")
    p.add_argument("--cluster-distance-m", type=float, default=0.03,
                   help="frame inference: single-linkage distance threshold (default 0.03 m)")
    p.add_argument("--dmp-basis", type=int, default=50, help="basis functions per DMP (default 50)")
    p.set_defaults(func=run)


def library_path(args, config) -> Path:
    """--library, else [replay] library."""
    return Path(args.library) if getattr(args, "library", None) else Path(config.settings.replay.library)


def run(args, config) -> int:
    from controller.learning_options import learn_settings
    from learning.learn import learn

    settings = learn_settings(config, rate_hz=args.rate_hz, cluster_distance_m=args.cluster_distance_m,
                              dmp_basis=args.dmp_basis, **segmentation_flags(args))
    library = library_path(args, config)
    if not args.demo_dirs and not library.exists():
        raise ValueError(f"wmra learn: give a DEMO_DIR (the library {library} does not exist yet)")
    summary = learn(library, args.demo_dirs, settings, relearn=args.relearn)
    if args.json:
        print(json.dumps(summary))
    return 0
