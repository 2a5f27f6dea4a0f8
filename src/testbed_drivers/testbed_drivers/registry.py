"""The robot driver interface and the registry of its implementations.

Pure module. A driver owns the links to one site's robots (a serial radio, Player TCP
connections, or nothing for the fake), converts an arena-frame velocity command into each
robot's actuation, and reports what the robots say about themselves. The driver node
(``driver_node``) owns the watchdog, the ROS side and the timing; a driver never decides on
its own to keep a robot moving.

Implementations are registered by name; ``create_driver('microcar', config)`` imports the
implementing module only when it is asked for.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
import importlib
from typing import Protocol, runtime_checkable

from swarm_msgs_py.kinematics import (BicycleLimits, DifferentialLimits, HeadingTracking,
                                      Tracking)

from testbed_drivers.errors import DriverConfigError


@dataclass(frozen=True)
class DriverConfig:
    """Everything any driver needs; each implementation reads its own fields.

    Attributes:
        robot_ids: The robots this driver serves (radio addresses for micro-cars).
        port: Serial URL for the micro-car radio (``/dev/ttyUSB0``, ``socket://h:p``,
            ``rfc2217://h:p``, ``loop://``).
        baudrate: Serial baud rate, bit/s.
        hosts: Player server of each robot (``host`` or ``host:port``), same order as
            ``robot_ids``.
        player_index: position2d device index on each Player server.
        bicycle: Micro-car geometry and limits.
        differential: Khepera III geometry and wheel limits.
        tracking: The command conversion law (heading gain or control point) and reverse policy.
        reconnect_period_s: Pause between attempts to reopen a lost link, s.
        connect_timeout_s: Bound on one connection attempt or blocking write, s.
        initial_poses: Start pose (x m, y m, theta rad) of each robot, same order as
            ``robot_ids``: where the fake driver places its robots (empty: a row along x,
            0.3 m apart), and what the khepera3 driver sets each odometry to on connecting
            (empty: reset to zero), with ``reset_odometry_on_connect``.
        reset_odometry_on_connect: khepera3: on the first subscription to each robot, set
            its odometry to its ``initial_poses`` entry, or reset it to (0, 0, 0).
        telemetry_timeout_s: microcar: a car is connected only while its last telemetry
            frame is at most this old, s.
        odometry_fix_period_s: khepera3: the GPS relay corrects each robot's odometry
            (SET_ODOM) at most this often, s.

    """

    robot_ids: tuple[int, ...]
    port: str = ''
    baudrate: int = 115200
    hosts: tuple[str, ...] = ()
    player_index: int = 0
    bicycle: BicycleLimits = field(default_factory=BicycleLimits)
    differential: DifferentialLimits = field(default_factory=DifferentialLimits)
    tracking: Tracking = field(default_factory=HeadingTracking)
    reconnect_period_s: float = 0.5
    connect_timeout_s: float = 1.0
    initial_poses: tuple[tuple[float, float, float], ...] = ()
    reset_odometry_on_connect: bool = True
    telemetry_timeout_s: float = 1.0
    odometry_fix_period_s: float = 0.5


@dataclass(frozen=True)
class Feedback:
    """What a robot reports about itself (micro-car telemetry, Player odometry).

    Attributes:
        x: Position, m, in the robot's reporting frame (the arena frame for the fakes and
            for odometry initialised at the arena pose).
        y: Position, m.
        theta: Heading, rad.
        vx: Velocity in the same frame, m/s.
        vy: Velocity, m/s.
        received_s: When it arrived, monotonic clock, s.

    """

    x: float
    y: float
    theta: float
    vx: float
    vy: float
    received_s: float


@dataclass(frozen=True)
class LinkState:
    """Whether a robot's link works, and the last problem seen on it ('' when none)."""

    connected: bool
    error: str = ''


# One robot's actuation as the driver names it; None means "stop this robot now".
Actuation = tuple[float, ...]


@runtime_checkable
class RobotDriver(Protocol):
    """The interface every driver implements.

    ``convert`` is pure; ``send`` and ``relay_fixes`` must not block longer than
    ``connect_timeout_s`` and must not raise for a dead link (they record the error, which
    ``link`` reports, and the node keeps serving the other robots).
    """

    name: str
    actuation_names: tuple[str, ...]

    def connect(self) -> None:
        """Start connecting (in the background); return at once."""

    def close(self) -> None:
        """Stop every robot that can still be reached, then close all links."""

    def convert(self, robot_id: int, vx: float, vy: float, theta: float) -> Actuation:
        """Return the actuation for arena velocity (vx, vy) m/s at heading ``theta`` rad."""

    def send(self, actuations: Mapping[int, Actuation | None]) -> None:
        """Apply each robot's actuation (None: stop), in as few writes as the link allows."""

    def relay_fixes(self, fixes: Mapping[int, tuple[float, float, float, float]]) -> None:
        """Relay tracker fixes (x m, y m, theta rad, age s) to robots that use them."""

    def link(self, robot_id: int) -> LinkState:
        """Return the state of ``robot_id``'s link."""

    def feedback(self) -> Mapping[int, Feedback]:
        """Return the latest self-report of each robot that sent one."""

    def diagnostics(self) -> Mapping[str, int]:
        """Return the driver's counters (frames, CRC errors, reconnects, ...)."""


@dataclass(frozen=True)
class LinkEvent:
    """A robot's link that came up, started failing or recovered: worth one log line.

    Attributes:
        robot_id: The robot.
        failing: True when the link started failing, False when it came up or recovered.
        text: The log line (names the robot, the link and the cause or the outage).

    """

    robot_id: int
    failing: bool
    text: str


@runtime_checkable
class LinkEvents(Protocol):
    """What a driver that reports its links' failures and recoveries offers."""

    def link_events(self) -> list[LinkEvent]:
        """Return, and forget, the link changes since the last call, oldest first.

        One event when a link first comes up, one when it starts failing and one when it
        works again, however many reconnection attempts came in between.
        """


@runtime_checkable
class OdometryReset(Protocol):
    """What a driver whose robots keep odometry offers besides ``RobotDriver``."""

    def reset_odometry(self) -> Mapping[int, str]:
        """Reset every robot's odometry to (0, 0, 0); return robot id -> '' or the problem.

        May block up to ``connect_timeout_s`` waiting for the robots' replies.
        """


DriverFactory = Callable[[DriverConfig], RobotDriver]

# name -> 'module:attribute' of a factory, imported on first use.
_BUILTIN: dict[str, str] = {
    'microcar': 'testbed_drivers.microcar:MicrocarDriver',
    'khepera3': 'testbed_drivers.khepera3:Khepera3Driver',
    'fake': 'testbed_drivers.fake_driver:FakeDriver',
}
_REGISTERED: dict[str, DriverFactory] = {}


def register_driver(name: str, factory: DriverFactory) -> None:
    """Add a driver implementation under ``name`` (DriverConfigError if the name is taken)."""
    if name in _BUILTIN or name in _REGISTERED:
        raise DriverConfigError(f'a driver named {name!r} is already registered')
    _REGISTERED[name] = factory


def driver_names() -> Sequence[str]:
    """Return the names of every available driver, sorted."""
    return sorted({*_BUILTIN, *_REGISTERED})


def create_driver(name: str, config: DriverConfig) -> RobotDriver:
    """Create the driver called ``name``; raise DriverConfigError for an unknown name."""
    factory = _REGISTERED.get(name)
    if factory is None:
        target = _BUILTIN.get(name)
        if target is None:
            raise DriverConfigError(
                f'unknown driver {name!r}; available: {", ".join(driver_names())}')
        module_name, attribute = target.split(':')
        factory = getattr(importlib.import_module(module_name), attribute)
    driver = factory(config)
    if not isinstance(driver, RobotDriver):
        raise DriverConfigError(f'driver {name!r} does not implement RobotDriver')
    return driver
