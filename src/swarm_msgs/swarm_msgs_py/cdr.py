"""The serialized form of ``swarm_msgs/StateMatrix`` (ROS 2's CDR), read and written without rclpy.

Pure module. The bridge forwards the bytes DDS hands it rather than converting them to a
Python message, to arrays, to its wire format and back on the other side: each conversion
runs cold at 50 Hz and together they cost about as much as the whole network path (see the
swarm_bridge README). ``check`` validates the bytes by the rules of ``SiteStates`` without
building arrays, ``parse`` reads them into a SiteStates, ``serialize`` writes one, ``restamp``
copies them with another header stamp.

Layout (OMG XCDR version 1, little-endian, as rmw_fastrtps writes it): a 4-byte encapsulation
header ``00 01`` (CDR_LE) plus two option bytes, then each field aligned to its own size
counted from the end of that header:

    header.stamp.sec int32, header.stamp.nanosec uint32
    header.frame_id, site: string = uint32 length including the NUL, bytes, NUL
    seq uint64, leader_id int32
    ids: uint32 count, count x int32
    x, y, vx, vy, theta: each uint32 count, then (if count > 0) count x float64

Padding bytes are not read (rmw leaves them uninitialised). Bytes after the last field are
allowed only as a serializer leaves them: up to 3 (final padding to a multiple of 4), plus 4
per empty float64 sequence (Fast DDS sizes each with its alignment padding, so a matrix of 0
robots comes with 20 bytes more than it holds); any more is malformed.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import struct

import numpy as np
from swarm_msgs_py.errors import MalformedStateMatrix
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

ENCAPSULATION = b'\x00\x01\x00\x00'  # CDR little-endian, no options.
_BODY = len(ENCAPSULATION)  # Alignment counts from here.
_FINAL_PADDING = 3
_EMPTY_SEQUENCE_PADDING = 4
_STAMP = struct.Struct('<iI')
_U32 = struct.Struct('<I')
_SEQ_LEADER = struct.Struct('<Qi')
_COLUMNS = ('x', 'y', 'vx', 'vy', 'theta')


def _aligned(position: int, size: int) -> int:
    return position + (-(position - _BODY) % size)


def _check_room(data: bytes, position: int, size: int, field: str) -> None:
    if position + size > len(data):
        raise MalformedStateMatrix(field, f'runs past the end of the {len(data)}-byte CDR data')


def _string(data: bytes, position: int, field: str) -> tuple[str, int]:
    position = _aligned(position, 4)
    _check_room(data, position, 4, field)
    (length,) = _U32.unpack_from(data, position)
    position += 4
    if length == 0:
        raise MalformedStateMatrix(field, 'CDR string of length 0 (no terminating NUL)')
    _check_room(data, position, length, field)
    if data[position + length - 1] != 0:
        raise MalformedStateMatrix(field, 'CDR string without its terminating NUL')
    try:
        text = data[position:position + length - 1].decode('utf-8')
    except UnicodeDecodeError as error:
        raise MalformedStateMatrix(field, f'is not UTF-8: {error}') from None
    return text, position + length


def _count(data: bytes, position: int, field: str) -> tuple[int, int]:
    position = _aligned(position, 4)
    _check_room(data, position, 4, field)
    return _U32.unpack_from(data, position)[0], position + 4


@dataclass(frozen=True)
class Layout:
    """Where a serialized StateMatrix keeps its fields, and its scalar fields.

    Attributes:
        stamp_ns: header.stamp, ns.
        frame_id: header.frame_id.
        site: The site.
        seq: The site's message counter.
        leader_id: The leader's id or NO_LEADER.
        count: Number of robots.
        ids_offset: Offset of the ids (count x int32).
        column_offsets: Offsets of x, y, vx, vy, theta (each count x float64).

    """

    stamp_ns: int
    frame_id: str
    site: str
    seq: int
    leader_id: int
    count: int
    ids_offset: int
    column_offsets: tuple[int, ...]


def layout(data: bytes) -> Layout:
    """Walk serialized StateMatrix bytes; raise MalformedStateMatrix if they are not one.

    Checks the structure only (sizes, strings, counts, what follows the last field); see
    ``check`` for the values.
    """
    if len(data) < _BODY + _STAMP.size:
        raise MalformedStateMatrix('cdr', f'{len(data)} bytes is too short for a StateMatrix')
    if data[:2] != ENCAPSULATION[:2]:
        raise MalformedStateMatrix(
            'cdr', f'encapsulation {data[:2].hex()} is not CDR little-endian (0001)')
    sec, nanosec = _STAMP.unpack_from(data, _BODY)
    frame_id, position = _string(data, _BODY + _STAMP.size, 'header.frame_id')
    site, position = _string(data, position, 'site')
    position = _aligned(position, 8)
    _check_room(data, position, _SEQ_LEADER.size, 'seq')
    seq, leader_id = _SEQ_LEADER.unpack_from(data, position)
    n, position = _count(data, position + _SEQ_LEADER.size, 'ids')
    _check_room(data, position, 4 * n, 'ids')
    ids_offset = position
    position += 4 * n
    offsets = []
    for field in _COLUMNS:
        count, position = _count(data, position, field)
        if count != n:
            raise MalformedStateMatrix(field, f'has {count} values for {n} ids')
        if n:
            position = _aligned(position, 8)
        _check_room(data, position, 8 * n, field)
        offsets.append(position)
        position += 8 * n
    trailing = len(data) - position
    allowed = _FINAL_PADDING + (_EMPTY_SEQUENCE_PADDING * len(_COLUMNS) if n == 0 else 0)
    if trailing > allowed:
        raise MalformedStateMatrix(
            'cdr', f'{trailing} bytes after the last field (at most {allowed} of padding)')
    return Layout(stamp_ns=sec * 1_000_000_000 + nanosec, frame_id=frame_id, site=site,
                  seq=seq, leader_id=leader_id, count=n, ids_offset=ids_offset,
                  column_offsets=tuple(offsets))


def check(data: bytes) -> Layout:
    """Validate serialized StateMatrix bytes as ``SiteStates`` would, without building arrays.

    The same rules (non-empty site, finite columns, unique ids, a leader among them), with
    ``struct`` and plain Python: numpy's per-call overhead dominates for a site's few robots
    and runs cold at 50 Hz. Return the layout; raise MalformedStateMatrix naming the field.
    """
    found = layout(data)
    if not found.site:
        raise MalformedStateMatrix('site', 'is empty')
    n = found.count
    ids = struct.unpack_from(f'<{n}i', data, found.ids_offset)
    for field, offset in zip(_COLUMNS, found.column_offsets):
        values = struct.unpack_from(f'<{n}d', data, offset)
        if not all(map(math.isfinite, values)):
            index = next(i for i, value in enumerate(values) if not math.isfinite(value))
            raise MalformedStateMatrix(
                field, f'is not finite ({values[index]}) for robot id {ids[index]}')
    # Linear in the robots, whatever a hostile peer sends: one set, one pass.
    unique = set(ids)
    if len(unique) != n:
        seen: set[int] = set()
        repeated: set[int] = set()
        for robot_id in ids:
            (repeated if robot_id in seen else seen).add(robot_id)
        raise MalformedStateMatrix('ids', f'duplicate ids {_some(sorted(repeated))}')
    if found.leader_id != NO_LEADER and found.leader_id not in unique:
        raise MalformedStateMatrix(
            'leader_id', f'{found.leader_id} is not one of the ids {_some(list(ids))}')
    return found


_SHOWN_IDS = 10


def _some(ids: list[int]) -> str:
    """Format ids for an error message: all of a few, the first ten and the count of many."""
    if len(ids) <= _SHOWN_IDS:
        return str(ids)
    return f'[{", ".join(map(str, ids[:_SHOWN_IDS]))}, ...] ({len(ids)} in all)'


def parse(data: bytes) -> SiteStates:
    """Read serialized StateMatrix bytes into arrays; raise MalformedStateMatrix if invalid."""
    found = layout(data)
    n = found.count
    ids = np.frombuffer(data, dtype='<i4', count=n, offset=found.ids_offset)
    x, y, vx, vy, theta = (np.frombuffer(data, dtype='<f8', count=n, offset=offset)
                           for offset in found.column_offsets)
    return SiteStates(
        site=found.site, seq=found.seq, stamp_ns=found.stamp_ns, frame_id=found.frame_id,
        leader_id=found.leader_id, ids=ids, positions=np.column_stack((x, y)),
        velocities=np.column_stack((vx, vy)), theta=theta)


def _pad(out: bytearray, size: int) -> None:
    out += bytes(-(len(out) - _BODY) % size)


def _put_string(out: bytearray, text: str) -> None:
    raw = text.encode('utf-8')
    _pad(out, 4)
    out += _U32.pack(len(raw) + 1)
    out += raw
    out += b'\x00'


def _stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    if not -2**31 <= sec < 2**31:
        raise MalformedStateMatrix('header.stamp', f'{stamp_ns} ns does not fit int32 seconds')
    return sec, nanosec


def serialize(states: SiteStates) -> bytes:
    """Write ``states`` as serialized StateMatrix bytes (what rclpy would publish)."""
    sec, nanosec = _stamp(states.stamp_ns)
    out = bytearray(ENCAPSULATION)
    out += _STAMP.pack(sec, nanosec)
    _put_string(out, states.frame_id)
    _put_string(out, states.site)
    _pad(out, 8)
    out += _SEQ_LEADER.pack(states.seq, states.leader_id)
    n = states.count
    out += _U32.pack(n)
    out += np.ascontiguousarray(states.ids, dtype='<i4').tobytes()
    for column in (states.positions[:, 0], states.positions[:, 1], states.velocities[:, 0],
                   states.velocities[:, 1], states.theta):
        _pad(out, 4)
        out += _U32.pack(n)
        if n:
            _pad(out, 8)
            out += np.ascontiguousarray(column, dtype='<f8').tobytes()
    return bytes(out)


def restamp(data: bytes, stamp_ns: int) -> bytes:
    """Return a copy of serialized StateMatrix ``data`` with ``header.stamp`` = ``stamp_ns``."""
    sec, nanosec = _stamp(stamp_ns)
    out = bytearray(data)
    _STAMP.pack_into(out, _BODY, sec, nanosec)
    return bytes(out)
