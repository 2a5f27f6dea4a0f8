"""The Player 3 XDR subset: byte layouts from Player's headers, and stream splitting."""

import struct

import pytest

from testbed_drivers import player_protocol as pp
from testbed_drivers.errors import PlayerProtocolError


def test_header_is_40_bytes_with_every_field_4_byte_aligned():
    header = pp.Header(pp.DevAddr(0x7F000001, 6665, pp.POSITION2D_CODE, 0), pp.MSGTYPE_CMD,
                       pp.POSITION2D_CMD_VEL, 12.5, 7, 28)
    data = header.pack()
    assert len(data) == pp.HEADER_SIZE == 40
    assert data == struct.pack('>IIIIIIdII', 0x7F000001, 6665, 4, 0, 2, 1, 12.5, 7, 28)
    assert pp.Header.unpack(data) == header


def test_device_request_layout_counts_the_name_twice_as_xdr_bytes_does():
    request = pp.DeviceRequest(pp.DevAddr(0, 0, pp.POSITION2D_CODE, 0), pp.OPEN_MODE)
    data = request.pack()
    assert len(data) == 28
    assert data[16:28] == struct.pack('>III', 1, 0, 0)
    named = pp.DeviceRequest(request.addr, pp.OPEN_MODE, b'khepera').pack()
    assert named[20:28] == struct.pack('>II', 7, 7) and named[28:] == b'khepera\0'
    assert pp.DeviceRequest.unpack(named).driver_name == b'khepera'


def test_position2d_payload_sizes_match_the_xdr_of_the_structs():
    command = pp.VelocityCommand(0.1, 0.0, -0.5)
    assert len(command.pack()) == 28
    assert pp.VelocityCommand.unpack(command.pack()) == command
    state = pp.Position2dState(1.0, 2.0, 0.5, 0.1, 0.0, 0.2, 1)
    assert len(state.pack()) == 52
    assert pp.Position2dState.unpack(state.pack()) == state


def test_one_pack_velocity_message_equals_header_plus_body():
    addr = pp.DevAddr(0x7F000001, 6665, pp.POSITION2D_CODE, 0)
    slow = pp.message(pp.Header(addr, pp.MSGTYPE_CMD, pp.POSITION2D_CMD_VEL, 3.5, 9),
                      pp.VelocityCommand(0.1, 0.0, 0.4).pack())
    assert pp.velocity_message(addr, 3.5, 9, 0.1, 0.0, 0.4) == slow


def test_reusable_velocity_buffer_writes_the_same_bytes_each_time():
    addr = pp.DevAddr(0x7F000001, 6665, pp.POSITION2D_CODE, 2)
    buffer = pp.VelocityMessageBuffer(addr)
    for seq, (vx, va) in enumerate(((0.1, 0.4), (-0.2, 0.0), (0.0, -1.5)), start=1):
        data = bytes(buffer.fill(7.25, seq, vx, 0.0, va))
        assert data == pp.velocity_message(addr, 7.25, seq, vx, 0.0, va)
    header = pp.Header.unpack(data)
    assert (header.addr, header.msg_type, header.subtype, header.size) == (
        addr, pp.MSGTYPE_CMD, pp.POSITION2D_CMD_VEL, 28)


def test_odometry_requests_follow_the_position2d_definition():
    # 004_position2d.def: message { REQ, SET_ODOM, 5, player_position2d_set_odom_req_t }
    # and { REQ, RESET_ODOM, 6, NULL }; set_odom_req_t is one player_pose2d_t.
    assert (pp.POSITION2D_REQ_SET_ODOM, pp.POSITION2D_REQ_RESET_ODOM) == (5, 6)
    request = pp.SetOdometryRequest(1.5, -0.25, 3.0)
    assert request.pack() == struct.pack('>ddd', 1.5, -0.25, 3.0)
    assert len(request.pack()) == pp.SET_ODOMETRY_SIZE == 24
    assert pp.SetOdometryRequest.unpack(request.pack()) == request
    with pytest.raises(PlayerProtocolError, match='needs 24 bytes'):
        pp.SetOdometryRequest.unpack(b'\0' * 16)


def test_banner_is_32_bytes_and_checked():
    banner = pp.make_banner('3.0.2')
    assert len(banner) == 32 and banner.startswith(b'Player v.3.0.2\0')
    assert pp.parse_banner(banner) == '3.0.2'
    with pytest.raises(PlayerProtocolError, match='not a Player banner'):
        pp.parse_banner(b'SSH-2.0-OpenSSH'.ljust(32, b'\0'))


def test_reader_splits_messages_across_arbitrary_chunks():
    first = pp.message(pp.Header(pp.DevAddr(), pp.MSGTYPE_DATA, 1), b'x' * 52)
    second = pp.message(pp.Header(pp.DevAddr(), pp.MSGTYPE_SYNCH, 1))
    stream = first + second
    reader = pp.MessageReader()
    messages = []
    for k in range(0, len(stream), 7):
        messages += reader.feed(stream[k:k + 7])
    assert [(h.msg_type, len(body)) for h, body in messages] == [(1, 52), (5, 0)]


@pytest.mark.parametrize('data, match', [
    (struct.pack('>IIIIIIdII', 0, 0, 4, 0, 99, 1, 0.0, 0, 0), 'unknown message type 99'),
    (struct.pack('>IIIIIIdII', 0, 0, 4, 0, 1, 1, 0.0, 0, 1 << 30), 'exceeds')])
def test_reader_rejects_corrupt_headers(data, match):
    with pytest.raises(PlayerProtocolError, match=match):
        pp.MessageReader().feed(data)


def test_short_bodies_are_refused():
    with pytest.raises(PlayerProtocolError, match='needs 52 bytes'):
        pp.Position2dState.unpack(b'\0' * 20)
    with pytest.raises(PlayerProtocolError, match='needs 28 bytes'):
        pp.DeviceRequest.unpack(b'\0' * 8)
