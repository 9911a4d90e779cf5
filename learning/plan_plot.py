"""The seed paper's DMP figure: the demonstrated trajectories and the trajectory replayed for a new configuration
(PNG). Left, the end-effector path in 3-D with the object poses of the request and every primitive's goal;
right, x, y, z and fingers over time, the plan coloured by primitive (drawn step by step) and the
demonstrations in grey. Optionally the executed hand path (thin black) and a reference path to judge it by (dashed
black; the demo's teacher at the new spot, recorded for scoring only)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from learning.demonstrations import Demonstration
from learning.planner import Plan


def plot_plan(path: str | os.PathLike, plan: Plan, demonstrations: Sequence[Demonstration],
              objects: Mapping[str, np.ndarray] | None = None, title: str | None = None,
              executed: np.ndarray | None = None, reference: Demonstration | None = None) -> Path:
    """executed: rows t x y z [.. fingers in column 8] of the executed replay; reference: a path to judge it by."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    colours = plt.get_cmap("tab10")
    ids = list(dict.fromkeys(int(p) for p in plan.primitive))
    colour_of = {pid: colours(k % 10) for k, pid in enumerate(ids)}

    fig = plt.figure(figsize=(13, 7), constrained_layout=True)
    grid = fig.add_gridspec(4, 2, width_ratios=[1.2, 1])
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    for k, d in enumerate(demonstrations):
        ax3.plot(d.pose[:, 0], d.pose[:, 1], d.pose[:, 2], color="0.6", lw=0.8,
                 label="demonstrated" if k == 0 else None)
    labelled = set()
    for k, step in enumerate(plan.steps):   # per step: a primitive the task repeats is drawn once per occurrence
        idx = np.flatnonzero(plan.step == k)
        idx = np.append(idx, min(idx[-1] + 1, plan.t.shape[0] - 1))   # join to the next step's first sample
        pid = step.primitive
        # a step moved joint by joint: its DMP gives the pace, the arm's joints the path (the executed one)
        joint = step.path == "joint"
        name = f"replayed: primitive {pid}" + (" (dotted: its DMP's path; moved joint by joint)" if joint else "")
        ax3.plot(plan.pose[idx, 0], plan.pose[idx, 1], plan.pose[idx, 2], color=colour_of[pid],
                 lw=1.4 if joint else 2.2, ls=":" if joint else "-", label=None if pid in labelled else name)
        labelled.add(pid)
    if executed is not None:
        ax3.plot(executed[:, 1], executed[:, 2], executed[:, 3], color="k", lw=0.9, label="executed")
    if reference is not None:
        ax3.plot(reference.pose[:, 0], reference.pose[:, 1], reference.pose[:, 2], color="k", lw=1.2, ls="--",
                 label="reference")
    for step in plan.steps:
        ax3.scatter(*step.goal[:3], color=colour_of[step.primitive], marker="x", s=60)
    for name, pose in (objects or {}).items():
        ax3.scatter(*np.asarray(pose)[:3], color="k", marker="s", s=40)
        ax3.text(*np.asarray(pose)[:3], f"  {name}", fontsize=9)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.legend(loc="upper left", fontsize=8)

    channels = [("x (m)", lambda P, F: P[:, 0]), ("y (m)", lambda P, F: P[:, 1]), ("z (m)", lambda P, F: P[:, 2]),
                ("fingers", lambda P, F: F)]
    for row, (label, get) in enumerate(channels):
        ax = fig.add_subplot(grid[row, 1])
        for d in demonstrations:
            ax.plot(d.t - d.t[0], get(d.pose, d.fingers), color="0.65", lw=0.8)
        values = get(plan.pose, plan.fingers)
        for k, step in enumerate(plan.steps):
            idx = np.flatnonzero(plan.step == k)
            ax.plot(plan.t[idx], values[idx], color=colour_of[step.primitive], lw=1.8)
        if executed is not None:
            P = executed[:, 1:4]
            F = executed[:, 8] if executed.shape[1] > 8 else np.full(len(P), np.nan)
            ax.plot(executed[:, 0] - executed[0, 0], get(P, F), color="k", lw=0.8)
        if reference is not None:
            ax.plot(reference.t - reference.t[0], get(reference.pose, reference.fingers), color="k", lw=1.0,
                    ls="--")
        ax.set_ylabel(label)
        if row == len(channels) - 1:
            ax.set_xlabel("t (s)")
        else:
            ax.tick_params(labelbottom=False)
    fig.suptitle(title or f"{plan.task}: demonstrated (grey) and replayed for the new configuration")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
