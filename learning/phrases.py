"""Which task an instruction names: case, spacing and punctuation ignored; a task's name or phrase equal to the
instruction first, else the tasks whose name or a phrase appears in the instruction as whole words."""

from __future__ import annotations

from typing import Iterable, Mapping


def normalise_phrase(text: str) -> str:
    kept = "".join(ch if ch.isalnum() else " " for ch in text.casefold())
    return " ".join(kept.split())


def matching_tasks(instruction: str, phrases: Mapping[str, Iterable[str]]) -> list[str]:
    """The names (keys of `phrases`: task name -> its phrases, the name counting as one) the instruction may
    mean: those with an exact phrase if any, else those with a phrase inside it; [] for none or an empty text."""
    want = normalise_phrase(instruction)
    if not want:
        return []
    known = {name: {normalise_phrase(p) for p in (name, *ps)} - {""} for name, ps in phrases.items()}
    exact = [name for name, ps in known.items() if want in ps]
    if exact:
        return exact
    padded = f" {want} "
    return [name for name, ps in known.items() if any(f" {p} " in padded for p in ps)]
