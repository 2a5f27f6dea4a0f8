"""The Zenoh transport: sites through a router with mutual TLS, accounting, access control."""

from __future__ import annotations

import json
import logging
import math
import threading
import time

import pytest
from rclpy.serialization import deserialize_message
from states import make_states
from swarm_bridge.errors import LinkError
from swarm_bridge.zenoh_link.config import session_config, ZenohLinkConfig
from swarm_bridge.zenoh_link.keys import decode_echo_query, encode_echo_reply, Stamps
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py import cdr
from swarm_testing.waiting import wait_for
import zenoh
from zenoh_helpers import engine, free_port, router

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def zcerts(certs, tmp_path):
    """Return the sites' certificates and, from the same CA, a router's and a viewer's."""
    from swarm_bridge.certs import make_certs
    return {**certs, **make_certs(tmp_path / 'ca', ['router', 'viewer'])}


def _client(certs, name: str, endpoint: str) -> zenoh.Session:
    """Open a plain Zenoh client session with ``name``'s certificate (no swarm_bridge)."""
    config = session_config(ZenohLinkConfig(site=name, peers=(), tls=certs[name],
                                            mode='client', connect=(endpoint,)))
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def _connected(link, peer: str) -> bool:
    return next(s for s in link.snapshot() if s.peer == peer).connected


def test_two_sites_through_a_router_count_every_matrix(zcerts):
    with router(zcerts) as endpoint, \
            engine('ucla', ['uc'], zcerts['ucla'], mode='client',
                   connect=(endpoint,)) as (sender, _), \
            engine('uc', ['ucla'], zcerts['uc'], mode='client',
                   connect=(endpoint,)) as (receiver, collector):
        wait_for(lambda: _connected(sender, 'uc') and _connected(receiver, 'ucla'), 10.0,
                 'both sites see each other')
        sender.skip(1)  # Never reached the bridge: a gap the receiver counts lost.
        for seq in range(20):
            sender.submit(make_states('ucla', seq), source_ns=1)
        wait_for(lambda: len(collector.seqs()) == 20, 5.0, 'every matrix received')
        snap = next(s for s in receiver.snapshot() if s.peer == 'ucla')
        first = collector.items[0]
    assert collector.seqs() == list(range(1, 21))
    assert (snap.received, snap.lost, snap.reordered, snap.duplicates) == (20, 0, 0, 0)
    assert first.layout.site == 'ucla' and first.states.seq == 0
    # One host, a loaded one: offset and delay within a few ms of zero.
    assert abs(first.clock_offset_s) < 0.05 and -0.05 < first.delay_s < 0.5
    assert math.isfinite(snap.rtt_s) and snap.connects == 1


def test_a_congested_sender_never_blocks_submit_and_counts_what_it_drops(zcerts, caplog):
    with router(zcerts) as endpoint, \
            engine('ucla', ['uc'], zcerts['ucla'], mode='client', connect=(endpoint,),
                   send_queue_size=3) as (sender, _), \
            engine('uc', ['ucla'], zcerts['uc'], mode='client',
                   connect=(endpoint,)) as (receiver, collector):
        wait_for(lambda: _connected(sender, 'uc') and _connected(receiver, 'ucla'), 10.0,
                 'both sites see each other')
        # A put held as BLOCK holds it while Zenoh's transmission queue is full.
        congested, put = threading.Event(), sender._put
        sender._put = lambda item: congested.wait(10.0) and put(item)
        sender.submit(make_states('ucla', 0), source_ns=1)
        wait_for(lambda: not len(sender._outgoing), 5.0, 'the sender holding the first')
        started = time.monotonic()
        with caplog.at_level(logging.WARNING, logger='swarm_bridge.zenoh_link.engine'):
            for seq in range(1, 11):
                sender.submit(make_states('ucla', seq), source_ns=1)
        submitting_s = time.monotonic() - started
        congested.set()
        wait_for(lambda: 10 in collector.seqs(), 5.0, 'the newest matrix received')
        sent = next(s for s in sender.snapshot() if s.peer == 'uc')
        got = next(s for s in receiver.snapshot() if s.peer == 'ucla')
    assert submitting_s < 0.5  # Ten submits, none waiting for the held put.
    # 0 in flight, 1..7 pushed out of the queue of 3 by 8..10: counted at both ends.
    assert collector.seqs() == [0, 8, 9, 10]
    assert sent.dropped_overflow == 7 and (got.received, got.lost) == (4, 7)
    assert 'the send queue is full (3)' in caplog.text


def test_a_plain_zenoh_subscriber_reads_a_sites_states_as_ros_cdr(zcerts):
    with router(zcerts) as endpoint, \
            engine('ucla', ['uc'], zcerts['ucla'], mode='client',
                   connect=(endpoint,)) as (sender, _):
        viewer = _client(zcerts, 'viewer', endpoint)
        samples: list[zenoh.Sample] = []
        viewer.declare_subscriber('ucla/states', samples.append)
        try:
            # The viewer's subscription takes a moment to reach the router: send until seen.
            seq = iter(range(1000))
            wait_for(lambda: sender.submit(make_states('ucla', next(seq)), 1) or samples,
                     5.0, 'the viewer gets a matrix')
        finally:
            viewer.close()
    sample = samples[0]
    message = deserialize_message(sample.payload.to_bytes(), StateMatrix)
    assert str(sample.key_expr) == 'ucla/states' and message.site == 'ucla'
    assert list(message.ids) == list(range(100, 110)) and message.header.frame_id == 'arena'
    assert Stamps.decode(sample.attachment.to_bytes()).link_seq == message.seq


def test_a_site_publishing_under_another_sites_key_is_refused(zcerts, caplog):
    with router(zcerts) as endpoint, \
            engine('ucla', ['uc'], zcerts['ucla'], mode='client',
                   connect=(endpoint,)) as (sender, _), \
            engine('uc', ['ucla', 'sceaux'], zcerts['uc'], mode='client',
                   connect=(endpoint,)) as (receiver, collector):
        # Both ways: ucla's session must know uc's subscription before it publishes (Zenoh
        # drops a publication no known subscription matches).
        wait_for(lambda: _connected(receiver, 'ucla') and _connected(sender, 'uc'), 10.0,
                 'uc and ucla see each other')
        forger = _client(zcerts, 'sceaux', endpoint)
        try:
            forged = cdr.serialize(make_states('ucla', 999))
            stamps = Stamps(1, 999, 0, 0).encode()
            for seq in range(10):
                forger.put('ucla/states', forged, attachment=stamps)  # The router drops it.
                sender.submit(make_states('ucla', seq), source_ns=1)
            wait_for(lambda: len(collector.seqs()) >= 10, 5.0, "ucla's own matrices")
            # Under its own key, sceaux's session passes the router; the bridge refuses a
            # payload that names another site, and says so.
            with caplog.at_level(logging.WARNING, logger='swarm_bridge.zenoh_link.engine'):
                wait_for(lambda: forger.put('sceaux/states', forged, attachment=stamps)
                         or receiver.peer('sceaux').refused, 5.0, 'the forged payload refused')
                receiver.snapshot()  # Logs the failures of the period.
        finally:
            forger.close()
    assert collector.seqs() == list(range(10))
    assert all(item.states.seq < 999 for item in collector.items)
    assert 'matrix under sceaux/states refused' in caplog.text


def test_matrices_before_the_clock_is_measured_are_counted_not_republished(zcerts):
    with router(zcerts) as endpoint, \
            engine('uc', ['ucla'], zcerts['uc'], mode='client',
                   connect=(endpoint,)) as (receiver, collector):
        # ucla's session publishes, but answers no echo: uc cannot know its clock.
        mute = _client(zcerts, 'ucla', endpoint)
        try:
            payload = cdr.serialize(make_states('ucla', 0))
            wait_for(lambda: mute.put('ucla/states', payload,
                                      attachment=Stamps(1, 0, 0, 0).encode())
                     or receiver.peer('ucla').unsynchronized, 5.0, 'a matrix arrives')
        finally:
            mute.close()
    assert collector.seqs() == [] and not _connected(receiver, 'ucla')


def test_a_peer_silent_past_the_dead_timeout_is_disconnected(zcerts):
    with router(zcerts) as endpoint, \
            engine('uc', ['ucla'], zcerts['uc'], mode='client',
                   connect=(endpoint,)) as (receiver, _):
        with engine('ucla', ['uc'], zcerts['ucla'], mode='client', connect=(endpoint,)):
            wait_for(lambda: _connected(receiver, 'ucla'), 10.0, 'uc sees ucla')
        wait_for(lambda: not _connected(receiver, 'ucla'), 3.0, 'ucla declared down')
    assert receiver.peer('ucla').connects == 1


def test_two_sites_as_peers_without_a_router(zcerts):
    endpoint = f'tls/127.0.0.1:{free_port()}'
    with engine('uc', ['ucla'], zcerts['uc'], listen=(endpoint,)) as (receiver, collector), \
            engine('ucla', ['uc'], zcerts['ucla'], connect=(endpoint,)) as (sender, _):
        wait_for(lambda: _connected(sender, 'uc') and _connected(receiver, 'ucla'), 10.0,
                 'the peers see each other')
        for seq in range(5):
            sender.submit(make_states('ucla', seq), source_ns=1)
        wait_for(lambda: len(collector.seqs()) == 5, 5.0, 'every matrix received')
    assert collector.seqs() == list(range(5))


def test_latest_value_mode_over_quic_never_republishes_an_older_matrix(zcerts):
    endpoint = f'quic/127.0.0.1:{free_port()}?mixed_rel=1'
    with engine('uc', ['ucla'], zcerts['uc'], listen=(endpoint,),
                reliable=False) as (receiver, collector):
        # ucla by hand: a session with its certificate that answers the clock echoes and
        # publishes matrices out of order, as a lossy path with late copies would deliver them.
        config = session_config(ZenohLinkConfig(site='ucla', peers=('uc',), tls=zcerts['ucla'],
                                                connect=(endpoint,)))
        ucla = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        try:
            ucla.declare_queryable('ucla/bridge/clock', lambda query: query.reply(
                'ucla/bridge/clock', encode_echo_reply(
                    decode_echo_query(query.payload.to_bytes()), time.time_ns(),
                    time.time_ns())))
            wait_for(lambda: _connected(receiver, 'ucla'), 10.0, 'uc measures ucla')
            links = ucla.info.links()
            publisher = ucla.declare_publisher('ucla/states',
                                               reliability=zenoh.Reliability.BEST_EFFORT)
            for seq in (0, 2, 1, 3):
                publisher.put(cdr.serialize(make_states('ucla', seq)),
                              attachment=Stamps(7, seq, time.time_ns(), 1).encode())
            wait_for(lambda: receiver.peer('ucla').sequence.received == 4, 5.0,
                     'four matrices in')
        finally:
            ucla.close()
    assert collector.seqs() == [0, 2, 3] and receiver.peer('ucla').stale == 1
    snap = next(s for s in receiver.snapshot() if s.peer == 'ucla')
    assert (snap.lost, snap.reordered) == (0, 1)
    # The path is one QUIC connection: a reliable stream and best-effort datagrams.
    assert sorted(str(link.reliability) for link in links) == [
        'Reliability.BEST_EFFORT', 'Reliability.RELIABLE']


def test_a_certificate_of_another_ca_is_refused_while_the_others_flow(zcerts):
    with router(zcerts) as endpoint, \
            engine('ucla', ['uc'], zcerts['ucla'], mode='client',
                   connect=(endpoint,)) as (sender, _), \
            engine('uc', ['ucla'], zcerts['uc'], mode='client',
                   connect=(endpoint,)) as (receiver, collector):
        wait_for(lambda: _connected(receiver, 'ucla'), 10.0, 'uc sees ucla')
        # "uc" again, but signed by another CA: the router's TLS refuses it, so Zenoh cannot
        # open its session (a client opens only once connected to a router).
        with pytest.raises(LinkError, match='zenoh session of site uc'):
            with engine('uc', ['ucla'], zcerts['stranger'], mode='client',
                        connect=(endpoint,)):
                pass
        for seq in range(5):
            sender.submit(make_states('ucla', seq), source_ns=1)
        wait_for(lambda: len(collector.seqs()) == 5, 5.0, 'ucla still flowing to uc')
