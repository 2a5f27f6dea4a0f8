"""Errors of swarm_msgs_py; its base ``SwarmnetError`` is the root of every swarmnet error.

Each swarmnet package has one ``errors.py`` whose base class derives from ``SwarmnetError``;
``swarm_msgs_py.node_kit.run`` turns any of them raised while a node starts into one log line
and exit status 1.
"""

from __future__ import annotations


class SwarmnetError(Exception):
    """Base of every error a swarmnet package raises on purpose (one base per package)."""


class MalformedStateMatrix(SwarmnetError, ValueError):
    """A state matrix that cannot be used; ``field`` names the offending field."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f'StateMatrix.{field}: {problem}')
        self.field = field
        self.problem = problem


class MalformedCommandArray(SwarmnetError, ValueError):
    """A command array that cannot be applied; ``field`` names the offending field."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f'CommandArray.{field}: {problem}')
        self.field = field
        self.problem = problem


class LinkLogError(SwarmnetError, ValueError):
    """A link delay log (CSV) whose name, header or rows are not the format's."""


class KinematicsError(SwarmnetError, ValueError):
    """Robot limits or a kinematic profile that cannot describe a real robot."""


class ParameterError(SwarmnetError, ValueError):
    """A node parameter whose value is out of its range, of the wrong type, or inconsistent."""


class FrameMapError(SwarmnetError, ValueError):
    """A map between a site's arena frame and the swarm frame that cannot be used."""
