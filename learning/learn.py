"""`learn`: the one entry point from demonstration folders to a stored library (what `wmra learn`, the demo and
the tests call). Every demonstration in the folders is added to the library (identical files are stored once) and
the whole library is re-learned jointly (`learning.skills.learn_library`), keeping primitive ids stable where a
primitive persists. Nothing is written until everything is learned; the write is one transaction. One learn writes
a library at a time (a second is refused), and it first removes what a killed learn left next to the library.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, Sequence

from learning.demonstrations import read_demonstration_dir
from learning.library import read_library, write_library, writing
from learning.skills import LearnSettings, bparhmm_segmenter, learn_library, merge_demonstrations, parse_stored, \
    stored_from_files

log = logging.getLogger("wmra.learn")


def learn(library: str | Path, demo_dirs: Sequence[str | Path], settings: LearnSettings,
          progress: Callable | None = None) -> dict:
    """Learn `library` from the demonstrations in `demo_dirs` and what it already stores; returns the summary
    (library, demonstrations added and already stored, primitives, tasks, frames, steps, the segmentation)."""
    lib = Path(library)
    progress = progress or _log_progress
    # The writer's lock from before the library is read until the new one is written: two learns would each
    # re-learn the old demonstrations, and the one that wrote last would drop the other's.
    with writing(lib) as leftovers:
        if leftovers:
            log.info("%s: removed %s, left by a learn that was killed", lib, ", ".join(p.name for p in leftovers))
        # A foreign or corrupt library file is reported before any work, and never written.
        previous = read_library(lib) if lib.exists() else None
        new = [(d, stored_from_files(d)) for folder in demo_dirs for d in read_demonstration_dir(folder)]
        stored, _, added, skipped = merge_demonstrations(previous.demonstrations if previous else [], new)
        log.info("%s: %d demonstrations (%d new, %d already stored)", lib, len(stored), len(added), len(skipped))
        demos = parse_stored(stored)
        content = learn_library(stored, demos, settings, previous,
                                segmenter=bparhmm_segmenter(settings, progress=progress))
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
    return summary


def _log_progress(*args, **kwargs) -> None:
    log.info("segmentation: %s", " ".join([str(a) for a in args] + [f"{k}={v}" for k, v in kwargs.items()]))
