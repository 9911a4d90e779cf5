"""Task replay planning (seed paper, "Task replay"): find the task by its instruction, chain its steps (each rolls
out its primitive's DMP from where the previous step ended, the first from the arm's start), set every step's
goal from the step's own frame and the new object poses (a step in the robot frame keeps its demonstrated goal;
a step whose hand hardly moves holds it where the step before left it; a step that ends mid-move has its goal
placed along that move, between the goals of the steps around it) with
the step's duration and a finger goal (the demonstrated one, except that while the hand holds what a step closed
it on the goal never falls, until a step opens the fingers: `finger_commands`), and sample the plan at 100 Hz in
the demonstration columns plus the primitive id.

Learning never imports the arm's drivers: reachability is asked of an `ArmModel` the caller passes in.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Protocol, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from learning.frames import ROBOT_FRAME, goal_along, goal_in_base
from learning.library import LibraryContent, Task, find_task
from learning.textfiles import write_atomic

PLAN_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "fingers", "primitive")
PLAN_RATE_HZ = 100.0
# After tau the DMP is a plain spring-damper; integration continues until the pose is this close to the goal
# (or for at most `SETTLE_MAX_TAU` tau in all), so that each primitive hands the next one a settled state.
SETTLE_POSITION_M = 0.0005
SETTLE_ANGLE_RAD = 0.02
SETTLE_FINGERS = 0.005
SETTLE_MAX_TAU = 3.0


class ArmModel(Protocol):
    """What planning needs of an arm: whether it can reach a pose `[x, y, z, qx, qy, qz, qw]` (base frame).
    The controller supplies one built on the project's IK (drivers.jaco.kinematics)."""

    def reachable(self, pose: np.ndarray) -> bool: ...


class PlanningError(ValueError):
    """A plan that cannot be made (unknown task, missing object, unreachable goal); nothing is written."""


@dataclass(frozen=True)
class PlannedStep:
    step: int                  # index into the task's steps
    primitive: int
    frame: str
    start: np.ndarray          # x y z qx qy qz qw fingers
    goal: np.ndarray           # x y z qx qy qz qw fingers
    t_start: float
    t_end: float
    goal_error_m: float        # distance from the step's last sample to its goal
    goal_error_rad: float
    # "cartesian": the arm follows the step's poses; "joint": it moves joint by joint to the arm's configuration
    # at the goal, as far along as the poses have come (learning.joint_lines; the controller turns it into joints)
    path: str = "cartesian"

    def to_json_dict(self) -> dict:
        return {"step": self.step, "primitive": self.primitive, "frame": self.frame,
                "start": [float(v) for v in self.start],
                "goal": [float(v) for v in self.goal], "t_start": self.t_start, "t_end": self.t_end,
                "goal_error_m": self.goal_error_m, "goal_error_rad": self.goal_error_rad, "path": self.path}


@dataclass(frozen=True)
class Plan:
    task: str
    t: np.ndarray              # (N,) s from 0 at `rate_hz`
    pose: np.ndarray           # (N, 7)
    fingers: np.ndarray        # (N,)
    primitive: np.ndarray      # (N,) int, the primitive each sample belongs to
    steps: tuple[PlannedStep, ...]
    step: np.ndarray           # (N,) int, the task step each sample belongs to (index into `steps`)
    rate_hz: float = PLAN_RATE_HZ

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def to_json_dict(self) -> dict:
        return {"task": self.task, "primitives": [s.primitive for s in self.steps],
                "frames": [s.frame for s in self.steps],
                "goals": [s.to_json_dict() for s in self.steps], "duration_s": self.duration_s,
                "rate_hz": self.rate_hz, "n_samples": int(self.t.shape[0])}


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    return float((Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude())


def roll_out(dmp, start: np.ndarray, goal: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """Integrate a primitive's DMP step by step from `start` to `goal` over `tau`, then let it settle: returns
    (M, 8) samples at dt, the first being `start`. The fingers stay between their start and goal values: a
    gripper moves one way within a step, and a DMP replaying a shape (Pastor's forcing term is not scaled by
    g - y0) would otherwise loosen a closed hand mid-step when a primitive learned from closing moves is replayed
    from closed to closed, dropping what it holds."""
    dmp.reset(start=start, goal=goal, tau=tau)
    out = [np.asarray(start, dtype=float)]
    n_tau = int(round(tau / dt))
    n_max = int(math.ceil(SETTLE_MAX_TAU * tau / dt))
    for k in range(1, n_max + 1):
        y, _ = dmp.step(dt)
        y = np.asarray(y, dtype=float)
        out.append(y)
        if k >= n_tau and (np.linalg.norm(y[:3] - goal[:3]) <= SETTLE_POSITION_M
                           and _angle_between(y[3:7], goal[3:7]) <= SETTLE_ANGLE_RAD
                           and np.all(np.abs(y[7:] - goal[7:]) <= SETTLE_FINGERS)):
            break
    Y = np.array(out)
    Y[:, 3:7] /= np.linalg.norm(Y[:, 3:7], axis=1, keepdims=True)
    lo, hi = np.minimum(start[7:], goal[7:]), np.maximum(start[7:], goal[7:])
    Y[:, 7:] = np.clip(Y[:, 7:], lo, hi)
    return Y


# The finger goals a library stores are where the demonstrations' fingers were, which on an object is where they
# stopped on it (the simulated hand's 0.27 round the bottle; a step later 0.28, then 0.27). A position-controlled
# gripper commanded to where it stopped pushes with no force, and one commanded from 0.28 back to 0.27 is opening:
# either lets go. So a step whose fingers close by at least FINGER_DEADBAND starts a hold; it closes them to its goal
# as demonstrated (touching the object only as the step ends, where the hand has arrived), the hand then stays for
# GRIP_PRESS_S while the fingers go GRIP_SQUEEZE further, so that they press before anything moves (a little:
# pressed harder, the simulated fingers drive on into the object; docs/learning.md), and the steps after it command
# that much past the highest goal since. A step whose fingers open by as much ends the hold and opens them to its
# goal.
FINGER_DEADBAND = 0.05
GRIP_SQUEEZE = 0.03
GRIP_PRESS_S = 0.3


def grip_starts(demonstrated_start: float, demonstrated_goals: Sequence[float]) -> list[bool]:
    """Per step whether it closes the fingers on something (by at least FINGER_DEADBAND): a hold starts there."""
    before = [float(demonstrated_start)] + [float(g) for g in demonstrated_goals[:-1]]
    return [float(g) - b >= FINGER_DEADBAND for b, g in zip(before, demonstrated_goals)]


def finger_commands(demonstrated_start: float, demonstrated_goals: Sequence[float], command: float) -> list[float]:
    """Per step the fingers' goal (0 open .. 1 closed) from the demonstrated finger goals, starting from the
    demonstrated start and the current `command` (see FINGER_DEADBAND)."""
    out = []
    before = float(demonstrated_start)
    holding = False
    for goal, closes in zip(demonstrated_goals, grip_starts(demonstrated_start, demonstrated_goals)):
        goal = float(goal)
        if closes:
            command, holding = goal, True
        elif before - goal >= FINGER_DEADBAND:
            command, holding = goal, False
        elif holding:
            command = max(command, min(1.0, goal + GRIP_SQUEEZE))
        else:
            command = goal
        out.append(command)
        before = goal
    return out


def needed_objects(content: LibraryContent, task: Task) -> list[str]:
    """The objects whose poses a plan of `task` needs: those its steps' frames are."""
    return sorted({s.frame.frame for s in task.steps} - {ROBOT_FRAME})


def _check_start(start: np.ndarray) -> np.ndarray:
    start = np.asarray(start, dtype=float)
    if start.shape not in ((7,), (8,)) or not np.all(np.isfinite(start)):
        raise PlanningError("start must be 7 finite numbers x,y,z,qx,qy,qz,qw (optionally fingers)")
    norm = float(np.linalg.norm(start[3:7]))
    if abs(norm - 1.0) > 0.01:
        raise PlanningError(f"start quaternion has norm {norm:.4f}, not 1")
    start = start.copy()
    start[3:7] /= norm
    return start


def plan_task(content: LibraryContent, instruction: str, objects: Mapping[str, np.ndarray],
              start: Sequence[float] | None = None, arm: ArmModel | None = None, rate_hz: float = PLAN_RATE_HZ,
              path_check_interval_s: float = 0.1, dmps: Mapping[int, object] | None = None) -> Plan:
    """The Cartesian plan of a task for new object poses (see the module docstring).

    start: x y z qx qy qz qw [fingers]; default the task's demonstrated start (its mean).
    arm: checked at every step's goal (all before any roll-out) and every `path_check_interval_s` along the
    plan, except along a joint step (its hand takes the arm's joint line between its ends); an unreachable pose
    is a PlanningError naming the primitive, step and time. dmps: already loaded DMPs
    by primitive id (else loaded; a DMP is reset before each step, so steps of one primitive share it).
    """
    from learning.skills import load_dmp

    try:
        task = find_task(content, instruction)
    except ValueError as e:
        raise PlanningError(str(e)) from None
    missing = [o for o in needed_objects(content, task) if o not in objects]
    if missing:
        given = ", ".join(sorted(objects)) or "none"
        raise PlanningError(f"task '{task.name}' needs the pose of object(s) {', '.join(missing)}, which the "
                            f"request lacks (given: {given})")
    if not task.steps:
        raise PlanningError(f"task '{task.name}' has no steps")
    dt = 1.0 / rate_hz
    state = np.asarray(task.start, dtype=float).copy()
    if start is not None:
        s = _check_start(np.asarray(start, dtype=float))
        state[: s.shape[0]] = s
    if arm is not None and not arm.reachable(state[:7]):
        raise PlanningError(f"the start pose {np.round(state[:7], 4).tolist()} is out of the arm's reach")

    loaded = dict(dmps or {})
    poses = [goal_in_base(step.frame, objects) for step in task.steps]
    for k, step in enumerate(task.steps):   # in order: a held or along goal needs the goals before it
        along = step.frame.along
        if step.frame.holds:
            poses[k] = state[:7].copy() if k == 0 else poses[k - 1]
        elif along is not None:   # the step it moves to is placed by its frame
            start = state[:7] if along.from_step < 0 else poses[along.from_step]
            poses[k] = goal_along(along, start, poses[along.to_step])
    goals = []
    demonstrated = [step.fingers_goal for step in task.steps]
    fingers = finger_commands(task.start[7], demonstrated, state[7])
    presses = grip_starts(task.start[7], demonstrated)
    for k, step in enumerate(task.steps):
        goal = np.concatenate([poses[k], [fingers[k]]])
        if arm is not None and not arm.reachable(goal[:7]):
            raise PlanningError(f"the goal of primitive {step.primitive} (step {k} of {len(task.steps)}, frame "
                                f"{step.frame.frame}) at {np.round(goal[:3], 4).tolist()} m is out of the arm's "
                                f"reach")
        goals.append(goal)
    chunks, labels, step_labels, steps = [], [], [], []
    t0 = 0.0
    for k, (step, goal) in enumerate(zip(task.steps, goals)):
        if step.primitive not in loaded:
            loaded[step.primitive] = load_dmp(content.primitives[step.primitive])
        Y = roll_out(loaded[step.primitive], state, goal, float(step.duration_s), dt)
        if step.frame.holds:   # the hand stays exactly still (a DMP between equal poses still traces its shape)
            Y[:, :7] = state[:7]
        if presses[k] and k + 1 < len(goals) and goals[k + 1][7] > Y[-1, 7]:   # press before the next step moves
            n = max(1, int(round(GRIP_PRESS_S / dt)))
            press = np.tile(Y[-1], (n, 1))
            press[:, 7] = np.linspace(Y[-1, 7], goals[k + 1][7], n + 1)[1:]
            Y = np.vstack([Y, press])
        first = 0 if not chunks else 1   # the previous step's last sample is this one's start
        chunks.append(Y[first:])
        labels.append(np.full(Y.shape[0] - first, step.primitive, dtype=int))
        step_labels.append(np.full(Y.shape[0] - first, k, dtype=int))
        t1 = t0 + (Y.shape[0] - 1) * dt
        steps.append(PlannedStep(k, step.primitive, step.frame.frame, state.copy(), goal, t0, t1,
                                 float(np.linalg.norm(Y[-1, :3] - goal[:3])), _angle_between(Y[-1, 3:7], goal[3:7]),
                                 step.path))
        state = Y[-1].copy()
        t0 = t1
    Y = np.concatenate(chunks)
    prim_col = np.concatenate(labels)
    step_col = np.concatenate(step_labels)
    t = np.arange(Y.shape[0]) * dt
    if arm is not None and path_check_interval_s > 0:
        stride = max(1, int(round(path_check_interval_s * rate_hz)))
        # a joint step's hand takes the arm's joint line between its two reachable ends, not these poses
        joint = np.array([s.path == "joint" for s in steps])[step_col]
        for i in range(0, Y.shape[0], stride):
            if not joint[i] and not arm.reachable(Y[i, :7]):
                raise PlanningError(f"the plan leaves the arm's reach at t = {t[i]:.2f} s (primitive "
                                    f"{prim_col[i]}, step {step_col[i]}, position {np.round(Y[i, :3], 4).tolist()} m)")
    return Plan(task.name, t, Y[:, :7], np.clip(Y[:, 7], 0.0, 1.0), prim_col, tuple(steps), step_col, rate_hz)


def write_plan_csv(plan: Plan, path: str | os.PathLike) -> Path:
    """Write the plan (columns `PLAN_COLUMNS`) atomically: the file appears complete or not at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(PLAN_COLUMNS)]
    for i in range(plan.t.shape[0]):
        lines.append(",".join([f"{plan.t[i]:.4f}", *(repr(float(v)) for v in plan.pose[i]),
                               repr(float(plan.fingers[i])), str(int(plan.primitive[i]))]))
    write_atomic(path, "\n".join(lines) + "\n")
    return path
