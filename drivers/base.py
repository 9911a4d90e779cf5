"""The one arm-driver interface, in SI units, that every backend implements (python-can's `BusABC` is the model).

Joint angles are URDF-compatible radians (for the JACO they equal the raw Kinova angles in radians), velocities
rad/s, fingers 0 (open) .. 1 (closed), poses `[x, y, z, qx, qy, qz, qw]` in metres in the arm's base frame with
scalar-last quaternions. Firmware units (Kinova degrees, finger counts, its half-value velocity report) never
cross this interface.

Command semantics are the JACO firmware's, so that the controller behaves the same on every backend:
- `send_joint_velocity` holds for one control period; with no new command within `command_timeout_s` the arm
  stops by itself (the driver-side watchdog). A backend must report that timeout in `ArmInfo.command_timeout_s`
  (a required field, so that no backend leaves it out by accident): the control loop relies on it to follow a
  replay through a late period.
- `send_joint_position` and `home` start a motion the driver finishes on its own, at the driver's default speed.
- `stop` always works, from any state, and never raises.
- Faults are reported in `ArmState.faults`; methods called from the control loop never raise for a fault of the
  arm or the link: they record it and the state shows it. `reconnect` clears what can be cleared.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from drivers.targets import checked_finger_targets, checked_joint_targets, checked_joint_velocities


class ControlMode(str, enum.Enum):
    """What the arm is doing, as the driver sees it."""

    DISCONNECTED = "disconnected"
    IDLE = "idle"                    # connected, holding still
    JOINT_VELOCITY = "joint_velocity"
    JOINT_POSITION = "joint_position"  # a position motion or homing is under way
    STOPPING = "stopping"
    FAULT = "fault"


class StopKind(str, enum.Enum):
    SOFT = "soft"            # decelerate within the acceleration limit
    QUICK = "quick"          # decelerate as fast as the arm allows
    EMERGENCY = "emergency"  # zero velocity at once and drop the trajectory queue


def stop_kind(kind: object) -> StopKind:
    """The StopKind a `stop` call asked for; an unknown kind still stops, the hardest way (stop never raises)."""
    try:
        return StopKind(kind)
    except ValueError:
        return StopKind.EMERGENCY


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits; continuous joints have lower = -inf and upper = +inf."""

    lower_rad: np.ndarray
    upper_rad: np.ndarray
    speed_max_rad_s: np.ndarray      # what the hardware can do
    speed_default_rad_s: np.ndarray  # the conservative default user profile
    accel_max_rad_s2: np.ndarray


@dataclass(frozen=True)
class ArmInfo:
    model: str                       # e.g. "j2n6s300"
    dof: int
    n_fingers: int
    limits: JointLimits
    home_rad: np.ndarray
    command_timeout_s: float         # how long the arm goes on with its last velocity command (then stops by itself)
    capabilities: frozenset[str] = frozenset()  # e.g. {"joint_velocity", "joint_position", "fingers", "camera"}
    serial: str = ""


@dataclass(frozen=True)
class ArmState:
    """One snapshot of the arm. `stamp_s` is on the driver's clock: wall time (unix seconds) for real arms and
    the real-time simulator, simulated time for batch simulation. `seq` increases by one per state read."""

    stamp_s: float
    seq: int
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    ee_pose: np.ndarray              # [x, y, z, qx, qy, qz, qw]
    fingers: np.ndarray              # 0 open .. 1 closed, one per finger
    mode: ControlMode
    faults: tuple[str, ...] = field(default=())
    tau_nm: np.ndarray | None = None  # measured joint torques (N m), where the arm reports them

    @property
    def faulted(self) -> bool:
        return bool(self.faults)


class ArmDriver(ABC):
    """Base class of every arm backend. Subclasses set `name` and are found through `drivers.registry`."""

    name: ClassVar[str] = ""

    @abstractmethod
    def connect(self) -> None:
        """Open the link and take control. Idempotent. Never moves the arm."""

    @abstractmethod
    def disconnect(self) -> None:
        """Stop any motion and release the link. Idempotent; never raises."""

    @property
    @abstractmethod
    def info(self) -> ArmInfo: ...

    @abstractmethod
    def read_state(self) -> ArmState:
        """The latest state. When the link is down it returns the last known state with a fault set."""

    # Motion commands: checked, locked and guarded here once; each backend sends (python-can's send / _send split).
    # A command that fails its check raises ValueError and never reaches the arm; one given while the driver does
    # not accept motion (faulted, disconnected: its state says why) is dropped.

    def send_joint_velocity(self, dq_rad_s: np.ndarray, *, sent_s_ago: float = 0.0) -> None:
        """Command joint velocities for the next control period (the latest command wins). `sent_s_ago`: how long
        ago the command was sent, for a caller that hands it on late (it then holds only for the rest of the
        command timeout)."""
        dq = checked_joint_velocities(dq_rad_s, self.info.dof)
        with self._command_lock():
            if self._accepts_motion():
                self._send_joint_velocity(dq, max(0.0, float(sent_s_ago)))

    def send_joint_position(self, q_rad: np.ndarray) -> None:
        """Start a motion to joint positions at the default speed; returns at once."""
        limits = self.info.limits
        q = checked_joint_targets(q_rad, limits.lower_rad, limits.upper_rad)
        with self._command_lock():
            if self._accepts_motion():
                self._send_joint_position(q)

    def send_fingers(self, position: np.ndarray) -> None:
        """Move the fingers towards targets 0 (open) .. 1 (closed), one per finger; returns at once."""
        f = checked_finger_targets(position, self.info.n_fingers)
        with self._command_lock():
            if self._accepts_motion():
                self._send_fingers(f)

    def home(self) -> None:
        """Start a motion to the home configuration; returns at once."""
        with self._command_lock():
            if self._accepts_motion():
                self._send_joint_position(np.asarray(self.info.home_rad, float))

    @abstractmethod
    def _command_lock(self):
        """The context manager that guards the backend's command state."""

    @abstractmethod
    def _accepts_motion(self) -> bool:
        """Under the command lock: whether motion commands reach the arm now."""

    @abstractmethod
    def _send_joint_velocity(self, dq_rad_s: np.ndarray, sent_s_ago: float) -> None: ...

    @abstractmethod
    def _send_joint_position(self, q_rad: np.ndarray) -> None: ...

    @abstractmethod
    def _send_fingers(self, position: np.ndarray) -> None: ...

    @abstractmethod
    def stop(self, kind: StopKind = StopKind.SOFT) -> None:
        """Stop the arm. Works in every state, never raises."""

    @abstractmethod
    def reconnect(self) -> None:
        """Clear faults and re-establish the link after a fault. Never moves the arm."""

    def __enter__(self) -> "ArmDriver":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


@runtime_checkable
class PerceivesObjects(Protocol):
    """An optional part of the driver contract: a driver whose world knows where its objects are (the simulator).
    `object_poses()`: every object's pose in the base frame (x y z qx qy qz qw), the user's mouth among them where
    there is one (as a point: identity orientation); only while connected."""

    def object_poses(self) -> dict[str, np.ndarray]: ...
