"""The voice client's text path (`wmra say "TEXT"`): a transcript from any speech recogniser becomes a task request.

Short, confirmable commands (docs/reference.md, section 7): the text is matched against the tasks the
service knows (`srv/tasks`: names and phrases; case, spacing and punctuation ignored; an exact phrase first, else
the one task whose name or phrase appears in the text as whole words). A clear match is confirmed (or taken as
confirmed with `--yes`) and submitted to `srv/task`; an unclear one asks again. "stop" (and "halt", "freeze")
stops the arm at once, without confirmation. The client is one-shot: it exits when the service has accepted the
task, and its exit does not stop the replay (it holds no liveliness token).
"""

from __future__ import annotations

from dataclasses import dataclass

from learning.phrases import matching_tasks, normalise_phrase

STOP_WORDS = ("stop", "halt", "freeze", "stop stop")


@dataclass(frozen=True)
class Match:
    task: str | None
    candidates: tuple[str, ...]
    stop: bool = False

    @property
    def clear(self) -> bool:
        return self.stop or self.task is not None


def match_instruction(text: str, tasks: list[dict]) -> Match:
    """Which task (by name) the text asks for; `candidates` lists the tasks it might mean when unclear."""
    want = normalise_phrase(text)
    if want in STOP_WORDS or want.startswith("stop "):
        return Match(None, (), stop=True)
    matches = matching_tasks(text, {t["name"]: t.get("phrases", []) for t in tasks})
    if len(matches) == 1:
        return Match(matches[0], tuple(matches))
    return Match(None, tuple(matches) if matches else tuple(t["name"] for t in tasks))
