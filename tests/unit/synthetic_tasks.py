"""Synthetic demonstrations with known structure for the library, frame and planner tests.

Task "place": from the home pose, (0) reach a point beside the bottle given in the bottle's frame, (1) close the
fingers there, (2) carry to a point above the cup given in the cup's frame, (3) open the fingers, (4) retreat to
a fixed point in the robot frame. Known frames: bottle, bottle, cup, cup, robot. Minimum-jerk moves, small
end-point scatter, different speeds: never exact copies.

Task "move bottle" repeats primitives with different goals in different frames, as the seed paper's drinking
task does ("Robot experiment": reach, pick up and put down are one vertical-move primitive): (0) approach above
the bottle, (1) descend beside it, (2) close the fingers, (3) lift, (4) carry above the cup, (1) descend to put
it down there, (2) open the fingers, (3) lift, (5) retreat. Primitives 1, 2 and 3 occur twice each: once in the
bottle's frame, once in the cup's; primitive 2 closes the fingers once and opens them once. The teacher's label
(`phase`: the move's index) gives the known segmentation.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

HOME = np.array([0.25, -0.30, 0.45])
RETREAT = np.array([0.10, -0.35, 0.50])
HOME_Q = Rotation.from_euler("xyz", [np.pi, 0.0, 0.0])
GRASP_IN_BOTTLE = np.array([-0.08, 0.0, 0.06])                       # beside the bottle, in its frame
GRASP_Q_IN_BOTTLE = Rotation.from_euler("xyz", [np.pi, 0.0, np.pi / 2])   # pointing down, turned with the bottle
ABOVE_CUP = np.array([0.0, 0.0, 0.15])                              # above the cup, in its frame
EXPECTED_FRAMES = ["bottle", "bottle", "cup", "cup", "robot"]


def object_pose(xyz, yaw) -> list[float]:
    return [float(v) for v in xyz] + [float(v) for v in Rotation.from_euler("z", yaw).as_quat()]


def goals(bottle: list[float], cup: list[float]) -> list[tuple[np.ndarray, Rotation, float]]:
    """The five primitive goals (position, orientation, fingers) for the given object poses."""
    rb, rc = Rotation.from_quat(bottle[3:]), Rotation.from_quat(cup[3:])
    grasp_p = rb.apply(GRASP_IN_BOTTLE) + bottle[:3]
    grasp_q = rb * GRASP_Q_IN_BOTTLE
    cup_p = rc.apply(ABOVE_CUP) + cup[:3]
    cup_q = rc * GRASP_Q_IN_BOTTLE     # the same hand orientation, now relative to the cup
    return [(grasp_p, grasp_q, 0.0), (grasp_p, grasp_q, 1.0), (cup_p, cup_q, 1.0), (cup_p, cup_q, 0.0),
            (RETREAT, HOME_Q, 0.0)]


def _min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


ABOVE_BOTTLE = np.array([-0.08, 0.0, 0.20])                         # above the grasp point, bottle frame
ABOVE_CUP_HIGH = np.array([0.0, 0.0, 0.27])                         # cup frame
MOVE_LABELS = [0, 1, 2, 3, 4, 1, 2, 3, 5]                           # the primitive of each move (known labels)
MOVE_FRAMES = ["bottle", "bottle", "bottle", "bottle", "cup", "cup", "cup", "cup", "robot"]
MOVE_FINGERS = [0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
MOVE_DURATIONS = [2.5, 1.5, 1.0, 1.5, 3.0, 1.5, 1.0, 1.5, 2.0]


def move_goals(bottle: list[float], cup: list[float]) -> list[tuple[np.ndarray, Rotation, float]]:
    """The nine step goals of "move bottle" (position, orientation, fingers) for the given object poses."""
    rb, rc = Rotation.from_quat(bottle[3:]), Rotation.from_quat(cup[3:])
    qb, qc = rb * GRASP_Q_IN_BOTTLE, rc * GRASP_Q_IN_BOTTLE
    above_b = rb.apply(ABOVE_BOTTLE) + bottle[:3]
    grasp = rb.apply(GRASP_IN_BOTTLE) + bottle[:3]
    above_c = rc.apply(ABOVE_CUP_HIGH) + cup[:3]
    put = rc.apply(ABOVE_CUP) + cup[:3]
    positions = [above_b, grasp, grasp, above_b, above_c, put, put, above_c, RETREAT]
    rotations = [qb, qb, qb, qb, qc, qc, qc, qc, HOME_Q]
    return [(p, q, f) for p, q, f in zip(positions, rotations, MOVE_FINGERS)]


def make_demo(bottle, cup, rng, rate_hz=50.0, scatter_m=0.003):
    """Samples t, pose (N, 7), fingers for one demonstration of "place"."""
    t, poses, fingers, _ = _motion(goals(bottle, cup), [2.5, 1.0, 3.0, 1.0, 2.0], rng, rate_hz, scatter_m)
    return t, poses, fingers


def make_move_demo(bottle, cup, rng, rate_hz=50.0, scatter_m=0.003):
    """Samples t, pose (N, 7), fingers and the move index of every sample for one demonstration of "move
    bottle"; a move's label starts half-way through the pause before it, so a segment ends where it settled."""
    return _motion(move_goals(bottle, cup), MOVE_DURATIONS, rng, rate_hz, scatter_m)


def _motion(goal_list, durations, rng, rate_hz, scatter_m):
    p, q, f = HOME.copy(), HOME_Q, 0.0
    ts, poses, fingers, moves = [], [], [], []
    t = 0.0
    n_pause = int(0.3 * rate_hz)
    for move, ((gp, gq, gf), dur) in enumerate(zip(goal_list, durations)):
        gp = gp + rng.normal(0, scatter_m, 3)
        dur = dur * rng.uniform(0.85, 1.15)
        n = int(round(dur * rate_hz))
        key = Rotation.concatenate([q, gq])
        for k in range(1, n + 1):
            s = _min_jerk(k / n)
            ts.append(t + k / rate_hz)
            rot = key[0] * Rotation.from_rotvec(s * (key[0].inv() * key[1]).as_rotvec())
            poses.append(np.concatenate([p + s * (gp - p), rot.as_quat()]))
            fingers.append(f + s * (gf - f))
            moves.append(move)
        t += n / rate_hz
        # a short pause at every key point, as a teacher would make
        last = move == len(goal_list) - 1
        for k in range(1, n_pause + 1):
            ts.append(t + k / rate_hz)
            poses.append(poses[-1].copy())
            fingers.append(gf)
            moves.append(move if last or k <= n_pause // 2 else move + 1)
        t += n_pause / rate_hz
        p, q, f = gp, gq, gf
    ts = np.concatenate([[0.0], np.array(ts)])
    poses = np.vstack([np.concatenate([HOME, HOME_Q.as_quat()]), np.array(poses)])
    fingers = np.concatenate([[0.0], fingers])
    return ts, poses, fingers, np.concatenate([[0], moves]).astype(int)


def demo_locations(n_bottle=3, cup_moves=True, rng=None):
    rng = rng or np.random.default_rng(0)
    bottles = [([0.45, -0.10, 0.05], 0.0), ([0.55, 0.10, 0.05], 0.6), ([0.35, 0.15, 0.05], -0.5)][:n_bottle]
    cups = [([0.30, 0.35, 0.05], 0.0), ([0.45, 0.40, 0.05], 0.4), ([0.20, 0.30, 0.05], -0.3)]
    out = []
    for i, (bxyz, byaw) in enumerate(bottles):
        cxyz, cyaw = cups[i % len(cups)] if cup_moves else cups[0]
        out.append((object_pose(bxyz, byaw), object_pose(cxyz, cyaw)))
    return out


def write_demos(directory: Path, per_location=2, cup_moves=True, seed=0, task="place bottle",
                phrases=("place", "put the bottle by the cup"), rate_hz=50.0, locations=None) -> list[Path]:
    """Write demonstrations in the project format with DemonstrationWriter; returns the CSV paths.
    locations: (bottle pose, cup pose) pairs, default `demo_locations(cup_moves=cup_moves)`."""
    from learning.demonstrations import DemonstrationWriter

    rng = np.random.default_rng(seed)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    k = 0
    for bottle, cup in locations or demo_locations(cup_moves=cup_moves):
        for _ in range(per_location):
            t, pose, fingers = make_demo(bottle, cup, rng, rate_hz=rate_hz)
            meta = {"task": task, "phrases": list(phrases), "objects": {"bottle": bottle, "cup": cup},
                    "teacher": "synthetic"}
            path = directory / f"demo_{k:02d}.csv"
            with DemonstrationWriter(path, meta) as w:
                for i in range(t.shape[0]):
                    w.append([t[i], *pose[i], fingers[i]])
            paths.append(path)
            k += 1
    return paths


def write_move_demos(directory: Path, per_location=2, seed=0, rate_hz=50.0) -> list[Path]:
    """Demonstrations of "move bottle" (with the move index as the teacher's `phase`); returns the CSV paths."""
    from learning.demonstrations import DemonstrationWriter

    rng = np.random.default_rng(seed)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, (bottle, cup) in enumerate((b, c) for b, c in demo_locations() for _ in range(per_location)):
        t, pose, fingers, moves = make_move_demo(bottle, cup, rng, rate_hz=rate_hz)
        meta = {"task": "move bottle", "phrases": ["move the bottle to the cup"],
                "objects": {"bottle": bottle, "cup": cup}, "teacher": "synthetic"}
        path = directory / f"move_{k:02d}.csv"
        with DemonstrationWriter(path, meta, columns=("t", "x", "y", "z", "qx", "qy", "qz", "qw", "fingers",
                                                      "phase")) as w:
            for i in range(t.shape[0]):
                w.append([t[i], *pose[i], fingers[i], f"move{moves[i]}"])
        paths.append(path)
    return paths


def move_labels(demo, rate_hz=10.0):
    """Known primitive per resampled row of a "move bottle" demonstration: its move's primitive."""
    from learning.demonstrations import resample

    return np.array([MOVE_LABELS[int(p[len("move"):])] for p in resample(demo, rate_hz).phase])


def true_labels(demo, rate_hz=10.0):
    """Ground-truth primitive per resampled row, from the known motion (for tests that bypass segmentation):
    a row belongs to the primitive whose goal it moves towards."""
    from learning.demonstrations import resample

    r = resample(demo, rate_hz)
    bottle, cup = demo.objects["bottle"].tolist(), demo.objects["cup"].tolist()
    g = goals(bottle, cup)
    # boundaries: the times the fingers start closing / the arm leaves / the fingers open / the arm retreats
    labels = np.zeros(r.n_samples, dtype=int)
    dist_grasp = np.linalg.norm(r.pose[:, :3] - g[0][0], axis=1)
    at_grasp = np.flatnonzero(dist_grasp < 0.02)
    dist_cup = np.linalg.norm(r.pose[:, :3] - g[2][0], axis=1)
    at_cup = np.flatnonzero(dist_cup < 0.02)
    f = r.fingers
    # each boundary is the last still row before the next motion starts, so a segment ends where it settled
    closing = at_grasp[0] + int(np.argmax(f[at_grasp[0]:] > 0.02)) - 1
    closed = closing + int(np.argmax(f[closing:] > 0.98))
    leave = closed + int(np.argmax(dist_grasp[closed:] > 0.005)) - 1
    opening = at_cup[0] + int(np.argmax(f[at_cup[0]:] < 0.98)) - 1
    opened = opening + int(np.argmax(f[opening:] < 0.02))
    retreat = opened + int(np.argmax(np.linalg.norm(r.pose[opened:, :3] - r.pose[opened, :3], axis=1) > 0.005)) - 1
    labels[closing:leave] = 1
    labels[leave:opening] = 2
    labels[opening:retreat] = 3
    labels[retreat:] = 4
    return labels


def write_objects(path: Path, bottle, cup) -> Path:
    path.write_text(json.dumps({"bottle": bottle, "cup": cup}))
    return path
