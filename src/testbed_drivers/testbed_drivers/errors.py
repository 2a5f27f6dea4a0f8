"""Errors of testbed_drivers: every one derives from ``DriverError``.

Pure module. ``DriverError`` derives from ``swarm_msgs_py.errors.SwarmnetError``, so a node
that cannot start because of one ends in one log line (``swarm_msgs_py.node_kit.run``).
"""

from __future__ import annotations

from swarm_msgs_py.errors import SwarmnetError


class DriverError(SwarmnetError):
    """Base of every testbed_drivers error."""


class DriverConfigError(DriverError):
    """A driver that cannot be created as configured (unknown name, bad parameter value)."""


class FleetError(DriverError):
    """An impossible fleet configuration (overlapping poses, unknown kinematics, ...)."""


class RadioFrameError(DriverError):
    """A micro-car radio frame that cannot be encoded (a value does not fit) or decoded."""


class PlayerProtocolError(DriverError):
    """Bytes that are not a valid Player message of the implemented subset."""


class PlayerRequestError(DriverError):
    """A request to a robot's Player server that could not be made (not connected, busy)."""


class FakeDeviceError(DriverError):
    """A fake device (micro-car firmware, Player server) that cannot be set up as asked."""
