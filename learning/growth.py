"""A growing library (the seed paper's first piece of future work): the tasks a learn holds as stored. Their
demonstrations are segmented no more; the sampler holds their labels (learning.segmentation.segment's `held`) in
the scaling the library was learned in, so the primitives they use keep their ids, DMPs and frames, and their
tasks' rows stay as they are (learning.skills.learn_library's `hold`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from learning.demonstrations import Demonstration
from learning.library import LibraryContent, StoredSegment
from learning.segmentation.models import model_named
from learning.settings import LearnSettings
from learning.strokes import STROKES_VERSION


# What a growing library must share with the library it grows: the rows (rate), the channels and the model.
GROW_KEYS = (("rate_hz", lambda s: s.get("rate_hz")), ("channels", lambda s: list(s.get("channel_groups", []))),
             ("model", lambda s: (s.get("segmentation") or {}).get("model")))


def check_growable(previous: LibraryContent, settings: LearnSettings) -> None:
    """Raises ValueError where `settings` differ from the library's in what GROW_KEYS names."""
    mine, theirs = settings.to_json_dict(), previous.settings
    for key, value in GROW_KEYS:
        if value(mine) != value(theirs):
            raise ValueError(f"learn: the library was learned with {key} {value(theirs)!r}, these settings ask for "
                             f"{value(mine)!r}; re-learn every task with them (wmra learn --relearn)")


@dataclass(frozen=True)
class HeldTasks:
    """The tasks a growing library holds as stored: their demonstrations' labels, the primitives they use, and the
    scaling the library was learned in."""

    previous: LibraryContent
    held_tasks: frozenset[str]
    preprocessing: dict
    primitive_ids: frozenset[int]

    @classmethod
    def of(cls, previous: LibraryContent | None, held_tasks: set[str], demos: Sequence[Demonstration],
           settings: LearnSettings) -> "HeldTasks":
        if previous is None:
            raise ValueError("learn: tasks to hold need the library that stores them")
        missing = sorted(held_tasks - set(previous.tasks))
        if missing:
            raise ValueError(f"learn: the library stores no task {', '.join(map(repr, missing))} to hold")
        check_growable(previous, settings)
        pre = (previous.settings.get("segmentation") or {}).get("preprocessing")
        if not isinstance(pre, dict) or previous.orientation_reference is None:
            raise ValueError("learn: the library does not keep the scaling its behaviours were learned in (learned "
                             "by an older wmra); re-learn every task once (wmra learn --relearn)")
        version = (pre.get("strokes") or {}).get("version")
        if model_named(settings.model).strokes is not None and version != STROKES_VERSION:
            raise ValueError(f"learn: the library's strokes were cut by an older wmra (strokes version {version}, "
                             f"now {STROKES_VERSION}); re-learn every task once (wmra learn --relearn)")
        names = {d.name for d in demos if d.task in held_tasks}
        ids = {s.primitive_id for s in previous.segments if s.demonstration in names}
        ids |= {p for t in held_tasks for p in previous.tasks[t].primitives}
        return cls(previous, frozenset(held_tasks), pre, frozenset(ids))

    def held_rows(self, demos: Sequence[Demonstration], resampled: Sequence[Demonstration]
                  ) -> list[np.ndarray | None]:
        """Per demonstration of a held task its rows' primitive ids as stored; None for the others."""
        out: list[np.ndarray | None] = []
        for d, r in zip(demos, resampled):
            if d.task not in self.held_tasks:
                out.append(None)
                continue
            rows = np.full(r.n_samples, -1, dtype=np.int64)
            for s in self.previous.segments_of(d.name):
                rows[s.start_row:s.end_row] = s.primitive_id
            if (rows < 0).any():
                raise ValueError(f"learn: the stored segments of demonstration '{d.name}' do not cover its "
                                 f"{r.n_samples} rows; re-learn every task (wmra learn --relearn)")
            out.append(rows)
        return out

    def held_segments(self, demos: Sequence[Demonstration]) -> list[StoredSegment]:
        names = [d.name for d in demos if d.task in self.held_tasks]
        return [s for name in names for s in self.previous.segments_of(name)]
