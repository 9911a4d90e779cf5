"""Segmentation benchmark: every named model side by side on four data sets (run by hand; prints figures, asserts
nothing).

    .venv/bin/python tests/benchmarks/bench_segmentation.py [--models paper,var1,affine2]
        [--datasets mocap6,demo,affine,robot] [--seeds 3] [--chains 15] [--iterations 1500] [--workers 2]
        [--mocap6 DIR] [--demo-cache DIR] [--demo-seed 0] [--json FILE] [--skip-jaco] [--truth-joint]
        [--truth-start ITERATIONS] [--set key=value ...]
    .venv/bin/python tests/benchmarks/bench_segmentation.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
one seed, one chain of 3 iterations in this process (--workers 1) for every model and data set, one demonstration
per task instead of the demo's 6 + 8, and 1 x 3 for the JACO-like speed check; options given with it still apply.

Every model of learning.segmentation.models.MODELS (or --models) is built with model.settings(10 Hz, chains,
iterations, seed, workers, then the --set overrides) and run on each data set (or --datasets), once per run seed
0 .. seeds - 1. A model that leaves still samples out (`moves`) does so on the demo and robot sets, as `wmra learn`
does on demonstrations, and segments mocap6 and the affine set whole; `strokes` segments the demo and robot sets
stroke by stroke and the others as `var1`. Before each timed run, one untimed chain of at most 3 iterations runs
in this process on the same data, so that loading the compiled kernels is not timed (the chain workers are forked
from this process).

Data sets (all at 10 Hz):
1. mocap6 (Fox et al.; by default ../shared/data/mocap6 beside the repository, skipped, saying so, when it is not
   there; a --mocap6 DIR given must exist): all 12 channels, scored as the data set's README says: all sequences
   concatenated, the first step of each excluded (2058 steps, for every model whatever its AR order), unmatched
   estimated states count as errors. --truth-joint prints, per model and seed, the collapsed joint log p(y, F, z)
   (docs/segmentation.md, mathematics section 4) of the ground truth (z = the human labels, F = each sequence's
   set of labels) beside the selected sample's, term by term, under the same priors and preprocessing: whether the
   sampler misses a better state (truth higher) or the model prefers more features (truth lower). --truth-start N
   runs, per model, one chain (the first of seed 0) for N iterations from the ground truth and prints its best
   joint, features and Hamming.
2. demo: the demo's demonstrations by the simulated teacher (controller.experiments.pipeline, teacher seed
   --demo-seed, as `wmra demo --seed`), generated once into --demo-cache (default: a temporary folder, removed at the
   end; a folder given keeps them for the next run, which reuses them when seed and count match). Both tasks are
   segmented together as `wmra learn` does (resampled to 10 Hz, one orientation reference over all, the segmentation
   channels) and each task is scored against its `phase` column (controller.experiments.scoring).
3. affine: synthetic affine switching VAR(1) with known labels, y_t = mu_k + A_k (y_{t-1} - mu_k) + e_t: five
   behaviours, each with its own mean shared by all series, 8 series x 200 steps x 4 channels, three behaviours per
   series, runs of at least 1 s (mean 3 s).
4. robot: synthetic pick-and-place series with known phases (learning.segmentation.synthetic.robot_like: minimum-
   jerk legs between rests at several places, a constant quaternion, fingers), 8 series of about 20 s.

Per (model, data set), medians over the seeds: Hamming after Hungarian matching (with seeds > 1 also the worst);
boundary F1 within 1 s (10 steps), with its precision and recall; purity; the moving-order agreement (demo and
robot, where phases are motions); segments per series (mean, range); distinct primitives; wall seconds of the run
and CPU seconds (this process and its finished children) per iteration per chain. One Markdown table per data set,
models as rows, then the models' mocap6 CPU per iteration per chain against the speed target (at most twice var1's
documented 0.027 s), then the JACO-like speed check: 15 chains x 1500 iterations of the default model on six
synthetic JACO-like demonstrations (about 300 steps, 7 channels), wall time (target < 5 min on 2 cores). --json
FILE writes every figure, per seed, with the settings each model resolved to.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from controller.experiments.scoring import (boundaries, boundary_agreement, matched_hamming,  # noqa: E402
                                            moving_orders, order_agreement, purity)
from learning.segmentation import SegmentationSettings, segment  # noqa: E402
from learning.segmentation.models import SegmentationModel  # noqa: E402
from learning.demonstrations import Demonstration, fill_still_labels  # noqa: E402
from learning.segmentation.models import DEFAULT_MODEL, MODELS  # noqa: E402
from learning.segmentation.synthetic import (robot_like, stable_dynamics,  # noqa: E402
                                             switching_affine_var)
from learning.tabular import read_numeric_csv  # noqa: E402

DEFAULT_MOCAP6 = Path(__file__).resolve().parents[3] / "shared" / "data" / "mocap6"
DATASETS = ("mocap6", "demo", "affine", "robot")
RATE_HZ = 10.0
# Budgets: the full one and --tiny's; an option given on the command line wins over either (None: the settings').
FULL = {"seeds": 3, "chains": None, "iterations": None, "workers": 2, "jaco_chains": 15, "jaco_iterations": 1500}
TINY = {"seeds": 1, "chains": 1, "iterations": 3, "workers": 1, "jaco_chains": 1, "jaco_iterations": 3}
WARMUP_ITERATIONS = 3
MOCAP6_FILES = ("13_29.csv", "13_30.csv", "13_31.csv", "14_06.csv", "14_14.csv", "14_20.csv")
FOX_TOOLBOX_S_PER_IT = 0.78
HUGHES_S_PER_IT = 0.52
VAR1_DOCUMENTED_CPU_S_PER_IT = 0.027     # docs/benchmarks.md, 15 x 1500 on mocap6 (2026-12-13)
SPEED_FACTOR = 2.0                       # the default model may cost at most this times var1's figure
DEMO_CACHE_MARKER = "bench_segmentation_demos.json"


@dataclass
class DataSet:
    name: str
    description: str
    series: list[np.ndarray]                 # raw series, as segment() takes them
    truth: list[np.ndarray]                  # per series, one true label per row
    groups: dict[str, list[int]]             # scored separately: name -> indices of its series
    skip_rows: int = 0                       # rows at the start of each series left out of the scores
    moving: list[tuple[np.ndarray, np.ndarray]] | None = None   # per series (hand positions, fingers)
    demonstrations: list | None = None       # per series the Demonstration it came from (a model's still rule)


# ----------------------------------------------------------------------------------------------- data sets

def load_mocap6(folder: Path) -> DataSet:
    series, labels = [], []
    for name in MOCAP6_FILES:
        _, data, kept = read_numeric_csv(folder / name, keep=("label",), keep_numeric=True)
        series.append(data)
        labels.append(kept["label"].astype(int))
    steps = sum(len(lab) - 1 for lab in labels)
    return DataSet("mocap6", f"mocap6: {len(series)} sequences x {series[0].shape[1]} channels, {steps} scored steps "
                             f"(the first of each left out), {len({int(v) for lab in labels for v in lab})} labels",
                   series, labels, {"all": list(range(len(series)))}, skip_rows=1)


def demo_dataset(cache: Path, seed: int, workers: int, tiny: bool) -> DataSet:
    """The demo's demonstrations (generated into `cache` unless it holds these already), as `wmra learn` sees
    them; the `phase` column is read for scoring only."""
    from controller.experiments.pipeline import DemoJob, generate_demonstrations, generate_one
    from controller.experiments.scenes import EXPERIMENTS
    from learning.demonstrations import orientation_reference, read_demonstration, resample, segmentation_channels

    want = {task: 1 if tiny else scene.n_demos for task, scene in EXPERIMENTS.items()}
    folders = {task: cache / "demonstrations" / scene.name for task, scene in EXPERIMENTS.items()}
    key = {"teacher_seed": seed, "demonstrations_per_task": want}
    marker = cache / DEMO_CACHE_MARKER
    cached = (marker.is_file() and json.loads(marker.read_text()) == key
              and all(len(list(folders[t].glob("*.csv"))) == n for t, n in want.items()))
    if cached:
        print(f"demo: {sum(want.values())} demonstrations from the cache {cache}", flush=True)
    else:
        marker.unlink(missing_ok=True)
        t0 = time.perf_counter()
        if tiny:   # the first demonstration of each task, with the seed generate_demonstrations gives it
            for k, (task, folder) in enumerate(folders.items()):
                folder.mkdir(parents=True, exist_ok=True)
                for old in folder.glob("*"):
                    old.unlink()
                generate_one(DemoJob(task, 0, seed * 1000 + 100 * k, str(folder)))
        else:
            generate_demonstrations(cache, seed, workers)
        marker.write_text(json.dumps(key) + "\n")
        print(f"demo: generated {sum(want.values())} demonstrations (teacher seed {seed}) in "
              f"{time.perf_counter() - t0:.0f} s into {cache}", flush=True)
    demos, groups = [], {}
    for task, folder in folders.items():
        files = sorted(folder.glob("*.csv"))
        groups[task] = list(range(len(demos), len(demos) + len(files)))
        demos += [read_demonstration(f) for f in files]
    # as learning.skills.learn_library: the reference over the recorded samples, then resampling
    reference = orientation_reference(demos)
    resampled = [resample(d, RATE_HZ) for d in demos]
    series = [segmentation_channels(d, reference) for d in resampled]
    truth = [np.asarray(d.phase) for d in resampled]
    moving = [(d.pose[:, :3], d.fingers) for d in resampled]
    counts = " + ".join(f"{len(g)} {t}" for t, g in groups.items())
    return DataSet("demo", f"demo: {counts} demonstrations (teacher seed {seed}), {sum(len(s) for s in series)} "
                           f"steps x {series[0].shape[1]} channels at 10 Hz, segmented together, scored per task",
                   series, truth, groups, moving=moving, demonstrations=resampled)


def affine_dataset() -> DataSet:
    rng = np.random.default_rng(2026)
    n_behaviours, d = 5, 4
    dynamics = stable_dynamics(n_behaviours, d, rng, radius=0.8)
    means = list(rng.normal(0.0, 1.0, (n_behaviours, d)))
    uses = [[0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 0], [4, 0, 1], [0, 2, 4], [1, 3, 0], [2, 4, 1]]
    series, labels = switching_affine_var([200] * len(uses), dynamics, means, 0.1, 30, uses, rng, min_dwell=10)
    return DataSet("affine", f"affine: synthetic affine switching VAR(1), {len(series)} series x 200 steps x {d} "
                             f"channels, {n_behaviours} behaviours (means shared, spectral radius 0.8, noise 0.1), "
                             f"runs >= 1 s, mean 3 s",
                   series, labels, {"all": list(range(len(series)))})


def robot_dataset() -> DataSet:
    series, labels = robot_like(8, np.random.default_rng(2027), RATE_HZ)
    return DataSet("robot", f"robot: synthetic pick and place, {len(series)} series, "
                            f"{min(map(len, series))}-{max(map(len, series))} steps x 8 channels (4 of them a "
                            f"constant quaternion), 6 phases (rest, reach, grasp, carry, release, return)",
                   series, labels, {"all": list(range(len(series)))},
                   moving=[(y[:, :3], y[:, 7]) for y in series],
                   demonstrations=[Demonstration(name=f"robot{i}", t=np.arange(len(y)) / RATE_HZ, pose=y[:, :7],
                                                 fingers=y[:, 7], task="pick and place", phrases=(), objects={})
                                   for i, y in enumerate(series)])


def jaco_like_demos(rng: np.random.Generator, n: int = 6, T: int = 300, d: int = 7) -> list[np.ndarray]:
    """Six demonstrations like the JACO's at 10 Hz: 6 joint angles (rad) and the gripper (0 open .. 1 closed),
    about 300 steps each, five phases (reach, grasp, lift, pour/tilt, return) of varying length, each a
    minimum-jerk motion between per-demonstration waypoints around shared task poses, plus sensor noise."""
    home = np.array([0.0, 2.9, 1.3, -2.1, 1.4, 0.0])
    task = [home + rng.normal(0, 0.5, 6) for _ in range(4)]
    grip = [0.0, 0.0, 1.0, 1.0, 1.0, 0.0]
    demos = []
    for _ in range(n):
        poses = [home] + [p + rng.normal(0, 0.08, 6) for p in task] + [home]
        lengths = rng.dirichlet(np.full(5, 8.0)) * (T + rng.integers(-30, 31))
        rows = []
        for ph in range(5):
            m = max(int(round(lengths[ph])), 8)
            s = np.linspace(0.0, 1.0, m, endpoint=False)
            blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5          # minimum-jerk profile
            q = poses[ph] + blend[:, None] * (poses[ph + 1] - poses[ph])
            g = grip[ph] + blend * (grip[ph + 1] - grip[ph])
            rows.append(np.column_stack([q, g]))
        y = np.vstack(rows)
        y[:, :6] += rng.normal(0, 0.002, (y.shape[0], 6))
        y[:, 6] += rng.normal(0, 0.005, y.shape[0])
        demos.append(y[:, :d])
    return demos


# ----------------------------------------------------------------------------------------------- mocap6 diagnostics

def joint_terms(scaled: list[np.ndarray], labels: list[np.ndarray], settings: SegmentationSettings,
                hyper: dict | None = None) -> dict:
    """Collapsed joint of one labelling (per series, one label per modelled step t > r) under the settings' priors:
    F = each series' set of labels. hyper: hyperparameter values (default: the settings' starting values)."""
    from learning.segmentation.model import ChainState, Hyperparameters, SeriesData
    from learning.segmentation.moves.hyper import log_hyperprior
    from learning.segmentation.sampler import make_prior

    data = SeriesData.from_scaled(scaled, settings.ar_order)
    ids, z_all = np.unique(np.concatenate(labels), return_inverse=True)
    F = np.zeros((len(labels), ids.size), dtype=bool)
    series_of = np.repeat(np.arange(len(labels)), [len(lab) for lab in labels])
    F[series_of, z_all] = True
    hyp = Hyperparameters(**hyper) if hyper else Hyperparameters(settings.ibp_mass, settings.ibp_conc,
                                                                   settings.trans_alpha, settings.sticky_kappa)
    state = ChainState(data, make_prior(scaled, settings), F, z_all.astype(np.int64), hyp)
    terms = {"features": int(ids.size), "log_pF": state.log_pF(),
             "log_pz": sum(state.log_pz(i) for i in range(len(labels))), "log_m": float(state.logm.sum())}
    terms["log_joint"] = terms["log_pF"] + terms["log_pz"] + terms["log_m"]
    terms["with_hyperprior"] = terms["log_joint"] + log_hyperprior(state, settings)
    return terms


def print_truth_joint(series: list[np.ndarray], truth: list[np.ndarray], estimated: list[np.ndarray],
                      result, settings: SegmentationSettings) -> None:
    from learning.segmentation.preprocess import fit_preprocessing

    scaled = fit_preprocessing(series, settings.smooth_radius).apply(series)
    final_hyper = result.chains[result.best_chain]["final_state"]["hyperparameters"]
    # The last case scores the same two labellings on the data in its own units (degrees, zero mean per
    # sequence, no first-difference scaling: how NPBayesHMM models mocap6) with the same prior rule; K0 = k I is
    # not invariant to per-channel scaling, so this shows how much the units alone move the comparison.
    for name, data, hyper in (("starting hyperparameters", scaled, None),
                              ("the selected chain's final hyperparameters", scaled, final_hyper),
                              ("starting hyperparameters, unscaled data (NPBayesHMM's units)", series, None)):
        rows = (("truth", joint_terms(data, truth, settings, hyper)),
                ("selected sample", joint_terms(data, estimated, settings, hyper)))
        print(f"  collapsed joint at {name}:")
        for who, t in rows:
            print(f"    {who:15s} K+ {t['features']:3d}: log p*(F) {t['log_pF']:9.1f}  sum log p(z|F) "
                  f"{t['log_pz']:9.1f}  sum log m(Y_k) {t['log_m']:10.1f}  joint {t['log_joint']:10.1f} "
                  f"(+ hyperprior {t['with_hyperprior']:10.1f})")
        gap = rows[0][1]["log_joint"] - rows[1][1]["log_joint"]
        verdict = "the sampler misses a better state" if gap > 0 else "the model prefers the sampled state"
        print(f"    truth - selected: {gap:+.1f} ({verdict})")


def run_from_truth(series: list[np.ndarray], truth: list[np.ndarray], settings: SegmentationSettings,
                   iterations: int, label: str) -> None:
    """One chain started at the ground-truth labelling (truth: one label per modelled step, t > r) and the
    settings' starting hyperparameters."""
    from learning.segmentation.preprocess import fit_preprocessing
    from learning.segmentation.sampler import run_chain

    scaled = fit_preprocessing(series, settings.smooth_radius).apply(series)
    ids, z_all = np.unique(np.concatenate(truth), return_inverse=True)
    F = np.zeros((len(truth), ids.size), dtype=bool)
    series_of = np.repeat(np.arange(len(truth)), [len(t) for t in truth])
    F[series_of, z_all] = True
    bounds = np.cumsum([0] + [len(t) for t in truth])
    seed_seq = np.random.SeedSequence(0).spawn(1)[0]
    start = {"final_state": {"F": F.tolist(), "z": [z_all[a:b].tolist() for a, b in zip(bounds[:-1], bounds[1:])],
                             "hyperparameters": {"ibp_mass": settings.ibp_mass, "ibp_conc": settings.ibp_conc,
                                                 "trans_alpha": settings.trans_alpha,
                                                 "sticky_kappa": settings.sticky_kappa}},
             "rng_state": np.random.default_rng(seed_seq).bit_generator.state, "iterations_done": 0}
    t0 = time.perf_counter()
    out = run_chain(0, scaled, replace(settings, iterations=iterations), seed_seq, resume=start)

    def ham(z: list[np.ndarray]) -> float:
        return matched_hamming(z, truth)["hamming"]

    print(f"mocap6 [{label}] chain started at the ground truth, {iterations} iterations "
          f"({time.perf_counter() - t0:.1f} s): best joint {out.best_log_joint:.1f} at iteration "
          f"{out.best_iteration + 1} with {out.best_F.shape[1]} features, Hamming {ham(out.best_z):.3f}; final: "
          f"{out.final_F.shape[1]} features, Hamming {ham(out.final_z):.3f}; the truth itself "
          f"{joint_terms(scaled, truth, settings)['with_hyperprior']:.1f}", flush=True)


# ----------------------------------------------------------------------------------------------- runs and scores

def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the chain workers), user + system."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = json.loads(value) if value not in ("data", "prior", "none", "blocks", "shared", "joint",
                                                       "loglik") else value
    return out


def score(labels: list[np.ndarray], ds: DataSet, group: str) -> dict:
    """The figures of one run's labels on one scoring group."""
    idx = ds.groups[group]
    pred = [np.asarray(labels[i])[ds.skip_rows:] for i in idx]
    truth = [np.asarray(ds.truth[i])[ds.skip_rows:] for i in idx]
    b = boundary_agreement(pred, truth, RATE_HZ)      # tolerance 1 s
    p, r = b["boundary_precision"], b["boundary_recall"]
    out = {"hamming": matched_hamming(pred, truth)["hamming"], "boundary_precision": p, "boundary_recall": r,
           "boundary_f1": round(2 * p * r / (p + r), 3) if p + r > 0 else 0.0, "purity": purity(pred, truth),
           "segments": [len(boundaries(list(lab))) + 1 for lab in pred],
           "primitives": len({int(v) for lab in pred for v in lab})}
    if ds.moving is not None:
        orders = moving_orders(pred, [ds.moving[i][0][ds.skip_rows:] for i in idx],
                               [ds.moving[i][1][ds.skip_rows:] for i in idx])
        out["order_agreement"], out["order_most_frequent"] = order_agreement(orders)
    return out


def run_model(ds: DataSet, settings: SegmentationSettings, model: SegmentationModel | None = None,
              at_rests: SegmentationSettings | None = None) -> tuple[dict, object]:
    """One timed segmentation (after an untimed warm-up in this process) and its scores per group. On a data set of
    demonstrations, a model that leaves still samples out segments only the moving ones, as `wmra learn` does, and
    every still sample takes the label of the move before it; one that switches at rests runs with its `at_rests`
    settings and one behaviour per move; one that segments strokes (`strokes`) runs with its `at_rests` settings
    on one row per stroke, every sample taking its stroke's label."""
    if model is not None and model.strokes is not None and ds.demonstrations:
        return _run_strokes(ds, replace(at_rests, seed=settings.seed), model.strokes)
    if model is not None and ds.demonstrations:
        moving, switch = model.moves_of(ds.demonstrations)
    else:
        moving, switch = [np.ones(len(y), bool) for y in ds.series], None
    if switch is not None and at_rests is not None:
        settings = replace(at_rests, seed=settings.seed)
    series = [y[m] for y, m in zip(ds.series, moving)]
    r, wall, cpu = _timed(series, settings, switch)
    r.labels = [fill_still_labels(lab, m) for lab, m in zip(r.labels, moving)]
    return _run_record(ds, settings, r, wall, cpu), r


def _timed(series: list[np.ndarray], settings: SegmentationSettings, switch: list | None = None):
    """segment() after an untimed warm-up in this process: the result, wall and CPU seconds."""
    segment(series, replace(settings, chains=1, iterations=min(WARMUP_ITERATIONS, settings.iterations), workers=1),
            switch_points=switch)
    t0, c0 = time.perf_counter(), cpu_seconds()
    r = segment(series, settings, switch_points=switch)
    return r, time.perf_counter() - t0, cpu_seconds() - c0


def _run_record(ds: DataSet, settings: SegmentationSettings, r, wall: float, cpu: float) -> dict:
    workers = min(settings.workers or os.cpu_count() or 1, settings.chains)
    runs = settings.chains * settings.iterations
    return {"seed": settings.seed, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "cpu_s_per_iteration_chain": cpu / runs, "wall_s_per_iteration_chain": wall * workers / runs,
            "workers": workers, "n_primitives": int(r.n_primitives), "log_joint": float(r.log_joint),
            "groups": {g: score(r.labels, ds, g) for g in ds.groups}}


def _run_strokes(ds: DataSet, settings: SegmentationSettings, rule) -> tuple[dict, object]:
    from learning.strokes import sample_labels, stroke_descriptors, strokes_of

    strokes = [strokes_of(d, rule, RATE_HZ) for d in ds.demonstrations]
    series = [stroke_descriptors(d, s, rule) for d, s in zip(ds.demonstrations, strokes)]
    r, wall, cpu = _timed(series, settings)
    r.labels = [sample_labels(lab, s, d.n_samples) for lab, s, d in zip(r.labels, strokes, ds.demonstrations)]
    return _run_record(ds, settings, r, wall, cpu), r


def summarise(runs: list[dict], group: str) -> dict:
    """Medians over the seeds (segments: mean and range over every series of every seed)."""
    g = [run["groups"][group] for run in runs]

    def med(key: str) -> float:
        return float(np.median([x[key] for x in g]))

    segs = [n for x in g for n in x["segments"]]
    out = {"seeds": len(runs), "hamming": med("hamming"), "hamming_worst": max(x["hamming"] for x in g),
           "boundary_f1": med("boundary_f1"), "boundary_precision": med("boundary_precision"),
           "boundary_recall": med("boundary_recall"), "purity": med("purity"),
           "segments_mean": float(np.mean(segs)), "segments_min": min(segs), "segments_max": max(segs),
           "primitives": med("primitives"), "wall_s": float(np.median([run["wall_s"] for run in runs])),
           "cpu_s_per_iteration_chain": float(np.median([run["cpu_s_per_iteration_chain"] for run in runs])),
           "wall_s_per_iteration_chain": float(np.median([run["wall_s_per_iteration_chain"] for run in runs]))}
    if "order_agreement" in g[0]:
        out["order_agreement"] = med("order_agreement")
    return out


def print_table(ds: DataSet, summaries: dict[str, dict[str, dict]], budget: str) -> None:
    """One Markdown table: a row per model (per model and task where a data set is scored per task)."""
    print(f"\n{ds.description}; {budget}:\n")
    print("| model | Hamming | boundary F1 (P / R) | purity | moving-order agreement | segments per series | "
          "primitives | wall s | CPU s / it / chain |")
    print("|---|---|---|---|---|---|---|---|---|")
    for model, groups in summaries.items():
        for group, s in groups.items():
            name = model if len(groups) == 1 else f"{model}, {group}"
            ham = f"{s['hamming']:.3f}" + (f" (worst {s['hamming_worst']:.3f})" if s["seeds"] > 1 else "")
            order = f"{s['order_agreement']:.2f}" if "order_agreement" in s else "-"
            print(f"| {name} | {ham} | {s['boundary_f1']:.2f} ({s['boundary_precision']:.2f} / "
                  f"{s['boundary_recall']:.2f}) | {s['purity']:.2f} | {order} | {s['segments_mean']:.1f} "
                  f"({s['segments_min']}-{s['segments_max']}) | {s['primitives']:g} | {s['wall_s']:.1f} | "
                  f"{s['cpu_s_per_iteration_chain']:.4f} |")
    if len(next(iter(summaries.values()))) > 1:
        print("\n(the tasks are segmented in one run: a model's time is that run's, given on each of its rows)")
    print(flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    ap.add_argument("--models", help=f"comma-separated named models (default all: {','.join(MODELS)})")
    ap.add_argument("--datasets", help=f"comma-separated data sets (default all: {','.join(DATASETS)})")
    ap.add_argument("--seeds", type=int, help="run seeds 0 .. N-1 (default 3)")
    ap.add_argument("--chains", type=int, help="chains per run (default: the settings')")
    ap.add_argument("--iterations", type=int, help="iterations per chain (default: the settings')")
    ap.add_argument("--workers", type=int, help="chain worker processes, and demo generation's (default 2)")
    ap.add_argument("--mocap6", help=f"the mocap6 folder (default {DEFAULT_MOCAP6}, skipped when absent)")
    ap.add_argument("--demo-cache", help="folder for the demo's demonstrations, reused when it holds them "
                                         "(default: a temporary folder)")
    ap.add_argument("--demo-seed", type=int, default=0, help="the teacher's seed (default 0, as `wmra demo`)")
    ap.add_argument("--json", metavar="FILE", help="write every figure to this JSON file")
    ap.add_argument("--skip-jaco", action="store_true", help="leave out the JACO-like speed check")
    ap.add_argument("--truth-joint", action="store_true",
                    help="also print the ground truth's collapsed joint beside the selected sample's (mocap6)")
    ap.add_argument("--truth-start", type=int, default=0, metavar="ITERATIONS",
                    help="also run one chain from the ground truth for this many iterations (mocap6 diagnostic)")
    ap.add_argument("--set", nargs="*", default=[], help="settings overrides key=value (JSON values), every model")
    args = ap.parse_args()
    budget = dict(TINY if args.tiny else FULL)
    for key in ("seeds", "chains", "iterations", "workers"):
        if getattr(args, key) is None:
            setattr(args, key, budget[key])
    models = args.models.split(",") if args.models else list(MODELS)
    datasets = args.datasets.split(",") if args.datasets else list(DATASETS)
    for name in models:
        if name not in MODELS:
            ap.error(f"--models: unknown model {name!r} (known: {', '.join(MODELS)})")
    for name in datasets:
        if name not in DATASETS:
            ap.error(f"--datasets: unknown data set {name!r} (known: {', '.join(DATASETS)})")
    if args.mocap6 is not None and not Path(args.mocap6).is_dir():
        ap.error(f"--mocap6 {args.mocap6}: no such folder")
    mocap6 = Path(args.mocap6) if args.mocap6 is not None else DEFAULT_MOCAP6
    overrides = parse_overrides(args.set)
    if args.tiny:
        print("bench_segmentation --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")
    resolved = {m: MODELS[m].settings(RATE_HZ, chains=args.chains, iterations=args.iterations, workers=args.workers,
                                      **overrides) for m in models}
    resolved_at_rests = {m: MODELS[m].settings(RATE_HZ, at_rests=True, chains=args.chains,
                                               iterations=args.iterations, workers=args.workers, **overrides)
                         for m in models}
    any_s = next(iter(resolved.values()))
    budget_text = (f"{any_s.chains} chains x {any_s.iterations} iterations, {args.seeds} seed(s), "
                   f"{min(any_s.workers or 1, any_s.chains)} worker(s)")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start (shared machine)")
    print(f"budget: {budget_text}; models: {', '.join(models)}; overrides: {json.dumps(overrides)}", flush=True)
    report: dict = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "cores": os.cpu_count(),
                    "load_average_start": os.getloadavg()[0], "budget": budget_text, "overrides": overrides,
                    "models": {m: s.to_dict() for m, s in resolved.items()}, "datasets": {}}
    temp = None
    mocap6_cpu: dict[str, float] = {}
    for name in datasets:
        if name == "mocap6" and not mocap6.is_dir():
            print(f"mocap6: skipped, the data set is not at {mocap6} (give --mocap6 DIR)", flush=True)
            report["datasets"][name] = {"skipped": f"not at {mocap6}"}
            continue
        if name == "mocap6":
            ds = load_mocap6(mocap6)
        elif name == "demo":
            if args.demo_cache:
                cache = Path(args.demo_cache)
                cache.mkdir(parents=True, exist_ok=True)
            else:
                temp = temp or tempfile.TemporaryDirectory(prefix="bench_segmentation_demo_")
                cache = Path(temp.name)
            ds = demo_dataset(cache, args.demo_seed, args.workers, args.tiny)
        elif name == "affine":
            ds = affine_dataset()
        else:
            ds = robot_dataset()
        print(ds.description, flush=True)
        summaries: dict[str, dict[str, dict]] = {}
        report["datasets"][name] = {"description": ds.description, "models": {}}
        for model in models:
            s = resolved[model]
            if name == "mocap6" and args.truth_start > 0:
                run_from_truth(ds.series, [t[s.ar_order:] for t in ds.truth], replace(s, seed=0), args.truth_start,
                               model)
            runs = []
            for seed in range(args.seeds):
                run, result = run_model(ds, replace(s, seed=seed), MODELS[model], resolved_at_rests[model])
                runs.append(run)
                figures = "; ".join(f"{g}: Hamming {x['hamming']:.3f}, boundary F1 {x['boundary_f1']:.2f}, "
                                    f"{x['primitives']} primitives" for g, x in run["groups"].items())
                print(f"{name} [{model}] seed {seed}: {figures}; wall {run['wall_s']:.1f} s, CPU {run['cpu_s']:.1f} s "
                      f"({s.chains} chains x {s.iterations} it, {run['workers']} workers)", flush=True)
                if name == "mocap6" and args.truth_joint:
                    print_truth_joint(ds.series, [t[s.ar_order:] for t in ds.truth],
                                      [lab[s.ar_order:] for lab in result.labels], result, replace(s, seed=seed))
            summaries[model] = {g: summarise(runs, g) for g in ds.groups}
            report["datasets"][name]["models"][model] = {"runs": runs, "summary": summaries[model]}
            if name == "mocap6":
                m = summaries[model]["all"]
                mocap6_cpu[model] = m["cpu_s_per_iteration_chain"]
                print(f"mocap6 Hamming over {args.seeds} seeds: median {m['hamming']:.3f}, worst "
                      f"{m['hamming_worst']:.3f} [{model}] (target <= 0.25, aim 0.20; AOAS best 'nearly 0.20' "
                      f"after 25 chains x 10 h)")
                print(f"mocap6 seconds per iteration per chain [{model}]: {m['wall_s_per_iteration_chain']:.4f} s "
                      f"wall-based (wall x workers / (chains x iterations), includes start-up and other users' "
                      f"load), {m['cpu_s_per_iteration_chain']:.4f} s of CPU; quoted references, not rerun: Fox "
                      f"toolbox {FOX_TOOLBOX_S_PER_IT} s, Hughes NPBayesHMM {HUGHES_S_PER_IT} s (Octave, 2 cores)",
                      flush=True)
        print_table(ds, summaries, budget_text)
    if temp is not None:
        temp.cleanup()
    if mocap6_cpu:
        limit = SPEED_FACTOR * VAR1_DOCUMENTED_CPU_S_PER_IT
        print(f"mocap6 CPU per iteration per chain against the speed target (the default model, now "
              f"{DEFAULT_MODEL}, at most {SPEED_FACTOR:g} x var1's documented {VAR1_DOCUMENTED_CPU_S_PER_IT} s = "
              f"{limit:.3f} s):")
        for model, cpu in mocap6_cpu.items():
            here = f", {cpu / mocap6_cpu['var1']:.2f} x var1 in this run" if "var1" in mocap6_cpu else ""
            print(f"  {model}: {cpu:.4f} s ({cpu / VAR1_DOCUMENTED_CPU_S_PER_IT:.2f} x the documented figure{here}): "
                  f"{'within' if cpu <= limit else 'over'} the limit")
        report["mocap6_cpu_s_per_iteration_chain"] = mocap6_cpu
    if not args.skip_jaco:
        demos = jaco_like_demos(np.random.default_rng(12345))
        s = MODELS[DEFAULT_MODEL].settings(RATE_HZ, chains=budget["jaco_chains"], iterations=budget["jaco_iterations"],
                                           workers=args.workers, **overrides)
        t0, c0 = time.perf_counter(), cpu_seconds()
        r = segment(demos, s)
        wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
        full = (s.chains, s.iterations) == (FULL["jaco_chains"], FULL["jaco_iterations"])
        target = "target < 300 s on 2 cores" if full else "the target is for 15 x 1500"
        print(f"JACO-like: 6 demos x ~300 steps x 7 channels, model {DEFAULT_MODEL}, {s.chains} chains x "
              f"{s.iterations} iterations on {s.workers} workers: wall {wall:.1f} s ({target}), CPU {cpu:.1f} s "
              f"(= {cpu / 2:.1f} s wall on 2 idle cores), {cpu / (s.chains * s.iterations) * 1e3:.1f} ms CPU per "
              f"iteration per chain; {r.n_primitives} primitives, load average {os.getloadavg()[0]:.2f} at the end")
        report["jaco_like"] = {"model": DEFAULT_MODEL, "chains": s.chains, "iterations": s.iterations,
                               "wall_s": wall, "cpu_s": cpu, "n_primitives": int(r.n_primitives)}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
