"""The micro-car frame format: encoding, CRC, and a parser that survives a noisy radio."""

import pytest

from testbed_drivers import microcar_protocol as mp
from testbed_drivers.errors import RadioFrameError


def test_crc_is_ccitt_false_check_value():
    assert mp.crc16(b'123456789') == 0x29B1


def test_drive_frame_layout_matches_the_readme():
    frame = mp.encode_frame(3, mp.Drive(0.2, -0.1))
    assert frame[:4] == bytes((0xA5, 3, mp.TYPE_DRIVE, 4))
    assert frame[4:8] == (200).to_bytes(2, 'little', signed=True) + (-100).to_bytes(
        2, 'little', signed=True)
    assert int.from_bytes(frame[8:], 'big') == mp.crc16(frame[1:8])


@pytest.mark.parametrize('message', [
    mp.Drive(0.25, -0.4), mp.Gps(2.5, -1.25, 3.1, 0.04), mp.Stop(),
    mp.Telemetry(1.5, 0.75, -2.0, 0.1, 0.2, mp.FLAG_WATCHDOG_STOPPED)])
def test_every_message_round_trips(message):
    frames = mp.FrameParser().feed(mp.encode_frame(7, message))
    assert len(frames) == 1 and frames[0].address == 7
    assert frames[0].decode() == message


def test_values_that_do_not_fit_are_refused():
    with pytest.raises(RadioFrameError, match='speed'):
        mp.encode_frame(1, mp.Drive(40.0, 0.0))
    with pytest.raises(RadioFrameError, match='not finite'):
        mp.encode_frame(1, mp.Drive(float('nan'), 0.0))
    with pytest.raises(RadioFrameError, match='address'):
        mp.encode_frame(256, mp.Stop())


def test_parser_accepts_a_stream_one_byte_at_a_time():
    stream = b''.join(mp.encode_frame(k, mp.Drive(0.01 * k, 0.0)) for k in range(5))
    parser = mp.FrameParser()
    frames = [frame for byte in stream for frame in parser.feed(bytes((byte,)))]
    assert [frame.address for frame in frames] == list(range(5))
    assert parser.stats.frames == 5 and parser.stats.discarded_bytes == 0


def test_parser_resynchronises_after_garbage_with_false_start_bytes():
    good = mp.encode_frame(2, mp.Drive(0.1, 0.1))
    garbage = b'\x00\xa5\x02\x01\x04junk\xa5\xa5\xff'
    parser = mp.FrameParser()
    frames = parser.feed(garbage + good + b'\x13\x37' + good)
    assert len(frames) == 2
    assert parser.stats.crc_errors + parser.stats.length_errors >= 1
    assert parser.stats.discarded_bytes == len(garbage) + 2


def test_parser_counts_crc_errors_and_keeps_following_frames():
    good = mp.encode_frame(4, mp.Stop())
    corrupt = bytearray(mp.encode_frame(4, mp.Drive(0.3, 0.0)))
    corrupt[5] ^= 0x40
    parser = mp.FrameParser()
    frames = parser.feed(bytes(corrupt) + good)
    assert frames == [mp.Frame(4, mp.TYPE_STOP, b'')]
    assert parser.stats.crc_errors == 1


def test_parser_rejects_impossible_lengths():
    parser = mp.FrameParser()
    frames = parser.feed(bytes((0xA5, 1, 1, mp.MAX_PAYLOAD + 1)) + mp.encode_frame(1, mp.Stop()))
    assert len(frames) == 1 and parser.stats.length_errors == 1


def test_truncated_frame_then_good_frame_is_recovered_by_drop_partial():
    good = mp.encode_frame(9, mp.Gps(1.0, 2.0, 0.5, 0.0))
    cut = mp.encode_frame(9, mp.Telemetry(0, 0, 0, 0, 0))[:10]
    parser = mp.FrameParser()
    # The cut frame claims more bytes than the good one brings: the parser waits.
    first = parser.feed(cut + mp.encode_frame(9, mp.Stop()))
    assert first == [] and parser.pending > 0
    recovered = parser.drop_partial()
    assert [frame.frame_type for frame in recovered] == [mp.TYPE_STOP]
    assert parser.stats.truncated == 1
    assert parser.feed(good)[0].decode() == mp.Gps(1.0, 2.0, 0.5, 0.0)
    assert parser.drop_partial() == [] and parser.stats.truncated == 1


def test_decode_reports_unknown_type_and_wrong_length():
    with pytest.raises(RadioFrameError, match='unknown frame type 0x42'):
        mp.Frame(1, 0x42, b'').decode()
    with pytest.raises(RadioFrameError, match='3 payload bytes, expected 4'):
        mp.Frame(1, mp.TYPE_DRIVE, b'abc').decode()


def test_gps_age_saturates_instead_of_overflowing():
    frame = mp.FrameParser().feed(mp.encode_frame(1, mp.Gps(0.0, 0.0, 0.0, 1e6)))[0]
    assert frame.decode() == mp.Gps(0.0, 0.0, 0.0, 65.535)
