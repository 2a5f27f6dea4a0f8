"""The map from a site's arena frame to the one swarm frame every site's controller models.

Pure module (numpy only). Each site measures and commands its robots in its own arena frame
(metres on its floor); the swarm is one area that every site plays at its own scale. A
``FrameMap`` takes arena coordinates into the swarm frame:

    p_swarm = scale * R(rotation) p_arena + offset      (positions, m)
    v_swarm = scale * R(rotation) v_arena               (velocities, m/s)
    theta_swarm = theta_arena + rotation                (headings, rad)

``inverse`` is the map back; ``fit`` the map that plays a swarm area on an arena, as large as
it fits and centred. Written as text (a parameter value) a map is ``scale,rotation_rad,
offset_x,offset_y``; ``site_maps`` reads ``site=scale,rotation_rad,offset_x,offset_y``
entries.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt
from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.errors import FrameMapError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FrameMap:
    """Arena frame to swarm frame: scale, then rotation, then offset.

    Attributes:
        scale: Swarm metres per arena metre (> 0).
        rotation_rad: Rotation of the arena's axes in the swarm frame, rad.
        offset: Where the arena's origin lies in the swarm frame (x, y), m.

    """

    scale: float = 1.0
    rotation_rad: float = 0.0
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        """Reject a scale that is not finite and positive, or a non-finite rotation/offset."""
        if isinstance(self.scale, bool) or not isinstance(self.scale, (int, float)) \
                or not math.isfinite(self.scale) or self.scale <= 0.0:
            raise FrameMapError(f'frame map scale must be finite and > 0, got {self.scale!r}')
        if not math.isfinite(self.rotation_rad):
            raise FrameMapError(
                f'frame map rotation_rad must be finite, got {self.rotation_rad!r}')
        if len(self.offset) != 2 or not all(math.isfinite(v) for v in self.offset):
            raise FrameMapError(
                f'frame map offset must be two finite numbers (x, y), got {self.offset!r}')

    @property
    def is_identity(self) -> bool:
        """Whether the map leaves every coordinate as it is."""
        return self.scale == 1.0 and self.rotation_rad == 0.0 and self.offset == (0.0, 0.0)

    def _linear(self) -> FloatArray:
        cos_r, sin_r = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        return self.scale * np.array([[cos_r, -sin_r], [sin_r, cos_r]])

    def positions(self, points: npt.ArrayLike) -> FloatArray:
        """Return arena positions in the swarm frame: shape (..., 2), m."""
        return self.velocities(points) + np.asarray(self.offset, dtype=np.float64)

    def velocities(self, vectors: npt.ArrayLike) -> FloatArray:
        """Return arena velocities or displacements in the swarm frame: shape (..., 2), m/s."""
        array = _pairs(vectors)
        return np.asarray(array @ self._linear().T, dtype=np.float64)

    def headings(self, theta: npt.ArrayLike) -> FloatArray:
        """Return arena headings, rad, in the swarm frame, wrapped to (-pi, pi]."""
        values = np.asarray(theta, dtype=np.float64)
        if self.rotation_rad == 0.0:
            return values.copy()
        return np.asarray(wrap_angle(values + self.rotation_rad), dtype=np.float64)

    def inverse(self) -> FrameMap:
        """Return the map from the swarm frame back to this arena frame."""
        linear_only = FrameMap(1.0 / self.scale, -self.rotation_rad)
        ox, oy = (-float(v) for v in linear_only.velocities(self.offset))
        return FrameMap(1.0 / self.scale, wrap_angle(-self.rotation_rad), (ox, oy))

    def text(self) -> str:
        """Return the map as ``scale,rotation_rad,offset_x,offset_y`` (``parse`` reads it)."""
        return ','.join(repr(float(v)) for v in (self.scale, self.rotation_rad, *self.offset))

    def as_list(self) -> list[float]:
        """Return ``[scale, rotation_rad, offset_x, offset_y]`` (a double-array parameter)."""
        return [float(self.scale), float(self.rotation_rad), *map(float, self.offset)]

    @classmethod
    def from_values(cls, values: Sequence[float]) -> FrameMap:
        """Build from ``[scale, rotation_rad, offset_x, offset_y]``; raise FrameMapError."""
        items = list(values)
        if len(items) != 4:
            raise FrameMapError(
                f'a frame map is [scale, rotation_rad, offset_x, offset_y], got {items!r}')
        try:
            scale, rotation, x, y = (float(v) for v in items)
        except (TypeError, ValueError):
            raise FrameMapError(f'a frame map takes four numbers, got {items!r}') from None
        return cls(scale, rotation, (x, y))

    @classmethod
    def parse(cls, text: str) -> FrameMap:
        """Read ``scale,rotation_rad,offset_x,offset_y``; raise FrameMapError naming it."""
        parts = [part.strip() for part in str(text).split(',')]
        try:
            numbers = [float(part) for part in parts]
        except ValueError:
            raise FrameMapError(
                f'frame map {text!r} must be scale,rotation_rad,offset_x,offset_y') from None
        return cls.from_values(numbers)

    @classmethod
    def fit(cls, arena_min: Sequence[float], arena_max: Sequence[float],
            area_min: Sequence[float], area_max: Sequence[float]) -> FrameMap:
        """Return the map that plays the swarm area on the arena: as large as fits, centred.

        No rotation; the scale is the swarm area's size over the arena's along the axis that
        binds, so the whole swarm area lies inside the arena's image.

        Raises:
            FrameMapError: A corner pair that is not finite with max > min on both axes.

        """
        low, high = _box(arena_min, arena_max, 'arena')
        area_low, area_high = _box(area_min, area_max, 'swarm area')
        scale = float(max((area_high - area_low) / (high - low)))
        # Arena centre onto area centre.
        offset = (area_low + area_high) / 2.0 - scale * (low + high) / 2.0
        return cls(scale, 0.0, (float(offset[0]), float(offset[1])))


def _pairs(values: npt.ArrayLike) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim == 0 or array.shape[-1] != 2:
        raise FrameMapError(f'expected (x, y) pairs (shape (..., 2)), got shape {array.shape}')
    return array


def _box(low: Sequence[float], high: Sequence[float],
         name: str) -> tuple[FloatArray, FloatArray]:
    lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    finite = bool(np.isfinite(lo).all() and np.isfinite(hi).all())
    if lo.shape != (2,) or hi.shape != (2,) or not finite or not (hi > lo).all():
        raise FrameMapError(f'{name} must be [x, y] corners, finite, max > min on both axes; '
                            f'got {list(low)} to {list(high)}')
    return lo, hi


def area_in_swarm(frame_map: FrameMap, arena_min: Sequence[float],
                  arena_max: Sequence[float]) -> FloatArray:
    """Return the arena's four corners in the swarm frame, (4, 2), m (counter-clockwise)."""
    lo, hi = _box(arena_min, arena_max, 'arena')
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return frame_map.positions(corners)


def site_maps(entries: Iterable[str]) -> dict[str, FrameMap]:
    """Read ``site=scale,rotation_rad,offset_x,offset_y`` entries into maps by site.

    Raises:
        FrameMapError: An entry without ``=``, an empty site, a site named twice, or a map
            ``FrameMap.parse`` refuses; the message names the entry.

    """
    maps: dict[str, FrameMap] = {}
    for entry in entries:
        site, sep, text = str(entry).partition('=')
        site = site.strip()
        if not sep or not site or site in maps:
            raise FrameMapError(f'frame map entry {entry!r} must be '
                                'site=scale,rotation_rad,offset_x,offset_y, each site once')
        try:
            maps[site] = FrameMap.parse(text)
        except FrameMapError as error:
            raise FrameMapError(f'frame map entry {entry!r}: {error}') from None
    return maps
