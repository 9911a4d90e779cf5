"""Replay: a planned joint trajectory streamed with position feedback, its clock bounded by the arm's progress.

The plan's row is the one for how long the arm has been driven along it, not for the count of periods: drivers
hold the last command until their command timeout (`ArmInfo.command_timeout_s`), so through a late period the arm
goes on along the plan for the period's length, up to that timeout, and then stops. That time is also bounded by
where the arm is measured along the plan: at most LEAD_PERIODS ahead of it, and never behind it. An arm that does
not move in time with its commands (a simulator short of CPU, a link that stalls, a limit of the safety filter)
has the plan wait for it instead of running away from it; one that gets no further for STALLED_S while the plan
waits fails the replay. Figures: docs/benchmarks.md ("the replay clock").
"""

from __future__ import annotations

import math

import numpy as np

from controller.modes import Mode
from controller.motions.motion import Jacobian, Motion, Outcome
from controller.trajectory import JointTrajectory, wrap_angle
from drivers.base import ArmState

LEAD_PERIODS = 3
STALLED_S = 1.0
# Rows within PROGRESS_TIE_RAD (joint space) of the arm's nearest one count as where the arm is too: where the plan is
# at rest (its start, its end, a hold) the arm is at all of them; the plan waits on the last of them and never falls
# behind the first.
PROGRESS_TIE_RAD = 1e-4


class ReplayMotion(Motion):
    """A task run: the arm holds still while its plan is computed elsewhere, then `start(trajectory)` streams it:
    feed-forward velocity plus `tracking_gain_1_s` times the joint position error."""

    modes = frozenset({Mode.REPLAYING})
    event_prefix = "task"         # its events: task_planning, task_started, task_finished, task_failed

    def __init__(self, run: str, task: str, period_s: float, command_hold_s: float,
                 tracking_gain_1_s: float) -> None:
        self.run, self.task = run, task
        self.trajectory: JointTrajectory | None = None    # none while it is being planned: the arm holds still
        self.period_s = period_s
        self.command_hold_s = command_hold_s
        self.tracking_gain_1_s = tracking_gain_1_s
        self.max_error_m = 0.0        # largest distance of the hand from the planned path
        self.waited_s = 0.0           # how long the plan has waited for the arm, in all
        self._last: float | None = None   # loop clock at the latest period
        self._time_s = 0.0                # how far along its plan the arm has been driven
        # The first and the last plan row where the arm was last measured, and when the last one last moved on.
        self._row = self._row_last = 0
        self._row_since = 0.0
        # How far past the plan's row the arm can be found: the lead, plus what its last command carries it on.
        self._progress_rows = LEAD_PERIODS + int(math.ceil(command_hold_s / period_s)) + 1

    def start(self, trajectory: JointTrajectory, q_rad: np.ndarray, tolerance_rad: float) -> None:
        """Stream `trajectory`, if the arm (at `q_rad`) is within `tolerance_rad` of its start: else ValueError."""
        offset = float(np.max(np.abs(wrap_angle(trajectory.q_rad[0] - np.asarray(q_rad, float)))))
        if offset > tolerance_rad:
            raise ValueError(f"the arm moved {offset:.3f} rad since planning")
        self.trajectory = trajectory

    @property
    def row(self) -> int:
        """The plan row the arm is being driven at."""
        return int(self._time_s / self.period_s + 0.5)

    def report(self) -> dict:
        """The fields of the run's task_finished or task_failed event."""
        fields = {"run": self.run, "task": self.task}
        if self.trajectory is not None:
            fields.update(max_path_error_m=self.max_error_m, waited_s=round(self.waited_s, 3))
        return fields

    def target(self, state: ArmState, now: float, jacobian: Jacobian) -> tuple[np.ndarray, np.ndarray | None]:
        trajectory = self.trajectory
        period = self.period_s
        zero = np.zeros(len(state.q_rad))
        if trajectory is None:
            return zero, None
        if self._last is None:
            self._row_since = now
        else:
            self._time_s += min(now - self._last, self.command_hold_s)
        self._last = now
        first, last = self._arm_rows(np.asarray(state.q_rad, float))
        self._row = max(self._row, first)
        if last > self._row_last:
            self._row_last, self._row_since = last, now
        lead_s = (self._row_last + LEAD_PERIODS) * period
        if self._time_s > lead_s:
            self.waited_s += self._time_s - lead_s
            self._time_s = lead_s
            if now - self._row_since > STALLED_S:
                self.outcome = Outcome(False, f"the arm stopped following its plan at t = {lead_s:.2f} s (no "
                                              f"further along it for {STALLED_S:g} s)")
                return zero, None
        self._time_s = max(self._time_s, self._row * period)
        k = int(math.floor(self._time_s / period + 0.5))
        if k >= len(trajectory.t_s):
            self.outcome = Outcome(True, "finished")
            return zero, None
        error_m = float(np.linalg.norm(np.asarray(state.ee_pose[:3]) - trajectory.ee_position_m[max(k - 1, 0)]))
        self.max_error_m = max(self.max_error_m, error_m)
        dq = trajectory.dq_rad_s[k] + self.tracking_gain_1_s * wrap_angle(trajectory.q_rad[k] - state.q_rad)
        self.primitive = int(trajectory.primitive[k])
        f = float(trajectory.fingers[k])
        fingers = np.full(len(state.fingers), f) if len(state.fingers) else None
        return dq, fingers

    def _arm_rows(self, q_rad: np.ndarray) -> tuple[int, int]:
        """The first and the last plan row where the arm can be, for its measured configuration: the nearest row
        (joint space) and its neighbours within PROGRESS_TIE_RAD of it (more than one where the plan is at rest).
        Searched around the plan's present row, from the first row found last time (never backwards) to what the
        arm's last command can have carried it past that row (not onto a later pass of the path)."""
        trajectory = self.trajectory
        row = int(self._time_s / self.period_s + 0.5)
        start = max(self._row, row - self._progress_rows)
        end = min(len(trajectory.t_s), max(start, row) + self._progress_rows)
        if end - start <= 1:
            return start, start
        d = np.linalg.norm(wrap_angle(trajectory.q_rad[start:end] - q_rad), axis=1)
        first = last = int(np.argmin(d))
        near = d[first] + PROGRESS_TIE_RAD
        while first > 0 and d[first - 1] <= near:
            first -= 1
        while last + 1 < d.size and d[last + 1] <= near:
            last += 1
        return start + first, start + last
