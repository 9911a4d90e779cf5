"""The simulator in a process of its own (drivers/sim/process.py), beyond the driver contract that it passes too
(tests/integration/test_driver_contract.py, `sim_process`): the shared-memory blocks refuse torn copies, commands
keep their order across the mailbox and the pipe, a stuck or dead simulator never blocks or crashes its caller,
and the process ends with its caller."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from drivers.base import ArmState, ControlMode, StopKind
from drivers.sim.link import Command, Query, StateBlock, Velocity, VelocityMailbox, in_order
from drivers.sim.process import SILENT_FAULT_S, SimProcessDriver
from drivers.sim.shared_record import SharedRecord
from processes import process_is_running, still_running_after

STILL_RAD = 0.003


def a_state(faults=()):
    return ArmState(stamp_s=1.5e9, seq=7, q_rad=np.arange(6.0), dq_rad_s=np.arange(6.0) / 10,
                    ee_pose=np.array([0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]), fingers=np.array([0.1, 0.2, 0.3]),
                    mode=ControlMode.JOINT_VELOCITY, faults=faults)


def test_the_state_block_gives_back_what_was_written():
    block = StateBlock(6, 3)
    assert block.read() is None  # nothing written yet
    block.write(a_state(("joint 2 über current", "second")), 4.0)
    state, published_s = block.read()
    assert state.faults == ("joint 2 über current", "second") and published_s == 4.0
    assert state.stamp_s == 1.5e9 and state.mode == ControlMode.JOINT_VELOCITY
    np.testing.assert_array_equal(state.q_rad, np.arange(6.0))
    np.testing.assert_array_equal(state.fingers, [0.1, 0.2, 0.3])
    block.write(a_state(), 5.0)
    assert block.read()[0].faults == ()


def test_a_shared_record_gives_the_write_before_while_the_latest_is_overwritten_and_refuses_torn_copies():
    record = SharedRecord(4)
    assert record.read() is None
    record.write(np.full(4, 1.0))
    record.write(np.full(4, 2.0))
    np.testing.assert_array_equal(record.read(), np.full(4, 2.0))
    record.damage("latest", "unfinished")  # a write under way that never ends (the writer lost its CPU, or died)
    np.testing.assert_array_equal(record.read(), np.full(4, 1.0))  # one write old, not nothing
    record.damage("previous", "changed")
    assert record.read() is None           # nothing whole left
    record.write(np.full(4, 3.0))          # into the previous slot, which it repairs
    np.testing.assert_array_equal(record.read(), np.full(4, 3.0))
    record.write(np.full(4, 4.0))          # into the unfinished one, which it repairs too
    np.testing.assert_array_equal(record.read(), np.full(4, 4.0))
    other = SharedRecord(4)
    other.write(np.full(4, 1.0))
    other.write(np.full(4, 2.0))
    other.damage("latest", "changed")      # a value changed under the reader, versions even and equal: the CRC sees it
    np.testing.assert_array_equal(other.read(), np.full(4, 1.0))
    with pytest.raises(ValueError, match="holds 4 values"):
        record.write(np.zeros(5))


def test_the_velocity_mailbox_keeps_the_latest():
    box = VelocityMailbox(6)
    assert box.read() is None
    box.write(3, np.full(6, 0.1), 10.0)
    box.write(5, np.full(6, 0.2), 11.0)
    seq, sent_s, dq = box.read()
    assert seq == 5 and sent_s == 11.0 and np.all(dq == 0.2)


@pytest.fixture
def arm():
    d = SimProcessDriver()
    d.connect()
    yield d
    d.disconnect()


def wait_for(condition, timeout_s: float, failure: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, failure
        time.sleep(0.01)


def joint6(d):
    return d.read_state().q_rad[5]


def test_commands_that_meet_in_one_round_keep_their_order_and_a_velocity_after_a_stop_acts(arm):
    q = arm.read_state().q_rad
    os.kill(arm.pid, signal.SIGSTOP)  # both commands wait, so the simulator takes them in one round
    try:
        arm.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.3]))
        arm.send_joint_position(q)   # newer: the arm holds where it is
    finally:
        os.kill(arm.pid, signal.SIGCONT)
    time.sleep(0.2)  # obeyed the other way round, the velocity would have turned joint 6 by 0.03 rad
    assert abs(joint6(arm) - q[5]) < STILL_RAD
    arm.stop(StopKind.SOFT)
    start = joint6(arm)
    for _ in range(20):
        arm.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.3]))
        time.sleep(0.01)
    assert joint6(arm) - start > 0.02


def test_a_velocity_read_late_holds_only_for_the_rest_of_its_command_timeout(arm):
    q = arm.read_state().q_rad
    os.kill(arm.pid, signal.SIGSTOP)
    try:
        arm.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.3]))
        time.sleep(0.3)  # longer than the 0.1 s command timeout: stale by the time the simulator reads it
    finally:
        os.kill(arm.pid, signal.SIGCONT)
    time.sleep(0.2)
    assert abs(joint6(arm) - q[5]) < STILL_RAD  # obeyed afresh it would have turned the joint 0.03 rad


def test_world_queries_are_answered_by_the_simulator_and_its_errors_come_back(arm):
    cup = np.asarray(arm.world.object_pose("cup"))
    moved = cup.copy()
    moved[1] += 0.05
    arm.world.set_object_pose("cup", moved)
    np.testing.assert_allclose(arm.world.object_pose("cup")[:3], moved[:3], atol=2e-3)
    with pytest.raises(ValueError, match="no object 'teapot'"):
        arm.world.object_pose("teapot")
    assert arm.held_object is None and arm.watchdog_stops == 0
    with pytest.raises(AttributeError):
        arm.world._private  # noqa: B018 - only public methods travel


def test_a_reconnect_finds_the_arm_and_the_objects_where_they_were_left(arm):
    for _ in range(30):
        arm.send_joint_velocity(np.array([0, 0, 0, 0, 0, 0.3]))
        time.sleep(0.01)
    arm.stop(StopKind.EMERGENCY)
    time.sleep(0.1)
    q = arm.read_state().q_rad
    cup = np.asarray(arm.world.object_pose("cup"))
    cup[0] -= 0.04
    arm.world.set_object_pose("cup", cup)
    pid = arm.pid
    arm.disconnect()
    assert arm.read_state().mode == ControlMode.DISCONNECTED and not arm.connected
    arm.connect()
    assert arm.pid != pid
    np.testing.assert_allclose(arm.read_state().q_rad, q, atol=1e-4)
    np.testing.assert_allclose(arm.world.object_pose("cup")[:3], cup[:3], atol=2e-3)


def test_a_dead_simulator_is_a_fault_its_caller_survives_and_reconnect_never_moves(arm):
    q = arm.read_state().q_rad
    os.kill(arm.pid, signal.SIGKILL)
    wait_for(lambda: arm.read_state().faulted, 2.0, "a killed simulator was not reported")
    state = arm.read_state()
    assert state.mode == ControlMode.FAULT and "exited" in state.faults[0]
    arm.send_joint_velocity(np.full(6, 0.2))  # goes nowhere, raises nothing
    arm.stop(StopKind.EMERGENCY)
    arm.reconnect()
    assert arm.connected and not arm.read_state().faulted
    time.sleep(0.3)
    np.testing.assert_allclose(arm.read_state().q_rad, q, atol=1e-4)


def test_a_simulator_killed_in_the_middle_of_a_write_is_still_reported(arm):
    arm.state_block.record.damage("latest", "unfinished")  # a write under way, never to end
    os.kill(arm.pid, signal.SIGKILL)
    wait_for(lambda: any("exited" in f for f in arm.read_state().faults), 2.0,
             "a simulator that died mid-write was not reported")
    assert "exited" in arm.read_state().faults[-1] and not np.any(arm.read_state().dq_rad_s)


def test_reconnect_restarts_a_simulator_that_hangs_and_never_moves_the_arm(arm, monkeypatch):
    # A hung simulator is killed at once, not given the graceful STOP_WAIT_S to read a closed pipe it never reads:
    # `reconnect` runs on the control loop's thread (2.1 s there, past the unit's 2 s watchdog). With the wait
    # made 120 s, a restart that waited would take longer than any start of a new simulator may.
    import drivers.sim.process as sim_process

    monkeypatch.setattr(sim_process, "STOP_WAIT_S", 120.0)
    q = arm.read_state().q_rad
    pid = arm.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(SILENT_FAULT_S + 0.2)
        assert "no state" in arm.read_state().faults[-1]
        started = time.monotonic()
        arm.reconnect()
        assert time.monotonic() - started < sim_process.START_TIMEOUT_S + sim_process.QUERY_TIMEOUT_S, \
            "reconnect waited for a hung simulator to end by itself"
        assert arm.pid != pid and not arm.read_state().faulted
        time.sleep(0.3)
        np.testing.assert_allclose(arm.read_state().q_rad, q, atol=1e-4)
    finally:
        if process_is_running(pid):
            os.kill(pid, signal.SIGCONT)


def test_a_stuck_simulator_never_blocks_its_caller_and_is_reported(arm):
    os.kill(arm.pid, signal.SIGSTOP)
    try:
        for _ in range(20000):  # more wake-ups than the pipe holds
            arm.send_joint_velocity(np.zeros(6))
        arm.stop(StopKind.EMERGENCY)
        assert arm.dropped_commands > 0
        time.sleep(SILENT_FAULT_S + 0.2)
        state = arm.read_state()
        assert state.mode == ControlMode.FAULT and "no state" in state.faults[-1]
    finally:
        os.kill(arm.pid, signal.SIGCONT)
    wait_for(lambda: not arm.read_state().faulted, 2.0, "the simulator did not recover after it was let go on")


def test_a_ctrl_c_in_the_terminal_leaves_the_simulated_arm_running(arm):
    os.kill(arm.pid, signal.SIGINT)
    time.sleep(0.1)
    stamp = arm.read_state().stamp_s
    # it publishes again (a loaded machine may hold it up a while)
    wait_for(lambda: arm.read_state().stamp_s > stamp, 2.0, "the simulator stopped publishing after SIGINT")
    assert not arm.read_state().faulted and arm.pid is not None and process_is_running(arm.pid)


def test_the_simulator_ends_with_its_callers_process():
    script = textwrap.dedent("""
        import os, sys
        from drivers.sim.process import SimProcessDriver
        if __name__ == "__main__":
            d = SimProcessDriver()
            d.connect()
            print(d.pid, flush=True)
            os._exit(0)  # no disconnect, no clean-up: as a crash would end it
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    pid = int(out.stdout.split()[0])
    assert not still_running_after([pid], 5.0), f"the simulator's process {pid} outlived its caller"


def test_a_velocity_written_between_the_mailbox_read_and_a_stop_is_not_obeyed_after_the_stop():
    """The simulator reads the mailbox, then the pipe. A velocity (seq 5) written between the two, then a stop
    (seq 6): the round sees the older velocity (seq 4) and the stop; the next round must not obey seq 5."""
    stop = Command(6, "stop", (StopKind.EMERGENCY,))
    first, motion_seq = in_order((4, 0.0, np.full(6, 0.1)), [stop], 3)
    assert [type(m) for m in first] == [Velocity, Command] and motion_seq == 6
    second, motion_seq = in_order((5, 0.0, np.full(6, 0.1)), [], motion_seq)
    assert second == [] and motion_seq == 6
    # A velocity sent after the stop acts; a query or the fingers in between do not make it stale.
    query = Query(7, "world", "object_names")
    fingers = Command(8, "send_fingers", (np.ones(3),))
    third, motion_seq = in_order((9, 0.0, np.full(6, 0.2)), [fingers, query], motion_seq)
    assert [type(m) for m in third] == [Query, Command, Velocity] and motion_seq == 9
    fourth, _ = in_order((10, 0.0, np.full(6, 0.2)), [Query(11, "attr", "held_object")], motion_seq)
    assert [type(m) for m in fourth] == [Velocity, Query]
    # A reconnect (or an injected fault) ends a velocity too: the arm holds afterwards.
    fifth, motion_seq = in_order((12, 0.0, np.full(6, 0.2)), [Query(14, "driver", "reconnect")], 10)
    assert [type(m) for m in fifth] == [Velocity, Query] and motion_seq == 14
    assert in_order((13, 0.0, np.full(6, 0.2)), [], motion_seq)[0] == []


# -- a starved simulator is not a silent one (issue 19: "no state for 1.0 s" beside three busy processes) -------
def test_a_catch_up_bounded_in_wall_time_skips_what_it_could_not_step(monkeypatch):
    """The simulator's process bounds each catch-up's wall time (CATCH_UP_WALL_S): a simulator that gets too little
    CPU to step in real time publishes after that long and skips the rest, instead of stepping the whole 0.5 s
    budget first (which, at a tenth of a CPU, took 0.5-1 s of wall time without a state)."""
    import drivers.sim.driver as sim_driver
    from drivers.sim.driver import SimDriver

    d = SimDriver(clock="realtime")
    d.connect()
    try:
        d.read_state()
        real_tick, real_monotonic, ahead = d.tick, time.monotonic, [0.0]

        def slow_tick():  # a period's physics that takes longer than the period: the starved simulator
            time.sleep(0.015)
            real_tick()

        d.tick = slow_tick
        monkeypatch.setattr(sim_driver.time, "monotonic", lambda: real_monotonic() + ahead[0])
        ahead[0] = 0.4  # the clock jumps: 0.4 s behind, as after a stall
        d.catch_up_wall_s = 0.03
        started = real_monotonic()
        state = d.read_state()
        took = real_monotonic() - started
        assert took < 0.03 + 2 * 0.015 + 0.1, f"a bounded catch-up took {took:.3f} s"
        assert 0.4 - 0.1 < d.lagged_s <= 0.4 + took  # stepped a few periods, skipped the rest
        assert abs(state.stamp_s - (time.time() + 0.4)) < 0.05  # the state is of now, not of 0.4 s ago
        # Unbounded (the in-process default), a simulator slower than real time never catches up: it steps the
        # whole MAX_CATCH_UP_S budget (50 periods, 0.75 s here) before it returns, the old silence.
        d.catch_up_wall_s = None
        ahead[0] = 0.6
        started = real_monotonic()
        d.read_state()
        budget = round(sim_driver.MAX_CATCH_UP_S / d.timing.control_period_s)
        assert real_monotonic() - started > budget * 0.015
    finally:
        monkeypatch.undo()
        d.disconnect()


def test_a_simulator_starved_of_cpu_keeps_publishing_and_is_not_reported_silent(arm):
    """Starvation, made exact: the simulator runs 2 ms out of every 40 (5% of the wall time, below the 7% its
    physics needs in real time). It falls behind at every turn; it must still publish states, never go silent.
    Before CATCH_UP_WALL_S it stepped 50 periods (0.5 s of physics) before each state, 0.8 s of wall time at
    this share, and the driver reported 'no state for 1.0 s'."""
    import threading

    pid = arm.pid
    running = threading.Event()
    running.set()

    def starve():
        while running.is_set():
            os.kill(pid, signal.SIGCONT)
            time.sleep(0.002)
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.038)
        os.kill(pid, signal.SIGCONT)

    starver = threading.Thread(target=starve, daemon=True)
    faults, published, ends = [], [], time.monotonic() + 4.0
    starver.start()
    try:
        while time.monotonic() < ends:
            state = arm.read_state()
            if state.faulted:
                faults.append(state.faults)
            published.append(arm.last_published_s)
            time.sleep(0.01)
    finally:
        running.clear()
        starver.join(2.0)
        os.kill(pid, signal.SIGCONT)
    gaps = np.diff(np.unique(published))
    assert not faults, f"a starved simulator was reported: {faults[0]}"
    assert gaps.size > 20 and gaps.max() < SILENT_FAULT_S / 2, f"largest gap between states {gaps.max():.3f} s"


def test_a_reader_held_up_after_its_read_does_not_count_its_own_lateness_as_silence(arm):
    """The control loop may lose its CPU (or the GIL) between copying the state and looking at the clock: the
    state it copied was fresh, so that lateness is the reader's, not the simulator's."""
    block = arm.state_block
    real_read = block.read

    def read_then_lose_the_cpu():
        got = real_read()
        time.sleep(SILENT_FAULT_S + 0.2)
        return got

    block.read = read_then_lose_the_cpu
    try:
        state = arm.read_state()
    finally:
        del block.read
    assert not state.faulted, state.faults


def test_a_stopped_simulator_is_reported_within_its_timeout_and_a_tenth_of_a_second():
    d = SimProcessDriver()
    d.connect()
    pid = d.pid
    try:
        wait_for(lambda: not d.read_state().faulted, 2.0, "the simulator did not start publishing")
        os.kill(pid, signal.SIGSTOP)
        stopped = time.monotonic()
        while not d.read_state().faulted:
            assert time.monotonic() - stopped < SILENT_FAULT_S + 1.0, "a stopped simulator was never reported"
            time.sleep(0.005)
        after = time.monotonic() - stopped
        assert "no state" in d.read_state().faults[-1]
        # Not before its timeout (less the age of the last state when it stopped), not 0.1 s after it.
        assert SILENT_FAULT_S - 0.2 < after < SILENT_FAULT_S + 0.1, f"reported {after:.3f} s after the stop"
    finally:
        if process_is_running(pid):
            os.kill(pid, signal.SIGCONT)
        d.disconnect()
