"""Robot kinematics, actuation limits and command conversions: drivers, fakes and simulators.

Pure module. Frames and units: poses are in the site's arena frame (metres, heading in radians
counter-clockwise from +x); speeds in m/s, turn rates in rad/s, steering angles in radians
(positive = turning left), wheel speeds in m/s of the wheel rim.

A swarm command is a desired arena-frame velocity (vx, vy). Neither robot type can move
sideways, so both conversions steer the heading towards the commanded direction with a
proportional heading gain and drive forward:

- bicycle (UCLA micro-car): the commanded speed ``|v|`` (not its component along the
  heading: a car's turning circle is set by its steering, not its speed, and slowing while
  it turns only slows the turn, while the swarm controller, which integrates from the
  measured velocities, takes the lost speed as friction) and steering angle
  ``delta = atan(L w / |v|)`` for the wanted yaw rate ``w`` (wheelbase ``L``); a command
  behind the car (reverse not allowed) turns it round at full lock;
- differential drive (Khepera III): forward speed ``u``, the command's component along the
  heading (it turns on the spot), wheel speeds ``u -+ w b / 2`` (axle length ``b``), scaled
  down together when one exceeds the wheel limit so the path's curvature is kept.

Two laws give the forward speed and the wanted yaw rate. ``HeadingTracking`` turns the
heading towards the command at a gain: the robot's velocity lags every change of direction
by about 1/gain. ``PointTracking`` is the near-identity map Robotarium uses from
single-integrator to unicycle commands: ``u = v . h`` and ``w = (h x v) / l`` (``h`` the
heading, ``l`` the projection distance) make the point ``l`` ahead of the robot's centre
move at exactly the commanded velocity while no limit binds, so a controller that treats
that point as the robot (``control_point``) sees its commands realised without lag.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.errors import KinematicsError


def clamp(value: float, low: float, high: float) -> float:
    """Return ``value`` limited to [low, high]."""
    return low if value < low else high if value > high else value


@dataclass(frozen=True)
class HeadingTracking:
    """How a world-velocity command becomes forward speed and yaw rate.

    Attributes:
        heading_gain: Yaw rate per radian of heading error, 1/s.
        allow_reverse: Drive backwards when the command points behind the robot (else the
            forward speed is zero until the robot has turned towards it).

    """

    heading_gain: float = 3.0
    allow_reverse: bool = False

    def __post_init__(self) -> None:
        """Reject a non-positive or non-finite gain."""
        if not math.isfinite(self.heading_gain) or self.heading_gain <= 0.0:
            raise KinematicsError(f'heading_gain must be > 0, got {self.heading_gain}')

    def speed_and_turn(self, vx: float, vy: float, theta: float) -> tuple[float, float]:
        """Return (forward speed m/s, wanted yaw rate rad/s) for command (vx, vy) at ``theta``."""
        speed = math.hypot(vx, vy)
        if speed == 0.0:
            return 0.0, 0.0
        error = wrap_angle(math.atan2(vy, vx) - theta)
        forward = speed * math.cos(error)
        if forward < 0.0:
            if self.allow_reverse:
                # Driving backwards: steer the robot's tail towards the command.
                error = wrap_angle(error + math.pi)
            else:
                forward = 0.0
        return forward, self.heading_gain * error

    def bicycle_speed(self, vx: float, vy: float, forward: float) -> float:
        """Return a car's speed: ``|v|``, negative when ``forward`` says it reverses."""
        speed = math.hypot(vx, vy)
        return -speed if forward < 0.0 else speed


@dataclass(frozen=True)
class PointTracking:
    """The near-identity map: the point ``projection_m`` ahead of the centre follows the command.

    Attributes:
        projection_m: Distance of the controlled point ahead of the robot's centre, m.
        allow_reverse: Drive backwards when the command points behind the robot (exact for
            the point); else the forward speed is zero and the robot turns towards it.

    """

    projection_m: float = 0.05
    allow_reverse: bool = True

    def __post_init__(self) -> None:
        """Reject a non-positive or non-finite projection distance."""
        if not math.isfinite(self.projection_m) or self.projection_m <= 0.0:
            raise KinematicsError(f'projection_m must be > 0, got {self.projection_m}')

    def speed_and_turn(self, vx: float, vy: float, theta: float) -> tuple[float, float]:
        """Return (forward speed m/s, yaw rate rad/s) moving the point ahead at (vx, vy)."""
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        forward = vx * cos_t + vy * sin_t
        turn = (vy * cos_t - vx * sin_t) / self.projection_m
        if forward < 0.0 and not self.allow_reverse:
            forward = 0.0
            if turn == 0.0:
                # Exactly behind: turn round counter-clockwise, as wrap_angle keeps +pi.
                turn = math.hypot(vx, vy) / self.projection_m
        return forward, turn

    def bicycle_speed(self, vx: float, vy: float, forward: float) -> float:
        """Return a car's speed: the command's component along the heading."""
        return forward


Tracking = HeadingTracking | PointTracking
"""A command conversion law (both give ``speed_and_turn`` and ``bicycle_speed``)."""


@dataclass(frozen=True)
class BicycleLimits:
    """A car-like robot (UCLA micro-car): rear-axle bicycle model.

    Attributes:
        wheelbase_m: Distance between the axles, m.
        max_speed_mps: Largest forward (and reverse) speed, m/s.
        max_steering_rad: Largest steering-servo angle either way, rad (< pi/2).
        max_accel_mps2: Largest change of speed per second, m/s^2 (simulation).
        max_steering_rate_rps: Largest servo slew rate, rad/s (simulation).

    """

    wheelbase_m: float = 0.1
    max_speed_mps: float = 0.3
    max_steering_rad: float = 0.5
    max_accel_mps2: float = 1.0
    max_steering_rate_rps: float = 4.0

    def __post_init__(self) -> None:
        """Reject non-positive values and steering at or beyond pi/2."""
        for name in ('wheelbase_m', 'max_speed_mps', 'max_steering_rad', 'max_accel_mps2',
                     'max_steering_rate_rps'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise KinematicsError(f'{name} must be a positive number, got {value}')
        if self.max_steering_rad >= math.pi / 2:
            raise KinematicsError(
                f'max_steering_rad must be below pi/2, got {self.max_steering_rad}')


@dataclass(frozen=True)
class UnicycleLimits:
    """A robot that drives forward and turns (simulation of either robot type).

    Attributes:
        max_speed_mps: Largest forward speed, m/s.
        max_turn_rate_rps: Largest yaw rate either way, rad/s.
        max_accel_mps2: Largest change of speed per second, m/s^2.

    """

    max_speed_mps: float = 0.3
    max_turn_rate_rps: float = 3.0
    max_accel_mps2: float = 1.0

    def __post_init__(self) -> None:
        """Reject non-positive values."""
        for name in ('max_speed_mps', 'max_turn_rate_rps', 'max_accel_mps2'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise KinematicsError(f'{name} must be a positive number, got {value}')


def to_unicycle(vx: float, vy: float, theta: float, limits: UnicycleLimits,
                tracking: Tracking) -> tuple[float, float]:
    """Convert an arena velocity command to (forward speed m/s, yaw rate rad/s) within limits."""
    forward, turn = tracking.speed_and_turn(vx, vy, theta)
    return (clamp(forward, -limits.max_speed_mps, limits.max_speed_mps),
            clamp(turn, -limits.max_turn_rate_rps, limits.max_turn_rate_rps))


@dataclass(frozen=True)
class DifferentialLimits:
    """A differential-drive robot (Khepera III).

    Attributes:
        axle_length_m: Distance between the wheels, m.
        max_wheel_speed_mps: Largest rim speed of either wheel, m/s.
        max_accel_mps2: Largest change of a wheel's speed per second, m/s^2 (simulation).

    """

    axle_length_m: float = 0.0888
    max_wheel_speed_mps: float = 0.3
    max_accel_mps2: float = 1.0

    def __post_init__(self) -> None:
        """Reject non-positive values."""
        for name in ('axle_length_m', 'max_wheel_speed_mps', 'max_accel_mps2'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise KinematicsError(f'{name} must be a positive number, got {value}')

    @property
    def max_turn_rate_rps(self) -> float:
        """Yaw rate when the wheels run at the limit in opposite directions, rad/s."""
        return 2.0 * self.max_wheel_speed_mps / self.axle_length_m


def to_bicycle(vx: float, vy: float, theta: float, limits: BicycleLimits,
               tracking: Tracking) -> tuple[float, float]:
    """Convert an arena velocity command to (speed m/s, steering rad) within ``limits``.

    Args:
        vx: Commanded arena-frame velocity, x, m/s.
        vy: Commanded arena-frame velocity, y, m/s.
        theta: The car's current heading, rad.
        limits: Speed and steering limits, wheelbase.
        tracking: The conversion law and its reverse policy.

    Returns:
        The forward speed clamped to the speed limit (negative when reversing), and the
        steering angle, clamped. With ``HeadingTracking`` the speed is ``|v|``: it does not
        shrink with the heading error (a car turns only while moving; at full lock it turns
        round a command behind it); with ``PointTracking`` it is the command's component
        along the heading, as the near-identity map wants.

    """
    forward, turn = tracking.speed_and_turn(vx, vy, theta)
    speed = clamp(tracking.bicycle_speed(vx, vy, forward), -limits.max_speed_mps,
                  limits.max_speed_mps)
    if speed == 0.0:
        return 0.0, 0.0
    if turn == 0.0:
        return speed, 0.0
    steering = math.atan(limits.wheelbase_m * turn / speed)
    return speed, clamp(steering, -limits.max_steering_rad, limits.max_steering_rad)


def to_differential(vx: float, vy: float, theta: float, limits: DifferentialLimits,
                    tracking: Tracking) -> tuple[float, float]:
    """Convert an arena velocity command to (left, right) wheel speeds, m/s, within ``limits``.

    Args:
        vx: Commanded arena-frame velocity, x, m/s.
        vy: Commanded arena-frame velocity, y, m/s.
        theta: The robot's current heading, rad.
        limits: Wheel speed limit and axle length.
        tracking: The conversion law and its reverse policy.

    Returns:
        Left and right wheel speeds; when one would exceed the limit both are scaled by the
        same factor, which keeps the curvature of the path.

    """
    forward, turn = tracking.speed_and_turn(vx, vy, theta)
    half = 0.5 * limits.axle_length_m * turn
    left, right = forward - half, forward + half
    return clamp_wheels(left, right, limits.max_wheel_speed_mps)


def clamp_wheels(left: float, right: float, max_wheel_speed: float) -> tuple[float, float]:
    """Scale (left, right) together so neither exceeds ``max_wheel_speed`` in magnitude."""
    largest = max(abs(left), abs(right))
    if largest <= max_wheel_speed:
        return left, right
    scale = max_wheel_speed / largest
    return left * scale, right * scale


def differential_to_body(left: float, right: float, axle_length: float) -> tuple[float, float]:
    """Return (forward speed m/s, yaw rate rad/s) of wheel speeds ``left``, ``right``."""
    return 0.5 * (left + right), (right - left) / axle_length


def body_to_differential(forward: float, yaw_rate: float,
                         axle_length: float) -> tuple[float, float]:
    """Return (left, right) wheel speeds, m/s, for a forward speed and yaw rate."""
    half = 0.5 * axle_length * yaw_rate
    return forward - half, forward + half


@dataclass
class Pose:
    """A planar pose in the arena frame: x, y in m, theta in rad."""

    x: float
    y: float
    theta: float


def step_unicycle(pose: Pose, forward: float, yaw_rate: float, dt: float) -> Pose:
    """Integrate a unicycle (differential drive) over ``dt`` s, exact for constant inputs."""
    theta = pose.theta
    if abs(yaw_rate) < 1e-9:
        return Pose(pose.x + forward * math.cos(theta) * dt,
                    pose.y + forward * math.sin(theta) * dt, theta)
    new_theta = theta + yaw_rate * dt
    radius = forward / yaw_rate
    return Pose(pose.x + radius * (math.sin(new_theta) - math.sin(theta)),
                pose.y - radius * (math.cos(new_theta) - math.cos(theta)),
                wrap_angle(new_theta))


def step_bicycle(pose: Pose, speed: float, steering: float, wheelbase: float,
                 dt: float) -> Pose:
    """Integrate a rear-axle bicycle model over ``dt`` seconds for constant speed and steering."""
    return step_unicycle(pose, speed, speed * math.tan(steering) / wheelbase, dt)


def approach(current: float, target: float, max_rate: float, dt: float) -> float:
    """Move ``current`` towards ``target`` by at most ``max_rate * dt``."""
    step = max_rate * dt
    return clamp(target, current - step, current + step)
