"""`wmra demo`: the seed paper's two experiments end to end on the simulated arm (the main job).

The end-to-end pipeline is being built part by part; until it lands this command runs the parts that exist and
says plainly which ones do not yet.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

log = logging.getLogger("wmra.demo")


def register(sub, common) -> None:
    p = sub.add_parser("demo", parents=[common], help="run the paper's experiments in simulation",
                       description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)")
    p.add_argument("--quick", action="store_true", help="a small sampling budget for a first look")
    p.set_defaults(func=run)


def run(args, config) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"status": "partial", "done": [], "not_built_yet": ["the end-to-end experiments"]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("wmra demo: the end-to-end experiments are not built yet; wrote %s", out / "summary.json")
    if args.json:
        print(json.dumps(summary))
    return 0
