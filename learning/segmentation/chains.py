"""Many chains in parallel processes, each with its own Generator spawned from one seed (SeedSequence.spawn), so
the same seed gives the same result whatever the number of workers; then chain selection."""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from typing import Callable

import numpy as np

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


def select_chain(outputs: list[ChainOutput], rule: str) -> tuple[int, str]:
    """'joint': the chain whose best post-annealing sample has the highest collapsed joint (that sample is used);
    'loglik': the seed paper's rule, the chain with the highest final log-likelihood (its final sample is used)."""
    if rule == "joint":
        best = max(range(len(outputs)), key=lambda c: (outputs[c].best_log_joint, -c))
        return best, "best"
    best = max(range(len(outputs)), key=lambda c: (outputs[c].final_log_likelihood, -c))
    return best, "final"
