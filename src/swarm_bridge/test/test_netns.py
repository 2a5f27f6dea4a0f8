"""Sites on separate "hosts": namespaces, 30 ms impaired path, a cut, 1 % loss (needs root)."""

from __future__ import annotations

import signal
import statistics
import time

from netns_sites import NetnsSites
import pytest
from swarm_testing.domains import DomainLease
from swarm_testing.impair import Impairment
from swarm_testing.waiting import wait_for

pytestmark = [pytest.mark.network, pytest.mark.root('ip netns, /dev/net/tun')]
# A sanity bound on the median delay over the 30 ms path: it catches a broken accounting or
# a hung link, not a slow machine (latency is the benchmark's job).
MEDIAN_BOUND_S = 0.25


@pytest.fixture(scope='module')
def sites(tmp_path_factory):
    domains = DomainLease(2)  # Module-scoped: the ros_domains fixture is per test.
    running = NetnsSites(tmp_path_factory.mktemp('netns'), domains.ids,
                         Impairment(delay_s=0.030, jitter_s=0.002))
    try:
        running.start()
        wait_for(lambda: (running.check_alive() or True) and len(
            running.records('uc', 'ucla')) > 20 and len(running.records('ucla', 'uc')) > 20,
            60, 'states flowing both ways')
        yield running
    finally:
        running.stop()
        domains.close()


def _since(records, start_ns):
    return [record for record in records if record.recv_ns >= start_ns]


def test_delay_is_the_paths_and_nothing_is_lost(sites):
    start_ns = time.time_ns()
    wait_for(lambda: len(_since(sites.records('uc', 'ucla'), start_ns)) >= 100, 20,
             '100 fresh matrices')
    for site, peer in (('uc', 'ucla'), ('ucla', 'uc')):
        records = sites.records(site, peer)
        delays = [record.delay_s for record in records[-100:]]
        median = statistics.median(delays)
        print(f'{peer}->{site}: median delay {median * 1000:.1f} ms over 30 ms emulated')
        assert 0.028 < median < MEDIAN_BOUND_S
        assert all(abs(record.clock_offset_s) < 0.005 for record in records[-100:])
        assert all(record.rtt_s > 0.055 for record in records[-100:])
        # Over the link's steady state (the loss accounting is end to end, so matrices the
        # sender's DDS hop dropped while its site was still starting count as lost too).
        seqs = [record.seq for record in _since(records, start_ns)]
        assert len(seqs) >= 50
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), 'a state was lost'


def test_link_recovers_on_a_new_connection_after_a_cut_path(sites):
    relay = sites.relay
    before = sites.records('uc', 'ucla')[-1]
    relay.cut(True)
    cut_until = time.monotonic() + 3.0
    try:
        wait_for(lambda: 'link ucla down: no frame for' in sites.log_text('uc_bridge_node')
                 and 'link uc down: no frame for' in sites.log_text('ucla_bridge_node'), 5,
                 'both bridges to declare the link dead')
        wait_for(lambda: time.monotonic() >= cut_until, 5, 'the end of the 3 s cut')
    finally:
        relay.cut(False)
    restored_ns = time.time_ns()
    for site, peer in (('uc', 'ucla'), ('ucla', 'uc')):
        wait_for(lambda: _since(sites.records(site, peer), restored_ns), 10,
                 f'{peer}->{site} states after the cut')
        first = _since(sites.records(site, peer), restored_ns)[0]
        resumed_s = (first.recv_ns - restored_ns) * 1e-9
        # The recovery time (target 1 s) is bench_bridge_long_paths.py --cut-s's figure; here
        # the 10 s wait above is only the deadline.
        print(f'{peer}->{site}: states again {resumed_s:.2f} s after the path returned '
              f'(target 1 s), connection {first.connected_epoch}')
        assert first.connected_epoch == 2
    after = _since(sites.records('uc', 'ucla'), restored_ns)
    # Matrices queued during the cut arrive late; those pushed out of the queue are lost.
    assert after[0].seq > before.seq


def test_one_percent_loss_shows_in_the_tail_not_as_lost_states(sites):
    sites.relay.configure(loss=0.01)
    try:
        start_ns = time.time_ns()
        wait_for(lambda: len(_since(sites.records('uc', 'ucla'), start_ns)) >= 250, 30,
                 '250 matrices under 1 % loss')
    finally:
        sites.relay.configure(loss=0.0)
    records = _since(sites.records('uc', 'ucla'), start_ns)
    delays = sorted(record.delay_s for record in records)
    p50, p99 = delays[len(delays) // 2], delays[int(len(delays) * 0.99)]
    print(f'1 % loss, 30 ms: p50 {p50 * 1000:.1f} ms, p99 {p99 * 1000:.1f} ms, '
          f'relay {sites.relay.stats()}')
    seqs = [record.seq for record in records]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), 'TCP lost a state'
    assert 0.028 < p50 < MEDIAN_BOUND_S


def test_matrices_missed_while_the_client_bridge_is_paused_are_lost_at_the_receiver(sites):
    # Issue 17 item 3: ucla's bridge stopped 2 s (SIGSTOP) while its site publishes on. Every
    # matrix published between two rows of uc's CSV (counted from their stamps, 50 Hz) is
    # either one of them or a gap in link_seq: counted lost at the receiver, not only logged
    # by the sender.
    bridge = dict(sites.processes)['ucla_bridge_node']
    before = sites.records('uc', 'ucla')[-1]
    bridge.send_signal(signal.SIGSTOP)
    paused_until = time.monotonic() + 2.0
    try:
        wait_for(lambda: time.monotonic() >= paused_until, 5, 'the end of the 2 s pause')
    finally:
        bridge.send_signal(signal.SIGCONT)
    resumed_ns = time.time_ns()
    wait_for(lambda: len(_since(sites.records('uc', 'ucla'), resumed_ns)) >= 50, 20,
             '50 matrices after the pause')
    rows = [row for row in sites.records('uc', 'ucla') if row.seq >= before.seq]
    lost = published = 0
    for earlier, later in zip(rows, rows[1:]):
        lost += later.seq - earlier.seq - 1
        published += round((later.stamp_ns - earlier.stamp_ns) * 50e-9) - 1
    print(f'2 s SIGSTOP of the client bridge: {lost} matrices lost at the receiver, '
          f'{published} published and not received (by their stamps)')
    assert lost >= 50  # About 2 s of them never reached the paused bridge.
    # The stamps overcount when the loaded source's timer skips ticks (0.85 of them were
    # lost at load 17, every one a matrix its site published); nothing can be lost that was
    # not published.
    assert 0.75 * published - 2 <= lost <= published + 2
