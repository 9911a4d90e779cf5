"""`SimDriver`: the JACO in pybullet (DIRECT, headless), with the firmware's command semantics, a world to work
in and a hand that grasps.

Clocks (`clock=`):
- "realtime" (the service): simulated time follows the wall clock. There is no simulation thread: whenever the
  state is read, a command is sent or the world is queried, physics first catches up with the wall clock, one
  control period at a time. If the process stalled for more than MAX_CATCH_UP_S the rest is skipped (the arm
  has long been stopped by the command timeout) and `lagged_s` counts it. `catch_up_wall_s`, where set, also
  bounds the wall time one catch-up may take (the simulator's process sets it: see there). `stamp_s` is unix
  time.
- "batch" (tests, the demo pipeline): time stands still until `advance(dt_s)` steps it, as fast as the machine
  allows; `stamp_s` is simulated seconds since connect.
Every pybullet call runs under one lock, so the driver and `driver.world` may be used from several threads.

Each control period (10 ms) the firmware model (`drivers.sim.firmware`) turns the latest command into a joint
reference; position-controlled motors with the JACO's efforts track it over `physics_step_s` steps; then the
grasp (`drivers.sim.grasp`) attaches or releases. The reported state is what pybullet measures, not the
reference. Fingers report joint angle / closed angle (0 open .. 1 closed); around the 7 cm bottle they stop near
0.3. `inject_fault` lets tests of the controller exercise a fault; `reconnect` clears it without moving.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from drivers.base import ArmDriver, ArmInfo, ArmState, ControlMode, StopKind, stop_kind
from drivers.jaco.limits import HOME_RAD, arm_info
from drivers.jaco.urdf import ARM_JOINT_NAMES, ARM_LINK_NAMES, EE_LINK_NAME, FINGER_JOINT_NAMES, write_urdf
from drivers.sim.firmware import Firmware, FirmwareTiming
from drivers.sim.grasp import GRASP_MIN_TARGET, Grasp
from drivers.sim.quiet import import_pybullet, quiet_fds
from drivers.sim.world import World, scene_layout

pybullet, bullet_client = import_pybullet()

CLOCKS = ("realtime", "batch")
MAX_CATCH_UP_S = 0.5
GRAVITY_M_S2 = 9.81
SOLVER_ITERATIONS = 50
# Motor servo gains of pybullet's POSITION_CONTROL (dimensionless, per solver step); tight tracking of the
# firmware reference, as the JACO's own joint controllers give (at 1.0 the wrist stopped following a stream).
POSITION_GAIN = 0.3
VELOCITY_GAIN = 1.0
FINGER_POSITION_GAIN = 0.1
# A joint this far behind its reference is blocked (the arm pushes against the table, an object or a person):
# the arm stops at once and reports a fault, as a real arm's protective stop would, instead of piling up
# reference and lunging when freed. Normal tracking lags by under 5 mrad.
FOLLOWING_ERROR_FAULT_RAD = 0.1
CAPABILITIES = frozenset({"joint_velocity", "joint_position", "fingers", "camera", "world"})


def disconnected_state(last: ArmState, seq: int) -> ArmState:
    """The state of an arm that is not connected: where it was last measured, at rest, saying so."""
    return ArmState(stamp_s=last.stamp_s, seq=seq, q_rad=last.q_rad, dq_rad_s=np.zeros_like(last.dq_rad_s),
                    ee_pose=last.ee_pose, fingers=last.fingers, mode=ControlMode.DISCONNECTED,
                    faults=("disconnected",))


class SimDriver(ArmDriver):
    """The simulated JACO2 6-DOF. Options are the keys of the `[sim]` configuration section."""

    name = "sim"

    def __init__(self, clock: str = "realtime", scene: str = "drinking", base_pose: list[float] | None = None,
                 command_timeout_s: float = 0.1, control_period_s: float = 0.01, physics_step_s: float = 0.0025,
                 finger_close_time_s: float = 1.0, start_q_rad: list[float] | None = None) -> None:
        if clock not in CLOCKS:
            raise ValueError(f"sim clock must be one of {CLOCKS}, got {clock!r}")
        self.clock = clock
        self.layout = scene_layout(scene, base_pose)
        self.scene = scene
        self.timing = FirmwareTiming(control_period_s, command_timeout_s, finger_close_time_s)
        substeps = control_period_s / physics_step_s if physics_step_s > 0 else 0.0
        if not (physics_step_s > 0 and abs(substeps - round(substeps)) < 1e-6 and round(substeps) >= 1):
            raise ValueError(f"sim physics_step_s ({physics_step_s}) must divide control_period_s "
                             f"({control_period_s}) a whole number of times")
        self.physics_step_s = float(physics_step_s)
        self._substeps = int(round(substeps))
        start = np.array(HOME_RAD if start_q_rad is None or len(start_q_rad) == 0 else start_q_rad, dtype=float)
        self._info = arm_info(CAPABILITIES, serial="sim", command_timeout_s=self.timing.command_timeout_s)
        if start.shape != (self._info.dof,) or not np.all(np.isfinite(start)):
            raise ValueError(f"sim start_q_rad must be {self._info.dof} finite angles, got {start_q_rad!r}")
        lim = self._info.limits
        if np.any(start < lim.lower_rad) or np.any(start > lim.upper_rad):
            raise ValueError(f"sim start_q_rad {start.tolist()} is outside the joint position limits")
        self._start_q = start

        self._lock = threading.RLock()
        self._client = None
        self._world: World | None = None
        self._grasp: Grasp | None = None
        self._firmware: Firmware | None = None
        self._ticks = 0
        self._seq = 0
        self._faults: tuple[str, ...] = ()
        self._anchor_monotonic = 0.0
        self._epoch_at_anchor = 0.0
        self._batch_target_s = 0.0
        self.lagged_s = 0.0
        # The real-time clock: at most this long (wall time, s) stepping in one catch-up, at least one control
        # period; what is still due then is skipped as a stall's is. None: only MAX_CATCH_UP_S bounds it.
        self.catch_up_wall_s: float | None = None
        self._last_state = self.initial_state()
        # Where a reconnect finds the arm and the room: set by disconnect (joint angles, fingers, object poses,
        # mouth); None: the scene's start. SimProcessDriver carries it from one simulator process to the next.
        self.resume_snapshot: dict | None = None

    # -- connection --------------------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._client is not None

    def connect(self) -> None:
        with self._lock:
            if self._client is not None:
                return
            with quiet_fds():
                client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
            try:
                self._build(client)
            except Exception:
                with quiet_fds():
                    client.disconnect()
                raise
            self._client = client
            self._ticks = 0
            self._batch_target_s = 0.0
            self._anchor_monotonic = time.monotonic()
            self._epoch_at_anchor = time.time()
            self._faults = ()

    def _build(self, p) -> None:
        p.setGravity(0, 0, -GRAVITY_M_S2)
        p.setPhysicsEngineParameter(fixedTimeStep=self.physics_step_s, numSolverIterations=SOLVER_ITERATIONS,
                                    numSubSteps=0)
        base = self.layout.base_pose_world
        with tempfile.TemporaryDirectory(prefix="wmra-sim-") as tmp, quiet_fds():
            urdf = write_urdf(Path(tmp) / "jaco.urdf")
            arm = p.loadURDF(str(urdf), basePosition=base[:3], baseOrientation=base[3:], useFixedBase=True,
                             flags=p.URDF_USE_INERTIA_FROM_FILE)
        joints = {p.getJointInfo(arm, j)[1].decode(): j for j in range(p.getNumJoints(arm))}
        links = {p.getJointInfo(arm, j)[12].decode(): j for j in range(p.getNumJoints(arm))}
        self._arm = arm
        self._arm_joints = [joints[n] for n in ARM_JOINT_NAMES]
        self._finger_joints = [joints[n] for n in FINGER_JOINT_NAMES]
        self._ee_link = links[EE_LINK_NAME]
        self._hand_link = links[ARM_LINK_NAMES[-1]]
        info = [p.getJointInfo(arm, j) for j in self._arm_joints]
        self._arm_effort = np.array([i[10] for i in info])
        finger_info = [p.getJointInfo(arm, j) for j in self._finger_joints]
        self._finger_closed_rad = np.array([i[9] for i in finger_info])
        self._finger_effort = np.array([i[10] for i in finger_info])
        self._finger_speed = np.array([i[11] for i in finger_info])
        # A reconnect finds the arm (and the room) as the last connection left them, as a real arm's would be.
        resume = self.resume_snapshot
        q_start = self._start_q if resume is None else resume["q"]
        fingers_start = np.zeros(len(self._finger_joints)) if resume is None else resume["fingers"]
        for j, q in zip(self._arm_joints, q_start):
            p.resetJointState(arm, j, float(q), 0.0)
        for j, f, closed in zip(self._finger_joints, fingers_start, self._finger_closed_rad):
            p.resetJointState(arm, j, float(f * closed), 0.0)
            p.changeDynamics(arm, j, lateralFriction=1.0)
        self._p = p
        world = World(p, self.layout, self._lock, sync=self._catch_up)
        if resume is not None:
            for name, pose in resume["objects"].items():
                world.set_object_pose(name, pose, "world")
            world.set_mouth_position(resume["mouth"], "world")
        grasp = Grasp(p, arm, self._hand_link, tuple(self._finger_joints), self._ee_link,
                      {n: world.body_id(n) for n in world.object_names()})
        world.before_teleport = grasp.release_object
        self._world, self._grasp = world, grasp
        self._firmware = Firmware(self._info.limits, len(self._finger_joints), self.timing, q_start,
                                  fingers_start)
        self._dq_measured = np.zeros(self._info.dof)
        self._apply_motors()

    def disconnect(self) -> None:
        with self._lock:
            if self._client is None:
                return
            try:
                self._last_state = self._measure(ControlMode.DISCONNECTED, ("disconnected",))
                w = self._world
                self.resume_snapshot = {"q": self._last_state.q_rad.copy(),
                                        "fingers": self._last_state.fingers.copy(),
                                        "objects": {n: w.object_pose(n, "world") for n in w.object_names()},
                                        "mouth": w.mouth_position("world")}
                with quiet_fds():
                    self._client.disconnect()
            except Exception:  # never raises: the client is gone either way
                pass
            self._client = None
            self._world = None
            self._grasp = None

    def reconnect(self) -> None:
        """Clear injected faults and hold where the arm is (never moves). Connects if not connected."""
        with self._lock:
            if self._client is None:
                self.connect()
                return
            self._catch_up()
            self._faults = ()
            q, _, fingers = self._measure_raw()
            self._firmware.hold(q, fingers)
            self._apply_motors()

    def __del__(self) -> None:
        try:
            self.disconnect()
        except Exception:
            pass

    # -- what callers use --------------------------------------------------------------------------------------
    @property
    def info(self) -> ArmInfo:
        return self._info

    @property
    def world(self) -> World:
        """The table, the bottle, the cup and the mouth (see `drivers.sim.world`). Only while connected."""
        if self._world is None:
            raise RuntimeError("the sim driver is not connected: call connect() before using its world")
        return self._world

    def object_poses(self) -> dict[str, np.ndarray]:
        """`drivers.base.PerceivesObjects`: the world's objects and the mouth, base frame."""
        world = self.world
        poses = {name: np.asarray(world.object_pose(name), float) for name in world.object_names()}
        poses["mouth"] = np.array([*np.asarray(world.mouth_position(), float)[:3], 0.0, 0.0, 0.0, 1.0])
        return poses

    @property
    def physics(self):
        """The pybullet client of this connection, for tests and diagnostics that query the simulation directly."""
        if self._client is None:
            raise RuntimeError("the sim driver is not connected: call connect() before using its physics")
        return self._client

    @property
    def reference_q_rad(self) -> np.ndarray:
        """The firmware's joint reference now (what the motors track), a copy; the start pose before a connect."""
        with self._lock:
            self._catch_up()
            return (self._start_q if self._firmware is None else self._firmware.q_ref).copy()

    @property
    def sim_time_s(self) -> float:
        return self._ticks * self.timing.control_period_s

    @property
    def watchdog_stops(self) -> int:
        """How many velocity commands the command timeout has stopped since connect."""
        return 0 if self._firmware is None else self._firmware.watchdog_stops

    @property
    def held_object(self) -> str | None:
        """The name of the object the hand holds, or None."""
        with self._lock:
            self._catch_up()
            return None if self._grasp is None else self._grasp.held

    def read_state(self) -> ArmState:
        with self._lock:
            if self._client is None:
                return self._stale_state()
            self._catch_up()
            mode = ControlMode.FAULT if self._faults else self._firmware.mode
            self._last_state = self._measure(mode, self._faults)
            return self._last_state

    def _command_lock(self):
        return self._lock

    def _send_joint_velocity(self, dq_rad_s: np.ndarray, sent_s_ago: float) -> None:
        self._catch_up()
        self._firmware.command_velocity(dq_rad_s, self.sim_time_s - sent_s_ago)

    def _send_joint_position(self, q_rad: np.ndarray) -> None:
        self._catch_up()
        self._firmware.command_position(q_rad)

    def _send_fingers(self, position: np.ndarray) -> None:
        self._catch_up()
        self._firmware.command_fingers(position)

    def stop(self, kind: StopKind = StopKind.SOFT) -> None:
        kind = stop_kind(kind)
        with self._lock:
            if self._client is None:
                return
            try:
                self._catch_up()
                q, _, _ = self._measure_raw()
                self._firmware.stop(kind, q)
                self._apply_motors()
            except Exception:  # stop never raises
                pass

    def advance(self, dt_s: float) -> None:
        """Batch clock only: simulate `dt_s` more seconds (in whole control periods; the remainder carries over)."""
        if self.clock != "batch":
            raise RuntimeError("advance() steps the batch clock; this sim driver runs clock='realtime'")
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"advance: dt_s must be a non-negative number of seconds, got {dt_s!r}")
        with self._lock:
            if self._client is None:
                raise RuntimeError("the sim driver is not connected: call connect() before advance()")
            self._batch_target_s += dt_s
            n = int(math.floor(self._batch_target_s / self.timing.control_period_s + 1e-9)) - self._ticks
            for _ in range(max(n, 0)):
                self.tick()

    def inject_fault(self, fault: str) -> None:
        """Simulate an arm fault (for tests of fault handling): the arm stops at once and ignores motion
        commands, the state shows mode FAULT and `fault`, until `reconnect()`."""
        with self._lock:
            if self._client is None:
                return
            self._catch_up()
            q, _, _ = self._measure_raw()
            self._firmware.stop(StopKind.EMERGENCY, q)
            self._apply_motors()
            self._faults = (*self._faults, str(fault))

    # -- internals ---------------------------------------------------------------------------------------------
    def _accepts_motion(self) -> bool:
        """Motion commands reach the firmware only while connected and not faulted (else they are dropped and
        the state says why)."""
        return self._client is not None and not self._faults

    def _catch_up(self) -> None:
        if self._client is None or self.clock != "realtime":
            return
        period = self.timing.control_period_s
        budget_ticks = int(MAX_CATCH_UP_S / period)
        wall_s = self.catch_up_wall_s
        started = time.monotonic()
        # Stepping takes time too, so look at the clock again until within one period of it (or out of budget);
        # with a wall-time bound, after every period stepped.
        while True:
            now = time.monotonic()
            behind_s = (now - self._anchor_monotonic) - self.sim_time_s
            n = int(behind_s / period)
            if n <= 0:
                return
            if wall_s is not None and now - started >= wall_s:
                budget_ticks = 0
            if n > budget_ticks:
                skipped = (n - budget_ticks) * period
                self._anchor_monotonic += skipped
                self.lagged_s += skipped
                n = budget_ticks
            if n == 0:
                return
            if wall_s is not None:
                n = 1
            for _ in range(n):
                self.tick()
            budget_ticks -= n

    def tick(self) -> None:
        """Simulate one control period now: firmware, motors, physics steps, grasp. `advance` and the real-time
        catch-up call it; a test may wrap it on an instance to make a period slow."""
        with self._lock:
            if self._client is None:
                raise RuntimeError("the sim driver is not connected: call connect() before tick()")
            fw = self._firmware
            fw.tick(self.sim_time_s)
            self._apply_motors()
            q_before = self._joint_positions()
            for _ in range(self._substeps):
                self._p.stepSimulation()
            self._ticks += 1
            q_after = self._joint_positions()
            # pybullet's reported joint velocity leaves out the motors' position correction (it read 40% of the true
            # speed here), so the state's velocity is the motion over the last control period.
            self._dq_measured = (q_after - q_before) / self.timing.control_period_s
            behind = np.abs(fw.q_ref - q_after)
            if not self._faults and np.max(behind) > FOLLOWING_ERROR_FAULT_RAD:
                j = int(np.argmax(behind))
                fw.stop(StopKind.EMERGENCY, q_after)
                self._apply_motors()
                self._faults = (f"following_error: joint {j + 1} was {behind[j]:.3f} rad behind its reference "
                                f"(blocked?); stopped",)
            closing = bool(np.min(fw.finger_target) >= GRASP_MIN_TARGET and np.all(fw.finger_target >= fw.finger_ref))
            self._grasp.update(closing, self.timing.control_period_s)

    def _apply_motors(self) -> None:
        p, fw = self._p, self._firmware
        p.setJointMotorControlArray(self._arm, self._arm_joints, p.POSITION_CONTROL,
                                    targetPositions=fw.q_ref.tolist(), targetVelocities=fw.dq_ref.tolist(),
                                    forces=self._arm_effort.tolist(),
                                    positionGains=[POSITION_GAIN] * len(self._arm_joints),
                                    velocityGains=[VELOCITY_GAIN] * len(self._arm_joints))
        for j, target, closed, effort, speed in zip(self._finger_joints, fw.finger_ref, self._finger_closed_rad,
                                                    self._finger_effort, self._finger_speed):
            p.setJointMotorControl2(self._arm, j, p.POSITION_CONTROL, targetPosition=float(target * closed),
                                    force=float(effort), maxVelocity=float(speed),
                                    positionGain=FINGER_POSITION_GAIN)

    def _joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self._p.getJointStates(self._arm, self._arm_joints)])

    def _measure_raw(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        fingers = self._p.getJointStates(self._arm, self._finger_joints)
        f = np.clip(np.array([s[0] for s in fingers]) / self._finger_closed_rad, 0.0, 1.0)
        return self._joint_positions(), self._dq_measured.copy(), f

    def _measure(self, mode: ControlMode, faults: tuple[str, ...]) -> ArmState:
        q, dq, fingers = self._measure_raw()
        # the joint motors' torques of the last physics step (N m): what the arm's joint torque sensors report
        tau = np.array([s[3] for s in self._p.getJointStates(self._arm, self._arm_joints)])
        link = self._p.getLinkState(self._arm, self._ee_link, computeForwardKinematics=True)
        ee_world = np.array([*link[4], *link[5]])
        ee = self._world.from_world(ee_world, "base")
        if ee[6] < 0:  # one sign for the quaternion, so consecutive states do not flip
            ee[3:] = -ee[3:]
        self._seq += 1
        return ArmState(stamp_s=self._stamp(), seq=self._seq, q_rad=q, dq_rad_s=dq, ee_pose=ee, fingers=fingers,
                        mode=mode, faults=faults, tau_nm=tau)

    def _stamp(self) -> float:
        if self.clock == "realtime":
            return self._epoch_at_anchor + self.sim_time_s + self.lagged_s
        return self.sim_time_s

    def initial_state(self) -> ArmState:
        """What `read_state` says before the first connect: disconnected, at the start pose."""
        from drivers.jaco.kinematics import ee_pose
        return ArmState(stamp_s=0.0, seq=0, q_rad=self._start_q.copy(), dq_rad_s=np.zeros(self._info.dof),
                        ee_pose=np.asarray(ee_pose(self._start_q), dtype=float),
                        fingers=np.zeros(self._info.n_fingers), mode=ControlMode.DISCONNECTED,
                        faults=("disconnected",))

    def _stale_state(self) -> ArmState:
        self._seq += 1
        return disconnected_state(self._last_state, self._seq)
