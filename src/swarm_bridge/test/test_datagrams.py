"""Matrices as sealed UDP datagrams beside the TLS link, on loopback (``datagrams: true``)."""

from __future__ import annotations

import socket
import time

from forwarder import Forwarder
from link_helpers import connected, engine, snap
import pytest
from states import make_states
from swarm_bridge import protocol
from swarm_bridge.errors import ProtocolError
from swarm_bridge.link.datagrams import DatagramPath, DatagramPort, Sending
from swarm_bridge.link.sealing import (DatagramKey, MALFORMED, REPLAYED, Sealer, UNKNOWN_ADDRESS,
                                       UNKNOWN_CONNECTION)
from swarm_msgs_py.fault_log import FaultLog
from swarm_testing.waiting import wait_for


def _capture(port: DatagramPort) -> list[tuple[bytes, tuple[str, int]]]:
    """Keep a copy of every datagram ``port`` sends (what an eavesdropper on the path sees)."""
    sent: list[tuple[bytes, tuple[str, int]]] = []
    send = port.send

    def copying(datagram: bytes, address: tuple[str, int]) -> bool:
        sent.append((datagram, address))
        return send(datagram, address)

    port.send = copying
    return sent


def _linked(client, server) -> None:
    wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10, 'link up')
    # The acceptor sends datagrams once a probe told it where to (within a heartbeat or two).
    wait_for(lambda: server.peer('ucla').connection.datagrams.address is not None, 5,
             "the dialler's address learned")


def test_matrices_travel_as_datagrams_and_forgeries_are_refused(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True, datagrams=True) as (
            server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla'],
                   datagrams=True) as (client, at_client):
        assert server.datagram_port.port == server.bound_port  # UDP on the TCP port's number.
        _linked(client, server)
        sent = _capture(client.datagram_port)
        sent_by_server = _capture(server.datagram_port)
        for seq in range(20):
            client.submit(make_states('ucla', seq), time.time_ns())
            server.submit(make_states('uc', seq), time.time_ns())
        # A 60-robot matrix does not fit 1200 bytes: it takes the TLS stream (once the
        # datagrams are in, or it could overtake them and they would be stale).
        wait_for(lambda: len(at_server.items) == 20, 5, 'the datagrams across')
        client.submit(make_states('ucla', 20, count=60), time.time_ns())
        wait_for(lambda: len(at_server.items) == 21 and len(at_client.items) == 20, 5,
                 'every matrix across')
        assert [item.link_seq for item in at_server.items] == list(range(21))
        assert at_server.items[20].layout.count == 60
        assert server.datagram_port.taken >= 20 and client.datagram_port.taken >= 20
        assert all(-0.005 < item.delay_s for item in at_server.items)  # offset-corrected
        stats = snap(server, 'ucla')
        assert (stats.received, stats.lost, stats.reordered) == (21, 0, 0)
        learned = server.peer('ucla').connection.datagrams.address

        # Replayed from another socket: refused, not delivered, the address not moved.
        states = [datagram for datagram, _ in sent if datagram[1] == 1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            for datagram in states[:5]:
                attacker.sendto(datagram, ('127.0.0.1', server.bound_port))
            attacker.sendto(b'not a datagram at all', ('127.0.0.1', server.bound_port))
            # To the dialler, a datagram of the server's, but not from the server's address.
            attacker.sendto(sent_by_server[0][0], ('127.0.0.1', client.datagram_port.port))
            wait_for(lambda: server.failures.counts.get(REPLAYED, 0) == 5
                     and server.failures.counts.get(MALFORMED, 0) == 1
                     and client.failures.counts.get(UNKNOWN_ADDRESS, 0) == 1, 5,
                     'the forgeries counted')
        assert server.peer('ucla').connection.datagrams.address == learned
        client.submit(make_states('ucla', 21), time.time_ns())
        wait_for(lambda: len(at_server.items) == 22, 5, 'the next matrix across')
        assert [item.link_seq for item in at_server.items] == list(range(22))


def test_datagrams_come_back_after_the_tls_connection_is_cut(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True, datagrams=True) as (
            server, at_server):
        path = Forwarder(server.bound_port)  # TCP only: the datagrams go straight to uc.
        try:
            with engine('ucla', [f'uc@127.0.0.1:{path.port}'], certs['ucla'],
                        datagrams=True) as (client, _):
                _linked(client, server)
                sent = _capture(client.datagram_port)
                client.submit(make_states('ucla', 0), time.time_ns())
                wait_for(lambda: len(at_server.items) == 1, 5, 'matrix 0 across')
                old = [datagram for datagram, _ in sent if datagram[1] == 1]
                assert path.cut() == 1
                wait_for(lambda: not connected(client, 'uc') and not connected(server, 'ucla'),
                         5, 'both ends seeing the cut')
                path.restore()
                _linked(client, server)
                taken = server.datagram_port.taken
                for seq in range(1, 11):
                    client.submit(make_states('ucla', seq), time.time_ns())
                wait_for(lambda: len(at_server.items) == 11, 5, 'matrices after the cut')
                assert [item.link_seq for item in at_server.items] == list(range(11))
                assert server.datagram_port.taken >= taken + 10  # As datagrams, new keys.
                # The old connection's key is gone with it.
                client.datagram_port.sock.sendto(old[0], ('127.0.0.1', server.bound_port))
                wait_for(lambda: server.failures.counts.get(UNKNOWN_CONNECTION, 0) >= 1, 5,
                         "the old connection's datagram refused")
                assert snap(client, 'uc').connects == 2
        finally:
            path.close()


def test_a_peer_without_datagrams_gets_the_tls_stream(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True, datagrams=True) as (
            server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla']) as (
                client, at_client):
        wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10, 'link up')
        assert server.peer('ucla').connection.datagrams is None
        client.submit(make_states('ucla', 0), time.time_ns())
        server.submit(make_states('uc', 0), time.time_ns())
        wait_for(lambda: at_server.items and at_client.items, 5, 'one matrix each way')
        assert server.datagram_port.taken == 0


def test_a_matrix_overtaken_on_the_path_is_never_delivered(certs):
    with engine('uc', ['ucla'], certs['uc'], listen=True, datagrams=True) as (
            server, at_server), \
            engine('ucla', [f'uc@127.0.0.1:{server.bound_port}'], certs['ucla'],
                   datagrams=True) as (client, _):
        _linked(client, server)
        port = client.datagram_port
        send, held = port.send, []

        def holding_back_matrix_1(datagram: bytes, address: tuple[str, int]) -> bool:
            if datagram[1] == 1 and int.from_bytes(datagram[10:18], 'big') == 1:
                held.append((datagram, address))  # It arrives after matrix 2 (below).
                return True
            return send(datagram, address)

        port.send = holding_back_matrix_1
        for seq in range(3):
            client.submit(make_states('ucla', seq), time.time_ns())
        wait_for(lambda: len(at_server.items) == 2, 5, 'matrices 0 and 2')
        send(*held[0])  # Authentic and never seen: only the latest-value rule refuses it.
        wait_for(lambda: snap(server, 'ucla').reordered == 1, 5, 'matrix 1 counted, late')
        assert [item.link_seq for item in at_server.items] == [0, 2]
        assert server.peer('ucla').latest.stale == 1
        assert snap(server, 'ucla').lost == 0


@pytest.fixture
def lone_port():
    """Yield a datagram port on loopback without its reader thread (paths driven by hand)."""
    port = DatagramPort('127.0.0.1', 0, 1200, FaultLog(), time.time_ns)
    yield port
    port.close()
    port.release()


def _accepted_path(port: DatagramPort, peer_key: DatagramKey) -> DatagramPath:
    """Return an acceptor's path on ``port`` holding the dialler's ``peer_key``."""
    path = DatagramPath(port, None, 'ucla')
    path.take_key(protocol.DatagramKeyFrame(peer_key.connection_id, 40000, 1200, peer_key.key),
                  lambda *_: None)
    return path


def test_only_the_newest_datagram_moves_the_acceptors_address(lone_port):
    key = DatagramKey.fresh()
    path, dialler = _accepted_path(lone_port, key), Sealer(key)
    old, new = ('192.0.2.1', 5000), ('192.0.2.1', 6000)  # The dialler's NAT rebinds.
    sealed = {seq: dialler.seal_state(seq, 0, 0, b'cdr') for seq in range(3)}
    path.unseal(sealed[0], old)
    assert path.address == old
    path.unseal(sealed[2], new)
    assert path.address == new
    # Matrix 1 left before the rebinding and arrives late: authentic, but moves nothing back.
    assert path.unseal(sealed[1], old).newest is False
    assert path.address == new
    # Probes count on their own: a probe delayed behind a newer one moves nothing either.
    probes = [dialler.seal_probe() for _ in range(2)]
    path.unseal(probes[1], new)
    path.unseal(probes[0], old)
    assert path.address == new


def test_a_key_announcing_a_live_connections_id_is_refused(lone_port):
    key = DatagramKey.fresh()
    first = _accepted_path(lone_port, key)
    with pytest.raises(ProtocolError, match="another connection's"):
        _accepted_path(lone_port, DatagramKey(key.connection_id, DatagramKey.fresh().key))
    # The first connection keeps its route: its datagrams are still taken, not refused.
    assert first.unseal(Sealer(key).seal_state(0, 0, 0, b'cdr'), ('192.0.2.1', 5000)).newest
    with pytest.raises(ProtocolError):
        lone_port.register(key.connection_id, lambda *_: None)


def test_a_datagram_the_socket_does_not_take_is_dropped_not_sent(lone_port):
    key = DatagramKey.fresh()
    path = DatagramPath(lone_port, '127.0.0.1', 'uc')
    path.take_key(protocol.DatagramKeyFrame(key.connection_id, 9, 1200, key.key),
                  lambda *_: None)
    assert path.send_state(0, 0, 0, b'cdr') is Sending.SENT  # Nobody listens: still sent.
    assert path.send_state(1, 0, 0, b'x' * 1200) is Sending.ON_STREAM  # Too large.
    lone_port.sock.close()
    assert path.send_state(2, 0, 0, b'cdr') is Sending.DROPPED
    assert lone_port.send_failures == 1
