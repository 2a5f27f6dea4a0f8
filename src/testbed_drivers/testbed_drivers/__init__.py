"""testbed_drivers: the swarmnet robot drivers, their fake devices and the virtual testbed.

Pure modules (no rclpy, no messages):

- ``errors``: ``DriverError``, the package's base error, and every error of the package;
- ``registry``: the ``RobotDriver`` interface, ``DriverConfig``, ``create_driver``;
- ``driver_core``: latest command per robot, watchdog, headings, status rows;
- ``microcar_protocol``, ``microcar``: the micro-car radio frames and the ``microcar`` driver;
- ``player_protocol``, ``player_connection``, ``khepera3``: the Player 3 subset, one robot's
  Player connection and the ``khepera3`` driver;
- ``fake_driver``: the in-memory ``fake`` driver;
- ``profiles``: the kinematic profiles (``ideal``, ``microcar``, ``khepera3``): kinematics,
  limits and body of each robot type, the one table of robot numbers;
- ``bodies``: footprints, exact clearances, walls, push-out;
- ``contacts``: contact episodes and smallest clearances (``ContactTracker``), their log lines;
- ``fleet``: the fleet simulator's core;
- ``fake_microcar``, ``fake_player``: fake devices behind the real wire protocols (and the
  executables of the same names).

Node modules (import rclpy): ``driver_node`` (executable ``driver``) and ``fleet_sim_node``
(executable ``fleet_sim``).

This package imports the registry, the core, the profiles, bodies and contacts, the fleet
and the errors; the drivers and the fakes are imported when asked for (``create_driver``
imports a driver's module on first use).
"""

from testbed_drivers.bodies import Body, Circle, clearance, Footprint, Rectangle
from testbed_drivers.contacts import ContactEvents, ContactTracker
from testbed_drivers.driver_core import DriverCore
from testbed_drivers.errors import (DriverConfigError, DriverError, FakeDeviceError,
                                    FleetError, PlayerProtocolError, PlayerRequestError,
                                    RadioFrameError)
from testbed_drivers.fleet import Fleet, FleetConfig, random_poses
from testbed_drivers.profiles import customised, profile, PROFILE_NAMES, PROFILES, RobotProfile
from testbed_drivers.registry import (create_driver, driver_names, DriverConfig, Feedback,
                                      LinkEvent, LinkEvents, LinkState, OdometryReset,
                                      register_driver, RobotDriver)

__all__ = [
    'Body', 'Circle', 'clearance', 'ContactEvents', 'ContactTracker', 'create_driver',
    'customised', 'DriverConfig', 'DriverConfigError', 'DriverCore', 'DriverError',
    'driver_names', 'FakeDeviceError', 'Feedback', 'Fleet', 'FleetConfig', 'FleetError',
    'Footprint', 'LinkEvent', 'LinkEvents', 'LinkState', 'OdometryReset', 'PlayerProtocolError',
    'PlayerRequestError', 'profile', 'PROFILE_NAMES', 'PROFILES', 'RadioFrameError',
    'random_poses', 'Rectangle', 'register_driver', 'RobotDriver', 'RobotProfile',
]
