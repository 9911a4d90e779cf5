"""Control experiment for `wmra demo` (run by hand, prints figures; never part of `wmra demo` or the tests).

The demo's verdict mixes two things: how well the BP-AR-HMM segments the teacher's demonstrations, and whether
everything after the segmentation (DMPs, frames, the planner, the controller's replay path, the simulator) can
replay a task at a new spot. This script isolates the second: it learns a separate library in which the
segmentation is replaced by the teacher's own phase labels (prefixed by the task, so no primitive is shared
between tasks), then replays both tasks at their new spots exactly as `wmra demo` does, and prints the
simulator's measurements. It reads the demonstrations a `wmra demo` run wrote.

    .venv/bin/python tests/benchmarks/bench_demo_control.py [out/demo]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    from controller.config import load_config
    from controller.experiments import pipeline, scenes
    from learning.demonstrations import read_demonstration_dir, resample
    from learning.library import write_library
    from learning.skills import LearnSettings, SegmentationOutcome, learn_library, parse_stored, stored_from_files

    root = Path(argv[1] if len(argv) > 1 else "out/demo")
    files = [d for s in scenes.EXPERIMENTS.values() for d in read_demonstration_dir(root / "demonstrations" / s.name)]
    stored = [stored_from_files(d) for d in files]
    demos = parse_stored(stored)
    settings = LearnSettings()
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
    for task, scene in scenes.EXPERIMENTS.items():
        t = time.perf_counter()
        try:
            verdict = pipeline.replay(scene, library, config)["verdict"]
        except Exception as e:  # noqa: BLE001 - printed, as the demo reports it
            print(f"{task}: replay not possible: {e}")
            continue
        verdict.pop("events", None)
        print(f"{task}: {'SUCCESS' if verdict['success'] else 'failure'} in {time.perf_counter() - t:.0f} s wall: "
              f"{json.dumps(verdict)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
