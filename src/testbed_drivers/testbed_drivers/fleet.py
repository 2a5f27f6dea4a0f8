"""The virtual testbed: a fleet of kinematic robots that obey velocity commands.

Pure module. Positions are arena-frame metres, headings radians, velocities m/s, times
seconds of the simulation clock (the fleet_sim node passes its node clock).

Each robot is a unicycle (differential drive: forward speed and yaw rate, limited) or a
bicycle (car: speed and steering angle, servo slew and wheelbase). Commands are delayed by
``command_latency_s`` before they take effect (a radio), converted with the same functions
the real drivers use, limited in acceleration, integrated exactly for each step, and kept
inside the arena walls. A robot with no command fresher than ``watchdog_timeout_s`` brakes
to a stop. What the fleet reports is what a tracker would measure: positions and headings
with Gaussian noise, and velocities from the motion over the last step, with noise.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
import math

import numpy as np
from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.kinematics import (approach, BicycleLimits, clamp, HeadingTracking, Pose,
                                      step_bicycle, step_unicycle, to_bicycle, to_unicycle,
                                      UnicycleLimits)

from testbed_drivers.errors import FleetError

KINEMATICS = ('unicycle', 'bicycle')


@dataclass(frozen=True)
class FleetConfig:
    """How the simulated fleet moves and is measured.

    Attributes:
        kinematics: ``unicycle`` or ``bicycle``.
        unicycle: Speed, turn-rate and acceleration limits of unicycle robots.
        bicycle: Geometry and limits of car robots.
        tracking: Heading gain of the command conversion.
        command_latency_s: Delay between a command's arrival and its effect, s.
        watchdog_timeout_s: A robot with no command this fresh stops, s.
        position_noise_m: Standard deviation of reported positions, m.
        heading_noise_rad: Standard deviation of reported headings, rad.
        velocity_noise_mps: Standard deviation of reported velocities, m/s.
        arena_min: Lower-left arena corner (x, y), m.
        arena_max: Upper-right arena corner (x, y), m.
        robot_radius_m: Robots stay this far inside the walls, m.

    """

    kinematics: str = 'unicycle'
    unicycle: UnicycleLimits = field(default_factory=UnicycleLimits)
    bicycle: BicycleLimits = field(default_factory=BicycleLimits)
    tracking: HeadingTracking = field(default_factory=HeadingTracking)
    command_latency_s: float = 0.0
    watchdog_timeout_s: float = 0.5
    position_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    velocity_noise_mps: float = 0.0
    arena_min: tuple[float, float] = (0.0, 0.0)
    arena_max: tuple[float, float] = (3.0, 2.0)
    robot_radius_m: float = 0.05

    def __post_init__(self) -> None:
        """Reject unknown kinematics, negative delays or noise, and an empty arena."""
        if self.kinematics not in KINEMATICS:
            raise FleetError(f'kinematics must be one of {KINEMATICS}, got {self.kinematics!r}')
        for name in ('command_latency_s', 'position_noise_m', 'heading_noise_rad',
                     'velocity_noise_mps', 'robot_radius_m'):
            if not getattr(self, name) >= 0.0:
                raise FleetError(f'{name} must be >= 0, got {getattr(self, name)}')
        if not self.watchdog_timeout_s > 0.0:
            raise FleetError(f'watchdog_timeout_s must be > 0, got {self.watchdog_timeout_s}')
        for axis in (0, 1):
            if self.arena_max[axis] - self.arena_min[axis] <= 2 * self.robot_radius_m:
                raise FleetError(f'arena {self.arena_min}..{self.arena_max} is too small')


@dataclass
class SimRobot:
    """One simulated robot: true pose, actual speed and steering / yaw rate, latest command."""

    robot_id: int
    pose: Pose
    speed: float = 0.0
    steering: float = 0.0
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
    """The simulated robots of one site."""

    def __init__(self, config: FleetConfig, poses: dict[int, Pose], seed: int = 0) -> None:
        """Start every robot at rest at its pose (ids must be unique, poses inside the arena)."""
        if not poses:
            raise FleetError('a fleet needs at least one robot')
        self.config = config
        self.robots = {robot_id: SimRobot(robot_id, Pose(p.x, p.y, p.theta))
                       for robot_id, p in sorted(poses.items())}
        self._rng = np.random.default_rng(seed)
        self._pending: deque[tuple[float, int, tuple[float, float]]] = deque()
        self._previous = {robot_id: (r.pose.x, r.pose.y) for robot_id, r in self.robots.items()}
        self.wall_contacts = 0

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

    def step(self, now_s: float, dt: float) -> None:
        """Advance the fleet by ``dt`` seconds, ending at simulation time ``now_s``."""
        config = self.config
        while self._pending and self._pending[0][0] <= now_s:
            _, robot_id, velocity = self._pending.popleft()
            robot = self.robots[robot_id]
            robot.command = velocity
            robot.command_s = now_s
        low = (config.arena_min[0] + config.robot_radius_m,
               config.arena_min[1] + config.robot_radius_m)
        high = (config.arena_max[0] - config.robot_radius_m,
                config.arena_max[1] - config.robot_radius_m)
        for robot in self.robots.values():
            self._previous[robot.robot_id] = (robot.pose.x, robot.pose.y)
            fresh = (robot.command is not None
                     and now_s - robot.command_s <= config.watchdog_timeout_s)
            vx, vy = robot.command if fresh and robot.command is not None else (0.0, 0.0)
            if config.kinematics == 'unicycle':
                limits = config.unicycle
                target_speed, yaw_rate = to_unicycle(vx, vy, robot.pose.theta, limits,
                                                     config.tracking)
                robot.speed = approach(robot.speed, target_speed, limits.max_accel_mps2, dt)
                robot.steering = yaw_rate
                pose = step_unicycle(robot.pose, robot.speed, yaw_rate, dt)
            else:
                car = config.bicycle
                target_speed, target_steering = to_bicycle(vx, vy, robot.pose.theta, car,
                                                           config.tracking)
                robot.speed = approach(robot.speed, target_speed, car.max_accel_mps2, dt)
                robot.steering = approach(robot.steering, target_steering,
                                          car.max_steering_rate_rps, dt)
                pose = step_bicycle(robot.pose, robot.speed, robot.steering, car.wheelbase_m, dt)
            x, y = clamp(pose.x, low[0], high[0]), clamp(pose.y, low[1], high[1])
            if (x, y) != (pose.x, pose.y):
                self.wall_contacts += 1
            robot.pose = Pose(x, y, pose.theta)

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
