"""One chain of the BP-AR-HMM sampler: initialisation, the sweep of docs/segmentation.md, mathematics section 3, traces.

A sweep (one iteration) = instantiate theta, eta -> shared-feature flips -> [prior births] -> block-sample z ->
drop eta, theta -> hyperparameters -> data-driven birth/death per series -> split-merge. Everything after the
block-sampling step works on the collapsed state (F, z), and eta, theta are redrawn at the next sweep's step 1.
Held series (SeriesData.held) keep their features and labels: every move samples the others given them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from learning.segmentation import mniw
from learning.segmentation.model import ChainState, Hyperparameters, SeriesData
from learning.segmentation.moves import births, features, hyper
from learning.segmentation.settings import SegmentationSettings

MOVES = ("flip", "birth", "death", "split", "merge", "ibp_mass", "ibp_conc", "trans_alpha", "sticky_kappa")
RECOMPUTE_EVERY = 25   # iterations between from-scratch statistics (running sums drift)


def make_prior(scaled: list[np.ndarray], settings: SegmentationSettings) -> mniw.MNIWPrior:
    """nu0 = d + nu0_extra; S0 = s0_scale x pooled covariance of first differences (scaled data; a flat channel
    gets unit variance there so S0 stays positive definite), or with a `behaviour_spread` that spread squared
    times (nu0 - d - 1) I; K0 = k0_scale I over the lags, and k0_intercept for the intercept of an affine model;
    M = 0."""
    d = scaled[0].shape[1]
    nu0 = d + settings.nu0_extra
    if settings.behaviour_spread > 0:
        S0 = settings.behaviour_spread ** 2 * (nu0 - d - 1) * np.eye(d)
    else:
        diffs = np.vstack([np.diff(y, axis=0) for y in scaled])
        cov = np.atleast_2d(np.cov(diffs, rowvar=False, bias=True)) if diffs.shape[0] > 1 else np.eye(d)
        flat = np.diag(cov) <= 1e-12
        cov[flat, :] = 0.0
        cov[:, flat] = 0.0
        cov[flat, flat] = 1.0
        S0 = settings.s0_scale * cov + 1e-6 * np.eye(d)
    precisions = [settings.k0_scale] * (d * settings.ar_order) + ([settings.k0_intercept] if settings.intercept
                                                                    else [])
    return mniw.MNIWPrior(nu0=nu0, S0=S0, K0=np.diag(precisions), M=np.zeros((d, len(precisions))))


def initial_state(data: SeriesData, prior: mniw.MNIWPrior, settings: SegmentationSettings,
                  rng: np.random.Generator, held_z: list[np.ndarray | None] | None = None) -> ChainState:
    """'shared': one feature owned by every series; 'blocks': init_blocks contiguous blocks per series of about
    equal length, each with its own unique feature (Fox uses 5, Niekum 2). `held_z`: per held series its labels
    (features 0 .. H - 1, which it owns as used); the free series start as above on features H, H + 1, ..."""
    N = data.n_series
    hyp = Hyperparameters(settings.ibp_mass, settings.ibp_conc, settings.trans_alpha, settings.sticky_kappa)
    dmin = settings.min_duration
    held_z = held_z or [None] * N
    H = max((int(z.max()) + 1 for z in held_z if z is not None), default=0)
    free = [i for i in range(N) if held_z[i] is None]
    # blocks no shorter than the minimum duration (a series too short for two gets one)
    # (where a series' behaviour may change only at its blocks' starts, the edges are block starts)
    blocks = {i: max(1, min(settings.init_blocks, data.length(i) // dmin)) for i in free}
    if data.starts is not None:
        blocks = {i: b if data.starts[i] is None else min(b, data.starts[i].size) for i, b in blocks.items()}
    K = H + (1 if settings.init == "shared" else sum(blocks.values()))
    F = np.zeros((N, K), dtype=bool)
    z_parts = []
    k = H
    for i in range(N):
        T = data.length(i)
        if held_z[i] is not None:
            F[i, np.unique(held_z[i])] = True
            z_parts.append(np.asarray(held_z[i], dtype=np.int64))
            continue
        if settings.init == "shared":
            F[i, H] = True
            z_parts.append(np.full(T, H, np.int64))
            continue
        edges = np.linspace(0, T, blocks[i] + 1).round().astype(int)
        s = data.starts[i] if data.starts is not None else None
        if s is not None:
            edges = np.append(s, T)[np.linspace(0, s.size, blocks[i] + 1).round().astype(int)]
        z = np.empty(T, np.int64)
        for b in range(blocks[i]):
            z[edges[b]:edges[b + 1]] = k
            F[i, k] = True
            k += 1
        z_parts.append(z)
    state = ChainState(data, prior, F, np.concatenate(z_parts), hyp, min_duration=dmin)
    for i in range(N):
        if held_z[i] is not None and not math.isfinite(state.log_pz(i)):
            raise ValueError(f"segment: held series {i}: its labels are impossible under these settings (a run "
                             f"shorter than the minimum duration, or a change inside a block)")
    return state


def annealing_power(iteration: int, settings: SegmentationSettings) -> float:
    """1/T_s: linear from 0 to 1 over the first anneal_iterations, then exactly 1 (AOAS section 7.3)."""
    n = settings.anneal_iterations
    return 1.0 if n <= 0 or iteration >= n else iteration / n


def tempering_power(iteration: int, settings: SegmentationSettings) -> float:
    """The likelihood exponent beta: temper_start^(1 - s/S) over the first S = temper_iterations, then exactly 1."""
    n = settings.temper_iterations
    return 1.0 if n <= 0 or iteration >= n else settings.temper_start ** (1.0 - iteration / n)


@dataclass
class Traces:
    log_joint: list[float] = field(default_factory=list)
    log_likelihood: list[float] = field(default_factory=list)
    n_features: list[int] = field(default_factory=list)
    hyper: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in
                                                                   ("ibp_mass", "ibp_conc", "trans_alpha",
                                                                    "sticky_kappa")})
    accepted: dict[str, int] = field(default_factory=lambda: {m: 0 for m in MOVES})
    proposed: dict[str, int] = field(default_factory=lambda: {m: 0 for m in MOVES})

    def count(self, move: str, accepted: int, proposed: int) -> None:
        self.accepted[move] += accepted
        self.proposed[move] += proposed

    def to_dict(self) -> dict:
        rates = {m: (self.accepted[m] / self.proposed[m] if self.proposed[m] else None) for m in MOVES}
        return {"log_joint": self.log_joint, "log_likelihood": self.log_likelihood, "n_features": self.n_features,
                "hyperparameters": self.hyper, "accepted": self.accepted, "proposed": self.proposed,
                "acceptance_rate": rates}


def sweep(state: ChainState, settings: SegmentationSettings, rng: np.random.Generator, iteration: int,
          traces: Traces | None = None, temper: bool = True) -> float:
    """One iteration; returns the seed paper's log-likelihood score of this sweep. temper=False: beta = 1 whatever
    the iteration (a resumed chain has done its warm-up)."""
    N = state.data.n_series
    state.power = tempering_power(iteration, settings) if temper else 1.0   # logm is refreshed after step 3
    prior_births = settings.births == "prior" and settings.births_per_series > 0
    extra = N * settings.births_per_series if prior_births else 0
    inst = features.instantiate(state, rng, extra)
    if settings.flips:
        a, p = features.flip_shared(state, inst, rng)
        if traces is not None:
            traces.count("flip", a, p)
    if prior_births:
        K0 = state.K
        state.F = np.ascontiguousarray(np.hstack([state.F, np.zeros((N, extra), dtype=bool)]))
        for i in state.data.free_series:
            for b in range(settings.births_per_series):
                a, p, was_birth = births.prior_birth_death(state, inst, i, rng, K0 + i * settings.births_per_series
                                                           + b)
                if traces is not None:
                    traces.count("birth" if was_birth else "death", a, p)
        # the statistics arrays follow F's new width before z uses the spare columns
        D = state.P0.shape[0]
        state.raw = np.concatenate([state.raw, np.zeros((extra, D, D))])
        state.counts = np.concatenate([state.counts, np.zeros(extra, np.int64)])
        state.logm = np.concatenate([state.logm, np.zeros(extra)])
    loglik = features.sample_states(state, inst, rng)
    state.drop_unowned()
    state.recompute_stats()
    stats = hyper.sample_hyperparameters(state, settings, rng)
    if traces is not None:
        for name, (a, p) in stats.items():
            traces.count(name, a, p)
    power = annealing_power(iteration, settings)
    if settings.births == "data":
        for i in state.data.free_series:
            for _ in range(settings.births_per_series):
                a, p, was_birth = births.data_birth_death(state, i, rng, power, settings.window_min,
                                                          settings.window_max)
                if traces is not None:
                    traces.count("birth" if was_birth else "death", a, p)
    if settings.split_merge > 0 and state.data.free_series.size >= 2:
        from learning.segmentation.moves import splitmerge
        for _ in range(settings.split_merge):
            a, p, was_split = splitmerge.split_merge(state, rng, power)
            if traces is not None:
                traces.count("split" if was_split else "merge", a, p)
    if iteration % RECOMPUTE_EVERY == 0:
        state.recompute_stats()
    return loglik


@dataclass
class ChainOutput:
    chain: int
    traces: Traces
    final_z: list[np.ndarray]
    final_F: np.ndarray
    final_log_joint: float
    final_log_likelihood: float
    best_z: list[np.ndarray]
    best_F: np.ndarray
    best_log_joint: float
    best_iteration: int
    warmup_end: int
    final_hyper: dict
    rng_state: dict
    iterations_done: int = 0
    # select = "consensus": the kept post-warm-up samples, (iteration in this run, collapsed joint, z over all rows)
    kept: list[tuple[int, float, np.ndarray]] = field(default_factory=list)


def run_chain(chain: int, scaled: list[np.ndarray], settings: SegmentationSettings, seed_seq: np.random.SeedSequence,
              progress: Callable[[str], None] | None = None, progress_every: int = 100,
              resume: dict | None = None, switch_points: list[np.ndarray | None] | None = None,
              held_z: list[np.ndarray | None] | None = None) -> ChainOutput:
    """Run one chain for settings.iterations sweeps with its own Generator (from `seed_seq`).
    resume: a chain's saved {"final_state": {"F", "z", "hyperparameters"}, "rng_state", "iterations_done"} to go
    on from (the generator continues where it stopped; iteration numbers, hence annealing, continue too).
    switch_points: per series the samples where its behaviour may change (None: everywhere; SeriesData.starts).
    held_z: per series its modelled rows' labels held as given (features 0 .. H - 1), or None where it is sampled."""
    rng = np.random.default_rng(seed_seq)
    held = None if held_z is None else [z is not None for z in held_z]
    data = SeriesData.from_scaled(scaled, settings.ar_order, settings.intercept, switch_points, held)
    prior = make_prior(scaled, settings)
    first = 0
    if resume is None:
        state = initial_state(data, prior, settings, rng, held_z)
    else:
        saved = resume["final_state"]
        F = np.array(saved["F"], dtype=bool).reshape(data.n_series, -1)
        z = np.concatenate([np.asarray(zz, dtype=np.int64) for zz in saved["z"]])
        if z.size != data.W_all.shape[0] or (F.shape[1] and z.max() >= F.shape[1]):
            raise ValueError(f"resume: chain {chain}'s saved state does not fit these series")
        state = ChainState(data, prior, F, z, Hyperparameters(**saved["hyperparameters"]),
                           min_duration=settings.min_duration)
        rng.bit_generator.state = resume["rng_state"]
        first = int(resume.get("iterations_done", 0))
    traces = Traces()
    best = (-math.inf, None, None, -1)
    # Annealing goes on by absolute iteration numbers; tempering belongs to the first run only (its length is a
    # fraction of that run's budget, always shorter than the run, so a saved chain has finished it).
    warmup_end = settings.warmup_iterations if resume is None else settings.anneal_iterations
    keep = kept_iterations(max(warmup_end, first), first + settings.iterations, settings.consensus_samples) \
        if settings.select == "consensus" else set()
    kept: list[tuple[int, float, np.ndarray]] = []
    for it in range(first, first + settings.iterations):
        loglik = sweep(state, settings, rng, it, traces, temper=resume is None)
        joint = state.log_joint() + hyper.log_hyperprior(state, settings)
        traces.log_joint.append(float(joint))
        traces.log_likelihood.append(float(loglik))
        traces.n_features.append(int(state.K))
        for name, v in state.hyper.as_dict().items():
            traces.hyper[name].append(float(v))
        if it >= warmup_end and joint > best[0]:
            best = (joint, state.z_all.copy(), state.F.copy(), it - first)
        if it in keep:      # int32: half the memory of a chain's samples on long series
            kept.append((it - first, float(joint), state.z_all.astype(np.int32)))
        done = it + 1 - first
        if progress is not None and (done % progress_every == 0 or done == settings.iterations):
            progress(f"chain {chain}: iteration {done}/{settings.iterations}, features {state.K}, "
                     f"log joint {joint:.1f}, log likelihood {loglik:.1f}")
    if best[1] is None:  # warm-up longer than the run: take the final sample
        best = (traces.log_joint[-1], state.z_all.copy(), state.F.copy(), settings.iterations - 1)
    split = lambda z: [z[data.offsets[i]:data.offsets[i + 1]].copy() for i in range(data.n_series)]  # noqa: E731
    return ChainOutput(chain=chain, traces=traces, final_z=split(state.z_all), final_F=state.F.copy(),
                       final_log_joint=traces.log_joint[-1], final_log_likelihood=traces.log_likelihood[-1],
                       best_z=split(best[1]), best_F=best[2], best_log_joint=float(best[0]), best_iteration=best[3],
                       warmup_end=max(warmup_end - first, 0), final_hyper=state.hyper.as_dict(),
                       rng_state=rng.bit_generator.state, iterations_done=first + settings.iterations,
                       kept=kept)


def kept_iterations(start: int, stop: int, count: int) -> set[int]:
    """At most `count` iterations spread evenly over [start, stop), the last one included (none before start; the
    last iteration alone when the warm-up takes the whole run)."""
    if start >= stop:
        return {stop - 1}
    return {int(v) for v in np.round(np.linspace(stop - 1, start, num=min(count, stop - start)))}
