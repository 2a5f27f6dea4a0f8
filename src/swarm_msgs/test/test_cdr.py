"""swarm_msgs_py.cdr against rclpy's own serializer, byte for byte where bytes are defined."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import from_msg, MalformedStateMatrix, NO_LEADER, SiteStates, \
    to_msg


def random_states(n: int, rng: np.random.Generator, site: str = 'ucla',
                  frame_id: str = 'arena') -> SiteStates:
    ids = rng.choice(1000, size=n, replace=False).astype(np.int32) - 500
    return SiteStates(
        site=site, seq=int(rng.integers(0, 2**63)), frame_id=frame_id,
        stamp_ns=int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10**9)),
        leader_id=int(ids[0]) if n else NO_LEADER, ids=ids,
        positions=rng.normal(size=(n, 2)), velocities=rng.normal(size=(n, 2)),
        theta=rng.uniform(-3.2, 3.2, n))


def assert_same(a: SiteStates, b: SiteStates) -> None:
    assert (a.site, a.seq, a.stamp_ns, a.frame_id, a.leader_id) == (
        b.site, b.seq, b.stamp_ns, b.frame_id, b.leader_id)
    for name in ('ids', 'positions', 'velocities', 'theta'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


# Robot counts around every alignment case; names of every length modulo 4, and not ASCII.
CASES = [(n, site, frame) for n in (0, 1, 2, 3, 10, 37)
         for site, frame in (('ucla', 'arena'), ('uc', ''), ('sceaux', 'map_1'), ('lab_été', 'a'))]


@pytest.mark.parametrize('n, site, frame_id', CASES)
def test_parse_reads_what_rclpy_serializes(n, site, frame_id):
    states = random_states(n, np.random.default_rng(n), site, frame_id)
    data = serialize_message(to_msg(states))
    assert_same(cdr.parse(data), states)
    found = cdr.check(data)
    assert (found.site, found.seq, found.stamp_ns, found.frame_id, found.leader_id,
            found.count) == (site, states.seq, states.stamp_ns, frame_id, states.leader_id, n)


@pytest.mark.parametrize('n, site, frame_id', CASES)
def test_rclpy_reads_what_serialize_writes(n, site, frame_id):
    states = random_states(n, np.random.default_rng(100 + n), site, frame_id)
    data = cdr.serialize(states)
    assert_same(from_msg(deserialize_message(data, StateMatrix)), states)
    reference = serialize_message(to_msg(states))
    assert len(data) <= len(reference) <= len(data) + (20 if n == 0 else 0)
    assert_same(cdr.parse(data), states)


def test_restamp_changes_only_the_stamp():
    states = random_states(5, np.random.default_rng(3))
    data = serialize_message(to_msg(states))
    restamped = cdr.restamp(data, 1_234_567_890_123_456_789 // 1000)
    back = from_msg(deserialize_message(restamped, StateMatrix))
    assert back.stamp_ns == 1_234_567_890_123_456_789 // 1000
    assert_same(cdr.parse(restamped), SiteStates(**{**states.__dict__,
                                                    'stamp_ns': back.stamp_ns}))
    assert restamped[12:] == data[12:]


def _valid() -> bytes:
    return cdr.serialize(random_states(3, np.random.default_rng(9)))


def _with(data: bytes, offset: int, fmt: str, value) -> bytes:
    out = bytearray(data)
    struct.pack_into(fmt, out, offset, value)
    return bytes(out)


def _nan_in_theta() -> bytes:
    states = random_states(3, np.random.default_rng(9))
    data = bytearray(cdr.serialize(states))
    struct.pack_into('<d', data, len(data) - 8, float('nan'))
    return bytes(data)


def _states_bytes(**changes) -> bytes:
    states = random_states(3, np.random.default_rng(9))
    fields = {**states.__dict__, **changes}
    # Bypass SiteStates' own checks to write what a faulty peer could send.
    bad = object.__new__(SiteStates)
    for name, value in fields.items():
        object.__setattr__(bad, name, value)
    return cdr.serialize(bad)


@pytest.mark.parametrize('read', [cdr.check, cdr.parse])
@pytest.mark.parametrize('make, field, problem', [
    (lambda: b'\x00\x01\x00\x00', 'cdr', 'too short'),
    (lambda: b'\x00\x00' + _valid()[2:], 'cdr', 'is not CDR little-endian'),
    (lambda: _valid()[:40], None, 'runs past the end'),
    (lambda: _valid() + bytes(4), 'cdr', r'4 bytes after the last field \(at most 3'),
    (lambda: _with(_valid(), 12, '<I', 0), 'header.frame_id', 'length 0'),
    (lambda: _with(_valid(), 12, '<I', 10**6), 'header.frame_id', 'runs past the end'),
    (lambda: _with(_valid(), 16 + 5, '<B', 65), 'header.frame_id', 'terminating NUL'),
    (_nan_in_theta, 'theta', 'is not finite'),
    (lambda: _states_bytes(site=''), 'site', 'is empty'),
    (lambda: _states_bytes(ids=np.array([4, 4, 5], dtype=np.int32), leader_id=5), 'ids',
     r'duplicate ids \[4\]'),
    (lambda: _states_bytes(leader_id=77), 'leader_id', '77 is not one of the ids'),
    (lambda: _states_bytes(velocities=np.array([[0, 1], [np.inf, 0], [0, 0]], dtype=float)),
     'vx', r'is not finite \(inf\)'),
])
def test_malformed_bytes_are_named(read, make, field, problem):
    with pytest.raises(MalformedStateMatrix, match=problem) as error:
        read(make())
    if field is not None:
        assert error.value.field == field


def test_column_count_mismatch_is_named():
    states = random_states(2, np.random.default_rng(1))  # Site 'ucla', frame 'arena'.
    data = bytearray(serialize_message(to_msg(states)))
    # After the 4-byte header: stamp 0-8, frame_id 8-18 (+2 pad), site 20-29 (+3), seq 32,
    # leader_id 40, ids count 44 and ids 48-56, x count 56 (+4 pad) and x 64-80, y count 80.
    assert struct.unpack_from('<I', data, 4 + 80) == (2,)
    struct.pack_into('<I', data, 4 + 80, 3)
    with pytest.raises(MalformedStateMatrix, match='has 3 values for 2 ids') as error:
        cdr.parse(bytes(data))
    assert error.value.field == 'y'


def test_a_stamp_past_int32_seconds_is_refused():
    states = random_states(1, np.random.default_rng(2))
    late = SiteStates(**{**states.__dict__, 'stamp_ns': 2**31 * 1_000_000_000})
    with pytest.raises(MalformedStateMatrix, match='does not fit int32 seconds'):
        cdr.serialize(late)


def test_the_check_of_a_huge_matrix_names_a_few_ids_not_all():
    # Issue 17: a hostile 1 MiB matrix (23,800 robots) must cost one pass, and its error
    # message must not list every id.
    n = 23_800
    zeros = np.zeros(n)
    huge = {'ids': np.arange(n, dtype=np.int32), 'positions': np.zeros((n, 2)),
            'velocities': np.zeros((n, 2)), 'theta': zeros, 'leader_id': NO_LEADER}
    repeated = huge['ids'].copy()
    repeated[5] = repeated[-1] = 0
    with pytest.raises(MalformedStateMatrix, match=r'ids: duplicate ids \[0\]$'):
        cdr.check(_states_bytes(**{**huge, 'ids': repeated}))
    with pytest.raises(MalformedStateMatrix, match=r'leader_id: -7 is not one of the ids '
                                                   r'\[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, \.\.\.\] '
                                                   r'\(23800 in all\)$'):
        cdr.check(_states_bytes(**{**huge, 'leader_id': -7}))
    assert cdr.check(_states_bytes(**huge)).count == n
