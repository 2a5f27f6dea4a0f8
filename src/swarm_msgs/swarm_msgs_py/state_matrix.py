"""Conversion between ``swarm_msgs/StateMatrix`` and numpy arrays, with validation.

Pure module: it imports neither rclpy nor the generated message classes at import time, so
it is usable (and tested) without a ROS graph. ``to_msg`` imports the message class lazily.

Units and frames follow the message: positions in metres and velocities in m/s in the site's
arena frame, headings in radians counter-clockwise from the arena's +x axis.
"""

from __future__ import annotations

import array
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from swarm_msgs_py.errors import MalformedStateMatrix

NO_LEADER = -1

_INT32 = np.iinfo(np.int32)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]


class _Stamp(Protocol):
    sec: int
    nanosec: int


class _Header(Protocol):
    stamp: _Stamp
    frame_id: str


class StateMatrixLike(Protocol):
    """The attributes of a ``swarm_msgs/StateMatrix`` that the conversion reads."""

    header: _Header
    site: str
    seq: int
    leader_id: int
    ids: Any
    x: Any
    y: Any
    vx: Any
    vy: Any
    theta: Any


@dataclass(frozen=True)
class SiteStates:
    """One site's robot states as arrays.

    Attributes:
        site: Name of the site that measured the states.
        seq: The site's message counter.
        stamp_ns: Measurement time, nanoseconds of the site clock (header stamp).
        frame_id: Arena frame of the positions and velocities.
        leader_id: Id of the leader robot among ``ids``, or ``NO_LEADER``.
        ids: Robot ids, shape (N,), int32, unique.
        positions: Arena positions, shape (N, 2), m.
        velocities: Arena velocities, shape (N, 2), m/s.
        theta: Headings, shape (N,), rad.

    """

    site: str
    seq: int
    stamp_ns: int
    frame_id: str
    leader_id: int
    ids: IntArray
    positions: FloatArray
    velocities: FloatArray
    theta: FloatArray

    def __post_init__(self) -> None:
        """Check shapes, finiteness and uniqueness; raise MalformedStateMatrix if wrong."""
        n = self.ids.shape[0] if self.ids.ndim == 1 else -1
        if n < 0:
            raise MalformedStateMatrix(
                'ids', f'must be one-dimensional, got shape {self.ids.shape}')
        if self.positions.shape != (n, 2):
            raise MalformedStateMatrix(
                'x/y', f'positions have shape {self.positions.shape}, expected ({n}, 2)')
        if self.velocities.shape != (n, 2):
            raise MalformedStateMatrix(
                'vx/vy', f'velocities have shape {self.velocities.shape}, expected ({n}, 2)')
        if self.theta.shape != (n,):
            raise MalformedStateMatrix(
                'theta', f'has shape {self.theta.shape}, expected ({n},)')
        if not self.site:
            raise MalformedStateMatrix('site', 'is empty')
        if self.seq < 0:
            raise MalformedStateMatrix('seq', f'is negative ({self.seq})')
        # One reduction per array on the hot path; the per-field search only on failure.
        if not (np.isfinite(self.positions).all() and np.isfinite(self.velocities).all()
                and np.isfinite(self.theta).all()):
            self._raise_first_non_finite()
        if n > 1:
            ordered = np.sort(self.ids)
            repeated = ordered[1:][ordered[1:] == ordered[:-1]]
            if repeated.size:
                raise MalformedStateMatrix('ids', f'duplicate ids {np.unique(repeated).tolist()}')
        if self.leader_id != NO_LEADER and not (self.ids == self.leader_id).any():
            raise MalformedStateMatrix(
                'leader_id', f'{self.leader_id} is not one of the ids {self.ids.tolist()}')

    def _raise_first_non_finite(self) -> None:
        for field, column in (('x', self.positions[:, 0]), ('y', self.positions[:, 1]),
                              ('vx', self.velocities[:, 0]), ('vy', self.velocities[:, 1]),
                              ('theta', self.theta)):
            bad = ~np.isfinite(column)
            if bad.any():
                index = int(np.flatnonzero(bad)[0])
                raise MalformedStateMatrix(
                    field, f'is not finite ({column[index]}) for robot id {self.ids[index]}')

    @property
    def count(self) -> int:
        """Number of robots."""
        return int(self.ids.shape[0])

    @property
    def leader_index(self) -> int | None:
        """Column of the leader, or None when the site has no leader."""
        if self.leader_id == NO_LEADER:
            return None
        return int(np.flatnonzero(self.ids == self.leader_id)[0])

    @classmethod
    def from_columns(cls, *, site: str, seq: int, stamp_ns: int, frame_id: str,
                     ids: Any, x: Any, y: Any, vx: Any, vy: Any, theta: Any,
                     leader_id: int = NO_LEADER) -> SiteStates:
        """Build from per-field sequences of equal length, naming the first field that is off."""
        ids_array = np.asarray(ids)
        if ids_array.ndim != 1:
            raise MalformedStateMatrix(
                'ids', f'must be one-dimensional, got shape {ids_array.shape}')
        if ids_array.dtype != np.int32:
            wide = ids_array.astype(np.int64)
            if ((wide < _INT32.min) | (wide > _INT32.max)).any():
                raise MalformedStateMatrix('ids', 'values do not fit int32')
            ids_array = wide.astype(np.int32)
        n = ids_array.shape[0]
        block = np.empty((5, n), dtype=np.float64)
        for row, (field, values) in enumerate(
                (('x', x), ('y', y), ('vx', vx), ('vy', vy), ('theta', theta))):
            column = np.asarray(values, dtype=np.float64)
            if column.shape != (n,):
                raise MalformedStateMatrix(field, f'has {column.size} values for {n} ids')
            block[row] = column
        return cls(
            site=site, seq=int(seq), stamp_ns=int(stamp_ns), frame_id=frame_id,
            leader_id=int(leader_id), ids=ids_array,
            positions=block[0:2].T, velocities=block[2:4].T, theta=block[4])


def from_msg(msg: StateMatrixLike, expected_site: str | None = None) -> SiteStates:
    """Convert a received StateMatrix to arrays; raise MalformedStateMatrix if it is invalid.

    Args:
        msg: The received message.
        expected_site: The site this topic belongs to, if the receiver knows it: a matrix of
            another site (a namespace or site parameter mixed up) is then rejected too.

    """
    check_site(msg.site, expected_site)
    stamp = msg.header.stamp
    return SiteStates.from_columns(
        site=msg.site, seq=msg.seq, stamp_ns=stamp.sec * 1_000_000_000 + stamp.nanosec,
        frame_id=msg.header.frame_id, leader_id=msg.leader_id, ids=msg.ids,
        x=msg.x, y=msg.y, vx=msg.vx, vy=msg.vy, theta=msg.theta)


def check_site(site: str, expected_site: str | None) -> None:
    """Raise MalformedStateMatrix if ``site`` is not ``expected_site`` (None accepts any)."""
    if expected_site is not None and site != expected_site:
        raise MalformedStateMatrix(
            'site', f'is {site!r}, expected {expected_site!r} on this topic '
            '(check the namespaces and the site parameters)')


def _doubles(values: FloatArray) -> array.array[float]:
    # array.array is the message setters' fast path; a numpy array would be checked per item.
    return array.array('d', np.ascontiguousarray(values, dtype=np.float64).tobytes())


def fill_msg(states: SiteStates, msg: Any) -> Any:
    """Write ``states`` into an existing StateMatrix message and return it."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(states.stamp_ns, 1_000_000_000)
    msg.header.frame_id = states.frame_id
    msg.site = states.site
    msg.seq = states.seq
    msg.leader_id = states.leader_id
    msg.ids = array.array('i', np.ascontiguousarray(states.ids, dtype=np.int32).tobytes())
    msg.x = _doubles(states.positions[:, 0])
    msg.y = _doubles(states.positions[:, 1])
    msg.vx = _doubles(states.velocities[:, 0])
    msg.vy = _doubles(states.velocities[:, 1])
    msg.theta = _doubles(states.theta)
    return msg


def to_msg(states: SiteStates) -> Any:
    """Build a new ``swarm_msgs/StateMatrix`` from ``states``."""
    from swarm_msgs.msg import StateMatrix
    return fill_msg(states, StateMatrix())
