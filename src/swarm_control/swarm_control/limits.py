"""Command limits: the turn rate, the speed and the arena walls, per robot type.

Pure module. ``limit_commands`` turns the model's desired velocities into commands a site's
robots may be sent; ``TurnLimiter`` remembers each robot's last commanded heading, from which
the next command's turn is counted. Arena units (m, m/s, s, rad).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt
from swarm_control.errors import ControlError, SettingsError
from swarm_msgs_py.angles import wrap_angle

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

# Below this speed (m/s) a robot's heading is taken from its measured theta, not its velocity.
_HEADING_FROM_VELOCITY_MIN_MPS = 0.01
# Outside the arena, the inward velocity component is at least this fraction of max speed.
_RETURN_SPEED_FRACTION = 0.25
MAX_CONTROL_POINT_M = 0.5
"""A control point further ahead of a robot's centre than this is not the robot's, m."""


def arena_corners(arena_min: object, arena_max: object,
                  error: type[ControlError] = SettingsError) -> tuple[FloatArray, FloatArray]:
    """Return an arena's (min, max) corners as arrays; raise ``error`` unless min < max, finite.

    The one check of an arena rectangle, for the limits, the plausibility checks and the
    safety filter (each names its own error class).
    """
    low = np.asarray(arena_min, dtype=float)
    high = np.asarray(arena_max, dtype=float)
    if (low.shape != (2,) or high.shape != (2,) or not np.isfinite([low, high]).all()
            or not (low < high).all()):
        raise error(f'arena_min {list(low)} must be below arena_max {list(high)} in x and y, '
                    'both finite')
    return low, high


@dataclass(frozen=True)
class Limits:
    """Per-robot command limits and the arena, m, m/s, rad/s.

    Attributes:
        max_speed_mps: Largest commanded speed (> 0).
        max_turn_rate_rps: Largest heading change per second of the commands, counted from
            the robot's previous command (``TurnLimiter``) (> 0; large for holonomic robots).
        arena_min: Lower-left corner of the allowed area (x, y), m.
        arena_max: Upper-right corner, m.
        arena_margin_m: Within this distance of a wall, velocity toward the wall is removed.

    """

    max_speed_mps: float = 0.3
    max_turn_rate_rps: float = 3.0
    arena_min: tuple[float, float] = (0.0, 0.0)
    arena_max: tuple[float, float] = (3.0, 3.0)
    arena_margin_m: float = 0.1

    def __post_init__(self) -> None:
        """Reject non-positive limits and an empty arena."""
        for name in ('max_speed_mps', 'max_turn_rate_rps'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise SettingsError(f'{name} must be finite and > 0, got {value}')
        if not (math.isfinite(self.arena_margin_m) and self.arena_margin_m >= 0.0):
            raise SettingsError(f'arena_margin_m must be >= 0, got {self.arena_margin_m}')
        low, high = arena_corners(self.arena_min, self.arena_max)
        if (2 * self.arena_margin_m >= high - low).any():
            raise SettingsError('arena_margin_m leaves no room inside the arena')


class TurnLimiter:
    """Remembers each robot's last command: its heading, to limit how fast commands turn.

    The reference of a robot's next command is its last commanded heading (if commanded
    within ``memory_s``), else its measured heading: its velocity's direction when moving,
    ``theta`` when nearly still. Limiting the command's turn rate, rather than its angle
    from the robot's heading, leaves the robot's own heading loop free to catch up at its
    own rate: anchoring to the measured heading slows the turns of a robot that lags its
    commands (as a unicycle does) to a crawl.
    """

    def __init__(self, memory_s: float = 1.0, sent_by_filter: bool = False) -> None:
        """Forget a robot's last command after ``memory_s`` seconds (> 0).

        With ``sent_by_filter`` a safety filter sends the robots their commands: only what
        it reports sending (``remember_sent``) is a point's velocity, and ``remember``
        keeps the headings alone. Otherwise a step that runs before the filter's echo of
        the previous one would overwrite that echo with the controller's own command.
        """
        if not (math.isfinite(memory_s) and memory_s > 0.0):
            raise SettingsError(f'memory_s must be finite and > 0, got {memory_s}')
        self.memory_s = memory_s
        self.sent_by_filter = sent_by_filter
        self._last: dict[int, tuple[float, float]] = {}
        self._velocity: dict[int, tuple[float, float, float]] = {}

    def commanded_velocities(self, ids: IntArray, measured: FloatArray,
                             now_s: float) -> FloatArray:
        """Return each robot's last command if sent within ``memory_s``, else ``measured``.

        For robots that track their control point (``PointTracking``): the point moves at
        its last command, which the measured velocity of the centre only approximates.
        """
        result = np.array(measured, dtype=np.float64).reshape(-1, 2)
        for row, robot_id in enumerate(ids):
            last = self._velocity.get(int(robot_id))
            if last is not None and now_s - last[2] <= self.memory_s:
                result[row] = last[:2]
        return result

    def references(self, ids: IntArray, velocities: FloatArray, theta: FloatArray,
                   now_s: float) -> FloatArray:
        """Return the reference heading of each robot, (M,), rad."""
        moving = np.hypot(velocities[:, 0], velocities[:, 1]) > _HEADING_FROM_VELOCITY_MIN_MPS
        result = np.where(moving, np.arctan2(velocities[:, 1], velocities[:, 0]), theta)
        for row, robot_id in enumerate(ids):
            last = self._last.get(int(robot_id))
            if last is not None and now_s - last[1] <= self.memory_s:
                result[row] = last[0]
        return np.asarray(result, dtype=np.float64)

    def remember(self, ids: IntArray, commands: FloatArray, now_s: float) -> None:
        """Record the commands sent at ``now_s`` (the headings of the moving ones).

        With ``sent_by_filter`` only the headings: the velocities come from the filter.

        A non-finite command (or time) is never recorded: a NaN heading kept here would be
        every later command's reference, so one bad step would poison all that follow.
        """
        if not math.isfinite(now_s):
            return
        for robot_id, (vx, vy) in zip(ids, commands):
            if math.isfinite(vx) and math.isfinite(vy):
                if not self.sent_by_filter:
                    self._velocity[int(robot_id)] = (float(vx), float(vy), now_s)
                if vx != 0.0 or vy != 0.0:
                    self._last[int(robot_id)] = (math.atan2(vy, vx), now_s)

    def remember_sent(self, ids: IntArray, commands: FloatArray, now_s: float) -> None:
        """Record the velocities the robots were actually sent at ``now_s`` (after a filter).

        A safety filter between the controller and the drivers may brake or deflect a
        command: the velocity it sent is what the robot's control point does, so it replaces
        the controller's own command as the point's velocity (``commanded_velocities``). The
        headings the turn limit counts from stay the controller's (``remember``).
        """
        if not math.isfinite(now_s):
            return
        for robot_id, (vx, vy) in zip(ids, commands):
            if math.isfinite(vx) and math.isfinite(vy):
                self._velocity[int(robot_id)] = (float(vx), float(vy), now_s)

    def headings(self) -> dict[int, float]:
        """Return the remembered heading of each robot, rad (for tests and diagnostics)."""
        return {robot_id: heading for robot_id, (heading, _) in self._last.items()}


def limit_commands(positions: FloatArray, references: FloatArray, desired: FloatArray,
                   limits: Limits, period_s: float) -> FloatArray:
    """Clamp desired velocities to the turn rate, the speed limit and the arena.

    Args:
        positions: Measured positions of the commanded robots, (M, 2), m.
        references: Headings the turn limit counts from, (M,), rad
            (``TurnLimiter.references``: the last command's, else the robot's).
        desired: Desired velocities, (M, 2), m/s.
        limits: The limits.
        period_s: Control period, s (the turn allowed per command is rate x period).

    Returns:
        The limited velocities, (M, 2), m/s: the heading turns at most ``max_turn_rate_rps
        x period_s`` from the reference (counter-clockwise for a command exactly behind it:
        ``wrap_angle`` keeps pi), the speed is at most ``max_speed_mps``, and last the arena
        rule: a robot near a wall never gets a velocity toward it, and one outside is sent
        back in.

    """
    desired = np.array(desired, dtype=np.float64).reshape(-1, 2)
    speed = np.minimum(np.hypot(desired[:, 0], desired[:, 1]), limits.max_speed_mps)
    wanted = np.arctan2(desired[:, 1], desired[:, 0])
    max_turn = limits.max_turn_rate_rps * period_s
    heading = references + np.clip(wrap_angle(wanted - references), -max_turn, max_turn)
    result = speed[:, None] * np.column_stack((np.cos(heading), np.sin(heading)))
    low = np.asarray(limits.arena_min, float)
    high = np.asarray(limits.arena_max, float)
    return_speed = _RETURN_SPEED_FRACTION * limits.max_speed_mps
    for axis in (0, 1):
        component = result[:, axis]
        near_low = positions[:, axis] < low[axis] + limits.arena_margin_m
        near_high = positions[:, axis] > high[axis] - limits.arena_margin_m
        component[near_low & (component < 0.0)] = 0.0
        component[near_high & (component > 0.0)] = 0.0
        outside_low = positions[:, axis] < low[axis]
        outside_high = positions[:, axis] > high[axis]
        component[outside_low] = np.maximum(component[outside_low], return_speed)
        component[outside_high] = np.minimum(component[outside_high], -return_speed)
    speed = np.hypot(result[:, 0], result[:, 1])
    too_fast = speed > limits.max_speed_mps
    result[too_fast] *= (limits.max_speed_mps / speed[too_fast])[:, None]
    return result
