"""Offline closed loop of the live system: per-site controllers, simulated robots, delayed links.

Pure module. Where ``scenario.run`` integrates the model alone, this runs what the ROS graph
runs, with the same core code: every site has its own ``state_book.StateBook`` and calls
``control.follower_commands`` at ``rate_hz`` on its local states and on the other sites'
states delayed by ``delay_s`` (the bridge's one-way transfer delay); the leader robot is
steered by ``control.leader_velocity``. A link may lose matrices (``loss``): dropped, or
retransmitted a round trip and a timeout later, holding the later ones (one TCP stream, as
the bridge's). Robots are ``ideal`` (each moves at its last command
for one period) or ``unicycle``: fleet_sim's unicycle robots, driven by the same physics
(``swarm_msgs_py.kinematics``, as ``testbed_drivers.fleet.Fleet.step``) without its arena
walls. It answers "does the controller, with its limits and scales and a link delay, still
reproduce the paper's behaviour?".
"""

from __future__ import annotations

from collections import deque
import dataclasses
from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt
from swarm_control import control, scenario
from swarm_control.errors import ScenarioError
from swarm_control.limits import TurnLimiter
from swarm_control.paths import LeaderPath
from swarm_control.scenario import LoopSettings
from swarm_control.state_book import MergedSwarm, StateBook
from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.errors import KinematicsError
from swarm_msgs_py.kinematics import (approach, HeadingTracking, PointTracking, Pose,
                                      step_unicycle, to_unicycle, Tracking, UnicycleLimits)
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

FloatArray = npt.NDArray[np.float64]
_NS = 1_000_000_000


@dataclass(frozen=True)
class _Site:
    name: str
    rows: npt.NDArray[np.int64]
    ids: npt.NDArray[np.int32]
    leader_id: int


class _Unicycles:
    """fleet_sim's unicycle robots: each steers toward its command and drives along its heading.

    ``testbed_drivers.fleet.Fleet.step``'s unicycle branch: ``to_unicycle`` (heading gain,
    no reversing, yaw-rate limit), the speed changed by at most ``max_accel_mps2`` per
    second (``approach``), then ``step_unicycle`` over the period. Their speed limit is the
    largest speed any node commands (the controllers' or the leader's), so it never binds:
    the commands are already limited.
    """

    def __init__(self, settings: LoopSettings, positions: FloatArray,
                 headings: FloatArray) -> None:
        """Place the robots at ``positions`` (N, 2) facing ``headings`` (N,), at rest."""
        try:
            self.limits = UnicycleLimits(
                max_speed_mps=max(settings.limits.max_speed_mps, settings.leader_max_speed_mps),
                max_turn_rate_rps=settings.robot_max_turn_rate_rps,
                max_accel_mps2=settings.robot_max_accel_mps2)
            self.tracking: Tracking = (
                PointTracking(projection_m=settings.robot_control_point_m)
                if settings.robot_control_point_m > 0.0
                else HeadingTracking(heading_gain=settings.robot_heading_gain))
        except KinematicsError as error:
            raise ScenarioError(f'closed_loop: {error}') from None
        self.poses = [Pose(float(x), float(y), float(theta))
                      for (x, y), theta in zip(positions, headings)]
        self.speeds = [0.0] * len(self.poses)

    @property
    def headings(self) -> FloatArray:
        """Return every robot's heading, (N,), rad."""
        return np.array([pose.theta for pose in self.poses])

    def drive(self, commands: FloatArray, period: float) -> FloatArray:
        """Apply the commands (N, 2), m/s, for one period; return the new positions (N, 2)."""
        limits = self.limits
        for row, (vx, vy) in enumerate(commands):
            pose = self.poses[row]
            target_speed, yaw_rate = to_unicycle(float(vx), float(vy), pose.theta, limits,
                                                 self.tracking)
            self.speeds[row] = approach(self.speeds[row], target_speed, limits.max_accel_mps2,
                                        period)
            self.poses[row] = step_unicycle(pose, self.speeds[row], yaw_rate, period)
        return np.array([[pose.x, pose.y] for pose in self.poses]).reshape(-1, 2)


def _snapshot(site: _Site, seq: int, stamp_ns: int, positions: FloatArray,
              velocities: FloatArray, headings: FloatArray) -> SiteStates:
    """Return the state matrix a site's state source would publish now."""
    return SiteStates(site=site.name, seq=seq, stamp_ns=stamp_ns, frame_id='arena',
                      leader_id=site.leader_id, ids=site.ids,
                      positions=positions[site.rows].copy(),
                      velocities=velocities[site.rows].copy(),
                      theta=wrap_angle(headings[site.rows]))


def _leader_on_path(swarm: MergedSwarm, path: LeaderPath, t_s: float) -> MergedSwarm:
    """Put the leader's row at its path's point now (``leader_known``: path and clock shared).

    The path's clock is the loop's (both start at 0), as if every site knew when the leader
    node started it.
    """
    row = swarm.leader_index
    positions, velocities = swarm.positions.copy(), swarm.velocities.copy()
    positions[row], velocities[row] = path.position(t_s), path.velocity(t_s)
    ages = swarm.ages.copy()
    ages[row] = 0.0
    return dataclasses.replace(swarm, positions=positions, velocities=velocities, ages=ages)


def run_closed_loop(spec: scenario.Scenario, settings: LoopSettings | None = None
                    ) -> scenario.Run:
    """Run ``spec`` through per-site controllers with delayed links; return the trajectories.

    ``settings`` defaults to ``spec.closed_loop``, then to ``LoopSettings()``.
    """
    settings = settings or spec.closed_loop or LoopSettings()
    if not (math.isfinite(settings.delay_s) and settings.delay_s >= 0.0):
        raise ScenarioError(f'delay_s must be >= 0, got {settings.delay_s}')
    start = scenario.start_state(spec)
    positions = start.positions[0].copy()
    velocities = start.velocities[0].copy()
    period = 1.0 / spec.rate_hz
    period_ns = int(round(period * _NS))
    delay_ticks = int(round(settings.delay_s / period))
    sites = []
    for spec_site in spec.sites:
        rows = np.array([i for i, s in enumerate(start.sites) if s == spec_site.name],
                        dtype=np.int64)
        leader_id = NO_LEADER
        if start.leader_index is not None and start.leader_index in rows:
            leader_id = int(start.ids[start.leader_index])
        sites.append(_Site(spec_site.name, rows, start.ids[rows], leader_id))
    unicycles = _Unicycles(settings, positions,
                           np.arctan2(velocities[:, 1], velocities[:, 0]))
    books = {site.name: StateBook(site.name, history_s=settings.remote_stale_timeout_s + 0.5)
             for site in sites}
    limiters = {site.name: TurnLimiter() for site in sites}
    in_flight: deque[tuple[int, SiteStates]] = deque()
    losses = np.random.default_rng(spec.seed)
    retransmit_ticks = int(round((2.0 * settings.delay_s + settings.retransmit_floor_s)
                                 / period))
    # The tick each site's newest matrix arrives at (one ordered stream per link).
    last_arrival: dict[str, int] = {}
    merge_extrapolates = settings.extrapolate and settings.prediction == 'linear'
    predict = settings.prediction if settings.extrapolate and not merge_extrapolates else None
    steps = int(round(spec.duration_s * spec.rate_hz))
    trajectory_x = np.empty((steps + 1, *positions.shape))
    trajectory_v = np.empty((steps + 1, *positions.shape))
    trajectory_x[0], trajectory_v[0] = positions, velocities
    for k in range(steps):
        now_ns = k * period_ns
        headings = (unicycles.headings if settings.robot == 'unicycle' else
                    np.arctan2(velocities[:, 1], velocities[:, 0]))
        snapshots = [_snapshot(site, k, now_ns, positions, velocities, headings)
                     for site in sites]
        for snapshot in snapshots:
            arrival = k + delay_ticks
            if settings.jitter_s > 0.0:
                arrival += int(round(losses.uniform(-settings.jitter_s, settings.jitter_s)
                                     / period))
            if settings.loss > 0.0 and losses.random() < settings.loss:
                if settings.loss_mode == 'drop':
                    continue
                arrival += retransmit_ticks
            if settings.loss_mode == 'retransmit':
                arrival = max(arrival, last_arrival.get(snapshot.site, 0))
                last_arrival[snapshot.site] = arrival
            in_flight.append((arrival, snapshot))
        in_flight = deque(sorted(in_flight, key=lambda item: item[0]))
        for site, snapshot in zip(sites, snapshots):
            books[site.name].update_local(snapshot)
        while in_flight and in_flight[0][0] <= k:
            snapshot = in_flight.popleft()[1]
            for name, book in books.items():
                if name != snapshot.site:
                    book.update_remote(snapshot)
        commands = velocities.copy()
        for site in sites:
            swarm = books[site.name].merge(
                now_ns, settings.stale_timeout_s, extrapolate=merge_extrapolates,
                remote_stale_timeout_s=settings.remote_stale_timeout_s)
            if swarm is None:
                continue
            if (settings.leader_known and swarm.leader_index is not None
                    and spec.leader_path is not None):
                swarm = _leader_on_path(swarm, spec.leader_path, k * period)
            result = control.follower_commands(
                swarm, spec.params, spec.scale, period, settings.limits,
                method=spec.integrator, cutoff=spec.cutoff, limiter=limiters[site.name],
                now_s=k * period, control_point_m=(settings.robot_control_point_m
                                                   if settings.robot == 'unicycle' else 0.0),
                predict=predict)
            for robot_id, velocity in zip(result.ids, result.velocities):
                commands[site.rows[int(np.flatnonzero(site.ids == robot_id)[0])]] = velocity
        if start.leader_index is not None and spec.leader_path is not None:
            commands[start.leader_index] = control.leader_velocity(
                spec.leader_path, k * period, positions[start.leader_index],
                settings.leader_gain_per_s, settings.leader_max_speed_mps)
        if settings.robot == 'unicycle':
            moved = unicycles.drive(commands, period)
            velocities = (moved - positions) / period
            positions = moved
        else:
            velocities = commands
            positions = positions + period * velocities
        trajectory_x[k + 1], trajectory_v[k + 1] = positions, velocities
    return scenario.Run(times=np.arange(steps + 1, dtype=np.float64) * period,
                        positions=trajectory_x, velocities=trajectory_v, sites=start.sites,
                        ids=start.ids, leader_index=start.leader_index)
