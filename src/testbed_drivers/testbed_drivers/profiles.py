"""Kinematic profiles: the robots of the testbeds, by name, with body and actuation limits.

Pure module: the one table of robot numbers in testbed_drivers. fleet_sim takes a profile by
name (``robot_profile``), the fake micro-car firmware and the fake Player server take their
default limits from here, and so do the driver node's defaults, so a driver converts its
commands with the numbers of the robots it drives.

- ``ideal``: the idealised robot fleet_sim always simulated (unicycle, 0.3 m/s, 3 rad/s,
  1 m/s^2, a 50 mm radius for the walls): the default, unchanged.
- ``microcar``: the UCLA micro-car, a 101.6 x 50.8 mm (4 x 2 in) car-like robot. The
  wheelbase is not published: 75 mm is chosen from the body (wheels near the ends of a
  101.6 mm chassis, about 13 mm overhang at each end, as on small-scale RC cars), so the
  body's centre is half a wheelbase ahead of the rear axle (the bicycle model's point).
  Steering +-0.5 rad gives a smallest turning radius of 0.075 / tan 0.5 = 0.137 m at the rear
  axle. Speed 0.3 m/s, acceleration 1 m/s^2 and servo slew 4 rad/s (0.25 s lock to lock) are
  the limits the drivers and the fake firmware have always used.
- ``khepera3``: the K-Team Khepera III, differential drive, 130 mm across, axle 88.8 mm. Wheel
  speed 0.3 m/s (the drivers' limit; K-Team rates the robot to about 0.5 m/s) and wheel
  acceleration 1 m/s^2; turning on the spot at 2 x 0.3 / 0.0888 = 6.8 rad/s.

These are design numbers, not measurements of a lab's robots: a lab with its own numbers
overrides them parameter by parameter (fleet_sim, the driver) or by argument (the fakes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
import math
from typing import TypeAlias

from swarm_msgs_py.errors import KinematicsError
from swarm_msgs_py.kinematics import BicycleLimits, DifferentialLimits, UnicycleLimits

from testbed_drivers.bodies import Circle, Footprint, Rectangle
from testbed_drivers.errors import FleetError

Limits: TypeAlias = UnicycleLimits | BicycleLimits | DifferentialLimits

KINEMATICS = ('unicycle', 'bicycle', 'differential')
"""Kinematics a simulated robot can have, each with its limits class."""
_LIMITS_CLASS: dict[str, type[UnicycleLimits] | type[BicycleLimits] | type[DifferentialLimits]]
_LIMITS_CLASS = {'unicycle': UnicycleLimits, 'bicycle': BicycleLimits,
                 'differential': DifferentialLimits}


@dataclass(frozen=True)
class RobotProfile:
    """One kind of robot: its kinematics, its actuation limits and its body.

    Attributes:
        name: The profile's name (``robot_profile``).
        kinematics: ``unicycle``, ``bicycle`` or ``differential``.
        limits: The limits of that kinematics (``swarm_msgs_py.kinematics``).
        footprint: The body's outline.
        description: One line for logs and the README.

    """

    name: str
    kinematics: str
    limits: Limits
    footprint: Footprint
    description: str

    def __post_init__(self) -> None:
        """Reject limits that do not belong to the kinematics."""
        if self.kinematics not in KINEMATICS:
            raise FleetError(f'kinematics must be one of {KINEMATICS}, got {self.kinematics!r}')
        if type(self.limits) is not _LIMITS_CLASS[self.kinematics]:
            raise FleetError(f'profile {self.name}: {self.kinematics} needs '
                             f'{_LIMITS_CLASS[self.kinematics].__name__}, got '
                             f'{type(self.limits).__name__}')


MICROCAR_WHEELBASE_M = 0.075
IDEAL_LIMITS = UnicycleLimits(max_speed_mps=0.3, max_turn_rate_rps=3.0, max_accel_mps2=1.0)
MICROCAR_LIMITS = BicycleLimits(wheelbase_m=MICROCAR_WHEELBASE_M, max_speed_mps=0.3,
                                max_steering_rad=0.5, max_accel_mps2=1.0,
                                max_steering_rate_rps=4.0)
KHEPERA3_LIMITS = DifferentialLimits(axle_length_m=0.0888, max_wheel_speed_mps=0.3,
                                     max_accel_mps2=1.0)

PROFILES: dict[str, RobotProfile] = {profile.name: profile for profile in (
    RobotProfile(
        'ideal', 'unicycle', IDEAL_LIMITS, Circle(radius_m=0.05),
        'idealised robot: unicycle, 0.3 m/s, 3 rad/s, 50 mm radius'),
    RobotProfile(
        'microcar', 'bicycle', MICROCAR_LIMITS,
        Rectangle(length_m=0.1016, width_m=0.0508, center_offset_m=MICROCAR_WHEELBASE_M / 2),
        'UCLA micro-car: car-like, 101.6 x 50.8 mm, wheelbase 75 mm'),
    RobotProfile(
        'khepera3', 'differential', KHEPERA3_LIMITS,
        Circle(radius_m=0.065),
        'Khepera III: differential drive, 130 mm across, axle 88.8 mm'),
)}
PROFILE_NAMES = tuple(PROFILES)


def profile(name: str) -> RobotProfile:
    """Return the profile called ``name``; FleetError naming the known ones otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise FleetError(f'unknown robot profile {name!r}; known: '
                         f'{", ".join(PROFILE_NAMES)}') from None


def limit_names(kinematics: str) -> tuple[str, ...]:
    """Return the names of the limits of ``kinematics`` (the limits class's fields)."""
    return tuple(f.name for f in fields(_LIMITS_CLASS[kinematics]))


def customised(base: RobotProfile, kinematics: str = '',
               overrides: Mapping[str, float] | None = None,
               radius_m: float = 0.0) -> RobotProfile:
    """Return ``base`` with another kinematics, some limits or a round body changed.

    Args:
        base: The named profile.
        kinematics: Another kinematics ('' keeps the profile's); its limits then start from
            that kinematics' defaults in ``swarm_msgs_py.kinematics`` (the ideal robot's).
        overrides: Limit values by field name; zero (unset) and names the kinematics does
            not have are ignored, so one table of parameters serves every kinematics.
        radius_m: If > 0, the body is a circle of this radius instead of the profile's.

    Raises:
        FleetError: An unknown kinematics or an impossible limit.

    """
    kinematics = kinematics or base.kinematics
    if kinematics not in KINEMATICS:
        raise FleetError(f'kinematics must be one of {KINEMATICS}, got {kinematics!r}')
    limits: Limits = (base.limits if kinematics == base.kinematics
                      else _LIMITS_CLASS[kinematics]())
    names = set(limit_names(kinematics))
    changes = {name: float(value) for name, value in (overrides or {}).items()
               if name in names and value}
    for name, value in changes.items():
        if not math.isfinite(value) or value < 0.0:
            raise FleetError(f'{name} must be a positive number, got {value}')
    try:
        limits = replace(limits, **changes)
    except KinematicsError as error:
        raise FleetError(str(error)) from error
    footprint = Circle(radius_m) if radius_m > 0.0 else base.footprint
    if (kinematics, limits, footprint) == (base.kinematics, base.limits, base.footprint):
        return base
    return RobotProfile(base.name, kinematics, limits, footprint, base.description)
