"""Bridge node test helpers: parameters, a lone server, a client-server pair on two domains."""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
from types import SimpleNamespace

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_bridge.bridge_node import BridgeNode
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_testing.ros import ros_context


def bridge_parameters(site: str, role: str, peers: list[str], files, log_dir,
                      port: int = 0) -> list[Parameter]:
    return [Parameter('site', value=site), Parameter('role', value=role),
            Parameter('listen_host', value='127.0.0.1'), Parameter('listen_port', value=port),
            Parameter('peers', value=peers), Parameter('tls.ca', value=files.ca),
            Parameter('tls.cert', value=files.cert), Parameter('tls.key', value=files.key),
            Parameter('log_dir', value=str(log_dir)),
            Parameter('stats_period_s', value=0.2)]


@contextlib.contextmanager
def lone_server(domain: int, certs, tmp_path, *extra: Parameter) -> Iterator[BridgeNode]:
    """Yield bridge uc alone (server, on ``domain``) with ``extra`` parameters; destroy it."""
    with ros_context(domain) as context:
        node = BridgeNode(context=context, parameter_overrides=bridge_parameters(
            'uc', 'server', ['ucla'], certs['uc'], tmp_path) + list(extra))
        try:
            yield node
        finally:
            node.destroy_node()


@contextlib.contextmanager
def bridge_pair(certs, tmp_path, ctx_a, ctx_b,
                client_extra: tuple[Parameter, ...] = ()) -> Iterator[SimpleNamespace]:
    """Bridge uc (server, domain b) and ucla (client, domain a), a source and a sink node."""
    pair = SimpleNamespace(remote=[], stats=[], client_stats=[], server_alive=True)
    pair.server = BridgeNode(context=ctx_b, parameter_overrides=bridge_parameters(
        'uc', 'server', ['ucla'], certs['uc'], tmp_path / 'uc'))
    pair.client = BridgeNode(context=ctx_a, parameter_overrides=bridge_parameters(
        'ucla', 'client', [f'uc@127.0.0.1:{pair.server.engine.bound_port}'], certs['ucla'],
        tmp_path / 'ucla') + list(client_extra))
    pair.source = Node('source', context=ctx_a)
    pair.sink = Node('sink', context=ctx_b)
    pair.publisher = pair.source.create_publisher(StateMatrix, 'states', STATE_QOS)
    pair.sink.create_subscription(StateMatrix, 'remote/states', pair.remote.append, STATE_QOS)
    pair.sink.create_subscription(LinkStats, 'bridge/link_stats', pair.stats.append,
                                  STATUS_QOS)
    pair.source.create_subscription(LinkStats, 'bridge/link_stats', pair.client_stats.append,
                                    STATUS_QOS)
    pair.executors = []
    for context, nodes in ((ctx_a, (pair.client, pair.source)),
                           (ctx_b, (pair.server, pair.sink))):
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        pair.executors.append(executor)
    try:
        yield pair
    finally:
        for executor in pair.executors:
            executor.shutdown()
        pair.client.destroy_node()
        if pair.server_alive:
            pair.server.destroy_node()
        pair.source.destroy_node()
        pair.sink.destroy_node()
