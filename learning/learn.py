"""`learn`: the one entry point from demonstration folders to a stored library (what `wmra learn`, the demo and
the tests call). Every demonstration in the folders is added to the library (identical files are stored once).
The library grows (the seed paper's first piece of future work): only the tasks with new demonstrations (or with
one removed since they were learned) are learned again, segmented with every other task's demonstrations held as
stored, so those tasks' rows stay identical and a stored primitive the new demonstrations make keeps its id
(`learning.skills.learn_library`'s `hold`). `relearn` (and a learn with no folder) re-learns everything jointly,
keeping primitive ids stable where a primitive persists. Nothing is written until everything is learned; the
write is one transaction. One learn writes a library at a time (a second is refused), and it first removes what
a killed learn left next to the library.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, Sequence

from learning.demonstrations import Demonstration, read_demonstration_dir
from learning.growth import check_growable
from learning.library import LibraryContent, read_library, write_library, writing
from learning.settings import LearnSettings
from learning.skills import bparhmm_segmenter, learn_library, merge_demonstrations, parse_stored, \
    stored_from_files

log = logging.getLogger("wmra.learn")


def learn(library: str | Path, demo_dirs: Sequence[str | Path], settings: LearnSettings,
          progress: Callable | None = None, relearn: bool = False) -> dict:
    """Learn `library` from the demonstrations in `demo_dirs` and what it already stores; returns the summary
    (library, demonstrations added and already stored, the tasks held and learned, primitives, tasks, frames,
    steps, the segmentation). Folders that add nothing leave the library as it is (`unchanged`)."""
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
        changed = _tasks_to_learn(previous, demos, added) if previous else None
        if changed is not None and not changed and demo_dirs and not relearn:
            check_growable(previous, settings)   # other settings than the library's want --relearn, said so
            log.info("%s: nothing new to learn; left as it is", lib)
            return {"library": str(lib), "n_demonstrations": len(stored), "added": [], "already_stored": skipped,
                    "unchanged": True, "held": sorted(previous.tasks), "learned": []}
        hold = [] if relearn or not demo_dirs or previous is None else \
            [t for t in previous.tasks if t not in changed]
        if hold:
            log.info("%s: learning %s; holding %s as stored", lib, ", ".join(sorted(changed)), ", ".join(hold))
        content = learn_library(stored, demos, settings, previous,
                                segmenter=bparhmm_segmenter(settings, progress=progress), hold=hold)
        write_library(lib, content)
    summary = {
        "library": str(lib), "n_demonstrations": len(stored), "added": added, "already_stored": skipped,
        "unchanged": False, "held": hold, "learned": [t for t in content.tasks if t not in hold],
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


def _tasks_to_learn(previous: LibraryContent, demos: Sequence[Demonstration], added: Sequence[str]) -> set[str]:
    """The tasks a learn must learn again: those with an added demonstration, those the library has no task of,
    and those whose stored demonstrations are no longer the ones their steps were learned from (one was removed)."""
    added_names = set(added)
    changed = {d.task for d in demos if d.name in added_names or d.task not in previous.tasks}
    for name, task in previous.tasks.items():
        now = sorted(d.name for d in demos if d.task == name)
        if now != sorted(task.info.get("demonstrations", now)):
            changed.add(name)
    return changed


def _log_progress(*args, **kwargs) -> None:
    log.info("segmentation: %s", " ".join([str(a) for a in args] + [f"{k}={v}" for k, v in kwargs.items()]))
