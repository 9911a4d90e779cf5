"""Editing a stored library without re-learning it: remove a task or a demonstration, add or remove a task's
phrases. Pure functions from one LibraryContent to the next; `edit_library` applies one in one transaction.

- Removing a task removes its demonstrations and their segments, and the primitives nothing refers to any more;
  every other task's steps stay as they are. Primitive ids are never reused.
- Removing a demonstration removes it and its segments; its task keeps the steps it learned (the task's `info`
  lists the demonstrations removed since, so `wmra tasks` can say so) until the next `wmra learn`, which learns from
  what is stored. The last demonstration of a task cannot be removed: remove the task.
- A task's phrases can be added (never one that already names another task) or removed; the changes are kept in
  the library's settings (`phrase_edits`), so that a later learn applies them again.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

from learning.library import LibraryContent, LibraryError, Library, read_library, writing
from learning.phrases import normalise_phrase

PHRASE_EDITS = "phrase_edits"     # settings key: {task: {"added": [...], "removed": [...]}} (normalised phrases)


def _task(content: LibraryContent, name: str, where: str):
    if name not in content.tasks:
        known = ", ".join(sorted(content.tasks)) or "none"
        raise LibraryError(f"{where}: no task {name!r} (tasks: {known})")
    return content.tasks[name]


def _drop_unused_primitives(content: LibraryContent) -> list[int]:
    used = {s.primitive_id for s in content.segments} | {st.primitive for t in content.tasks.values() for st in t.steps}
    dropped = sorted(set(content.primitives) - used)
    for pid in dropped:
        del content.primitives[pid]
    return dropped


def _copy(content: LibraryContent) -> LibraryContent:
    return replace(content, demonstrations=list(content.demonstrations), segments=list(content.segments),
                   primitives=dict(content.primitives), tasks=dict(content.tasks), settings=dict(content.settings))


def remove_task(content: LibraryContent, name: str, where: str = "library") -> tuple[LibraryContent, dict]:
    _task(content, name, where)
    out = _copy(content)
    del out.tasks[name]
    gone = {d.name for d in out.demonstrations if d.task == name}
    out.demonstrations = [d for d in out.demonstrations if d.name not in gone]
    out.segments = [s for s in out.segments if s.demonstration not in gone]
    edits = dict(out.settings.get(PHRASE_EDITS, {}))
    edits.pop(name, None)
    out.settings[PHRASE_EDITS] = edits
    dropped = _drop_unused_primitives(out)
    return out, {"removed_task": name, "removed_demonstrations": sorted(gone), "removed_primitives": dropped}


def remove_demonstration(content: LibraryContent, name: str, where: str = "library") -> tuple[LibraryContent, dict]:
    demo = next((d for d in content.demonstrations if d.name == name), None)
    if demo is None:
        known = ", ".join(sorted(d.name for d in content.demonstrations)) or "none"
        raise LibraryError(f"{where}: no demonstration {name!r} (demonstrations: {known})")
    others = [d for d in content.demonstrations if d.task == demo.task and d.name != name]
    if not others:
        raise LibraryError(f"{where}: {name!r} is the last demonstration of task {demo.task!r}: remove the task "
                           f"instead (wmra library remove-task)")
    out = _copy(content)
    out.demonstrations = [d for d in out.demonstrations if d.name != name]
    out.segments = [s for s in out.segments if s.demonstration != name]
    if demo.task in out.tasks:
        task = out.tasks[demo.task]
        info = dict(task.info)
        info["removed_demonstrations"] = [*info.get("removed_demonstrations", []), name]
        out.tasks[demo.task] = replace(task, info=info)
    dropped = _drop_unused_primitives(out)
    return out, {"removed_demonstration": name, "task": demo.task, "removed_primitives": dropped}


def apply_phrase_edits(task: str, phrases: Sequence[str], edits: Mapping | None) -> tuple[str, ...]:
    """A task's phrases with the library's phrase edits applied (added ones after the demonstrated ones)."""
    mine = (edits or {}).get(task, {})
    removed = set(mine.get("removed", []))
    kept = [p for p in phrases if normalise_phrase(p) not in removed]
    have = {normalise_phrase(p) for p in kept}
    return tuple(kept + [p for p in mine.get("added", []) if p not in have])


def _record_phrase_edit(out: LibraryContent, task: str, added: Sequence[str] = (), removed: Sequence[str] = ()):
    edits = {k: dict(v) for k, v in out.settings.get(PHRASE_EDITS, {}).items()}
    mine = edits.setdefault(task, {"added": [], "removed": []})
    mine["added"] = [p for p in [*mine.get("added", []), *added] if p not in removed]
    mine["removed"] = [p for p in [*mine.get("removed", []), *removed] if p not in added]
    out.settings[PHRASE_EDITS] = edits


def add_phrases(content: LibraryContent, task: str, phrases: Sequence[str],
                where: str = "library") -> tuple[LibraryContent, dict]:
    t = _task(content, task, where)
    wanted = [normalise_phrase(p) for p in phrases]
    if not phrases or any(not p for p in wanted):
        raise LibraryError(f"{where}: a phrase needs at least one letter or digit (got {list(phrases)!r})")
    for p in wanted:
        for other in content.tasks.values():
            if other.name != task and p in {normalise_phrase(x) for x in (other.name, *other.phrases)}:
                raise LibraryError(f"{where}: the phrase {p!r} already names task {other.name!r}")
    have = {normalise_phrase(x) for x in t.phrases}
    new = [p for p in dict.fromkeys(wanted) if p not in have]
    out = _copy(content)
    out.tasks[task] = replace(t, phrases=tuple(t.phrases) + tuple(new))
    _record_phrase_edit(out, task, added=new)
    return out, {"task": task, "added": new, "phrases": list(out.tasks[task].phrases)}


def remove_phrases(content: LibraryContent, task: str, phrases: Sequence[str],
                   where: str = "library") -> tuple[LibraryContent, dict]:
    t = _task(content, task, where)
    have = {normalise_phrase(x): x for x in t.phrases}
    wanted = [normalise_phrase(p) for p in phrases]
    missing = [p for p in wanted if p not in have]
    if not phrases or missing:
        raise LibraryError(f"{where}: task {task!r} has no phrase {(missing or [''])[0]!r} (its phrases: "
                           f"{', '.join(t.phrases) or 'none'})")
    out = _copy(content)
    out.tasks[task] = replace(t, phrases=tuple(x for x in t.phrases if normalise_phrase(x) not in wanted))
    _record_phrase_edit(out, task, removed=list(dict.fromkeys(wanted)))
    return out, {"task": task, "removed": wanted, "phrases": list(out.tasks[task].phrases)}


def edit_library(path: str | Path, edit: Callable[[LibraryContent], tuple[LibraryContent, dict]]) -> dict:
    """Apply one edit to the library at `path` in one transaction, under its writer lock; returns its report."""
    path = Path(path)
    with writing(path):
        content = read_library(path)
        new, report = edit(content)
        with Library.open(path) as lib:
            lib.replace(new, learned=False)
    return {"library": str(path), **report}
