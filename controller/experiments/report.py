"""The demo's outputs: figures like the seed paper's (Figures 7 and 10: segmentation bars above the data with the
boundaries; Figure 11: demonstrated versus replayed trajectory), a rerun recording of the replays, summary.json."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from controller.experiments.scenes import EXPERIMENTS

log = logging.getLogger("wmra.demo")


def plot_segmentation(path: Path, task: str, seg: dict[str, Any], demo_dir: Path) -> Path:
    """Per demonstration: a bar coloured by primitive (same colour for the same primitive everywhere) with the
    teacher's phases below it, above x, y, z and fingers with the segment boundaries drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from learning.demonstrations import read_demonstration, resample

    names, labels, phases, rate = seg["segmented_demonstrations"], seg["labels"], seg["phases"], seg["rate_hz"]
    # One colour per primitive id, the same in every panel (60 distinct colours before they repeat).
    palette = np.array([plt.get_cmap(name)(i)[:3] for name in ("tab20", "tab20b", "tab20c") for i in range(20)])
    phase_names = list(dict.fromkeys(p for ph in phases for p in ph))
    fig, axes = plt.subplots(2, len(names), figsize=(3.2 * len(names), 5.5), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 3]}, constrained_layout=True)
    for k, name in enumerate(names):
        lab = np.asarray(labels[k])
        t = np.arange(lab.size) / rate
        bar = axes[0, k]
        bar.imshow(palette[lab % len(palette)][None], aspect="auto", interpolation="nearest",
                   extent=(0, t[-1], 1, 2))
        ph = np.array([phase_names.index(p) for p in phases[k]])
        bar.imshow(np.vstack([ph, ph]), aspect="auto", cmap="Greys", vmin=-1, vmax=len(phase_names),
                   interpolation="nearest", extent=(0, t[-1], 0, 1))
        bar.set_ylim(0, 2)
        bar.set_yticks([0.5, 1.5], ["teacher", "BP-AR-HMM"], fontsize=7)
        bar.set_title(name.replace("_", " "), fontsize=8)
        bar.set_xticks([])
        demo = resample(read_demonstration(demo_dir / f"{name}.csv"), rate)
        ax = axes[1, k]
        for c, (col, label) in enumerate(((demo.pose[:, 0], "x"), (demo.pose[:, 1], "y"), (demo.pose[:, 2], "z"),
                                          (demo.fingers * 0.3, "fingers x 0.3"))):
            ax.plot(t[:len(col)], col[:len(t)], lw=1, label=label)
        for b in np.flatnonzero(np.diff(lab)) + 1:
            ax.axvline(b / rate, color="k", lw=0.8, ls="--")
        ax.set_xlabel("t (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.set_ylabel("m (base frame)", fontsize=8)
            ax.legend(fontsize=6, loc="best")
    fig.suptitle(f"{task}: BP-AR-HMM segmentation of {len(names)} demonstrations (primitive colours shared)",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_rrd(path: Path, replays: dict[str, Any]) -> Path:
    """The executed end-effector paths and fingers of the replays, one entity per task (rerun .rrd)."""
    import rerun as rr

    rec = rr.RecordingStream("wmra_demo")
    rec.save(str(path))
    for task, r in replays.items():
        executed = r["executed"]
        key = task.replace(" ", "_")
        if executed.size == 0:
            continue
        for row, prim in zip(executed[::5], r["executed_primitive"][::5]):
            rec.set_time("sim_time", duration=float(row[0]))
            rec.log(f"{key}/fingers", rr.Scalars(float(row[8])))
            rec.log(f"{key}/primitive", rr.Scalars(float(prim)))
        rec.log(f"{key}/ee_path", rr.LineStrips3D([executed[:, 1:4]]), static=True)
        plan = r["plan"]
        rec.log(f"{key}/plan", rr.LineStrips3D([plan.pose[:, :3]]), static=True)
    rec.flush()
    return path


def write_outputs(out: Path, summary: dict[str, Any], seg: dict[str, Any] | None,
                  replays: dict[str, Any]) -> dict[str, Any]:
    from learning.demonstrations import read_demonstration, read_demonstration_dir
    from learning.plan_plot import plot_plan

    from controller.experiments.scoring import nominal_file

    outputs: dict[str, Any] = {"figures": [], "errors": []}
    for task, scene in EXPERIMENTS.items():
        demo_dir = out / "demonstrations" / scene.name
        if seg and task in seg and "labels" in seg[task]:
            try:
                p = plot_segmentation(out / f"segmentation_{scene.name}.png", task, seg[task], demo_dir)
                outputs["figures"].append(str(p))
            except Exception as e:  # noqa: BLE001 - a figure never stops the demo
                outputs["errors"].append(f"segmentation figure {task}: {e}")
        if task in replays:
            try:
                nominal = nominal_file(scene.name, out / "scoring")
                p = plot_plan(out / f"replay_{scene.name}.png", replays[task]["plan"],
                              read_demonstration_dir(demo_dir), replays[task]["objects"],
                              title=f"{task}: demonstrated (grey), planned (colour) and executed (black) at the new "
                                    f"spot; dashed: the teacher there (scoring only)",
                              executed=replays[task]["executed"],
                              reference=read_demonstration(nominal) if nominal.exists() else None)
                outputs["figures"].append(str(p))
            except Exception as e:  # noqa: BLE001
                outputs["errors"].append(f"replay figure {task}: {e}")
    if replays:
        try:
            outputs["rrd"] = str(write_rrd(out / "replays.rrd", replays))
        except Exception as e:  # noqa: BLE001
            outputs["errors"].append(f"rerun recording: {e}")
    for e in outputs["errors"]:
        log.error("%s", e)
    return outputs


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    return path


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return str(value)


# What the seed paper reports (section "Robot experiment", Figures 7 and 10).
PAPER = {
    "drink water": {"segments": "5 in every demonstration", "primitives": "3: reach, pick up and put down are one "
                    "(vertical moves), grasp, move to the mouth", "repeated": "the vertical primitive (3 times)",
                    "replay": "success at location 4"},
    "pour water": {"segments": "5, the same in all 8", "primitives": "4: grasp (pick-up merged into it), move to "
                   "the cup, pour, put down; an extra still phase at the end has pour's colour",
                   "repeated": "pour's primitive, again in the still end phase", "replay": "success at location 5"},
}


def results_table(summary: dict[str, Any]) -> str:
    """A markdown table of this run side by side with what the paper reports (for the README)."""
    rows = ["| | paper | this run |", "|---|---|---|"]
    for task, entry in summary["tasks"].items():
        paper = PAPER.get(task, {})
        n_seg = entry.get("n_segments")
        rows.append(f"| **{task}**: demonstrations | {entry.get('n_demos')} | {entry.get('n_demos')} "
                    f"({entry.get('demos_succeeded_in_sim', '?')} succeed in the simulator) |")
        rows.append(f"| segments per demonstration | {paper.get('segments', '')} | {n_seg} |")
        rows.append(f"| distinct primitives | {paper.get('primitives', '')} | {entry.get('n_primitives')} |")
        rows.append(f"| repeated primitives | {paper.get('repeated', '')} | {entry.get('repeated_primitives')} |")
        rows.append(f"| Hamming vs teacher phases (matched) | not reported | {entry.get('hamming')} "
                    f"(boundaries: recall {entry.get('boundary_recall')}, precision "
                    f"{entry.get('boundary_precision')}) |")
        rows.append(f"| purity; moving-order agreement | not reported | {entry.get('purity')}; "
                    f"{entry.get('order_agreement_moving')} |")
        fidelity = entry.get("replay_vs_teacher") or {}
        rows.append(f"| replay vs the teacher's nominal path (DTW) | not reported | mean {fidelity.get('mean_m')} m, "
                    f"max {fidelity.get('max_m')} m, {fidelity.get('duration_s')} s "
                    f"({fidelity.get('duration_ratio')} x the demonstrations' mean) |")
        d = entry.get("distances", {})
        if task == "drink water":
            measured = (f"straw-mouth min {d.get('min_straw_to_mouth_m')} m, held "
                        f"{d.get('longest_straw_at_mouth_s')} s; bottle upright on table: "
                        f"{d.get('bottle_upright_on_table')}")
        else:
            measured = (f"max tilt {d.get('max_bottle_tilt_deg')} deg, opening-cup "
                        f"{d.get('min_opening_to_cup_xy_while_tilted_m')} m while tilted; upright on table: "
                        f"{d.get('bottle_upright_on_table')}")
        if "error" in d:
            measured = f"not replayed: {d['error']}"
        rows.append(f"| replay at the new spot | {paper.get('replay', '')} | "
                    f"{'success' if entry.get('replay_success') else 'failure'} ({measured}) |")
    s = summary.get("settings", {})
    rows.append(f"| budget, wall time | 15 chains x 1500 iterations | {s.get('chains')} x {s.get('iterations')}, "
                f"{summary.get('wall_time_s')} s |")
    return "\n".join(rows) + "\n"
