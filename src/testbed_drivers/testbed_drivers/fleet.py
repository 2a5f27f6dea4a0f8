"""The virtual testbed: a fleet of kinematic robots with bodies that obey velocity commands.

Pure module. Positions are arena-frame metres, headings radians, velocities m/s, times
seconds of the simulation clock (the fleet_sim node passes its node clock).

Every robot of a fleet has one profile (``profiles.RobotProfile``): a unicycle (forward
speed and yaw rate, limited), a differential drive (wheel speeds and wheel acceleration
limited, as the Khepera III and the fake Player server) or a bicycle (car: speed and
steering angle, servo slew and wheelbase, as the micro-car and its fake firmware), and a
body (``bodies.Footprint``). Commands are delayed by ``command_latency_s`` before they take
effect (a radio), converted with the same functions the real drivers use, limited in
acceleration and integrated exactly for each step. A robot with no command fresher than
``watchdog_timeout_s`` brakes to a stop.

Bodies: after the motion each body is put back inside the arena walls (the shortest move),
then, with ``separate_bodies`` (default), overlapping bodies are pushed apart along the
shortest separating direction, half each (a robot is stopped by the one it runs into; the
push is the simple stand-in for that, and the measured velocities show the stall). Without
it bodies pass through each other. Either way contacts are counted
(``contacts.ContactTracker``: episodes between pairs and with the walls, smallest clearances).

What the fleet reports is what a tracker would measure: positions and headings with
Gaussian noise, and velocities from the motion over the last step, with noise.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
import math

import numpy as np
from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.kinematics import (approach, BicycleLimits, differential_to_body,
                                      DifferentialLimits, HeadingTracking, Pose, step_bicycle,
                                      step_unicycle, to_bicycle, to_differential, to_unicycle,
                                      Tracking, UnicycleLimits)

from testbed_drivers.bodies import Body, inside_walls, push_apart
from testbed_drivers.contacts import ContactEvents, ContactTracker
from testbed_drivers.errors import FleetError
from testbed_drivers.profiles import KINEMATICS, PROFILES, RobotProfile

__all__ = ['Fleet', 'FleetConfig', 'KINEMATICS', 'Measurement', 'random_poses', 'SimRobot']


@dataclass(frozen=True)
class FleetConfig:
    """How the simulated fleet moves and is measured.

    Attributes:
        profile: Every robot's kinematics, limits and body (``profiles.PROFILES``).
        tracking: The command conversion law (heading gain or control point).
        command_latency_s: Delay between a command's arrival and its effect, s.
        watchdog_timeout_s: A robot with no command this fresh stops, s.
        position_noise_m: Standard deviation of reported positions, m.
        heading_noise_rad: Standard deviation of reported headings, rad.
        velocity_noise_mps: Standard deviation of reported velocities, m/s.
        arena_min: Lower-left arena corner (x, y), m.
        arena_max: Upper-right arena corner (x, y), m.
        separate_bodies: Push overlapping bodies apart (else they pass through each other;
            contacts are counted either way).

    """

    profile: RobotProfile = field(default_factory=lambda: PROFILES['ideal'])
    tracking: Tracking = field(default_factory=HeadingTracking)
    command_latency_s: float = 0.0
    watchdog_timeout_s: float = 0.5
    position_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    velocity_noise_mps: float = 0.0
    arena_min: tuple[float, float] = (0.0, 0.0)
    arena_max: tuple[float, float] = (3.0, 2.0)
    separate_bodies: bool = True

    def __post_init__(self) -> None:
        """Reject negative delays or noise, and an arena a body cannot turn round in."""
        for name in ('command_latency_s', 'position_noise_m', 'heading_noise_rad',
                     'velocity_noise_mps'):
            if not getattr(self, name) >= 0.0:
                raise FleetError(f'{name} must be >= 0, got {getattr(self, name)}')
        if not self.watchdog_timeout_s > 0.0:
            raise FleetError(f'watchdog_timeout_s must be > 0, got {self.watchdog_timeout_s}')
        reach = self.profile.footprint.bounding_radius_m
        for axis in (0, 1):
            if self.arena_max[axis] - self.arena_min[axis] <= 2 * reach:
                raise FleetError(f'arena {self.arena_min}..{self.arena_max} is too small for '
                                 f'a {self.profile.footprint.describe()}')

    @property
    def kinematics(self) -> str:
        """Name the robots' kinematics: the profile's."""
        return self.profile.kinematics


@dataclass
class SimRobot:
    """One simulated robot: true pose, actual speed, steering or yaw rate, wheels, command."""

    robot_id: int
    pose: Pose
    speed: float = 0.0
    steering: float = 0.0
    wheels: tuple[float, float] = (0.0, 0.0)
    command: tuple[float, float] | None = None
    command_s: float = -math.inf


@dataclass(frozen=True)
class Measurement:
    """What the fleet reports at one step (arrays in ``ids`` order)."""

    ids: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    theta: np.ndarray


def random_poses(ids: Sequence[int], area_min: tuple[float, float],
                 area_max: tuple[float, float], min_separation_m: float,
                 rng: np.random.Generator, max_attempts: int = 10000) -> dict[int, Pose]:
    """Draw non-overlapping random poses in the rectangle; FleetError if they do not fit."""
    placed: list[tuple[float, float]] = []
    poses: dict[int, Pose] = {}
    attempts = 0
    for robot_id in ids:
        while True:
            attempts += 1
            if attempts > max_attempts:
                raise FleetError(
                    f'cannot place {len(ids)} robots {min_separation_m} m apart in '
                    f'{area_min}..{area_max}')
            x = float(rng.uniform(area_min[0], area_max[0]))
            y = float(rng.uniform(area_min[1], area_max[1]))
            if all(math.hypot(x - px, y - py) >= min_separation_m for px, py in placed):
                break
        placed.append((x, y))
        poses[int(robot_id)] = Pose(x, y, float(rng.uniform(-math.pi, math.pi)))
    return poses


class Fleet:
    """The simulated robots of one site.

    Attributes:
        contacts: Contact episodes and smallest clearances so far (``contacts.ContactTracker``).

    """

    def __init__(self, config: FleetConfig, poses: dict[int, Pose], seed: int = 0) -> None:
        """Start every robot at rest at its pose (ids must be unique).

        Start poses are taken as given, even where bodies overlap or cross a wall: that is
        counted as a contact at once, and the first step moves the bodies apart and inside.
        """
        if not poses:
            raise FleetError('a fleet needs at least one robot')
        self.config = config
        self.robots = {robot_id: SimRobot(robot_id, Pose(p.x, p.y, p.theta))
                       for robot_id, p in sorted(poses.items())}
        self._rng = np.random.default_rng(seed)
        self._pending: deque[tuple[float, int, tuple[float, float]]] = deque()
        self._previous = {robot_id: (r.pose.x, r.pose.y) for robot_id, r in self.robots.items()}
        self.contacts = ContactTracker()
        self.contacts.update(self.bodies(), config.arena_min, config.arena_max)

    @property
    def wall_contacts(self) -> int:
        """Return the body-wall contact episodes so far."""
        return self.contacts.wall_contacts

    def bodies(self) -> dict[int, Body]:
        """Return every robot's body where it is now, by id."""
        footprint = self.config.profile.footprint
        return {robot_id: Body.at_pose(footprint, r.pose.x, r.pose.y, r.pose.theta)
                for robot_id, r in self.robots.items()}

    def command(self, ids: Iterable[int], velocities: np.ndarray, now_s: float) -> list[int]:
        """Queue commands (arena m/s) arriving now; return ids that are not in the fleet."""
        unknown = []
        release = now_s + self.config.command_latency_s
        for robot_id, velocity in zip(ids, velocities):
            if int(robot_id) not in self.robots:
                unknown.append(int(robot_id))
                continue
            self._pending.append((release, int(robot_id), (float(velocity[0]),
                                                           float(velocity[1]))))
        return unknown

    def step(self, now_s: float, dt: float) -> ContactEvents:
        """Advance the fleet by ``dt`` seconds, ending at simulation time ``now_s``.

        Returns:
            The contact episodes that started in this step.

        """
        config = self.config
        while self._pending and self._pending[0][0] <= now_s:
            _, robot_id, velocity = self._pending.popleft()
            robot = self.robots[robot_id]
            robot.command = velocity
            robot.command_s = now_s
        for robot in self.robots.values():
            self._previous[robot.robot_id] = (robot.pose.x, robot.pose.y)
            fresh = (robot.command is not None
                     and now_s - robot.command_s <= config.watchdog_timeout_s)
            vx, vy = robot.command if fresh and robot.command is not None else (0.0, 0.0)
            robot.pose = self._move(robot, vx, vy, dt)
        bodies = {robot_id: inside_walls(body, config.arena_min, config.arena_max)
                  for robot_id, body in self.bodies().items()}
        if config.separate_bodies:
            bodies = push_apart(bodies, config.arena_min, config.arena_max)
        for robot_id, body in bodies.items():
            robot = self.robots[robot_id]
            # A body moves without turning: shift the pose's point by the body's move.
            before = Body.at_pose(body.footprint, robot.pose.x, robot.pose.y, robot.pose.theta)
            robot.pose = Pose(robot.pose.x + body.x - before.x, robot.pose.y + body.y - before.y,
                              robot.pose.theta)
        return self.contacts.update(bodies, config.arena_min, config.arena_max)

    def _move(self, robot: SimRobot, vx: float, vy: float, dt: float) -> Pose:
        """Apply command (vx, vy) through the robot's kinematics and limits for ``dt``."""
        profile, tracking = self.config.profile, self.config.tracking
        limits = profile.limits
        if isinstance(limits, UnicycleLimits):
            target_speed, yaw_rate = to_unicycle(vx, vy, robot.pose.theta, limits, tracking)
            robot.speed = approach(robot.speed, target_speed, limits.max_accel_mps2, dt)
            robot.steering = yaw_rate
            return step_unicycle(robot.pose, robot.speed, yaw_rate, dt)
        if isinstance(limits, DifferentialLimits):
            # As the fake Player server: each wheel approaches its target at the wheel
            # acceleration limit.
            left, right = to_differential(vx, vy, robot.pose.theta, limits, tracking)
            rate = limits.max_accel_mps2
            robot.wheels = (approach(robot.wheels[0], left, rate, dt),
                            approach(robot.wheels[1], right, rate, dt))
            robot.speed, robot.steering = differential_to_body(*robot.wheels,
                                                               limits.axle_length_m)
            return step_unicycle(robot.pose, robot.speed, robot.steering, dt)
        if isinstance(limits, BicycleLimits):
            target_speed, target_steering = to_bicycle(vx, vy, robot.pose.theta, limits,
                                                       tracking)
            robot.speed = approach(robot.speed, target_speed, limits.max_accel_mps2, dt)
            robot.steering = approach(robot.steering, target_steering,
                                      limits.max_steering_rate_rps, dt)
            return step_bicycle(robot.pose, robot.speed, robot.steering, limits.wheelbase_m, dt)
        raise FleetError(f'no motion model for limits {limits!r}')

    def measure(self, dt: float, noisy: bool = True) -> Measurement:
        """Return positions, headings and velocities over the last ``dt`` seconds.

        Args:
            dt: Length of the last step, s (velocity = displacement / dt).
            noisy: Add the configured measurement noise (a tracker's view); False gives
                the ground truth.

        Returns:
            The fleet's measurement, arrays in id order.

        """
        config = self.config
        count = len(self.robots)
        ids = np.fromiter(self.robots, dtype=np.int32, count=count)
        x = np.array([r.pose.x for r in self.robots.values()])
        y = np.array([r.pose.y for r in self.robots.values()])
        theta = np.array([r.pose.theta for r in self.robots.values()])
        previous = np.array([self._previous[robot_id] for robot_id in self.robots])
        vx = (x - previous[:, 0]) / dt if dt > 0 else np.zeros(count)
        vy = (y - previous[:, 1]) / dt if dt > 0 else np.zeros(count)
        if noisy:
            normal = self._rng.normal
            if config.position_noise_m > 0:
                x = x + normal(0.0, config.position_noise_m, count)
                y = y + normal(0.0, config.position_noise_m, count)
            if config.velocity_noise_mps > 0:
                vx = vx + normal(0.0, config.velocity_noise_mps, count)
                vy = vy + normal(0.0, config.velocity_noise_mps, count)
            if config.heading_noise_rad > 0:
                theta = wrap_angle(theta + normal(0.0, config.heading_noise_rad, count))
        return Measurement(ids=ids, x=x, y=y, vx=vx, vy=vy, theta=theta)
