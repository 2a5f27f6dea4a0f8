"""Bodies of the fake robots: their footprints at their true poses, contacts counted.

Pure module. The fake micro-car firmware and the fake Player servers simulate where their
robots truly are; ``BodyWatch`` places each robot's footprint (``profiles``: the micro-car's
rectangle ahead of its rear axle, the Khepera III's circle) at those poses and counts the
contacts with ``contacts.ContactTracker``, as fleet_sim does for its robots, so a run on
the real drivers records the contacts the bodies had, not only what the states suggest.
``add_watch_options`` gives the fakes their ``--contacts-site``, ``--arena-min`` and
``--arena-max`` options; ``watch_from_args`` reads them (``parse_corner``: one corner).
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, field

from swarm_msgs_py.kinematics import Pose

from testbed_drivers.bodies import Body, Footprint
from testbed_drivers.contacts import ContactEvents, ContactTracker
from testbed_drivers.errors import FakeDeviceError


@dataclass
class BodyWatch:
    """Contact episodes among robots of one footprint inside one arena.

    Attributes:
        footprint: Every robot's body outline.
        arena_min: Lower-left corner of the arena, m.
        arena_max: Upper-right corner, m.
        tracker: The counts and smallest clearances so far.

    """

    footprint: Footprint
    arena_min: tuple[float, float] = (0.0, 0.0)
    arena_max: tuple[float, float] = (3.0, 3.0)
    tracker: ContactTracker = field(default_factory=ContactTracker)

    def __post_init__(self) -> None:
        """Reject an arena that is empty or not finite."""
        low, high = self.arena_min, self.arena_max
        if not all(a < b for a, b in zip(low, high)) or len(low) != 2 or len(high) != 2:
            raise FakeDeviceError(f'arena_min {list(low)} must be below arena_max '
                                  f'{list(high)} in x and y')

    def update(self, poses: Mapping[int, Pose]) -> ContactEvents:
        """Place the bodies at ``poses`` (robot id -> true pose); return the contacts begun."""
        bodies = {robot_id: Body.at_pose(self.footprint, pose.x, pose.y, pose.theta)
                  for robot_id, pose in poses.items()}
        return self.tracker.update(bodies, self.arena_min, self.arena_max)


def parse_corner(text: str, option: str) -> tuple[float, float]:
    """Parse ``'x,y'`` (m) for ``option``; FakeDeviceError naming it otherwise."""
    try:
        x, y = (float(value) for value in text.split(','))
    except ValueError:
        raise FakeDeviceError(f'{option}: {text!r} is not x,y') from None
    return x, y


def add_watch_options(parser: argparse.ArgumentParser, robots: str) -> None:
    """Add the fakes' options for watching their ``robots``' bodies (``watch_from_args``)."""
    parser.add_argument('--contacts-site', default='',
                        help=f"publish the {robots}' body contacts on "
                             '/<site>/fleet_sim/contacts (ROS from the environment); '
                             'default: no ROS')
    parser.add_argument('--arena-min', default='0,0', help="the arena's lower-left x,y, m")
    parser.add_argument('--arena-max', default='3,3', help="the arena's upper-right x,y, m")


def watch_from_args(args: argparse.Namespace, footprint: Footprint) -> BodyWatch:
    """Return the watch of bodies of ``footprint`` in the arena the options give."""
    return BodyWatch(footprint, parse_corner(args.arena_min, '--arena-min'),
                     parse_corner(args.arena_max, '--arena-max'))
