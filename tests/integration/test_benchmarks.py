"""Every benchmark in tests/benchmarks runs as its docstring says: each docstring gives the command of its smallest
budget, `.venv/bin/python tests/benchmarks/<name>.py --tiny`, and this runs that command as a subprocess from the
repository root without PYTHONPATH (as from a fresh clone after `make test`'s set-up), expecting exit status 0
and the benchmark's figures in its output. `.venv/bin/python` is this suite's own interpreter (the same one under
`make test`). What a benchmark needs and this machine lacks (movement_primitives, the `benchmark` extra;
../shared/data/mocap6) is skipped by the benchmark itself, which says so; the rest still runs and is checked.

The figures at this budget are not checked against any target: this only keeps the benchmarks running."""

from __future__ import annotations

import ast
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = sorted((ROOT / "tests" / "benchmarks").glob("bench_*.py"))
TINY_COMMAND = re.compile(r"^\s*(\.venv/bin/python tests/benchmarks/(\S+\.py) --tiny)\s*$", re.MULTILINE)
TIMEOUT_S = 600.0   # room for a cold numba cache on a loaded machine; the runs themselves take seconds
NUMBER = r"-?\d+(?:\.\d+)?(?:e[-+]\d+)?"
MOCAP6 = ROOT.parent / "shared" / "data" / "mocap6"

# What each benchmark prints, whatever its budget: one figure per pattern (a number, never nan).
FIGURES = {
    "bench_demo_control.py": [rf"control: library from the teacher's phases, {NUMBER} primitives",
                              rf"drink water: (SUCCESS|failure) in {NUMBER} s wall: \{{.*\"duration_s\": {NUMBER}"],
    "bench_dmp.py": [rf"3-D learn +{NUMBER} ms \({NUMBER}\)", rf"3-D rollout +{NUMBER} ms",
                     rf"closed-loop step \(with y_measured\) +{NUMBER} us", rf"7-D pose learn +{NUMBER} ms",
                     rf"3-D reproduction RMSE +{NUMBER} mm", rf"drift from the spring-damper +{NUMBER} mm"],
    "bench_ik.py": [rf"wmra solve_ik \(restarts on\) +{NUMBER}% +{NUMBER}%",
                    rf"wmra solve_ik restarts=0 +{NUMBER}%", rf"pybullet 1 call \(100 it, 1e-5\) +{NUMBER}%",
                    rf"pybullet repeated \(<= 50 calls\) +{NUMBER}%"],
    "bench_kinova.py": [rf"link round trips \(get angular position\): {NUMBER}/s over {NUMBER}",
                        rf"driver link cycle at 100 Hz: {NUMBER} cycles/s, {NUMBER} velocity points/s"],
    "bench_machine.py": [rf"other CPUs idle: lost {NUMBER} ms in {NUMBER} gaps",
                         rf"other CPUs busy: lost {NUMBER} ms",
                         rf"sleep-paced {NUMBER} / {NUMBER} ms, sleeping then spinning {NUMBER} ms "
                         rf"{NUMBER} / {NUMBER}"],
    "bench_replay_spots.py": [rf"drink water at \({NUMBER}, {NUMBER}\) \(nearest demonstrated spot {NUMBER} m\): "
                              rf"(SUCCESS|failure), replay vs teacher mean {NUMBER} cm, max {NUMBER} cm"],
    "bench_segmentation.py": [rf"JACO-like: .* wall {NUMBER} s .* CPU {NUMBER} s"],
    "bench_service.py": [rf"loop jitter p50 {NUMBER} p99 {NUMBER} ms", rf"state latency p50 {NUMBER} p99 {NUMBER} ms",
                         rf"stop p50 {NUMBER} p99 {NUMBER} ms, e-stop p99 {NUMBER} ms",
                         rf"a full garbage collection {NUMBER} ms"],
    "bench_sim_load.py": [rf"faults in {NUMBER} min beside {NUMBER} CPU-bound processes: {NUMBER} \(longest silence "
                          rf"judged {NUMBER} s, longest gap between states {NUMBER} s",
                          # its --tiny exits 0 whatever the figures: a stop never reported is one of them
                          rf"SIGSTOP(?: reported at a silence of the timeout \({NUMBER} s\) \+ {NUMBER} s"
                          rf"|: never reported within {NUMBER} s)"],
    "bench_sim.py": [rf"free arm, velocity stream : +{NUMBER} physics steps/s",
                     rf"read_state {NUMBER} us, send_joint_velocity {NUMBER} us",
                     rf"camera_image 320x240 .*: {NUMBER} ms", rf"holding the bottle +: +{NUMBER} physics steps/s",
                     rf"realtime read_state .*: median {NUMBER} ms, p99 {NUMBER} ms"],
}


def tiny_command(path: Path) -> list[str]:
    """The --tiny command of the benchmark's docstring, with this suite's interpreter for `.venv/bin/python`."""
    found = TINY_COMMAND.findall(ast.get_docstring(ast.parse(path.read_text())) or "")
    assert len(found) == 1, f"{path.name}: its docstring must give one `.venv/bin/python ... --tiny` command"
    command, script = found[0]
    assert script == path.name, f"{path.name}: its --tiny command runs {script}"
    argv = shlex.split(command)
    return [sys.executable, *argv[1:]]


def test_every_benchmark_has_its_figures_listed_here():
    assert sorted(FIGURES) == [p.name for p in BENCHMARKS]


@pytest.mark.slow
@pytest.mark.parametrize("path", BENCHMARKS, ids=lambda p: p.stem)
def test_benchmark_runs_as_documented_at_its_smallest_budget(path):
    if path.name == "bench_machine.py" and (0 not in os.sched_getaffinity(0) or len(os.sched_getaffinity(0)) < 2):
        pytest.skip("bench_machine needs CPU 0 and another CPU in this process's affinity")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    start = time.monotonic()
    run = subprocess.Popen(tiny_command(path), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, start_new_session=True)
    try:
        out, _ = run.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        # Ctrl-C first, so that the benchmark's own clean-up ends what it started (bench_sim_load's busy processes
        # live in sessions of their own), then whatever is left of its process group.
        os.killpg(run.pid, signal.SIGINT)
        try:
            out, _ = run.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(run.pid, signal.SIGKILL)
            out, _ = run.communicate()
        pytest.fail(f"{path.name} --tiny ran past {TIMEOUT_S:g} s:\n{out[-4000:]}")
    elapsed = time.monotonic() - start
    print(f"{path.name} --tiny: {elapsed:.1f} s wall, exit {run.returncode}")
    assert run.returncode == 0, f"{path.name} --tiny exited {run.returncode} after {elapsed:.0f} s:\n{out[-4000:]}"
    missing = [f for f in FIGURES[path.name] if not re.search(f, out)]
    assert not missing, f"{path.name} --tiny did not print {missing}:\n{out[-4000:]}"
    if path.name == "bench_dmp.py":
        if "movement_primitives is not installed" in out:
            assert "skipped" in out
        else:   # the peer's column: a time beside learning.dmp's
            assert re.search(rf"3-D learn +{NUMBER} ms \({NUMBER}\) +{NUMBER} ms", out), out[-4000:]
    if path.name == "bench_segmentation.py":
        if MOCAP6.is_dir():
            assert re.search(rf"mocap6 Hamming over 1 seeds: median {NUMBER}", out), out[-4000:]
        else:
            assert "mocap6: skipped, the data set is not at" in out, out[-4000:]
