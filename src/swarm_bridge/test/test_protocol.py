"""Wire protocol: round trips, and every kind of malformed frame rejected by name."""

from __future__ import annotations

import random
import struct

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
