"""Many chains in parallel processes, each with its own Generator spawned from one seed (SeedSequence.spawn), so
the same seed gives the same result whatever the number of workers; then the choice of the sample reported."""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np

from learning.segmentation.consensus import central_sample
from learning.segmentation.sampler import ChainOutput, run_chain
from learning.segmentation.settings import SegmentationSettings

_queue = None


def _init_worker(queue) -> None:
    global _queue
    _queue = queue


def _run_in_worker(chain: int, scaled: list[np.ndarray], settings: SegmentationSettings,
                   seed_seq: np.random.SeedSequence, progress_every: int, resume: dict | None,
                   switch_points: list | None, held_z: list | None) -> ChainOutput:
    report = _queue.put if _queue is not None else None
    return run_chain(chain, scaled, settings, seed_seq, report, progress_every, resume, switch_points, held_z)


def run_chains(scaled: list[np.ndarray], settings: SegmentationSettings,
               progress: Callable[[str], None] | None = None, progress_every: int | None = None,
               resume: list[dict] | None = None, switch_points: list | None = None,
               held_z: list | None = None) -> list[ChainOutput]:
    """resume: per chain the saved entries of a previous result's "chains" (same seed and chain count);
    switch_points: per series the samples where its behaviour may change (None: everywhere);
    held_z: per series its modelled rows' labels held as given, or None (sampler.run_chain)."""
    seeds = np.random.SeedSequence(settings.seed).spawn(settings.chains)
    if resume is not None and len(resume) != settings.chains:
        raise ValueError(f"resume: the saved run has {len(resume)} chains, these settings ask for {settings.chains}")
    starts = resume or [None] * settings.chains
    workers = settings.workers or os.cpu_count() or 1
    workers = max(1, min(workers, settings.chains))
    every = progress_every or max(1, settings.iterations // 10)
    if workers == 1:
        return [run_chain(c, scaled, settings, seeds[c], progress, every, starts[c], switch_points, held_z)
                for c in range(settings.chains)]
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
    queue = ctx.Queue()
    stop = object()

    def forward() -> None:
        while True:
            msg = queue.get()
            if msg is stop or msg is None:
                return
            if progress is not None:
                progress(msg)

    reader = threading.Thread(target=forward, daemon=True)
    reader.start()
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(queue,)) as pool:
            futures = [pool.submit(_run_in_worker, c, scaled, settings, seeds[c], every, starts[c], switch_points,
                                   held_z) for c in range(settings.chains)]
            outputs = [f.result() for f in futures]
    finally:
        queue.put(None)
        reader.join(timeout=5)
    return outputs


@dataclass(frozen=True)
class Selected:
    chain: int
    z: list[np.ndarray]          # per series its modelled rows' labels
    log_joint: float
    iteration: int               # an index into the chain's traces of this run
    sample: str                  # how it was chosen, in words


def select_sample(outputs: list[ChainOutput], rule: str) -> Selected:
    """'joint': the chain whose best post-warm-up sample has the highest collapsed joint, and that sample;
    'loglik': the seed paper's rule, the chain with the highest final log-likelihood, and its final sample;
    'consensus': of every chain's kept samples, the one with the least mean matched Hamming distance to the others."""
    if rule == "joint":
        c = max(range(len(outputs)), key=lambda k: (outputs[k].best_log_joint, -k))
        o = outputs[c]
        return Selected(c, o.best_z, o.best_log_joint, o.best_iteration,
                        "best post-warm-up sample by collapsed joint")
    if rule == "consensus":
        pool = [(c, k) for c, o in enumerate(outputs) for k in range(len(o.kept))]
        index, _ = central_sample([outputs[c].kept[k][2] for c, k in pool])
        c, k = pool[index]
        o = outputs[c]
        iteration, joint, z_all = o.kept[k]
        cuts = np.cumsum([len(zz) for zz in o.final_z])[:-1]
        return Selected(c, np.split(z_all, cuts), joint, iteration,
                        f"of {len(pool)} samples kept after the warm-up ({len(outputs)} chains; a run shorter than "
                        f"its warm-up keeps its last), the one with the least mean matched Hamming distance to the "
                        f"others")
    c = max(range(len(outputs)), key=lambda k: (outputs[k].final_log_likelihood, -k))
    o = outputs[c]
    return Selected(c, o.final_z, o.final_log_joint, len(o.traces.log_joint) - 1, "final sample")
