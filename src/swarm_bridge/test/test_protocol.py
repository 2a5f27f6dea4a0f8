"""Wire protocol: round trips, and every kind of malformed frame rejected by name."""

from __future__ import annotations

import random
import struct
import time

import numpy as np
import pytest
from states import make_states
from swarm_bridge import protocol
from swarm_bridge.errors import ProtocolError
from swarm_msgs_py import cdr


def state_frame(link_seq: int, send_ns: int, source_ns: int, states) -> bytes:
    return protocol.encode_state(link_seq, send_ns, source_ns, cdr.serialize(states))


def _payload(frame: bytes) -> bytes:
    length = protocol.frame_length(frame[:4], protocol.DEFAULT_MAX_FRAME_BYTES)
    assert length == len(frame) - 4
    return frame[4:]


@pytest.mark.parametrize('count', [0, 1, 10, 500])
def test_state_round_trip_is_exact(count):
    states = make_states(count=count, seq=7)
    frame = state_frame(42, 123, 456, states)
    decoded = protocol.decode(_payload(frame))
    assert isinstance(decoded, protocol.StateFrame)
    assert (decoded.link_seq, decoded.send_ns, decoded.source_ns) == (42, 123, 456)
    assert decoded.payload == cdr.serialize(states)
    assert (decoded.layout.site, decoded.layout.seq, decoded.layout.count) == (
        states.site, 7, count)
    got = decoded.states
    assert (got.site, got.seq, got.stamp_ns, got.frame_id, got.leader_id) == (
        states.site, 7, states.stamp_ns, 'arena', states.leader_id)
    np.testing.assert_array_equal(got.ids, states.ids)
    np.testing.assert_array_equal(got.positions, states.positions)
    np.testing.assert_array_equal(got.velocities, states.velocities)
    np.testing.assert_array_equal(got.theta, states.theta)


def test_state_of_ten_robots_fits_one_small_frame():
    assert len(state_frame(0, 0, 0, make_states(count=10))) < 600


@pytest.mark.parametrize('frame', [
    protocol.Hello('ucla', 2**64 - 1, 7, 1 << 20),
    protocol.Ready(),
    protocol.EchoRequest(5, -3),
    protocol.EchoReply(5, 1, 2, 3),
    protocol.Bye('wrong certificate'),
])
def test_control_frames_round_trip(frame):
    encoders = {protocol.Hello: protocol.encode_hello,
                protocol.EchoRequest: protocol.encode_echo_request,
                protocol.EchoReply: protocol.encode_echo_reply}
    if isinstance(frame, protocol.Ready):
        data = protocol.encode_ready()
    elif isinstance(frame, protocol.Bye):
        data = protocol.encode_bye(frame.reason)
    else:
        data = encoders[type(frame)](frame)
    assert protocol.decode(_payload(data)) == frame


def test_frame_length_limits():
    with pytest.raises(ProtocolError, match='exceeds the limit of 1024'):
        protocol.frame_length(struct.pack('!I', 1025), 1024)
    with pytest.raises(ProtocolError, match='shorter than the 2-byte head'):
        protocol.frame_length(struct.pack('!I', 1), 1024)


def test_other_version_is_named():
    payload = bytearray(_payload(protocol.encode_ready()))
    payload[0] = 1  # Version 1 peers (columns on the wire) are refused.
    with pytest.raises(ProtocolError, match='protocol version 1 is not supported'):
        protocol.decode(bytes(payload))


def test_unknown_kind_and_bad_magic():
    with pytest.raises(ProtocolError, match='unknown frame kind 99'):
        protocol.decode(bytes([protocol.PROTOCOL_VERSION, 99]))
    hello = bytearray(_payload(protocol.encode_hello(protocol.Hello('uc', 1, 7, 4096))))
    hello[2:6] = b'HTTP'
    with pytest.raises(ProtocolError, match='not a swarm bridge'):
        protocol.decode(bytes(hello))


def test_state_with_nan_is_rejected_naming_the_field():
    payload = bytearray(_payload(state_frame(0, 0, 0, make_states(count=3))))
    # The last float is theta of the last robot.
    payload[-8:] = struct.pack('<d', float('nan'))
    with pytest.raises(ProtocolError, match='theta'):
        protocol.decode(bytes(payload))


def test_truncated_and_padded_states_are_rejected():
    payload = _payload(state_frame(0, 0, 0, make_states(count=3)))
    with pytest.raises(ProtocolError, match='theta: runs past the end'):
        protocol.decode(payload[:-1])
    with pytest.raises(ProtocolError, match='4 bytes after the last field'):
        protocol.decode(payload + bytes(4))
    with pytest.raises(ProtocolError, match='shorter than its header'):
        protocol.decode(payload[:2 + 23])


def test_names_too_long_are_refused_at_encoding():
    with pytest.raises(ProtocolError, match='longer than 64 bytes'):
        protocol.encode_hello(protocol.Hello('x' * 65, 0, 7, 4096))


def test_fuzzed_frames_raise_only_protocol_errors():
    rng = random.Random(6)
    seeds = [_payload(state_frame(3, 4, 5, make_states(count=4))),
             _payload(protocol.encode_hello(protocol.Hello('uc', 9, 7, 4096))),
             _payload(protocol.encode_echo_reply(protocol.EchoReply(1, 2, 3, 4)))]
    decoded = 0
    for _ in range(3000):
        data = bytearray(rng.choice(seeds))
        for _ in range(rng.randint(1, 4)):
            action = rng.random()
            if action < 0.5 and data:
                data[rng.randrange(len(data))] = rng.randrange(256)
            elif action < 0.75:
                del data[rng.randrange(len(data) + 1):]
            else:
                data += bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        try:
            protocol.decode(bytes(data))
            decoded += 1
        except ProtocolError:
            pass
    # Flipping a float byte still decodes; the fuzz must also reach the error paths.
    assert 0 < decoded < 3000


def _with_ids(states, ids: list[int], leader_id: int | None = None) -> bytes:
    """Serialize ``states`` with its ids (and leader) overwritten: invalid on purpose."""
    payload = bytearray(cdr.serialize(states))
    layout = cdr.layout(bytes(payload))
    struct.pack_into(f'<{len(ids)}i', payload, layout.ids_offset, *ids)
    if leader_id is not None:  # seq (uint64) then leader_id (int32) precede the ids' count.
        struct.pack_into('<i', payload, layout.ids_offset - 8, leader_id)
    return bytes(payload)


def test_repeated_ids_in_a_1_mib_matrix_are_named_in_linear_time():
    # Issue 17: 23,800 robots, one id repeated: cdr.check's ids.count per id took 8-22 s.
    count = 23_800
    ids = list(range(100, 100 + count))
    ids[-1] = ids[7] = 100
    payload = _with_ids(make_states(count=count), ids)
    started = time.monotonic()
    with pytest.raises(ProtocolError, match=r'StateMatrix.ids: duplicate ids \[100\]$'):
        protocol.decode(_payload(protocol.encode_state(0, 0, 0, payload)))
    assert time.monotonic() - started < 2.0  # A hang guard: linear is milliseconds.


def test_a_missing_leader_in_a_large_matrix_is_named_without_every_id():
    payload = _with_ids(make_states(count=100), list(range(100, 200)), leader_id=7)
    with pytest.raises(ProtocolError, match=r'leader_id: 7 is not one of the ids \[100, 101, '
                                            r'102, 103, 104, 105, 106, 107, 108, 109, '
                                            r'\.\.\.\] \(100 in all\)$'):
        protocol.decode(_payload(protocol.encode_state(0, 0, 0, payload)))


HELLO = protocol.FrameKind.HELLO
BYE = protocol.FrameKind.BYE


@pytest.mark.parametrize('head, kinds, expected', [
    (protocol.encode_state(0, 0, 0, b'x' * 600)[:6], {HELLO},
     r'^STATE frame before the handshake \(expected HELLO\): not decoded$'),
    (protocol.encode_bye('no')[:6], {HELLO}, 'BYE frame before the handshake'),
    (protocol.PREFIX.pack(9) + bytes([protocol.PROTOCOL_VERSION, 99]), {HELLO, BYE},
     r'unknown kind 99 frame before the handshake \(expected BYE or HELLO\)'),
    (protocol.PREFIX.pack(1 << 20), {HELLO}, 'frame of 1048576 bytes exceeds the limit of'),
    (protocol.PREFIX.pack(1 << 20) + bytes([protocol.PROTOCOL_VERSION, 1]), {HELLO},
     'frame of 1048576 bytes exceeds the limit of'),
    (b'GET / ', {HELLO}, 'protocol version 47 is not supported'),
])
def test_only_a_hello_may_come_first_and_is_judged_on_its_head(head, kinds, expected):
    with pytest.raises(ProtocolError, match=expected):
        protocol.check_handshake_head(head, frozenset(kinds))


def test_a_hello_and_a_bye_pass_the_head_check_whole():
    longest_site = 'a' * protocol.MAX_NAME_BYTES
    hello = protocol.encode_hello(protocol.Hello(longest_site, 1, 7, 1 << 20))
    bye = protocol.encode_bye('x' * 2000)  # Cut to 512 bytes.
    assert max(len(hello), len(bye)) - 4 == protocol.HANDSHAKE_FRAME_BYTES
    protocol.check_handshake_head(hello[:6], frozenset({HELLO}))
    protocol.check_handshake_head(bye, frozenset({HELLO, BYE}))
    protocol.check_handshake_head(hello[:4], frozenset({HELLO}))  # Too early to judge.
