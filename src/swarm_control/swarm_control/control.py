"""The controller's and the leader's pure core: one model step per period, leader steering.

No rclpy, no messages: the nodes file their states in a ``state_book.StateBook`` and call
``follower_commands`` on the merged swarm every period (the model steps one control period
from the measured states; ``limits.limit_commands`` clamps the result), and
``leader_velocity`` for the leader robot. ``ControllerConfig`` validates the controller's live
settings together. Arena units (m, m/s, s, rad) unless stated; the model runs in model units
through ``units.ModelScale``.

Frames: states arrive in their own site's arena frame (the wire carries them unchanged);
each site's ``swarm_msgs_py.frame_map.FrameMap`` (``site_frame_maps``) takes them into the one
swarm frame the model runs in, and the new velocities go back into the local arena frame
before the limits (speed, turn, walls: the site's own metres) apply. Identity maps for every
site are the single shared arena of before.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import math
from typing import Any

import numpy as np
import numpy.typing as npt
from swarm_control import model, paths, prediction, units
from swarm_control.errors import ModelError, SettingsError
from swarm_control.limits import (limit_commands, Limits, MAX_CONTROL_POINT_M,
                                  TurnLimiter)
from swarm_control.plausibility import Plausibility
from swarm_control.state_book import MergedSwarm
from swarm_msgs_py.errors import FrameMapError
from swarm_msgs_py.frame_map import FrameMap, site_maps

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]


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


def followers(swarm: MergedSwarm) -> npt.NDArray[np.bool_]:
    """Return the rows the controller commands: the local robots but the leader, (N,)."""
    commanded = swarm.local.copy()
    if swarm.leader_index is not None:
        commanded[swarm.leader_index] = False
    return commanded


def _control_point_offsets(swarm: MergedSwarm, control_point_m: float,
                           site_points: Mapping[str, float] | None) -> FloatArray:
    points = site_points or {}
    return np.array([points.get(site, control_point_m) for site in swarm.sites],
                    dtype=np.float64)


def control_points(swarm: MergedSwarm, control_point_m: float,
                   site_points: Mapping[str, float] | None = None) -> FloatArray:
    """Return the positions the model uses, (N, 2), m: each robot at its control point.

    A robot whose driver tracks the point ``l`` ahead of its centre
    (``swarm_msgs_py.kinematics.PointTracking``) is that point to the model; ``l`` is
    ``site_points[site]`` for the sites listed there, else ``control_point_m`` (every site's
    robots alike); 0 leaves a robot at its centre. Every site's controller must place every
    robot at the same point: a swarm modelled at points by one site and centres by another
    loses its cohesion.
    """
    return _at_offsets(swarm, _control_point_offsets(swarm, control_point_m, site_points))


def _at_offsets(swarm: MergedSwarm, offsets: FloatArray) -> FloatArray:
    positions = swarm.positions.copy()
    positions[:, 0] += offsets * np.cos(swarm.theta)
    positions[:, 1] += offsets * np.sin(swarm.theta)
    return positions


_IDENTITY = FrameMap()


@dataclass(frozen=True)
class SwarmView:
    """Every robot of a merged swarm in the swarm frame.

    Attributes:
        positions: (N, 2), swarm m.
        velocities: (N, 2), swarm m/s.

    """

    positions: FloatArray
    velocities: FloatArray


def to_swarm_frame(swarm: MergedSwarm, positions: FloatArray, velocities: FloatArray,
                   frame_maps: Mapping[str, FrameMap] | None) -> SwarmView:
    """Map rows of ``swarm`` (each in its site's arena frame) into the swarm frame.

    Each row goes through ``frame_maps[its site]``; a site not listed is taken as identity.
    """
    maps = frame_maps or {}
    out_positions = positions.copy()
    out_velocities = velocities.copy()
    sites = np.asarray(swarm.sites, dtype=object)
    for site, frame_map in maps.items():
        rows = sites == site
        if frame_map.is_identity or not rows.any():
            continue
        out_positions[rows] = frame_map.positions(positions[rows])
        out_velocities[rows] = frame_map.velocities(velocities[rows])
    return SwarmView(out_positions, out_velocities)


def local_frame_map(swarm: MergedSwarm,
                    frame_maps: Mapping[str, FrameMap] | None) -> FrameMap:
    """Return the map of the local site's arena (identity without local rows or entry)."""
    local = np.flatnonzero(swarm.local)
    if not frame_maps or local.size == 0:
        return _IDENTITY
    return frame_maps.get(swarm.sites[int(local[0])], _IDENTITY)


def follower_commands(swarm: MergedSwarm, params: model.MorseParams, scale: units.ModelScale,
                      period_s: float, limits: Limits, *, method: str = 'rk4',
                      cutoff: float | None = None, limiter: TurnLimiter | None = None,
                      now_s: float = 0.0, control_point_m: float = 0.0,
                      site_points: Mapping[str, float] | None = None,
                      frame_maps: Mapping[str, FrameMap] | None = None,
                      predict: str | None = None) -> Commands:
    """Step the model one control period from the measured states; command local followers.

    The leader (if known) is extrapolated at its measured velocity over the period; the model
    integrates every other robot (local and remote) and the local followers' new velocities,
    mapped to m/s, become their commands after ``limit_commands``.

    With ``control_point_m`` > 0 the robots track their control points (their drivers use
    ``PointTracking`` at that distance; ``site_points`` names other distances per site): the
    model takes them at those points (``control_points``), and a local follower's velocity
    is its last command while the limiter remembers it, since that is the point's velocity.
    The measured velocity would be the lagging centre's; a model restarted from it every
    period loses each turn the robot has not completed yet, and the swarm falls behind.
    The remembered command is this controller's, unless the limiter is ``sent_by_filter``
    (a safety filter's echo of what it sent, a brake or an operator stop included).

    The model runs in the swarm frame: every robot's control point and velocity, taken in its
    own site's arena frame, go through that site's ``frame_maps`` entry (``to_swarm_frame``;
    ``scale`` is then model units per swarm metre), and the new velocities come back through
    the inverse of the local site's map before ``limit_commands`` applies the local limits.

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
        control_point_m: Distance of the robots' control points ahead of their centres,
            m; 0: the robots track their centres' velocity.
        site_points: Control point distances of the sites whose robots differ, m.
        frame_maps: Each site's arena-to-swarm map; a site not listed (or None): identity.
        predict: How rows older than now (``swarm.ages``: a merge that did not
            extrapolate) are first predicted to now, one of ``prediction.PREDICTIONS``
            (``model`` needs ``swarm.local_past``; without it, ``model_remote``), or None:
            taken as they are.

    Returns:
        The commands of the local robots other than the leader (``model_velocities`` in
        the local arena frame too).

    Raises:
        ModelError: The step gave a non-finite command (``limiter`` is then left as it was).

    """
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise SettingsError(f'period_s must be finite and > 0, got {period_s}')
    commanded = followers(swarm)
    ids = swarm.ids[commanded]
    for name, value in (('control_point_m', control_point_m), *(site_points or {}).items()):
        if not (math.isfinite(value) and 0.0 <= value <= MAX_CONTROL_POINT_M):
            raise SettingsError(f'control point of {name} must be in '
                                f'[0, {MAX_CONTROL_POINT_M}] m, got {value}')
    limiter = limiter or TurnLimiter()
    offsets = _control_point_offsets(swarm, control_point_m, site_points)
    arena_positions = _at_offsets(swarm, offsets)
    arena_velocities = swarm.velocities.copy()
    tracking_points = commanded & (offsets > 0.0)
    arena_velocities[tracking_points] = limiter.commanded_velocities(
        swarm.ids[tracking_points], swarm.velocities[tracking_points], now_s)
    view = to_swarm_frame(swarm, arena_positions, arena_velocities, frame_maps)
    positions = scale.positions_to_model(view.positions)
    velocities = scale.velocities_to_model(view.velocities)
    if predict is not None:
        positions, velocities = _predicted(
            swarm, positions, velocities, predict, params, scale, period_s, cutoff,
            float(scale.velocities_to_model(np.array(limits.max_speed_mps))),
            past=_local_past_view(swarm, offsets, frame_maps, scale, arena_positions,
                                  arena_velocities) if predict == 'model' else None)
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
    desired = local_frame_map(swarm, frame_maps).inverse().velocities(
        scale.velocities_to_arena(new.velocities[commanded]))
    references = limiter.references(ids, arena_velocities[commanded], swarm.theta[commanded],
                                    now_s)
    limited = limit_commands(arena_positions[commanded], references, desired, limits, period_s)
    finite = np.isfinite(limited).all(axis=1)
    if not finite.all():
        # Before the limiter remembers anything: no state survives from a step that failed.
        raise ModelError(f'the model step gave non-finite commands for robot ids '
                         f'{ids[~finite].tolist()}')
    limiter.remember(ids, limited, now_s)
    return Commands(ids=ids, velocities=limited, model_velocities=desired)


def _local_past_view(swarm: MergedSwarm, offsets: FloatArray,
                     frame_maps: Mapping[str, FrameMap] | None, scale: units.ModelScale,
                     arena_positions: FloatArray, arena_velocities: FloatArray
                     ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """Every row with the local ones at ``swarm.local_past`` (model units), and the ages."""
    past = swarm.local_past
    if past is None:
        return None
    local = np.flatnonzero(swarm.local)
    positions = arena_positions.copy()
    velocities = arena_velocities.copy()
    positions[local] = past.positions
    positions[local, 0] += offsets[local] * np.cos(past.theta)
    positions[local, 1] += offsets[local] * np.sin(past.theta)
    # A robot tracking its control point: the point's velocity is not the centre's measured
    # one; its present command (the limiter's) stands in for the earlier one.
    centres = local[offsets[local] <= 0.0]
    velocities[centres] = past.velocities[offsets[local] <= 0.0]
    ages = swarm.ages.copy()
    ages[local] = past.ages
    view = to_swarm_frame(swarm, positions, velocities, frame_maps)
    return (scale.positions_to_model(view.positions), scale.velocities_to_model(view.velocities),
            ages / scale.time_scale_s)


def _predicted(swarm: MergedSwarm, positions: FloatArray, velocities: FloatArray,
               predict: str, params: model.MorseParams, scale: units.ModelScale,
               period_s: float, cutoff: float | None, max_speed: float,
               past: tuple[FloatArray, FloatArray, FloatArray] | None
               ) -> tuple[FloatArray, FloatArray]:
    """Return the rows (model units) predicted to now from their ``swarm.ages``."""
    if predict not in prediction.PREDICTIONS:
        raise SettingsError(f'predict must be one of {prediction.PREDICTIONS} or None, '
                            f'got {predict!r}')
    if len(swarm.ages) != len(positions):
        raise SettingsError(f'predict needs the ages of the {len(positions)} rows, got '
                            f'{len(swarm.ages)}')
    ages = swarm.ages / scale.time_scale_s
    linear = prediction.extrapolate_linear(positions, velocities, ages)
    if predict == 'linear' or swarm.local.all():
        return linear, velocities
    step = scale.time_to_model(period_s)
    remote = ~swarm.local
    if past is None:
        # model_remote, or model without a local matrix as old as the remote ones.
        return prediction.predict_with_model(
            positions, velocities, ages, remote, params, leader_index=swarm.leader_index,
            max_step=step, cutoff=cutoff, max_speed=max_speed)
    past_positions, past_velocities, past_ages = past
    predicted_x, predicted_v = prediction.predict_with_model(
        past_positions, past_velocities, past_ages, np.ones(len(positions), dtype=bool),
        params, leader_index=swarm.leader_index, max_step=step, cutoff=cutoff,
        max_speed=max_speed)
    # The local robots are known now: only the remote rows are taken from the prediction.
    return (np.where(remote[:, None], predicted_x, linear),
            np.where(remote[:, None], predicted_v, velocities))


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
        raise SettingsError(f'gain_per_s must be >= 0, got {gain_per_s}')
    if not (math.isfinite(max_speed_mps) and max_speed_mps > 0.0):
        raise SettingsError(f'max_speed_mps must be > 0, got {max_speed_mps}')
    command = path.velocity(t_s) + gain_per_s * (path.position(t_s) - measured_position)
    speed = float(np.hypot(*command))
    if speed > max_speed_mps:
        command = command * (max_speed_mps / speed)
    return np.asarray(command, dtype=np.float64)


GAIN_NAMES: tuple[str, ...] = ('C0', 'Cl', 'Cr', 'Ca', 'lr', 'la', 'alpha', 'beta')
"""The MorseParams fields, also the controller's live gain parameters."""

SETTING_NAMES: tuple[str, ...] = (
    *GAIN_NAMES, 'length_scale_m', 'time_scale_s', 'max_speed_mps', 'max_turn_rate_rps',
    'arena_min', 'arena_max', 'arena_margin_m', 'integrator', 'cutoff', 'stale_timeout_s',
    'extrapolate_states', 'max_robots', 'input_margin_m', 'max_input_speed_mps',
    'clock_tolerance_s', 'control_point_m', 'site_control_points', 'site_frame_maps',
    'remote_prediction', 'remote_stale_timeout_s')
"""The controller's live settings: the keys of ``ControllerConfig.from_values``."""

_DEFAULT_PLAUSIBILITY = Plausibility()
OPTIONAL_SETTINGS: dict[str, Any] = {
    'extrapolate_states': True,
    'max_robots': _DEFAULT_PLAUSIBILITY.max_robots,
    'input_margin_m': _DEFAULT_PLAUSIBILITY.position_margin_m,
    'max_input_speed_mps': _DEFAULT_PLAUSIBILITY.max_speed_mps,
    'clock_tolerance_s': _DEFAULT_PLAUSIBILITY.clock_tolerance_s,
    'control_point_m': 0.0,
    'site_control_points': (),
    'site_frame_maps': (),
    'remote_prediction': 'model',
    'remote_stale_timeout_s': 2.0}
"""The settings ``ControllerConfig.from_values`` may be given without, and their defaults."""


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
        plausibility: What an incoming state matrix may hold to be used (the arena is
            ``limits``' arena).
        control_point_m: The robots' control point ahead of their centres, m
            (``follower_commands``); 0: their centres.
        site_points: Control point distances of the sites whose robots differ, m.
        frame_maps: Each site's arena-to-swarm map (a site not listed: identity).
        prediction: With ``extrapolate``, how the remote robots are predicted to now
            (``prediction.PREDICTIONS``; the local ones: along their velocities).
        remote_stale_timeout_s: Remote states older than this are left out, s.

    """

    params: model.MorseParams
    scale: units.ModelScale
    limits: Limits
    integrator: str
    cutoff: float | None
    stale_timeout_s: float
    extrapolate: bool = True
    plausibility: Plausibility = _DEFAULT_PLAUSIBILITY
    control_point_m: float = 0.0
    site_points: Mapping[str, float] = field(default_factory=dict)
    frame_maps: Mapping[str, FrameMap] = field(default_factory=dict)
    prediction: str = 'model'
    remote_stale_timeout_s: float = 2.0

    @property
    def merge_extrapolates(self) -> bool:
        """Whether ``StateBook.merge`` extrapolates (else ``follower_commands`` predicts)."""
        return self.extrapolate and self.prediction == 'linear'

    @property
    def predict(self) -> str | None:
        """The ``predict`` argument of ``follower_commands``."""
        return None if self.merge_extrapolates or not self.extrapolate else self.prediction

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> ControllerConfig:
        """Build from parameter values (names as the controller node's).

        Keys: ``SETTING_NAMES`` (those of ``OPTIONAL_SETTINGS`` may be left out: their
        defaults); ``cutoff`` 0 means all pairs.

        Raises:
            ControlError: A missing or bad setting (``SettingsError``), or gains or scales
                the model refuses (``ModelError``, ``ScaleError``); the message names it.

        """
        missing = [name for name in SETTING_NAMES
                   if name not in values and name not in OPTIONAL_SETTINGS]
        if missing:
            raise SettingsError(f'missing settings {missing}')
        params = model.MorseParams(**{name: float(values[name]) for name in GAIN_NAMES})
        scale = units.ModelScale(float(values['length_scale_m']), float(values['time_scale_s']))
        arena_min, arena_max = list(values['arena_min']), list(values['arena_max'])
        if len(arena_min) != 2 or len(arena_max) != 2:
            raise SettingsError(
                f'arena_min and arena_max must be [x, y], got {arena_min} and {arena_max}')
        limits = Limits(
            max_speed_mps=float(values['max_speed_mps']),
            max_turn_rate_rps=float(values['max_turn_rate_rps']),
            arena_min=(float(arena_min[0]), float(arena_min[1])),
            arena_max=(float(arena_max[0]), float(arena_max[1])),
            arena_margin_m=float(values['arena_margin_m']))
        integrator = str(values['integrator'])
        if integrator not in model.INTEGRATORS:
            raise SettingsError(
                f'integrator must be one of {model.INTEGRATORS}, got {integrator!r}')
        cutoff = float(values['cutoff'])
        if not (math.isfinite(cutoff) and cutoff >= 0.0):
            raise SettingsError(f'cutoff must be >= 0 (0 = all pairs), got {cutoff}')
        timeout = float(values['stale_timeout_s'])
        if not (math.isfinite(timeout) and timeout > 0.0):
            raise SettingsError(f'stale_timeout_s must be > 0, got {timeout}')
        values = {**OPTIONAL_SETTINGS, **values}
        extrapolate = values['extrapolate_states']
        if not isinstance(extrapolate, bool):
            raise SettingsError(f'extrapolate_states must be true or false, got {extrapolate!r}')
        max_robots = values['max_robots']
        if isinstance(max_robots, bool) or not isinstance(max_robots, int):
            raise SettingsError(f'max_robots must be an integer, got {max_robots!r}')
        plausibility = Plausibility(
            max_robots=max_robots, arena_min=limits.arena_min, arena_max=limits.arena_max,
            position_margin_m=float(values['input_margin_m']),
            max_speed_mps=float(values['max_input_speed_mps']),
            clock_tolerance_s=float(values['clock_tolerance_s']))
        control_point = float(values['control_point_m'])
        if not (math.isfinite(control_point) and 0.0 <= control_point <= MAX_CONTROL_POINT_M):
            raise SettingsError(f'control_point_m must be in [0, {MAX_CONTROL_POINT_M}] m, '
                                f'got {control_point}')
        try:
            frame_maps = site_maps(values['site_frame_maps'])
        except FrameMapError as error:
            raise SettingsError(f'site_frame_maps: {error}') from None
        remote_prediction = values['remote_prediction']
        if remote_prediction not in prediction.PREDICTIONS:
            raise SettingsError(f'remote_prediction must be one of {prediction.PREDICTIONS}, '
                                f'got {remote_prediction!r}')
        remote_timeout = float(values['remote_stale_timeout_s'])
        if not (math.isfinite(remote_timeout) and remote_timeout > 0.0):
            raise SettingsError(f'remote_stale_timeout_s must be > 0, got {remote_timeout}')
        return cls(params=params, scale=scale, limits=limits, integrator=integrator,
                   cutoff=cutoff if cutoff > 0.0 else None, stale_timeout_s=timeout,
                   extrapolate=extrapolate, plausibility=plausibility,
                   control_point_m=control_point,
                   site_points=parse_site_points(values['site_control_points']),
                   frame_maps=frame_maps, prediction=str(remote_prediction),
                   remote_stale_timeout_s=remote_timeout)


def parse_site_points(entries: Sequence[str]) -> dict[str, float]:
    """Parse ``site=metres`` entries (``site_control_points``) into a mapping.

    Raises:
        SettingsError: An entry without ``=``, an empty site, a site named twice, or a
            distance that is not a number in [0, MAX_CONTROL_POINT_M].

    """
    points: dict[str, float] = {}
    for entry in entries:
        site, sep, text = str(entry).partition('=')
        site = site.strip()
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not site or site in points or not (
                math.isfinite(value) and 0.0 <= value <= MAX_CONTROL_POINT_M):
            raise SettingsError(
                f'site_control_points entry {entry!r} must be site=metres, each site once, '
                f'metres in [0, {MAX_CONTROL_POINT_M}]')
        points[site] = value
    return points
