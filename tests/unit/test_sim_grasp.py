"""Grasping in the simulated world: the enclosure rule on its own, then real pybullet runs in which the arm picks
the bottle up, carries it, tilts it and puts it down (the test reads where the bottle ended), and in which
closing the hand 5 cm from the bottle, or around nothing, holds nothing."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.base import ControlMode
from drivers.jaco.kinematics import solve_ik
from drivers.jaco.limits import HOME_RAD
from drivers.sim.driver import SimDriver
from drivers.sim.grasp import FingerContact, fingers_enclose

AXIS = np.array([0.0, 0.0, -1.0])          # a hand pointing down
# A grasp from above (the hand's three fingers stand 120 degrees apart, drivers.jaco.urdf): the hand's z axis
# down, turned 30 degrees about it to keep the wrist clear.
HAND_DOWN = Rotation.from_euler("x", math.pi) * Rotation.from_euler("z", math.radians(30))
BOTTLE_XY_BASE = np.array([0.35, -0.35])   # 0.5 m from the base, in front of the drinking scene's arm
GRASP_HEIGHT_M = 0.165                     # tool centre point above the bottle's bottom: fingers round its top


def contact(finger, azimuth_deg, force=5.0):
    a = math.radians(azimuth_deg)
    return FingerContact(finger, force, np.array([math.cos(a), math.sin(a), 0.0]))


@pytest.mark.parametrize("contacts, expected", [
    ([contact(0, 0), contact(1, 120), contact(2, 240)], True),     # all three round the bottle
    ([contact(0, 10), contact(1, 100), contact(2, 230)], True),    # a little off centre: gaps under 150 degrees
    ([contact(0, 0), contact(1, 120)], False),                     # caught between two fingers
    ([contact(0, 0), contact(1, 180)], False),                     # a two-finger pinch: the third is missing
    ([contact(0, 0), contact(1, 40), contact(2, 80)], False),      # three pushing from one side (a 280 degree gap)
    ([contact(0, 0), contact(0, 120), contact(0, 240)], False),    # one finger, however it touches
    ([contact(0, 0, 0.1), contact(1, 120, 0.1), contact(2, 240, 0.1)], False),  # touching, not pressing
    ([], False),
])
def test_the_enclosure_rule(contacts, expected):
    assert fingers_enclose(contacts, AXIS) is expected


def test_contacts_along_the_hand_axis_do_not_count_as_opposition():
    # A finger pressing on the cap from above and one from below oppose only along the hand axis: not a grip.
    up = FingerContact(0, 5.0, np.array([0.0, 0.0, 1.0]))
    down = FingerContact(1, 5.0, np.array([0.0, 0.0, -1.0]))
    side = contact(2, 90)
    assert not fingers_enclose([up, down, side], AXIS)


def hand_pose(tcp_base: np.ndarray, tilt: Rotation | None = None) -> np.ndarray:
    r = HAND_DOWN if tilt is None else tilt * HAND_DOWN
    return np.array([*tcp_base, *r.as_quat()])


def arm_above_bottle(tcp_offset=np.zeros(3)) -> tuple[SimDriver, np.ndarray]:
    """A batch sim with the bottle standing at BOTTLE_XY_BASE and the hand 10 cm above its grasp point (shifted
    by `tcp_offset`), fingers open. Returns the driver and the grasp point (base frame)."""
    grasp = np.array([*BOTTLE_XY_BASE, GRASP_HEIGHT_M]) + tcp_offset
    above = solve_ik(hand_pose(grasp + [0, 0, 0.10]), HOME_RAD)
    assert above.ok, above.detail
    d = SimDriver(clock="batch", start_q_rad=above.q_rad)
    d.connect()
    d.world.set_object_pose("bottle", [*BOTTLE_XY_BASE, 0.0, 0, 0, 0, 1])
    d.advance(0.2)
    return d, grasp


def move_hand(d: SimDriver, pose: np.ndarray, timeout_s: float = 20.0) -> None:
    """A joint-position motion to the IK solution of `pose` (from the current joints), waited for."""
    solution = solve_ik(pose, d.read_state().q_rad, restarts=0)
    assert solution.ok, solution.detail
    d.send_joint_position(solution.q_rad)
    t = 0.0
    while d.read_state().mode == ControlMode.JOINT_POSITION and t < timeout_s:
        d.advance(0.1)
        t += 0.1
    d.advance(0.2)                                  # the motors settle on the reference
    assert np.linalg.norm(d.read_state().ee_pose[:3] - pose[:3]) < 2e-3


def close_fingers(d: SimDriver, seconds: float = 1.5) -> None:
    d.send_fingers(np.ones(3))
    d.advance(seconds)


def test_pick_up_carry_tilt_pour_and_put_down_the_bottle():
    d, grasp = arm_above_bottle()
    w = d.world
    try:
        move_hand(d, hand_pose(grasp))
        assert w.object_on_table("bottle") and d.held_object is None   # the open hand slid round it
        close_fingers(d)
        assert d.held_object == "bottle"
        fingers = d.read_state().fingers
        assert np.all((fingers > 0.15) & (fingers < 0.5))             # stopped by the bottle, not closed

        move_hand(d, hand_pose(grasp + [0, 0, 0.15]))                  # pick up 15 cm
        bottle = w.object_pose("bottle")
        np.testing.assert_allclose(bottle[:3], [*BOTTLE_XY_BASE, 0.15], atol=0.01)

        carry = grasp + [0.10, 0.08, 0.15]
        move_hand(d, hand_pose(carry))                                 # carry it 13 cm sideways
        np.testing.assert_allclose(w.object_pose("bottle")[:2], BOTTLE_XY_BASE + [0.10, 0.08], atol=0.01)
        assert w.bottle_tilt_rad() < math.radians(3)

        tilt = Rotation.from_rotvec([-math.radians(40), 0.0, 0.0])    # tilt it 40 degrees, as when drinking
        straw_upright = w.straw_tip_position()
        move_hand(d, hand_pose(carry, tilt))
        assert d.held_object == "bottle"
        assert w.bottle_tilt_rad() == pytest.approx(math.radians(40), abs=math.radians(3))
        # The straw tip swung round the grip: it is 0.30 - 0.165 = 0.135 m from the tool centre point.
        assert np.linalg.norm(w.straw_tip_position() - straw_upright) == pytest.approx(
            2 * 0.135 * math.sin(math.radians(20)), abs=0.01)

        pour = Rotation.from_rotvec([-math.radians(100), 0.0, 0.0])   # past horizontal, as when pouring
        move_hand(d, hand_pose(carry, pour))
        assert d.held_object == "bottle"
        assert w.bottle_tilt_rad() == pytest.approx(math.radians(100), abs=math.radians(3))

        move_hand(d, hand_pose(carry))                                 # upright again: the grip did not creep
        np.testing.assert_allclose(w.object_pose("bottle")[:3], [*(BOTTLE_XY_BASE + [0.10, 0.08]), 0.15], atol=0.01)
        assert w.bottle_tilt_rad() < math.radians(3)
        put_down = grasp + [0.10, 0.08, 0.004]
        move_hand(d, hand_pose(put_down))
        d.send_fingers(np.zeros(3))
        d.advance(1.5)
        assert d.held_object is None
        move_hand(d, hand_pose(put_down + [0, 0, 0.10]))               # the hand leaves; the bottle stays
        d.advance(0.5)
        ended = w.object_pose("bottle")
        assert w.object_on_table("bottle")
        np.testing.assert_allclose(ended[:2], BOTTLE_XY_BASE + [0.10, 0.08], atol=0.015)
    finally:
        d.disconnect()


@pytest.mark.parametrize("direction_deg", [-30, 90, 180])
def test_closing_the_hand_5_cm_from_the_bottle_does_not_hold_it(direction_deg):
    # The hand comes down beside the bottle (its axis 5 cm from the bottle's) and closes: a finger may push or
    # pinch the bottle, but the fingers do not enclose it, so lifting the hand leaves it behind.
    away = 0.05 * np.array([math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg)), 0.0])
    d, grasp = arm_above_bottle(away)
    w = d.world
    try:
        move_hand(d, hand_pose(grasp))
        close_fingers(d)
        assert d.held_object is None
        move_hand(d, hand_pose(grasp + [0, 0, 0.15]))
        assert d.held_object is None
        bottle = w.object_pose("bottle", "world")
        assert bottle[2] < w.layout.table_height_m + 0.02                # still down there
        assert np.linalg.norm(w.object_pose("bottle")[:2] - BOTTLE_XY_BASE) < 0.08
    finally:
        d.disconnect()


def test_closing_round_nothing_closes_the_hand_fully_and_holds_nothing():
    d, grasp = arm_above_bottle()
    try:
        close_fingers(d, 2.0)
        assert d.held_object is None
        assert np.all(d.read_state().fingers > 0.95)
    finally:
        d.disconnect()


def test_opening_the_hand_lets_the_bottle_fall():
    d, grasp = arm_above_bottle()
    w = d.world
    try:
        move_hand(d, hand_pose(grasp))
        close_fingers(d)
        move_hand(d, hand_pose(grasp + [0, 0, 0.10]))
        assert w.object_pose("bottle")[2] == pytest.approx(0.10, abs=0.01)
        d.send_fingers(np.zeros(3))
        d.advance(1.0)
        assert d.held_object is None
        assert w.object_pose("bottle", "world")[2] < w.layout.table_height_m + 0.03   # it dropped
    finally:
        d.disconnect()


def test_set_object_pose_on_a_held_bottle_releases_it():
    d, grasp = arm_above_bottle()
    w = d.world
    try:
        move_hand(d, hand_pose(grasp))
        close_fingers(d)
        assert d.held_object == "bottle"
        w.set_object_pose("bottle", [0.5, 0.2, 0.0, 0, 0, 0, 1])
        assert d.held_object is None
        d.advance(0.5)
        np.testing.assert_allclose(w.object_pose("bottle")[:3], [0.5, 0.2, 0.0], atol=3e-3)
    finally:
        d.disconnect()
