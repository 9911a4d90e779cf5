"""`wmra demo`: the seed paper's two experiments end to end on the simulated arm (the main job).

Drinking water through a straw (arm on the table, six demonstrations at three spots) and pouring water (arm on
the wheelchair, eight demonstrations at four spots): a simulated teacher demonstrates, all demonstrations are
segmented jointly and learned into a library, and each task is replayed at a new spot through the controller's
replay path (planner, IK, ruckig, the safety filter at 100 Hz) in the simulator, which measures success.
Outputs (default out/demo): summary.json, segmentation and replay figures (PNG), replays.rrd (rerun), the
demonstrations and the library. See controller/experiments/.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

log = logging.getLogger("wmra.demo")

QUICK_CHAINS = 2
QUICK_ITERATIONS = 150
# The demo's own default budget. The paper's (15 chains x 1500 iterations, [learning]) makes the demo take 600 s
# instead of 142 s on 2 cores and segments no closer to the teacher: both budgets replay both tasks successfully
# (docs/benchmarks.md, "Demo", has both sets of figures); `--chains 15 --iterations 1500` runs it.
DEMO_CHAINS = 4
DEMO_ITERATIONS = 500


def register(sub, common) -> None:
    p = sub.add_parser("demo", parents=[common], help="run the paper's experiments in simulation",
                       description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)")
    p.add_argument("--quick", action="store_true",
                   help=f"a small sampling budget for a first look ({QUICK_CHAINS} chains x {QUICK_ITERATIONS} "
                        f"iterations)")
    p.add_argument("--chains", type=int, help=f"segmentation chains (default {DEMO_CHAINS}; the paper's 15)")
    p.add_argument("--iterations", type=int,
                   help=f"iterations per chain (default {DEMO_ITERATIONS}; the paper's 1500)")
    p.add_argument("--seed", type=int, help="random seed of the teacher and the sampler (default [learning] seed)")
    p.set_defaults(func=run)


def run(args, config) -> int:
    from controller.experiments.pipeline import run_pipeline
    from controller.experiments.report import results_table, write_summary

    out = Path(args.out)
    learning = config.settings.learning
    chains = args.chains if args.chains is not None else (QUICK_CHAINS if args.quick else DEMO_CHAINS)
    iterations = (args.iterations if args.iterations is not None
                  else (QUICK_ITERATIONS if args.quick else DEMO_ITERATIONS))
    if chains < 1 or iterations < 1:
        raise ValueError(f"--chains and --iterations must be at least 1 (got {chains}, {iterations})")
    seed = args.seed if args.seed is not None else int(learning.seed)
    workers = int(learning.workers) or (os.cpu_count() or 1)
    log.info("wmra demo: writing to %s (%d chains x %d iterations%s)", out, chains, iterations,
             ", --quick" if args.quick else "")
    summary = run_pipeline(out, config, chains, iterations, seed, workers)
    summary["settings"]["quick"] = bool(args.quick)
    path = write_summary(out, summary)
    (out / "results.md").write_text(results_table(summary))
    for task, entry in summary["tasks"].items():
        log.info("%s: %s segments per demonstration, %s primitives (repeated %s), Hamming %s, replay %s",
                 task, entry.get("n_segments"), entry.get("n_primitives"), entry.get("repeated_primitives"),
                 entry.get("hamming"), "SUCCESS" if entry.get("replay_success") else "failed")
    log.info("wmra demo: %s in %.0f s; outputs in %s (summary.json, PNG figures, replays.rrd)",
             summary["status"], summary["wall_time_s"], out)
    if summary["errors"]:
        log.info("not done: %s", "; ".join(summary["errors"]))
    if args.json:
        print(json.dumps({"summary": str(path), "status": summary["status"],
                          "tasks": {t: {"replay_success": e.get("replay_success"), "hamming": e.get("hamming")}
                                    for t, e in summary["tasks"].items()}}))
    return 0
