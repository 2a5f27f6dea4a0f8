"""Offline scenarios: load a scenario YAML, build the start, run the model, in arena units.

Pure module (numpy; YAML read by swarm_msgs_py.yaml_file). A scenario is given in arena metres
and seconds, like the live system; the model runs in model units through ``units.ModelScale``,
one step per control period (``rate_hz``), exactly as the controller steps it. See
config/experiment2.yaml.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
import math
import pathlib
from typing import Any

import numpy as np
import numpy.typing as npt
from swarm_control import model, paths, units
from swarm_control.errors import ModelError, PathError, ScaleError, ScenarioError, SettingsError
from swarm_control.limits import Limits, MAX_CONTROL_POINT_M
from swarm_control.prediction import PREDICTIONS
from swarm_msgs_py.yaml_file import read_yaml

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SiteSpec:
    """The robots of one site in a scenario.

    Attributes:
        name: Site name (``ucla``, ``uc``, ...).
        robots: Number of followers of the site.

    """

    name: str
    robots: int


@dataclass(frozen=True)
class LoopSettings:
    """Settings of the closed loop, arena units.

    Attributes:
        delay_s: One-way delay of every site-to-site link, s (the paper measured ~0.12 s).
        limits: Command limits and arena of every site's controller.
        stale_timeout_s: The controllers' staleness timeout, s.
        extrapolate: Whether the controllers predict delayed states to now.
        leader_gain_per_s: The leader node's proportional gain, 1/s.
        leader_max_speed_mps: The leader node's speed limit, m/s.
        robot: ``ideal`` (moves at its command) or ``unicycle`` (drives along its heading,
            turns toward the command at ``robot_heading_gain`` x heading error up to
            ``robot_max_turn_rate_rps``, forward speed = |command| cos(error) >= 0, changing
            by at most ``robot_max_accel_mps2``; as testbed_drivers' fleet_sim).
        robot_heading_gain: Unicycle yaw rate per radian of heading error, 1/s.
        robot_max_turn_rate_rps: Unicycle yaw-rate limit, rad/s.
        robot_max_accel_mps2: Unicycle acceleration limit, m/s^2.
        robot_control_point_m: If > 0, the unicycles track the point this far ahead of
            their centres (``PointTracking``, reversing allowed; the heading gain is then
            unused) and the controllers take them there (``control_point_m``).
        prediction: How the controllers predict remote states to now (with
            ``extrapolate``), one of ``prediction.PREDICTIONS`` (the controller's
            ``remote_prediction``).
        remote_stale_timeout_s: The controllers' staleness timeout of remote states, s.
        jitter_s: Each matrix's delay varies uniformly by up to this, +- s (seeded by the
            scenario's seed).
        loss: Fraction of the state matrices each link loses (seeded by the scenario's seed).
        loss_mode: ``drop``: a lost matrix never arrives (a latest-value link); ``retransmit``:
            it arrives ``2 delay_s + retransmit_floor_s`` late and holds every later matrix
            behind it (one TCP stream).
        retransmit_floor_s: The retransmission timeout's floor beyond the round trip, s.
        leader_known: The controllers know the leader's path and the shared clock: they take
            the leader at its path's point now instead of its delayed state.

    """

    delay_s: float = 0.124
    limits: Limits = Limits()
    stale_timeout_s: float = 0.5
    extrapolate: bool = True
    leader_gain_per_s: float = 1.0
    leader_max_speed_mps: float = 0.3
    robot: str = 'ideal'
    robot_heading_gain: float = 3.0
    robot_max_turn_rate_rps: float = 3.0
    robot_max_accel_mps2: float = 1.0
    robot_control_point_m: float = 0.0
    prediction: str = 'model'
    remote_stale_timeout_s: float = 2.0
    jitter_s: float = 0.0
    loss: float = 0.0
    loss_mode: str = 'drop'
    retransmit_floor_s: float = 0.2
    leader_known: bool = False


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, arena units (m, s) unless stated.

    Attributes:
        sites: The sites and their follower counts.
        leader_site: Site that owns the leader robot (None: no leader).
        leader_path: The leader's path in metres and seconds (None: no leader).
        duration_s: Simulated time, s.
        rate_hz: Steps per second (the controller's rate).
        scale: Model-to-arena scales.
        params: The model's gains (model units).
        integrator: ``rk4`` or ``semi_implicit``.
        cutoff: Morse cutoff in model units, or None for all pairs.
        region: Start region (xmin, ymin, xmax, ymax), m.
        min_separation_m: Smallest distance between two robots at the start, m.
        start_speed_mps: Speed of each follower at the start, random headings, m/s.
        seed: Random seed of the start.
        snapshots_s: Instants drawn in the snapshot figure, s.
        closed_loop: Run through per-site controllers, ideal robots and delayed links
            (``closed_loop.run_closed_loop``) with these settings; None: the model alone.

    """

    sites: tuple[SiteSpec, ...]
    leader_site: str | None
    leader_path: paths.LeaderPath | None
    duration_s: float
    rate_hz: float
    scale: units.ModelScale
    params: model.MorseParams
    integrator: str
    cutoff: float | None
    region: tuple[float, float, float, float]
    min_separation_m: float
    start_speed_mps: float
    seed: int
    snapshots_s: tuple[float, ...] = field(default=())
    closed_loop: LoopSettings | None = None


def _number(data: Mapping[str, Any], key: str, default: float | None = None, *,
            positive: bool = False) -> float:
    value = data.get(key, default)
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f'{key} must be a number, got {value!r}')
    if not math.isfinite(value) or (positive and value <= 0):
        raise ScenarioError(f'{key} must be finite{" and > 0" if positive else ""}, got {value}')
    return float(value)


def parse_scenario(data: Mapping[str, Any]) -> Scenario:
    """Validate a scenario mapping (as loaded from YAML) and build the Scenario."""
    if not isinstance(data, Mapping):
        raise ScenarioError('a scenario must be a mapping')
    known = {'duration_s', 'rate_hz', 'length_scale_m', 'time_scale_s', 'gains', 'integrator',
             'cutoff', 'leader', 'sites', 'start', 'seed', 'snapshots_s', 'closed_loop'}
    unknown = set(data) - known
    if unknown:
        raise ScenarioError(f'unknown keys {sorted(unknown)}; known: {sorted(known)}')
    raw_sites = data.get('sites')
    if not isinstance(raw_sites, list) or not raw_sites:
        raise ScenarioError('sites must be a non-empty list of {name, robots}')
    sites = []
    for entry in raw_sites:
        if not isinstance(entry, Mapping) or not isinstance(entry.get('name'), str):
            raise ScenarioError(f'each site needs a name: {entry!r}')
        robots = entry.get('robots')
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 0:
            raise ScenarioError(f'site {entry["name"]}: robots must be an integer >= 0')
        sites.append(SiteSpec(entry['name'], robots))
    if len({s.name for s in sites}) != len(sites):
        raise ScenarioError('site names must be unique')
    try:
        scale = units.ModelScale(
            _number(data, 'length_scale_m', units.DEFAULT_LENGTH_SCALE_M),
            _number(data, 'time_scale_s', units.DEFAULT_TIME_SCALE_S))
    except ScaleError as error:
        raise ScenarioError(str(error)) from None
    gains = data.get('gains') or {}
    if not isinstance(gains, Mapping):
        raise ScenarioError('gains must be a mapping of MorseParams fields')
    try:
        params = model.MorseParams().replace(**gains)
    except (ModelError, TypeError) as error:
        raise ScenarioError(f'gains: {error}') from None
    integrator = data.get('integrator', 'rk4')
    if integrator not in model.INTEGRATORS:
        raise ScenarioError(f'integrator must be one of {model.INTEGRATORS}, got {integrator!r}')
    cutoff = data.get('cutoff')
    if cutoff is not None:
        cutoff = _number(data, 'cutoff', positive=True)
    leader = data.get('leader')
    leader_site: str | None = None
    leader_path: paths.LeaderPath | None = None
    if leader is not None:
        if not isinstance(leader, Mapping):
            raise ScenarioError('leader must be a mapping')
        leader_site = str(leader.get('site', sites[0].name))
        if leader_site not in {s.name for s in sites}:
            raise ScenarioError(f'leader.site {leader_site!r} is not one of the sites')
        try:
            leader_path = paths.make_path(
                str(leader.get('path', 'circle')),
                center=leader.get('center', [0.0, 0.0]),
                radius=leader.get('radius_m', 1.0), speed=leader.get('speed_mps', 0.2),
                phase=leader.get('phase_rad', 0.0), clockwise=bool(leader.get('clockwise')),
                waypoints=leader.get('waypoints', []), loop=bool(leader.get('loop', True)))
        except (PathError, TypeError, ValueError) as error:
            raise ScenarioError(f'leader: {error}') from None
    start = data.get('start') or {}
    if not isinstance(start, Mapping):
        raise ScenarioError('start must be a mapping of region, min_separation_m, speed_mps')
    region = start.get('region', [0.0, 0.0, 2.0, 2.0])
    if (not isinstance(region, list) or len(region) != 4
            or not all(isinstance(v, (int, float)) for v in region)
            or not (region[0] < region[2] and region[1] < region[3])):
        raise ScenarioError(f'start.region must be [xmin, ymin, xmax, ymax], got {region!r}')
    seed = data.get('seed', 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScenarioError(f'seed must be an integer, got {seed!r}')
    snapshots = data.get('snapshots_s')
    duration = _number(data, 'duration_s', 60.0, positive=True)
    if snapshots is None:
        snapshots = list(np.linspace(0.0, duration, 6))
    if not isinstance(snapshots, list) or not all(isinstance(v, (int, float)) for v in snapshots):
        raise ScenarioError('snapshots_s must be a list of times in s')
    return Scenario(
        closed_loop=_loop_settings(data.get('closed_loop')),
        sites=tuple(sites), leader_site=leader_site, leader_path=leader_path,
        duration_s=duration, rate_hz=_number(data, 'rate_hz', 20.0, positive=True),
        scale=scale, params=params, integrator=integrator, cutoff=cutoff,
        region=(float(region[0]), float(region[1]), float(region[2]), float(region[3])),
        min_separation_m=_number(start, 'min_separation_m', 0.15, positive=True),
        start_speed_mps=_number(start, 'speed_mps', 0.0), seed=seed,
        snapshots_s=tuple(float(v) for v in snapshots))


def _loop_settings(data: Any) -> LoopSettings | None:
    if data is None:
        return None
    if not isinstance(data, Mapping):
        raise ScenarioError('closed_loop must be a mapping')
    known = {'delay_s', 'stale_timeout_s', 'extrapolate', 'leader_gain_per_s',
             'leader_max_speed_mps', 'max_speed_mps', 'max_turn_rate_rps', 'arena_min',
             'arena_max', 'arena_margin_m', 'robot', 'robot_heading_gain',
             'robot_max_turn_rate_rps', 'robot_max_accel_mps2', 'robot_control_point_m',
             'prediction', 'remote_stale_timeout_s', 'jitter_s', 'loss', 'loss_mode',
             'retransmit_floor_s', 'leader_known'}
    unknown = set(data) - known
    if unknown:
        raise ScenarioError(f'closed_loop: unknown keys {sorted(unknown)}; known: {sorted(known)}')
    defaults = Limits()
    try:
        limits = Limits(
            max_speed_mps=_number(data, 'max_speed_mps', defaults.max_speed_mps),
            max_turn_rate_rps=_number(data, 'max_turn_rate_rps', defaults.max_turn_rate_rps),
            arena_min=tuple(data.get('arena_min', defaults.arena_min)),
            arena_max=tuple(data.get('arena_max', defaults.arena_max)),
            arena_margin_m=_number(data, 'arena_margin_m', defaults.arena_margin_m))
    except (SettingsError, TypeError, ValueError) as error:
        raise ScenarioError(f'closed_loop: {error}') from None
    robot = data.get('robot', 'ideal')
    if robot not in ('ideal', 'unicycle'):
        raise ScenarioError(f"closed_loop: robot must be 'ideal' or 'unicycle', got {robot!r}")
    delay = _number(data, 'delay_s', 0.124)
    if delay < 0:
        raise ScenarioError(f'closed_loop: delay_s must be >= 0, got {delay}')
    control_point = _number(data, 'robot_control_point_m', 0.0)
    if not 0.0 <= control_point <= MAX_CONTROL_POINT_M:
        raise ScenarioError(f'closed_loop: robot_control_point_m must be in '
                            f'[0, {MAX_CONTROL_POINT_M}] m, got {control_point}')
    prediction = data.get('prediction', 'model')
    if prediction not in PREDICTIONS:
        raise ScenarioError(f'closed_loop: prediction must be one of {PREDICTIONS}, '
                            f'got {prediction!r}')
    loss = _number(data, 'loss', 0.0)
    if not 0.0 <= loss < 1.0:
        raise ScenarioError(f'closed_loop: loss must be in [0, 1), got {loss}')
    loss_mode = data.get('loss_mode', 'drop')
    if loss_mode not in ('drop', 'retransmit'):
        raise ScenarioError(f"closed_loop: loss_mode must be 'drop' or 'retransmit', "
                            f'got {loss_mode!r}')
    jitter = _number(data, 'jitter_s', 0.0)
    if not 0.0 <= jitter <= delay:
        raise ScenarioError(f'closed_loop: jitter_s must be in [0, delay_s], got {jitter}')
    floor = _number(data, 'retransmit_floor_s', 0.2)
    if floor < 0.0:
        raise ScenarioError(f'closed_loop: retransmit_floor_s must be >= 0, got {floor}')
    flags = {name: data.get(name, default)
             for name, default in (('leader_known', False), ('extrapolate', True))}
    for name, value in flags.items():
        if not isinstance(value, bool):  # YAML's 'false' in quotes is a string, and truthy.
            raise ScenarioError(f'closed_loop: {name} must be true or false, got {value!r}')
    return LoopSettings(
        prediction=prediction,
        remote_stale_timeout_s=_number(data, 'remote_stale_timeout_s', 2.0, positive=True),
        jitter_s=jitter, loss=loss, loss_mode=loss_mode, retransmit_floor_s=floor,
        leader_known=flags['leader_known'],
        delay_s=delay, limits=limits,
        stale_timeout_s=_number(data, 'stale_timeout_s', 0.5, positive=True),
        extrapolate=flags['extrapolate'],
        leader_gain_per_s=_number(data, 'leader_gain_per_s', 1.0),
        leader_max_speed_mps=_number(data, 'leader_max_speed_mps', 0.3, positive=True),
        robot=robot,
        robot_heading_gain=_number(data, 'robot_heading_gain', 3.0, positive=True),
        robot_max_turn_rate_rps=_number(data, 'robot_max_turn_rate_rps', 3.0, positive=True),
        robot_max_accel_mps2=_number(data, 'robot_max_accel_mps2', 1.0, positive=True),
        robot_control_point_m=control_point)


def load_scenario(path: str | pathlib.Path) -> Scenario:
    """Read and validate a scenario YAML file."""
    return parse_scenario(read_yaml(path, 'scenario', ScenarioError))


def random_starts(rng: np.random.Generator, count: int,
                  region: tuple[float, float, float, float], min_separation: float,
                  avoid: FloatArray | None = None, max_tries: int = 100_000) -> FloatArray:
    """Draw ``count`` points uniformly in ``region``, no two closer than ``min_separation``.

    Args:
        rng: Random generator.
        count: Number of points.
        region: (xmin, ymin, xmax, ymax).
        min_separation: Smallest allowed distance between two points (and to ``avoid``).
        avoid: Points already placed, shape (K, 2), that the new ones keep clear of.
        max_tries: Draws allowed before giving up.

    Returns:
        The points, shape (count, 2).

    """
    fixed = 0 if avoid is None else len(avoid)
    # Disks of radius min_separation / 2 around the points are disjoint and lie in the region
    # grown by that radius: more points than that area holds disks can never be drawn.
    width, height = region[2] - region[0], region[3] - region[1]
    if min_separation > 0:
        room = int((width + min_separation) * (height + min_separation)
                   / (math.pi * min_separation ** 2 / 4))
        if count > room:
            raise ScenarioError(
                f'could not place {count} robots {min_separation} apart in {region}: at most '
                f'{room} fit; enlarge the region or lower the separation')
    placed = np.empty((fixed + count, 2), dtype=np.float64)
    if fixed:
        placed[:fixed] = np.asarray(avoid, dtype=np.float64).reshape(fixed, 2)
    filled = fixed
    low, high = np.array(region[:2]), np.array(region[2:])
    for _ in range(max_tries):
        if filled - fixed == count:
            break
        candidate = rng.uniform(low, high)
        gaps = np.hypot(*(placed[:filled] - candidate).T)
        if filled == 0 or float(gaps.min()) >= min_separation:
            placed[filled] = candidate
            filled += 1
    else:
        if filled - fixed < count:
            raise ScenarioError(
                f'could not place {count} robots {min_separation} apart in {region}: '
                'enlarge the region or lower the separation')
    return placed[fixed:].copy()


@dataclass(frozen=True)
class Run:
    """The trajectories of a run, arena units.

    Attributes:
        times: Sample times, shape (S,), s.
        positions: Shape (S, N, 2), m.
        velocities: Shape (S, N, 2), m/s.
        sites: Site of each robot, length N.
        ids: Robot id of each robot within its site, shape (N,).
        leader_index: Row of the leader, or None.

    """

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    sites: tuple[str, ...]
    ids: npt.NDArray[np.int32]
    leader_index: int | None


def start_state(scenario: Scenario) -> Run:
    """Draw the start: the leader is row 0 (if any) on its path, then each site's followers.

    Returns:
        A Run of one sample (t = 0) holding the start positions and velocities.

    """
    rng = np.random.default_rng(scenario.seed)
    sites: list[str] = []
    ids: list[int] = []
    placed: list[FloatArray] = []
    leader_index: int | None = None
    if scenario.leader_path is not None and scenario.leader_site is not None:
        leader_index = 0
        sites.append(scenario.leader_site)
        ids.append(0)
        placed.append(scenario.leader_path.position(0.0))
    for spec in scenario.sites:
        first_id = 1 if spec.name == scenario.leader_site else 0
        sites.extend([spec.name] * spec.robots)
        ids.extend(range(first_id, first_id + spec.robots))
    followers = len(sites) - len(placed)
    start = random_starts(rng, followers, scenario.region, scenario.min_separation_m,
                          avoid=np.array(placed).reshape(-1, 2))
    positions = np.vstack([np.array(placed).reshape(-1, 2), start])
    headings = rng.uniform(-math.pi, math.pi, len(sites))
    velocities = scenario.start_speed_mps * np.column_stack((np.cos(headings), np.sin(headings)))
    if leader_index is not None and scenario.leader_path is not None:
        velocities[leader_index] = scenario.leader_path.velocity(0.0)
    return Run(times=np.zeros(1), positions=positions[None], velocities=velocities[None],
               sites=tuple(sites), ids=np.array(ids, dtype=np.int32), leader_index=leader_index)


def run(scenario: Scenario) -> Run:
    """Integrate the model from ``start_state``, one step per control period."""
    scale = scenario.scale
    start = start_state(scenario)
    motion = None
    if scenario.leader_path is not None and start.leader_index is not None:
        motion = paths.scaled(scenario.leader_path, scale.length_scale_m, scale.time_scale_s)
    dt = scale.time_to_model(1.0 / scenario.rate_hz)
    steps = int(round(scenario.duration_s * scenario.rate_hz))
    times, positions, velocities = model.simulate(
        model.SwarmState(0.0, scale.positions_to_model(start.positions[0]),
                         scale.velocities_to_model(start.velocities[0])),
        dt, steps, scenario.params, leader=motion, leader_index=start.leader_index,
        method=scenario.integrator, cutoff=scenario.cutoff)
    return Run(times=times * scale.time_scale_s, positions=scale.positions_to_arena(positions),
               velocities=scale.velocities_to_arena(velocities), sites=start.sites,
               ids=start.ids, leader_index=start.leader_index)
