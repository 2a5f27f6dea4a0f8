"""Plausibility limits on the state matrices that enter the controller from outside.

Pure module. ``swarm_msgs_py.state_matrix`` checks that a matrix is well formed (lengths,
finite values, unique ids); a well-formed matrix can still be absurd: vx = 1e300 overflows
the model into NaN, a stamp an hour ahead outranks every later matrix, 10,000 robots cost
seconds of model time per step. ``check_count`` runs on the raw column lengths before any
conversion, ``check_states`` on the converted ``SiteStates``; both raise
``ImplausibleStates`` naming the cause (a short key for per-cause logging) and the values.
Old stamps are not refused here: the staleness timeout leaves them out and reports them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math

import numpy as np
from swarm_control.errors import ImplausibleStates, SettingsError
from swarm_control.limits import arena_corners
from swarm_msgs_py.state_matrix import SiteStates

COUNT = 'robot count'
POSITION = 'position outside the arena'
SPEED = 'speed'
FUTURE_STAMP = 'stamp in the future'
CAUSES: tuple[str, ...] = (COUNT, POSITION, SPEED, FUTURE_STAMP)
"""The causes ``ImplausibleStates.cause`` takes."""


@dataclass(frozen=True)
class Plausibility:
    """What a state matrix may hold to be used at all.

    Attributes:
        max_robots: Most robots in one matrix (>= 1).
        arena_min: Lower-left corner of the arena (x, y), m.
        arena_max: Upper-right corner, m.
        position_margin_m: Positions may lie this far outside the arena, m (>= 0).
        max_speed_mps: Largest plausible measured speed, m/s (> 0).
        clock_tolerance_s: A stamp may be this far ahead of the receiver's clock, s (>= 0).

    """

    max_robots: int = 100
    arena_min: tuple[float, float] = (0.0, 0.0)
    arena_max: tuple[float, float] = (3.0, 3.0)
    position_margin_m: float = 1.0
    max_speed_mps: float = 2.0
    clock_tolerance_s: float = 0.5

    def __post_init__(self) -> None:
        """Reject limits that would refuse everything or nothing."""
        if isinstance(self.max_robots, bool) or int(self.max_robots) != self.max_robots \
                or self.max_robots < 1:
            raise SettingsError(f'max_robots must be an integer >= 1, got {self.max_robots}')
        for name in ('position_margin_m', 'clock_tolerance_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SettingsError(f'{name} must be finite and >= 0, got {value}')
        if not (math.isfinite(self.max_speed_mps) and self.max_speed_mps > 0.0):
            raise SettingsError(f'max_speed_mps must be finite and > 0, got {self.max_speed_mps}')
        arena_corners(self.arena_min, self.arena_max)


def check_count(column_lengths: Sequence[int], limits: Plausibility) -> None:
    """Refuse a matrix with too many robots, from its column lengths alone (O(1) per column).

    Raises:
        ImplausibleStates: The longest column exceeds ``limits.max_robots`` (cause ``COUNT``).

    """
    count = max(column_lengths, default=0)
    if count > limits.max_robots:
        raise ImplausibleStates(
            COUNT, f'{count} robots, more than max_robots {limits.max_robots}')


def check_states(states: SiteStates, now_ns: int, limits: Plausibility) -> None:
    """Refuse a well-formed matrix whose values no real site can measure.

    Args:
        states: The converted matrix.
        now_ns: The receiver's clock now, ns.
        limits: The limits.

    Raises:
        ImplausibleStates: Too many robots, a position beyond the arena's margin, a speed
            above the limit, or a stamp ahead of ``now_ns`` by more than the clock
            tolerance; the message names the first offending robot and its value.

    """
    check_count((states.count,), limits)
    ahead_s = (states.stamp_ns - now_ns) * 1e-9
    if ahead_s > limits.clock_tolerance_s:
        raise ImplausibleStates(
            FUTURE_STAMP, f'stamped {ahead_s:.3f} s ahead of this clock '
            f'(clock_tolerance_s {limits.clock_tolerance_s:g})')
    if states.count == 0:
        return
    low = np.asarray(limits.arena_min, float) - limits.position_margin_m
    high = np.asarray(limits.arena_max, float) + limits.position_margin_m
    outside = ((states.positions < low) | (states.positions > high)).any(axis=1)
    if outside.any():
        row = int(np.flatnonzero(outside)[0])
        x, y = (float(v) for v in states.positions[row])
        raise ImplausibleStates(
            POSITION, f'robot id {int(states.ids[row])} at ({x:.6g}, {y:.6g}) m, more than '
            f'{limits.position_margin_m:g} m outside the arena {list(limits.arena_min)}-'
            f'{list(limits.arena_max)}')
    # |v| compared squared against the square of the limit: 1e300 squared is inf, still > limit.
    with np.errstate(over='ignore'):
        speed_sq = np.square(states.velocities).sum(axis=1)
    too_fast = speed_sq > limits.max_speed_mps ** 2
    if too_fast.any():
        row = int(np.flatnonzero(too_fast)[0])
        vx, vy = (float(v) for v in states.velocities[row])
        raise ImplausibleStates(
            SPEED, f'robot id {int(states.ids[row])} moving at ({vx:.6g}, {vy:.6g}) m/s, '
            f'faster than the limit of {limits.max_speed_mps:g} m/s')
