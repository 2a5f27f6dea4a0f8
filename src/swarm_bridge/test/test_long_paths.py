"""A link over a long path: 500 ms one way through the relay, then slower still (needs root)."""

from __future__ import annotations

import time

from link_helpers import connected, snap
from netns_links import linked_engines, relayed_path
import pytest
from states import make_states
from swarm_testing.impair import Impairment
from swarm_testing.waiting import wait_for

pytestmark = [pytest.mark.network, pytest.mark.root('ip netns, /dev/net/tun')]


def test_a_link_comes_up_over_a_one_second_round_trip_and_holds_as_it_grows(certs):
    # Every timeout at its default: the former fixed ones (connect 0.5 s, handshake 2 s) never
    # linked over this path. Connect, TLS and the hellos take three round trips: 3 s.
    with relayed_path(Impairment(delay_s=0.5)) as relay, linked_engines(relay, certs) as (
            server, at_server, client, _, started):
        wait_for(lambda: connected(client, 'uc') and connected(server, 'ucla'), 5.0,
                 'the link up over 500 ms one way')
        print(f'linked {time.monotonic() - started:.2f} s after the first dial')
        sent = 0

        def send() -> None:
            nonlocal sent
            client.submit(make_states('ucla', sent), time.time_ns())
            sent += 1

        # One way from 0.5 s to 0.8 s, 50 ms every 0.4 s, matrices at 25 Hz meanwhile.
        for delay_s in (0.55, 0.6, 0.65, 0.7, 0.75, 0.8):
            relay.configure(delay_s=delay_s)
            for _ in range(10):
                send()
                tick = time.monotonic() + 0.04
                wait_for(lambda: time.monotonic() >= tick, 1.0, 'the next send tick')
        wait_for(lambda: len(at_server.items) == sent, 5.0, f'all {sent} matrices across')
        assert [item.link_seq for item in at_server.items] == list(range(sent))
        for link, peer in ((client, 'uc'), (server, 'ucla')):
            stats = snap(link, peer)
            print(f'{peer}: connects {stats.connects}, smoothed rtt {stats.smoothed_rtt_s:.3f} s, '
                  f'dead-link timeout {stats.dead_timeout_s:.2f} s')
            assert stats.connected and stats.connects == 1, 'the link dropped as the RTT grew'
            # The round trip is 1.6 s now; the dead-link timeout has followed it up.
            assert stats.smoothed_rtt_s > 1.3
            assert stats.dead_timeout_s >= 3 * stats.smoothed_rtt_s
