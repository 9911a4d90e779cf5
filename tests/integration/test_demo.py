"""Smoke test of the demo's pieces (controller/experiments) with a tiny budget: the scenes' promises, the
simulated teacher's variation, one demonstration recorded in the simulator and scored, and the scoring maths.
The whole `wmra demo` takes minutes and is run by `make demo`, not here."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from controller import safety
from controller.config import load_config
from controller.experiments import following, scenes, scoring, teacher
from controller.keypoints import follow_trajectory
from drivers.jaco.limits import HOME_RAD, arm_info


@pytest.mark.parametrize("scene", list(scenes.EXPERIMENTS.values()), ids=lambda s: s.name)
def test_scene_new_spot_is_new_and_on_the_table(scene):
    scenes.check_scene(scene)
    assert min(scenes.new_spot_distances_m(scene)) >= 0.10
    assert scene.n_demos == (6 if scene.name == "drinking" else 8)
    objects = scenes.object_poses_base(scene, scene.demo_spots_xy_m[0])
    assert set(objects) == set(scene.objects)
    # The bottle stands on the table: its base-frame height is the table's, whatever the arm's mounting.
    table_z = scenes.point_world_to_base(scene, np.array([0.4, 0.0, scene.layout.table_height_m]))[2]
    assert objects["bottle"][2] == pytest.approx(table_z, abs=1e-9)


def test_scene_rejects_a_new_spot_too_close():
    import dataclasses
    bad = dataclasses.replace(scenes.DRINKING, new_spot_xy_m=(scenes.DRINKING.demo_spots_xy_m[0][0] + 0.05,
                                                              scenes.DRINKING.demo_spots_xy_m[0][1]))
    with pytest.raises(ValueError, match="new spot"):
        scenes.check_scene(bad)


def _profile():
    config = load_config(None)
    return safety.limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1),
                                     config.settings.control.rate_hz)


def _labels_in_order(keypoints) -> list[str]:
    return list(dict.fromkeys(k.label for k in keypoints))


@pytest.mark.parametrize("scene", list(scenes.EXPERIMENTS.values()), ids=lambda s: s.name)
def test_teacher_varies_like_a_person_within_the_safety_profile(scene):
    spot = scene.demo_spots_xy_m[0]
    a = teacher.teacher_keypoints(scene, spot, np.random.default_rng(1))
    b = teacher.teacher_keypoints(scene, spot, np.random.default_rng(2))
    assert _labels_in_order(a) == list(scene.phases)
    low, high = teacher.SPEED_RANGE
    for k in a + b:
        assert teacher.CONTACT_SPEED * low - 1e-9 <= k.speed <= 1.0
    assert any(k.through for k in a) and any(k.straight for k in a)
    # The via points of two demonstrations at the same spot differ by centimetres (never exact copies).
    assert max(np.linalg.norm(ka.pose[:3] - kb.pose[:3]) for ka, kb in zip(a, b)) >= 0.02
    # The service's follow plans it within the default profile; the arm stops only at the ends of phases.
    limits = _profile()
    tr = follow_trajectory(a, HOME_RAD, 0.0, limits, 1.0, "t", mouth_m=scenes.object_poses_base(
        scene, spot)["mouth"][:3] if "mouth" in scene.objects else None)
    assert 30.0 <= tr.t_s[-1] <= 120.0
    assert list(dict.fromkeys(tr.label[1:])) == list(scene.phases)
    assert np.all(np.abs(tr.dq_rad_s) <= limits.speed_rad_s + 1e-9)
    hand = np.linalg.norm(np.diff(tr.ee_position_m, axis=0), axis=1) / limits.dt_s
    assert hand.max() <= limits.ee_speed_m_s
    still = np.flatnonzero(np.max(np.abs(tr.dq_rad_s), axis=1) == 0.0)
    passed = [i for i, k in enumerate(a) if k.through]
    for i in passed:   # no stop where a via point is passed: the joints keep moving near it
        near = np.argmin(np.linalg.norm(tr.ee_position_m - a[i].pose[:3], axis=1))
        assert near not in still and np.max(np.abs(tr.dq_rad_s[near])) > 0.01


def test_one_drinking_demonstration_on_the_services_key_point_path(tmp_path, caplog):
    from learning.demonstrations import read_demonstration, resample

    scene = scenes.DRINKING
    spot = scene.demo_spots_xy_m[0]
    keypoints = teacher.teacher_keypoints(scene, spot, np.random.default_rng(7))
    loop_log = logging.getLogger("wmra.loop")
    level = loop_log.level
    with caplog.at_level(logging.INFO):
        recorded = following.record_demonstration(scene, spot, keypoints, tmp_path / "d.csv", "1")
    # the teacher's recording keeps its mode changes and the recorder's close to itself, and leaves the levels
    assert not [r for r in caplog.records if r.name in ("wmra.loop", "wmra.recorder") and r.levelno < logging.WARNING]
    assert loop_log.level == level
    outcome = recorded.outcome
    assert outcome["drank"], outcome
    assert outcome["success"], outcome
    demo = read_demonstration(tmp_path / "d.csv")
    assert demo.task == "drink water" and set(demo.objects) == {"bottle", "mouth"}
    assert demo.meta["recorded_by"] == "wmra keypoints follow"
    assert demo.phase is not None and list(dict.fromkeys(demo.phase)) == list(scene.phases)
    assert abs(resample(demo, 10.0).n_samples - 10 * recorded.duration_s) <= 2
    assert "q1" in demo.extra
    # what the arm did stays within the default safety profile (the filter's limits, with its tracking)
    limits = _profile()
    q = np.column_stack([demo.extra[f"q{i}"] for i in range(1, 7)])
    speed = np.abs(np.diff(q, axis=0)) / np.diff(demo.t)[:, None]
    assert np.all(speed <= limits.speed_rad_s * 1.05)


def test_matched_hamming_counts_after_the_best_matching():
    truth = [["a"] * 4 + ["b"] * 4 + ["c"] * 2]
    assert scoring.matched_hamming([[7] * 4 + [3] * 4 + [9] * 2], truth)["hamming"] == 0.0
    # One primitive used for two phases: only one of them can be matched.
    result = scoring.matched_hamming([[1] * 4 + [2] * 4 + [1] * 2], truth)
    assert result["hamming"] == pytest.approx(0.2)
    with pytest.raises(ValueError):
        scoring.matched_hamming([[1, 2]], [["a"]])


def test_boundary_agreement():
    pred = [[0, 0, 0, 1, 1, 1, 2, 2]]
    truth = [["a", "a", "a", "a", "b", "b", "b", "b"]]
    r = scoring.boundary_agreement(pred, truth, rate_hz=10.0, tolerance_s=0.15)
    assert r["boundary_recall"] == 1.0 and r["boundary_precision"] == 0.5
    assert math.isfinite(r["tolerance_s"])


def test_purity_counts_segments_inside_one_phase():
    truth = [["a"] * 10 + ["b"] * 10]
    assert scoring.purity([[0] * 10 + [1] * 10], truth) == 1.0
    # a segment across the phase change (10 of 12 samples in "a": under 90%) and a pure one
    assert scoring.purity([[0] * 12 + [1] * 8], truth) == 0.5
    assert scoring.purity([[0] * 11 + [1] * 9], truth) == 1.0   # 10 of 11: pure
    assert scoring.purity([[0] * 20], truth) == 0.0


def test_moving_orders_leave_out_still_segments_and_merge_repeats():
    positions = np.zeros((12, 3))
    positions[0:4, 0] = np.linspace(0.0, 0.05, 4)          # segment 0 moves 5 cm
    positions[4:, 0] = 0.05                                   # segment 1 is still (a pause)
    positions[8:, 1] = np.linspace(0.0, 0.004, 4)             # segment 2 moves 4 mm only ...
    fingers = np.r_[np.zeros(10), 0.2, 0.5]                  # ... but closes the hand
    labels = [0] * 4 + [1] * 4 + [0] * 2 + [2] * 2
    orders = scoring.moving_orders([labels], [positions], [fingers])
    assert orders == [(0, 2)]                                # the still 1 left out; 0 0 merged
    assert scoring.order_agreement([(0, 2), (0, 2), (1,)]) == (pytest.approx(0.667, abs=1e-3), [0, 2])


def test_path_distance_aligns_paths_that_differ_in_timing_only():
    s = np.linspace(0.0, 1.0, 200)
    reference = np.c_[np.cos(s), np.sin(s), s]
    slower = np.c_[np.cos(s ** 2), np.sin(s ** 2), s ** 2]    # the same path, another speed profile
    assert scoring.path_distance(slower, reference)["mean_m"] < 0.003
    line = np.c_[s, np.zeros_like(s), np.zeros_like(s)]
    offset = scoring.path_distance(line + [0.0, 0.05, 0.0], line)   # 5 cm beside it: no alignment does better
    assert offset["mean_m"] == pytest.approx(0.05, abs=1e-6) and offset["max_m"] == pytest.approx(0.05, abs=1e-6)


@pytest.mark.parametrize("scene", list(scenes.EXPERIMENTS.values()), ids=lambda s: s.name)
def test_the_nominal_teacher_has_no_scatter_no_pause_and_nominal_speeds(scene):
    spot = scene.demo_spots_xy_m[0]
    a = teacher.teacher_keypoints(scene, spot, teacher.NominalDraws())
    b = teacher.teacher_keypoints(scene, spot, teacher.NominalDraws())
    assert [k.pose.tolist() for k in a] == [k.pose.tolist() for k in b]
    nominal_speed = sum(teacher.SPEED_RANGE) / 2
    assert {round(k.speed, 9) for k in a} <= {round(f * nominal_speed, 9) for f in (1.0, teacher.CONTACT_SPEED)} | {1.0}
    random = teacher.teacher_keypoints(scene, spot, np.random.default_rng(3))
    assert sum(k.hold_s for k in a) <= sum(k.hold_s for k in random) + 1.0   # no chance pauses, nominal holds


def test_results_table_puts_this_run_beside_the_paper():
    from controller.experiments.report import results_table

    summary = {"tasks": {"drink water": {"n_demos": 6, "demos_succeeded_in_sim": 6, "n_segments": [5] * 6,
                                         "n_primitives": 3, "repeated_primitives": [0], "hamming": 0.1,
                                         "boundary_recall": 1.0, "boundary_precision": 1.0,
                                         "replay_success": False, "distances": {"error": "no library"}}},
               "settings": {"chains": 2, "iterations": 3}, "wall_time_s": 1.0}
    table = results_table(summary)
    assert "5 in every demonstration" in table          # the paper's figure
    assert "[5, 5, 5, 5, 5, 5]" in table                 # this run's
    assert "failure (not replayed: no library)" in table
    assert "2 x 3" in table


@pytest.mark.parametrize("name,spot", [("drinking", 1), ("drinking", 4), ("pouring", 3), ("pouring", 5)])
def test_the_simulated_arm_perceives_the_objects_as_the_demo_records_them(name, spot):
    """One definition of the scenes: arranged as the demo arranges them, the simulated arm's perception (what
    `wmra serve --scene` plans with) reports the objects as the demonstrations record them."""
    from drivers.sim.driver import SimDriver
    from scipy.spatial.transform import Rotation

    scene = scenes.scene_named(name)
    xy = scenes.spot_xy_m(scene, spot)
    d = SimDriver(clock="batch", scene=name)
    d.connect()
    try:
        scenes.arrange_world(d.world, scene, xy)
        d.advance(0.2)
        perceived = {k: v for k, v in d.object_poses().items() if k in scene.objects}
    finally:
        d.disconnect()
    recorded = scenes.object_poses_base(scene, xy)
    assert sorted(perceived) == sorted(recorded) == sorted(scene.objects)
    for k in recorded:
        assert np.linalg.norm(perceived[k][:3] - recorded[k][:3]) < 0.003, k
        assert (Rotation.from_quat(perceived[k][3:]).inv() * Rotation.from_quat(recorded[k][3:])).magnitude() < 0.02, k
    with pytest.raises(ValueError, match=r"spots 1\.\.4 \(4: the new spot\), got 5"):
        scenes.spot_xy_m(scenes.scene_named("drinking"), 5)
