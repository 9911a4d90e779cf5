"""The simulated room (drivers.sim.world) in real pybullet: dimensions, frames, placing objects, the mouth, the
straw, tilt, the camera, and bad input."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.jaco.urdf import EE_LINK_NAME, ROBOT_NAME
from drivers.sim.driver import SimDriver
from drivers.sim.world import SCENES, object_tilt_rad, scene_layout

UPRIGHT = [0.0, 0.0, 0.0, 1.0]


def ee_link_position_world(p) -> tuple[float, float, float]:
    """Where pybullet has the arm's end-effector link, world frame: arm and link found by name, not by the driver."""
    arms = [b for b in map(p.getBodyUniqueId, range(p.getNumBodies())) if p.getBodyInfo(b)[1].decode() == ROBOT_NAME]
    assert len(arms) == 1
    links = [j for j in range(p.getNumJoints(arms[0])) if p.getJointInfo(arms[0], j)[12].decode() == EE_LINK_NAME]
    assert len(links) == 1
    return p.getLinkState(arms[0], links[0], computeForwardKinematics=True)[4]


@pytest.fixture(scope="module")
def sim():
    d = SimDriver(clock="batch")
    d.connect()
    yield d
    d.disconnect()


@pytest.fixture
def world(sim):
    w = sim.world
    lay = w.layout
    for name, xy in (("bottle", lay.bottle_xy_m), ("cup", lay.cup_xy_m)):
        w.place_on_table(name, *xy)
    w.set_mouth_position([*lay.mouth_spot_xy_m, lay.table_height_m + lay.mouth_above_table_m], "world")
    return w


def test_the_room_has_a_real_homes_dimensions(sim, world):
    lay = world.layout
    assert lay.table_height_m == 0.75
    assert 2 * lay.bottle_radius_m == pytest.approx(0.07) and lay.bottle_height_m == pytest.approx(0.22)
    assert 0.3 <= lay.bottle_mass_kg <= 0.5
    p = sim.physics
    assert p.getDynamicsInfo(world.body_id("bottle"), -1)[0] == pytest.approx(lay.bottle_mass_kg)
    # The bottle and the cup stand on the table top (object frame: the centre of the bottom face).
    sim.advance(0.3)
    for name in ("bottle", "cup"):
        pose = world.object_pose(name, "world")
        assert pose[2] == pytest.approx(lay.table_height_m, abs=2e-3) and world.object_on_table(name)
    # The mouth is 0.30 m above the marked spot; the straw sticks out 8 cm above the cap.
    np.testing.assert_allclose(world.mouth_position("world") - world.mouth_spot_position("world"), [0, 0, 0.30],
                               atol=1e-9)
    bottle = world.object_pose("bottle", "world")
    np.testing.assert_allclose(world.straw_tip_position("world"), bottle[:3] + [0, 0, 0.30], atol=2e-3)
    assert world.object_names() == ("bottle", "cup")


def test_poses_in_the_base_frame_are_the_world_poses_seen_from_the_arm(sim, world):
    base = np.array(world.layout.base_pose_world)
    r_base = Rotation.from_quat(base[3:])
    for name in world.object_names():
        pw = world.object_pose(name, "world")
        pb = world.object_pose(name)                 # the default frame is the arm's base
        np.testing.assert_allclose(pb[:3], r_base.inv().apply(pw[:3] - base[:3]), atol=1e-9)
        np.testing.assert_allclose(world.to_world(pb), pw, atol=1e-9)
    mouth_b = world.mouth_position()
    np.testing.assert_allclose(r_base.apply(mouth_b) + base[:3], world.mouth_position("world"), atol=1e-9)
    # The drinking scene's base stands on the table top: a standing bottle's bottom is at z = 0 in the base frame.
    assert world.object_pose("bottle")[2] == pytest.approx(0.0, abs=2e-3)
    # The end effector the driver reports is the same point pybullet's hand is at, seen from the base.
    state = sim.read_state()
    np.testing.assert_allclose(world.to_world(state.ee_pose)[:3], ee_link_position_world(sim.physics), atol=1e-9)


@pytest.mark.parametrize("frame", ["base", "world"])
def test_set_object_pose_places_it_and_it_stays(sim, world, frame):
    target = world.object_pose("bottle", frame)
    target[:2] += [0.05, -0.04]
    world.set_object_pose("bottle", target, frame)
    np.testing.assert_allclose(world.object_pose("bottle", frame), target, atol=1e-9)
    sim.advance(0.5)
    np.testing.assert_allclose(world.object_pose("bottle", frame)[:3], target[:3], atol=2e-3)


def test_tilt_and_straw_follow_the_bottle(sim, world):
    assert world.bottle_tilt_rad() == pytest.approx(0.0, abs=1e-3)
    lay = world.layout
    lying = Rotation.from_euler("y", 90, degrees=True).as_quat()
    world.set_object_pose("bottle", [0.5, 0.1, lay.table_height_m + lay.bottle_radius_m, *lying], "world")
    assert world.bottle_tilt_rad() == pytest.approx(math.pi / 2, abs=1e-6)
    # Lying along +x (its z axis turned onto world x), the straw tip is 0.30 m along +x from the bottom centre.
    np.testing.assert_allclose(world.straw_tip_position("world"),
                               [0.5 + 0.30, 0.1, lay.table_height_m + lay.bottle_radius_m], atol=1e-9)
    assert not world.object_on_table("bottle")
    assert object_tilt_rad(np.array([0, 0, 0, *Rotation.from_euler("x", 30, degrees=True).as_quat()])) == \
        pytest.approx(math.radians(30))


def test_a_bottle_left_beyond_the_table_edge_falls_to_the_floor(sim, world):
    lay = world.layout
    world.set_object_pose("bottle", [lay.table_size_x_m + 0.15, 0.0, lay.table_height_m + 0.01, *UPRIGHT], "world")
    sim.advance(1.0)
    assert world.object_pose("bottle", "world")[2] < 0.05


def test_the_mouth_can_move_and_its_mark_follows(world):
    world.set_mouth_position([0.15, 0.05, 1.10], "world")
    np.testing.assert_allclose(world.mouth_position("world"), [0.15, 0.05, 1.10], atol=1e-12)
    np.testing.assert_allclose(world.mouth_spot_position("world"), [0.15, 0.05, world.layout.table_height_m],
                               atol=1e-12)
    in_base = world.mouth_position("base")
    world.set_mouth_position(in_base, "base")
    np.testing.assert_allclose(world.mouth_position("world"), [0.15, 0.05, 1.10], atol=1e-9)


def test_the_camera_sees_the_bottle_at_its_distance(sim, world):
    sim.advance(0.2)
    bottle = world.object_pose("bottle", "world")
    centre = bottle[:3] + [0, 0, 0.11]
    eye = centre + [-0.6, 0.0, 0.0]
    image = world.camera_image(160, 120, eye=eye, target=centre, fov_deg=40)
    assert image.rgb.shape == (120, 160, 3) and image.rgb.dtype == np.uint8
    middle = (60, 80)
    assert image.body_ids[middle] == world.body_id("bottle")
    # The depth at the image centre is the distance to the bottle's near surface.
    assert image.depth_m[middle] == pytest.approx(0.6 - world.layout.bottle_radius_m, abs=0.01)
    # The default view (from behind the user's head) shows the table, the bottle and the cup.
    seen = set(np.unique(world.camera_image(160, 120).body_ids).tolist())
    assert {world.body_id("table"), world.body_id("bottle"), world.body_id("cup")} <= seen


def test_bad_input_is_refused_with_what_was_wrong(world):
    with pytest.raises(ValueError, match="no object 'plate'"):
        world.object_pose("plate")
    with pytest.raises(ValueError, match="7 finite numbers"):
        world.set_object_pose("bottle", [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="not a unit quaternion"):
        world.set_object_pose("bottle", [0.1, 0.2, 0.3, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="7 finite numbers"):
        world.set_object_pose("bottle", [0.1, 0.2, math.nan, 0, 0, 0, 1])
    with pytest.raises(ValueError, match="cannot place 'table'"):
        world.set_object_pose("table", [0, 0, 0, 0, 0, 0, 1])
    with pytest.raises(ValueError, match="frame must be one of"):
        world.object_pose("bottle", frame="camera")
    with pytest.raises(ValueError, match="3 finite numbers"):
        world.set_mouth_position([0.1, 0.2])
    with pytest.raises(ValueError, match="outside 8..2048"):
        world.camera_image(4, 4)


def test_scenes_place_the_arm_where_the_paper_did():
    drinking, pouring = SCENES["drinking"], SCENES["pouring"]
    # Drinking: on the table top, to the user's right (-y). Pouring: on the wheelchair, below the table top and
    # in front of its edge.
    assert drinking.base_pose_world[2] == drinking.table_height_m and drinking.base_pose_world[1] < 0
    assert 0.0 < drinking.base_pose_world[0] < drinking.table_size_x_m
    assert pouring.base_pose_world[2] < pouring.table_height_m and pouring.base_pose_world[0] < 0
    moved = scene_layout("pouring", [-0.2, -0.4, 0.6])
    assert moved.base_pose_world[:3] == (-0.2, -0.4, 0.6) and moved.base_pose_world[3:] == pouring.base_pose_world[3:]
    with pytest.raises(ValueError, match="scene 'kitchen' is unknown"):
        scene_layout("kitchen")
    with pytest.raises(ValueError, match="base_pose"):
        scene_layout("drinking", [0.0, 0.0])
    with pytest.raises(ValueError, match="unit quaternion"):
        scene_layout("drinking", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0])


def test_the_pouring_scene_reports_the_arm_from_its_wheelchair_mount():
    d = SimDriver(clock="batch", scene="pouring")
    d.connect()
    try:
        w = d.world
        base = np.array(w.layout.base_pose_world)
        # The table top is above the arm's base plane here: a bottle standing on it has z > 0 in the base frame.
        assert w.object_pose("bottle")[2] == pytest.approx(w.layout.table_height_m - base[2], abs=2e-3)
        state = d.read_state()
        np.testing.assert_allclose(w.to_world(state.ee_pose)[:3], ee_link_position_world(d.physics), atol=1e-9)
    finally:
        d.disconnect()
