"""The datagrams' pure core: sealing and opening, refusals, the replay window, latest value."""

from __future__ import annotations

import pytest
from states import make_states
from swarm_bridge import protocol
from swarm_bridge.errors import DatagramRefused, ProtocolError
from swarm_bridge.link.sealing import (AUTHENTICATION, DatagramKey, DatagramKind, HEADER,
                                       LatestValue, MALFORMED, Opener, REPLAYED, ReplayWindow,
                                       Sealer, STATE_OVERHEAD, TOO_LARGE, UNKNOWN_CONNECTION)
from swarm_msgs_py import cdr

PAYLOAD = cdr.serialize(make_states('ucla', 7))


def _pair() -> tuple[Sealer, Opener]:
    key = DatagramKey.fresh()
    return Sealer(key), Opener(key)


def _refused(opener: Opener, datagram: bytes) -> str:
    with pytest.raises(DatagramRefused) as caught:
        opener.unseal(datagram)
    return caught.value.cause


def test_a_sealed_matrix_opens_to_what_was_sealed():
    sealer, opener = _pair()
    datagram = sealer.seal_state(41, 1_000, 2_000, PAYLOAD)
    assert len(datagram) == len(PAYLOAD) + STATE_OVERHEAD
    assert PAYLOAD[8:40] not in datagram  # Encrypted, not only signed.
    opened = opener.unseal(datagram)
    assert (opened.kind, opened.counter, opened.send_ns, opened.source_ns) == (
        DatagramKind.STATE, 41, 1_000, 2_000)
    assert opened.payload == PAYLOAD
    probe = opener.unseal(sealer.seal_probe())
    assert (probe.kind, probe.counter, probe.payload) == (DatagramKind.PROBE, 1, b'')


def test_tampered_datagrams_fail_authentication_anywhere():
    sealer, opener = _pair()
    datagram = sealer.seal_state(3, 1, 2, PAYLOAD)
    # Header (the counter, its kind), ciphertext, tag: every flipped bit is caught.
    for index in (HEADER.size - 1, 2 + 8 + 1, HEADER.size + 5, len(datagram) - 1):
        tampered = bytearray(datagram)
        tampered[index] ^= 0x01
        assert _refused(opener, bytes(tampered)) == AUTHENTICATION, index
    kind_flipped = bytearray(datagram)
    kind_flipped[1] = DatagramKind.PROBE  # A matrix relabelled as a probe.
    assert _refused(opener, bytes(kind_flipped)) == AUTHENTICATION
    assert opener.unseal(datagram).counter == 3  # The forgeries did not move its window.


def test_replayed_and_too_old_datagrams_are_refused_reordered_ones_taken():
    sealer, opener = _pair()
    sent = {seq: sealer.seal_state(seq, seq, seq, PAYLOAD) for seq in range(2000)}
    assert opener.unseal(sent[10]).counter == 10
    assert _refused(opener, sent[10]) == REPLAYED
    assert opener.unseal(sent[8]).counter == 8  # Reordered, inside the window: authentic.
    assert _refused(opener, sent[8]) == REPLAYED
    assert opener.unseal(sent[1500]).counter == 1500
    assert _refused(opener, sent[9]) == REPLAYED  # 1491 behind: outside the 1024 window.
    assert opener.unseal(sent[1499]).counter == 1499


def test_a_wrong_key_or_another_connection_is_refused():
    sealer, _ = _pair()
    datagram = sealer.seal_state(1, 1, 2, PAYLOAD)
    stranger = Opener(DatagramKey(sealer.key.connection_id, bytes(32)))  # Same id, other key.
    assert _refused(stranger, datagram) == AUTHENTICATION
    other_connection = Opener(DatagramKey.fresh())
    assert _refused(other_connection, datagram) == UNKNOWN_CONNECTION
    # The old connection's datagram relabelled with the current connection's id.
    relabelled = bytearray(datagram)
    relabelled[2:10] = other_connection.key.connection_id.to_bytes(8, 'big')
    assert _refused(other_connection, bytes(relabelled)) == AUTHENTICATION


def test_short_long_and_foreign_datagrams_are_malformed_or_too_large():
    sealer, opener = _pair()
    assert _refused(opener, b'\x01\x01' + bytes(20)) == MALFORMED
    foreign = bytearray(sealer.seal_probe())
    foreign[0] = 9
    assert _refused(opener, bytes(foreign)) == MALFORMED
    big = sealer.seal_state(1, 1, 2, bytes(1300))
    assert _refused(opener, big) == TOO_LARGE
    assert Opener(sealer.key, max_bytes=2000).unseal(big).payload == bytes(1300)


def test_replay_window_by_hand():
    window = ReplayWindow(4)
    for counter in (0, 1, 3):
        window.check(counter)
        window.take(counter)
    window.check(2)  # Not yet taken.
    for taken in (0, 1, 3):
        with pytest.raises(DatagramRefused):
            window.check(taken)
    window.take(10)  # 3 is now 7 behind: out of a window of 4.
    for old in (3, 6):
        with pytest.raises(DatagramRefused):
            window.check(old)
    window.check(7)
    window.take(7)
    with pytest.raises(DatagramRefused):
        window.check(7)


def test_latest_value_never_admits_an_older_matrix():
    latest = LatestValue()
    assert [latest.admit(seq) for seq in (0, 2, 1, 2, 5, 3)] == [
        True, True, False, False, True, False]
    assert (latest.newest, latest.stale) == (5, 3)
    latest.restart()
    assert latest.admit(0)


def test_the_key_frame_round_trips_and_checks_its_key():
    frame = protocol.DatagramKeyFrame(2**64 - 1, 9540, 1200, bytes(range(32)))
    assert protocol.decode(protocol.encode_datagram_key(frame)[protocol.PREFIX.size:]) == frame
    with pytest.raises(ProtocolError):
        protocol.encode_datagram_key(protocol.DatagramKeyFrame(1, 1, 1200, bytes(31)))
    with pytest.raises(DatagramRefused):
        DatagramKey(1, bytes(16))
