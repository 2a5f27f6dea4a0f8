"""Errors of swarm_testing: one base for what its tools raise on purpose.

Not a ``SwarmnetError``: this package depends on rclpy alone, so that swarm_msgs can test with
it (a product error base would make the two packages depend on each other).
"""

from __future__ import annotations


class TestingError(Exception):
    """A test tool that cannot do what it was asked (no free domain, no root, bad setting)."""

    __test__ = False  # Not a test class, whatever pytest's name rule says.


class ImpairError(TestingError):
    """The impairment cannot be set up or configured (not root, bad value, ip failed)."""
