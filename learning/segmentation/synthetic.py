"""Synthetic data with known labels, for recovery tests and benchmarks: switching VAR(1), switching affine VAR
(per-behaviour means) and robot-like pick-and-place series with known phases."""

from __future__ import annotations

import numpy as np


def stable_dynamics(n_behaviours: int, d: int, rng: np.random.Generator, radius: float = 0.95
                    ) -> list[np.ndarray]:
    """Random VAR(1) matrices, each a rotation-like map with spectral radius `radius` (distinct dynamics)."""
    out = []
    for _ in range(n_behaviours):
        Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
        out.append(radius * Q)
    return out


def switching_var(lengths: list[int], dynamics: list[np.ndarray], noise_std: float, mean_dwell: int,
                  behaviours_per_series: list[list[int]], rng: np.random.Generator
                  ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Series y_t = A_{z_t} y_{t-1} + e_t, e_t ~ N(0, noise_std^2 I); z switches after geometric dwell times
    (mean `mean_dwell`) among the behaviours each series uses, never to the same one. Returns (series, labels)."""
    d = dynamics[0].shape[0]
    series, labels = [], []
    for T, allowed in zip(lengths, behaviours_per_series):
        z = np.empty(T, np.int64)
        y = np.empty((T, d))
        k = int(rng.choice(allowed))
        y[0] = rng.standard_normal(d)
        z[0] = k
        for t in range(1, T):
            if rng.random() < 1.0 / mean_dwell and len(allowed) > 1:
                k = int(rng.choice([a for a in allowed if a != k]))
            z[t] = k
            y[t] = dynamics[k] @ y[t - 1] + noise_std * rng.standard_normal(d)
        series.append(y)
        labels.append(z)
    return series, labels


def dwell_labels(T: int, allowed: list[int], mean_dwell: float, min_dwell: int, rng: np.random.Generator
                 ) -> np.ndarray:
    """Labels of T steps: runs of at least `min_dwell` steps (mean `mean_dwell`, the excess geometric) among the
    `allowed` behaviours, never the same one twice in a row (the last run may be cut short)."""
    if min_dwell < 1 or mean_dwell < min_dwell:
        raise ValueError(f"dwell_labels: need 1 <= min_dwell <= mean_dwell (got {min_dwell}, {mean_dwell})")
    p = 1.0 / (mean_dwell - min_dwell + 1.0)
    z = np.empty(T, np.int64)
    k = int(rng.choice(allowed))
    t = 0
    while t < T:
        run = min_dwell - 1 + int(rng.geometric(p))
        z[t:t + run] = k
        t += run
        if len(allowed) > 1:
            k = int(rng.choice([a for a in allowed if a != k]))
    return z


def switching_affine_var(lengths: list[int], dynamics: list[np.ndarray], means: list[np.ndarray],
                         noise_std: float, mean_dwell: float, behaviours_per_series: list[list[int]],
                         rng: np.random.Generator, min_dwell: int = 1) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Series y_t = mu_k + A_k (y_{t-1} - mu_k) + e_t with k = z_t, e_t ~ N(0, noise_std^2 I): each behaviour k
    pulls the series towards its own mean mu_k (shared by every series) with its own dynamics A_k. Runs of z as
    `dwell_labels`; y_0 starts at the first behaviour's mean plus noise. Returns (series, labels)."""
    d = dynamics[0].shape[0]
    series, labels = [], []
    for T, allowed in zip(lengths, behaviours_per_series):
        z = dwell_labels(T, allowed, mean_dwell, min_dwell, rng)
        y = np.empty((T, d))
        y[0] = means[z[0]] + noise_std * rng.standard_normal(d)
        for t in range(1, T):
            mu = means[z[t]]
            y[t] = mu + dynamics[z[t]] @ (y[t - 1] - mu) + noise_std * rng.standard_normal(d)
        series.append(y)
        labels.append(z)
    return series, labels


# The robot-like task's phases: every rest (hand and fingers still, wherever the hand is) is one phase, each motion
# its own; a series runs rest, reach, rest, grasp, rest, carry, rest, release, rest, return, rest.
ROBOT_PHASES = ("rest", "reach", "grasp", "carry", "release", "return")
ROBOT_CHANNELS = ("x", "y", "z", "qx", "qy", "qz", "qw", "fingers")


def minimum_jerk(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """n samples (n, d) of the minimum-jerk path from a to b, a at the first and b at the last sample."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    return a + (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5) * (b - a)


def robot_like(n_series: int, rng: np.random.Generator, rate_hz: float = 10.0, position_noise_m: float = 5e-4,
               finger_noise: float = 5e-3) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Pick-and-place series like a robot hand's recordings, with known phases (ROBOT_PHASES indices per row).

    Channels ROBOT_CHANNELS: hand position (m), a constant orientation quaternion (the same in every series: four
    constant channels) and the fingers (0 open .. 1 closed). Each series rests at home, moves to a pick place,
    closes the fingers there, carries to a drop place, opens them and returns home; every move is a minimum-jerk
    leg (hand or fingers) between rests of 0.5-2 s. The places scatter by a few cm around nominal spots per series,
    hand legs take 1.5-3 s per 0.4 m (at least 1 s), finger moves 0.8-1.5 s. Sensor noise on position and fingers.
    """
    home = np.array([0.20, -0.30, 0.45])
    pick, drop = np.array([0.55, -0.10, 0.12]), np.array([0.35, 0.35, 0.20])
    quat = np.array([0.0, 1.0, 0.0, 0.0])                  # hand pointing down, scalar last
    series, labels = [], []

    def steps(seconds: float) -> int:
        return max(2, int(round(seconds * rate_hz)))
    for _ in range(n_series):
        places = [home + rng.normal(0, 0.01, 3), pick + rng.normal(0, 0.04, 3), drop + rng.normal(0, 0.04, 3)]
        places[1][2] = max(places[1][2], 0.08)             # above the table
        # (phase, hand from, hand to, fingers from, fingers to) for each motion in order
        motions = [("reach", 0, 1, 0.0, 0.0), ("grasp", 1, 1, 0.0, 1.0), ("carry", 1, 2, 1.0, 1.0),
                   ("release", 2, 2, 1.0, 0.0), ("return", 2, 0, 0.0, 0.0)]
        pos, fing, lab = [], [], []

        def rest(where: np.ndarray, f: float) -> None:
            n = steps(rng.uniform(0.5, 2.0))
            pos.append(np.repeat(where[None], n, axis=0))
            fing.append(np.full(n, f))
            lab.append(np.zeros(n, np.int64))

        rest(places[0], 0.0)
        for name, a, b, fa, fb in motions:
            if a == b:
                n = steps(rng.uniform(0.8, 1.5))
            else:
                dist = float(np.linalg.norm(places[b] - places[a]))
                n = steps(max(1.0, rng.uniform(1.5, 3.0) * dist / 0.4))
            # the leg's first sample is the rest's last position: drop it so the hand never stands still twice
            pos.append(minimum_jerk(places[a], places[b], n + 1)[1:])
            fing.append(minimum_jerk(np.array([fa]), np.array([fb]), n + 1)[1:, 0])
            lab.append(np.full(n, ROBOT_PHASES.index(name), np.int64))
            rest(places[b], fb)
        p, f = np.vstack(pos), np.concatenate(fing)
        p = p + rng.normal(0, position_noise_m, p.shape)
        f = f + rng.normal(0, finger_noise, f.shape)
        series.append(np.column_stack([p, np.repeat(quat[None], p.shape[0], axis=0), f]))
        labels.append(np.concatenate(lab))
    return series, labels
