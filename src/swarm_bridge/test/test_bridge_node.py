"""Two bridge nodes, two ROS domains, one TLS link: states in, remote/states and stats out."""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import math
import os
import socket
import threading
import time

from bridge_helpers import bridge_pair, bridge_parameters, lone_server
from link_helpers import connected, engine, snap
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from states import make_states
from swarm_bridge import bridge_node, host_tuning
from swarm_bridge.bridge_node import BridgeNode
from swarm_bridge.errors import BridgeError, HostTuningError
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.link_log import read_link_log
from swarm_msgs_py.qos import STATE_QOS
from swarm_msgs_py.state_matrix import to_msg
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
from swarm_testing.waiting import wait_for


def test_states_cross_the_bridge_with_stats_and_log(certs, tmp_path, ros_domains):
    domains = ros_domains(2)
    with ros_context(domains.ids[0]) as ctx_a, ros_context(domains.ids[1]) as ctx_b, \
            bridge_pair(certs, tmp_path, ctx_a, ctx_b) as pair:
        client, server, publisher = pair.client, pair.server, pair.publisher
        remote, stats, client_stats, executors = (pair.remote, pair.stats, pair.client_stats,
                                                  pair.executors)
        sent: dict[int, StateMatrix] = {}
        refused: list[int] = []

        def publish() -> None:
            seq = len(sent)
            msg = to_msg(make_states('ucla', seq, stamp_ns=time.time_ns()))
            if len(remote) >= 3 and not refused:  # Once linked: the receiver sees its gap.
                msg.x[0] = math.nan  # Malformed: must be refused, not forwarded.
                refused.append(seq)
            sent[seq] = msg
            publisher.publish(msg)

        spin_until(executors, lambda: len(remote) >= 10 and refused
                   and remote[-1].seq > refused[0], DISCOVERY_TIMEOUT_S + 10,
                   'ten remote states, some after the refused one', every=publish)
        # The refused matrix never reached the link: the receiver counts it lost (issue 17).
        spin_until(executors, lambda: stats and stats[-1].received >= 10
                   and stats[-1].lost == 1, 5, 'link stats counting them')
        stamp_errors_ns = []
        for msg in remote:
            original = sent[msg.seq]
            assert msg.site == 'ucla' and msg.seq != refused[0]
            assert list(msg.x) == list(original.x)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            original_stamp = (original.header.stamp.sec * 10**9
                              + original.header.stamp.nanosec)
            stamp_errors_ns.append(abs(stamp - original_stamp))
        last = stats[-1]
        assert (last.site, last.peer, last.connected, last.connects) == (
            'uc', 'ucla', True, 1)
        assert last.lost == 1 and last.duplicates == 0 and last.reordered == 0
        assert -0.005 < last.delay_p50 < 0.5 and 0 < last.rtt < 0.5

        result = client.set_parameters([Parameter('send_rate_hz', value=25.0)])
        assert result[0].successful
        result = client.set_parameters([Parameter('site', value='other')])
        assert not result[0].successful

        # The server goes away: the client keeps reporting the link, as down.
        executors[1].remove_node(server)
        server.destroy_node()
        pair.server_alive = False
        spin_until(executors[:1], lambda: client_stats and not client_stats[-1].connected,
                   10, 'LinkStats with connected=false')
        assert client_stats[-1].peer == 'uc' and client_stats[-1].sent >= 10
    records = read_link_log(tmp_path / 'uc' / 'link_uc_from_ucla.csv')
    assert len(records) >= len(remote)
    seqs = [record.seq for record in records]
    assert [b - a for a, b in zip(seqs, seqs[1:]) if b - a != 1] == [2]  # The refused one.
    assert all(record.connected_epoch == 1 for record in records)
    # Same clock, so the true offset is 0 and a republished stamp moves by the estimate's
    # error: at most half the round trip of the echo in use (each row says which), which two
    # nodes sharing one GIL on a loaded machine can stretch to tens of milliseconds.
    assert max(stamp_errors_ns) <= max(r.rtt_s for r in records) / 2 * 1e9 + 2_000_000
    assert all(-0.005 < record.delay_s <= record.publish_delay_s < 0.5 for record in records)
    assert (tmp_path / 'ucla' / 'link_ucla_from_uc.csv').exists()


def test_send_rate_sends_the_latest_matrix_at_that_rate_and_changes_live(
        certs, tmp_path, ros_domains):
    domains = ros_domains(2)
    rate_hz = 4.0
    with ros_context(domains.ids[0]) as ctx_a, ros_context(domains.ids[1]) as ctx_b, \
            bridge_pair(certs, tmp_path, ctx_a, ctx_b,
                        (Parameter('send_rate_hz', value=rate_hz),)) as pair:
        published: list[int] = []
        arrivals: list[float] = []

        def publish() -> None:  # Every spin round: far faster than rate_hz.
            published.append(len(published))
            pair.publisher.publish(to_msg(make_states('ucla', published[-1],
                                                      stamp_ns=time.time_ns())))
            arrivals.extend(time.monotonic() for _ in range(len(pair.remote) - len(arrivals)))

        spin_until(pair.executors, lambda: len(pair.remote) >= 6, DISCOVERY_TIMEOUT_S + 10,
                   'six sampled states', every=publish)
        seqs = [msg.seq for msg in pair.remote]
        assert seqs == sorted(set(seqs)), seqs
        # Sampled, not forwarded: most published matrices were skipped ...
        assert len(published) > 3 * len(seqs) and max(b - a for a, b in zip(seqs, seqs[1:])) > 1
        # ... and five intervals at 4 Hz take >= 1.25 s; allow for timer jitter. Every
        # matrix forwarded would bring the six within a fraction of that.
        assert arrivals[5] - arrivals[0] > 0.6 * 5 / rate_hz

        # Live: 0 forwards every matrix again.
        assert pair.client.set_parameters([Parameter('send_rate_hz', value=0.0)])[0].successful
        first = len(published)
        spin_until(pair.executors, lambda: len(published) >= first + 10, 5, 'ten more published',
                   every=publish)
        wanted = set(range(first, first + 10))
        spin_until(pair.executors, lambda: wanted <= {msg.seq for msg in pair.remote}, 5,
                   'every one of them forwarded')
        for value in (-1.0, math.nan):
            assert not pair.client.set_parameters(
                [Parameter('send_rate_hz', value=value)])[0].successful


def test_a_second_publisher_of_local_states_is_named(certs, tmp_path, ros_domains):
    domains = ros_domains(2)
    with ros_context(domains.ids[0]) as ctx_a, ros_context(domains.ids[1]) as ctx_b, \
            bridge_pair(certs, tmp_path, ctx_a, ctx_b) as pair:
        spin_until(pair.executors, lambda: pair.client.local_publishers == ['/source'],
                   DISCOVERY_TIMEOUT_S + 5, 'the one source seen by the bridge')
        intruder = Node('intruder', namespace='lab2', context=ctx_a)
        try:
            intruder.create_publisher(StateMatrix, '/states', STATE_QOS)
            spin_until(pair.executors, lambda: pair.client.local_publishers == [
                '/lab2/intruder', '/source'], DISCOVERY_TIMEOUT_S + 5, 'both sources named')
        finally:
            intruder.destroy_node()


def test_missing_certificates_stop_the_start_with_a_clear_error(tmp_path, certs, ros_domain):
    with ros_context(ros_domain) as context:
        parameters = bridge_parameters('uc', 'server', ['ucla'], certs['uc'], tmp_path)
        parameters[5] = Parameter('tls.ca', value=str(tmp_path / 'nope.pem'))
        with pytest.raises(BridgeError, match=r'tls.ca .*nope.pem.* make_certs'):
            BridgeNode(context=context, parameter_overrides=parameters)
        parameters = bridge_parameters('uc', 'sideways', ['ucla'], certs['uc'], tmp_path)
        with pytest.raises(ParameterError, match="role is 'sideways'; expected one of server"):
            BridgeNode(context=context, parameter_overrides=parameters)


def test_plain_tcp_only_on_request_and_warned(tmp_path, certs, ros_domain):
    with lone_server(ros_domain, certs, tmp_path, Parameter('tls.enabled', value=False)) as node:
        assert node.engine.config.tls is None


def test_datagrams_on_request_take_udp_on_the_listen_port_and_need_tls(tmp_path, certs,
                                                                       ros_domain):
    with lone_server(ros_domain, certs, tmp_path, Parameter('datagrams', value=True)) as node:
        assert node.engine.config.datagrams
        assert node.engine.datagram_port.port == node.engine.bound_port
    with ros_context(ros_domain) as context:
        parameters = bridge_parameters('uc', 'server', ['ucla'], certs['uc'], tmp_path)
        parameters += [Parameter('datagrams', value=True), Parameter('tls.enabled', value=False)]
        with pytest.raises(BridgeError, match='datagrams need TLS'):
            BridgeNode(context=context, parameter_overrides=parameters)


@pytest.mark.root('the PM QoS device /dev/cpu_dma_latency')
def test_cpu_wakeup_latency_is_held_while_the_bridge_runs(tmp_path, certs, ros_domain):
    before = host_tuning.current_latency_us()
    latency = Parameter('cpu_wakeup_latency_us', value=9)
    with lone_server(ros_domain, certs, tmp_path, latency) as node:
        assert node.cpu_latency is not None and node.cpu_latency.held
        assert host_tuning.current_latency_us() <= 9
    assert host_tuning.current_latency_us() == before


def test_a_refused_cpu_latency_request_leaves_the_bridge_serving(tmp_path, certs, ros_domain,
                                                                 monkeypatch):
    def refuse(latency_us):
        raise HostTuningError('/dev/cpu_dma_latency: permission denied')

    monkeypatch.setattr(bridge_node, 'CpuLatencyRequest', refuse)
    latency = Parameter('cpu_wakeup_latency_us', value=0)
    with lone_server(ros_domain, certs, tmp_path, latency) as node:
        assert node.cpu_latency is None
        assert node.engine.bound_port


def test_a_port_in_use_stops_the_start_and_leaves_no_thread(tmp_path, certs, ros_domain):
    with socket.socket() as taken, ros_context(ros_domain) as context:
        taken.bind(('127.0.0.1', 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        parameters = bridge_parameters('uc', 'server', ['ucla'], certs['uc'], tmp_path,
                                       port=port)
        with pytest.raises(BridgeError, match=str(port)):
            BridgeNode(context=context, parameter_overrides=parameters)
        assert not [thread.name for thread in threading.enumerate()
                    if thread.name == 'bridge-intake']


@pytest.mark.root('CAP_SYS_NICE for SCHED_FIFO')
def test_realtime_priority_puts_the_bridge_threads_under_sched_fifo_while_it_runs(
        tmp_path, certs, ros_domain):
    priority = Parameter('realtime_priority', value=5)
    with lone_server(ros_domain, certs, tmp_path, priority) as node:
        assert node.fifo_scheduling is not None and node.fifo_scheduling.held
        for name in ('bridge-intake', 'swarm_bridge_accept'):
            thread = next(t for t in threading.enumerate() if t.name == name)
            assert os.sched_getscheduler(thread.native_id) == os.SCHED_FIFO, name
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


@contextlib.contextmanager
def publishing_fast(context, rate_hz: float = 500.0) -> Iterator[list[int]]:
    """Publish ucla's ``states`` at ``rate_hz`` from a thread; yield the seqs published so far."""
    source = Node('source', context=context)
    publisher = source.create_publisher(StateMatrix, 'states', STATE_QOS)
    published: list[int] = []
    stop = threading.Event()

    def publish() -> None:
        while not stop.wait(1.0 / rate_hz):
            publisher.publish(to_msg(make_states('ucla', len(published),
                                                 stamp_ns=time.time_ns())))
            published.append(len(published))

    thread = threading.Thread(target=publish, name='fast-source')
    thread.start()
    try:
        yield published
    finally:
        stop.set()
        thread.join(5)
        source.destroy_node()


def test_a_matrix_arriving_while_the_bridge_is_built_is_sent_not_fatal(
        certs, tmp_path, ros_domain, monkeypatch):
    # Issue 18: a source already publishing when the bridge starts. The first matrix is
    # handled the moment the intake thread runs, before the code that started that thread
    # goes on (the worst case of the race): the node must be whole by then.
    first_handled = threading.Event()
    on_local_states = BridgeNode._on_local_states

    def handled(node, data, info):
        try:
            on_local_states(node, data, info)
        finally:
            first_handled.set()

    thread_start = threading.Thread.start

    def start_and_let_the_first_matrix_through(thread):
        thread_start(thread)
        if thread.name == 'bridge-intake':
            assert first_handled.wait(DISCOVERY_TIMEOUT_S), 'no matrix reached the intake'

    monkeypatch.setattr(BridgeNode, '_on_local_states', handled)
    monkeypatch.setattr(threading.Thread, 'start', start_and_let_the_first_matrix_through)
    with ros_context(ros_domain) as context, publishing_fast(context) as published, \
            engine('uc', ['ucla'], certs['uc'], listen=True) as (peer, at_peer):
        for round_ in range(3):
            first_handled.clear()
            bridge = BridgeNode(context=context, parameter_overrides=bridge_parameters(
                'ucla', 'client', [f'uc@127.0.0.1:{peer.bound_port}'], certs['ucla'],
                tmp_path / str(round_)))
            try:
                assert first_handled.is_set()
                with executor_for(context) as executor:
                    executor.add_node(bridge)
                    received = len(at_peer.items)
                    spin_until(executor, lambda: len(at_peer.items) >= received + 20
                               and snap(bridge.engine, 'uc').received >= 5, 10,
                               f'20 matrices sent and 5 received in round {round_}',
                               every=lambda: peer.submit(make_states('uc'), time.time_ns()))
                seqs = [item.states.seq for item in at_peer.items[received:]]
                assert seqs == sorted(seqs) and seqs[-1] < len(published)
            finally:
                bridge.destroy_node()
            assert not any(thread.name == 'bridge-intake' for thread in threading.enumerate())
            assert len(read_link_log(tmp_path / str(round_) / 'link_ucla_from_uc.csv')) >= 5
            wait_for(lambda: not connected(peer, 'ucla'), 5, f'round {round_} link closed')
