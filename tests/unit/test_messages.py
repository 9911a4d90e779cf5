"""The zenoh payload schemas, keys and session configuration: every field's validation, and the loopback rule."""

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest

from controller.api import messages as msg
from controller.api.keys import ArmKeys, check_name
from controller.api.session import RemoteAccess, SessionSettings, config_dict, settings_from_config, zenoh_config
from controller.config import load_config

NOW = 1_700_000_000.0


def joystick(**fields):
    return json.dumps({"v": 1, "linear": [0.01, 0, 0], "angular": [0, 0, 0], "fingers": 0.0, **fields}).encode()


def test_joystick_round_trip_and_extra_fields_ignored():
    cmd = msg.JoystickCommand(np.array([0.05, 0, -0.02]), np.array([0, 0.1, 0]), 0.5, NOW, "pad-1")
    back = msg.parse_joystick(cmd.encode(), NOW + 0.01)
    assert np.allclose(back.linear_m_s, cmd.linear_m_s) and np.allclose(back.angular_rad_s, cmd.angular_rad_s)
    assert back.fingers_1_s == 0.5 and back.client == "pad-1" and back.t == NOW
    extra = msg.parse_joystick(joystick(colour="blue", nested={"a": 1}), NOW)
    assert np.allclose(extra.linear_m_s, [0.01, 0, 0])


@pytest.mark.parametrize("payload,message", [
    (b"", "not a UTF-8 JSON object"),
    (b"\xff\xfe", "not a UTF-8 JSON object"),
    (b"[1, 2]", "must be a JSON object"),
    (b'{"linear": [0, 0, 0]}', "missing field 'v'"),
    (b'{"v": 2, "linear": [0, 0, 0]}', "version 1"),
    (b'{"v": "1", "linear": [0, 0, 0]}', "field 'v'"),
    (b'{"v": true, "linear": [0, 0, 0]}', "field 'v'"),
    (b'{"v": 1}', "needs at least one of"),
    (b'{"v": 1, "linear": [0, 0]}', "'linear' must be a list of 3 numbers"),
    (b'{"v": 1, "linear": [0, "a", 0]}', "'linear'[1] must be a number"),
    (b'{"v": 1, "linear": [0, true, 0]}', "'linear'[1] must be a number"),
    (b'{"v": 1, "linear": [NaN, 0, 0]}', "non-finite"),
    (b'{"v": 1, "linear": [Infinity, 0, 0]}', "non-finite"),
    (b'{"v": 1, "linear": [1e400, 0, 0]}', "non-finite"),
    (b'{"v": 1, "linear": [2.0, 0, 0]}', "out of range"),
    (b'{"v": 1, "angular": [0, 0, 7.0]}', "out of range"),
    (b'{"v": 1, "fingers": 3}', "out of range"),
    (b'{"v": 1, "fingers": "close"}', "'fingers' must be a number"),
    (b'{"v": 1, "linear": [0, 0, 0], "client": 5}', "'client'"),
])
def test_bad_joystick_payloads_name_the_problem(payload, message):
    with pytest.raises(msg.MessageError) as e:
        msg.parse_joystick(payload, NOW)
    assert message in str(e.value)


def test_stale_and_future_joystick_messages_are_refused():
    with pytest.raises(msg.MessageError, match="stale"):
        msg.parse_joystick(joystick(t=NOW - 0.25), NOW)
    with pytest.raises(msg.MessageError, match="future"):
        msg.parse_joystick(joystick(t=NOW + 1.0), NOW)
    assert msg.parse_joystick(joystick(t=NOW - 0.1), NOW).t == NOW - 0.1
    assert msg.parse_joystick(joystick(), NOW).t is None  # t is optional


def test_oversized_and_deeply_nested_payloads_are_refused():
    with pytest.raises(msg.MessageError, match="exceeds"):
        msg.decode(b" " * (msg.MAX_PAYLOAD_BYTES + 1), "x")
    with pytest.raises(msg.MessageError):
        msg.decode(b"[" * 60000, "x")


def test_objects_round_trip_normalises_and_refuses_bad_poses():
    poses = {"bottle": np.array([0.4, 0.1, 0.0, 0, 0, 0, 1.0]), "mouth": np.array([0.1, -0.4, 0.5, 0, 0, 0.6, 0.8])}
    back = msg.parse_objects(msg.ObjectsMessage(poses).encode())
    assert set(back.objects) == {"bottle", "mouth"} and np.allclose(back.objects["mouth"], poses["mouth"])
    slightly = msg.parse_objects(b'{"v": 1, "objects": {"cup": [0, 0, 0, 0, 0, 0, 1.005]}}')
    assert np.isclose(np.linalg.norm(slightly.objects["cup"][3:]), 1.0)
    for bad, message in [(b'{"v": 1}', "missing field 'objects'"),
                         (b'{"v": 1, "objects": [1]}', "must be an object"),
                         (b'{"v": 1, "objects": {"cup": [0, 0, 0, 0, 0, 0]}}', "list of 7 numbers"),
                         (b'{"v": 1, "objects": {"cup": [0, 0, 0, 0, 0, 0, 2]}}', "norm"),
                         (b'{"v": 1, "objects": {"cup": [99, 0, 0, 0, 0, 0, 1]}}', "from the arm's base")]:
        with pytest.raises(msg.MessageError, match=message):
            msg.parse_objects(bad)


def test_state_round_trip_and_nan_never_encoded():
    s = msg.StateMessage(t=NOW, seq=3, mode="idle", q=[0.0] * 6, dq=[0.0] * 6, pose=[0, 0, 0, 0, 0, 0, 1.0],
                         fingers=[0.0] * 3, faults=["x"], cmd=[0.0] * 6, sent=[0.0] * 6, limits=["ee_speed"])
    back = msg.parse_state(s.encode())
    assert back == s and "tau" not in json.loads(s.encode())   # an arm without torque readings: no field
    with_tau = msg.StateMessage(**{**s.__dict__, "tau": [0.5, -3.5, 6.5, -1.5, -0.25, 0.0]})
    assert msg.parse_state(with_tau.encode()).tau == [0.5, -3.5, 6.5, -1.5, -0.25, 0.0]
    with pytest.raises(msg.MessageError, match="field 'tau'"):
        msg.parse_state(json.dumps({**json.loads(with_tau.encode()), "tau": [1.0, 2.0]}).encode())
    data = json.loads(s.encode())
    for key in ("v", "t", "seq", "mode", "q", "dq", "pose", "fingers", "task", "primitive", "faults"):
        assert key in data
    with pytest.raises(ValueError):
        msg.StateMessage(t=math.nan, seq=0, mode="idle", q=[], dq=[], pose=[], fingers=[]).encode()
    with pytest.raises(msg.MessageError, match="unknown mode"):
        msg.parse_state(json.dumps({**data, "mode": "dancing"}).encode())


def test_task_and_record_requests():
    req = msg.parse_task_request(msg.TaskRequest(" drink water ").encode())
    assert req.instruction == "drink water" and req.objects == {}
    with_objects = msg.TaskRequest("pour", {"cup": np.array([0.5, 0, 0, 0, 0, 0, 1.0])})
    assert "cup" in msg.parse_task_request(with_objects.encode()).objects
    for bad in (b'{"v": 1}', b'{"v": 1, "instruction": ""}', b'{"v": 1, "instruction": 3}',
                b'{"v": 1, "instruction": "' + b"x" * 300 + b'"}'):
        with pytest.raises(msg.MessageError):
            msg.parse_task_request(bad)
    start = msg.parse_record_request(msg.RecordRequest("start", "drink water", ("drink",)).encode())
    assert start.task == "drink water" and start.phrases == ("drink",)
    assert msg.parse_record_request(b'{"v": 1, "action": "stop"}').action == "stop"
    with pytest.raises(msg.MessageError, match="one of start, stop"):
        msg.parse_record_request(b'{"v": 1, "action": "pause"}')
    with pytest.raises(msg.MessageError, match="'task'"):
        msg.parse_record_request(b'{"v": 1, "action": "start"}')


def test_replies():
    ok = msg.parse_reply(msg.reply_ok(run="abc"))
    assert ok == {"v": 1, "ok": True, "run": "abc"}
    err = msg.parse_reply(msg.reply_error("no such task"))
    assert err["ok"] is False and err["error"] == "no such task"
    assert msg.parse_empty_request(None, "srv/status") == {"v": 1}
    with pytest.raises(msg.MessageError):
        msg.parse_empty_request(b"garbage", "srv/status")


def test_keys():
    k = ArmKeys("jaco")
    assert k.state == "wmra/jaco/state" and k.joystick == "wmra/jaco/cmd/joystick"
    assert k.stop == "wmra/jaco/cmd/stop" and k.estop == "wmra/jaco/cmd/estop"
    assert k.objects == "wmra/jaco/objects" and k.events == "wmra/jaco/events"
    assert [k.srv(n) for n in ("resume", "task", "record", "tasks", "status")] == [
        f"wmra/jaco/srv/{n}" for n in ("resume", "task", "record", "tasks", "status")]
    assert k.client_token("pad-1") == "wmra/jaco/clients/pad-1" and k.client_id_of("wmra/jaco/clients/pad-1") == "pad-1"
    assert ArmKeys("left_arm").state == "wmra/left_arm/state"
    for bad in ("", "a/b", "*", "a b", "**"):
        with pytest.raises(ValueError):
            check_name(bad)
    with pytest.raises(ValueError, match="unknown service"):
        k.srv("reboot")


def test_session_config_is_loopback_only_with_scouting_off():
    c = config_dict(SessionSettings(mode="router", listen=("tcp/127.0.0.1:7447",)))
    assert c["scouting"] == {"multicast": {"enabled": False, "listen": False}, "gossip": {"enabled": False}}
    assert c["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"] and c["mode"] == "router"
    zenoh_config(SessionSettings(mode="client", connect=("tcp/127.0.0.1:7447",)))  # zenoh accepts every key
    for endpoint in ("tcp/0.0.0.0:7447", "tcp/192.168.1.2:7447", "udp/127.0.0.1:7447", "tcp/localhost:7447",
                     "tls/example.org:7447", "tcp/127.0.0.1:99999"):
        with pytest.raises(ValueError, match="not allowed|invalid port"):
            config_dict(SessionSettings(mode="router", listen=(endpoint,)))
    with pytest.raises(ValueError, match="needs at least one connect"):
        config_dict(SessionSettings(mode="client"))


def test_defaults_give_a_loopback_router_and_client():
    z = load_config(None).settings.zenoh
    service = settings_from_config(z, "service")
    client = settings_from_config(z, "client")
    assert service.mode == "router" and service.listen == ("tcp/127.0.0.1:7447",) and service.remote is None
    assert client.mode == "client" and client.connect == ("tcp/127.0.0.1:7447",)


def test_remote_access_needs_tls_and_authentication(tmp_path):
    remote = RemoteAccess(listen_certificate="/etc/wmra/cert.pem", listen_private_key="/etc/wmra/key.pem",
                          dictionary_file="/etc/wmra/users.txt")
    c = config_dict(SessionSettings(mode="router", listen=("tls/0.0.0.0:7447",), remote=remote))
    assert c["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/etc/wmra/users.txt"
    assert c["transport"]["link"]["tls"]["listen_certificate"] == "/etc/wmra/cert.pem"
    zenoh_config(SessionSettings(mode="router", listen=("tls/0.0.0.0:7447",), remote=remote))  # keys valid
    with pytest.raises(ValueError, match="dictionary_file"):
        config_dict(SessionSettings(mode="router", listen=("tls/0.0.0.0:7447",),
                                    remote=RemoteAccess(listen_certificate="a", listen_private_key="b")))
    with pytest.raises(ValueError, match="not allowed"):  # plain tcp to another host stays refused
        config_dict(SessionSettings(mode="router", listen=("tcp/0.0.0.0:7447",), remote=remote))
    password = tmp_path / "password"
    password.write_text("secret\n")
    z = dataclasses.replace(load_config(None).settings.zenoh, remote_access=True, connect=("tls/arm.local:7447",),
                            auth_user="alice", auth_password_file=str(password),
                            tls_root_ca_certificate="/etc/wmra/ca.pem")
    client = settings_from_config(z, "client")
    c = config_dict(client)
    assert c["transport"]["auth"]["usrpwd"] == {"user": "alice", "password": "secret"}


BIG = "1" + "0" * 400  # an integer no float holds (float() of it raises OverflowError)
POSE = "[0.4, 0, 0, 0, 0, 0, 1]"


def state_payload(**fields):
    s = msg.StateMessage(t=NOW, seq=3, mode="idle", q=[0.0] * 6, dq=[0.0] * 6, pose=[0, 0, 0, 0, 0, 0, 1.0],
                         fingers=[0.0] * 3, cmd=[0.0] * 6, sent=[0.0] * 6, primitive=1)
    data = json.loads(s.encode())
    data.update(fields)
    return json.dumps(data).encode()


def raw_state(field_name, literal):
    """A valid state payload whose `field_name` is the JSON text `literal` (json.dumps cannot write 1e400)."""
    return state_payload(**{field_name: "@@"}).replace(b'"@@"', literal.encode())


PARSERS = {"joystick": lambda p: msg.parse_joystick(p, NOW), "objects": msg.parse_objects,
           "task": msg.parse_task_request, "record": msg.parse_record_request, "state": msg.parse_state,
           "reply": msg.parse_reply, "empty": lambda p: msg.parse_empty_request(p, "srv/status")}


@pytest.mark.parametrize("parser,payload,where,why", [
    # decode's central check: big integers, overflowing literals and NaN, wherever they are
    ("joystick", f'{{"v": 1, "linear": [{BIG}, 0, 0]}}', "field 'linear'[0]", "integer of 401 digits"),
    ("joystick", f'{{"v": 1, "angular": [0, 0, -{BIG}]}}', "field 'angular'[2]", "integer of 401 digits"),
    ("joystick", '{"v": 1, "fingers": 1e400}', "field 'fingers'", "non-finite (1e400"),
    ("joystick", '{"v": 1, "fingers": -1E+400}', "field 'fingers'", "non-finite"),
    ("joystick", f'{{"v": 1, "linear": [0, 0, 0], "t": {BIG}}}', "field 't'", "beyond +-2**53"),
    ("joystick", '{"v": 1, "linear": [0, 0, 0], "t": 9007199254740993}', "field 't'", "beyond +-2**53"),
    ("joystick", '{"v": 1, "linear": [0, 0, 0], "t": 1' + "0" * 60000 + "}", "field 't'", "60001 digits"),
    ("joystick", f'{{"v": {BIG}, "linear": [0, 0, 0]}}', "field 'v'", "beyond"),
    ("joystick", '{"v": 1, "linear": [0, 0, 0], "extra": {"a": [1, [NaN]]}}', "field 'extra'['a'][1][0]",
     "non-finite (NaN)"),
    # per-field ranges: refused, not clamped, and the norm never overflows
    ("joystick", '{"v": 1, "linear": [1e308, 1e308, 0]}', "field 'linear'[0]", "out of range"),
    ("joystick", '{"v": 1, "angular": [0, -1e300, 0]}', "field 'angular'[1]", "out of range"),
    ("joystick", '{"v": 1, "fingers": -1e300}', "'fingers'", "out of range"),
    ("joystick", '{"v": 1, "linear": [0, 0, 0], "t": 1e300}', "field 't'", "future"),
    ("joystick", '{"v": 1, "linear": [0, 0, 0], "t": -1e300}', "cmd/joystick", "stale"),
    ("objects", f'{{"v": 1, "objects": {{"cup": [0, 0, {BIG}, 0, 0, 0, 1]}}}}', "field 'objects'['cup'][2]",
     "integer of 401 digits"),
    ("objects", '{"v": 1, "objects": {"cup": [1e400, 0, 0, 0, 0, 0, 1]}}', "field 'objects'['cup'][0]",
     "non-finite"),
    ("objects", '{"v": 1, "objects": {"cup": [0, 1e308, 1e308, 0, 0, 0, 1]}}', "field 'objects'['cup']",
     "from the arm's base"),
    ("objects", '{"v": 1, "objects": {"cup": [0, 0, 0, 1e308, 1e308, 0, 1]}}', "field 'objects'['cup']",
     "norm is not 1"),
    ("task", f'{{"v": 1, "instruction": "pour", "objects": {{"cup": [0, 0, 0, 0, 0, 0, {BIG}]}}}}',
     "field 'objects'['cup'][6]", "beyond"),
    ("task", '{"v": 1, "instruction": 1e400}', "field 'instruction'", "non-finite"),
    ("task", '{"v": 1, "instruction": "pour", "objects": {"cup": [0, 0, -1e400, 0, 0, 0, 1]}}',
     "field 'objects'['cup'][2]", "non-finite"),
    ("record", f'{{"v": 1, "action": "start", "task": "wave", "objects": {{"cup": [{BIG}, 0, 0, 0, 0, 0, 1]}}}}',
     "field 'objects'['cup'][0]", "beyond"),
    ("record", '{"v": 1, "action": "start", "task": "wave", "objects": {"cup": [0, 0, 50, 0, 0, 0, 1]}}',
     "field 'objects'['cup']", "from the arm's base"),
    ("record", f'{{"v": 1, "action": "stop", "t": {BIG}}}', "field 't'", "beyond"),
    ("record", '{"v": 1, "action": 1e400}', "field 'action'", "non-finite"),
    ("state", raw_state("t", BIG), "field 't'", "beyond"),
    ("state", raw_state("t", "-1.0"), "field 't'", "out of range"),
    ("state", raw_state("seq", BIG), "field 'seq'", "beyond"),
    ("state", raw_state("seq", "9007199254740993"), "field 'seq'", "beyond"),
    ("state", raw_state("seq", "-1"), "field 'seq'", "out of range"),
    ("state", raw_state("seq", "3.0"), "field 'seq'", "must be an integer"),
    ("state", raw_state("q", "[0, 0, 0, 1e400, 0, 0]"), "field 'q'[3]", "non-finite"),
    ("state", raw_state("fingers", f"[0, {BIG}, 0]"), "field 'fingers'[1]", "beyond"),
    ("state", raw_state("fingers", '[0, "x", 0]'), "field 'fingers'[1]", "must be a number"),
    ("state", raw_state("cmd", "[" + ", ".join(["0"] * 100) + "]"), "field 'cmd'", "at most 16"),
    ("state", raw_state("primitive", "-2"), "field 'primitive'", "out of range"),
    ("state", raw_state("primitive", BIG), "field 'primitive'", "beyond"),
    ("reply", '{"v": 1, "ok": true, "duration_s": 1e400}', "field 'duration_s'", "non-finite"),
    ("reply", f'{{"v": 1, "ok": true, "rows": {BIG}}}', "field 'rows'", "beyond"),
    ("empty", f'{{"v": 1, "x": [-{BIG}]}}', "field 'x'[0]", "beyond"),
])
def test_numbers_beyond_a_float_or_a_fields_range_are_refused_naming_the_field(parser, payload, where, why):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning from a norm either
        with pytest.raises(msg.MessageError) as e:
            PARSERS[parser](payload.encode() if isinstance(payload, str) else payload)
    assert where in str(e.value) and why in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_numbers_at_the_edges_of_their_ranges_are_accepted():
    assert msg.parse_state(raw_state("seq", str(2 ** 53))).seq == 2 ** 53
    assert msg.parse_state(raw_state("primitive", "null")).primitive is None
    assert msg.parse_state(raw_state("fingers", "[1e-400, 0, 0]")).fingers == [0.0, 0.0, 0.0]  # underflow is 0
    edge = msg.parse_joystick(b'{"v": 1, "linear": [1.0, 0, 0], "angular": [0, 0, -6.283185307179586], '
                              b'"fingers": -2}', NOW)
    assert edge.magnitude() == (1.0, 2 * math.pi, 2.0)
    assert msg.parse_reply(f'{{"v": 1, "ok": true, "rows": {2 ** 53}}}'.encode())["rows"] == 2 ** 53
