"""Control experiment for `wmra demo` (run by hand, prints figures; never part of `wmra demo` or the tests).

The demo's verdict mixes two things: how well the BP-AR-HMM segments the teacher's demonstrations, and whether
everything after the segmentation (DMPs, frames, the planner, the controller's replay path, the simulator) can
replay a task at a new spot. This script isolates the second: it learns a separate library in which the
segmentation is replaced by the teacher's own phase labels (prefixed by the task, so no primitive is shared
between tasks), then replays both tasks at their new spots exactly as `wmra demo` does, and prints the
simulator's measurements. It reads the demonstrations a `wmra demo` run wrote.

    .venv/bin/python tests/benchmarks/bench_demo_control.py [out/demo]
    .venv/bin/python tests/benchmarks/bench_demo_control.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its verdict says nothing
about the task): without a folder given, it first records one demonstration of the drinking task with the simulated
teacher, as `wmra demo` records them, in a temporary folder; it learns from that task's demonstrations only, and
replays that task with the replay cut after 3 simulated seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TINY_TASK = "drink water"
TINY_REPLAY_S = 3.0         # simulated seconds a --tiny replay runs before it is cut (pipeline.REPLAY_TIMEOUT_S)


def record_one_demonstration(root: Path, task: str) -> None:
    """One demonstration of `task` by the simulated teacher into root/demonstrations/<scene>, as `wmra demo`
    records each of its own."""
    from controller.experiments import pipeline, scenes

    scene = scenes.EXPERIMENTS[task]
    directory = root / "demonstrations" / scene.name
    directory.mkdir(parents=True)
    t = time.perf_counter()
    result = pipeline.generate_one(pipeline.DemoJob(task, 0, 0, str(directory)))
    print(f"--tiny: recorded one {task!r} demonstration by the simulated teacher ({result['duration_s']:.1f} s, "
          f"{'succeeded' if result['outcome']['success'] else 'FAILED'} in the simulator) in "
          f"{time.perf_counter() - t:.0f} s wall", flush=True)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", help="a `wmra demo` output folder (default out/demo; --tiny: a "
                                                "demonstration recorded for the run)")
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    args = parser.parse_args(argv[1:])

    from controller.config import load_config
    from controller.experiments import pipeline, scenes
    from learning.demonstrations import read_demonstration_dir, resample
    from learning.library import write_library
    from learning.settings import LearnSettings
    from learning.skills import SegmentationOutcome, learn_library, parse_stored, stored_from_files

    experiments = dict(scenes.EXPERIMENTS)
    temporary = None
    if args.tiny:
        print(f"bench_demo_control --tiny: the smallest budget, a check that the benchmark runs; {TINY_TASK!r} "
              f"only, its replay cut after {TINY_REPLAY_S:g} simulated s: not figures to quote", flush=True)
        experiments = {TINY_TASK: experiments[TINY_TASK]}
        pipeline.REPLAY_TIMEOUT_S = TINY_REPLAY_S
        if args.root is None:
            temporary = tempfile.TemporaryDirectory(prefix="wmra-bench-demo-control-")
            args.root = temporary.name
            record_one_demonstration(Path(args.root), TINY_TASK)
    root = Path(args.root if args.root is not None else "out/demo")
    missing = [str(root / "demonstrations" / s.name) for s in experiments.values()
               if not (root / "demonstrations" / s.name).is_dir()]
    if missing:
        print(f"bench_demo_control: no demonstrations in {', '.join(missing)}: run `wmra demo` (make demo) first, "
              f"or give the folder of one", file=sys.stderr)
        return 2
    files = [d for s in experiments.values() for d in read_demonstration_dir(root / "demonstrations" / s.name)]
    stored = [stored_from_files(d) for d in files]
    demos = parse_stored(stored)
    settings = LearnSettings(model="var1")   # the teacher's labels are per sample, and var1 segments every sample
    names = sorted({f"{d.task}: {p}" for d in demos for p in d.phase})

    def teacher_labels(series):
        labels = [np.array([names.index(f"{d.task}: {p}") for p in resample(d, settings.rate_hz).phase])
                  for d in demos]
        return SegmentationOutcome(labels, {"n_primitives": len(names), "teacher_labels": True})

    content = learn_library(stored, demos, settings, None, segmenter=teacher_labels)
    library = root / "control_teacher_segmentation.sqlite"
    if library.exists():
        library.unlink()
    write_library(library, content)
    config = load_config(None)
    print(f"control: library from the teacher's phases, {len(content.primitives)} primitives, frames "
          f"{ {p.id: p.frame.frame for p in content.primitives.values()} }")
    for task, scene in experiments.items():
        t = time.perf_counter()
        try:
            verdict = pipeline.replay(scene, library, config)["verdict"]
        except Exception as e:  # noqa: BLE001 - printed, as the demo reports it
            print(f"{task}: replay not possible: {e}")
            continue
        verdict.pop("events", None)
        print(f"{task}: {'SUCCESS' if verdict['success'] else 'failure'} in {time.perf_counter() - t:.0f} s wall: "
              f"{json.dumps(verdict)}")
    if temporary is not None:
        temporary.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
