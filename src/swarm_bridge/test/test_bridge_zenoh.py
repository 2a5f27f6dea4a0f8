"""Two bridge nodes on transport zenoh, through a router: the same node, stats and CSV log."""

from __future__ import annotations

import time

from bridge_helpers import bridge_parameters
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from states import make_states
from swarm_bridge.bridge_node import BridgeNode
from swarm_bridge.errors import LinkError
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py.link_log import read_link_log
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_msgs_py.state_matrix import to_msg
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, ros_context, spin_until
from zenoh_helpers import router

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def zcerts(certs, tmp_path):
    """Return the sites' certificates and a router's, from the same CA."""
    from swarm_bridge.certs import make_certs
    return {**certs, **make_certs(tmp_path / 'ca', ['router'])}


def _zenoh_parameters(site: str, peers: list[str], files, log_dir,
                      endpoint: str) -> list[Parameter]:
    return bridge_parameters(site, 'client', peers, files, log_dir) + [
        Parameter('transport', value='zenoh'), Parameter('zenoh.mode', value='client'),
        Parameter('zenoh.connect', value=[endpoint])]


def test_states_cross_a_zenoh_router_with_stats_and_log(zcerts, tmp_path, ros_domains):
    domains = ros_domains(2)
    with router(zcerts) as endpoint, ros_context(domains.ids[0]) as ctx_a, \
            ros_context(domains.ids[1]) as ctx_b:
        sender = BridgeNode(context=ctx_a, parameter_overrides=_zenoh_parameters(
            'ucla', ['uc'], zcerts['ucla'], tmp_path / 'ucla', endpoint))
        receiver = BridgeNode(context=ctx_b, parameter_overrides=_zenoh_parameters(
            'uc', ['ucla'], zcerts['uc'], tmp_path / 'uc', endpoint))
        source, sink = Node('source', context=ctx_a), Node('sink', context=ctx_b)
        remote: list[StateMatrix] = []
        from_ucla: list[StateMatrix] = []
        stats: list[LinkStats] = []
        publisher = source.create_publisher(StateMatrix, 'states', STATE_QOS)
        sink.create_subscription(StateMatrix, 'remote/states', remote.append, STATE_QOS)
        sink.create_subscription(StateMatrix, 'remote/ucla/states', from_ucla.append,
                                 STATE_QOS)
        sink.create_subscription(LinkStats, 'bridge/link_stats', stats.append, STATUS_QOS)
        executors = []
        for context, nodes in ((ctx_a, (sender, source)), (ctx_b, (receiver, sink))):
            executor = SingleThreadedExecutor(context=context)
            for node in nodes:
                executor.add_node(node)
            executors.append(executor)
        published = []

        def publish() -> None:
            published.append(len(published))
            publisher.publish(to_msg(make_states('ucla', published[-1],
                                                 stamp_ns=time.time_ns())))
        try:
            spin_until(executors, lambda: len(remote) >= 10 and len(from_ucla) >= 10,
                       DISCOVERY_TIMEOUT_S + 10, 'ten remote states over zenoh, on both topics',
                       every=publish)
            spin_until(executors, lambda: stats and stats[-1].received >= 10, 5,
                       'link stats counting them')
        finally:
            for executor in executors:
                executor.shutdown()
            sender.destroy_node()
            receiver.destroy_node()
            source.destroy_node()
            sink.destroy_node()
    assert sender.transport == 'zenoh' and all(msg.site == 'ucla' for msg in remote)
    # The peer's own topic carries its matrices too (remote/states: every peer's). Each
    # subscription matches in its own time: the two need not hold the same first ones.
    assert all(msg.site == 'ucla' for msg in from_ucla)
    last = stats[-1]
    assert (last.site, last.peer, last.connected, last.connects) == ('uc', 'ucla', True, 1)
    assert last.duplicates == 0 and last.reordered == 0
    # One host, a loaded one: the offset estimate is off by a few ms at most.
    assert -0.05 < last.delay_p50 < 0.5 and 0 < last.rtt < 0.5
    rows = read_link_log(next((tmp_path / 'uc').glob('*.csv')))
    assert len(rows) >= 10 and all(-0.05 < row.delay_s < 0.5 for row in rows)
    assert all(abs(row.clock_offset_s) < 0.05 for row in rows)


def test_zenoh_peers_are_names_only(certs, tmp_path, ros_domain):
    with ros_context(ros_domain) as context, pytest.raises(LinkError, match='site names'):
        BridgeNode(context=context, parameter_overrides=bridge_parameters(
            'uc', 'client', ['ucla@127.0.0.1:9540'], certs['uc'], tmp_path) + [
            Parameter('transport', value='zenoh'),
            Parameter('zenoh.connect', value=['tls/127.0.0.1:7447'])])
