"""Node-test helper: the node under test and its probe, each on its own rclpy context."""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
from typing import NamedTuple

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from swarm_testing.ros import executor_for, ros_context


class TwoContexts(NamedTuple):
    node_context: Context
    probe_context: Context
    node_executor: SingleThreadedExecutor
    probe_executor: SingleThreadedExecutor


@contextlib.contextmanager
def two_contexts(domain: int) -> Iterator[TwoContexts]:
    """Yield two contexts on ``domain`` with an executor each; shut all down afterwards."""
    with ros_context(domain) as node_context, ros_context(domain) as probe_context, \
            executor_for(node_context) as node_executor, \
            executor_for(probe_context) as probe_executor:
        yield TwoContexts(node_context, probe_context, node_executor, probe_executor)
