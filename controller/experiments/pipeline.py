"""The whole experiment, end to end (seed paper Figure 3): demonstrations by the simulated teacher -> joint
segmentation and learning (`wmra learn`'s code path) -> the library -> a plan for the new bottle spot ->
replay through the controller's own path (controller.trajectory.plan_trajectory: planner, IK, ruckig; then
controller.loop.ControlLoop at 100 Hz with the one safety filter) on the simulated arm -> measurements.

What crosses from the teacher to learning is only the demonstration files (CSV + JSON); the `phase` column is
never read by learning. Replay gets only the library, the task instruction and the object poses read from the
simulated world at the new spot. Each stage's failure is caught, logged and reported in the summary; the next
stages that do not depend on it still run.
"""

from __future__ import annotations

import logging
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.experiments import scenes as scenes_mod
from controller.experiments.scenes import EXPERIMENTS, ExperimentScene

log = logging.getLogger("wmra.demo")

REPLAY_TIMEOUT_S = 240.0            # simulated seconds a replay may take before it counts as failed
SCORING_RATE_HZ = 10.0              # the replay and the teacher's nominal path are compared at this rate
TEACHER_ATTEMPTS = 5


@dataclass(frozen=True)
class DemoJob:
    scene: str                      # the task name (EXPERIMENTS key)
    index: int                      # 0-based demonstration number within the task
    seed: int
    directory: str


def _demo_name(scene: ExperimentScene, index: int) -> str:
    spot = scene.demo_spot_of(index) + 1
    return f"{scene.name}_spot{spot}_demo{index + 1}"


def generate_one(job: DemoJob) -> dict[str, Any]:
    """One demonstration (runs in a worker process): the teacher's key points, followed and recorded on the
    service's key-point path in the simulator -> CSV + JSON. Returns what was recorded and the teacher's figures."""
    from controller.experiments import following, teacher
    from controller.trajectory import ReplayError

    scene = EXPERIMENTS[job.scene]
    rng = np.random.default_rng(job.seed)
    spot = scene.demo_spots_xy_m[scene.demo_spot_of(job.index)]
    name = _demo_name(scene, job.index)
    path = Path(job.directory) / f"{name}.csv"
    # A key point the arm cannot follow is placed again, as a teacher would nudge the joystick: new scatter, same
    # task.
    for attempt in range(1, TEACHER_ATTEMPTS + 1):
        keypoints = teacher.teacher_keypoints(scene, spot, rng)
        try:
            recorded = following.record_demonstration(scene, spot, keypoints, path,
                                                      str(scene.demo_spot_of(job.index) + 1))
            break
        except ReplayError:
            if attempt == TEACHER_ATTEMPTS:
                raise
    return {"name": name, "path": str(path), "duration_s": round(recorded.duration_s, 2),
            "n_samples": recorded.n_samples, "outcome": recorded.outcome,
            "speeds": [round(k.speed, 3) for k in keypoints if not k.through],
            "holds_s": [round(k.hold_s, 2) for k in keypoints if not k.through], "teacher_attempts": attempt}


def generate_demonstrations(out: Path, seed: int, workers: int) -> dict[str, list[dict]]:
    """All demonstrations of both experiments, in parallel processes; results per task in order."""
    jobs = []
    for k, (task, scene) in enumerate(EXPERIMENTS.items()):
        directory = out / "demonstrations" / scene.name
        directory.mkdir(parents=True, exist_ok=True)
        for old in directory.glob("*"):
            old.unlink()
        for i in range(scene.n_demos):
            jobs.append(DemoJob(task, i, seed * 1000 + 100 * k + i, str(directory)))
    results: dict[str, list[dict]] = {task: [] for task in EXPERIMENTS}
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        for job, result in zip(jobs, pool.map(generate_one, jobs)):
            results[job.scene].append(result)
            log.info("demonstration %s: %.1f s, task %s in the simulator", result["name"], result["duration_s"],
                     "succeeded" if result["outcome"]["success"] else "FAILED")
    return results


def learn(out: Path, config, chains: int, iterations: int, seed: int, workers: int) -> Path:
    """`learning.learn` on both experiments' demonstrations together (one joint segmentation), into a fresh
    library, with the [learning] settings and this budget."""
    from controller.learning_options import learn_settings
    from learning.learn import learn as learn_library

    library = out / "library.sqlite"
    if library.exists():
        library.unlink()
    dirs = [out / "demonstrations" / s.name for s in EXPERIMENTS.values()]
    settings = learn_settings(config, chains=chains, iterations=iterations, seed=seed, workers=workers)
    learn_library(library, dirs, settings)
    return library


def segmentation_report(library: Path) -> dict[str, dict[str, Any]]:
    """Per task: the segmenter's labels against the teacher's phases (read back from the stored demonstrations:
    the `phase` column is used here, for scoring only), segments per demonstration, primitives, frames."""
    from learning.demonstrations import read_demonstration, resample
    from learning.library import read_library

    from controller.experiments.scoring import (boundary_agreement, matched_hamming, moving_orders, order_agreement,
                                                purity)

    content = read_library(library)
    rate = float(content.settings.get("rate_hz", 10.0))
    by_demo: dict[str, list] = {}
    for seg in content.segments:
        by_demo.setdefault(seg.demonstration, []).append(seg)
    report: dict[str, dict[str, Any]] = {}
    for task, scene in EXPERIMENTS.items():
        directory = library.parent / "demonstrations" / scene.name
        names, predicted, truth, orders, positions, fingers = [], [], [], [], [], []
        for csv in sorted(directory.glob("*.csv")):
            demo = resample(read_demonstration(csv), rate)
            segs = sorted(by_demo.get(demo.name, []), key=lambda s: s.start_row)
            if not segs:
                continue
            labels = np.full(demo.n_samples, segs[0].primitive_id)
            for s in segs:
                labels[s.start_row:min(s.end_row, demo.n_samples)] = s.primitive_id
            names.append(demo.name)
            predicted.append(labels.tolist())
            truth.append(list(demo.phase))
            orders.append([s.primitive_id for s in segs])
            positions.append(demo.pose[:, :3])
            fingers.append(demo.fingers)
        if not names:
            report[task] = {"error": "no segments stored for this task's demonstrations"}
            continue
        distinct = sorted({p for o in orders for p in o})
        repeated = sorted({p for o in orders for p in o if o.count(p) > 1})
        t = content.tasks.get(task)
        task_order = list(t.primitives) if t is not None else []
        frames = {str(p): content.primitives[p].frame.frame for p in distinct if p in content.primitives}
        scores = matched_hamming(predicted, truth)
        moving = moving_orders(predicted, positions, fingers)
        agreement, common = order_agreement(moving)
        report[task] = {"segmented_demonstrations": names, "n_segments": [len(o) for o in orders],
                        "orders": orders, "task_primitives": task_order, "n_primitives": len(distinct),
                        "repeated_primitives": repeated, "frames": frames, "hamming": scores["hamming"],
                        "hamming_matching": {str(k): v for k, v in scores["matching"].items()},
                        **boundary_agreement(predicted, truth, rate), "purity": purity(predicted, truth),
                        "orders_moving": [list(o) for o in moving], "order_agreement_moving": agreement,
                        "order_moving_most_frequent": common, "labels": predicted, "phases": truth,
                        "rate_hz": rate}
    report["_segmentation"] = dict(content.last_run.get("segmentation", {}))
    return report


def nominal_path(scene: ExperimentScene, spot_xy_m: tuple[float, float], directory: Path) -> np.ndarray:
    """The teacher's nominal demonstration at a spot (no scatter, nominal speeds, no random pauses), recorded on the
    simulated arm into `directory` (scoring.nominal_file) for scoring only (never learned from); its hand positions at
    SCORING_RATE_HZ."""
    from learning.demonstrations import read_demonstration, resample

    from controller.experiments import following, teacher
    from controller.experiments.scoring import nominal_file

    keypoints = teacher.teacher_keypoints(scene, spot_xy_m, teacher.NominalDraws())
    directory.mkdir(parents=True, exist_ok=True)
    path = nominal_file(scene.name, directory)
    for old in (path, path.with_suffix(".json")):
        old.unlink(missing_ok=True)
    following.record_demonstration(scene, spot_xy_m, keypoints, path, "nominal")
    return resample(read_demonstration(path), SCORING_RATE_HZ).pose[:, :3]


def replay_fidelity(executed: np.ndarray, nominal_m: np.ndarray, demo_durations_s: list[float]) -> dict[str, float]:
    """The executed replay (rows t, x, y, z, ...) against the teacher's nominal path at the same spot: DTW distances
    at SCORING_RATE_HZ, and the replay's duration over the demonstrations' mean."""
    from controller.experiments.scoring import path_distance

    times = executed[:, 0]
    rows = np.searchsorted(times, np.arange(times[0], times[-1] + 1e-9, 1.0 / SCORING_RATE_HZ))
    fidelity = path_distance(executed[np.minimum(rows, len(times) - 1), 1:4], nominal_m)
    duration = float(times[-1])
    fidelity["duration_s"] = round(duration, 2)
    fidelity["duration_ratio"] = round(duration / float(np.mean(demo_durations_s)), 3) if demo_durations_s else None
    return fidelity


def replay(scene: ExperimentScene, library: Path, config, on_step=None,
           spot_xy_m: tuple[float, float] | None = None) -> dict[str, Any]:
    """Replay the task with the bottle at `spot_xy_m` (world frame; default the scene's new spot) through the
    controller's replay path, on a fresh simulated arm; returns the monitor's verdict, the plan's summary and the
    executed path."""
    from learning.library import read_library
    from learning.planner import plan_task

    from controller.experiments.scene_arm import SceneArm
    from controller.experiments.scoring import TaskMonitor
    from controller.modes import Mode
    from controller.trajectory import PlanJob, PlanSettings, plan_trajectory

    with SceneArm(scene, scene.new_spot_xy_m if spot_xy_m is None else spot_xy_m, config) as arm:
        driver, loop = arm.driver, arm.loop
        # The simulated arm's perception, as `wmra serve` has it: the scene's objects where they now are, and the
        # user's mouth (the safety profile's face zone, in every scene).
        objects = {name: pose for name, pose in driver.object_poses().items()
                   if name in scene.objects or name == "mouth"}
        state = driver.read_state()
        settings = replace(PlanSettings.from_config(config), library=str(library))
        job = PlanJob("demo", scene.task, objects, np.asarray(state.q_rad, float), np.asarray(state.ee_pose, float),
                      float(np.mean(state.fingers)), arm.limits, settings)
        t_plan = time.perf_counter()
        trajectory = plan_trajectory(job)
        plan_s = time.perf_counter() - t_plan
        content = read_library(library)
        plan = plan_task(content, scene.task, objects,
                         start=np.concatenate([state.ee_pose, [float(np.mean(state.fingers))]]))
        arm.step()                                    # disconnected -> idle
        loop.begin_task("demo", scene.task)
        loop.start_trajectory(trajectory)
        monitor = TaskMonitor(scene.task, driver.timing.control_period_s)
        executed, primitives = [], []

        def each(t_s: float) -> None:
            s = driver.read_state()
            executed.append([t_s, *s.ee_pose, float(np.mean(s.fingers))])
            primitives.append(-1 if loop.primitive is None else int(loop.primitive))
            if on_step is not None:
                on_step(driver, t_s, loop)

        finished = arm.run(Mode.REPLAYING, monitor, REPLAY_TIMEOUT_S, each)
        result = arm.verdict(monitor)
        result["replay_finished"] = bool(finished)
        result["success"] = bool(result["success"] and finished)
        result["events"] = [e for e in arm.events if e["event"] != "mode" or e.get("mode") != "replaying"]
        result["stats"] = {"planning_s": round(plan_s, 2), "trajectory_s": round(float(trajectory.t_s[-1]), 2),
                           "plan_s": round(float(plan.duration_s), 2)}
        return {"verdict": result, "plan": plan, "objects": objects, "executed": np.array(executed),
                "executed_primitive": np.array(primitives)}


def run_pipeline(out: Path, config, chains: int, iterations: int, seed: int, workers: int) -> dict[str, Any]:
    """Everything, stage by stage; a failed stage is recorded (message and traceback in the log) and the
    summary says what was not done."""
    from controller.experiments import report

    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"tasks": {}, "settings": {"chains": chains, "iterations": iterations, "seed": seed,
                                                         "workers": workers}, "stages": {}, "errors": []}
    for task, scene in EXPERIMENTS.items():
        scenes_mod.check_scene(scene)
        summary["tasks"][task] = {
            "scene": scene.name, "n_demos": scene.n_demos, "phases": list(scene.phases),
            "demo_spots_world_xy_m": [list(s) for s in scene.demo_spots_xy_m],
            "new_spot_world_xy_m": list(scene.new_spot_xy_m),
            "new_spot_distance_to_demo_spots_m": [round(d, 3) for d in scenes_mod.new_spot_distances_m(scene)]}

    def stage(name: str, fn):
        t = time.perf_counter()
        try:
            value = fn()
            summary["stages"][name] = {"ok": True, "wall_s": round(time.perf_counter() - t, 1)}
            return value
        except Exception as e:  # noqa: BLE001 - reported, and the demo goes on with what it has
            log.error("demo stage %s failed: %s", name, e)
            log.debug("%s", traceback.format_exc())
            summary["stages"][name] = {"ok": False, "wall_s": round(time.perf_counter() - t, 1), "error": str(e)}
            summary["errors"].append(f"{name}: {e}")
            return None

    log.info("demo: 1/4 demonstrations by the simulated teacher (%d + %d)", *(s.n_demos for s in EXPERIMENTS.values()))
    demos = stage("demonstrations", lambda: generate_demonstrations(out, seed, workers))
    if demos:
        for task, results in demos.items():
            summary["tasks"][task]["demonstrations"] = results
            summary["tasks"][task]["demo_durations_s"] = [r["duration_s"] for r in results]
            summary["tasks"][task]["demos_succeeded_in_sim"] = sum(r["outcome"]["success"] for r in results)
    library = None
    if demos:
        log.info("demo: 2/4 joint segmentation and learning (%d chains x %d iterations)", chains, iterations)
        library = stage("learn", lambda: learn(out, config, chains, iterations, seed, workers))
    seg = None
    if library is not None:
        seg = stage("segmentation_report", lambda: segmentation_report(library))
        if seg:
            summary["segmentation"] = seg.pop("_segmentation", {})
            for task, r in seg.items():
                summary["tasks"][task].update({k: v for k, v in r.items() if k not in ("labels", "phases")})
    replays: dict[str, Any] = {}
    if library is not None:
        log.info("demo: 3/4 replay at the new spots through the controller (safety filter, ruckig, 100 Hz)")
        for task, scene in EXPERIMENTS.items():
            r = stage(f"replay {task}", lambda scene=scene: replay(scene, library, config))
            entry = summary["tasks"][task]
            if r is None:
                entry["replay_success"] = False
                entry["distances"] = {"error": summary["stages"][f"replay {task}"]["error"]}
                continue
            replays[task] = r
            entry["replay_success"] = bool(r["verdict"]["success"])
            fidelity = stage(f"replay fidelity {task}", lambda scene=scene, r=r, entry=entry: replay_fidelity(
                r["executed"], nominal_path(scene, scene.new_spot_xy_m, out / "scoring"),
                entry.get("demo_durations_s", [])))
            if fidelity is not None:
                entry["replay_vs_teacher"] = fidelity
            entry["distances"] = r["verdict"]
            entry["plan"] = r["plan"].to_json_dict() if hasattr(r["plan"], "to_json_dict") else {}
            log.info("replay %r at the new spot: %s", task, "SUCCESS" if r["verdict"]["success"] else "failed")
    for task in EXPERIMENTS:
        summary["tasks"][task].setdefault("replay_success", False)
    log.info("demo: 4/4 figures and recording")
    figures = stage("report", lambda: report.write_outputs(out, summary, seg, replays))
    summary["outputs"] = figures or {}
    summary["wall_time_s"] = round(time.perf_counter() - started, 1)
    summary["status"] = "complete" if not summary["errors"] else "partial"
    return summary
