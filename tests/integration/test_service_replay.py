"""Task replay through the real service on the simulated arm: a library learned from demonstrations (known
segmentation, so the test checks replay, not the sampler), a request over zenoh with new object poses, planning
in the planner process, streaming at 100 Hz through the safety filter; preemption by joystick and stop."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from controller.api import messages as msg
from controller.config import load_config
from controller.planning import PlanningProcess
from controller.trajectory import PlanSettings
from controller.safety import limits_from_config
from controller.service import ControllerService
from drivers.jaco.kinematics import ee_pose
from drivers.jaco.limits import HOME_RAD, arm_info
from drivers.registry import create_driver
from processes import busy_cores, still_running_after

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from test_service import KEYS, Client, free_port, service_config  # noqa: E402

HOME = ee_pose(np.array(HOME_RAD))
ABOVE_MARKER = np.array([0.0, 0.0, 0.05])              # primitive 0 ends 5 cm above the marker (marker frame)
RETREAT = HOME[:3] + np.array([0.0, 0.06, 0.04])       # primitive 1 ends here (robot frame)
GIVEN_LABELS_MODEL = "var1"   # the libraries here are learned from labels given per sample; var1 takes every sample
REACH_S, RETREAT_S = 2.0, 2.0
DEMO_MARKERS = [HOME[:3] + np.array(d) for d in ([0.08, -0.05, -0.12], [-0.06, -0.08, -0.10], [0.02, 0.08, -0.14])]
NEW_MARKER = np.array([*(HOME[:3] + np.array([0.05, 0.04, -0.11])), 0.0, 0.0, 0.0, 1.0])


def _min_jerk(s):
    return 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5


def _demo(marker: np.ndarray, rate_hz: float = 50.0):
    goal = marker[:3] + ABOVE_MARKER
    rows = []
    n0, n1 = int(REACH_S * rate_hz), int(RETREAT_S * rate_hz)
    for k in range(n0 + 1):
        rows.append([k / rate_hz, *(HOME[:3] + _min_jerk(k / n0) * (goal - HOME[:3])), *HOME[3:], 0.0])
    for k in range(1, n1 + 1):
        rows.append([REACH_S + k / rate_hz, *(goal + _min_jerk(k / n1) * (RETREAT - goal)), *HOME[3:], 0.0])
    return rows


def build_library(directory, path):
    """"touch marker": reach above a marker, then retreat to a fixed point, demonstrated at three markers."""
    from learning.demonstrations import DemonstrationWriter

    directory.mkdir(parents=True)
    for i, marker in enumerate(DEMO_MARKERS):
        pose = [*map(float, marker), 0.0, 0.0, 0.0, 1.0]
        meta = {"task": "touch marker", "phrases": ["touch", "touch the marker"], "objects": {"marker": pose}}
        with DemonstrationWriter(directory / f"touch_{i}.csv", meta) as writer:
            for row in _demo(np.array(pose)):
                writer.append(row)
    content = learn_known_steps(directory, path)
    assert {p.frame.frame for p in content.primitives.values()} == {"marker", "robot"}


def learn_known_steps(directory, path):
    """The library of the demonstrations in `directory`, segmented where the reach ends (REACH_S) in each."""
    from learning.demonstrations import read_demonstration_dir
    from learning.library import write_library
    from learning.settings import LearnSettings
    from learning.skills import SegmentationOutcome, learn_library, stored_from_files

    demos = read_demonstration_dir(directory)

    def known_segments(series):
        return SegmentationOutcome([(np.arange(s.shape[0]) / 10.0 >= REACH_S).astype(int) for s in series],
                                   {"given": True})

    content = learn_library([stored_from_files(d) for d in demos], demos,
                            LearnSettings(chains=1, iterations=1, model=GIVEN_LABELS_MODEL),
                            segmenter=known_segments)
    write_library(path, content)
    return content


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    build_library(root / "demos", root / "library.sqlite")
    return root / "library.sqlite"


@pytest.fixture(scope="module")
def planner(library):
    config = load_config(None)
    settings = PlanSettings(library=str(library))
    p = PlanningProcess(settings, limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1), 100.0))
    p.start()
    yield p
    p.close()


@pytest.fixture
def running(tmp_path, planner, library):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = service_config(tmp_path)
    config.override("replay.library", str(library))
    service = ControllerService(config, create_driver("sim"), listen=[endpoint], planner=planner)
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 5.0)
        yield service, client
    finally:
        client.close()
        service.close()


def events(client, kind):
    return [e for e in client.events if e["event"] == kind]


def test_task_replay_on_new_object_poses_follows_the_plan(running):
    service, client = running
    tasks = client.query("tasks")["tasks"]
    assert [t["name"] for t in tasks] == ["touch marker"] and tasks[0]["objects"] == ["marker"]
    t0 = time.monotonic()
    reply = client.query("task", msg.TaskRequest("touch", {"marker": NEW_MARKER}).encode(), timeout_s=60)
    print(f"planned in {time.monotonic() - t0:.2f} s; motion {reply.get('duration_s')} s")
    assert reply["ok"], reply
    run = reply["run"]
    assert reply["task"] == "touch marker"
    client.wait_for(lambda s: s.mode == "replaying" and s.run == run, 2.0)
    state = client.wait_for(lambda s: s.mode == "idle", reply["duration_s"] + 10.0)
    client.wait_event("task_finished", 3.0)   # the scene's figures follow the replay's end by a few samples
    finished = events(client, "task_finished")
    assert finished and finished[-1]["run"] == run, client.event_kinds()
    assert finished[-1]["max_path_error_m"] < 0.005  # the executed path stays within 5 mm of the plan
    # in the simulated drinking scene the replay is scored as the demo scores it (this task drinks nothing)
    scene = finished[-1]["scene"]
    assert scene["scene"] == "drinking" and scene["success"] is False and scene["drank"] is False
    assert scene["bottle_upright_on_table"] and scene["min_straw_to_mouth_m"] > 0.1
    assert scene["duration_s"] >= reply["duration_s"] - 1.0   # sampled through the whole run
    # it went above the new marker, then to the retreat point
    path = np.array([s.pose[:3] for s in client.states if s.run == run])
    goal = NEW_MARKER[:3] + ABOVE_MARKER
    assert np.min(np.linalg.norm(path - goal, axis=1)) < 0.01
    assert np.linalg.norm(np.array(state.pose[:3]) - RETREAT) < 0.01
    primitives = [s.primitive for s in client.states if s.run == run and s.primitive is not None]
    assert sorted(set(primitives)) == [0, 1] and primitives[0] == 0 and primitives[-1] == 1  # in order


def test_instruction_alone_uses_the_latest_published_poses_and_unknown_objects_are_refused(running):
    service, client = running
    refused = client.query("task", msg.TaskRequest("touch the marker").encode(), timeout_s=60)
    assert refused["ok"] is False and "marker" in refused["error"]
    client.wait_for(lambda s: s.mode == "idle", 1.0)
    client.session.put(KEYS.objects, msg.ObjectsMessage({"marker": NEW_MARKER}).encode())
    time.sleep(0.2)
    reply = client.query("task", msg.TaskRequest("touch the marker").encode(), timeout_s=60)
    assert reply["ok"], reply
    client.wait_for(lambda s: s.mode == "replaying" and s.primitive is not None, 3.0)
    client.session.put(KEYS.stop, b"")
    client.wait_for(lambda s: s.mode == "idle", 3.0)
    assert "stopped" in client.wait_event("task_failed", 3.0, run=reply["run"])["error"]


def test_joystick_preempts_a_replay_but_streaming_zeros_does_not(running):
    service, client = running
    reply = client.query("task", msg.TaskRequest("touch", {"marker": NEW_MARKER}).encode(), timeout_s=60)
    assert reply["ok"], reply
    client.wait_for(lambda s: s.mode == "replaying" and s.primitive is not None, 3.0)
    client.stream(0.4)  # a client streaming zeros
    assert client.state.mode == "replaying"
    client.stream(0.3, linear=(0.0, 0.0, 0.03))
    assert client.state.mode == "teaching"
    assert "joystick" in client.wait_event("task_failed", 3.0, run=reply["run"])["error"]
    client.wait_for(lambda s: s.mode == "idle", 3.0)  # released joystick: watchdog, soft stop


# Far from home, so that a joint move's hand path bows off the straight line by 17-24 cm (the goal 5 cm above each)
JOINT_MARKERS = [HOME[:3] + np.array(d) for d in ([0.38, -0.10, -0.38], [0.48, -0.06, -0.40], [0.42, -0.14, -0.36])]
NEW_JOINT_MARKER = np.array([*(HOME[:3] + np.array([0.44, -0.08, -0.38])), 0.0, 0.0, 0.0, 1.0])
LIFT = np.array([0.0, 0.0, 0.06])


def build_joint_library(directory, path):
    """"touch marker" as a key-point teacher makes it: the reach joint by joint (a straight line in joint space from
    home, its hand path bowing), then a straight lift of the hand; the joint angles recorded."""
    from controller.trajectory import joint_path, nearest_configuration
    from learning.demonstrations import JOINT_COLUMNS, REQUIRED_COLUMNS, DemonstrationWriter

    limits, rate_hz = _limits(), 50.0
    directory.mkdir(parents=True)
    for i, marker in enumerate(JOINT_MARKERS):
        pose = [*map(float, marker), 0.0, 0.0, 0.0, 1.0]
        meta = {"task": "touch marker", "phrases": ["touch"], "objects": {"marker": pose}}
        above = np.concatenate([marker + ABOVE_MARKER, HOME[3:]])
        q_goal = nearest_configuration(above, np.array(HOME_RAD), limits)
        s = _min_jerk(np.linspace(0.0, 1.0, int(REACH_S * rate_hz) + 1))
        reach = np.array(HOME_RAD) + s[:, None] * (q_goal - np.array(HOME_RAD))
        end = ee_pose(reach[-1])
        lift = np.array([np.concatenate([end[:3] + f * LIFT, end[3:]]) for f in s[1:]])
        lifted = joint_path(lift, reach[-1], np.arange(len(lift)) / rate_hz, limits)
        with DemonstrationWriter(directory / f"touch_{i}.csv", meta, columns=(*REQUIRED_COLUMNS, *JOINT_COLUMNS)) \
                as writer:
            for k, q in enumerate(np.vstack([reach, lifted])):
                writer.append([k / rate_hz, *ee_pose(q), 0.0, *q])
    return learn_known_steps(directory, path)


def test_a_step_made_joint_by_joint_is_replayed_joint_by_joint(tmp_path):
    """The reach was a joint move, its hand path bowing: replayed at a new marker, the hand follows the joint line
    to the configuration there, not a straight or DMP-shaped Cartesian path, within 5 mm of the plan."""
    from controller.trajectory import distance_to_polyline, nearest_configuration
    from drivers.jaco.kinematics import forward_kinematics

    content = build_joint_library(tmp_path / "demos", tmp_path / "joint.sqlite")
    assert [s.path for s in content.tasks["touch marker"].steps] == ["joint", "cartesian"]
    limits = _limits()
    p = PlanningProcess(PlanSettings(library=str(tmp_path / "joint.sqlite")), limits)
    p.start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = ControllerService(service_config(tmp_path), create_driver("sim"), listen=[endpoint], planner=p)
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 5.0)
        reply = client.query("task", msg.TaskRequest("touch", {"marker": NEW_JOINT_MARKER}).encode(), timeout_s=60)
        assert reply["ok"], reply
        client.wait_for(lambda s: s.mode == "replaying" and s.run == reply["run"], 2.0)
        client.wait_for(lambda s: s.mode == "idle", reply["duration_s"] + 10.0)
        finished = client.wait_event("task_finished", 3.0, run=reply["run"])
        assert finished["max_path_error_m"] < 0.005
        states = [s for s in client.states if s.run == reply["run"] and s.primitive is not None]
    finally:
        client.close()
        service.close()
        p.close()
    reach = np.array([s.pose[:3] for s in states if s.primitive == states[0].primitive])
    goal = NEW_JOINT_MARKER[:3] + ABOVE_MARKER
    assert np.linalg.norm(reach[-1] - goal) < 0.01
    q_goal = nearest_configuration(np.concatenate([reach[-1], HOME[3:]]), np.array(HOME_RAD), limits)
    line = forward_kinematics(np.array(HOME_RAD) + np.linspace(0, 1, 400)[:, None] * (q_goal - np.array(HOME_RAD)))
    assert np.max(distance_to_polyline(reach, line[:, :3, 3])) < 0.01              # on the joint line's path
    assert np.max(distance_to_polyline(reach, np.array([reach[0], goal]))) > 0.1   # which bows off the straight one


# ----- the replay pipeline's pure steps ------------------------------------------------------------------------

def _limits():
    return limits_from_config(load_config(None).settings.safety, arm_info(command_timeout_s=0.1), 100.0)


def _plan_arc(seconds, scale=1.0):
    """A smooth Cartesian plan (home orientation) from the home pose along a curve, at rest at both ends, 100 Hz."""
    t = np.arange(0.0, seconds + 1e-9, 0.01)
    s = _min_jerk(t / seconds)
    theta = 0.5 * np.pi * s
    offset = scale * np.column_stack([0.12 * (1 - np.cos(theta)), -0.08 * np.sin(theta), -0.1 * s])
    poses = np.hstack([HOME[:3] + offset, np.tile(HOME[3:], (t.size, 1))])
    return t, poses


def test_retimed_ruckig_trajectory_stays_within_the_limits_and_on_the_path():
    from controller.trajectory import joint_path, retime, ruckig_trajectory
    from drivers.jaco.kinematics import forward_kinematics

    limits = _limits()
    # far too fast for the limits: 0.25 m in 0.5 s
    t, poses = _plan_arc(0.5)
    q = joint_path(poses, np.array(HOME_RAD), t, limits)
    mouth = HOME[:3] + np.array([0.25, -0.08, -0.1])  # the path passes within 0.2 m of it
    t2 = retime(t, q, poses[:, :3], limits, mouth, 0.9)
    assert np.all(np.diff(t2) >= np.diff(t) - 1e-12) and t2[-1] > 2 * t[-1]
    traj = ruckig_trajectory(t2, q, np.zeros(t.size), np.zeros(t.size, int), limits, 0.2, 0.003, 0.9)
    assert np.all(np.abs(traj.dq_rad_s) <= 0.9 * limits.speed_rad_s + 1e-9)
    assert np.allclose(traj.dq_rad_s[0], 0) and np.allclose(traj.dq_rad_s[-1], 0)
    assert np.allclose(traj.q_rad[0], q[0], atol=1e-9) and np.allclose(traj.q_rad[-1], q[-1], atol=1e-6)
    ee = forward_kinematics(traj.q_rad)[:, :3, 3]
    speed = np.linalg.norm(np.diff(ee, axis=0), axis=1) / limits.dt_s
    near = np.linalg.norm(ee[1:] - mouth, axis=1) <= limits.face_radius_m
    assert near.any() and np.all(speed[near] <= limits.face_speed_m_s * 1.05)
    assert np.all(speed <= limits.ee_speed_m_s * 1.05)
    # the planned path follows the Cartesian plan (distance to its polyline)
    from controller.trajectory import distance_to_polyline
    assert np.max(distance_to_polyline(ee, poses[:, :3])) < 0.003


def test_the_ripple_of_an_ik_path_does_not_slow_the_replay_and_the_limits_still_hold():
    """0.1 mrad of sample-to-sample ripple (as IK leaves it) is thousands of deg/s^3 of jerk at 100 Hz: measured
    sample by sample it would stretch the replay; over the keypoint interval it does not, and ruckig's
    trajectory meets the limits either way."""
    from controller.trajectory import joint_path, retime, ruckig_trajectory

    limits = _limits()
    t, poses = _plan_arc(4.0)
    q = joint_path(poses, np.array(HOME_RAD), t, limits)
    rippled = q + np.random.default_rng(0).uniform(-1e-4, 1e-4, q.shape)
    smooth = retime(t, q, poses[:, :3], limits, None, 0.9, window=20)
    by_sample = retime(t, rippled, poses[:, :3], limits, None, 0.9)
    over_keypoints = retime(t, rippled, poses[:, :3], limits, None, 0.9, window=20)
    assert by_sample[-1] > 1.3 * smooth[-1]
    assert over_keypoints[-1] < 1.05 * smooth[-1]
    traj = ruckig_trajectory(over_keypoints, rippled, np.zeros(t.size), np.zeros(t.size, int), limits, 0.2, 0.003,
                             0.9)
    accel = np.diff(traj.dq_rad_s, axis=0) / limits.dt_s
    assert np.all(np.abs(traj.dq_rad_s) <= 0.9 * limits.speed_rad_s + 1e-9)
    assert np.all(np.abs(accel) <= 0.9 * limits.accel_rad_s2 * 1.02)


def test_position_extrema_beyond_the_limits_are_caught():
    from ruckig import InputParameter, Ruckig, Trajectory

    from controller.trajectory import within_position_limits

    limits = _limits()
    inp = InputParameter(6)
    upper = limits.upper_rad[1]
    inp.current_position = [0.0, upper - 0.01, 3.0, 0.0, 0.0, 0.0]
    inp.current_velocity = [0.0, 0.15, 0.0, 0.0, 0.0, 0.0]  # heading for joint 2's limit
    inp.target_position = [0.0, upper - 0.02, 3.0, 0.0, 0.0, 0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [0.2] * 6, [1.0] * 6, [10.0] * 6
    trajectory = Trajectory(6)
    Ruckig(6).calculate(inp, trajectory)
    assert trajectory.position_extrema[1].max > upper  # ruckig itself ignores position limits
    assert not within_position_limits(trajectory, limits)


def test_an_unreachable_plan_sample_is_refused_with_its_time():
    from controller.trajectory import ReplayError, joint_path

    t, poses = _plan_arc(1.0, scale=8.0)
    with pytest.raises(ReplayError, match=r"out of the arm's reach at t = \d+\.\d\d s"):
        joint_path(poses, np.array(HOME_RAD), t, _limits())


def test_a_plan_through_a_singular_configuration_is_refused_not_jumped_through():
    from controller.trajectory import MAX_JOINT_STEP_RAD, ReplayError, joint_path

    t = np.arange(0.0, 0.5 + 1e-9, 0.01)
    s = _min_jerk(t / 0.5)
    theta = 0.5 * np.pi * s
    offset = np.column_stack([0.15 * (1 - np.cos(theta)), 0.1 * np.sin(theta), -0.1 * s])
    poses = np.hstack([HOME[:3] + offset, np.tile(HOME[3:], (t.size, 1))])
    # Seeded from the previous sample, plain IK flips joint 1 by about 2.8 rad on this path (checked by hand).
    with pytest.raises(ReplayError, match="singular arm configuration at t = 0.2"):
        joint_path(poses, np.array(HOME_RAD), t, _limits())
    assert MAX_JOINT_STEP_RAD <= 0.2


# ----- a task about an object of the simulated world, asked for by its instruction alone ------------------------

CUP_START_Q = [0.444, 2.305, 4.097, 6.764, -1.612, 2.496]   # the hand 0.25 m above the scene's cup, pointing down
ABOVE_CUP = np.array([0.0, 0.0, 0.12])


def build_cup_library(directory, path, cup_pose):
    from learning.demonstrations import DemonstrationWriter, read_demonstration_dir
    from learning.library import write_library
    from learning.settings import LearnSettings
    from learning.skills import SegmentationOutcome, learn_library, stored_from_files

    start = ee_pose(np.array(CUP_START_Q))
    retreat = start[:3] + np.array([0.0, 0.05, 0.03])
    directory.mkdir(parents=True)
    for i, shift in enumerate(([0.05, 0.0, 0.0], [-0.04, 0.04, 0.0], [0.0, -0.05, 0.0])):
        cup = np.array(cup_pose, float)
        cup[:3] += shift
        goal = cup[:3] + ABOVE_CUP
        meta = {"task": "touch cup", "phrases": ["tap the cup"], "objects": {"cup": cup.tolist()}}
        with DemonstrationWriter(directory / f"cup_{i}.csv", meta) as writer:
            n0 = n1 = 100
            for k in range(n0 + 1):
                writer.append([k / 50, *(start[:3] + _min_jerk(k / n0) * (goal - start[:3])), *start[3:], 0.0])
            for k in range(1, n1 + 1):
                writer.append([2.0 + k / 50, *(goal + _min_jerk(k / n1) * (retreat - goal)), *start[3:], 0.0])
    demos = read_demonstration_dir(directory)
    content = learn_library([stored_from_files(d) for d in demos], demos,
                            LearnSettings(chains=1, iterations=1, model=GIVEN_LABELS_MODEL),
                            segmenter=lambda series: SegmentationOutcome(
                                [(np.arange(s.shape[0]) / 10.0 >= 2.0).astype(int) for s in series], {}))
    assert {p.frame.frame for p in content.primitives.values()} == {"cup", "robot"}
    write_library(path, content)


def test_instruction_alone_replays_on_where_the_simulated_cup_now_stands(tmp_path, planner):
    driver = create_driver("sim", start_q_rad=CUP_START_Q)
    driver.connect()
    cup = driver.world.object_pose("cup")
    build_cup_library(tmp_path / "demos", tmp_path / "cup.sqlite", cup)
    moved = np.array(cup, float)
    moved[:3] += [0.03, 0.03, 0.0]  # a place no demonstration had
    driver.world.set_object_pose("cup", moved)
    cup_planner = PlanningProcess(PlanSettings(library=str(tmp_path / "cup.sqlite")), planner.limits)
    cup_planner.start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = service_config(tmp_path)
    service = ControllerService(config, driver, listen=[endpoint], planner=cup_planner)
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 5.0)
        reply = client.query("task", msg.TaskRequest("tap the cup").encode(), timeout_s=60)  # no objects given
        assert reply["ok"], reply
        client.wait_for(lambda s: s.mode == "idle" and s.run is None, reply["duration_s"] + 10.0)
        client.wait_event("task_finished", 3.0)
        finished = events(client, "task_finished")
        assert finished and finished[-1]["run"] == reply["run"] and finished[-1]["max_path_error_m"] < 0.005
        path = np.array([s.pose[:3] for s in client.states if s.run == reply["run"]])
        now = driver.world.object_pose("cup")
        assert np.min(np.linalg.norm(path - (now[:3] + ABOVE_CUP), axis=1)) < 0.01
    finally:
        client.close()
        service.close()
        cup_planner.close()


def test_the_planning_process_runs_at_idle_priority_unless_configured_otherwise(planner, library):
    # Any woken thread must preempt planning at once (state delivery on two cores); "normal" stays available.
    import os

    assert PlanSettings.from_config(load_config(None)).planner_policy == "idle"
    assert planner.call(os.sched_getscheduler, 0).result(timeout=30) == os.SCHED_IDLE
    normal = PlanningProcess(PlanSettings(library=str(library), planner_policy="normal"), planner.limits)
    normal.start()
    try:
        assert normal.call(os.sched_getscheduler, 0).result(timeout=60) == os.SCHED_OTHER
    finally:
        normal.close()
    with pytest.raises(ValueError, match="planner_policy"):
        PlanSettings(library=str(library), planner_policy="realtime")


def test_a_plan_that_takes_too_long_is_reported_once_and_its_late_result_ignored(planner, library):
    hasty = PlanningProcess(PlanSettings(library=str(library), plan_timeout_s=0.001), planner.limits)
    hasty.start()
    hasty.call(int).result(timeout=60)  # the planning process is up: the plan alone is timed
    outcomes, done = [], threading.Event()

    def on_done(trajectory, error):
        outcomes.append((trajectory, error))
        done.set()
    try:
        hasty.submit("late", "touch", {"marker": NEW_MARKER}, np.array(HOME_RAD), ee_pose(np.array(HOME_RAD)), 0.0,
                     on_done)
        assert done.wait(30.0)
        time.sleep(2.0)  # long enough for the plan itself to finish, too (about 0.05 s here)
    finally:
        hasty.close()
    assert outcomes == [(None, "planning took longer than 0.001 s")]


def spin_for_cpu_time(seconds: float) -> int:
    """A planning job stand-in: busy until its thread has had `seconds` of CPU; returns the policy it ended with."""
    import os
    import time as clock

    start = clock.clock_gettime(clock.CLOCK_THREAD_CPUTIME_ID)
    while clock.clock_gettime(clock.CLOCK_THREAD_CPUTIME_ID) - start < seconds:
        pass
    return os.sched_getscheduler(0)


def test_a_starved_idle_planner_goes_on_at_normal_priority_for_that_job_only(planner):
    # Normal-priority work on every core (a learn run, say) leaves a SCHED_IDLE thread almost nothing: the guard
    # must lift the job to normal priority (else it would end still idle, after minutes), then drop it back.
    import os

    with busy_cores():
        assert planner.call(spin_for_cpu_time, 0.3).result(timeout=300) == os.SCHED_OTHER
    time.sleep(1.0)   # the guard sees the planning thread waiting for work
    assert planner.call(os.sched_getscheduler, 0).result(timeout=30) == os.SCHED_IDLE


def test_a_planner_closed_while_every_core_is_busy_still_ends(planner, library):
    # Its exit is CPU work (the interpreter's finalization) done by the planning thread once the guard is frozen:
    # at SCHED_IDLE beside busy cores it never ended, and a service's exit waits for it (`wmra serve` hung on
    # SIGTERM while a learn run kept both cores busy).
    import os

    closing = PlanningProcess(PlanSettings(library=str(library)), planner.limits)
    closing.start()
    pid = closing.call(os.getpid).result(timeout=60)
    deadline = time.monotonic() + 30.0   # a start-up starved by other work is lifted until the guard sees it wait
    while closing.call(os.sched_getscheduler, 0).result(timeout=30) != os.SCHED_IDLE:
        assert time.monotonic() < deadline, "the planning process never went to SCHED_IDLE"
        time.sleep(0.5)
    with busy_cores():
        closing.close()
        assert not still_running_after([pid], 30.0), "the planning process did not end while the cores were busy"
