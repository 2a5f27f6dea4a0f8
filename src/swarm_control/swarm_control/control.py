"""The controller's and the leader's pure core: merge site states, step the model, limit commands.

No rclpy, no messages: the nodes convert messages to
``swarm_msgs_py.state_matrix.SiteStates`` (a plain, validated dataclass) and call this
module. Arena units (m, m/s, s, rad) unless stated; the model runs in model units through
``units.ModelScale``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from swarm_control import model, paths, units
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

# Below this speed (m/s) a robot's heading is taken from its measured theta, not its velocity.
_HEADING_FROM_VELOCITY_MIN_MPS = 0.01
# Outside the arena, the inward velocity component is at least this fraction of max speed.
_RETURN_SPEED_FRACTION = 0.25


class ControlError(ValueError):
    """Invalid limits or inputs of the controller core; the message names the problem."""


@dataclass(frozen=True)
class MergedSwarm:
    """Every fresh robot the site knows, merged by (site, id), arena units.

    Attributes:
        sites: Site of each robot, length N.
        ids: Id of each robot within its site, shape (N,).
        positions: Shape (N, 2), m.
        velocities: Shape (N, 2), m/s.
        theta: Shape (N,), rad.
        local: True for the robots of this site, shape (N,).
        leader_index: Row of the leader, or None when no fresh leader state is known.
        frame_id: Arena frame of the local states.
        stale: Sites left out for being older than the timeout, site -> age in s.

    """

    sites: tuple[str, ...]
    ids: IntArray
    positions: FloatArray
    velocities: FloatArray
    theta: FloatArray
    local: npt.NDArray[np.bool_]
    leader_index: int | None
    frame_id: str
    stale: dict[str, float] = field(default_factory=dict)

    @property
    def local_count(self) -> int:
        """Number of local robots (the leader included if it is local)."""
        return int(self.local.sum())

    @property
    def remote_count(self) -> int:
        """Number of remote robots."""
        return int((~self.local).sum())


class StateBook:
    """The newest state matrix of the local site and of each remote site.

    A matrix older (by stamp) than the one held for its site is ignored, so reordered
    deliveries cannot move robots back in time.
    """

    def __init__(self, local_site: str) -> None:
        """Create an empty book for ``local_site``."""
        if not local_site:
            raise ControlError('local_site must not be empty')
        self.local_site = local_site
        self._local: SiteStates | None = None
        self._remote: dict[str, SiteStates] = {}
        self.stale_ages: dict[str, float] = {}

    def update_local(self, states: SiteStates) -> bool:
        """Keep ``states`` as the local site's newest; return False if it was older."""
        if self._local is not None and states.stamp_ns < self._local.stamp_ns:
            return False
        self._local = states
        return True

    def update_remote(self, states: SiteStates) -> bool:
        """Keep ``states`` as its site's newest; False if older or it claims the local site."""
        if states.site == self.local_site:
            return False
        held = self._remote.get(states.site)
        if held is not None and states.stamp_ns < held.stamp_ns:
            return False
        self._remote[states.site] = states
        return True

    @property
    def known_sites(self) -> list[str]:
        """Sites with a held matrix, local first."""
        return ([self.local_site] if self._local is not None else []) + sorted(self._remote)

    def merge(self, now_ns: int, stale_timeout_s: float, *,
              extrapolate: bool = False) -> MergedSwarm | None:
        """Merge the fresh matrices; None when there is no fresh local matrix.

        Args:
            now_ns: The node clock now, ns.
            stale_timeout_s: Matrices older than this (by header stamp) are left out.
            extrapolate: Predict every position to ``now_ns`` at its measured velocity
                (x + v age), compensating the tracker's and the link's delay.

        Returns:
            The merged swarm, or None if the local states are missing or stale (the stale
            ages are then in ``stale_ages``).

        """
        self.stale_ages = self._stale_ages(now_ns, stale_timeout_s)
        if self._local is None or self.local_site in self.stale_ages:
            return None
        fresh = [self._local] + [s for site, s in sorted(self._remote.items())
                                 if site not in self.stale_ages]
        sites: list[str] = []
        leader_index: int | None = None
        for number, states in enumerate(fresh):
            if states.leader_id != NO_LEADER and leader_index is None:
                leader_index = len(sites) + int(np.flatnonzero(states.ids == states.leader_id)[0])
            sites.extend([self.local_site if number == 0 else states.site] * len(states.ids))
        local = np.zeros(len(sites), dtype=bool)
        local[:len(self._local.ids)] = True
        positions = []
        for states in fresh:
            age_s = max(now_ns - states.stamp_ns, 0) * 1e-9 if extrapolate else 0.0
            positions.append(states.positions.reshape(-1, 2)
                             + age_s * states.velocities.reshape(-1, 2))
        return MergedSwarm(
            sites=tuple(sites), ids=np.concatenate([s.ids for s in fresh]).astype(np.int32),
            positions=np.vstack(positions),
            velocities=np.vstack([s.velocities.reshape(-1, 2) for s in fresh]),
            theta=np.concatenate([s.theta for s in fresh]), local=local,
            leader_index=leader_index, frame_id=self._local.frame_id,
            stale=dict(self.stale_ages))

    def _stale_ages(self, now_ns: int, stale_timeout_s: float) -> dict[str, float]:
        held = ([(self.local_site, self._local)] if self._local is not None else [])
        held += sorted(self._remote.items())
        ages = {site: (now_ns - states.stamp_ns) * 1e-9 for site, states in held}
        return {site: age for site, age in ages.items() if age > stale_timeout_s}


@dataclass(frozen=True)
class Limits:
    """Per-robot command limits and the arena, m, m/s, rad/s.

    Attributes:
        max_speed_mps: Largest commanded speed (> 0).
        max_turn_rate_rps: Largest heading change per second of a command relative to the
            robot's current heading (> 0; large for holonomic robots).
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
                raise ControlError(f'{name} must be finite and > 0, got {value}')
        if not (math.isfinite(self.arena_margin_m) and self.arena_margin_m >= 0.0):
            raise ControlError(f'arena_margin_m must be >= 0, got {self.arena_margin_m}')
        low, high = np.asarray(self.arena_min, float), np.asarray(self.arena_max, float)
        if (low.shape != (2,) or high.shape != (2,) or not np.isfinite([low, high]).all()
                or not (low < high).all()):
            raise ControlError(
                f'arena_min {list(self.arena_min)} must be below arena_max '
                f'{list(self.arena_max)} in x and y')
        if (2 * self.arena_margin_m >= high - low).any():
            raise ControlError('arena_margin_m leaves no room inside the arena')


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Wrap angles to [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class TurnLimiter:
    """Remembers each robot's last commanded heading, to limit how fast commands turn.

    The reference of a robot's next command is its last commanded heading (if commanded
    within ``memory_s``), else its measured heading: its velocity's direction when moving,
    ``theta`` when nearly still. Limiting the command's turn rate, rather than its angle
    from the robot's heading, leaves the robot's own heading loop free to catch up at its
    own rate: anchoring to the measured heading slows the turns of a robot that lags its
    commands (as a unicycle does) to a crawl.
    """

    def __init__(self, memory_s: float = 1.0) -> None:
        """Forget a robot's last command after ``memory_s`` seconds (> 0)."""
        if not (math.isfinite(memory_s) and memory_s > 0.0):
            raise ControlError(f'memory_s must be finite and > 0, got {memory_s}')
        self.memory_s = memory_s
        self._last: dict[int, tuple[float, float]] = {}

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
        """Record the headings of the moving commands sent at ``now_s``."""
        for robot_id, (vx, vy) in zip(ids, commands):
            if vx != 0.0 or vy != 0.0:
                self._last[int(robot_id)] = (math.atan2(vy, vx), now_s)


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
        x period_s`` from the reference, the speed is at most ``max_speed_mps``, and last
        the arena rule: a robot near a wall never gets a velocity toward it, and one outside
        is sent back in.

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


@dataclass(frozen=True)
class Commands:
    """Velocities for the local followers.

    Attributes:
        ids: Robot ids, shape (M,).
        velocities: Limited command velocities, (M, 2), m/s.
        model_velocities: The model's new velocities before limiting, (M, 2), m/s.

    """

    ids: IntArray
    velocities: FloatArray
    model_velocities: FloatArray


def follower_commands(swarm: MergedSwarm, params: model.MorseParams, scale: units.ModelScale,
                      period_s: float, limits: Limits, *, method: str = 'rk4',
                      cutoff: float | None = None, limiter: TurnLimiter | None = None,
                      now_s: float = 0.0) -> Commands:
    """Step the model one control period from the measured states; command local followers.

    The leader (if known) is extrapolated at its measured velocity over the period; the model
    integrates every other robot (local and remote) and the local followers' new velocities,
    mapped to m/s, become their commands after ``limit_commands``.

    Args:
        swarm: The merged fresh states.
        params: Model gains (model units).
        scale: Model-to-arena scales.
        period_s: Control period, s.
        limits: Command limits and arena.
        method: Integrator, ``rk4`` or ``semi_implicit``.
        cutoff: Morse cutoff in model units, or None for all pairs.
        limiter: The caller's TurnLimiter (it remembers the commands it limits); None
            limits turns from the robots' measured headings.
        now_s: The time of the commands, s, for ``limiter``.

    Returns:
        The commands of the local robots other than the leader.

    """
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ControlError(f'period_s must be finite and > 0, got {period_s}')
    commanded = swarm.local.copy()
    if swarm.leader_index is not None:
        commanded[swarm.leader_index] = False
    ids = swarm.ids[commanded]
    limiter = limiter or TurnLimiter()
    positions = scale.positions_to_model(swarm.positions)
    velocities = scale.velocities_to_model(swarm.velocities)
    motion: model.LeaderMotion | None = None
    if swarm.leader_index is not None:
        leader_position = positions[swarm.leader_index].copy()
        leader_velocity = velocities[swarm.leader_index].copy()

        def extrapolated(t: float) -> tuple[FloatArray, FloatArray]:
            return leader_position + leader_velocity * t, leader_velocity
        motion = extrapolated
    new = model.step(model.SwarmState(0.0, positions, velocities),
                     scale.time_to_model(period_s), params, leader=motion,
                     leader_index=swarm.leader_index, method=method, cutoff=cutoff)
    desired = scale.velocities_to_arena(new.velocities[commanded])
    references = limiter.references(ids, swarm.velocities[commanded], swarm.theta[commanded],
                                    now_s)
    limited = limit_commands(swarm.positions[commanded], references, desired, limits, period_s)
    limiter.remember(ids, limited, now_s)
    return Commands(ids=ids, velocities=limited, model_velocities=desired)


def leader_velocity(path: paths.LeaderPath, t_s: float, measured_position: FloatArray,
                    gain_per_s: float, max_speed_mps: float) -> FloatArray:
    """Velocity that steers the leader robot along ``path``: feed-forward plus P correction.

    Args:
        path: The leader's path, arena metres and seconds.
        t_s: Time on the path's clock, s.
        measured_position: The leader robot's measured position, (2,), m.
        gain_per_s: Proportional gain on the position error, 1/s (>= 0).
        max_speed_mps: Speed limit, m/s (> 0).

    Returns:
        The command velocity, (2,), m/s, at most ``max_speed_mps``.

    """
    if not (math.isfinite(gain_per_s) and gain_per_s >= 0.0):
        raise ControlError(f'gain_per_s must be >= 0, got {gain_per_s}')
    if not (math.isfinite(max_speed_mps) and max_speed_mps > 0.0):
        raise ControlError(f'max_speed_mps must be > 0, got {max_speed_mps}')
    command = path.velocity(t_s) + gain_per_s * (path.position(t_s) - measured_position)
    speed = float(np.hypot(*command))
    if speed > max_speed_mps:
        command = command * (max_speed_mps / speed)
    return np.asarray(command, dtype=np.float64)


GAIN_NAMES: tuple[str, ...] = ('C0', 'Cl', 'Cr', 'Ca', 'lr', 'la', 'alpha', 'beta')
"""The MorseParams fields, also the controller's live gain parameters."""


@dataclass(frozen=True)
class ControllerConfig:
    """The controller's live settings, validated together.

    Attributes:
        params: Model gains (model units).
        scale: Model-to-arena scales.
        limits: Command limits and arena.
        integrator: ``rk4`` or ``semi_implicit``.
        cutoff: Morse cutoff, model units, or None for all pairs.
        stale_timeout_s: States older than this are left out, s.
        extrapolate: Predict delayed states to now at their measured velocity.

    """

    params: model.MorseParams
    scale: units.ModelScale
    limits: Limits
    integrator: str
    cutoff: float | None
    stale_timeout_s: float
    extrapolate: bool = True

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> ControllerConfig:
        """Build from parameter values (names as the controller node's); raise ControlError.

        Keys: the GAIN_NAMES, ``length_scale_m``, ``time_scale_s``, ``max_speed_mps``,
        ``max_turn_rate_rps``, ``arena_min``, ``arena_max``, ``arena_margin_m``,
        ``integrator``, ``cutoff`` (0 = all pairs), ``stale_timeout_s`` and
        ``extrapolate_states``.
        """
        try:
            params = model.MorseParams(**{name: float(values[name]) for name in GAIN_NAMES})
            scale = units.ModelScale(float(values['length_scale_m']),
                                     float(values['time_scale_s']))
            arena_min, arena_max = list(values['arena_min']), list(values['arena_max'])
            if len(arena_min) != 2 or len(arena_max) != 2:
                raise ControlError(
                    f'arena_min and arena_max must be [x, y], got {arena_min} and {arena_max}')
            limits = Limits(
                max_speed_mps=float(values['max_speed_mps']),
                max_turn_rate_rps=float(values['max_turn_rate_rps']),
                arena_min=(float(arena_min[0]), float(arena_min[1])),
                arena_max=(float(arena_max[0]), float(arena_max[1])),
                arena_margin_m=float(values['arena_margin_m']))
        except KeyError as missing:
            raise ControlError(f'missing setting {missing}') from None
        except (model.ModelError, units.ScaleError) as error:
            raise ControlError(str(error)) from None
        integrator = str(values['integrator'])
        if integrator not in model.INTEGRATORS:
            raise ControlError(
                f'integrator must be one of {model.INTEGRATORS}, got {integrator!r}')
        cutoff = float(values['cutoff'])
        if not (math.isfinite(cutoff) and cutoff >= 0.0):
            raise ControlError(f'cutoff must be >= 0 (0 = all pairs), got {cutoff}')
        try:
            timeout = float(values['stale_timeout_s'])
        except KeyError as missing:
            raise ControlError(f'missing setting {missing}') from None
        if not (math.isfinite(timeout) and timeout > 0.0):
            raise ControlError(f'stale_timeout_s must be > 0, got {timeout}')
        extrapolate = values.get('extrapolate_states', True)
        if not isinstance(extrapolate, bool):
            raise ControlError(f'extrapolate_states must be true or false, got {extrapolate!r}')
        return cls(params=params, scale=scale, limits=limits, integrator=integrator,
                   cutoff=cutoff if cutoff > 0.0 else None, stale_timeout_s=timeout,
                   extrapolate=extrapolate)
