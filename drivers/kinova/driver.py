"""`KinovaDriver`: the JACO2 over the Kinova host command layer, behind the SI `ArmDriver` interface.

One link thread owns the transport and runs at the arm's control rate (100 Hz by default). Each cycle it streams
the latest joint-velocity command as one angular-velocity trajectory point, sends a pending position point, and
reads the angular position and velocity. The public methods only post to a mailbox and return, so a slow or dead
link (a USB transfer can block for a second) never stalls the caller's control loop, and the arm never receives
more than one velocity point per control period however fast the caller sends: a faster stream would fill the
firmware's 2000-point FIFO, and the arm would keep moving after the sender stopped (docs/reference.md, section 3).

Semantics (`drivers.base`): a velocity command holds until `command_timeout_s` has passed without a new one,
then the driver's watchdog erases the trajectory FIFO and the arm decelerates to rest. `stop` clears the mailbox
first (so nothing queued can follow it) and then talks to the arm at once:
- SOFT: erase trajectories (the firmware decelerates within its acceleration limit);
- QUICK: erase trajectories and an all-zero joystick packet (which stops any arm motion);
- EMERGENCY: the same and stop API control (the arm halts and drops its FIFO); the next motion command takes API
  control again.
Any link failure (reply timeout, command-id mismatch, short or malformed packet, bus closed, device gone) is
caught, recorded in `ArmState.faults` as "<code>: <detail>", drops every pending motion and latches the FAULT
mode until `reconnect()`, which re-opens the link and takes API control without moving the arm.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
import dataclasses
from dataclasses import dataclass

import numpy as np

from drivers.base import ArmDriver, ArmInfo, ArmState, ControlMode, StopKind, stop_kind
from drivers.jaco.kinematics import ee_pose
from drivers.jaco.limits import MODEL, arm_info
from drivers.kinova import commands as cmd
from drivers.kinova import units
from drivers.kinova.config import KinovaConfig
from drivers.kinova.errors import KinovaLinkError, LinkClosed, MalformedPacket
from drivers.kinova.link import KinovaLink
from drivers.kinova.transports.base import Transport

log = logging.getLogger("wmra.kinova")

CAPABILITIES = frozenset({"joint_velocity", "joint_position", "fingers"})
# The end of a position motion: every joint within this of its goal and slower than the settle speed.
POSITION_TOLERANCE_RAD = math.radians(0.5)
SETTLE_SPEED_RAD_S = math.radians(0.5)
# Fingers during velocity streaming ride on the velocity points as finger velocities: a proportional approach
# to the goal (gain 1/s), capped at the speed that closes a hand in about one second.
FINGER_GAIN_PER_S = 10.0
FINGER_SPEED_UNITS_S = 6800.0
FINGER_TOLERANCE = 0.005  # of the 0..1 range
TORQUE_EVERY = 10   # polls between torque readings (10 Hz at the 100 Hz link)


@dataclass
class _Mailbox:
    """What the caller asked for and the link thread has not yet done (Kinova units)."""

    velocity_deg_s: np.ndarray | None = None
    velocity_stamp: float = 0.0
    position_goal_deg: np.ndarray | None = None   # the joint goal of the motion under way
    position_point_due: bool = False              # a new position point must be sent
    finger_goal_units: np.ndarray | None = None
    erase_due: bool = False                       # switching from a position motion to velocity streaming


class KinovaDriver(ArmDriver):
    """Set up by a `KinovaConfig` (the `[kinova]` section); a `Transport` instance given as `transport` replaces
    the configured one (tests, custom links)."""

    name = "kinova"

    def __init__(self, config: KinovaConfig | None = None, transport: Transport | None = None) -> None:
        self.config = config or KinovaConfig()
        self.transport_name = self.config.transport if transport is None else type(transport).__name__
        self._given_transport = transport
        self.reply_timeout_s = float(self.config.reply_timeout_s)
        self.period_s = self.config.period_s
        self.command_timeout_s = float(self.config.command_timeout_s)
        self.finger_closed_units = float(self.config.finger_closed_units)
        self.emulator = None            # the in-process emulated arm when transport == "emulator"
        self.transport: Transport | None = None
        self._link: KinovaLink | None = None
        self._info = arm_info(CAPABILITIES, command_timeout_s=self.command_timeout_s)
        self._io = threading.Lock()     # the transport: one request/reply at a time
        self._lock = threading.Lock()   # mailbox, state and faults
        self._mail = _Mailbox()
        self._mode = ControlMode.DISCONNECTED
        self._faults: dict[str, str] = {}
        self._api_control = False
        nan6 = np.full(6, np.nan)
        self._q_rad, self._dq_rad_s, self._pose = nan6, nan6.copy(), np.full(7, np.nan)
        self._fingers = np.full(3, np.nan)
        self._tau_nm: np.ndarray | None = None   # the actuators' latest torque reading (N m)
        self._torques = True                     # whether the arm answers the torque query (A6)
        self._polls = 0
        self._stamp_s = 0.0
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self.cycles = 0
        self.overruns = 0

    # --- ArmDriver: link ------------------------------------------------------------------------------------
    @property
    def info(self) -> ArmInfo:
        return self._info

    @property
    def round_trips(self) -> int:
        """Request/reply round trips completed on the link since the latest connect (0 before one)."""
        link = self._link
        return 0 if link is None else link.round_trips

    def connect(self) -> None:
        """Open the transport, read the arm's identity, take API control in angular mode, start the link thread.
        Raises ConnectionError when the arm cannot be reached (the state keeps the fault)."""
        if self._thread is not None:
            return
        with self._io:
            try:
                if self.transport is None:
                    self.transport = self._make_transport()
                self._link = KinovaLink(self.transport, self.reply_timeout_s)
                self.transport.open()
                client = cmd.decode_client_info(self._link.query_message(cmd.CommandId.GET_CLIENT_INFO))
                if client.model and client.model != MODEL:
                    log.warning("kinova: the arm reports model %r; wmra's model is %s", client.model, MODEL)
                self._info = arm_info(CAPABILITIES, serial=client.serial, command_timeout_s=self.command_timeout_s)
                self._take_control()
                self._poll()
            except KinovaLinkError as e:
                self._fault(e)
                self._close_transport()
                raise ConnectionError(f"kinova: cannot connect over {self.transport_name}: {e}") from None
        with self._lock:
            self._mode = ControlMode.IDLE
            self._faults.clear()
            self._mail = _Mailbox()
        log.info("kinova: connected over %s to %s %s", self.transport_name, MODEL, self._info.serial or "?")
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="kinova-link", daemon=True)
        self._thread.start()

    def disconnect(self) -> None:
        if self._thread is None and self.transport is None:
            return
        self.stop(StopKind.SOFT)
        self._running.clear()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        with self._io:
            if self._link is not None and self.transport is not None and self.transport.is_open:
                try:  # hand control back to the user's joystick
                    self._link.request(cmd.CommandId.STOP_API_CONTROL)
                except KinovaLinkError:
                    pass
            self._api_control = False
            self._close_transport()
            if self.emulator is not None:
                self.emulator.stop()
                self.emulator = None
            self.transport = self._given_transport
        with self._lock:
            self._mode = ControlMode.DISCONNECTED
            self._mail = _Mailbox()

    def reconnect(self) -> None:
        """Re-open the link, take API control and erase the FIFO; clears the faults when that works. Never moves
        the arm: whatever was commanded before the fault is gone."""
        if self._thread is None:
            with self._lock:
                self._faults.clear()
            try:
                self.connect()
            except ConnectionError as e:
                log.warning("%s", e)
            return
        with self._io:
            with self._lock:
                self._mail = _Mailbox()
            self._close_transport()
            try:
                self.transport.open()
                self._take_control()
                self._poll()
            except KinovaLinkError as e:
                self._fault(e)
                return
            with self._lock:
                self._faults.clear()
                self._mode = ControlMode.IDLE
        log.info("kinova: link re-established over %s", self.transport_name)

    # --- ArmDriver: state -----------------------------------------------------------------------------------
    def read_state(self) -> ArmState:
        with self._lock:
            self._seq += 1
            faults = tuple(f"{code}: {detail}" for code, detail in self._faults.items())
            if self._mode == ControlMode.DISCONNECTED:
                faults = ("disconnected", *faults)
            return ArmState(stamp_s=self._stamp_s, seq=self._seq, q_rad=self._q_rad.copy(),
                            dq_rad_s=self._dq_rad_s.copy(), ee_pose=self._pose.copy(),
                            fingers=self._fingers.copy(), mode=self._mode, faults=faults,
                            tau_nm=None if self._tau_nm is None else self._tau_nm.copy())

    # --- ArmDriver: commands --------------------------------------------------------------------------------
    def _command_lock(self):
        return self._lock

    def _send_joint_velocity(self, dq_rad_s: np.ndarray, sent_s_ago: float) -> None:
        dq = dq_rad_s
        # Over the hardware maxima: scaled down together so the direction of motion is kept (as the sim does).
        ratio = float(np.max(np.abs(dq) / self._info.limits.speed_max_rad_s))
        if ratio > 1.0:
            dq = dq / ratio
        mail = self._mail
        if self._mode in (ControlMode.JOINT_POSITION, ControlMode.STOPPING) or mail.position_point_due:
            mail.erase_due = True
        mail.position_goal_deg, mail.position_point_due = None, False
        mail.velocity_deg_s = units.rad_s_to_command_deg_s(dq)
        mail.velocity_stamp = time.monotonic() - sent_s_ago
        self._mode = ControlMode.JOINT_VELOCITY

    def _send_joint_position(self, q_rad: np.ndarray) -> None:
        self._mail.velocity_deg_s = None
        self._mail.position_goal_deg = units.rad_to_kinova_deg(q_rad)
        self._mail.position_point_due = True
        self._mode = ControlMode.JOINT_POSITION

    def _send_fingers(self, position: np.ndarray) -> None:
        self._mail.finger_goal_units = units.fraction_to_finger_units(position, self.finger_closed_units)
        if self._mode != ControlMode.JOINT_VELOCITY:
            # Without a velocity stream the fingers move by a position point at the current joint goal.
            self._mail.position_point_due = True

    def stop(self, kind: StopKind = StopKind.SOFT) -> None:
        kind = stop_kind(kind)
        with self._lock:
            self._mail = _Mailbox()   # nothing queued may follow a stop
            if self._mode not in (ControlMode.DISCONNECTED, ControlMode.FAULT):
                self._mode = ControlMode.STOPPING
        if self._link is None:
            return
        with self._io:
            if self.transport is None or not self.transport.is_open:
                return
            try:
                self._send_stop(kind)
            except Exception as e:  # noqa: BLE001 - stop never raises; the state shows the fault
                self._fault(e)

    def inject_fault(self, fault: str) -> None:
        """Record a fault as if the arm had reported it (for tests of fault handling): the arm is stopped
        (quick), motion commands are dropped and the state shows FAULT until `reconnect()`."""
        self._fault(_InjectedFault(str(fault)))
        self.stop(StopKind.QUICK)

    # --- the link thread ------------------------------------------------------------------------------------
    def _run(self) -> None:
        deadline = time.monotonic()
        while self._running.is_set():
            with self._io:
                with self._lock:
                    active = self._mode not in (ControlMode.FAULT, ControlMode.DISCONNECTED)
                if active and self.transport is not None and self.transport.is_open:
                    try:
                        self._cycle()
                    except KinovaLinkError as e:
                        self._fault(e)
                        self._stop_after_fault(e)
                    except Exception as e:  # noqa: BLE001 - the link thread must survive anything and say so
                        log.exception("kinova: unexpected error in the link thread")
                        self._fault(e)
                self.cycles += 1
            deadline += self.period_s
            pause = deadline - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            else:
                self.overruns += 1
                deadline = time.monotonic()

    def _cycle(self) -> None:
        """One control period: motion out, state in. Runs with the I/O lock held."""
        now = time.monotonic()
        with self._lock:
            mail = self._mail
            mode = self._mode
            velocity = mail.velocity_deg_s
            if mode == ControlMode.JOINT_VELOCITY and velocity is not None and \
                    now - mail.velocity_stamp > self.command_timeout_s:
                velocity = mail.velocity_deg_s = None
                watchdog = True
                self._mode = ControlMode.STOPPING
            else:
                watchdog = False
            erase = mail.erase_due or mail.position_point_due
            mail.erase_due = False
            point = self._position_point(mail) if mail.position_point_due else None
            mail.position_point_due = False
            finger_velocity = self._finger_velocity(mail) if velocity is not None else None
        link = self._link
        if watchdog:
            log.warning("kinova: no velocity command for %.0f ms: stopping", self.command_timeout_s * 1000)
            link.request(cmd.CommandId.ERASE_TRAJECTORIES)
        if (velocity is not None or point is not None) and not self._api_control:
            self._take_control()
        if erase:
            link.request(cmd.CommandId.ERASE_TRAJECTORIES)
        if point is not None:
            link.request(cmd.CommandId.SEND_BASIC_TRAJECTORY, cmd.encode_trajectory_point(point))
        elif velocity is not None:
            hand = cmd.HandMode.VELOCITY if finger_velocity is not None else cmd.HandMode.NONE
            fingers = finger_velocity if finger_velocity is not None else np.zeros(3)
            vpoint = cmd.TrajectoryPoint(tuple(velocity) + tuple(fingers), cmd.PositionType.ANGULAR_VELOCITY, hand)
            link.request(cmd.CommandId.SEND_BASIC_TRAJECTORY, cmd.encode_trajectory_point(vpoint))
        self._poll()
        self._settle()

    def _position_point(self, mail: _Mailbox) -> cmd.TrajectoryPoint:
        goal = mail.position_goal_deg
        if goal is None:  # a finger-only motion: the joints hold where they are
            goal = units.rad_to_kinova_deg(self._q_rad)
        if mail.finger_goal_units is not None:
            fingers, hand = mail.finger_goal_units, cmd.HandMode.POSITION
        else:
            fingers, hand = np.zeros(3), cmd.HandMode.NONE
        return cmd.TrajectoryPoint(tuple(goal) + tuple(fingers), cmd.PositionType.ANGULAR_POSITION, hand)

    def _finger_velocity(self, mail: _Mailbox) -> np.ndarray | None:
        if mail.finger_goal_units is None:
            return None
        current = units.fraction_to_finger_units(self._fingers, self.finger_closed_units)
        error = mail.finger_goal_units - current
        if np.all(np.abs(error) < FINGER_TOLERANCE * self.finger_closed_units):
            mail.finger_goal_units = None
            return np.zeros(3)
        return np.clip(FINGER_GAIN_PER_S * error, -FINGER_SPEED_UNITS_S, FINGER_SPEED_UNITS_S)

    def _settle(self) -> None:
        """Position motions and stops end when the arm is at rest (and at the goal)."""
        with self._lock:
            at_rest = bool(np.all(np.abs(self._dq_rad_s) < SETTLE_SPEED_RAD_S))
            if self._mode == ControlMode.STOPPING and at_rest:
                self._mode = ControlMode.IDLE
            elif self._mode == ControlMode.JOINT_POSITION and at_rest and not self._mail.position_point_due:
                goal = self._mail.position_goal_deg
                if goal is None or np.all(np.abs(self._q_rad - units.kinova_deg_to_rad(goal))
                                          < POSITION_TOLERANCE_RAD):
                    self._mode = ControlMode.IDLE
                    self._mail.position_goal_deg = None

    # --- protocol steps (I/O lock held) ---------------------------------------------------------------------
    def _take_control(self) -> None:
        link = self._link
        link.request(cmd.CommandId.START_API_CONTROL)
        link.request(cmd.CommandId.SET_ANGULAR_CONTROL)
        link.request(cmd.CommandId.ERASE_TRAJECTORIES)
        self._api_control = True

    def _poll(self) -> None:
        position = cmd.decode_angular(self._link.query(cmd.CommandId.GET_ANGULAR_POSITION))
        velocity = cmd.decode_angular(self._link.query(cmd.CommandId.GET_ANGULAR_VELOCITY))
        # the actuators' torque readings (N m), every TORQUE_EVERY polls: one more round trip, not every period
        self._polls += 1
        tau = None
        if self._torques and self._polls % TORQUE_EVERY == 1:
            reply = self._link.query(cmd.CommandId.ANGULAR_FORCE)   # a broken link faults, as for any query
            try:
                tau = np.array(cmd.decode_angular(reply).joints, dtype=float)
            except MalformedPacket as e:   # an arm that answers 109 otherwise (assumption A6): no torques, once
                log.warning("kinova: no joint torques from this arm (%s); the state goes without them", e)
                self._torques = False
        q = units.kinova_deg_to_rad(position.joints)
        dq = units.reported_velocity_to_rad_s(velocity.joints)
        fingers = units.finger_units_to_fraction(position.fingers, self.finger_closed_units)
        pose = ee_pose(q)
        with self._lock:
            self._q_rad, self._dq_rad_s, self._fingers, self._pose = q, dq, fingers, pose
            self._stamp_s = time.time()
            if tau is not None or not self._torques:
                self._tau_nm = tau

    def _send_stop(self, kind: StopKind) -> None:
        link = self._link
        link.request(cmd.CommandId.ERASE_TRAJECTORIES)
        if kind in (StopKind.QUICK, StopKind.EMERGENCY):
            link.request(cmd.CommandId.JOYSTICK, cmd.encode_joystick(cmd.JoystickCommand()))
        if kind == StopKind.EMERGENCY:
            link.request(cmd.CommandId.STOP_API_CONTROL)
            self._api_control = False

    def _stop_after_fault(self, error: KinovaLinkError) -> None:
        """Make sure an arm that may still hear us is not left executing a motion (a position point runs on to
        its goal by itself): erase and an all-zero joystick, written without waiting for the replies (libkindrv's
        "command out"), so a silent arm costs no further timeouts under the I/O lock a caller's `stop` needs.
        The next request discards whatever acknowledgements come back."""
        if isinstance(error, LinkClosed):
            return
        try:
            self._link.send_only(cmd.CommandId.ERASE_TRAJECTORIES)
            self._link.send_only(cmd.CommandId.JOYSTICK, cmd.encode_joystick(cmd.JoystickCommand()))
        except KinovaLinkError:
            pass

    # --- helpers --------------------------------------------------------------------------------------------
    def _accepts_motion(self) -> bool:
        """Motion commands while faulted or disconnected are dropped: the state already says why."""
        return self._mode not in (ControlMode.FAULT, ControlMode.DISCONNECTED)

    def _fault(self, error: Exception) -> None:
        code = getattr(error, "fault", "driver_error")
        with self._lock:
            first = not self._faults
            self._faults[code] = str(error)
            self._mail = _Mailbox()
            if self._mode != ControlMode.DISCONNECTED:
                self._mode = ControlMode.FAULT
        if first:
            log.error("kinova: %s: %s", code, error)

    def _make_transport(self) -> Transport:
        if self._given_transport is not None:
            return self._given_transport
        config = self.config
        if config.transport == "usb":
            from drivers.kinova.transports.usb import UsbTransport
            return UsbTransport(config.usb.vendor_id, config.usb.product_id)
        from drivers.kinova.transports.can import CanTransport
        options = dataclasses.asdict(config.can)
        if config.transport == "emulator":
            from drivers.kinova.emulator import KinovaEmulator
            # A channel of its own, so that two drivers in one process never hear each other's arm.
            channel = f"{config.emulator_channel}-{uuid.uuid4().hex[:8]}"
            self.emulator = KinovaEmulator(channel, "virtual", host_to_arm_id=config.can.host_to_arm_id,
                                           arm_to_host_id=config.can.arm_to_host_id,
                                           extended_id=config.can.extended_id).start()
            options.update(interface="virtual", channel=channel)
        return CanTransport(**options)

    def _close_transport(self) -> None:
        if self.transport is not None:
            self.transport.close()


class _InjectedFault(Exception):
    fault = "injected"



def kinova_driver(**options) -> KinovaDriver:
    """The `kinova` backend of the registry: the driver from the flat `[kinova]` keys."""
    return KinovaDriver(KinovaConfig.from_options(**options))
