"""The link engine over a forwarded path: a delayed path, a stalled one, a cut and restore."""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import socket
import time

from forwarder import Forwarder
from link_helpers import Collector, connected, engine, snap
import pytest
from states import make_states
from swarm_bridge.link import LinkEngine
from swarm_testing.waiting import wait_for


@contextlib.contextmanager
def forwarded_link(certs, delay_s: float = 0.0, **overrides) -> Iterator[tuple]:
    """Server uc; a forwarder in front of it; client ucla dialling uc through it."""
    with engine('uc', ['ucla'], certs['uc'], listen=True, **overrides) as (server, at_server):
        path = Forwarder(server.bound_port, delay_s)
        try:
            with engine('ucla', [f'uc@127.0.0.1:{path.port}'], certs['ucla'],
                        **overrides) as (client, at_client):
                wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10,
                         'link up through the forwarder')
                yield server, at_server, client, at_client, path
        finally:
            path.close()


def _flows(client: LinkEngine, at_server: Collector, seq: int) -> None:
    client.submit(make_states('ucla', seq), time.time_ns())
    wait_for(lambda: any(item.states.seq == seq for item in at_server.items), 10,
             f'matrix {seq} at the server')


def _link_back(client: LinkEngine, server: LinkEngine, at_server: Collector, event: str) -> None:
    """Wait for both ends linked again and matrix 1 across."""
    wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 10,
             f'link back after {event}')
    _flows(client, at_server, 1)


def test_a_delayed_path_shows_in_rtt_and_delay(certs):
    with forwarded_link(certs, delay_s=0.02) as (server, at_server, client, at_client, path):
        for seq in range(20):
            client.submit(make_states('ucla', seq), time.time_ns())
            server.submit(make_states('uc', seq), time.time_ns())
        wait_for(lambda: len(at_server.items) == 20 and len(at_client.items) == 20, 10,
                 '20 matrices each way')
        assert [item.link_seq for item in at_server.items] == list(range(20))
        assert [item.states.seq for item in at_client.items] == list(range(20))
        # 20 ms each way: every echo RTT is at least 40 ms, every one-way delay at least 20 ms
        # less the clock estimate's error, at most half of what its echo's RTT exceeds 40 ms
        # by (queueing on a loaded machine), plus 1 ms of timestamp slack.
        assert snap(client, 'uc').rtt_s >= 0.04 and snap(server, 'ucla').rtt_s >= 0.04
        for item in at_server.items + at_client.items:
            assert item.delay_s > 0.02 - (item.rtt_s - 0.04) / 2 - 0.001
        stats = snap(server, 'ucla')
        assert (stats.received, stats.lost, stats.connects) == (20, 0, 1)
        assert path.accepted == 1


def test_a_stall_kills_the_link_and_it_comes_back_after_resume(certs):
    slow = {'dead_timeout_s': 1.0, 'handshake_timeout_s': 1.0}
    with forwarded_link(certs, **slow) as (server, at_server, client, _, path):
        _flows(client, at_server, 0)
        path.stall()
        stalled_at = time.monotonic()
        accepted = path.accepted
        wait_for(lambda: not connected(client, 'uc'), 5, 'client declaring the link dead')
        wait_for(lambda: not connected(server, 'ucla'), 5, 'server declaring the link dead')
        # A 3 s stall, during which the client redials into the silent path.
        wait_for(lambda: path.accepted >= accepted + 2
                 and time.monotonic() - stalled_at >= 3.0, 10, 'redials during a 3 s stall')
        assert not connected(client, 'uc') and snap(client, 'uc').connects == 1
        path.resume()
        _link_back(client, server, at_server, 'resume')
        assert snap(client, 'uc').connects >= 2


def test_a_cut_drops_the_link_at_once_and_restore_brings_it_back(certs):
    with forwarded_link(certs) as (server, at_server, client, _, path):
        _flows(client, at_server, 0)
        assert path.cut() == 1
        wait_for(lambda: not connected(client, 'uc') and not connected(server, 'ucla'), 5,
                 'both ends seeing the cut')
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(('127.0.0.1', path.port), timeout=5)
        assert path.accepted == 1  # The client's redials were refused.
        path.restore()
        _link_back(client, server, at_server, 'restore')
        assert snap(client, 'uc').connects == 2


def test_matrices_dropped_from_a_full_queue_are_lost_at_the_same_receiver(certs):
    # Issue 17 item 3: 12 matrices queued for a cut path with room for 5: the 7 pushed out
    # never reach the link, and the receiver (the same bridge, the same session) counts them.
    with forwarded_link(certs, send_queue_size=5) as (server, at_server, client, _, path):
        _flows(client, at_server, 0)
        path.cut()
        wait_for(lambda: not connected(client, 'uc'), 5, 'the cut seen by the client')
        for seq in range(1, 13):
            client.submit(make_states('ucla', seq), time.time_ns())
        path.restore()
        wait_for(lambda: len(at_server.items) == 6, 10, 'the five kept after the restore')
        assert [item.states.seq for item in at_server.items] == [0, 8, 9, 10, 11, 12]
        stats = snap(server, 'ucla')
        assert (stats.received, stats.lost) == (6, 7)
        assert snap(client, 'uc').dropped_overflow == 7
