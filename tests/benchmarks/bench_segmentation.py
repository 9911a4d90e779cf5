"""Segmentation benchmark (run by hand; prints figures, asserts nothing).

    .venv/bin/python tests/benchmarks/bench_segmentation.py [--mocap6 DIR] [--seeds 3] [--chains 15]
        [--iterations 1500] [--workers 2] [--skip-mocap6] [--skip-jaco] [--truth-joint] [--truth-start ITERATIONS]
        [--set key=value ...]
    .venv/bin/python tests/benchmarks/bench_segmentation.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
one seed, one chain of 3 iterations in this process (--workers 1), for mocap6 and the JACO-like demonstrations
alike; options given with it still apply.

1. mocap6 (Fox et al.; by default ../shared/data/mocap6 beside the repository, skipped, saying so, when it is not
   there; a --mocap6 DIR given must exist): normalized Hamming distance after Hungarian matching, scored as the data
   set's README says (all sequences concatenated, the first step of each excluded under AR(1), unmatched estimated
   states count as errors), median and worst over several run seeds; seconds per iteration per chain beside the
   quoted references (Fox toolbox 0.78 s, Hughes' NPBayesHMM 0.52 s per iteration under Octave on 2 cores; quoted,
   not rerun here). --truth-joint also prints the collapsed joint log p(y, F, z) (BPARHMM.md section 4) of the
   ground-truth segmentation (z = the human labels, F = each sequence's set of labels) beside the selected sample's,
   term by term, under the same priors and preprocessing: a diagnostic of whether the sampler misses a better state
   (truth higher) or the model prefers more features (truth lower). It reads the labels only to score them.
   --truth-start N runs one chain (the first of seed 0) for N iterations from the ground truth instead of the default
   initialisation and prints its best joint, features and Hamming: whether states near the truth score higher than
   what the default chains find (a search problem) or the chain leaves them (the model prefers others).
2. The binding speed target: 15 chains x 1500 iterations on six synthetic JACO-like demonstrations (about 300 steps,
   7 channels) on the given number of workers, wall time (target < 5 min on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learning.segmentation import SegmentationSettings, segment  # noqa: E402
from learning.segmentation.synthetic import switching_var  # noqa: E402
from learning.tabular import read_numeric_csv  # noqa: E402

DEFAULT_MOCAP6 = Path(__file__).resolve().parents[3] / "shared" / "data" / "mocap6"
# Budgets: the full one and --tiny's; an option given on the command line wins over either (None: the settings').
FULL = {"seeds": 3, "chains": None, "iterations": None, "workers": 2, "jaco_chains": 15, "jaco_iterations": 1500}
TINY = {"seeds": 1, "chains": 1, "iterations": 3, "workers": 1, "jaco_chains": 1, "jaco_iterations": 3}
MOCAP6_FILES = ("13_29.csv", "13_30.csv", "13_31.csv", "14_06.csv", "14_14.csv", "14_20.csv")
FOX_TOOLBOX_S_PER_IT = 0.78
HUGHES_S_PER_IT = 0.52


def hamming(estimated: list[np.ndarray], truth: list[np.ndarray]) -> float:
    """Normalized Hamming distance after the best one-to-one matching (unmatched estimated states are errors)."""
    est = np.concatenate(estimated)
    tru = np.concatenate(truth)
    e_ids, e = np.unique(est, return_inverse=True)
    t_ids, t = np.unique(tru, return_inverse=True)
    overlap = np.zeros((e_ids.size, t_ids.size))
    np.add.at(overlap, (e, t), 1)
    rows, cols = linear_sum_assignment(-overlap)
    return 1.0 - overlap[rows, cols].sum() / est.size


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
                   iterations: int) -> None:
    """One chain started at the ground-truth labelling (and the settings' starting hyperparameters)."""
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
    print(f"mocap6 chain started at the ground truth, {iterations} iterations ({time.perf_counter() - t0:.1f} s): "
          f"best joint {out.best_log_joint:.1f} at iteration {out.best_iteration + 1} with {out.best_F.shape[1]} "
          f"features, Hamming {hamming(out.best_z, truth):.3f}; final: {out.final_F.shape[1]} features, Hamming "
          f"{hamming(out.final_z, truth):.3f}; the truth itself "
          f"{joint_terms(scaled, truth, settings)['with_hyperprior']:.1f}", flush=True)


def load_mocap6(folder: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    series, labels = [], []
    for name in MOCAP6_FILES:
        _, data, kept = read_numeric_csv(folder / name, keep=("label",), keep_numeric=True)
        series.append(data)
        labels.append(kept["label"].astype(int))
    return series, labels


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap6", help=f"the mocap6 folder (default {DEFAULT_MOCAP6}, skipped when absent)")
    ap.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    ap.add_argument("--seeds", type=int, help="mocap6 run seeds (default 3)")
    ap.add_argument("--chains", type=int, help="mocap6 chains per seed (default: the settings')")
    ap.add_argument("--iterations", type=int, help="mocap6 iterations (default: the settings')")
    ap.add_argument("--workers", type=int, help="chain worker processes (default 2)")
    ap.add_argument("--skip-mocap6", action="store_true")
    ap.add_argument("--skip-jaco", action="store_true")
    ap.add_argument("--truth-joint", action="store_true",
                    help="also print the ground truth's collapsed joint beside the selected sample's (mocap6)")
    ap.add_argument("--truth-start", type=int, default=0, metavar="ITERATIONS",
                    help="also run one chain from the ground truth for this many iterations (mocap6 diagnostic)")
    ap.add_argument("--set", nargs="*", default=[], help="settings overrides key=value (JSON values)")
    args = ap.parse_args()
    budget = dict(TINY if args.tiny else FULL)
    for key in ("seeds", "chains", "iterations", "workers"):
        if getattr(args, key) is None:
            setattr(args, key, budget[key])
    if args.tiny:
        print("bench_segmentation --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")
    if args.mocap6 is not None and not Path(args.mocap6).is_dir():
        ap.error(f"--mocap6 {args.mocap6}: no such folder")
    mocap6 = Path(args.mocap6) if args.mocap6 is not None else DEFAULT_MOCAP6
    base = replace(SegmentationSettings(workers=args.workers), **parse_overrides(args.set))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start (shared machine)")
    print(f"settings: {json.dumps({k: v for k, v in base.to_dict().items()})}")
    if not args.skip_mocap6 and not mocap6.is_dir():
        print(f"mocap6: skipped, the data set is not at {mocap6} (give --mocap6 DIR)", flush=True)
    elif not args.skip_mocap6:
        series, truth = load_mocap6(mocap6)
        truth = [t[base.ar_order:] for t in truth]
        s = replace(base, chains=args.chains or base.chains, iterations=args.iterations or base.iterations)
        if args.truth_start > 0:
            run_from_truth(series, truth, s, args.truth_start)
        scores, per_it, cpu_per_it, joints, nprims = [], [], [], [], []
        for seed in range(args.seeds):
            t0, c0 = time.perf_counter(), cpu_seconds()
            r = segment(series, replace(s, seed=seed))
            wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
            workers = min(s.workers or os.cpu_count() or 1, s.chains)
            per_it.append(wall * workers / (s.chains * s.iterations))
            cpu_per_it.append(cpu / (s.chains * s.iterations))
            est = [lab[s.ar_order:] for lab in r.labels]
            scores.append(hamming(est, truth))
            joints.append(r.log_joint)
            nprims.append(r.n_primitives)
            print(f"mocap6 seed {seed}: Hamming {scores[-1]:.3f}, {r.n_primitives} primitives, log joint "
                  f"{r.log_joint:.1f}, wall {wall:.1f} s, CPU {cpu:.1f} s ({s.chains} chains x {s.iterations} it, "
                  f"{workers} workers)",
                  flush=True)
            if args.truth_joint:
                print_truth_joint(series, truth, est, r, replace(s, seed=seed))
        print(f"mocap6 Hamming over {args.seeds} seeds: median {np.median(scores):.3f}, worst {max(scores):.3f} "
              f"(target <= 0.25, aim 0.20; AOAS best 'nearly 0.20' after 25 chains x 10 h)")
        print(f"mocap6 seconds per iteration per chain: {np.median(per_it):.4f} s wall-based (wall x workers / "
              f"(chains x iterations), includes start-up and other users' load), {np.median(cpu_per_it):.4f} s of "
              f"CPU; quoted references, not rerun: Fox toolbox "
              f"{FOX_TOOLBOX_S_PER_IT} s, Hughes NPBayesHMM {HUGHES_S_PER_IT} s (Octave, 2 cores); aim 0.025 s")
    if not args.skip_jaco:
        demos = jaco_like_demos(np.random.default_rng(12345))
        s = replace(base, chains=budget["jaco_chains"], iterations=budget["jaco_iterations"])
        t0, c0 = time.perf_counter(), cpu_seconds()
        r = segment(demos, s)
        wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
        full = (s.chains, s.iterations) == (FULL["jaco_chains"], FULL["jaco_iterations"])
        target = "target < 300 s on 2 cores" if full else "the target is for 15 x 1500"
        print(f"JACO-like: 6 demos x ~300 steps x 7 channels, {s.chains} chains x {s.iterations} iterations on "
              f"{s.workers} workers: wall {wall:.1f} s ({target}), CPU {cpu:.1f} s (= {cpu / 2:.1f} s wall on 2 idle "
              f"cores), {cpu / (s.chains * s.iterations) * 1e3:.1f} ms CPU per iteration per chain; "
              f"{r.n_primitives} primitives, load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
