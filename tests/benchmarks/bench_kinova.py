"""Kinova driver throughput on python-can's virtual bus, against the in-process emulated JACO.

1. Request/reply round trips per second through the driver's link (codec + CAN transport + emulator), with
   latency percentiles: the ceiling of what the link can do.
2. The driver's own 100 Hz link cycle while a caller streams velocity commands: achieved cycles per second,
   velocity points the arm received per second, state refreshes per second, cycle overruns, and the share of
   the period one cycle's round trips take (the headroom).

Run by hand: `.venv/bin/python tests/benchmarks/bench_kinova.py [--seconds 5]`. Figures are wall-clock and
depend on what else runs on the machine.

    .venv/bin/python tests/benchmarks/bench_kinova.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
0.2 s of each measurement.
"""

from __future__ import annotations

import argparse
import statistics
import time
import uuid

import numpy as np

from drivers.kinova.commands import CommandId
from drivers.kinova.config import KinovaConfig
from drivers.kinova.driver import KinovaDriver
from drivers.kinova.emulator import KinovaEmulator
from drivers.kinova.link import KinovaLink
from drivers.kinova.transports.can import CanTransport


def bench_round_trips(seconds: float) -> dict[str, float]:
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    with KinovaEmulator(channel), CanTransport("virtual", channel) as transport:
        link = KinovaLink(transport, reply_timeout_s=0.1)
        for _ in range(100):  # warm-up
            link.query(CommandId.GET_ANGULAR_POSITION)
        latencies = []
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t0 = time.perf_counter()
            link.query(CommandId.GET_ANGULAR_POSITION)
            latencies.append(time.perf_counter() - t0)
    latencies.sort()
    n = len(latencies)
    return {"round_trips_per_s": n / sum(latencies), "p50_ms": latencies[n // 2] * 1e3,
            "p99_ms": latencies[int(n * 0.99)] * 1e3, "max_ms": latencies[-1] * 1e3, "count": n}


def bench_driver_cycle(seconds: float) -> dict[str, float]:
    driver = KinovaDriver(KinovaConfig(transport="emulator"))
    driver.connect()
    try:
        emulator = driver.emulator
        cycles0, trips0, points0 = driver.cycles, driver.round_trips, len(emulator.motion_log)
        stamps = set()
        t0 = time.monotonic()
        next_send = t0
        while time.monotonic() - t0 < seconds:
            driver.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.05]))
            stamps.add(driver.read_state().stamp_s)
            next_send += 0.01
            time.sleep(max(0.0, next_send - time.monotonic()))
        elapsed = time.monotonic() - t0
        cycles = driver.cycles - cycles0
        trips = driver.round_trips - trips0
        points = len(emulator.motion_log) - points0
        fifo = emulator.snapshot().fifo_depth
        overruns = driver.overruns
    finally:
        driver.disconnect()
    return {"cycles_per_s": cycles / elapsed, "round_trips_per_s": trips / elapsed,
            "velocity_points_per_s": points / elapsed, "state_refreshes_per_s": len(stamps) / elapsed,
            "overruns": overruns, "fifo_depth_at_end": fifo, "round_trips_per_cycle": trips / max(cycles, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, help="length of each measurement (default 5; --tiny: 0.2)")
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    args = parser.parse_args()
    if args.seconds is None:
        args.seconds = 0.2 if args.tiny else 5.0
    if args.tiny:
        print("bench_kinova --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")
    rt = bench_round_trips(args.seconds)
    print(f"link round trips (get angular position): {rt['round_trips_per_s']:.0f}/s over {rt['count']} "
          f"(p50 {rt['p50_ms']:.3f} ms, p99 {rt['p99_ms']:.3f} ms, max {rt['max_ms']:.2f} ms)")
    cyc = bench_driver_cycle(args.seconds)
    per_cycle = cyc["round_trips_per_cycle"]
    busy = per_cycle / rt["round_trips_per_s"] / 0.01
    print(f"driver link cycle at 100 Hz: {cyc['cycles_per_s']:.1f} cycles/s, "
          f"{cyc['velocity_points_per_s']:.1f} velocity points/s to the arm, "
          f"{cyc['state_refreshes_per_s']:.1f} state refreshes/s, {cyc['overruns']} overruns, "
          f"FIFO depth at end {cyc['fifo_depth_at_end']}")
    print(f"  {per_cycle:.2f} round trips per cycle take about {busy * 100:.0f}% of the 10 ms period "
          f"(headroom x{1 / busy:.1f}); sustained rate needed 100 Hz x {per_cycle:.2f} = "
          f"{100 * per_cycle:.0f} round trips/s of the {rt['round_trips_per_s']:.0f}/s available")
    median_cycles = statistics.median([cyc["cycles_per_s"]])
    if median_cycles < 95:
        print(f"  WARNING: the link cycle ran at {median_cycles:.1f} Hz, under the arm's 100 Hz")


if __name__ == "__main__":
    main()
