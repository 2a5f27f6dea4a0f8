"""The controller's view of the swarm: merging by (site, id), staleness, extrapolation."""

import numpy as np
import pytest
from site_states import SECOND, states
from swarm_control.errors import SettingsError
from swarm_control.state_book import StateBook


def test_merge_local_first_then_remote_sites_with_the_leader_found():
    book = StateBook('ucla')
    book.update_local(states('ucla', [0, 1], [[1, 1], [2, 2]], leader_id=0))
    book.update_remote(states('uc', [0, 5, 7], [[3, 3], [4, 4], [5, 5]]))
    swarm = book.merge(int(10.1 * SECOND), 0.5)
    assert swarm.sites == ('ucla', 'ucla', 'uc', 'uc', 'uc')
    assert swarm.ids.tolist() == [0, 1, 0, 5, 7]
    assert swarm.local.tolist() == [True, True, False, False, False]
    assert swarm.leader_index == 0
    assert (swarm.local_count, swarm.remote_count) == (2, 3)
    assert swarm.stale == {}


def test_leader_from_a_remote_site():
    book = StateBook('uc')
    book.update_local(states('uc', [3, 4], [[1, 1], [2, 2]]))
    book.update_remote(states('ucla', [0, 1], [[3, 3], [4, 4]], leader_id=1))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    assert swarm.leader_index == 3
    assert swarm.sites[3] == 'ucla' and swarm.ids[3] == 1


def test_stale_remote_sites_are_left_out_and_reported():
    book = StateBook('ucla')
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=9.0, leader_id=0))
    book.update_remote(states('gt', [0], [[3, 3]], stamp_s=9.9))
    swarm = book.merge(int(10.2 * SECOND), 0.5)
    assert swarm.sites == ('ucla', 'gt')
    assert swarm.leader_index is None
    assert swarm.stale == {'uc': pytest.approx(1.2)}


def test_extrapolation_predicts_positions_to_now():
    book = StateBook('ucla')
    book.update_local(states('ucla', [0], [[1.0, 1.0]], [[0.1, 0.0]], stamp_s=10.0))
    book.update_remote(states('uc', [0], [[2.0, 2.0]], [[0.0, -0.2]], stamp_s=9.8))
    swarm = book.merge(int(10.05 * SECOND), 0.5, extrapolate=True)
    np.testing.assert_allclose(swarm.positions, [[1.005, 1.0], [2.0, 1.95]])
    plain = book.merge(int(10.05 * SECOND), 0.5)
    np.testing.assert_allclose(plain.positions, [[1.0, 1.0], [2.0, 2.0]])


def test_stale_or_missing_local_states_skip_the_step():
    book = StateBook('ucla')
    assert book.merge(0, 0.5) is None
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    assert book.merge(int(11.0 * SECOND), 0.5) is None
    assert book.stale_ages == {'ucla': pytest.approx(1.0)}


def test_older_matrices_and_remote_claims_of_the_local_site_are_ignored():
    book = StateBook('ucla')
    assert book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    assert not book.update_local(states('ucla', [0], [[9, 9]], stamp_s=9.0))
    assert book.update_remote(states('uc', [0], [[2, 2]], stamp_s=10.0))
    assert not book.update_remote(states('uc', [0], [[8, 8]], stamp_s=9.5))
    assert not book.update_remote(states('ucla', [0], [[7, 7]], stamp_s=10.5))
    swarm = book.merge(int(10.0 * SECOND), 0.5)
    np.testing.assert_allclose(swarm.positions, [[1, 1], [2, 2]])
    assert book.known_sites == ['ucla', 'uc']


def test_a_book_needs_its_site():
    with pytest.raises(SettingsError, match='local_site must not be empty'):
        StateBook('')


def test_a_held_matrix_stamped_beyond_the_tolerance_never_blocks_later_ones():
    book = StateBook('ucla')
    now = int(10.0 * SECOND)
    assert book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.3), now_ns=now,
                             clock_tolerance_ns=SECOND // 2)
    # Within the tolerance the newer stamp still wins (reordered delivery).
    assert not book.update_local(states('ucla', [0], [[2, 2]], stamp_s=10.0), now_ns=now,
                                 clock_tolerance_ns=SECOND // 2)
    # The clock went back (or the tolerance was lowered): the held stamp is implausible now.
    assert book.update_local(states('ucla', [0], [[2, 2]], stamp_s=10.0), now_ns=now,
                             clock_tolerance_ns=SECOND // 10)
    assert book.update_remote(states('uc', [0], [[1, 1]], stamp_s=3610.0))
    assert book.update_remote(states('uc', [0], [[2, 2]], stamp_s=10.0), now_ns=now)
    assert book.merge(now, 0.5).positions.tolist() == [[2.0, 2.0], [2.0, 2.0]]


def test_remote_states_have_their_own_timeout():
    book = StateBook('ucla')
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=9.0))
    assert book.merge(int(10.1 * SECOND), 0.5).sites == ('ucla',)
    swarm = book.merge(int(10.1 * SECOND), 0.5, remote_stale_timeout_s=2.0)
    assert swarm.sites == ('ucla', 'uc')
    np.testing.assert_allclose(swarm.ages, [0.1, 1.1])
    # The local states keep the local timeout.
    assert book.merge(int(10.6 * SECOND), 0.5, remote_stale_timeout_s=2.0) is None


def test_the_local_robots_as_they_were_at_the_oldest_remote_stamp():
    book = StateBook('ucla', history_s=1.0)
    for step in range(30):  # 20 Hz from t = 10 s: robot 0 moves along x, robot 1 appears
        t = 10.0 + 0.05 * step
        ids = [0] if t < 10.6 else [0, 1]
        book.update_local(states('ucla', ids, [[t, 0.0], [5.0, 5.0]][:len(ids)],
                                 [[1.0, 0.0], [0.0, 0.0]][:len(ids)], stamp_s=t))
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=10.52))
    book.update_remote(states('gt', [0], [[3, 3]], stamp_s=11.0))
    now = int(11.45 * SECOND)
    swarm = book.merge(now, 0.5, remote_stale_timeout_s=2.0)
    past = swarm.local_past
    # The newest local matrix at or before 10.52 s is 10.50 s's; robot 1 was not in it.
    np.testing.assert_allclose(past.positions, [[10.5, 0.0], [5.0, 5.0]])
    np.testing.assert_allclose(past.ages, [0.95, 0.0], atol=1e-9)
    assert book.merge(now, 0.5, extrapolate=True).local_past is None
    # The history is bounded: 1 s before the newest local stamp, the rest is gone.
    assert book.local_at(int(10.40 * SECOND)) is None
    assert book.local_at(int(10.46 * SECOND)).stamp_ns == int(10.45 * SECOND)


def test_no_local_past_without_remote_sites_or_history_that_old():
    book = StateBook('ucla')
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=10.0))
    assert book.merge(int(10.1 * SECOND), 0.5).local_past is None
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=9.5))
    assert book.merge(int(10.1 * SECOND), 0.5, remote_stale_timeout_s=2.0).local_past is None


def test_no_local_past_from_before_a_gap_in_the_local_states():
    # The local states stopped from 8.0 to 10.0 s: the newest at the remote stamp (9.5 s) is
    # 1.5 s older than it, more than the stale timeout: no snapshot of 9.5 s to predict from.
    book = StateBook('ucla')
    book.update_local(states('ucla', [0], [[1, 1]], stamp_s=8.0))
    book.update_local(states('ucla', [0], [[1.2, 1]], stamp_s=10.0))
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=9.5))
    assert book.merge(int(10.1 * SECOND), 0.5, remote_stale_timeout_s=2.0).local_past is None
    book.update_local(states('ucla', [0], [[1.25, 1]], stamp_s=10.05))
    book.update_remote(states('uc', [0], [[2, 2]], stamp_s=10.02))
    assert book.merge(int(10.1 * SECOND), 0.5, remote_stale_timeout_s=2.0).local_past is not None
