"""The lobby's admission policy and its failure log, as plain objects."""

from __future__ import annotations

import logging

import pytest
from swarm_bridge.link.lobby import Admission, new_failure_log, report_failure


def _never_spoke(key: int) -> bool:
    return True


def test_a_newcomer_from_an_address_at_its_quota_pushes_out_its_oldest_idle():
    admission = Admission(capacity=10, per_source=3)
    for key in range(3):
        assert admission.admit(key, 'flood', float(key), _never_spoke, 2.0) is None
    admission.activate(0)  # Mid-handshake: kept while an idle one can go.
    assert admission.admit(3, 'flood', 3.0, _never_spoke, 2.0) == (1, 1.0, False)
    assert admission.admit(4, 'peer', 4.0, _never_spoke, 2.0) is None  # Another address: room.
    assert list(admission.entries) == [0, 2, 3, 4]


def test_one_that_spoke_since_is_not_taken_for_idle():
    admission = Admission(capacity=10, per_source=2)
    admission.admit(0, 'a', 0.0, _never_spoke, 2.0)
    admission.admit(1, 'a', 1.0, _never_spoke, 2.0)
    asked = []

    def idle(key: int) -> bool:  # Key 0's bytes have arrived, not yet read.
        asked.append(key)
        if key == 0:
            admission.activate(0)
            return False
        return True

    assert admission.admit(2, 'a', 2.0, idle, 2.0) == (1, 1.0, False)
    assert asked == [0, 1]


def test_when_all_have_spoken_the_oldest_goes():
    admission = Admission(capacity=10, per_source=2)
    for key in range(2):
        admission.admit(key, 'a', float(key), _never_spoke, 2.0)
        admission.activate(key)
    assert admission.admit(2, 'a', 2.0, _never_spoke, 2.0) == (0, 0.0, True)


def test_a_full_lobby_takes_the_place_from_the_address_holding_most():
    # A listed peer from its own address always gets in, whoever fills the lobby.
    admission = Admission(capacity=4, per_source=3)
    admission.admit(0, 'b', 0.0, _never_spoke, 2.0)
    for key in range(1, 4):
        admission.admit(key, 'flood', float(key), _never_spoke, 2.0)
    assert admission.admit(4, 'peer', 4.0, _never_spoke, 2.0) == (1, 1.0, False)
    assert admission.sources == {'b': 1, 'flood': 2, 'peer': 1}
    admission.remove(4)
    admission.remove(0)
    assert admission.sources == {'flood': 2}


def test_expiry_and_the_next_deadline():
    admission = Admission(capacity=10, per_source=10)
    admission.admit(0, 'a', 0.0, _never_spoke, 2.0)
    admission.admit(1, 'a', 1.0, _never_spoke, 2.0)
    admission.activate(1)
    admission.admit(2, 'a', 5.0, _never_spoke, 2.0)
    assert admission.next_deadline(idle_s=0.5) == pytest.approx(0.5)
    assert admission.expired(1.6, 0.5) == [(0, True)]  # 1 spoke: 2 s for it.
    assert admission.expired(3.1, 0.5) == [(0, True), (1, False)]
    admission.remove(0)
    admission.remove(1)
    assert admission.next_deadline(0.5) == pytest.approx(5.5)
    admission.remove(2)
    assert admission.next_deadline(0.5) is None


def test_each_connection_has_its_own_handshake_time():
    # One from across a long path (6 s: its round trip measured at the accept), then one
    # from nearby (2 s, the floor): the nearby one runs out first though it came later.
    admission = Admission(capacity=10, per_source=10)
    admission.admit(0, 'far', 0.0, _never_spoke, 6.0)
    admission.admit(1, 'near', 1.0, _never_spoke, 2.0)
    admission.activate(0)
    admission.activate(1)
    assert admission.next_deadline(0.5) == pytest.approx(3.0)
    assert admission.expired(3.1, 0.5) == [(1, False)]
    assert admission.expired(6.1, 0.5) == [(0, False), (1, False)]


def test_failures_are_one_line_per_cause_when_it_starts_with_the_address(caplog):
    # The rest (reminders, ends, counts, limits) is swarm_msgs_py.fault_log's, tested there.
    caplog.set_level(logging.WARNING, logger='swarm_bridge.link')
    failures = new_failure_log()
    for port in range(1000):
        report_failure(failures, 'sent nothing', f'10.0.0.1:{port}')
    report_failure(failures, 'TLS failed', '10.0.0.2:1')
    assert [r.getMessage() for r in caplog.records] == [
        'connections: sent nothing [10.0.0.1:0]', 'connections: TLS failed [10.0.0.2:1]']
    assert failures.counts == {'sent nothing': 1000, 'TLS failed': 1}
