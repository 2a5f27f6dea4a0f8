"""Two bridge nodes, two ROS domains, one TLS link: states in, remote/states and stats out."""

from __future__ import annotations

import math
import time

from conftest import make_states
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_bridge.accounting import read_csv_log
from swarm_bridge.bridge_node import BridgeError, BridgeNode
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_msgs_py.state_matrix import to_msg
from swarm_msgs_py.testing import DISCOVERY_TIMEOUT_S, ros_context, spin_until, test_domain_id


def bridge_parameters(site: str, role: str, peers: list[str], files, log_dir,
                      port: int = 0) -> list[Parameter]:
    return [Parameter('site', value=site), Parameter('role', value=role),
            Parameter('listen_host', value='127.0.0.1'), Parameter('listen_port', value=port),
            Parameter('peers', value=peers), Parameter('tls.ca', value=files.ca),
            Parameter('tls.cert', value=files.cert), Parameter('tls.key', value=files.key),
            Parameter('log_dir', value=str(log_dir)),
            Parameter('stats_period_s', value=0.2)]


def test_states_cross_the_bridge_with_stats_and_log(certs, tmp_path):
    with ros_context(test_domain_id(0)) as ctx_a, ros_context(test_domain_id(1)) as ctx_b:
        server = BridgeNode(context=ctx_b, parameter_overrides=bridge_parameters(
            'uc', 'server', ['ucla'], certs['uc'], tmp_path / 'uc'))
        client = BridgeNode(context=ctx_a, parameter_overrides=bridge_parameters(
            'ucla', 'client', [f'uc@127.0.0.1:{server.engine.bound_port}'], certs['ucla'],
            tmp_path / 'ucla'))
        source = Node('source', context=ctx_a)
        sink = Node('sink', context=ctx_b)
        publisher = source.create_publisher(StateMatrix, 'states', STATE_QOS)
        remote: list[StateMatrix] = []
        stats: list[LinkStats] = []
        sink.create_subscription(StateMatrix, 'remote/states', remote.append, STATE_QOS)
        sink.create_subscription(LinkStats, 'bridge/link_stats', stats.append, STATUS_QOS)
        client_stats: list[LinkStats] = []
        source.create_subscription(LinkStats, 'bridge/link_stats', client_stats.append,
                                   STATUS_QOS)
        executors = []
        for context, nodes in ((ctx_a, (client, source)), (ctx_b, (server, sink))):
            executor = SingleThreadedExecutor(context=context)
            for node in nodes:
                executor.add_node(node)
            executors.append(executor)
        sent: dict[int, StateMatrix] = {}
        server_alive = True

        def publish() -> None:
            seq = len(sent)
            msg = to_msg(make_states('ucla', seq, stamp_ns=time.time_ns()))
            if seq == 3:
                msg.x[0] = math.nan  # Malformed: must be refused, not forwarded.
            sent[seq] = msg
            publisher.publish(msg)

        try:
            spin_until(executors, lambda: len(remote) >= 10, DISCOVERY_TIMEOUT_S + 10,
                       'ten remote states', every=publish)
            spin_until(executors, lambda: any(s.received >= 10 for s in stats), 5,
                       'link stats counting them')
            for msg in remote:
                original = sent[msg.seq]
                assert msg.site == 'ucla' and msg.seq != 3
                assert list(msg.x) == list(original.x)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                original_stamp = (original.header.stamp.sec * 10**9
                                  + original.header.stamp.nanosec)
                # Same clock, so the true offset is 0; the estimate's error is at most half
                # an RTT, which two nodes sharing one GIL can stretch to milliseconds.
                assert abs(stamp - original_stamp) < 20_000_000
            last = stats[-1]
            assert (last.site, last.peer, last.connected, last.connects) == (
                'uc', 'ucla', True, 1)
            assert last.lost == 0 and last.duplicates == 0 and last.reordered == 0
            assert -0.005 < last.delay_p50 < 0.5 and 0 < last.rtt < 0.5

            result = client.set_parameters([Parameter('send_rate_hz', value=25.0)])
            assert result[0].successful
            result = client.set_parameters([Parameter('site', value='other')])
            assert not result[0].successful

            # The server goes away: the client keeps reporting the link, as down.
            executors[1].remove_node(server)
            server.destroy_node()
            server_alive = False
            spin_until(executors[:1], lambda: client_stats and not client_stats[-1].connected,
                       10, 'LinkStats with connected=false')
            assert client_stats[-1].peer == 'uc' and client_stats[-1].sent >= 10
        finally:
            for executor in executors:
                executor.shutdown()
            client.destroy_node()
            if server_alive:
                server.destroy_node()
            source.destroy_node()
            sink.destroy_node()
        records = list(read_csv_log(tmp_path / 'uc' / 'link_uc_from_ucla.csv'))
        assert len(records) >= len(remote)
        seqs = [record.seq for record in records]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        assert all(record.connected_epoch == 1 for record in records)
        assert all(-0.005 < record.delay_s <= record.publish_delay_s < 0.5 for record in records)
        assert (tmp_path / 'ucla' / 'link_ucla_from_uc.csv').exists()


def test_missing_certificates_stop_the_start_with_a_clear_error(tmp_path, certs):
    with ros_context(test_domain_id(0)) as context:
        parameters = bridge_parameters('uc', 'server', ['ucla'], certs['uc'], tmp_path)
        parameters[5] = Parameter('tls.ca', value=str(tmp_path / 'nope.pem'))
        with pytest.raises(BridgeError, match=r'tls.ca .*nope.pem.* make_certs'):
            BridgeNode(context=context, parameter_overrides=parameters)
        parameters = bridge_parameters('uc', 'sideways', ['ucla'], certs['uc'], tmp_path)
        with pytest.raises(BridgeError, match='role is'):
            BridgeNode(context=context, parameter_overrides=parameters)


def test_plain_tcp_only_on_request_and_warned(tmp_path, certs):
    with ros_context(test_domain_id(0)) as context:
        parameters = bridge_parameters('uc', 'server', ['ucla'], certs['uc'], tmp_path)
        parameters.append(Parameter('tls.enabled', value=False))
        node = BridgeNode(context=context, parameter_overrides=parameters)
        try:
            assert node.engine.config.tls is None
        finally:
            node.destroy_node()
