"""`wmra library ACTION`: move a library between arms as plain files (export, import), and edit it.

`export LIB DIR` writes DIR/library.json (tasks, primitives, frames, segments, settings), DIR/demonstrations/
(the demonstration files, verbatim) and DIR/primitives/ (one DMP file each). `import DIR LIB` checks every file
(checksums, the demonstration format, every DMP loads) and writes a new library; an existing LIB is replaced only
with --replace and only when it is a wmra library. The edits (learning.library_edit: remove-task, remove-demonstration,
add-phrase, remove-phrase) each change LIB in one transaction, without re-learning it.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

log = logging.getLogger("wmra.library")


def register(sub, common) -> None:
    p = sub.add_parser("library", parents=[common], help="export, import or edit a library",
                       description=__doc__.splitlines()[0])
    actions = p.add_subparsers(title="actions", metavar="ACTION", dest="action", required=True)
    e = actions.add_parser("export", parents=[common], help="write a library as plain files into a new folder")
    e.add_argument("library", metavar="LIB")
    e.add_argument("directory", metavar="DIR")
    i = actions.add_parser("import", parents=[common], help="make a library from an exported folder")
    i.add_argument("directory", metavar="DIR")
    i.add_argument("library", metavar="LIB")
    i.add_argument("--replace", action="store_true", help="replace the content of an existing wmra library")
    for name, what, thing in (("remove-task", "remove a task, its demonstrations and the primitives only it used",
                               "TASK"),
                              ("remove-demonstration", "remove a stored demonstration (its task keeps its steps "
                               "until the next wmra learn)", "NAME")):
        a = actions.add_parser(name, parents=[common], help=what)
        a.add_argument("library", metavar="LIB")
        a.add_argument("name", metavar=thing)
    for name, what in (("add-phrase", "add phrases that ask for a task"),
                       ("remove-phrase", "remove phrases of a task")):
        a = actions.add_parser(name, parents=[common], help=what)
        a.add_argument("library", metavar="LIB")
        a.add_argument("task", metavar="TASK")
        a.add_argument("phrases", nargs="+", metavar="PHRASE")
    p.set_defaults(func=run)


def _edit(args) -> dict:
    from learning import library_edit as edit
    from learning.library import LibraryError

    if not Path(args.library).exists():
        raise LibraryError(f"{args.library}: no such library")
    where = str(args.library)
    action = {"remove-task": lambda c: edit.remove_task(c, args.name, where),
              "remove-demonstration": lambda c: edit.remove_demonstration(c, args.name, where),
              "add-phrase": lambda c: edit.add_phrases(c, args.task, args.phrases, where),
              "remove-phrase": lambda c: edit.remove_phrases(c, args.task, args.phrases, where)}[args.action]
    report = edit.edit_library(args.library, action)
    log.info("%s: %s", args.library, ", ".join(f"{k} {v}" for k, v in report.items() if k != "library"))
    return {"action": args.action, **report}


def run(args, config) -> int:
    from learning.library import (LibraryError, export_library, import_library, read_library, write_library,
                                  writing)
    from learning.skills import load_dmp, parse_stored

    if args.action not in ("export", "import"):
        result = _edit(args)
    elif args.action == "export":
        content = read_library(args.library)
        out = export_library(content, args.directory)
        result = {"action": "export", "library": args.library, "directory": str(out),
                  "n_tasks": len(content.tasks), "n_primitives": len(content.primitives),
                  "n_demonstrations": len(content.demonstrations)}
        log.info("exported %s to %s", args.library, out)
    else:
        content = import_library(args.directory)
        parse_stored(content.demonstrations)          # every demonstration in the format
        for primitive in content.primitives.values():  # every DMP loads
            load_dmp(primitive)
        target = Path(args.library)
        with writing(target):                          # no other writer between the check and the write
            if target.exists():
                if not args.replace:
                    raise LibraryError(f"{target}: exists; choose a new path or pass --replace")
                read_library(target)                   # foreign or corrupt files are never written
            write_library(target, content)
        result = {"action": "import", "library": str(target), "directory": args.directory,
                  "n_tasks": len(content.tasks), "n_primitives": len(content.primitives),
                  "n_demonstrations": len(content.demonstrations)}
        log.info("imported %s into %s", args.directory, target)
    if args.json:
        print(json.dumps(result))
    return 0
