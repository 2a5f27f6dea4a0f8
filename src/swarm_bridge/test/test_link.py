"""The link engine over loopback: TLS, handshake, accounting, rejections, reconnection."""

from __future__ import annotations

import contextlib
import logging
import socket
import struct
import threading
import time

from fake_peer import hello
from link_helpers import connected, engine, snap
import numpy as np
import pytest
from states import make_states
from swarm_bridge import protocol
from swarm_bridge.errors import LinkError
from swarm_bridge.link import LinkConfig, LinkEngine, PeerSpec
from swarm_msgs_py import cdr
from swarm_testing.waiting import wait_for


def test_tls_link_carries_matrices_both_ways(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla']) as (
                client, at_client):
        wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 5, 'link up')
        for seq in range(20):
            client.submit(make_states('ucla', seq), time.time_ns())
            server.submit(make_states('uc', seq), time.time_ns())
        wait_for(lambda: len(at_server.items) == 20 and len(at_client.items) == 20, 5,
                 '20 matrices each way')
        first = at_server.items[0]
        assert first.peer == 'ucla' and first.states.site == 'ucla'
        np.testing.assert_array_equal(first.states.positions, make_states('ucla', 0).positions)
        assert [item.link_seq for item in at_server.items] == list(range(20))
        # Offset-corrected: on loopback the estimate's error (tens of us) can exceed the delay.
        assert all(-0.005 < item.delay_s < 0.5 for item in at_server.items)
        assert abs(first.clock_offset_s) < 0.01 and first.connected_epoch == 1
        stats = snap(server, 'ucla')
        assert (stats.received, stats.lost, stats.duplicates, stats.reordered) == (20, 0, 0, 0)
        assert snap(client, 'uc').sent == 20
        assert 0 < stats.rtt_s < 0.5 and stats.delay.p50 < 0.5


def test_clock_offset_is_estimated_and_removed(certs):
    skew_ns = 5_000_000_000  # The client's clock runs 5 s ahead.
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla'],
                   clock_ns=lambda: time.time_ns() + skew_ns) as (client, at_client):
        wait_for(lambda: connected(client, 'uc'), 5, 'link up')
        client.submit(make_states('ucla'), time.time_ns() + skew_ns)
        server.submit(make_states('uc'), time.time_ns())
        wait_for(lambda: at_server.items and at_client.items, 5, 'one matrix each way')
        assert at_server.items[0].clock_offset_s == pytest.approx(5.0, abs=0.01)
        assert at_client.items[0].clock_offset_s == pytest.approx(-5.0, abs=0.01)
        # Corrected for the 5 s skew: the bound is a sanity bound, not a latency figure.
        assert -0.005 < at_server.items[0].delay_s < 0.5
        assert -0.005 < at_client.items[0].delay_s < 0.5


def test_server_serves_several_sites_and_never_forwards(certs):
    with engine('uc', ['ucla', 'sceaux'], certs['uc'], listen=True) as (server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla']) as (
                ucla, at_ucla), \
            engine('sceaux', [f'uc@127.0.0.1:{server.bound_port}'], certs['sceaux']) as (
                sceaux, at_sceaux):
        wait_for(lambda: connected(server, 'ucla') and connected(server, 'sceaux'), 5,
                 'both links up')
        wait_for(lambda: connected(ucla, 'uc') and connected(sceaux, 'uc'), 5, 'clients up')
        ucla.submit(make_states('ucla'), time.time_ns())
        sceaux.submit(make_states('sceaux'), time.time_ns())
        server.submit(make_states('uc'), time.time_ns())
        wait_for(lambda: len(at_server.items) == 2 and at_ucla.items and at_sceaux.items, 5,
                 'matrices delivered')
        assert sorted(item.peer for item in at_server.items) == ['sceaux', 'ucla']
        # A site's bridge carries only its own matrix: ucla never sees sceaux's through uc.
        assert [item.states.site for item in at_ucla.items] == ['uc']
        assert [item.states.site for item in at_sceaux.items] == ['uc']


def _expect_log(caplog, text: str, timeout_s: float = 5.0) -> None:
    wait_for(lambda: any(text in record.getMessage() for record in caplog.records),
             timeout_s, f'log line containing {text!r}')


@pytest.mark.parametrize('client_site, client_files, expected', [
    ('uc_stranger', 'stranger', 'TLS authentication failed'),
    ('ucla', 'sceaux', "certificate is for ['sceaux'], but the hello claims 'ucla'"),
])
def test_unauthenticated_peers_are_rejected_and_others_served(certs, caplog, client_site,
                                                              client_files, expected):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    site = 'ucla' if client_site == 'ucla' else 'sceaux'
    with engine('uc', ['ucla', 'sceaux'], certs['uc'], listen=True) as (server, at_server), \
            engine('sceaux' if site == 'ucla' else 'ucla',
                   [f'uc@127.0.0.1:{server.bound_port}'],
                   certs['sceaux' if site == 'ucla' else 'ucla']) as (good, _):
        wait_for(lambda: connected(good, 'uc'), 5, 'the good peer linked')
        bad_site = 'ucla' if client_site == 'ucla' else 'sceaux'
        with engine(bad_site, [f'uc@127.0.0.1:{server.bound_port}'],
                    certs[client_files]) as (bad, _):
            _expect_log(caplog, expected)
            assert not connected(bad, 'uc')
        good.submit(make_states(good.config.site), time.time_ns())
        wait_for(lambda: at_server.items, 5, 'the good peer still served')
        assert connected(good, 'uc')


def test_client_refuses_a_server_whose_certificate_names_another_site(certs, caplog):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with engine('sceaux', ['ucla'], certs['sceaux'], listen=True) as (server, _):
        # The client dials "uc" but reaches sceaux's bridge.
        with engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla']) as (
                client, _):
            _expect_log(caplog, "Hostname mismatch, certificate is not valid for 'uc'")
            assert not connected(client, 'uc')


def test_site_not_allowed_is_rejected(certs, caplog):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, _), \
            engine('sceaux', [f'uc@127.0.0.1:{server.bound_port}'], certs['sceaux']) as (
                stranger, _):
        _expect_log(caplog, "site 'sceaux' is not an allowed peer (allowed: ['ucla'])")
        assert not connected(stranger, 'uc')


def _raw(port: int) -> socket.socket:
    sock = socket.create_connection(('127.0.0.1', port), timeout=5)
    sock.settimeout(5)
    return sock


def _read_until_closed(sock: socket.socket) -> bytes:
    data = b''
    with contextlib.suppress(OSError):
        while chunk := sock.recv(4096):
            data += chunk
    return data


@pytest.mark.parametrize('garbage, expected', [
    (struct.pack('!I', 1 << 30), f'exceeds the limit of {protocol.HANDSHAKE_FRAME_BYTES}'),
    (b'GET / HTTP/1.1\r\nHost: x\r\n\r\n', 'protocol version 47 is not supported'),
    (protocol.PREFIX.pack(2) + bytes([1, 1]), 'protocol version 1 is not supported'),
    (protocol.encode_state(0, 0, 0, cdr.serialize(make_states('ucla'))),
     'STATE frame before the handshake (expected HELLO): not decoded'),
    (protocol.encode_ready(), 'READY frame before the handshake'),
    (hello('ucla') + protocol.PREFIX.pack(3) + bytes([protocol.PROTOCOL_VERSION, 42, 0]),
     'unknown frame kind 42'),
    (hello('ucla') + protocol.encode_state(0, 0, 0, cdr.serialize(make_states('ucla'))),
     'STATE before this side said READY'),
])
def test_malformed_frames_disconnect_with_a_clear_reason(certs, caplog, garbage, expected):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with engine('uc', ['ucla', 'sceaux'], None, listen=True) as (server, at_server), \
            engine('sceaux', [f'uc@127.0.0.1:{server.bound_port}'], None) as (good, _):
        wait_for(lambda: connected(good, 'uc'), 5, 'the good peer linked')
        with _raw(server.bound_port) as sock:
            sock.sendall(garbage)
            reply = _read_until_closed(sock)
        _expect_log(caplog, expected)
        assert expected.encode()[:20] in reply  # The bye frame tells the peer why.
        good.submit(make_states('sceaux'), time.time_ns())
        wait_for(lambda: at_server.items, 5, 'the good peer still served')


@pytest.mark.parametrize('use_tls, first_bytes, expected', [
    (False, b'', 'sent nothing within 0.25 s of connecting'),
    (True, b'', 'sent nothing within 0.25 s of connecting'),
    (False, protocol.PREFIX.pack(40), 'sent no hello within 0.5 s'),
    (True, bytes([22, 3, 1]), 'TLS authentication failed: handshake not finished within 0.5 s'),
])
def test_silent_or_stalled_peer_is_dropped(certs, caplog, use_tls, first_bytes, expected):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with engine('uc', ['ucla'], certs['uc'] if use_tls else None, listen=True) as (server, _):
        with _raw(server.bound_port) as sock:
            sock.sendall(first_bytes)
            _read_until_closed(sock)  # A hang shows as the 5 s socket timeout.
        _expect_log(caplog, expected)
        assert server.failures.counts == {f'connection refused: {expected}': 1}


def test_reconnects_after_the_server_restarts(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, at_server):
        port = server.bound_port
        with engine('ucla', [f'uc@127.0.0.1:{port}'], certs['ucla']) as (client, _):
            wait_for(lambda: connected(client, 'uc'), 5, 'first link')
            client.submit(make_states('ucla', 0), time.time_ns())
            wait_for(lambda: at_server.items, 5, 'the first matrix')
            server.stop()
            wait_for(lambda: not connected(client, 'uc'), 5, 'link seen down')
            for seq in range(1, 4):  # Queued while down, delivered after.
                client.submit(make_states('ucla', seq), time.time_ns())
            with engine('uc', ['ucla'], certs['uc'], listen=True, port=port) as (_, collector):
                wait_for(lambda: len(collector.items) >= 3, 5, 'matrices after reconnect')
                assert snap(client, 'uc').connects == 2
                assert [item.link_seq for item in collector.items] == [1, 2, 3]
                assert [item.states.seq for item in collector.items] == [1, 2, 3]


def test_overflow_drops_oldest_and_shows_as_loss(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, at_server):
        port = server.bound_port
        with engine('ucla', [f'uc@127.0.0.1:{port}'], certs['ucla'],
                    send_queue_size=5) as (client, _):
            wait_for(lambda: connected(client, 'uc'), 5, 'link')
            server.stop()
            wait_for(lambda: not connected(client, 'uc'), 5, 'link down')
            for seq in range(12):
                client.submit(make_states('ucla', seq), time.time_ns())
            assert snap(client, 'uc').dropped_overflow == 7
            with engine('uc', ['ucla'], certs['uc'], listen=True, port=port) as (_, collector):
                wait_for(lambda: len(collector.items) == 5, 5, 'the newest five')
                assert [item.states.seq for item in collector.items] == [7, 8, 9, 10, 11]
                client.submit(make_states('ucla', 12), time.time_ns())
                wait_for(lambda: len(collector.items) == 6, 5, 'one more')


@pytest.mark.parametrize('peers, listen, expected', [
    (['uc'], False, 'have no address to dial'),
    (['ucla'], True, 'lists itself'),
    (['uc', 'uc@h:1'], True, 'repeat'),
    (['UC@h:1'], False, 'neither'),
    (['uc@h:70000'], False, 'outside 1..65535'),
])
def test_bad_configuration_is_named(peers, listen, expected):
    with pytest.raises(LinkError, match=expected):
        LinkConfig(site='ucla', peers=tuple(PeerSpec.parse(p) for p in peers), tls=None,
                   listen_port=0 if listen else None).check()


def test_port_in_use_is_reported(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True) as (server, _):
        config = LinkConfig(site='uc', peers=(PeerSpec('ucla'),), tls=certs['uc'],
                            listen_host='127.0.0.1', listen_port=server.bound_port)
        other = LinkEngine(config, on_receive=lambda: None)
        with pytest.raises(LinkError, match='cannot listen on 127.0.0.1'):
            other.start()
        other.stop()


def test_ipv6_peer_spec():
    assert PeerSpec.parse('uc@[::1]:9540') == PeerSpec('uc', '::1', 9540)


def test_full_mesh_of_three_delivers_each_matrix_once(certs):
    # uc accepts ucla and sceaux; ucla accepts sceaux and dials uc; sceaux only dials.
    with engine('uc', ['ucla', 'sceaux'], certs['uc'], listen=True) as (uc, at_uc), \
            engine('ucla', ['sceaux', f'uc@127.0.0.1:{uc.bound_port}'], certs['ucla'],
                   listen=True) as (ucla, at_ucla), \
            engine('sceaux', [f'uc@127.0.0.1:{uc.bound_port}',
                              f'ucla@127.0.0.1:{ucla.bound_port}'], certs['sceaux']) as (
                sceaux, at_sceaux):
        links = ((uc, 'ucla'), (uc, 'sceaux'), (ucla, 'uc'), (ucla, 'sceaux'),
                 (sceaux, 'uc'), (sceaux, 'ucla'))
        wait_for(lambda: all(connected(link, peer) for link, peer in links), 5,
                 'all three links up')
        for link in (uc, ucla, sceaux):
            link.submit(make_states(link.config.site), time.time_ns())
        collectors = {'uc': at_uc, 'ucla': at_ucla, 'sceaux': at_sceaux}
        wait_for(lambda: all(len(c.items) >= 2 for c in collectors.values()), 5,
                 'two matrices at every site')
        for site, collector in collectors.items():
            assert sorted(item.states.site for item in collector.items) == sorted(
                {'uc', 'ucla', 'sceaux'} - {site})


def test_matrix_over_the_peers_frame_limit_is_not_sent_and_named(certs, caplog):
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with engine('uc', ['ucla'], certs['uc'], listen=True, max_frame_bytes=1024) as (
            server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla']) as (
                client, _):
        wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 5, 'link up')
        client.submit(make_states('ucla', 0, count=10), time.time_ns())
        client.submit(make_states('ucla', 1, count=30), time.time_ns())  # ~1.4 kB frame.
        client.submit(make_states('ucla', 2, count=10), time.time_ns())
        wait_for(lambda: len(at_server.items) == 2, 5, 'the two small matrices')
        _expect_log(caplog, 'matrix seq 1 (30 robots) is a ')
        _expect_log(caplog, "over the peer's max_frame_bytes 1024: not sent")
        assert [item.states.seq for item in at_server.items] == [0, 2]
        assert snap(client, 'uc').oversize == 1 and snap(client, 'uc').sent == 2
        # The receiver sees the refused matrix as what it is to it: a gap.
        assert snap(server, 'ucla').lost == 1
        assert connected(client, 'uc')  # The link itself is fine.


def test_submit_never_blocks_on_a_peer_that_stops_reading():
    # A fake uc that completes the hellos, says READY, keeps the link alive with echoes,
    # and never reads again: the client's socket buffers fill up.
    listener = socket.create_server(('127.0.0.1', 0))
    stop = threading.Event()

    def fake_peer() -> None:
        conn, _ = listener.accept()
        with conn:
            conn.recv(4096)  # The client's hello.
            conn.sendall(hello('uc') + protocol.encode_ready())
            echo = 0
            while not stop.wait(0.05):
                echo += 1
                conn.sendall(protocol.encode_echo_request(
                    protocol.EchoRequest(echo, time.time_ns())))

    peer_thread = threading.Thread(target=fake_peer, daemon=True)
    peer_thread.start()
    try:
        with engine('ucla', [f'uc@127.0.0.1:{listener.getsockname()[1]}'], None,
                    send_queue_size=10) as (client, _):
            wait_for(lambda: connected(client, 'uc'), 5, 'link to the fake peer')
            big = make_states('ucla', 0, count=500)  # ~22 kB a frame.
            submitter = threading.Thread(
                target=lambda: [client.submit(big, time.time_ns()) for _ in range(1000)])
            submitter.start()
            submitter.join(20)
            assert not submitter.is_alive(), 'submit blocked on a full socket'
            stats = snap(client, 'uc')
            # ~22 MB offered: the kernel took some, the rest was dropped oldest-first.
            assert stats.sent < 1000 and stats.dropped_overflow > 0
            assert stats.connected
    finally:
        stop.set()
        peer_thread.join(5)
        listener.close()


def test_a_peer_that_stays_away_is_logged_once_and_once_more_when_linked(certs, caplog):
    # Refused every 0.1 s (backoff_max_s): one line when it starts, one with the count when
    # the link is up, whatever the ephemeral ports and however many attempts in between.
    caplog.set_level(logging.INFO, logger='swarm_bridge.link')
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    with engine('ucla', [f'uc@127.0.0.1:{port}'], certs['ucla']) as (client, _):
        refused = 'cannot connect (ConnectionRefusedError)'
        wait_for(lambda: client._dial_failures.active_counts().get(
            ('link uc', refused), 0) >= 5, 5, 'five refused attempts')
        with engine('uc', ['ucla'], certs['uc'], listen=True, port=port):
            wait_for(lambda: connected(client, 'uc'), 5, 'the link up')
            _expect_log(caplog, f'link uc: {refused} ended after')
            messages = [record.getMessage() for record in caplog.records]
    assert sum(f'127.0.0.1:{port}' in m and 'retrying' in m for m in messages) == 1, messages
