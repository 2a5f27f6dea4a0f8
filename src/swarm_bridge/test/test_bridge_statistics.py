"""The bridge node's LinkStats and CSV against known inputs: loss, delays, clock offset."""

from __future__ import annotations

import threading

from bridge_helpers import bridge_pair, bridge_parameters
from fake_peer import FakePeer
from link_helpers import connected, snap
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from states import make_states
from swarm_bridge.bridge_node import BridgeNode
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py import cdr
from swarm_msgs_py.link_log import read_link_log
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_msgs_py.state_matrix import to_msg
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until

# Ten delays, s, whose mean, median, 95th percentile (numpy's linear interpolation) and
# maximum all differ, and differ from the 90th percentile: sorted 1 .. 9, 50. They are stamps
# set back, not waits, so they can be large: the estimators lie 4 s or more apart.
DELAYS_S = (4.0, 1.0, 9.0, 50.0, 2.0, 7.0, 5.0, 8.0, 6.0, 3.0)
MEAN_S = (45.0 + 50.0) / 10  # 9.5; the median is 5.5.
P50_S = (5.0 + 6.0) / 2
P95_S = 9.0 + 0.55 * (50.0 - 9.0)  # Rank 0.95 x 9 = 8.55: 31.55 (p90: rank 8.1, 13.1).
OFFSET_NS = 5_000_000_000
# Loopback transit plus the offset estimate's error, which a loaded machine stretches to a
# tenth of a second or more (0.12 s seen with six test runs on two cores); well under half the
# 4 s between the estimators the test separates (mean 9.5 and median 5.5; p95 31.55, p90 13.1).
TOLERANCE_S = 1.0


def test_matrices_the_bridge_never_got_are_lost_at_the_receiver(certs, tmp_path, ros_domains):
    # Issue 17 item 3: the site publishes seq 0-4, 15-19, 30-34; the bridge never gets the
    # 20 in between (as if paused with SIGSTOP). The receiver must count them lost, and each
    # burst must be in its CSV on disk a quarter second later (rows flushed every 0.1 s).
    domains = ros_domains(2)
    csv = tmp_path / 'uc' / 'link_uc_from_ucla.csv'
    with ros_context(domains.ids[0]) as ctx_a, ros_context(domains.ids[1]) as ctx_b, \
            bridge_pair(certs, tmp_path, ctx_a, ctx_b) as pair:
        client, server = pair.client.engine, pair.server.engine
        spin_until(pair.executors, lambda: connected(client, 'uc')
                   and pair.publisher.get_subscription_count() == 1, DISCOVERY_TIMEOUT_S + 5,
                   'the link up and the bridge subscribed')
        for burst, first in enumerate((0, 15, 30)):
            for seq in range(first, first + 5):
                pair.publisher.publish(to_msg(make_states('ucla', seq)))
            spin_until(pair.executors, lambda: snap(server, 'ucla').received == 5 * burst + 5,
                       10, f'burst {burst} received')
            on_disk = threading.Event()
            threading.Timer(0.25, on_disk.set).start()
            spin_until(pair.executors, on_disk.is_set, 5, 'a quarter second')
            assert len(read_link_log(csv)) == 5 * burst + 5, f'burst {burst} not on disk'
        spin_until(pair.executors, lambda: pair.stats and pair.stats[-1].received == 15, 5,
                   'LinkStats counting the last burst')
        stats = pair.stats[-1]
        assert (stats.received, stats.lost, stats.duplicates) == (15, 20, 0)
        assert snap(client, 'uc').sent == 15
    seqs = [record.seq for record in read_link_log(csv)]
    assert seqs == [*range(0, 5), *range(15, 20), *range(30, 35)]


@pytest.fixture
def fake_server(certs, tmp_path, ros_domain):
    """Bridge uc (plain TCP) on a leased domain, with a LinkStats sink and an executor."""
    with ros_context(ros_domain) as context:
        node = BridgeNode(context=context, parameter_overrides=bridge_parameters(
            'uc', 'server', ['ucla'], certs['uc'], tmp_path)
            + [Parameter('tls.enabled', value=False)])
        sink = Node('sink', context=context)
        stats: list[LinkStats] = []
        remote: list[StateMatrix] = []
        sink.create_subscription(LinkStats, 'bridge/link_stats', stats.append, STATUS_QOS)
        sink.create_subscription(StateMatrix, 'remote/states', remote.append, STATE_QOS)
        try:
            with executor_for(context) as executor:
                executor.add_node(node)
                executor.add_node(sink)
                yield node, executor, stats, remote
        finally:
            sink.destroy_node()
            node.destroy_node()


def test_link_stats_summarise_known_delays_and_take_the_best_echos_offset(fake_server):
    # Issue 20 item 2, end to end: a peer 5 s ahead whose echo replies are held 0.2 s three
    # times in four (its offset then looks 0.1 s less): the offset must be the prompt echo's,
    # in the middle of the window, not the last one's. Then ten matrices of known delays.
    node, executor, stats, _ = fake_server
    peer = FakePeer(node.engine.bound_port, offset_ns=OFFSET_NS,
                    slow_pattern=(False, True, True, True), slow_echo_s=0.2)
    try:
        # Echoes every 0.1 s: generous deadlines, for a loaded machine.
        spin_until(executor, lambda: peer.ready.is_set() and peer.echoes >= 12, 30,
                   'READY and a dozen echoes')
        payload = cdr.serialize(make_states('ucla'))
        for seq, delay_s in enumerate(DELAYS_S):
            peer.send_state(seq, payload, delay_s)
        spin_until(executor, lambda: len([s for s in stats if s.received == 10]) >= 5, 30,
                   'five LinkStats of the ten matrices')
    finally:
        peer.close()
    for message in [s for s in stats if s.received == 10][-5:]:
        # The held echoes' offsets are 0.1 s off: 40 ms tells them apart with margin, and
        # leaves the prompt echo's room for a loaded machine's scheduling.
        assert message.clock_offset == pytest.approx(OFFSET_NS * 1e-9, abs=0.04)
        assert message.delay_last == pytest.approx(DELAYS_S[-1], abs=TOLERANCE_S)
        assert message.delay_mean == pytest.approx(MEAN_S, abs=TOLERANCE_S)
        assert message.delay_p50 == pytest.approx(P50_S, abs=TOLERANCE_S)
        assert message.delay_p95 == pytest.approx(P95_S, abs=TOLERANCE_S)
        assert message.delay_max == pytest.approx(50.0, abs=TOLERANCE_S)
        assert message.rtt > 0  # The last echo's: prompt or held, whichever came last.
        assert (message.lost, message.connected) == (0, True)


def test_a_peer_clock_a_century_off_is_logged_not_fatal(fake_server, monkeypatch):
    # Its stamps moved into the local clock fit no ROS stamp: the matrices are counted and
    # named in the log, not republished, and no thread dies of them.
    thread_failures: list = []
    monkeypatch.setattr(threading, 'excepthook', thread_failures.append)
    node, executor, stats, remote = fake_server
    peer = FakePeer(node.engine.bound_port, offset_ns=2**62)
    try:
        spin_until(executor, peer.ready.is_set, 10, 'READY')
        payload = cdr.serialize(make_states('ucla'))
        for seq in range(3):
            peer.send_state(seq, payload)
        spin_until(executor, lambda: stats and stats[-1].received == 3, 10,
                   'three matrices counted')
    finally:
        peer.close()
    assert remote == [] and thread_failures == []
    assert snap(node.engine, 'ucla').received == 3
