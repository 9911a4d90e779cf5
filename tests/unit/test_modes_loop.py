"""The control loop's logic, period by period and deterministically: the simulated arm on its batch clock and the
loop's clock advanced by hand (no threads, no network). The service-level behaviour is in tests/integration."""

import math

import numpy as np
import pytest

from controller.api.messages import JoystickCommand
from controller.config import load_config
from controller.inbox import Mailbox
from controller.loop import ControlLoop
from controller.loop_settings import LoopSettings
from controller.trajectory import JointTrajectory
from controller.modes import Mode
from controller.safety import limits_from_config
from drivers.jaco.kinematics import ee_pose, jacobian

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from drivers.registry import create_driver  # noqa: E402


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


@pytest.fixture
def rig():
    loop, driver, run, states, events = make_rig()
    yield loop, driver, run, states, events
    driver.disconnect()


def make_rig(**driver_options):
    config = load_config(None)
    driver = create_driver("sim", clock="batch", **driver_options)
    driver.connect()
    clock = Clock()
    states, events = [], []
    loop = ControlLoop(driver, limits_from_config(config.settings.safety, driver.info, 100.0),
                       LoopSettings.from_config(config), jacobian, publish_state=states.append,
                       publish_event=lambda kind, **f: events.append((kind, f)), clock=clock)
    loop.mouth_m = np.array([5.0, 5.0, 5.0])  # far away: the general speed limit applies

    def run(periods, joystick=None):
        for _ in range(periods):
            if joystick is not None:
                loop.offer_joystick(joystick())
            loop.tick()
            driver.advance(0.01)
            clock.now += 0.01
    return loop, driver, run, states, events


def up(speed=0.04):
    return lambda: JoystickCommand(np.array([0.0, 0.0, speed]), np.zeros(3), 0.0, None, "pad")


def test_mailbox_keeps_only_the_latest():
    box = Mailbox()
    box.put("a")
    box.put("b")
    assert box.take() == "b" and box.dropped == 1 and box.take() is None


def test_connect_gives_idle_and_joystick_starts_teaching_at_once(rig):
    loop, driver, run, states, events = rig
    assert loop.mode is Mode.DISCONNECTED
    run(1)
    assert loop.mode is Mode.IDLE and states[-1].mode == "idle"
    z0 = driver.read_state().ee_pose[2]
    run(1, up())
    assert loop.mode is Mode.TEACHING and loop.owner == "pad"
    run(100, up())
    assert driver.read_state().ee_pose[2] > z0 + 0.02
    assert states[-1].cmd and any(abs(v) > 0 for v in states[-1].sent)


def test_watchdog_after_200_ms_of_silence_then_rest(rig):
    loop, driver, run, states, events = rig
    run(1)
    run(50, up())
    run(20)  # 200 ms of silence: not yet
    assert loop.mode is Mode.TEACHING
    run(2)
    assert loop.mode is Mode.STOPPING
    assert [f["reason"] for kind, f in events if kind == "watchdog"] == ["joystick silent for more than 200 ms"]
    speeds = []
    for _ in range(100):
        run(1)
        speeds.append(np.abs(np.array(states[-1].sent)).max())
    assert loop.mode is Mode.IDLE
    assert all(b <= a + 1e-12 for a, b in zip(speeds, speeds[1:]))  # decelerating, never speeding up


def test_soft_stop_decelerates_and_estop_zeroes_at_once_and_latches(rig):
    loop, driver, run, states, events = rig
    run(1)
    run(60, up())
    moving = np.abs(np.array(states[-1].sent)).max()
    loop.request_stop("test")
    run(1, up())
    assert loop.mode is Mode.STOPPING
    first = np.abs(np.array(states[-1].sent)).max()
    assert 0 < first < moving  # the first command after the stop already decelerates
    run(100)
    assert loop.mode is Mode.IDLE
    run(1)
    run(60, up())
    loop.request_estop("test")
    run(1)
    assert loop.mode is Mode.ESTOPPED and np.all(np.array(states[-1].sent) == 0)
    z = driver.read_state().ee_pose[2]
    run(50, up())
    assert loop.mode is Mode.ESTOPPED and abs(driver.read_state().ee_pose[2] - z) < 0.003
    assert loop.resume()["mode"] == "idle"
    run(10)
    assert abs(driver.read_state().ee_pose[2] - z) < 0.003  # resuming never moves


def test_a_client_losing_its_token_stops_only_if_it_owns_the_motion(rig):
    loop, driver, run, states, events = rig
    run(1)
    run(30, up())
    loop.client_lost("someone-else")
    run(2, up())
    assert loop.mode is Mode.TEACHING
    loop.client_lost("pad")
    run(1)
    assert loop.mode is Mode.STOPPING


def test_a_driver_fault_stops_everything(rig):
    loop, driver, run, states, events = rig
    run(1)
    run(30, up())
    driver.inject_fault("encoder")
    run(1, up())
    assert loop.mode is Mode.FAULT and "encoder" in states[-1].faults
    run(20, up())
    assert loop.mode is Mode.FAULT
    assert loop.resume()["mode"] == "idle"


def test_timing_statistics(rig):
    loop, driver, run, states, events = rig
    run(50)
    timing = loop.timing()
    assert timing["periods"] == 50 and math.isclose(timing["period_ms_p50"], 10.0, abs_tol=1e-6)
    # tick() alone (no pacing thread) spins nothing; the margin is the configured cap until it has learned.
    assert timing["spin_ms_mean"] == 0.0 and timing["spin_stalls"] == 0
    assert timing["wake_margin_ms"] == pytest.approx(loop.settings.spin_max_s * 1e3)


def test_teleop_twist_maps_through_the_jacobian_and_stays_bounded_near_singularities():
    from controller.teleop import joint_velocity_from_twist
    from drivers.jaco.limits import HOME_RAD

    q = np.array(HOME_RAD)
    jac = jacobian(q)
    twist = np.array([0.03, -0.02, 0.01, 0.0, 0.1, -0.05])
    dq = joint_velocity_from_twist(jac, twist[:3], twist[3:], damping=0.03)
    assert np.allclose(jac @ dq, twist, atol=1e-9)  # exact away from singular configurations
    singular = q.copy()
    singular[2] = singular[1] - np.pi  # elbow stretched out (joint 3 aligned with joint 2)
    dq_singular = joint_velocity_from_twist(jacobian(singular), np.array([0.2, 0.0, 0.0]), np.zeros(3), 0.03)
    assert np.all(np.isfinite(dq_singular)) and np.max(np.abs(dq_singular)) < 10.0


def test_wrist_rotation_from_the_joystick_turns_the_hand_in_place(rig):
    from scipy.spatial.transform import Rotation

    loop, driver, run, states, events = rig
    run(1)
    before = driver.read_state().ee_pose
    turn = lambda: JoystickCommand(np.zeros(3), np.array([0.0, 0.0, 0.3]), 0.0, None, "pad")  # noqa: E731
    run(100, turn)
    after = driver.read_state().ee_pose
    angle = (Rotation.from_quat(after[3:]) * Rotation.from_quat(before[3:]).inv()).magnitude()
    assert angle > 0.1
    assert np.linalg.norm(after[:3] - before[:3]) < 0.01  # the hand turned about itself, it did not travel


def test_finger_rate_closes_the_hand(rig):
    loop, driver, run, states, events = rig
    run(1)
    close = lambda: JoystickCommand(np.zeros(3), np.zeros(3), 1.0, None, "pad")  # noqa: E731
    run(150, close)
    assert np.min(driver.read_state().fingers) > 0.5


def test_state_stamp_follows_the_loop_statistics(rig, monkeypatch):
    """`t` is stamped once the message's fields are built: the once-a-second loop statistics are not part of
    the delivery latency a subscriber measures from `t` (only encoding and zenoh follow the stamp)."""
    loop, driver, run, states, events = rig
    import controller.loop as loop_module

    wall = [5000.0]
    monkeypatch.setattr(loop_module.time, "time", lambda: wall[0])
    timing = loop.timing

    def slow_timing():
        wall[0] += 1.0  # the statistics "take" one second of wall time
        return timing()

    monkeypatch.setattr(loop, "timing", slow_timing)
    run(100)
    with_stats = [s for s in states if s.loop is not None]
    assert with_stats, "no state carried the loop statistics"
    assert with_stats[-1].t == wall[0]


@pytest.mark.parametrize("stall_s, command_timeout_s", [(0.09, 0.1), (0.3, 0.1), (0.3, 0.03)])
def test_a_replay_follows_its_plan_in_time_through_a_late_period(stall_s, command_timeout_s):
    # Drivers hold the last command until their command timeout (ArmInfo.command_timeout_s), then stop: through a
    # stall of the loop the arm goes on along the plan for the stall's length, up to that timeout, and the loop must
    # pick the plan up where the arm now is. Off the plan here, 90 ms and 0.3 s stalls: 0.35 and 0.47 mm (0.83 mm
    # before the plan was kept from falling behind where the arm is measured: it brakes on past its timeout); counting
    # periods instead 3.5 and 4.0 mm; following the wall clock 0.35 and 6.9 mm. A driver with a 30 ms timeout, 0.3 s
    # stall: 0.45 mm (0.80 mm); with the loop's former fixed 0.1 s hold instead of the driver's own timeout, 1.92 mm.
    loop, driver, run, states, events = make_rig(command_timeout_s=command_timeout_s)
    try:
        _replay_through_a_stall(loop, driver, run, events, stall_s)
    finally:
        driver.disconnect()


def _replay_through_a_stall(loop, driver, run, events, stall_s):
    run(2)
    q0 = np.asarray(loop.state.q_rad, float)
    t = np.arange(150) * 0.01
    speed = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])               # rad/s, within the default limits
    ramp = np.minimum(t / 0.3, 1.0)[:, None]                      # reaches its speed in 0.3 s, within the filter's
    dq = speed * ramp
    q = q0 + np.cumsum(dq, axis=0) * 0.01 - dq[0] * 0.01
    plan = JointTrajectory("r1", "test", t, q, dq, np.full(t.size, float(loop.state.fingers[0])),
                           np.zeros(t.size, int), np.array([ee_pose(row)[:3] for row in q]))
    loop.begin_task("r1", "test")
    loop.start_trajectory(plan)
    run(60)
    driver.advance(stall_s)  # the loop stalls; the driver goes on with the last velocity sent, then stops
    loop.clock.now += stall_s
    run(100)
    finished = [f for kind, f in events if kind == "task_finished"]
    assert finished and finished[-1]["run"] == "r1"
    assert finished[-1]["max_path_error_m"] < 0.001, finished[-1]


def _ramp_plan(loop, seconds=1.5):
    """A plan on joint 1 from where the arm is: 0.1 rad/s, reached in 0.3 s (within the filter's limits)."""
    q0 = np.asarray(loop.state.q_rad, float)
    t = np.arange(int(round(seconds * 100))) * 0.01
    speed = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    dq = speed * np.minimum(t / 0.3, 1.0)[:, None]
    q = q0 + np.cumsum(dq, axis=0) * 0.01 - dq[0] * 0.01
    return JointTrajectory("r1", "test", t, q, dq, np.full(t.size, float(loop.state.fingers[0])),
                           np.zeros(t.size, int), np.array([ee_pose(row)[:3] for row in q]))


def _pause_the_arm(loop, periods):
    """The loop goes on while the arm does not: the simulated arm's clock stands still (its process got no CPU, or
    skipped the time it could not step), so every state read is the one before the pause."""
    for _ in range(periods):
        loop.tick()
        loop.clock.now += 0.01


def test_a_replay_waits_for_an_arm_that_paused_while_the_loop_went_on(rig):
    # The loop on time, the arm not (the simulator short of CPU): the plan must not run away from the arm, or the
    # tracking term catches up at the joint-speed limit, centimetres behind (issue 19: 5-85 mm on a loaded machine).
    loop, driver, run, states, events = rig
    run(2)
    loop.begin_task("r1", "test")
    loop.start_trajectory(_ramp_plan(loop))
    run(60)
    _pause_the_arm(loop, 30)
    run(150)
    finished = [f for kind, f in events if kind == "task_finished"]
    assert finished and finished[-1]["run"] == "r1", events[-3:]
    assert finished[-1]["max_path_error_m"] < 0.001, finished[-1]
    assert finished[-1]["waited_s"] >= 0.2, finished[-1]   # the plan waited most of the pause


def test_a_replay_whose_arm_stops_following_fails_instead_of_waiting_for_ever(rig):
    from controller.motions.replay import STALLED_S

    loop, driver, run, states, events = rig
    run(2)
    loop.begin_task("r1", "test")
    loop.start_trajectory(_ramp_plan(loop, seconds=3.0))
    run(40)
    _pause_the_arm(loop, int(STALLED_S * 100) + 10)
    failed = [f for kind, f in events if kind == "task_failed"]
    assert failed and "stopped following its plan" in failed[-1]["error"], events[-3:]
    assert loop.mode is Mode.IDLE


def test_a_replay_keeps_the_holds_of_its_plan(rig):
    # Where the plan is at rest the arm is at many of its rows at once: the plan must not take the last of them for
    # where the arm is, or a hold (the straw at the mouth) would be cut short.
    loop, driver, run, states, events = rig
    run(2)
    q0 = np.asarray(loop.state.q_rad, float)
    s = np.linspace(0.0, 1.0, 60)
    there = 0.1 * np.sin(np.pi * s) ** 2
    speed = np.concatenate([there, np.zeros(100), -there])   # joint 1: out, a 1 s hold, back
    dq = np.zeros((speed.size, 6))
    dq[:, 0] = speed
    q = q0 + np.cumsum(dq, axis=0) * 0.01 - dq[0] * 0.01
    t = np.arange(speed.size) * 0.01
    plan = JointTrajectory("r1", "test", t, q, dq, np.full(t.size, float(loop.state.fingers[0])),
                           np.zeros(t.size, int), np.array([ee_pose(row)[:3] for row in q]))
    loop.begin_task("r1", "test")
    loop.start_trajectory(plan)
    periods = 0
    while not any(kind == "task_finished" for kind, _ in events) and periods < 400:
        run(1)
        periods += 1
    finished = [f for kind, f in events if kind == "task_finished"]
    assert finished and finished[-1]["max_path_error_m"] < 0.001, finished
    assert t.size - 10 <= periods <= t.size + 2   # the plan's duration, the hold included
