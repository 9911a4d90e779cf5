"""Benchmark: how fast the simulated JACO runs with the full arm and world (table, bottle, cup, mouth).

Prints, for the batch clock (as fast as possible):
- physics steps per second and control periods per second while the arm follows a velocity stream (one command
  per 10 ms period, as the controller sends), and the real-time factor (simulated seconds per wall second);
- the same while the hand holds the bottle (finger contacts and the grasp constraint in the solver);
- the cost of one read_state, of one send_joint_velocity, and of a 320x240 camera image.
And for the real-time clock: how long a read_state takes when it must catch up one control period.

Run: .venv/bin/python tests/benchmarks/bench_sim.py [--seconds 5]   (the best of 3 repeats is reported; other
work on the machine slows every figure down, so say what else was running)

    .venv/bin/python tests/benchmarks/bench_sim.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
0.2 simulated s once instead of the best of 3, 100 calls per cost, one camera image, 20 real-time periods.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.jaco.kinematics import solve_ik
from drivers.jaco.limits import HOME_RAD
from drivers.sim.driver import SimDriver

VELOCITY = np.array([0.2, 0.0, 0.0, 0.3, 0.0, -0.3])
HAND_DOWN = Rotation.from_euler("x", math.pi) * Rotation.from_euler("z", math.radians(30))
# Budgets: the full one (the defaults) and --tiny's; --seconds given on the command line wins over either.
FULL = {"seconds": 5.0, "repeats": 3, "calls": 2000, "images": 5, "realtime_periods": 200}
TINY = {"seconds": 0.2, "repeats": 1, "calls": 100, "images": 1, "realtime_periods": 20}


def stream(d: SimDriver, seconds: float) -> float:
    """Wall seconds to simulate `seconds` of a 100 Hz velocity stream that reverses every second."""
    periods = int(round(seconds / d.timing.control_period_s))
    start = time.perf_counter()
    for k in range(periods):
        sign = 1.0 if (k // 100) % 2 == 0 else -1.0
        d.send_joint_velocity(sign * VELOCITY)
        d.advance(d.timing.control_period_s)
    return time.perf_counter() - start


def holding_bottle() -> SimDriver:
    grasp = np.array([0.35, -0.35, 0.165])
    above = solve_ik(np.array([*grasp, *HAND_DOWN.as_quat()]), HOME_RAD)
    d = SimDriver(clock="batch", start_q_rad=above.q_rad)
    d.connect()
    d.world.set_object_pose("bottle", [0.35, -0.35, 0.0, 0, 0, 0, 1])
    d.send_fingers(np.ones(3))
    d.advance(1.5)
    if d.held_object != "bottle":
        raise SystemExit("bench_sim: the hand did not grasp the bottle; the benchmark would measure something else")
    return d


def per_call(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, help="simulated seconds per repeat (default 5)")
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    args = parser.parse_args()
    budget = dict(TINY if args.tiny else FULL)
    if args.seconds is not None:
        budget["seconds"] = args.seconds
    args.seconds, repeats = budget["seconds"], budget["repeats"]
    if args.tiny:
        print("bench_sim --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")
    print(f"bench_sim: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start, "
          f"{args.seconds:.1f} simulated s per repeat, best of {repeats}")

    d = SimDriver(clock="batch")
    d.connect()
    substeps = d.timing.control_period_s / d.physics_step_s
    wall = min(stream(d, args.seconds) for _ in range(repeats))
    periods = args.seconds / d.timing.control_period_s
    print(f"  free arm, velocity stream : {periods * substeps / wall:9.0f} physics steps/s "
          f"({d.physics_step_s * 1e3:.2f} ms steps), {periods / wall:7.0f} control periods/s, "
          f"{args.seconds / wall:5.1f}x real time")
    read = per_call(d.read_state, budget["calls"])
    send = per_call(lambda: d.send_joint_velocity(VELOCITY), budget["calls"])
    print(f"  read_state {read * 1e6:.0f} us, send_joint_velocity {send * 1e6:.0f} us (batch, no stepping)")
    camera = min(per_call(lambda: d.world.camera_image(320, 240), budget["images"]) for _ in range(repeats))
    print(f"  camera_image 320x240 (software renderer): {camera * 1e3:.1f} ms")
    d.disconnect()

    h = holding_bottle()
    wall = min(stream(h, args.seconds) for _ in range(repeats))
    still_held = h.held_object == "bottle"
    print(f"  holding the bottle        : {periods * substeps / wall:9.0f} physics steps/s, "
          f"{periods / wall:7.0f} control periods/s, {args.seconds / wall:5.1f}x real time "
          f"(still held at the end: {still_held})")
    h.disconnect()

    r = SimDriver(clock="realtime")
    r.connect()
    costs = []
    for _ in range(budget["realtime_periods"]):
        time.sleep(r.timing.control_period_s)
        start = time.perf_counter()
        r.read_state()
        costs.append(time.perf_counter() - start)
    r.disconnect()
    costs_ms = np.array(costs) * 1e3
    print(f"  realtime read_state after a 10 ms sleep (one period to catch up): median {np.median(costs_ms):.2f} ms, "
          f"p99 {np.percentile(costs_ms, 99):.2f} ms")
    print(f"  load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
