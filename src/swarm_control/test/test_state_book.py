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
