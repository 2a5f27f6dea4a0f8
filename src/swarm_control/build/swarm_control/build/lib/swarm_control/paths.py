"""Leader paths: circle (the paper's), figure-eight, waypoint polyline, hold.

Pure module. A path maps time to the leader's reference position and velocity. It is unit
agnostic: lengths and speeds are in whatever units the caller uses (arena metres and seconds in
the leader node, model units when the model is stepped). Time 0 is the start of the path (the
leader node starts its clock when it starts); ``phase`` shifts where on the path it starts.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
import math
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from swarm_control.errors import PathError

FloatArray = npt.NDArray[np.float64]


class LeaderPath(Protocol):
    """A leader trajectory: reference position and velocity at time t."""

    def position(self, t: float) -> FloatArray:
        """Return the reference position at time t, shape (2,)."""

    def velocity(self, t: float) -> FloatArray:
        """Return the reference velocity, the time derivative of the position, shape (2,)."""

    def outline(self, points: int) -> FloatArray:
        """Return ``points`` positions along one lap of the path, shape (points, 2)."""


def _finite_point(name: str, value: Sequence[float] | FloatArray) -> FloatArray:
    point = np.asarray(value, dtype=np.float64)
    if point.shape != (2,) or not np.isfinite(point).all():
        raise PathError(f'{name} must be two finite numbers, got {list(value)}')
    return point


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise PathError(f'{name} must be finite and > 0, got {value}')
    return float(value)


def _check_loop(path: CirclePath | FigureEightPath) -> None:
    """Validate (and store as an array) the centre, radius, speed and phase of a closed path."""
    object.__setattr__(path, 'center', _finite_point('center', path.center))
    _positive('radius', path.radius)
    _positive('speed', path.speed)
    if not math.isfinite(path.phase):
        raise PathError(f'phase must be finite, got {path.phase}')


@dataclass(frozen=True)
class CirclePath:
    """Constant-speed circle (the paper's leader path).

    Attributes:
        center: Centre, shape (2,).
        radius: Radius (> 0).
        speed: Speed along the path (> 0).
        phase: Angle of the start point from +x, rad.
        clockwise: Direction of travel (counter-clockwise by default).

    """

    center: FloatArray
    radius: float
    speed: float
    phase: float = 0.0
    clockwise: bool = False

    def __post_init__(self) -> None:
        """Validate the parameters; raise PathError naming the bad one."""
        _check_loop(self)

    @property
    def angular_rate(self) -> float:
        """Signed angular rate, rad per time unit."""
        return (-1.0 if self.clockwise else 1.0) * self.speed / self.radius

    def position(self, t: float) -> FloatArray:
        """Return the reference position at time t."""
        angle = self.phase + self.angular_rate * t
        return self.center + self.radius * np.array([math.cos(angle), math.sin(angle)])

    def velocity(self, t: float) -> FloatArray:
        """Return the reference velocity at time t."""
        angle = self.phase + self.angular_rate * t
        return self.radius * self.angular_rate * np.array([-math.sin(angle), math.cos(angle)])

    def outline(self, points: int) -> FloatArray:
        """Return ``points`` positions around the circle."""
        angles = self.phase + np.linspace(0.0, 2.0 * math.pi, points)
        return self.center + self.radius * np.column_stack((np.cos(angles), np.sin(angles)))


@dataclass(frozen=True)
class FigureEightPath:
    """Figure-eight (lemniscate of Gerono), lobes along x, at a given mean speed.

    x = c_x + a sin(s), y = c_y + (a / 2) sin(2 s), with s = phase + w t and w chosen so that
    one lap takes ``perimeter / speed`` (the speed varies along the lap, mean = ``speed``).

    Attributes:
        center: Crossing point of the eight, shape (2,).
        radius: Half-width a of the eight along x (> 0); it is a/2 tall each side.
        speed: Mean speed along the path (> 0).
        phase: Start parameter s, rad.

    """

    center: FloatArray
    radius: float
    speed: float
    phase: float = 0.0
    rate: float = field(init=False)

    def __post_init__(self) -> None:
        """Validate the parameters and compute the parameter rate from the arc length."""
        _check_loop(self)
        s = np.linspace(0.0, 2.0 * math.pi, 4001)
        arc = np.hypot(np.cos(s), np.cos(2.0 * s)) * self.radius
        perimeter = float(np.sum((arc[1:] + arc[:-1]) / 2.0 * np.diff(s)))
        object.__setattr__(self, 'rate', 2.0 * math.pi * self.speed / perimeter)

    def position(self, t: float) -> FloatArray:
        """Return the reference position at time t."""
        s = self.phase + self.rate * t
        return self.center + self.radius * np.array([math.sin(s), 0.5 * math.sin(2.0 * s)])

    def velocity(self, t: float) -> FloatArray:
        """Return the reference velocity at time t."""
        s = self.phase + self.rate * t
        return self.radius * self.rate * np.array([math.cos(s), math.cos(2.0 * s)])

    def outline(self, points: int) -> FloatArray:
        """Return ``points`` positions along one lap."""
        s = self.phase + np.linspace(0.0, 2.0 * math.pi, points)
        return self.center + self.radius * np.column_stack((np.sin(s), 0.5 * np.sin(2.0 * s)))


@dataclass(frozen=True)
class WaypointPath:
    """Constant-speed polyline through waypoints; loops back to the first one if ``loop``.

    Without ``loop`` the leader stops (zero velocity) at the last waypoint.

    Attributes:
        waypoints: Shape (K, 2), K >= 2, consecutive points distinct.
        speed: Speed along the path (> 0).
        loop: Whether to close the polyline and go round forever.
        phase: Start offset along the path, as a fraction of one lap in [0, 1).

    """

    waypoints: FloatArray
    speed: float
    loop: bool = True
    phase: float = 0.0
    _cumulative: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate the waypoints; precompute the cumulative arc length."""
        points = np.asarray(self.waypoints, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 2:
            raise PathError(f'waypoints must be at least two (x, y) points, got {points.shape}')
        if not np.isfinite(points).all():
            raise PathError('waypoints must be finite')
        if self.loop:
            points = np.vstack((points, points[:1]))
        lengths = np.hypot(*np.diff(points, axis=0).T)
        if (lengths == 0.0).any():
            raise PathError(
                f'consecutive waypoints must differ (segment {int(np.argmin(lengths))} is empty)')
        _positive('speed', self.speed)
        if not (math.isfinite(self.phase) and 0.0 <= self.phase < 1.0):
            raise PathError(f'phase must be in [0, 1), got {self.phase}')
        object.__setattr__(self, 'waypoints', points)
        object.__setattr__(self, '_cumulative', np.concatenate(([0.0], np.cumsum(lengths))))

    @property
    def length(self) -> float:
        """Length of one lap (or of the open polyline)."""
        return float(self._cumulative[-1])

    def _distance(self, t: float) -> tuple[float, bool]:
        distance = self.phase * self.length + self.speed * t
        if self.loop:
            return distance % self.length, False
        if distance >= self.length:
            return self.length, True
        return max(distance, 0.0), False

    def _segment(self, distance: float) -> int:
        index = int(np.searchsorted(self._cumulative, distance, side='right')) - 1
        return min(max(index, 0), len(self._cumulative) - 2)

    def position(self, t: float) -> FloatArray:
        """Return the reference position at time t."""
        distance, _ = self._distance(t)
        index = self._segment(distance)
        start, end = self.waypoints[index], self.waypoints[index + 1]
        span = self._cumulative[index + 1] - self._cumulative[index]
        return start + (end - start) * ((distance - self._cumulative[index]) / span)

    def velocity(self, t: float) -> FloatArray:
        """Return the reference velocity at time t (zero once an open path has ended)."""
        distance, ended = self._distance(t)
        if ended:
            return np.zeros(2)
        index = self._segment(distance)
        direction = self.waypoints[index + 1] - self.waypoints[index]
        return direction / float(np.hypot(*direction)) * self.speed

    def outline(self, points: int) -> FloatArray:
        """Return the polyline's vertices (``points`` is ignored: the vertices are exact)."""
        return self.waypoints.copy()


@dataclass(frozen=True)
class HoldPath:
    """A leader that holds still at ``center``.

    Attributes:
        center: The hold point, shape (2,).

    """

    center: FloatArray

    def __post_init__(self) -> None:
        """Validate the point."""
        object.__setattr__(self, 'center', _finite_point('center', self.center))

    def position(self, t: float) -> FloatArray:
        """Return the hold point."""
        return self.center.copy()

    def velocity(self, t: float) -> FloatArray:
        """Return zero velocity."""
        return np.zeros(2)

    def outline(self, points: int) -> FloatArray:
        """Return the hold point alone."""
        return self.center[None, :].copy()


def _circle(p: dict[str, Any]) -> LeaderPath:
    return CirclePath(center=p['center'], radius=p['radius'], speed=p['speed'],
                      phase=p.get('phase', 0.0), clockwise=p.get('clockwise', False))


def _figure_eight(p: dict[str, Any]) -> LeaderPath:
    return FigureEightPath(center=p['center'], radius=p['radius'], speed=p['speed'],
                           phase=p.get('phase', 0.0))


def _waypoints(p: dict[str, Any]) -> LeaderPath:
    return WaypointPath(waypoints=np.asarray(p['waypoints'], dtype=np.float64).reshape(-1, 2),
                        speed=p['speed'], loop=p.get('loop', True), phase=p.get('phase', 0.0))


def _hold(p: dict[str, Any]) -> LeaderPath:
    return HoldPath(center=p['center'])


PATH_KINDS: dict[str, Callable[[dict[str, Any]], LeaderPath]] = {
    'circle': _circle,
    'figure_eight': _figure_eight,
    'waypoints': _waypoints,
    'hold': _hold,
}
"""Registry of path kinds: name -> factory taking a dict of the path's parameters."""


def make_path(kind: str, **params: Any) -> LeaderPath:
    """Build a path of ``kind`` (a key of PATH_KINDS) from its parameters.

    Args:
        kind: ``circle``, ``figure_eight``, ``waypoints`` or ``hold``.
        **params: ``center``, ``radius``, ``speed``, ``phase``, ``clockwise`` (circle),
            ``waypoints`` (flat or (K, 2)), ``loop`` (waypoints), as the kind needs.

    Returns:
        The path.

    """
    try:
        factory = PATH_KINDS[kind]
    except KeyError:
        raise PathError(f'unknown path {kind!r}; choose one of {sorted(PATH_KINDS)}') from None
    try:
        return factory(params)
    except KeyError as missing:
        raise PathError(f'path {kind!r} needs parameter {missing}') from None


def scaled(path: LeaderPath, length_scale: float, time_scale: float
           ) -> Callable[[float], tuple[FloatArray, FloatArray]]:
    """Return ``path`` (arena units) as a model-unit trajectory t_model -> (y, dy/dt).

    Args:
        path: A path in arena metres and seconds.
        length_scale: Metres per model length unit.
        time_scale: Seconds per model time unit.

    Returns:
        A callable giving the position and velocity in model units at model time t.

    """
    def motion(t_model: float) -> tuple[FloatArray, FloatArray]:
        t = t_model * time_scale
        return (path.position(t) / length_scale,
                path.velocity(t) * (time_scale / length_scale))
    return motion


PATH_PARAMETERS: tuple[str, ...] = ('path', 'radius_m', 'speed_mps', 'center', 'phase_rad',
                                    'clockwise', 'waypoints', 'loop')
"""The leader node's path parameters, arena metres and seconds."""


def path_from_parameters(values: Mapping[str, Any]) -> LeaderPath:
    """Build the leader's path from the leader node's parameter values (PATH_PARAMETERS).

    ``waypoints`` is a flat list [x0, y0, x1, y1, ...] in metres; ``phase_rad`` is the start
    angle of a circle or figure-eight (and, divided by 2 pi, the start fraction of a
    waypoint lap).
    """
    try:
        kind = str(values['path'])
        phase = float(values['phase_rad'])
        flat = [float(v) for v in values['waypoints']]
        if kind == 'waypoints' and len(flat) % 2:
            raise PathError(f'waypoints must hold x, y pairs, got {len(flat)} numbers')
        return make_path(
            kind, center=[float(v) for v in values['center']],
            radius=float(values['radius_m']), speed=float(values['speed_mps']),
            phase=(phase / (2.0 * math.pi)) % 1.0 if kind == 'waypoints' else phase,
            clockwise=bool(values['clockwise']), waypoints=flat, loop=bool(values['loop']))
    except KeyError as missing:
        raise PathError(f'missing path parameter {missing}') from None
