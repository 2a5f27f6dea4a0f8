"""Node-test helper: the node under test and its probe, each on its own rclpy context."""

from __future__ import annotations

from collections.abc import Callable, Iterator
import contextlib
from typing import NamedTuple, Protocol, TypeVar

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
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


class Prober(Protocol):
    """A test's probe: it talks to the node under test through its own node."""

    node: Node


N = TypeVar('N', bound=Node)
P = TypeVar('P', bound=Prober)


@contextlib.contextmanager
def node_and_probe(domain: int, make_node: Callable[[Context], N],
                   make_probe: Callable[[Context], P]
                   ) -> Iterator[tuple[N, P, list[SingleThreadedExecutor]]]:
    """Yield the node under test, its probe and both executors; destroy both nodes after."""
    with two_contexts(domain) as contexts:
        node = make_node(contexts.node_context)
        probe = make_probe(contexts.probe_context)
        contexts.node_executor.add_node(node)
        contexts.probe_executor.add_node(probe.node)
        try:
            yield node, probe, [contexts.node_executor, contexts.probe_executor]
        finally:
            node.destroy_node()
            probe.node.destroy_node()
