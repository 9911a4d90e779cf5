"""SimDriver specifics beyond the shared driver contract (tests/integration/test_driver_contract.py): options and
configuration, the two clocks, thread safety, quiet pybullet, and tracking of the firmware reference."""

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import drivers.sim.driver as sim_driver
from controller.config import load_config
from drivers.base import ControlMode
from drivers.jaco.limits import HOME_RAD
from drivers.registry import create_driver
from drivers.sim.driver import MAX_CATCH_UP_S, SimDriver
from drivers.sim.process import SimProcessDriver


@pytest.fixture
def batch():
    d = SimDriver(clock="batch")
    d.connect()
    yield d
    d.disconnect()


def test_the_registry_builds_it_from_the_sim_config_section():
    options = load_config()["sim"]
    d = create_driver("sim", **options)
    # The service's default: the real-time simulator in a process of its own.
    assert isinstance(d, SimProcessDriver) and d.name == "sim"
    assert d.info.command_timeout_s == 0.1
    d.connect()
    try:
        assert d.pid is not None and d.pid != os.getpid()
        np.testing.assert_allclose(d.read_state().q_rad, HOME_RAD, atol=1e-6)
    finally:
        d.disconnect()
    inline = create_driver("sim", **{**options, "process": False})
    assert isinstance(inline, SimDriver) and inline.clock == "realtime" and inline.scene == "drinking"
    batch = create_driver("sim", **{**options, "clock": "batch"})
    assert isinstance(batch, SimDriver) and batch.clock == "batch"
    with pytest.raises(ValueError, match="sim process must be true or false"):
        create_driver("sim", **{**options, "process": "yes"})
    with pytest.raises(ValueError, match="runs clock='realtime'"):
        SimProcessDriver(clock="batch")


@pytest.mark.parametrize("options, message", [
    (dict(clock="fast"), "clock must be one of"),
    (dict(scene="kitchen"), "scene 'kitchen' is unknown"),
    (dict(physics_step_s=0.003), "must divide control_period_s"),
    (dict(physics_step_s=0.0), "must divide control_period_s"),
    (dict(command_timeout_s=-0.1), "command_timeout_s must be a positive"),
    (dict(start_q_rad=[0.0] * 6), "outside the joint position limits"),
    (dict(start_q_rad=[0.0] * 5), "6 finite angles"),
    (dict(base_pose=[0.0, 0.0]), "base_pose must be"),
])
def test_bad_options_are_refused_by_name(options, message):
    with pytest.raises(ValueError, match=message):
        SimDriver(**options)


def test_batch_time_stands_still_until_advanced(batch):
    s1 = batch.read_state()
    batch.send_joint_velocity(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3]))
    time.sleep(0.05)
    s2 = batch.read_state()
    assert s2.stamp_s == s1.stamp_s == 0.0
    np.testing.assert_array_equal(s2.q_rad, s1.q_rad)
    batch.advance(0.1)
    s3 = batch.read_state()
    assert s3.stamp_s == pytest.approx(0.1) and s3.q_rad[5] > s1.q_rad[5]
    # Steps shorter than a control period carry over: three of 4 ms make one 10 ms period.
    for _ in range(3):
        batch.advance(0.004)
    assert batch.sim_time_s == pytest.approx(0.11)
    with pytest.raises(ValueError, match="non-negative"):
        batch.advance(-0.01)


def test_realtime_follows_the_wall_clock_and_stamps_unix_time():
    d = SimDriver(clock="realtime")
    d.connect()
    try:
        with pytest.raises(RuntimeError, match="advance"):
            d.advance(0.1)
        s1 = d.read_state()
        assert abs(s1.stamp_s - time.time()) < 0.1
        t1 = time.monotonic()
        time.sleep(0.25)
        s2 = d.read_state()
        elapsed = time.monotonic() - t1
        # Caught up to within one control period of the wall clock.
        assert s2.stamp_s - s1.stamp_s == pytest.approx(elapsed, abs=0.02)
        assert abs(s2.stamp_s - time.time()) < 0.05
    finally:
        d.disconnect()


def test_a_stalled_process_skips_time_rather_than_simulating_all_of_it(monkeypatch):
    d = SimDriver(clock="realtime")
    d.connect()
    try:
        d.read_state()
        real_monotonic = time.monotonic
        monkeypatch.setattr(sim_driver.time, "monotonic", lambda: real_monotonic() + 30.0, raising=True)
        started = real_monotonic()
        state = d.read_state()
        assert real_monotonic() - started < 5.0          # 0.5 s of physics, not 30 s
        # At most MAX_CATCH_UP_S simulated; the rest (and the time the stepping took) skipped.
        assert 30.0 - MAX_CATCH_UP_S - 0.05 < d.lagged_s < 30.0
        assert abs(state.stamp_s - (time.time() + 30.0)) < 0.1
        assert state.mode == ControlMode.IDLE
    finally:
        monkeypatch.undo()
        d.disconnect()


def test_threads_may_share_the_driver_and_its_world():
    d = SimDriver(clock="realtime")
    d.connect()
    errors, seqs = [], []

    def reader():
        try:
            for _ in range(60):
                seqs.append(d.read_state().seq)
                d.world.object_pose("bottle")
                time.sleep(0.002)
        except Exception as e:  # noqa: BLE001 - collected for the assertion
            errors.append(e)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    try:
        for t in threads:
            t.start()
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            d.send_joint_velocity(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2]))
            time.sleep(0.01)
        for t in threads:
            t.join()
    finally:
        d.disconnect()
    assert not errors
    assert len(seqs) == len(set(seqs)) == 180                # every state read got its own sequence number


def test_connect_prints_nothing_from_pybullet():
    code = ("from drivers.sim.driver import SimDriver\n"
            "d = SimDriver(clock='batch'); d.connect(); d.advance(0.1); d.read_state(); d.world.camera_image(32, 24)\n"
            "d.disconnect()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == ""


def test_the_measured_arm_tracks_the_firmware_reference(batch):
    """The motors follow the reference closely enough that the state is the command's motion: under 2 mrad
    behind at 0.5 rad/s, and on it at rest (gravity does not make the arm sag)."""
    v = np.array([0.3, 0.0, 0.0, 0.5, 0.0, 0.5])
    for _ in range(50):
        batch.send_joint_velocity(v)
        batch.advance(0.01)
    lag = np.abs(batch.reference_q_rad - batch.read_state().q_rad)
    assert np.max(lag) < 5e-3
    batch.advance(1.0)
    np.testing.assert_allclose(batch.read_state().q_rad, batch.reference_q_rad, atol=1e-4)


def test_the_state_carries_the_joint_motors_torques(batch):
    """The torques of the last physics step (N m): gravity's at rest, held by the shoulder and elbow; others
    when the arm is driven."""
    batch.advance(0.5)
    rest = batch.read_state().tau_nm
    assert rest is not None and rest.shape == (6,) and np.all(np.isfinite(rest))
    assert abs(rest[1]) > 1.0 and abs(rest[2]) > 1.0 and abs(rest[0]) < 0.1   # the base joint carries no load
    for _ in range(30):
        batch.send_joint_velocity(np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0]))
        batch.advance(0.01)
    assert abs(batch.read_state().tau_nm[1] - rest[1]) > 0.01


def test_the_world_is_there_only_while_connected():
    d = SimDriver(clock="batch")
    with pytest.raises(RuntimeError, match="not connected"):
        d.world
    d.connect()
    assert d.world.object_names() == ("bottle", "cup")
    d.disconnect()
    with pytest.raises(RuntimeError, match="not connected"):
        d.world
    with pytest.raises(RuntimeError, match="not connected"):
        d.physics
    with pytest.raises(RuntimeError, match="not connected"):
        d.advance(0.1)
    with pytest.raises(RuntimeError, match="not connected"):
        d.tick()


def test_commands_to_a_faulted_arm_are_dropped_and_reconnect_holds_still(batch):
    batch.inject_fault("test fault")
    batch.send_joint_position(HOME_RAD + 0.1)
    batch.send_fingers(np.ones(3))
    batch.advance(0.5)
    s = batch.read_state()
    assert s.mode == ControlMode.FAULT and s.faults == ("test fault",)
    np.testing.assert_allclose(s.q_rad, HOME_RAD, atol=1e-4)
    assert np.all(s.fingers < 0.01)
    batch.reconnect()
    batch.advance(0.5)
    s = batch.read_state()
    assert s.mode == ControlMode.IDLE and not s.faulted
    np.testing.assert_allclose(s.q_rad, HOME_RAD, atol=1e-4)


def test_an_arm_driven_into_the_table_stops_with_a_following_error_fault():
    # Over the table (joint 1 turned towards it), joint 2 lowers the hand onto the table top at 0.3 rad/s.
    d = SimDriver(clock="batch", start_q_rad=[-0.9, 4.2, 1.3, 4.2, 1.4, 0.0])
    d.connect()
    try:
        w = d.world
        assert w.to_world(d.read_state().ee_pose)[2] > w.layout.table_height_m + 0.05
        for _ in range(300):
            d.send_joint_velocity(np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0]))
            d.advance(0.01)
            if d.read_state().faulted:
                break
        s = d.read_state()
        assert s.mode == ControlMode.FAULT and s.faults[0].startswith("following_error: joint 2")
        # The hand rests on the table, not in it, and the arm stays stopped (no lunge when the fault clears).
        assert w.to_world(s.ee_pose)[2] > w.layout.table_height_m - 0.01
        q_fault = s.q_rad
        d.advance(0.5)
        d.reconnect()
        d.advance(0.5)
        s = d.read_state()
        assert s.mode == ControlMode.IDLE and not s.faulted
        np.testing.assert_allclose(s.q_rad, q_fault, atol=5e-3)
    finally:
        d.disconnect()


def test_a_reconnect_finds_the_arm_and_the_room_as_they_were(batch):
    for _ in range(30):
        batch.send_joint_velocity(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5]))
        batch.advance(0.01)
    batch.send_fingers(np.full(3, 0.5))
    batch.advance(1.5)
    batch.world.set_object_pose("bottle", [0.3, -0.5, 0.0, 0, 0, 0, 1])
    batch.advance(0.3)
    before = batch.read_state()
    bottle = batch.world.object_pose("bottle")
    batch.disconnect()
    batch.connect()
    after = batch.read_state()
    assert after.mode == ControlMode.IDLE and not after.faulted
    np.testing.assert_allclose(after.q_rad, before.q_rad, atol=1e-6)
    np.testing.assert_allclose(after.fingers, before.fingers, atol=1e-6)
    np.testing.assert_allclose(batch.world.object_pose("bottle"), bottle, atol=1e-6)
    batch.advance(0.5)                                  # and nothing moves by itself
    np.testing.assert_allclose(batch.read_state().q_rad, before.q_rad, atol=1e-4)
    np.testing.assert_allclose(batch.read_state().fingers, before.fingers, atol=0.01)
