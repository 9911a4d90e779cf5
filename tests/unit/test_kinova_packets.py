"""Golden-packet tests of the Kinova codec. Every expected byte string is written by hand from the protocol
description (header = four little-endian uint16 {packet id, packet count, command id, data size}, then a 56-byte
body; float32 little-endian), never produced by the codec under test."""

import math

import numpy as np
import pytest

from drivers.kinova import commands as c
from drivers.kinova import units
from drivers.kinova.errors import MalformedPacket
from drivers.kinova.packets import (MessageAssembler, Packet, decode_packet, encode_packet, join_packets,
                                    make_packet, split_message)

ZERO_BODY = bytes(56)


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


def test_query_request_golden():
    # get angular position (15 = 0x000f), packet 1 of 1, data size 1 as libkindrv sends queries
    expected = hx("0100 0100 0f00 0100") + ZERO_BODY
    assert encode_packet(make_packet(c.CommandId.GET_ANGULAR_POSITION, data_size=c.QUERY_DATA_SIZE)) == expected


def test_start_api_control_golden():
    # 302 = 0x012e, data size 0
    assert encode_packet(make_packet(c.CommandId.START_API_CONTROL)) == hx("0100 0100 2e01 0000") + ZERO_BODY


def test_angular_velocity_trajectory_point_golden():
    # 308 = 0x0134, data size 48 = 0x30; joint 1 = 10.0 deg/s (00 00 20 41), joint 2 = -5.5 (00 00 b0 c0),
    # fingers 0, time delay 0, hand mode 0 (int32), position type 8 = angular velocity (int32), 8 zero pad bytes
    point = c.TrajectoryPoint((10.0, -5.5, 0, 0, 0, 0, 0, 0, 0), c.PositionType.ANGULAR_VELOCITY)
    packet = make_packet(c.CommandId.SEND_BASIC_TRAJECTORY, c.encode_trajectory_point(point))
    expected = (hx("0100 0100 3401 3000") + hx("00002041 0000b0c0") + bytes(4 * 7) + bytes(4)  # delay
                + hx("00000000") + hx("08000000") + bytes(8))
    assert len(expected) == 64
    assert encode_packet(packet) == expected


def test_angular_position_point_with_fingers_golden():
    # joints 180, 90 ... fingers 6800, 3400, 0; hand mode 1 (position), type 2 (angular position)
    point = c.TrajectoryPoint((180.0, 90.0, 0, 0, 0, 0, 6800.0, 3400.0, 0.0), c.PositionType.ANGULAR_POSITION,
                              c.HandMode.POSITION)
    expected = (hx("0100 0100 3401 3000") + hx("00003443 0000b442") + bytes(16) + hx("0080d445 00805445")
                + bytes(4) + bytes(4) + hx("01000000 02000000") + bytes(8))
    assert encode_packet(make_packet(c.CommandId.SEND_BASIC_TRAJECTORY, c.encode_trajectory_point(point))) == expected


def test_all_zero_joystick_golden():
    # 305 = 0x0131, data size 56 = 0x38, 16 uint16 buttons + 6 float32 axes, all zero
    packet = make_packet(c.CommandId.JOYSTICK, c.encode_joystick(c.JoystickCommand()))
    assert encode_packet(packet) == hx("0100 0100 3101 3800") + ZERO_BODY


def test_decode_angular_position_reply_golden():
    # reply to 15: data size 36 = 0x24; joints 180, 90, 0, 0, 0, 1.0; fingers 6800, 0, 0
    raw = (hx("0100 0100 0f00 2400") + hx("00003443 0000b442 00000000 00000000 00000000 0000803f")
           + hx("0080d445 00000000 00000000") + bytes(20))
    packet = decode_packet(raw)
    assert (packet.packet_id, packet.packet_count, packet.command_id, packet.data_size) == (1, 1, 15, 36)
    reading = c.decode_angular(packet.data)
    assert reading.joints == (180.0, 90.0, 0.0, 0.0, 0.0, 1.0)
    assert reading.fingers == (6800.0, 0.0, 0.0)


def test_multi_packet_poll_request_golden():
    # client info (1), polling packet 2: packet id 2, count 1 (assumption A2), data size 1
    assert encode_packet(make_packet(c.CommandId.GET_CLIENT_INFO, data_size=1, packet_id=2)) == \
        hx("0200 0100 0100 0100") + ZERO_BODY


def test_multi_packet_message_split_and_join():
    # 3080 bytes (55 x 56) of client info: packet 1 of 55 (0x37), data size 3080 = 0x0c08 (assumption A1)
    payload = bytes(range(256)) * 12 + bytes(8)
    packets = split_message(c.CommandId.GET_CLIENT_INFO, payload)
    assert len(packets) == 55
    assert encode_packet(packets[0])[:8] == hx("0100 3700 0100 080c")
    assert encode_packet(packets[54])[:8] == hx("3700 3700 0100 080c")
    assert join_packets(packets) == payload


def test_short_last_packet_is_cut_to_data_size():
    payload = b"x" * 60
    packets = split_message(7, payload)
    assert [p.packet_count for p in packets] == [2, 2]
    assert join_packets(packets) == payload


def test_client_info_decoding_from_literal_message():
    head = (b"ID".ljust(20, b"\0") + b"name".ljust(20, b"\0") + b"org".ljust(20, b"\0")
            + b"SN123".ljust(20, b"\0") + b"j2n6s300".ljust(20, b"\0"))
    info = c.decode_client_info(head + bytes(3080 - len(head)))
    assert (info.serial, info.model, info.organization) == ("SN123", "j2n6s300", "org")


@pytest.mark.parametrize("raw, words", [
    (hx("0100 0100 0f00"), "short packet: 6 bytes"),
    (hx("0100 0100 0f00 2400") + bytes(60), "long packet: 68 bytes"),
    (b"", "short packet: 0 bytes"),
    (hx("0000 0100 0f00 2400") + ZERO_BODY, "packet id is 0"),
    (hx("0100 0000 0f00 2400") + ZERO_BODY, "packet count is 0"),
    (hx("0100 0100 0f00 3900") + ZERO_BODY, "data size 57 exceeds"),
])
def test_malformed_packets_are_refused_with_the_reason(raw, words):
    with pytest.raises(MalformedPacket, match=words):
        decode_packet(raw)


def test_angular_reply_too_small_or_not_finite():
    with pytest.raises(MalformedPacket, match="needs 36"):
        c.decode_angular(bytes(20))
    nan = hx("0000c07f")  # a float32 NaN
    with pytest.raises(MalformedPacket, match="non-finite"):
        c.decode_angular(nan + bytes(32))


def test_assembler_refuses_out_of_order_foreign_and_inconsistent_packets():
    p1 = Packet(1, 3, 200, 168, ZERO_BODY)
    asm = MessageAssembler(200)
    with pytest.raises(MalformedPacket, match="packet 2 where packet 1"):
        asm.add(Packet(2, 3, 200, 168, ZERO_BODY))
    assert asm.add(p1) is None
    with pytest.raises(MalformedPacket, match="command 15 inside a message of command 200"):
        asm.add(Packet(2, 3, 15, 168, ZERO_BODY))
    with pytest.raises(MalformedPacket, match="says 4 packets"):
        asm.add(Packet(2, 4, 200, 168, ZERO_BODY))
    assert asm.add(Packet(2, 3, 200, 168, ZERO_BODY)) is None
    assert asm.add(Packet(3, 3, 200, 168, b"\x01" * 56)) == bytes(112) + b"\x01" * 56
    with pytest.raises(MalformedPacket, match="incomplete"):
        join_packets([p1])


def test_payload_larger_than_a_body_is_refused():
    with pytest.raises(ValueError, match="at most 56"):
        make_packet(1, bytes(57))


def test_retract_mode_offset_is_libkindrv_packet_two_byte_52():
    message = bytearray(19 * 56)
    message[56 + 52:56 + 56] = hx("05000000")
    assert c.decode_retract_mode(bytes(message)) == c.RetractMode.NORMAL


def test_units_joint_angles_velocity_report_and_fingers():
    assert np.allclose(units.kinova_deg_to_rad([180.0, 360.0, -90.0, 720.0]), [math.pi, 2 * math.pi, -math.pi / 2,
                                                                               4 * math.pi])
    assert np.allclose(units.rad_to_kinova_deg([math.pi / 2]), [90.0])
    # the firmware reports half the true velocity: a report of 5 deg/s is 10 deg/s
    assert np.allclose(units.reported_velocity_to_rad_s([5.0]), [math.radians(10.0)])
    assert np.allclose(units.rad_s_to_command_deg_s([math.radians(10.0)]), [10.0])
    assert np.allclose(units.finger_units_to_fraction([0.0, 3400.0, 6800.0, 7000.0, -5.0]), [0, 0.5, 1, 1, 0])
    assert np.allclose(units.finger_units_to_fraction([3000.0], closed_units=6000.0), [0.5])
    assert np.allclose(units.fraction_to_finger_units([0.25, 1.0]), [1700.0, 6800.0])
