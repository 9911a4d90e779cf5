"""The two experiments' scenes (seed paper, "Robot experiment", Figures 5 and 8), on the simulated room of
`drivers.sim.world` (its dimensions are the one source: a 0.75 m table, a 0.5 l bottle 7 cm wide and 22 cm tall
with a straw 8 cm above its cap, a cup 8 cm wide and 10 cm tall, the mouth 0.30 m above a marked spot).

World frame (drivers.sim.world): z up, origin on the floor below the middle of the table's near edge, the user
sitting at that edge facing +x. The table top spans x 0..0.80, y -0.60..0.60.

- Drinking (Figure 5): the arm stands on the table to the user's right (right-hand configuration), the mouth is
  0.30 m above spot 0 near the user's edge, the bottle starts at spots 1, 2, 3 (two demonstrations each) and is
  replayed from the new spot 4.
- Pouring (Figure 8): the arm is on the wheelchair, the cup stands at spot 0 (within easy reach, 0.38 m from the
  base), the bottle starts at spots 1..4 (two demonstrations each) and is replayed from the new spot 5.

Every new spot is at least `MIN_NEW_SPOT_DISTANCE_M` from every demonstrated one (checked by `check_scene`).

Object frames follow the world's convention (the centre of the bottom face, z along the object's axis). A
bottle is round, so its yaw is a convention of whoever reports its pose: here, as a perception client would, its
x axis points horizontally away from the arm's base (the direction a hand approaches it from). The cup keeps the
world's orientation; the mouth is a point (the identity orientation in the base frame), as the simulated arm's
perception reports it (`drivers.base.PerceivesObjects`), so that what the demo records and what `wmra serve
--scene` perceives are one definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.jaco.kinematics import pose_from_transform, transform_from_pose
from drivers.sim.world import SCENES, Layout

MIN_NEW_SPOT_DISTANCE_M = 0.10


@dataclass(frozen=True)
class ExperimentScene:
    """One experiment: where the arm is, where the objects are, what the teacher calls the phases."""

    name: str                                   # the sim scene ("drinking" or "pouring")
    task: str                                   # the task instruction, as the paper's user gives it
    phrases: tuple[str, ...]
    phases: tuple[str, ...]                     # the teacher's phase labels, in order
    demo_spots_xy_m: tuple[tuple[float, float], ...]   # bottle start spots, world frame
    demos_per_spot: int
    new_spot_xy_m: tuple[float, float]          # the replay's bottle spot, world frame
    objects: tuple[str, ...]                    # the objects the demonstration JSON records
    cup_xy_m: tuple[float, float] | None = None # where the cup stands (world frame), None: the sim's default

    @property
    def layout(self) -> Layout:
        return SCENES[self.name]

    @property
    def n_demos(self) -> int:
        return len(self.demo_spots_xy_m) * self.demos_per_spot

    def demo_spot_of(self, index: int) -> int:
        """0-based spot of the index-th demonstration (two in a row at each spot, as the paper did)."""
        return index // self.demos_per_spot


DRINKING = ExperimentScene(
    name="drinking",
    task="drink water",
    phrases=("drink", "i am thirsty", "water please"),
    phases=("reach", "grasp", "pick up", "move to mouth", "put down"),
    # Base at world (0.25, -0.35): the spots lie 0.42 .. 0.58 m from it, in front of the user.
    demo_spots_xy_m=((0.62, -0.15), (0.68, -0.40), (0.52, 0.05)),
    demos_per_spot=2,
    new_spot_xy_m=(0.76, -0.03),
    objects=("bottle", "mouth"),
)

POURING = ExperimentScene(
    name="pouring",
    task="pour water",
    phrases=("pour", "pour water", "fill the cup"),
    phases=("grasp", "pick up", "move to cup", "pour", "put down"),
    # Base on the wheelchair at world (-0.12, -0.38), 0.13 m below the table top; the cup at spot 0.
    demo_spots_xy_m=((0.22, -0.30), (0.34, -0.40), (0.28, -0.16), (0.40, -0.24)),
    cup_xy_m=(0.12, -0.08),
    demos_per_spot=2,
    new_spot_xy_m=(0.26, -0.52),
    objects=("bottle", "cup"),
)

EXPERIMENTS: dict[str, ExperimentScene] = {s.task: s for s in (DRINKING, POURING)}


# ----------------------------------------------------------------------------------------------- frames

def base_pose_world(scene: ExperimentScene) -> np.ndarray:
    return np.array(scene.layout.base_pose_world, dtype=float)


def world_to_base(scene: ExperimentScene, pose_world: np.ndarray) -> np.ndarray:
    """A world-frame pose `[x y z qx qy qz qw]` in the arm's base frame."""
    base = transform_from_pose(base_pose_world(scene))
    return pose_from_transform(np.linalg.inv(base) @ transform_from_pose(np.asarray(pose_world, dtype=float)))


def point_world_to_base(scene: ExperimentScene, point_world: np.ndarray) -> np.ndarray:
    return world_to_base(scene, np.array([*point_world, 0.0, 0.0, 0.0, 1.0]))[:3]


def yaw_quaternion(yaw_rad: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)])


def bottle_pose_world(scene: ExperimentScene, spot_xy_m: tuple[float, float]) -> np.ndarray:
    """The bottle standing on the table at a spot, its x axis pointing away from the arm's base (module
    docstring), in the world frame."""
    base = base_pose_world(scene)
    yaw = math.atan2(spot_xy_m[1] - base[1], spot_xy_m[0] - base[0])
    return np.array([spot_xy_m[0], spot_xy_m[1], scene.layout.table_height_m, *yaw_quaternion(yaw)])


def cup_pose_world(scene: ExperimentScene) -> np.ndarray:
    x, y = scene.cup_xy_m or scene.layout.cup_xy_m
    return np.array([x, y, scene.layout.table_height_m, 0.0, 0.0, 0.0, 1.0])


def mouth_position_world(scene: ExperimentScene) -> np.ndarray:
    x, y = scene.layout.mouth_spot_xy_m
    return np.array([x, y, scene.layout.table_height_m + scene.layout.mouth_above_table_m])


def object_poses_world(scene: ExperimentScene, spot_xy_m: tuple[float, float]) -> dict[str, np.ndarray]:
    """The poses of the scene's recorded objects with the bottle at a spot (world frame)."""
    poses = {"bottle": bottle_pose_world(scene, spot_xy_m)}
    if "cup" in scene.objects:
        poses["cup"] = cup_pose_world(scene)
    if "mouth" in scene.objects:
        poses["mouth"] = np.array([*mouth_position_world(scene), 0.0, 0.0, 0.0, 1.0])
    return poses


def object_poses_base(scene: ExperimentScene, spot_xy_m: tuple[float, float]) -> dict[str, np.ndarray]:
    """The same in the arm's base frame (the demonstration JSON's and the planner's frame); the mouth as a point."""
    poses = {name: world_to_base(scene, pose) for name, pose in object_poses_world(scene, spot_xy_m).items()}
    if "mouth" in poses:
        poses["mouth"] = np.array([*poses["mouth"][:3], 0.0, 0.0, 0.0, 1.0])
    return poses


def scene_named(name: str) -> ExperimentScene:
    scenes = {s.name: s for s in EXPERIMENTS.values()}
    if name not in scenes:
        raise ValueError(f"no scene {name!r}; the scenes are {', '.join(sorted(scenes))}")
    return scenes[name]


def arrange_world(world, scene: ExperimentScene, spot_xy_m: tuple[float, float]) -> None:
    """Put the scene's objects where the demo puts them, the bottle at a spot (a simulated world:
    `drivers.sim.world.World` or the simulator process's proxy of it)."""
    names = world.object_names()
    for name, pose in object_poses_world(scene, spot_xy_m).items():
        if name in names:
            world.set_object_pose(name, pose, frame="world")


def spot_xy_m(scene: ExperimentScene, spot: int) -> tuple[float, float]:
    """Spot `spot` of a scene, numbered as the demo names its demonstrations: 1 .. n the demonstrated spots, n + 1
    the new spot."""
    spots = (*scene.demo_spots_xy_m, scene.new_spot_xy_m)
    if not 1 <= spot <= len(spots):
        raise ValueError(f"scene {scene.name!r} has spots 1..{len(spots)} ({len(spots)}: the new spot), got {spot}")
    return spots[spot - 1]


# ----------------------------------------------------------------------------------------------- checks

def spot_distances_m(scene: ExperimentScene, spot_xy_m: tuple[float, float]) -> list[float]:
    """Distance of a spot (world x, y) from each demonstrated spot (m)."""
    new = np.asarray(spot_xy_m)
    return [float(np.linalg.norm(new - np.asarray(s))) for s in scene.demo_spots_xy_m]


def new_spot_distances_m(scene: ExperimentScene) -> list[float]:
    """Distance of the new spot from each demonstrated spot (m)."""
    return spot_distances_m(scene, scene.new_spot_xy_m)


def check_scene(scene: ExperimentScene) -> None:
    """The scene's promises: spots on the table, away from the cup, the new spot >= 10 cm from the others."""
    lay = scene.layout
    margin = lay.bottle_radius_m
    for label, (x, y) in [*((f"spot {i + 1}", s) for i, s in enumerate(scene.demo_spots_xy_m)),
                          ("new spot", scene.new_spot_xy_m)]:
        if not (margin <= x <= lay.table_size_x_m - margin and abs(y) <= lay.table_size_y_m / 2 - margin):
            raise ValueError(f"{scene.name}: {label} ({x}, {y}) is not on the table")
        if "cup" in scene.objects:
            gap = math.dist((x, y), scene.cup_xy_m or lay.cup_xy_m) - lay.cup_radius_m - lay.bottle_radius_m
            if gap < 0.05:
                raise ValueError(f"{scene.name}: {label} is {gap:.3f} m from the cup (needs 0.05 m)")
    nearest = min(new_spot_distances_m(scene))
    if nearest < MIN_NEW_SPOT_DISTANCE_M:
        raise ValueError(f"{scene.name}: the new spot is {nearest:.3f} m from a demonstrated one "
                         f"(needs {MIN_NEW_SPOT_DISTANCE_M} m)")
