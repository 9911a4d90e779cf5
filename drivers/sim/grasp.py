"""Grasping in the simulated hand: an object is held only while the fingers really enclose it.

The fingers are position-controlled joints with the hand's limited effort, so they stop where they meet an
object and push it like real fingers. Friction alone lifts the bottle but lets it creep in the grip (5.5 cm and
12 degrees off after a 100 degree tilt and back, measured with the constraint disabled), so once the fingers
enclose an object the grasp fixes it to the hand with a pybullet constraint, and lets go as soon as the fingers
are told to open or stop touching it.

"Enclose" means all of this, checked every control period from pybullet's contact points:
- the fingers are being closed (their target is above GRASP_MIN_TARGET and they are not being opened);
- every finger of the hand touches the object, each pressing with at least GRASP_MIN_FINGER_FORCE_N;
- the contacts surround the object: seen along the hand's axis, the directions of their normals leave no gap
  wider than GRASP_MAX_GAP_DEG (a planar force-closure test: no half-plane holds all the pushes, so together
  they can resist a pull in any direction across the hand). The JACO's three fingers close 120 degrees apart
  round a bottle in the hand; a bottle caught between two fingers, or pushed by one, leaves a gap of 240 degrees
  or more.
Closing the hand next to an object, pinching its edge, or brushing it with one finger therefore never holds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRASP_MIN_TARGET = 0.15
GRASP_MIN_FINGER_FORCE_N = 0.5
GRASP_MAX_GAP_DEG = 150.0
GRASP_MAX_FORCE_N = 60.0          # the constraint slips above this (a heavy knock tears the object out)
RELEASE_AFTER_NO_CONTACT_S = 0.05


@dataclass(frozen=True)
class FingerContact:
    finger: int
    normal_force_n: float
    normal_on_object: np.ndarray    # unit vector, world frame, from the object towards the finger


def fingers_enclose(contacts: list[FingerContact], hand_axis_world: np.ndarray, n_fingers: int = 3) -> bool:
    """The enclosure test of the module docstring, on the contacts of one object with the hand's fingers."""
    pressing = [c for c in contacts if c.normal_force_n >= GRASP_MIN_FINGER_FORCE_N]
    if len({c.finger for c in pressing}) < n_fingers:
        return False
    axis = np.asarray(hand_axis_world, dtype=float)
    axis = axis / np.linalg.norm(axis)
    # Two directions across the axis, to measure each contact normal's angle round it.
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angles = []
    for c in pressing:
        n = c.normal_on_object - np.dot(c.normal_on_object, axis) * axis
        if np.linalg.norm(n) > 1e-6:
            angles.append(math.atan2(float(np.dot(n, v)), float(np.dot(n, u))))
    if len(angles) < 2:
        return False
    angles.sort()
    gaps = np.diff(angles + [angles[0] + 2.0 * math.pi])
    return bool(np.max(gaps) < math.radians(GRASP_MAX_GAP_DEG))


class Grasp:
    """Watches the hand and the world's movable objects, and holds at most one object at a time."""

    def __init__(self, client, arm_body: int, hand_link: int, finger_links: tuple[int, ...], hand_axis_link: int,
                 objects: dict[str, int]) -> None:
        self._p = client
        self._arm = arm_body
        self._hand_link = hand_link
        self._finger_links = finger_links
        self._axis_link = hand_axis_link     # a link whose +z is the approach direction (the end effector)
        self._objects = dict(objects)
        self._n_fingers = len(finger_links)
        self._constraint = -1
        self.held: str | None = None
        self._no_contact_s = 0.0

    def contacts(self, name: str) -> list[FingerContact]:
        body = self._objects[name]
        found = []
        for finger, link in enumerate(self._finger_links):
            for point in self._p.getContactPoints(bodyA=self._arm, bodyB=body, linkIndexA=link):
                # point[7] is the contact normal on B (the object), pointing towards A (the finger).
                found.append(FingerContact(finger, float(point[9]), np.asarray(point[7], dtype=float)))
        return found

    def _hand_axis(self) -> np.ndarray:
        orn = self._p.getLinkState(self._arm, self._axis_link, computeForwardKinematics=True)[5]
        return np.asarray(self._p.getMatrixFromQuaternion(orn), dtype=float).reshape(3, 3)[:, 2]

    def update(self, closing: bool, dt_s: float) -> None:
        """Once per control period, after physics: attach or release. `closing`: the fingers are commanded closed
        (target above GRASP_MIN_TARGET and not being opened)."""
        if self.held is not None:
            touching = bool(self.contacts(self.held))
            self._no_contact_s = 0.0 if touching else self._no_contact_s + dt_s
            if not closing or self._no_contact_s > RELEASE_AFTER_NO_CONTACT_S:
                self.release()
            return
        if not closing:
            return
        axis = self._hand_axis()
        for name in self._objects:
            if fingers_enclose(self.contacts(name), axis, self._n_fingers):
                self._attach(name)
                return

    def _attach(self, name: str) -> None:
        p = self._p
        body = self._objects[name]
        hand = p.getLinkState(self._arm, self._hand_link, computeForwardKinematics=True)
        hand_pos, hand_orn = hand[0], hand[1]             # the link's centre-of-mass frame, as constraints want
        obj_pos, obj_orn = p.getBasePositionAndOrientation(body)
        inv_pos, inv_orn = p.invertTransform(hand_pos, hand_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        self._constraint = p.createConstraint(self._arm, self._hand_link, body, -1, p.JOINT_FIXED, [0, 0, 0],
                                              rel_pos, [0, 0, 0], rel_orn, [0, 0, 0, 1])
        p.changeConstraint(self._constraint, maxForce=GRASP_MAX_FORCE_N)
        self.held = name
        self._no_contact_s = 0.0

    def release(self) -> None:
        if self._constraint >= 0:
            self._p.removeConstraint(self._constraint)
        self._constraint = -1
        self.held = None

    def release_object(self, name: str) -> None:
        """Let go of `name` if it is the held object (before the world teleports it)."""
        if self.held == name:
            self.release()
