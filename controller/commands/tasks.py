"""`wmra tasks`: the tasks of a library with their phrases and steps (primitive, frame, duration, segments)."""

from __future__ import annotations

import json

from controller.commands.learn import library_path


def register(sub, common) -> None:
    p = sub.add_parser("tasks", parents=[common], help="list the tasks and primitives of a library",
                       description=__doc__.splitlines()[0])
    p.add_argument("--library", metavar="LIB", help="library file (default [replay] library)")
    p.set_defaults(func=run)


def run(args, config) -> int:
    from learning.library import read_library

    lib = library_path(args, config)
    content = read_library(lib)
    tasks = []
    for t in content.tasks.values():
        prims = []   # one entry per step: a primitive the task repeats appears once per occurrence
        for k, step in enumerate(t.steps):
            prims.append({"step": k, "id": step.primitive, "frame": step.frame.frame,
                          "frame_method": step.frame.method, "tied_with": list(step.frame.tied_with),
                          "duration_s": step.duration_s, "fingers_goal": step.fingers_goal,
                          "n_segments": step.stats.get("n_segments"),
                          "primitive_frame": content.primitives[step.primitive].frame.frame,
                          "placed": _placement(step.frame), "path": step.path})
        tasks.append({"name": t.name, "phrases": list(t.phrases), "objects": list(t.objects),
                      "n_demonstrations": t.info.get("n_demonstrations"),
                      "removed_demonstrations": list(t.info.get("removed_demonstrations", [])), "primitives": prims})
    shared = sorted(pid for pid, p in content.primitives.items() if len(p.stats.get("tasks", [])) > 1)
    if args.json:
        print(json.dumps({"library": str(lib), "tasks": tasks, "n_primitives": len(content.primitives),
                          "shared_primitives": shared}))
        return 0
    if not tasks:
        print(f"{lib}: no tasks")
    for t in tasks:
        phrases = "; ".join(t["phrases"]) or "none"
        print(f"{t['name']}  (phrases: {phrases}; {t['n_demonstrations']} demonstrations; "
              f"objects: {', '.join(t['objects']) or 'none'})")
        if t["removed_demonstrations"]:
            print(f"  learned with {', '.join(t['removed_demonstrations'])}, removed since: wmra learn re-learns "
                  f"it from what is stored")
        for p in t["primitives"]:
            tie = f", cannot be told apart from {', '.join(p['tied_with'])}" if p["tied_with"] else ""
            print(f"  step {p['step']:>2}  primitive {p['id']:>3}  frame {p['frame']:<10} {p['duration_s']:6.2f} s  "
                  f"fingers {p['fingers_goal']:.2f}  {p['n_segments']} segments ({p['frame_method']}{tie})"
                  f"{'' if p['placed'] == 'by frame' else ', goal ' + p['placed']}"
                  f"{', joint by joint' if p['path'] == 'joint' else ''}")
    if shared:
        print(f"shared by several tasks: primitives {', '.join(map(str, shared))}")
    return 0


def _placement(choice) -> str:
    """How the step's goal is placed: by its frame, held, or along a move (between which steps, how far)."""
    if choice.holds:
        return "held"
    if choice.along is not None:
        a = choice.along
        start = "the start" if a.from_step < 0 else f"step {a.from_step}"
        return f"along the move from {start} to step {a.to_step} at {a.fraction:.2f}"
    return "by frame"
