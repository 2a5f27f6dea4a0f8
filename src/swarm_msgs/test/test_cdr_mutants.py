"""swarm_msgs_py.cdr's refusals, each named exactly: the cases mutation testing showed open.

Every check of the CDR walk names the field it was reading; these tests pin that name and
the message for a cut at every byte of a matrix, each string refusal, the stamp's int32
bounds and the padding allowed after the last field (bench/bench_mutation.py, target cdr).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import MalformedStateMatrix, NO_LEADER, SiteStates

COLUMNS = ('x', 'y', 'vx', 'vy', 'theta')


def _states(n: int = 3, site: str = 'ucla', frame_id: str = 'arena', **changes) -> SiteStates:
    ids = np.arange(10, 10 + n, dtype=np.int32)
    fields = {'site': site, 'seq': 7, 'stamp_ns': 1_700_000_000_123_456_789,
              'frame_id': frame_id, 'leader_id': int(ids[0]) if n else NO_LEADER, 'ids': ids,
              'positions': np.arange(2.0 * n).reshape(n, 2),
              'velocities': -np.arange(2.0 * n).reshape(n, 2), 'theta': np.full(n, 0.5)}
    fields.update(changes)
    return SiteStates(**fields)


def _aligned(position: int, size: int) -> int:
    """Align as XCDR1 does: counted from the end of the 4-byte encapsulation header."""
    return position + (-(position - 4)) % size


def _needed_ends(site: str, frame_id: str, n: int) -> list[tuple[int, str]]:
    """Return, in reading order, the byte each read needs to have and the field it reads.

    Derived from the layout in cdr's docstring (the specification), not from its code.
    """
    ends = [(16, 'header.frame_id')]  # 4 header + 8 stamp + 4 length.
    position = 16 + len(frame_id.encode()) + 1
    ends.append((position, 'header.frame_id'))
    position = _aligned(position, 4) + 4
    ends.append((position, 'site'))
    position += len(site.encode()) + 1
    ends.append((position, 'site'))
    position = _aligned(position, 8) + 12
    ends.append((position, 'seq'))  # seq uint64 and leader_id int32, read as one.
    position += 4
    ends.append((position, 'ids'))
    position += 4 * n
    ends.append((position, 'ids'))
    for column in COLUMNS:
        position = _aligned(position, 4) + 4
        ends.append((position, column))
        if n:
            position = _aligned(position, 8) + 8 * n
            ends.append((position, column))
    return ends


@pytest.mark.parametrize('n', [0, 3])
def test_a_matrix_cut_at_any_byte_names_the_field_it_was_reading(n):
    states = _states(n)
    data = cdr.serialize(states)
    ends = _needed_ends(states.site, states.frame_id, n)
    assert ends[-1][0] <= len(data) <= ends[-1][0] + 3  # The specification matches the bytes.
    found = cdr.layout(data)
    assert found.ids_offset == ends[6][0] - 4 * n
    for cut in range(len(data)):
        with pytest.raises(MalformedStateMatrix) as error:
            cdr.layout(data[:cut])
        if cut < 12:
            assert (error.value.field, error.value.problem) == (
                'cdr', f'{cut} bytes is too short for a StateMatrix'), cut
            continue
        if cut >= ends[-1][0]:
            break  # Only final padding is missing: a shorter, valid matrix.
        field = next(name for end, name in ends if end > cut)
        assert (error.value.field, error.value.problem) == (
            field, f'runs past the end of the {cut}-byte CDR data'), cut


def test_a_count_that_fits_four_bytes_a_robot_but_not_more_is_read_as_such():
    # Three ids need 12 bytes; a cut 2 bytes into the x count leaves 14 after the ids count.
    data = cdr.serialize(_states(3))
    found = cdr.layout(data)
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.layout(data[:found.ids_offset + 12 + 2])
    assert error.value.field == 'x'


@pytest.mark.parametrize('make, field, problem', [
    (lambda: bytes(cdr.ENCAPSULATION) + bytes(8) + struct.pack('<I', 0), 'header.frame_id',
     'CDR string of length 0 (no terminating NUL)'),
    (lambda: bytes(cdr.ENCAPSULATION) + bytes(8), 'header.frame_id',
     'runs past the end of the 12-byte CDR data'),
    (lambda: bytes(cdr.ENCAPSULATION) + bytes(8) + struct.pack('<I', 2) + b'ab',
     'header.frame_id', 'CDR string without its terminating NUL'),
    (lambda: b'\x00\x00\x00\x00' + bytes(40), 'cdr',
     'encapsulation 0000 is not CDR little-endian (0001)'),
    (lambda: cdr.serialize(_states(3)) + bytes(4), 'cdr',
     '4 bytes after the last field (at most 3 of padding)'),
])
def test_each_structural_refusal_says_exactly_what(make, field, problem):
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.layout(make())
    assert (error.value.field, error.value.problem) == (field, problem)


def test_a_string_that_is_not_utf8_names_its_field():
    data = bytearray(cdr.serialize(_states(2, site='ucla')))
    site_bytes = data.index(b'ucla\x00')
    data[site_bytes] = 0xFF
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.layout(bytes(data))
    assert error.value.field == 'site'
    assert error.value.problem.startswith("is not UTF-8: 'utf-8' codec can't decode byte 0xff")


def test_an_empty_site_is_refused_by_the_check_in_those_words():
    bad = object.__new__(SiteStates)
    for name, value in _states(2).__dict__.items():
        object.__setattr__(bad, name, value)
    object.__setattr__(bad, 'site', '')
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.check(cdr.serialize(bad))
    assert (error.value.field, error.value.problem) == ('site', 'is empty')


def test_final_padding_of_three_bytes_is_allowed():
    for n in (0, 3):
        data = cdr.serialize(_states(n))
        trailing = len(data) - _needed_ends('ucla', 'arena', n)[-1][0]
        allowed = 3 + (20 if n == 0 else 0)  # + 4 per empty float64 sequence (cdr's doc).
        assert cdr.layout(data + bytes(allowed - trailing)).count == n


@pytest.mark.parametrize('sec, fits', [(-2**31, True), (-2**31 - 1, False), (-100, True),
                                       (2**31 - 1, True), (2**31, False)])
def test_the_stamp_must_fit_int32_seconds(sec, fits):
    states = _states(1, stamp_ns=sec * 1_000_000_000 + 5)
    if fits:
        assert cdr.parse(cdr.serialize(states)).stamp_ns == states.stamp_ns
        return
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.serialize(states)
    assert (error.value.field, error.value.problem) == (
        'header.stamp', f'{states.stamp_ns} ns does not fit int32 seconds')


def test_ten_ids_are_all_named_and_eleven_are_cut_short():
    ten = cdr.serialize(_states(10, leader_id=NO_LEADER))
    bad = bytearray(ten)
    found = cdr.layout(ten)
    struct.pack_into('<i', bad, found.ids_offset - 16 + 8, 99)  # leader_id after seq.
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.check(bytes(bad))
    assert error.value.problem == f'99 is not one of the ids {list(range(10, 20))}'
    eleven = bytearray(cdr.serialize(_states(11, leader_id=NO_LEADER)))
    struct.pack_into('<i', eleven, cdr.layout(bytes(eleven)).ids_offset - 16 + 8, 99)
    with pytest.raises(MalformedStateMatrix) as error:
        cdr.check(bytes(eleven))
    assert error.value.problem == (
        '99 is not one of the ids [10, 11, 12, 13, 14, 15, 16, 17, 18, 19, ...] (11 in all)')
