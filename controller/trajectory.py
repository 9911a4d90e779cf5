"""Joint trajectories for replay: a Cartesian plan from the learning planner, turned into a joint trajectory the
control loop can stream. Pure numerics; the planning process (`controller.planning`) runs them off the loop.

Steps of `plan_trajectory`:
1. `learning.planner.plan_task`: the task's primitives chained for the current object poses, starting at the
   arm's current pose, sampled at 100 Hz (t x y z qx qy qz qw fingers primitive).
2. `plan_joint_path`: IK of every sample with `drivers.jaco.kinematics.solve_ik`, each seeded from the previous
   solution (the first from the arm's configuration), so the arm follows one continuous branch; a sample the
   IK cannot reach fails the plan with its time. A step the teacher made joint by joint (`path` "joint") is a
   straight line in joint space to the configuration at its goal instead, at its DMP's pace.
3. `retime`: the path is slowed down where it would exceed the joint speeds of the safety profile or the
   end-effector speed limit (slower near the face), then where its joint accelerations or jerks, over the
   keypoint interval, would exceed theirs, each scaled by `limit_fraction` to leave the safety filter headroom for
   position feedback; the path itself is unchanged.
4. `ruckig_trajectory`: ruckig state-to-state segments between keypoints of the retimed joint path (position and
   velocity at each keypoint, a minimum duration equal to the plan's), within the joint speed, acceleration and
   jerk limits. Never ruckig waypoints (in the community build they call a cloud service). ruckig ignores
   position limits, so every segment's `position_extrema` is checked against the safety limits here. A segment
   whose Cartesian path strays from the plan by more than `path_tolerance_m` is split at its middle keypoint.
5. The result is sampled at 100 Hz as a `JointTrajectory`, which the loop's replay motion streams through the
   safety filter like every other command, with position feedback on the planned joint positions.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

from controller.safety import SafetyLimits, ee_speed_allowed

if TYPE_CHECKING:
    from learning.planner import Plan

log = logging.getLogger("wmra.trajectory")


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angle differences into (-pi, pi] (the continuous joints turn without end)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


class ReplayError(ValueError):
    """A task that cannot be replayed; the message says why (and where in the plan)."""


@dataclass(frozen=True)
class JointTrajectory:
    """A replay ready to stream: one row per control period (q, dq in rad and rad/s, fingers 0..1, the plan's
    primitive id, and the planned end-effector position for checking the executed path)."""

    run: str
    task: str
    t_s: np.ndarray
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    fingers: np.ndarray
    primitive: np.ndarray
    ee_position_m: np.ndarray
    label: tuple[str, ...] | None = None   # per row, where the rows carry a teacher's labels (key points)


class _SegmentFailure(ReplayError):
    """No segment within the limits follows the plan from this plan sample (a retry may slow the plan there)."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(message)
        self.index = index


SLOWDOWN_FACTOR = 1.5
MAX_SLOWDOWNS = 8


PLANNER_POLICIES = ("idle", "normal")
KEYPOINT_INTERVAL_S = 0.2    # the ruckig segments join keypoints of the path about this far apart ...
PATH_TOLERANCE_M = 0.003     # ... and stray from it by at most this


@dataclass(frozen=True)
class PlanSettings:
    library: str
    plan_timeout_s: float = 60.0
    keypoint_interval_s: float = KEYPOINT_INTERVAL_S
    path_tolerance_m: float = PATH_TOLERANCE_M
    limit_fraction: float = 0.9
    planner_policy: str = "idle"   # CPU scheduling of the planning process: "idle" (SCHED_IDLE) or "normal"

    def __post_init__(self) -> None:
        # Checked on construction: settings built in code (the demo, the benchmarks) meet the config's bounds too.
        if not 0 < self.limit_fraction <= 1:
            raise ValueError(f"[replay] limit_fraction must be in (0, 1] (got {self.limit_fraction!r})")
        if self.planner_policy not in PLANNER_POLICIES:
            raise ValueError(f"[replay] planner_policy must be one of {', '.join(PLANNER_POLICIES)} "
                             f"(got {self.planner_policy!r})")

    @classmethod
    def from_config(cls, config) -> "PlanSettings":
        r = config.settings.replay
        return cls(library=str(r.library), plan_timeout_s=float(r.plan_timeout_s),
                   keypoint_interval_s=float(r.keypoint_interval_s),
                   path_tolerance_m=float(r.path_tolerance_m), limit_fraction=float(r.limit_fraction),
                   planner_policy=str(r.planner_policy))


@dataclass(frozen=True)
class PlanJob:
    run: str
    instruction: str
    objects: Mapping[str, np.ndarray]
    q_start_rad: np.ndarray
    ee_start: np.ndarray
    fingers_start: float
    limits: SafetyLimits
    settings: PlanSettings


# ----- pure steps -------------------------------------------------------------------------------------------

MAX_JOINT_STEP_RAD = 0.2
IK_SUBSTEPS = 8


def ik_limits(limits: SafetyLimits):
    """The safety profile's joint position limits (with the margin) as the IK takes them."""
    from drivers.base import JointLimits

    return JointLimits(limits.lower_rad, limits.upper_rad, limits.speed_rad_s, limits.speed_rad_s,
                       limits.accel_rad_s2)


def joint_path(poses: np.ndarray, q_seed: np.ndarray, t_s: np.ndarray, limits) -> np.ndarray:
    """IK of every pose (N, 7), each seeded from the previous solution; raises ReplayError at the first sample
    the IK cannot reach, or where it would jump to another arm configuration (a joint step above
    MAX_JOINT_STEP_RAD between neighbouring samples even when approached in IK_SUBSTEPS smaller steps: the plan
    passes too close to a singular configuration). `limits` are the joint position limits (with the margin)."""
    from drivers.jaco.kinematics import solve_ik
    from scipy.spatial.transform import Rotation, Slerp

    joint_limits = ik_limits(limits)
    unbounded = ~(np.isfinite(limits.lower_rad) | np.isfinite(limits.upper_rad))

    def solve(pose: np.ndarray, seed: np.ndarray, i: int) -> np.ndarray:
        solution = solve_ik(pose, seed, limits=joint_limits)
        if not solution.ok:
            raise ReplayError(f"the plan is out of the arm's reach at t = {t_s[i]:.2f} s "
                              f"(position {np.round(pose[:3], 3).tolist()} m): IK {solution.reason}, "
                              f"error {solution.position_error_m * 1000:.1f} mm")
        # Continuous joints: keep the solution on the seed's turn (no 2 pi jumps between samples).
        step = solution.q_rad - seed
        step[unbounded] = (step[unbounded] + np.pi) % (2 * np.pi) - np.pi
        return seed + step

    q = np.empty((poses.shape[0], q_seed.shape[0]))
    seed = np.asarray(q_seed, float)
    for i, pose in enumerate(poses):
        candidate = solve(pose, seed, i)
        if i > 0 and np.max(np.abs(candidate - seed)) > MAX_JOINT_STEP_RAD:
            # Approach the pose in smaller steps from the previous one, to stay on the same branch.
            ends = Rotation.from_quat([poses[i - 1][3:], pose[3:]])
            slerp = Slerp([0.0, 1.0], ends)
            candidate = seed
            for f in np.linspace(0.0, 1.0, IK_SUBSTEPS + 1)[1:]:
                sub = np.concatenate([(1 - f) * poses[i - 1][:3] + f * pose[:3], slerp([f]).as_quat()[0]])
                nxt = solve(sub, candidate, i)
                if np.max(np.abs(nxt - candidate)) > MAX_JOINT_STEP_RAD:
                    raise ReplayError(f"the plan passes too close to a singular arm configuration at t = "
                                      f"{t_s[i]:.2f} s (position {np.round(pose[:3], 3).tolist()} m): the IK would "
                                      f"jump to another configuration")
                candidate = nxt
        seed = candidate
        q[i] = seed
    return q


def nearest_configuration(pose: np.ndarray, q_from: np.ndarray, limits: SafetyLimits) -> np.ndarray:
    """The arm configuration at `pose` nearest to `q_from` (the smallest largest joint travel) among the IK solutions
    from `q_from` and from the IK's fixed restart table, inside the joint limits (with the margin); continuous
    joints within half a turn of `q_from`. (Weighting the travels by the joints' profile speeds favours turning the
    wrist over, which bows the hand's path out.) ReplayError when none reaches the pose."""
    from drivers.jaco.kinematics import RESTART_FRACTIONS, solve_ik

    q_from = np.asarray(q_from, dtype=float)
    joint_limits = ik_limits(limits)
    unbounded = ~(np.isfinite(limits.lower_rad) | np.isfinite(limits.upper_rad))
    low = np.where(np.isfinite(limits.lower_rad), limits.lower_rad, -math.pi)
    high = np.where(np.isfinite(limits.upper_rad), limits.upper_rad, math.pi)
    best, best_cost, first = None, math.inf, None
    for seed in [q_from, *(low + RESTART_FRACTIONS * (high - low))]:
        solution = solve_ik(np.asarray(pose, dtype=float), seed, limits=joint_limits, restarts=0)
        first = first or solution
        if not solution.ok:
            continue
        step = solution.q_rad - q_from
        step[unbounded] = (step[unbounded] + math.pi) % (2 * math.pi) - math.pi
        cost = float(np.max(np.abs(step)))
        if cost < best_cost:
            best, best_cost = q_from + step, cost
    if best is None:
        raise ReplayError(f"out of the arm's reach (position {np.round(np.asarray(pose)[:3], 3).tolist()} m): IK "
                          f"{first.reason}, error {first.position_error_m * 1000:.1f} mm")
    return best


def plan_joint_path(plan: "Plan", q_start_rad: np.ndarray, limits: SafetyLimits) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions for every row of a learning.planner Plan and the hand's positions on them. Cartesian steps'
    rows: IK of their poses (`joint_path`), one call over each run of consecutive Cartesian steps, started at the
    row before the run where a joint step ends there, so the check against jumps between configurations covers
    every row. A joint step's rows (`PlannedStep.path == "joint"`): the straight line in joint space from where
    the step starts to the arm's configuration at the step's last pose (its DMP's end, within `goal_error_m` of
    its goal) nearest to that start (`nearest_configuration`, as the key-point follower takes it), each row as far
    along the line as the DMP's hand has come along its own path (its share of the path's length, else of the
    rows), so the step keeps its pace."""
    from drivers.jaco.kinematics import forward_kinematics

    n = plan.t.shape[0]
    q = np.full((n, np.asarray(q_start_rad).shape[0]), np.nan)
    positions = np.array(plan.pose[:, :3], dtype=float)
    q_prev = np.asarray(q_start_rad, dtype=float)     # the arm's configuration where the next rows start from
    run: list[np.ndarray] = []                        # the rows of Cartesian steps not yet solved

    def solve_run() -> None:
        rows = np.concatenate(run)
        lead = np.concatenate([[rows[0] - 1], rows]) if rows[0] > 0 else rows
        q[rows] = joint_path(plan.pose[lead], q_prev, plan.t[lead], limits)[lead.size - rows.size:]
        run.clear()

    for step in plan.steps:
        rows = np.flatnonzero(plan.step == step.step)
        if rows.size == 0:
            continue
        if step.path != "joint":
            run.append(rows)
            continue
        if run:
            solve_run()
            q_prev = q[rows[0] - 1]
        try:
            q_goal = nearest_configuration(plan.pose[rows[-1]], q_prev, limits)
        except ReplayError as e:
            raise ReplayError(f"step {step.step} (primitive {step.primitive}), moved joint by joint: {e}") from None
        if rows[0] > 0:      # from the step's start, the row before it
            travelled = np.cumsum(np.linalg.norm(np.diff(plan.pose[rows[0] - 1:rows[-1] + 1, :3], axis=0), axis=1))
            fallback = np.linspace(0.0, 1.0, rows.size + 1)[1:]
        else:                # its first row is the start
            travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(plan.pose[rows, :3], axis=0),
                                                                        axis=1))])
            fallback = np.linspace(0.0, 1.0, rows.size)
        share = travelled / travelled[-1] if travelled[-1] > 0 else fallback
        q[rows] = q_prev + share[:, None] * (q_goal - q_prev)
        positions[rows] = forward_kinematics(q[rows])[:, :3, 3]
        q_prev = q[rows[-1]]
    if run:
        solve_run()
    if not np.all(np.isfinite(q)):
        first = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
        raise ReplayError(f"the plan's row {first} (t = {plan.t[first]:.2f} s) belongs to none of its steps")
    return q, positions


def retime(t_s: np.ndarray, q: np.ndarray, positions_m: np.ndarray, limits: SafetyLimits,
           mouth_m: np.ndarray | None, fraction: float, passes: int = 12, window: int = 1) -> np.ndarray:
    """New sample times: each interval stretched (never shortened) so that joint and end-effector speeds stay
    within `fraction` of the limits, then, over a few passes, so that the joint accelerations and jerks of the
    retimed path do too (stretching time by s divides acceleration by s^2 and jerk by s^3: a cheap stand-in for
    time-optimal path parameterisation, with the path itself unchanged). Accelerations and jerks are those of the
    path averaged over `window` samples (the keypoint interval on the plan's clock; the ruckig segments join
    keypoints about that far apart and meet the limits themselves): the sample-to-sample ripple of the IK path
    (0.1 mrad is 6000 deg/s^3 of jerk at 100 Hz) is no motion they make."""
    from learning.segmentation.preprocess import moving_average

    dt = np.diff(t_s)
    joint_dt = np.max(np.abs(np.diff(q, axis=0)) / (fraction * limits.speed_rad_s), axis=1)
    v_max = fraction * np.minimum(ee_speed_allowed(limits, positions_m[:-1], mouth_m),
                                  ee_speed_allowed(limits, positions_m[1:], mouth_m))
    ee_dt = np.linalg.norm(np.diff(positions_m, axis=0), axis=1) / v_max
    dt = _smooth_profile(np.maximum.reduce([dt, joint_dt, ee_dt]), np.maximum.reduce([dt, joint_dt, ee_dt]))
    a_max, j_max = fraction * limits.accel_rad_s2, fraction * limits.jerk_rad_s3
    q_mean = moving_average(np.asarray(q, dtype=float), window // 2)
    for _ in range(passes):
        t = np.concatenate([[t_s[0]], t_s[0] + np.cumsum(dt)])
        v = _velocities(t, q_mean)
        a = np.gradient(v, t, axis=0)
        jerk = np.gradient(a, t, axis=0)
        stretch = np.maximum.reduce([np.ones(len(t)), np.sqrt(np.max(np.abs(a) / a_max, axis=1)),
                                     np.cbrt(np.max(np.abs(jerk) / j_max, axis=1))])
        if np.max(stretch) <= 1.0 + 1e-3:
            break
        # the interval on either side of a sample shares its stretch; spread it so the timing stays smooth
        dt = _smooth_profile(dt * np.maximum(stretch[:-1], stretch[1:]), dt)
    return np.concatenate([[t_s[0]], t_s[0] + np.cumsum(dt)])


SMOOTHING_SAMPLES = 5


def _smooth_profile(dt: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Interval lengths made smooth (a running maximum, then a running mean, over SMOOTHING_SAMPLES on each
    side), never below `floor`: abrupt changes of the time scale are accelerations of their own."""
    w = SMOOTHING_SAMPLES
    padded = np.pad(dt, w, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1)
    peak = windows.max(axis=1)
    mean = np.convolve(np.pad(peak, w, mode="edge"), np.ones(2 * w + 1) / (2 * w + 1), mode="valid")
    return np.maximum(mean, floor)


def _velocities(t_s: np.ndarray, q: np.ndarray) -> np.ndarray:
    v = np.gradient(q, t_s, axis=0)
    v[0] = 0.0
    v[-1] = 0.0
    return v


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of each point (M, 3) to the polyline (L, 3)."""
    if polyline.shape[0] == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    rel = points[:, None, :] - a[None, :, :]
    s = np.clip(np.einsum("mij,ij->mi", rel, ab) / denom, 0.0, 1.0)
    closest = a[None] + s[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=2), axis=1)


@dataclass(frozen=True)
class _Segment:
    start_index: int
    end_index: int
    trajectory: object  # ruckig.Trajectory
    duration_s: float


def _segment(q: np.ndarray, v: np.ndarray, a: int, b: int, t_s: np.ndarray, state: tuple, limits: SafetyLimits,
             fraction: float):
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    n = q.shape[1]
    inp = InputParameter(n)
    inp.current_position, inp.current_velocity, inp.current_acceleration = (list(map(float, x)) for x in state)
    inp.target_position = q[b].tolist()
    inp.target_velocity = np.clip(v[b], -fraction * limits.speed_rad_s, fraction * limits.speed_rad_s).tolist()
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = (fraction * limits.speed_rad_s).tolist()
    inp.max_acceleration = (fraction * limits.accel_rad_s2).tolist()
    inp.max_jerk = (fraction * limits.jerk_rad_s3).tolist()
    inp.synchronization = Synchronization.Time
    inp.minimum_duration = float(t_s[b] - t_s[a])
    trajectory = Trajectory(n)
    try:
        result = Ruckig(n).calculate(inp, trajectory)
    except (RuntimeError, ValueError) as e:  # RuckigError, or a result code the binding cannot name
        raise _SegmentFailure(a, f"ruckig could not connect plan samples {a} and {b}: {e}") from None
    if result not in (Result.Working, Result.Finished):
        raise _SegmentFailure(a, f"ruckig could not connect plan samples {a} and {b} ({result})")
    return trajectory


def within_position_limits(trajectory, limits: SafetyLimits) -> bool:
    """Whether a ruckig trajectory's position extrema stay inside the joint limits (ruckig itself ignores them)."""
    for i, extrema in enumerate(trajectory.position_extrema):
        if extrema.min < limits.lower_rad[i] or extrema.max > limits.upper_rad[i]:
            return False
    return True


def ruckig_trajectory(t_s: np.ndarray, q: np.ndarray, fingers: np.ndarray, primitive: np.ndarray,
                      limits: SafetyLimits, keypoint_interval_s: float, path_tolerance_m: float, fraction: float,
                      run: str = "", task: str = "") -> JointTrajectory:
    """Connect keypoints of a (retimed) joint path with ruckig state-to-state segments, splitting any segment
    that leaves the position limits or strays from the path by more than `path_tolerance_m`; sample at the
    control period. See the module docstring.

    Retiming for speed does not bound acceleration: where even a one-sample segment cannot follow the path
    within the acceleration and jerk limits, the plan is slowed down around that place (its intervals stretched
    by SLOWDOWN_FACTOR, the path unchanged) and connected again, at most MAX_SLOWDOWNS times."""
    t = np.asarray(t_s, dtype=float).copy()
    stride = _stride(t, keypoint_interval_s)
    for _ in range(MAX_SLOWDOWNS):
        try:
            return _connect(t, q, fingers, primitive, limits, keypoint_interval_s, path_tolerance_m, fraction,
                            run, task)
        except _SegmentFailure as failure:
            dt = np.diff(t)
            window = slice(max(0, failure.index - stride), min(dt.size, failure.index + 3 * stride))
            dt[window] *= SLOWDOWN_FACTOR
            t = np.concatenate([[t[0]], t[0] + np.cumsum(dt)])
    try:
        return _connect(t, q, fingers, primitive, limits, keypoint_interval_s, path_tolerance_m, fraction, run,
                        task)
    except _SegmentFailure as failure:
        raise ReplayError(str(failure)) from None


def _stride(t_s: np.ndarray, keypoint_interval_s: float) -> int:
    return max(1, int(round(keypoint_interval_s / max(float(np.median(np.diff(t_s))), 1e-6))))


def _connect(t_s: np.ndarray, q: np.ndarray, fingers: np.ndarray, primitive: np.ndarray, limits: SafetyLimits,
             keypoint_interval_s: float, path_tolerance_m: float, fraction: float, run: str,
             task: str) -> JointTrajectory:
    from drivers.jaco.kinematics import forward_kinematics

    dt = limits.dt_s
    positions = forward_kinematics(q)[:, :3, 3]
    v = _velocities(t_s, q)
    n = q.shape[1]
    stride = _stride(t_s, keypoint_interval_s)
    segments: list[_Segment] = []
    state = (q[0], np.zeros(n), np.zeros(n))
    a = 0
    last = q.shape[0] - 1
    while a < last:
        b = min(a + stride, last)
        while True:
            trajectory = _segment(q, v, a, b, t_s, state, limits, fraction)
            samples = np.arange(0.0, trajectory.duration, dt)
            q_seg = np.array([trajectory.at_time(float(s))[0] for s in samples] + [q[b].tolist()])
            ok = within_position_limits(trajectory, limits)
            if ok:
                deviation = distance_to_polyline(forward_kinematics(q_seg)[:, :3, 3], positions[a:b + 1])
                ok = float(np.max(deviation)) <= path_tolerance_m
            if ok:
                break
            if b - a <= 1:
                raise _SegmentFailure(a, f"no smooth segment within the limits follows the plan near "
                                         f"t = {t_s[a]:.2f} s")
            b = a + (b - a) // 2
        segments.append(_Segment(a, b, trajectory, float(trajectory.duration)))
        end = trajectory.at_time(trajectory.duration)
        state = (np.array(end[0]), np.array(end[1]), np.array(end[2]))
        a = b

    starts = np.concatenate([[0.0], np.cumsum([s.duration_s for s in segments])])
    total = float(starts[-1])
    times = np.arange(0.0, total + dt, dt)
    q_out = np.empty((times.size, n))
    dq_out = np.empty((times.size, n))
    index_out = np.empty(times.size)
    k = 0
    for i, t in enumerate(times):
        while k < len(segments) - 1 and t >= starts[k + 1]:
            k += 1
        seg = segments[k]
        local = min(max(t - starts[k], 0.0), seg.duration_s)
        p, vel, _ = seg.trajectory.at_time(local)
        q_out[i], dq_out[i] = p, vel
        frac = local / seg.duration_s if seg.duration_s > 0 else 1.0
        index_out[i] = seg.start_index + frac * (seg.end_index - seg.start_index)
    dq_out[-1] = 0.0
    nearest = np.clip(np.floor(index_out).astype(int), 0, last)
    fingers_out = np.interp(index_out, np.arange(last + 1), fingers)
    return JointTrajectory(run=run, task=task, t_s=times, q_rad=q_out, dq_rad_s=dq_out, fingers=fingers_out,
                           primitive=primitive[nearest].astype(int),
                           ee_position_m=forward_kinematics(q_out)[:, :3, 3])


class IKReach:
    """learning.planner's ArmModel on the project's JACO IK: a pose is reachable when the IK reaches it, within its
    tolerances inside the joint limits, from one of `seeds`; with `chain`, from the last pose found first (poses
    checked in plan order)."""

    def __init__(self, seeds: list[np.ndarray], chain: bool = False) -> None:
        self.seeds = [np.asarray(s, float) for s in seeds]
        self.chain = chain
        self._last: np.ndarray | None = None

    def reachable(self, pose: np.ndarray) -> bool:
        from drivers.jaco.kinematics import solve_ik

        seeds = ([self._last] if self._last is not None else []) + self.seeds
        for seed in seeds:
            solution = solve_ik(np.asarray(pose, float), seed)
            if solution.ok:
                if self.chain:
                    self._last = solution.q_rad
                return True
        return False


def plan_trajectory(job: PlanJob) -> JointTrajectory:
    """The whole pipeline for one task request (runs in the planning process)."""
    from drivers.jaco.limits import HOME_RAD
    from learning.library import read_library
    from learning.planner import PlanningError, plan_task

    library = Path(job.settings.library)
    if not library.exists():
        raise ReplayError(f"task library {library} does not exist (learn tasks with `wmra learn` first)")
    try:
        content = read_library(library)
        start = np.concatenate([job.ee_start, [job.fingers_start]])
        plan = plan_task(content, job.instruction, dict(job.objects), start=start,
                         arm=IKReach([job.q_start_rad, HOME_RAD]))
    except (PlanningError, ValueError) as e:
        raise ReplayError(str(e)) from None
    q, positions = plan_joint_path(plan, job.q_start_rad, job.limits)
    mouth = job.objects.get("mouth")
    mouth_m = None if mouth is None else np.asarray(mouth, float)[:3]
    s = job.settings
    return path_trajectory(plan.t, q, positions, plan.fingers, plan.primitive, job.limits, mouth_m,
                           s.limit_fraction, s.keypoint_interval_s, s.path_tolerance_m, run=job.run, task=plan.task)


def path_trajectory(t_s: np.ndarray, q: np.ndarray, positions_m: np.ndarray, fingers: np.ndarray,
                    primitive: np.ndarray, limits: SafetyLimits, mouth_m: np.ndarray | None, fraction: float,
                    keypoint_interval_s: float = KEYPOINT_INTERVAL_S, path_tolerance_m: float = PATH_TOLERANCE_M,
                    run: str = "", task: str = "") -> JointTrajectory:
    """Steps 3-5 of the module docstring: a joint path (with the hand's positions on it) retimed within `fraction`
    of the limits, its accelerations and jerks judged over the keypoint interval, then joined by ruckig
    segments and sampled at the control period."""
    t = retime(t_s, q, positions_m, limits, mouth_m, fraction, window=_stride(t_s, keypoint_interval_s))
    return ruckig_trajectory(t, q, fingers, primitive, limits, keypoint_interval_s, path_tolerance_m, fraction,
                             run=run, task=task)
