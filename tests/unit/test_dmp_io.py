"""learning.dmp save/load: a versioned JSON file whose reload reproduces rollouts exactly."""

import json

import numpy as np
import pytest

from learning.dmp import DMP, CartesianDMP
from learning.dmp import io


def demo(n=500):
    t = np.linspace(0.0, 1.3, n)
    p = t / t[-1]
    u = p**3 * (10 - 15 * p + 6 * p**2)
    return t, np.stack([0.21 * u, -0.13 * np.sin(np.pi * u), 0.07 * u**2, 0.5 * u], axis=1)


def pose_demo(n=500):
    t, Y = demo(n)
    angle = 0.7 * Y[:, 3] / 0.5
    Q = np.stack([np.sin(angle / 2) * 0.6, np.zeros_like(angle), np.sin(angle / 2) * 0.8, np.cos(angle / 2)], axis=1)
    return t, np.concatenate([Y[:, :3], Q, Y[:, 3:]], axis=1)


@pytest.mark.parametrize("make, data", [(lambda: DMP(4, n_basis=30), demo),
                                        (lambda: CartesianDMP(n_extra=1), pose_demo)])
def test_reload_reproduces_rollouts_and_steps_exactly(tmp_path, make, data):
    dmp = make()
    dmp.fit(*data())
    path = tmp_path / "primitive.json"
    dmp.save(path)
    loaded = type(dmp).load(path)
    assert type(loaded) is type(dmp)
    for kwargs in [{}, {"tau": 3.1, "dt": 0.01}, {"goal": dmp.demo_goal * 0.9 + 0.01 * (type(dmp) is DMP)}]:
        if type(dmp) is CartesianDMP and "goal" in kwargs:
            kwargs = {"goal": np.r_[dmp.demo_goal[:3] + 0.05, dmp.demo_goal[3:]]}
        a, b = dmp.rollout(**kwargs), loaded.rollout(**kwargs)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    dmp.reset()
    loaded.reset()
    for _ in range(50):
        assert all(np.array_equal(x, y) for x, y in zip(dmp.step(0.01), loaded.step(0.01)))
    assert np.array_equal(loaded.fit_residual.rmse, dmp.fit_residual.rmse)
    assert loaded.fit_residual.channels == dmp.fit_residual.channels
    assert (loaded.K, loaded.D, loaded.n_basis, loaded.phase_stop_gain) == \
        (dmp.K, dmp.D, dmp.n_basis, dmp.phase_stop_gain)


def test_file_states_its_format_and_version(tmp_path):
    dmp = DMP(4, n_basis=20)
    dmp.fit(*demo())
    dmp.save(tmp_path / "a.json")
    document = json.loads((tmp_path / "a.json").read_text())
    assert document["format"] == "wmra.dmp" and document["format_version"] == io.FORMAT_VERSION == 4
    assert document["kind"] == "DMP" and document["n_dims"] == 4
    assert not list(tmp_path.glob(".*tmp"))


def edit(path, change):
    document = json.loads(path.read_text())
    change(document)
    path.write_text(json.dumps(document))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.update(format_version=5), "format_version 5, this wmra reads 1, 2, 3, 4"),
        (lambda d: d.update(format_version=True), "format_version True"),
        (lambda d: d.update(format="other"), "not a wmra.dmp file"),
        (lambda d: d.update(kind="CartesianDMP"), "holds a 'CartesianDMP'"),
        (lambda d: d.pop("weights"), "missing field 'weights'"),
        (lambda d: d.update(weights=[[1.0, 2.0]]), "weights: shape"),
        (lambda d: d["demo_goal"].__setitem__(0, "x"), "demo_goal"),
        (lambda d: d.update(demo_duration=-1.0), "demo_duration"),
        (lambda d: d.update(n_basis=1), "n_basis"),
    ],
)
def test_a_bad_file_is_refused_naming_the_file_and_field(tmp_path, change, message):
    dmp = DMP(4, n_basis=20)
    dmp.fit(*demo())
    path = tmp_path / "bad.json"
    dmp.save(path)
    edit(path, change)
    with pytest.raises(ValueError, match=message) as error:
        DMP.load(path)
    assert str(path) in str(error.value)


# Written by format version 1's code (LWR weights on its narrower basis functions) from a 1-D demonstration of
# 8 samples over 0.7 s, with n_basis=5; V1_ROLLOUT is that code's rollout(goal=[0.25], tau=0.9, dt=0.1).
V1_FILE = {
    "format": "wmra.dmp", "format_version": 1, "kind": "DMP", "n_dims": 1, "n_basis": 5, "K": 100.0, "D": 20.0,
    "phase_stop_gain": 2500.0,
    "weights": [[0.010837555368008307, -0.046798208942260534, 0.24574693639658418, 0.32898441898456016,
                 0.3042028848547854]],
    "demo_start": [0.0], "demo_goal": [0.2], "demo_duration": 0.7,
    "demo_time": [0.0, 0.09999999999999999, 0.19999999999999998, 0.3, 0.39999999999999997, 0.49999999999999994,
                  0.6, 0.7],
    "fit_residual": {"channels": ["y0"], "rmse": [[0.009113461278337686]], "forcing_rms": [0.014621410106434014]},
}
V1_ROLLOUT = [0.0, 0.016408962922523966, 0.06021139942887467, 0.10826873187655879, 0.1548229777410102,
              0.19790125843468961, 0.224946774942476, 0.2393972910903668, 0.24611712882712575, 0.24871899594319852]


def test_a_version_1_file_replays_exactly_as_before_and_is_saved_as_version_1(tmp_path):
    path = tmp_path / "old.json"
    path.write_text(json.dumps(V1_FILE))
    old = DMP.load(path)
    assert old.rollout(goal=[0.25], tau=0.9, dt=0.1)[1][:, 0].tolist() == V1_ROLLOUT
    assert json.loads(old.to_bytes()) == V1_FILE  # its weights mean nothing on today's basis
    # Refitted, it moves to today's basis and format.
    t = np.linspace(0.0, 0.7, 8)
    old.fit(t, 0.2 * (t / 0.7)[:, None] ** 2)
    assert json.loads(old.to_bytes())["format_version"] == io.FORMAT_VERSION == 4
    fresh = DMP(1, n_basis=5)
    fresh.fit(t, 0.2 * (t / 0.7)[:, None] ** 2)
    assert np.array_equal(old.rollout(dt=0.01)[1], fresh.rollout(dt=0.01)[1])


def test_unreadable_and_non_json_files(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        DMP.load(tmp_path / "missing.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        DMP.load(tmp_path / "junk.json")


def test_a_failed_save_keeps_the_old_file(tmp_path):
    dmp = DMP(4, n_basis=20)
    dmp.fit(*demo())
    path = tmp_path / "keep.json"
    dmp.save(path)
    before = path.read_text()
    with pytest.raises(TypeError):
        io.write(path, "DMP", {"weights": object()})
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.json"]


def test_bytes_are_the_file_and_bad_bytes_name_where_they_came_from(tmp_path):
    # The library stores a primitive's bytes in SQLite: they must be exactly what save() writes, and reading
    # them back must go through the same checks, with errors naming the record instead of a file.
    dmp = CartesianDMP(n_extra=1)
    dmp.fit(*pose_demo())
    dmp.save(tmp_path / "p.json")
    data = dmp.to_bytes()
    assert data == (tmp_path / "p.json").read_bytes()
    loaded = CartesianDMP.from_bytes(data, where="primitive 3")
    assert np.array_equal(loaded.rollout()[1], dmp.rollout()[1])
    with pytest.raises(ValueError, match="primitive 3: not JSON"):
        CartesianDMP.from_bytes(b"{not json", where="primitive 3")
    with pytest.raises(ValueError, match="primitive 3: not UTF-8"):
        CartesianDMP.from_bytes(b"\xff\xfe", where="primitive 3")
    with pytest.raises(ValueError, match="primitive 3: holds a 'CartesianDMP', expected a 'DMP'"):
        DMP.from_bytes(data, where="primitive 3")
    from learning.dmp.primitive import NotFittedError
    with pytest.raises(NotFittedError, match="no demonstration yet"):
        CartesianDMP(n_extra=1).to_bytes()


# Written by format version 2's code (no travel profile): a CartesianDMP fitted on 6 samples over 0.5 s with
# n_basis=4; V2_ROLLOUT is that code's rollout(goal=V2_GOAL, tau=0.8, dt=0.2), its positions.
V2_FILE = {
    "format": "wmra.dmp", "format_version": 2, "kind": "CartesianDMP", "n_extra": 1, "n_basis": 4, "K": 100.0,
    "D": 20.0, "phase_stop_gain": 2500.0,
    "weights": [[0.00642239326632239, -0.36768060047803325, -1.574138092793827, 1.4177777588550513],
                [-0.003211196633161195, 0.18384030023901662, 0.7870690463969136, -0.7088888794275257],
                [0.0, 0.0, 0.0, 0.0],
                [0.019267179798967176, -1.1030418014340997, -4.722414278381485, 4.253333276565172],
                [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                [0.025689573065289566, -1.470722401912133, -6.296552371175312, 5.6711110354202185]],
    "demo_start": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    "demo_goal": [0.1, -0.05, 0.0, 0.0, 0.0, 0.19866933079506122, 0.9800665778412416, 0.3], "demo_duration": 0.5,
    "demo_time": [0.0, 0.1, 0.2, 0.30000000000000004, 0.4, 0.5],
    "fit_residual": {"channels": ["x", "y", "z", "orientation", "extra0"],
                     "rmse": [[0.0066142810921505785, 0.0033071405460752892, 0.0, 0.02645712436860224,
                               0.019842843276451708]],
                     "forcing_rms": [0.01657733181517279, 0.008288665907586396, 0.0, 0.04973199544551837, 0.0, 0.0,
                                     0.06630932726069116]},
}
V2_GOAL = [0.2, 0.05, 0.1, 0.0, 0.0, 0.0, 1.0, 0.5]
V2_ROLLOUT = [[0.0, 0.0, 0.0], [0.044752660635771, 0.021349629046546, 0.029150639576288],
              [0.101665940704681, 0.055466799453692, 0.070866513204021],
              [0.151059402260342, 0.060263410530199, 0.090528741106913],
              [0.188918263968924, 0.05192553794628, 0.097589779953828]]


def test_a_version_2_pose_primitive_replays_as_before_without_a_travel_profile(tmp_path):
    old = CartesianDMP.from_bytes(json.dumps(V2_FILE).encode(), "v2")
    assert not np.any(old.travel_profile)
    np.testing.assert_allclose(old.rollout(goal=V2_GOAL, tau=0.8, dt=0.2)[1][:, :3], V2_ROLLOUT, atol=1e-14)
    assert json.loads(old.to_bytes()) == V2_FILE
    # Today's files carry the profile, and one without it is refused naming the field.
    fresh = CartesianDMP(n_extra=1)
    fresh.fit(*pose_demo())
    document = json.loads(fresh.to_bytes())
    assert document["format_version"] == 4 and len(document["travel_profile"]) == fresh.n_basis
    assert len(document["turn_profile"]) == fresh.n_basis and np.any(fresh.turn_profile)
    for name in ("travel_profile", "turn_profile"):
        broken = {k: v for k, v in document.items() if k != name}
        with pytest.raises(ValueError, match=f"here: missing field '{name}'"):
            CartesianDMP.from_bytes(json.dumps(broken).encode(), "here")


# Written by format version 3's code (a travel profile, no turn profile): a CartesianDMP fitted on 6 samples over
# 0.5 s turning 0.6 rad about z, n_basis=4; V3_ROLLOUT is that code's rollout(goal=V3_GOAL, tau=0.8, dt=0.2).
V3_FILE = {
    "format": "wmra.dmp", "format_version": 3, "kind": "CartesianDMP", "n_extra": 1, "n_basis": 4, "K": 100.0,
    "D": 20.0, "phase_stop_gain": 2500.0,
    "weights": [[2.1656740815245078e-12, -2.3480355566012772e-11, -3.76312122506653e-10, 1.1277737224148865e-09],
                [-1.0828370407622539e-12, 1.1740177783006386e-11, 1.881560612533265e-10, -5.638868612074433e-10],
                [0.0, 0.0, 0.0, 0.0],
                [0.036689353748704884, -0.6442992362641454, -1.4650540438496837, 5.16294310895835],
                [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                [0.07337870749740975, -1.2885984725282906, -2.9301080876993613, 10.32588621791668]],
    "travel_profile": [0.12229784582901625, -2.147664120880484, -4.883513479498955, 17.209810363194507],
    "demo_start": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    "demo_goal": [0.1, -0.05, 0.0, 0.0, 0.0, 0.2955202066613396, 0.9553364891256061, 0.3], "demo_duration": 0.5,
    "demo_time": [0.0, 0.1, 0.2, 0.30000000000000004, 0.4, 0.5],
    "fit_residual": {"channels": ["x", "y", "z", "orientation", "extra0"],
                     "rmse": [[0.004274979182741483, 0.0021374895913707417, 0.0, 0.025649875093673072,
                               0.012824937546836536]],
                     "forcing_rms": [0.0035138325722777145, 0.0017569162861388573, 0.0, 0.01054149771683313, 0.0, 0.0,
                                     0.021082995433666263]}}
V3_GOAL = [0.2, 0.05, 0.1, 0.0, 0.0, 0.5646424733950354, 0.8253356149096783, 0.5]
V3_ROLLOUT = [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
              [0.048878883208875, 0.01221972080237, 0.024439441604538, 0.0, 0.0, 0.160078564719275,
               0.987104276719242, 0.131619603966191],
              [0.098103324700111, 0.02452583117691, 0.04905166235131, 0.0, 0.0, 0.352044484950282,
               0.935983269410352, 0.288888013461973],
              [0.166336245531765, 0.041584061383896, 0.083168122766519, 0.0, 0.0, 0.497826278489288,
               0.867276770382734, 0.430561850513384],
              [0.200343832518237, 0.050085958127898, 0.100171916258011, 0.0, 0.0, 0.559087729716943,
               0.829108503442073, 0.495695308681689]]


def test_a_version_3_pose_primitive_replays_as_before_without_a_turn_profile():
    old = CartesianDMP.from_bytes(json.dumps(V3_FILE).encode(), "v3")
    assert not np.any(old.turn_profile) and np.any(old.travel_profile)
    np.testing.assert_allclose(old.rollout(goal=V3_GOAL, tau=0.8, dt=0.2)[1], V3_ROLLOUT, atol=1e-13)
    assert json.loads(old.to_bytes()) == V3_FILE
