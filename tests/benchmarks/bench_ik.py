"""IK benchmark: wmra's damped least squares against pybullet's calculateInverseKinematics.

1000 random reachable poses (forward kinematics of configurations drawn uniformly within the joint limits, the
continuous joints in [-pi, pi)), every solve seeded from HOME_RAD. For each method: success rate within 0.1 mm
(and within 0.1 mm and 1 mrad), median and worst position error, time per solve. Errors are recomputed with
`forward_kinematics` of the returned joint angles for every method (the URDF pybullet loads is generated from
the same DH model and agrees with it to 1e-7 m, tests/unit/test_jaco_urdf.py).

pybullet is run two ways: one call (maxNumIterations=100, residualThreshold=1e-5), and called repeatedly, each
call seeded with the previous answer, until the pose is within tolerance or --max-calls calls were made.

    .venv/bin/python tests/benchmarks/bench_ik.py [--poses 1000] [--max-calls 50]
    .venv/bin/python tests/benchmarks/bench_ik.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
5 poses, each solved once.

Timings are wall-clock per solve in this process (time.perf_counter), after a warm-up that compiles the numba
kernels; each pose is solved --repeats times and the fastest kept, which removes most of the noise of a shared
machine (preemption only ever adds time). Compare methods within one run.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.jaco.kinematics import forward_kinematics, pose_from_transform, solve_ik
from drivers.jaco.limits import BOUNDED_JOINTS, HOME_RAD, JACO_LIMITS, within_position_limits
from drivers.jaco.urdf import ARM_JOINT_NAMES, EE_LINK_NAME, write_urdf

POSITION_TOLERANCE_M = 1e-4
ORIENTATION_TOLERANCE_RAD = 1e-3


def random_reachable_targets(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    lower = np.where(BOUNDED_JOINTS, JACO_LIMITS.lower_rad, -math.pi)
    upper = np.where(BOUNDED_JOINTS, JACO_LIMITS.upper_rad, math.pi)
    q = np.random.default_rng(seed).uniform(lower, upper, size=(n, 6))
    return q, forward_kinematics(q)


def pose_errors(q: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    reached = forward_kinematics(q)
    position = np.linalg.norm(reached[:, :3, 3] - targets[:, :3, 3], axis=1)
    relative = np.einsum("nij,nkj->nik", targets[:, :3, :3], reached[:, :3, :3])
    cos_angle = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return position, np.arccos(cos_angle)


@contextlib.contextmanager
def quiet_fd(fd: int):
    """pybullet prints to the C-level stdout/stderr; silence it at the file-descriptor level."""
    saved = os.dup(fd)
    with open(os.devnull, "wb") as devnull:
        os.dup2(devnull.fileno(), fd)
    try:
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def run_wmra(targets: np.ndarray, restarts: int | None, repeats: int) -> tuple[np.ndarray, np.ndarray, dict]:
    kwargs = {} if restarts is None else {"restarts": restarts}
    solve_ik(targets[0], HOME_RAD, **kwargs)  # compile / load the numba kernels outside the timing
    q = np.empty((len(targets), 6))
    times = np.full(len(targets), np.inf)
    reasons: dict[str, int] = {}
    attempts = np.empty(len(targets), dtype=int)
    for k, target in enumerate(targets):
        for _ in range(repeats):
            start = time.perf_counter()
            solution = solve_ik(target, HOME_RAD, **kwargs)
            times[k] = min(times[k], time.perf_counter() - start)
        q[k] = solution.q_rad
        attempts[k] = solution.attempts
        reasons[solution.reason] = reasons.get(solution.reason, 0) + 1
    return q, times, {"reasons": reasons, "attempts_mean": float(attempts.mean()), "attempts_max": int(attempts.max())}


def run_pybullet(targets: np.ndarray, max_calls: int, repeats: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with quiet_fd(1), quiet_fd(2):
        import pybullet
        client = pybullet.connect(pybullet.DIRECT)
        urdf_path = write_urdf(Path(tempfile.mkdtemp()) / "jaco.urdf")
        body = pybullet.loadURDF(str(urdf_path), useFixedBase=True, physicsClientId=client)
    joints = {pybullet.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
              for j in range(pybullet.getNumJoints(body, physicsClientId=client))}
    ee_index = next(j for j in joints.values()
                    if pybullet.getJointInfo(body, j, physicsClientId=client)[12].decode() == EE_LINK_NAME)
    arm = [joints[name] for name in ARM_JOINT_NAMES]
    # calculateInverseKinematics returns one value per movable joint, in joint order: the arm's come first.
    movable = [j for j in joints.values()
               if pybullet.getJointInfo(body, j, physicsClientId=client)[2] != pybullet.JOINT_FIXED]
    arm_slots = [movable.index(j) for j in arm]

    def set_arm(q):
        for j, value in zip(arm, q):
            pybullet.resetJointState(body, j, float(value), physicsClientId=client)

    def solve_with_pybullet(position, orientation, target):
        start = time.perf_counter()
        set_arm(HOME_RAD)
        for call in range(1, max_calls + 1):
            result = pybullet.calculateInverseKinematics(body, ee_index, position, orientation,
                                                         maxNumIterations=100, residualThreshold=1e-5,
                                                         physicsClientId=client)
            q = np.array([result[s] for s in arm_slots])
            if call == max_calls:
                break
            # The convergence check belongs to the repeated method, so it is timed with it.
            reached = forward_kinematics(q)
            if (np.linalg.norm(reached[:3, 3] - target[:3, 3]) < POSITION_TOLERANCE_M
                    and math.acos(max(-1.0, min(1.0, (np.trace(target[:3, :3] @ reached[:3, :3].T) - 1) / 2)))
                    < ORIENTATION_TOLERANCE_RAD):
                break
            set_arm(q)
        return q, call, time.perf_counter() - start

    q_out = np.empty((len(targets), 6))
    times = np.full(len(targets), np.inf)
    calls = np.empty(len(targets), dtype=int)
    for k, target in enumerate(targets):
        position = target[:3, 3].tolist()
        orientation = pose_from_transform(target)[3:].tolist()
        for _ in range(repeats):
            q, call, elapsed = solve_with_pybullet(position, orientation, target)
            times[k] = min(times[k], elapsed)
        q_out[k] = q
        calls[k] = call
    pybullet.disconnect(client)
    return q_out, times, calls


def summary(name: str, q: np.ndarray, times: np.ndarray, targets: np.ndarray, extra: str = "") -> None:
    position, orientation = pose_errors(q, targets)
    within_position = position < POSITION_TOLERANCE_M
    within_pose = within_position & (orientation < ORIENTATION_TOLERANCE_RAD)
    in_limits = within_position_limits(q)
    print(f"{name:<34} {100 * within_position.mean():6.1f}% {100 * within_pose.mean():6.1f}% "
          f"{np.median(position) * 1e3:10.4f} {position.max() * 1e3:10.2f} {np.median(orientation) * 1e3:9.4f} "
          f"{np.median(times) * 1e6:8.1f} {times.mean() * 1e6:8.1f} {np.percentile(times, 99) * 1e6:8.1f} "
          f"{100 * in_limits.mean():6.1f}%  {extra}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    parser.add_argument("--poses", type=int, help="random reachable poses (default 1000; --tiny: 5)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the target configurations")
    parser.add_argument("--max-calls", type=int, default=50, help="pybullet repeated: calls at most")
    parser.add_argument("--repeats", type=int,
                        help="solve every pose this many times and keep the fastest (robust to a shared CPU; "
                             "default 3; --tiny: 1)")
    args = parser.parse_args(argv)
    for key, full, tiny in (("poses", 1000, 5), ("repeats", 3, 1)):
        if getattr(args, key) is None:
            setattr(args, key, tiny if args.tiny else full)
    if args.tiny:
        print("bench_ik --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")

    _, targets = random_reachable_targets(args.poses, args.seed)
    print(f"{args.poses} random reachable poses, seeded from home {HOME_RAD.tolist()}; "
          f"tolerance {POSITION_TOLERANCE_M * 1e3} mm, {ORIENTATION_TOLERANCE_RAD * 1e3} mrad; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    print(f"{'method':<34} {'<0.1mm':>7} {'+1mrad':>7} {'med_mm':>10} {'worst_mm':>10} {'med_mrad':>9} "
          f"{'med_us':>8} {'mean_us':>8} {'p99_us':>8} {'inlim':>7}")
    q, times, info = run_wmra(targets, None, args.repeats)
    summary("wmra solve_ik (restarts on)", q, times, targets,
            f"attempts mean {info['attempts_mean']:.2f} max {info['attempts_max']}; {info['reasons']}")
    q, times, info = run_wmra(targets, 0, args.repeats)
    summary("wmra solve_ik restarts=0", q, times, targets, f"{info['reasons']}")
    q, times, _ = run_pybullet(targets, 1, args.repeats)
    summary("pybullet 1 call (100 it, 1e-5)", q, times, targets)
    q, times, calls = run_pybullet(targets, args.max_calls, args.repeats)
    summary(f"pybullet repeated (<= {args.max_calls} calls)", q, times, targets,
            f"calls median {np.median(calls):.0f} max {calls.max()}")
    print("columns: success within 0.1 mm; within 0.1 mm and 1 mrad; median and worst position error (mm); median "
          "orientation error (mrad); time per solve median/mean/p99 (us, fastest of --repeats); answers within the "
          "joint limits")
    return 0


if __name__ == "__main__":
    sys.exit(main())
