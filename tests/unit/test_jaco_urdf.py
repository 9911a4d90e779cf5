"""The generated URDF, loaded in real pybullet (DIRECT), agrees with the DH forward kinematics."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from drivers.jaco import urdf
from drivers.jaco.kinematics import link_frames
from drivers.jaco.limits import JACO_LIMITS

pybullet = pytest.importorskip("pybullet")


@pytest.fixture(scope="module")
def urdf_path(tmp_path_factory):
    return urdf.write_urdf(tmp_path_factory.mktemp("jaco") / "jaco.urdf")


@pytest.fixture()
def arm(urdf_path, capfd):
    client = pybullet.connect(pybullet.DIRECT)
    capfd.readouterr()
    body = pybullet.loadURDF(str(urdf_path), useFixedBase=True, physicsClientId=client)
    load_output = capfd.readouterr()
    joints = {pybullet.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
              for j in range(pybullet.getNumJoints(body, physicsClientId=client))}
    links = {pybullet.getJointInfo(body, j, physicsClientId=client)[12].decode(): j for j in joints.values()}
    yield client, body, joints, links, load_output.out + load_output.err
    pybullet.disconnect(client)


def test_loads_without_warnings(arm):
    *_, load_output = arm
    assert "inertia" not in load_output.lower()
    assert "warning" not in load_output.lower()


def test_every_link_has_mass_and_inertia():
    root = ET.fromstring(urdf.urdf_text())
    links = root.findall("link")
    assert len(links) == 1 + 6 + 1 + 3
    for link in links:
        inertial = link.find("inertial")
        assert inertial is not None, link.get("name")
        assert float(inertial.find("mass").get("value")) > 0
        inertia = inertial.find("inertia")
        assert all(float(inertia.get(k)) > 0 for k in ("ixx", "iyy", "izz")), link.get("name")
    total = sum(float(link.find("inertial/mass").get("value")) for link in links)
    # REFERENCE.md's masses: 0.468 + 0.748 + 0.99 + 0.676 + 2 x 0.426 + 0.99 (hand) + 6 phalanges x 0.01
    assert total == pytest.approx(4.784, abs=1e-3)


def test_joint_names_types_and_limits(arm):
    client, body, joints, links, _ = arm
    assert set(urdf.ARM_JOINT_NAMES + urdf.FINGER_JOINT_NAMES) <= set(joints)
    assert urdf.EE_LINK_NAME in links
    for i, name in enumerate(urdf.ARM_JOINT_NAMES):
        info = pybullet.getJointInfo(body, joints[name], physicsClientId=client)
        assert info[2] == pybullet.JOINT_REVOLUTE
        assert info[11] == pytest.approx(JACO_LIMITS.speed_max_rad_s[i])
        if math.isfinite(JACO_LIMITS.lower_rad[i]):
            assert (info[8], info[9]) == pytest.approx((JACO_LIMITS.lower_rad[i], JACO_LIMITS.upper_rad[i]))
        else:
            assert info[8] > info[9]  # pybullet's mark of a joint without position limits
    for name in urdf.FINGER_JOINT_NAMES:
        info = pybullet.getJointInfo(body, joints[name], physicsClientId=client)
        assert info[2] == pybullet.JOINT_REVOLUTE
        assert (info[8], info[9]) == pytest.approx((0.0, urdf.FINGER_CLOSED_RAD))


def test_pybullet_link_frames_equal_forward_kinematics(arm):
    client, body, joints, links, _ = arm
    rng = np.random.default_rng(7)
    frame_links = [*urdf.ARM_LINK_NAMES, urdf.EE_LINK_NAME]
    worst_position, worst_rotation = 0.0, 0.0
    for q in rng.uniform(-2 * math.pi, 2 * math.pi, size=(100, 6)):
        for name, value in zip(urdf.ARM_JOINT_NAMES, q):
            pybullet.resetJointState(body, joints[name], value, physicsClientId=client)
        expected = link_frames(q)
        for i, link in enumerate(frame_links):
            state = pybullet.getLinkState(body, links[link], computeForwardKinematics=True, physicsClientId=client)
            rotation = np.array(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            worst_position = max(worst_position, float(np.linalg.norm(np.array(state[4]) - expected[i, :3, 3])))
            worst_rotation = max(worst_rotation, float(np.abs(rotation - expected[i, :3, :3]).max()))
    print(f"URDF vs FK over 100 configurations x 7 frames: worst position {worst_position:.2e} m, "
          f"worst rotation-matrix entry {worst_rotation:.2e}")
    assert worst_position < 1e-6
    assert worst_rotation < 1e-6


def _fingertips_in_ee_frame(client, body, joints, links, closure_rad):
    for name in urdf.FINGER_JOINT_NAMES:
        pybullet.resetJointState(body, joints[name], closure_rad, physicsClientId=client)
    ee = pybullet.getLinkState(body, links[urdf.EE_LINK_NAME], computeForwardKinematics=True,
                               physicsClientId=client)
    ee_rotation = np.array(pybullet.getMatrixFromQuaternion(ee[5])).reshape(3, 3)
    tips = []
    for link in urdf.FINGER_LINK_NAMES:
        state = pybullet.getLinkState(body, links[link], computeForwardKinematics=True, physicsClientId=client)
        rotation = np.array(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        tip = np.array(state[4]) + rotation @ np.array([0.0, 0.0, urdf.FINGER_LENGTH_M])
        tips.append(ee_rotation.T @ (tip - np.array(ee[4])))
    return np.array(tips)


def test_fingers_open_wide_and_close_towards_the_hand_axis(arm):
    client, body, joints, links, _ = arm
    radial = {closure: np.linalg.norm(_fingertips_in_ee_frame(client, body, joints, links, closure)[:, :2], axis=1)
              for closure in (0.0, urdf.FINGER_OPEN_SPLAY_RAD, urdf.FINGER_CLOSED_RAD)}
    assert np.all(radial[0.0] > 0.06)           # open: a 7 cm bottle passes between the fingertips
    np.testing.assert_allclose(radial[urdf.FINGER_OPEN_SPLAY_RAD], urdf.FINGER_BASE_RADIUS_M, atol=1e-9)
    assert np.all(radial[urdf.FINGER_CLOSED_RAD] < 0.035)  # closed past a 7 cm bottle's surface


def test_a_seven_centimetre_bottle_fits_the_open_hand_and_is_touched_when_closing(arm):
    """A cylinder 7 cm across, centred on the hand axis between the fingers: no finger touches it when open,
    every finger reaches it before the joints' closed limit."""
    client, body, joints, links, _ = arm
    ee = pybullet.getLinkState(body, links[urdf.EE_LINK_NAME], computeForwardKinematics=True, physicsClientId=client)
    bottle_shape = pybullet.createCollisionShape(pybullet.GEOM_CYLINDER, radius=0.035, height=0.2,
                                                 physicsClientId=client)
    # The bottle's axis along the hand axis (EE z), its centre 5 cm before the palm end.
    ee_rotation = np.array(pybullet.getMatrixFromQuaternion(ee[5])).reshape(3, 3)
    centre = np.array(ee[4]) + ee_rotation @ np.array([0.0, 0.0, urdf.FINGER_BASE_Z_M + 0.05 + 0.1])
    bottle = pybullet.createMultiBody(0, bottle_shape, basePosition=centre, baseOrientation=ee[5],
                                      physicsClientId=client)

    def clearance(closure):
        for name in urdf.FINGER_JOINT_NAMES:
            pybullet.resetJointState(body, joints[name], closure, physicsClientId=client)
        pybullet.performCollisionDetection(physicsClientId=client)
        return [min((p[8] for p in pybullet.getClosestPoints(body, bottle, 0.2, linkIndexA=links[link],
                                                             physicsClientId=client)), default=np.inf)
                for link in urdf.FINGER_LINK_NAMES]

    assert min(clearance(0.0)) > 0.005
    assert max(clearance(urdf.FINGER_CLOSED_RAD)) < 0.0
