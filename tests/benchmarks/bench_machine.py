"""What this computer allows a 100 Hz real-time loop, apart from wmra: run it on a machine before trusting its
loop-jitter figures.

Prints, as JSON and as a table:
- CPU lost by a busy thread: a thread pinned to CPU 0 reads the clock in a tight loop for `--seconds` and records
  every gap between two reads over 0.2 ms: time the CPU spent elsewhere (an interrupt, another thread, or on a
  virtual machine the hypervisor running something else; tracing the kernel tells them apart, see the README).
  (Normal priority: a real-time thread that never sleeps is throttled by the kernel, which would count here.)
  Measured with the other CPUs idle, then with a busy process pinned to each of them, as when the planner works.
  The kernel's own steal count (/proc/stat) is printed beside it; some hypervisors report little or none of what
  they take.
- A bare 100 Hz loop in a SCHED_FIFO thread (where permitted) paced by sleeping to each deadline, and paced as the
  controller paces it (sleeping until a margin before the deadline and spinning the rest): period jitter
  |period - 10 ms| percentiles.

    .venv/bin/python tests/benchmarks/bench_machine.py [--seconds 10] [--spin-ms 2]
    .venv/bin/python tests/benchmarks/bench_machine.py --tiny

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
0.2 s of each measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np

GAPS = textwrap.dedent("""
    import json, os, sys, time
    os.sched_setaffinity(0, {0})
    end = time.monotonic() + float(sys.argv[1])
    last, gaps = time.monotonic(), []
    while last < end:
        now = time.monotonic()
        if now - last > 2e-4:
            gaps.append(now - last)
        last = now
    print(json.dumps(gaps))
""")

BUSY = textwrap.dedent("""
    import os, sys, time
    os.sched_setaffinity(0, {int(sys.argv[1])})
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        pass
""")

LOOP = textwrap.dedent("""
    # Paced as controller/loop.py paces its periods, with a fixed margin (the controller learns its own).
    # Prints the jitter of each period; with a third argument "stamps", first "ready" once the loop runs, then
    # {"jitter": [...], "ends": [...]}, where ends are the periods' ends on the monotonic clock (one clock for every
    # process of the machine).
    import json, os, sys, threading, time
    seconds, spin_s = float(sys.argv[1]), float(sys.argv[2])
    stamps = sys.argv[3:] == ["stamps"]
    ends = []
    def run(out):
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(10))
        except OSError:
            pass
        wake, deadline, last = threading.Event(), time.monotonic(), None
        if stamps:
            print("ready", flush=True)
        for _ in range(int(seconds * 100)):
            now = time.monotonic()
            if last is not None:
                out.append(abs(now - last - 0.01))
                ends.append(now)
            last = now
            deadline += 0.01
            remaining = deadline - spin_s - time.monotonic()
            if remaining > 0:
                wake.wait(remaining)
            while time.monotonic() < deadline:
                pass
    out = []
    t = threading.Thread(target=run, args=(out,)); t.start(); t.join()
    print(json.dumps({"jitter": out, "ends": ends} if stamps else out))
""")


def steal_ticks() -> int:
    with open("/proc/stat") as f:
        return int(f.readline().split()[8])


def cpu_lost(seconds: float, busy_cpus: list[int]) -> dict:
    busy = [subprocess.Popen([sys.executable, "-c", BUSY, str(cpu), str(seconds + 1.0)]) for cpu in busy_cpus]
    try:
        time.sleep(0.3)
        steal_before = steal_ticks()
        gaps = np.array(json.loads(subprocess.run([sys.executable, "-c", GAPS, str(seconds)], capture_output=True,
                                                  text=True, check=True).stdout)) * 1e3
        steal = steal_ticks() - steal_before
    finally:
        for p in busy:
            p.wait(seconds + 5.0)
    return {"spinning_s": seconds, "other_cpus_busy": busy_cpus,
            "gaps_over_0.2ms": int(gaps.size),
            "gaps_over_1ms": int(np.sum(gaps > 1.0)), "gaps_over_2ms": int(np.sum(gaps > 2.0)),
            "lost_ms": float(gaps.sum()), "longest_ms": float(gaps.max()) if gaps.size else 0.0,
            "steal_ticks_all_cpus": steal, "ticks_per_s": os.sysconf("SC_CLK_TCK")}


def loop_jitter(seconds: float, spin_s: float) -> dict:
    out = subprocess.run([sys.executable, "-c", LOOP, str(seconds), str(spin_s)], capture_output=True, text=True,
                         check=True)
    a = np.array(json.loads(out.stdout)) * 1e3
    return {"spin_ms": spin_s * 1e3, "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "periods_over_1ms": int(np.sum(a > 1.0)), "n": int(a.size)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, help="length of each measurement (default 10; --tiny: 0.2)")
    parser.add_argument("--spin-ms", type=float, default=2.0, help="spin margin of the paced loop")
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    args = parser.parse_args()
    if args.seconds is None:
        args.seconds = 0.2 if args.tiny else 10.0
    if args.tiny:
        print("bench_machine --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")
    cpus = sorted(os.sched_getaffinity(0))
    if 0 not in cpus or len(cpus) < 2:
        print("needs CPU 0 and at least one other CPU", file=sys.stderr)
        return 2
    others = [c for c in cpus if c != 0]
    result = {
        "cpus": len(cpus),
        "load_average_1_5_15min_at_start": os.getloadavg(),
        "cpu_lost_other_cpus_idle": cpu_lost(args.seconds, []),
        "cpu_lost_other_cpus_busy": cpu_lost(args.seconds, others),
        "loop_sleep_paced": loop_jitter(args.seconds, 0.0),
        "loop_sleep_then_spin": loop_jitter(args.seconds, args.spin_ms / 1e3),
    }
    print(json.dumps(result, indent=2))
    idle, busy = result["cpu_lost_other_cpus_idle"], result["cpu_lost_other_cpus_busy"]
    print(f"busy thread on CPU 0, {idle['spinning_s']:g} s: other CPUs idle: lost {idle['lost_ms']:.1f} ms in "
          f"{idle['gaps_over_0.2ms']} gaps ({idle['gaps_over_1ms']} over 1 ms, longest {idle['longest_ms']:.2f} ms); "
          f"other CPUs busy: lost {busy['lost_ms']:.1f} ms in {busy['gaps_over_0.2ms']} gaps "
          f"({busy['gaps_over_1ms']} over 1 ms, longest {busy['longest_ms']:.2f} ms); steal ticks "
          f"{idle['steal_ticks_all_cpus']} and {busy['steal_ticks_all_cpus']}")
    sleep, spin = result["loop_sleep_paced"], result["loop_sleep_then_spin"]
    print(f"bare 100 Hz loop jitter p50 / p99: sleep-paced {sleep['p50']:.3f} / {sleep['p99']:.3f} ms, "
          f"sleeping then spinning {args.spin_ms:g} ms {spin['p50']:.3f} / {spin['p99']:.3f} ms (target p99 1 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
