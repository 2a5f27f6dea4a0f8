"""Round-trip-following timeouts (pure): the RFC 6298 estimate and the policy, by hand."""

from __future__ import annotations

import math

import pytest
from swarm_bridge.errors import AccountingError
from swarm_bridge.link import LinkConfig, PeerSpec
from swarm_bridge.link.timeouts import LinkTimeouts, RttEstimator

# The package's defaults: floors 0.5 / 2 / 1 s (the former fixed values), first contact 2 s,
# ceilings 4 / 10 / 10 s, heartbeat 0.1 s.
DEFAULTS = LinkTimeouts()


def _path(*samples: float) -> RttEstimator:
    path = RttEstimator()
    for sample in samples:
        path.add(sample)
    return path


def test_the_estimate_follows_rfc_6298():
    path = RttEstimator()
    assert not path.known and math.isnan(path.rto_s)
    path.add(1.0)  # First sample: srtt = R, rttvar = R / 2.
    assert (path.srtt_s, path.rttvar_s, path.rto_s) == (1.0, 0.5, 3.0)
    path.add(1.0)  # rttvar += (|1 - 1| - 0.5) / 4; srtt unchanged.
    assert (path.srtt_s, path.rttvar_s, path.rto_s) == (1.0, 0.375, 2.5)
    path.add(2.0)  # rttvar += (|1 - 2| - 0.375) / 4 (old srtt); srtt += (2 - 1) / 8.
    assert (path.srtt_s, path.rttvar_s) == (1.125, 0.53125)
    assert path.rto_s == 1.125 + 4 * 0.53125
    assert path.samples == 3 and RttEstimator(1.0).rto_s == 3.0


def test_a_steady_path_keeps_a_quarter_of_its_round_trip_as_margin():
    # rttvar halves about every 2.4 samples; below srtt / 16 the margin is srtt / 4.
    path = _path(*[1.0] * 40)
    assert path.rttvar_s < 1 / 16 and path.rto_s == 1.25


@pytest.mark.parametrize('sample', [-0.001, math.nan, math.inf])
def test_an_impossible_sample_is_refused(sample):
    with pytest.raises(AccountingError, match='round-trip sample'):
        RttEstimator().add(sample)


def test_a_short_path_gets_the_former_fixed_timeouts():
    path = _path(0.001, 0.002, 0.001)  # rto a few ms: every floor decides.
    assert DEFAULTS.connect_s(path) == 0.5
    assert DEFAULTS.handshake_s(path) == 2.0
    assert DEFAULTS.dead_s(path) == 1.0


def test_first_contact_waits_for_a_one_second_round_trip_and_backs_off_to_the_ceiling():
    unknown = RttEstimator()
    assert [DEFAULTS.connect_s(unknown, n) for n in range(4)] == [2.0, 4.0, 4.0, 4.0]
    assert DEFAULTS.connect_s(unknown, 10_000) == 4.0  # No overflow.
    # A second contact over a 1 s round trip: one connect sample (rto 3 s) then the
    # handshake's two round trips get 2 x 3 = 6 s, the dead-link check 0.1 + 3 x 3 = 9.1 s.
    first = RttEstimator(1.0)
    assert DEFAULTS.handshake_s(first) == 6.0
    assert DEFAULTS.dead_s(first) == pytest.approx(9.1)
    assert DEFAULTS.handshake_s(unknown) == 10.0 and DEFAULTS.dead_s(unknown) == 10.0


def test_an_acceptor_waits_one_round_trip_timeout_after_the_accept():
    assert DEFAULTS.accepted_handshake_s(RttEstimator()) == 2.0  # No kernel estimate.
    assert DEFAULTS.accepted_handshake_s(RttEstimator(0.0001)) == 2.0
    assert DEFAULTS.accepted_handshake_s(RttEstimator(1.0)) == 3.0  # rto of one sample: 3 R.
    assert DEFAULTS.accepted_handshake_s(RttEstimator(5.0)) == 10.0


def test_a_short_path_in_a_cut_keeps_short_attempts_and_tries_a_long_one_every_eighth():
    path = _path(0.001)
    assert [DEFAULTS.connect_s(path, n) for n in range(18)] == (
        [0.5] * 8 + [2.0] + [0.5] * 7 + [2.0, 0.5])
    # A measured path whose rto is over the first contact's value keeps its rto, capped.
    assert [DEFAULTS.connect_s(_path(1.0), n) for n in (0, 8)] == [3.0, 3.0]
    assert DEFAULTS.connect_s(_path(2.0), 8) == 4.0


def test_a_measured_long_path_redials_with_its_own_timeout():
    # Steady 1 s: rto 1.25 s, above the 0.5 s floor; the SYN-ACK comes after 1 s.
    steady = _path(*[1.0] * 40)
    assert DEFAULTS.connect_s(steady) == DEFAULTS.connect_s(steady, 1) == 1.25
    assert DEFAULTS.connect_s(steady, 8) == 2.0
    # Two samples of 1 s: rto 2.5 s, so the dead-link check waits 0.1 + 7.5 s.
    assert DEFAULTS.dead_s(_path(1.0, 1.0)) == pytest.approx(7.6)
    assert DEFAULTS.dead_s(steady) == pytest.approx(0.1 + 3 * 1.25)


def test_the_dead_link_timeout_grows_with_the_round_trip():
    path = _path(*[1.0] * 40)
    before = DEFAULTS.dead_s(path)
    timeouts = []
    for step in range(1, 11):  # 1.0 s to 2.0 s in ten steps of 0.1 s.
        path.add(1.0 + 0.1 * step)
        timeouts.append(DEFAULTS.dead_s(path))
    assert before < timeouts[0] and timeouts == sorted(timeouts)
    # Each step delays the frames by at most 0.1 s more: far inside the timeout.
    assert min(timeouts) > 3.0


def test_every_timeout_is_bounded_by_its_ceiling():
    huge = _path(5.0, 7.0)
    assert DEFAULTS.connect_s(huge) == 4.0
    assert DEFAULTS.handshake_s(huge) == 10.0
    assert DEFAULTS.accepted_handshake_s(huge) == 10.0
    assert DEFAULTS.dead_s(huge) == 10.0  # A dead path is declared dead within 10 s.


def test_a_floor_above_its_ceiling_wins():
    timeouts = LinkTimeouts(connect_floor_s=5.0, connect_initial_s=2.0, connect_ceiling_s=4.0,
                            dead_floor_s=20.0, dead_ceiling_s=10.0)
    assert timeouts.connect_s(RttEstimator()) == 5.0
    assert timeouts.connect_s(RttEstimator(), 3) == 5.0
    assert timeouts.dead_s(_path(0.001)) == 20.0


def test_the_configuration_gives_its_floors_and_ceilings():
    config = LinkConfig(site='ucla', peers=(PeerSpec('uc', 'localhost', 1),), tls=None,
                        heartbeat_period_s=0.2, dead_timeout_s=1.5, dead_timeout_max_s=20.0,
                        connect_timeout_s=0.3, connect_timeout_initial_s=3.0,
                        connect_timeout_max_s=6.0, handshake_timeout_s=1.0,
                        handshake_timeout_max_s=30.0)
    assert config.timeouts == LinkTimeouts(
        heartbeat_period_s=0.2, connect_floor_s=0.3, connect_initial_s=3.0,
        connect_ceiling_s=6.0, handshake_floor_s=1.0, handshake_ceiling_s=30.0,
        dead_floor_s=1.5, dead_ceiling_s=20.0)
    assert LinkConfig(site='ucla', peers=(PeerSpec('uc', 'localhost', 1),),
                      tls=None).timeouts == DEFAULTS
