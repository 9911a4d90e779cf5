"""Replay fidelity at three new spots per task (run by hand, prints figures; never part of `wmra demo` or the tests).

`wmra demo` replays each task at one new bottle spot. This replays a library a `wmra demo` run learned at three
spots per task that no demonstration used (the demo's own new spot and two more, each at least 10 cm from every
demonstrated spot), through the same replay path (the controller's loop and safety filter, ruckig, the simulated
arm on the batch clock), and scores each replay as the demo does: the simulator's success test, and the executed
hand path against the teacher's nominal demonstration at that spot (recorded for scoring only, never learned from),
aligned by dynamic time warping at 10 Hz (mean and max distance), with the replay's duration over the mean
demonstration's. A replay that fails says why; each one's figure (the plan, the executed path and the teacher's) is
written to FOLDER/scoring/spot_SCENE_K/replay.png.

    .venv/bin/python tests/benchmarks/bench_replay_spots.py [out/demo]
    .venv/bin/python tests/benchmarks/bench_replay_spots.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say nothing
about the task): without a folder given, it records one drinking demonstration with the simulated teacher in a
temporary folder, learns from it with the teacher's phases as the segmentation, and replays drinking at the first
spot only, cut after 3 simulated seconds.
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
TINY_REPLAY_S = 3.0
# Two more spots per scene (world x, y in m) beside the demo's new spot: away from every demonstrated spot, in reach.
MORE_SPOTS_XY_M = {
    "drinking": ((0.58, -0.28), (0.60, 0.12)),
    "pouring": ((0.44, -0.42), (0.16, -0.42)),
}


def tiny_library(root: Path) -> Path:
    """One drinking demonstration by the simulated teacher, learned with its own phases as the segmentation."""
    from controller.experiments import pipeline, scenes
    from learning.demonstrations import read_demonstration_dir, resample
    from learning.library import write_library
    from learning.settings import LearnSettings
    from learning.skills import SegmentationOutcome, learn_library, parse_stored, stored_from_files

    scene = scenes.EXPERIMENTS[TINY_TASK]
    directory = root / "demonstrations" / scene.name
    directory.mkdir(parents=True)
    pipeline.generate_one(pipeline.DemoJob(TINY_TASK, 0, 0, str(directory)))
    files = read_demonstration_dir(directory)
    stored = [stored_from_files(d) for d in files]
    demos = parse_stored(stored)
    settings = LearnSettings(model="var1")   # the teacher's labels are per sample, and var1 segments every sample
    names = sorted({p for d in demos for p in d.phase})

    def teacher_labels(series):
        return SegmentationOutcome([np.array([names.index(p) for p in resample(d, settings.rate_hz).phase])
                                    for d in demos], {"teacher_labels": True})

    library = root / "library.sqlite"
    write_library(library, learn_library(stored, demos, settings, None, segmenter=teacher_labels))
    return library


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", help="a `wmra demo` output folder (default out/demo)")
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    args = parser.parse_args(argv[1:])

    from controller.config import load_config
    from controller.experiments import pipeline, scenes
    from learning.library import read_library

    experiments = dict(scenes.EXPERIMENTS)
    temporary = None
    spots = {scene.name: (scene.new_spot_xy_m, *MORE_SPOTS_XY_M[scene.name]) for scene in experiments.values()}
    if args.tiny:
        print(f"bench_replay_spots --tiny: the smallest budget, a check that the benchmark runs; {TINY_TASK!r} at "
              f"one spot, its replay cut after {TINY_REPLAY_S:g} simulated s: not figures to quote", flush=True)
        experiments = {TINY_TASK: experiments[TINY_TASK]}
        spots = {name: xy[:1] for name, xy in spots.items()}
        pipeline.REPLAY_TIMEOUT_S = TINY_REPLAY_S
        if args.root is None:
            temporary = tempfile.TemporaryDirectory(prefix="wmra-bench-replay-spots-")
            args.root = temporary.name
            tiny_library(Path(args.root))
    root = Path(args.root if args.root is not None else "out/demo")
    library = root / "library.sqlite"
    if not library.is_file():
        print(f"bench_replay_spots: no library at {library}: run `wmra demo` (make demo) first, or give the folder "
              f"of one", file=sys.stderr)
        return 2
    content = read_library(library)
    config = load_config(None)
    rows = []
    for task, scene in experiments.items():
        durations = [float(np.ptp(d.t)) for d in _demonstrations(content, task)]
        for k, spot in enumerate(spots[scene.name]):
            distances = [round(d, 3) for d in scenes.spot_distances_m(scene, spot)]
            t = time.perf_counter()
            try:
                r = pipeline.replay(scene, library, config, spot_xy_m=spot)
                nominal = pipeline.nominal_path(scene, spot, root / "scoring" / f"spot_{scene.name}_{k}")
                fidelity = pipeline.replay_fidelity(r["executed"], nominal, durations)
                ok = bool(r["verdict"]["success"])
                figure = _figure(root / "scoring" / f"spot_{scene.name}_{k}", scene.name, r, content, task)
            except Exception as e:  # noqa: BLE001 - printed, as the demo reports it
                print(f"{task} at {spot} (nearest demonstrated spot {min(distances):.2f} m): not replayed: {e}",
                      flush=True)
                rows.append((task, spot, None))
                continue
            rows.append((task, spot, fidelity))
            print(f"{task} at {spot} (nearest demonstrated spot {min(distances):.2f} m): "
                  f"{'SUCCESS' if ok else 'failure'}, replay vs teacher mean {fidelity['mean_m'] * 100:.1f} cm, "
                  f"max {fidelity['max_m'] * 100:.1f} cm, duration {fidelity['duration_s']:.1f} s "
                  f"({fidelity['duration_ratio']}x the demonstrations) in {time.perf_counter() - t:.0f} s wall"
                  f"{'' if ok else ': ' + _why(r['verdict'])}; {figure}", flush=True)
    scored = [f for _, _, f in rows if f is not None]
    if scored:
        mean_of_means = np.mean([f['mean_m'] for f in scored])
        print(f"over {len(scored)} of {len(rows)} replays: mean of means {mean_of_means * 100:.1f} "
              f"cm, worst max {max(f['max_m'] for f in scored) * 100:.1f} cm; "
              f"{sum(f['mean_m'] <= 0.03 and f['max_m'] <= 0.08 for f in scored)} within 3 / 8 cm")
    print(json.dumps({"replays": [{"task": t, "spot_xy_m": list(s), "replay_vs_teacher": f} for t, s, f in rows]}))
    if temporary is not None:
        temporary.cleanup()
    return 0


def _why(verdict: dict) -> str:
    """What stopped a failed replay: its last failure or fault event, else the success test's checks that failed."""
    for event in reversed(verdict.get("events", [])):
        if event.get("event") in ("task_failed", "fault"):
            return str(event.get("error") or event.get("faults"))
    return "false: " + ", ".join(k for k, v in verdict.items() if v is False and k != "success")


def _figure(directory: Path, scene: str, replay: dict, content, task: str) -> Path:
    from learning.demonstrations import read_demonstration
    from learning.plan_plot import plot_plan

    from controller.experiments.scoring import nominal_file

    nominal = nominal_file(scene, directory)
    return plot_plan(directory / "replay.png", replay["plan"], _demonstrations(content, task), replay["objects"],
                     title=f"{task}: planned (colour), executed (black), the teacher (dashed)",
                     executed=replay["executed"], reference=read_demonstration(nominal) if nominal.exists() else None)


def _demonstrations(content, task: str):
    from learning.skills import parse_stored

    return [d for d in parse_stored(content.demonstrations) if d.task == task]


if __name__ == "__main__":
    sys.exit(main(sys.argv))
