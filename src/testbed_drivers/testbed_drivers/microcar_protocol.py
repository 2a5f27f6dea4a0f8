"""The UCLA micro-car radio protocol: compact binary frames with a CRC-16.

Pure module. One frame on the wire (all multi-byte fields little-endian except the CRC)::

    +------+------+------+-----+-----------------+--------+--------+
    | 0xA5 | addr | type | len | payload (len B) | crc_hi | crc_lo |
    +------+------+------+-----+-----------------+--------+--------+

- ``addr``: the car's radio address (robot id 0..254; 255 = every car);
- ``len``: payload length, at most ``MAX_PAYLOAD``;
- CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no reflection, no final
  xor) over ``addr``, ``type``, ``len`` and the payload, sent big-endian.

Message types and payloads (see README.md for units):

======  ==========  ================================================================
type    direction   payload
======  ==========  ================================================================
0x01    host->car   DRIVE: int16 speed mm/s, int16 steering mrad (positive = left)
0x02    host->car   GPS: int32 x mm, int32 y mm, int16 theta mrad, uint16 fix age ms
0x03    host->car   STOP: empty (speed 0, steering centred)
0x81    car->host   TELEMETRY: int32 x mm, int32 y mm, int16 theta mrad,
                    int16 speed mm/s, int16 steering mrad, uint8 flags
======  ==========  ================================================================

The parser resynchronises after garbage: on a bad length or CRC it drops only the start byte
and searches for the next 0xA5, so a real frame that follows noise is still found.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass, field
import math
import struct
from typing import Union

from testbed_drivers.errors import RadioFrameError

START = 0xA5
BROADCAST = 0xFF
MAX_PAYLOAD = 32
HEADER_SIZE = 4
CRC_SIZE = 2
MAX_FRAME = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE

TYPE_DRIVE = 0x01
TYPE_GPS = 0x02
TYPE_STOP = 0x03
TYPE_TELEMETRY = 0x81

FLAG_WATCHDOG_STOPPED = 0x01

_DRIVE = struct.Struct('<hh')
_GPS = struct.Struct('<iihH')
_TELEMETRY = struct.Struct('<iihhhB')
_INT16 = (-32768, 32767)
_INT32 = (-2**31, 2**31 - 1)


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (binascii.crc_hqx is this CRC with init 0xFFFF)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _fixed(value: float, scale: float, bounds: tuple[int, int], what: str) -> int:
    if not math.isfinite(value):
        raise RadioFrameError(f'{what} is not finite ({value})')
    scaled = round(value * scale)
    if not bounds[0] <= scaled <= bounds[1]:
        raise RadioFrameError(f'{what} {value} does not fit the frame field')
    return int(scaled)


@dataclass(frozen=True)
class Drive:
    """Drive command: forward speed m/s and steering angle rad (positive turns left)."""

    speed_mps: float
    steering_rad: float


@dataclass(frozen=True)
class Gps:
    """A tracker fix relayed to the car: arena pose (m, m, rad) and its age, s."""

    x_m: float
    y_m: float
    theta_rad: float
    age_s: float


@dataclass(frozen=True)
class Stop:
    """Stop now: speed zero, steering centred."""


@dataclass(frozen=True)
class Telemetry:
    """The car's report: its pose (m, m, rad), speed m/s, steering rad and flags."""

    x_m: float
    y_m: float
    theta_rad: float
    speed_mps: float
    steering_rad: float
    flags: int = 0

    @property
    def watchdog_stopped(self) -> bool:
        """Whether the firmware's own watchdog has stopped the car."""
        return bool(self.flags & FLAG_WATCHDOG_STOPPED)


Message = Union[Drive, Gps, Stop, Telemetry]


def encode_payload(message: Message) -> tuple[int, bytes]:
    """Return (type, payload bytes) of ``message``; RadioFrameError if a value does not fit."""
    if isinstance(message, Drive):
        return TYPE_DRIVE, _DRIVE.pack(
            _fixed(message.speed_mps, 1000.0, _INT16, 'speed'),
            _fixed(message.steering_rad, 1000.0, _INT16, 'steering'))
    if isinstance(message, Gps):
        age_ms = min(max(round(message.age_s * 1000.0), 0), 65535) \
            if math.isfinite(message.age_s) else 65535
        return TYPE_GPS, _GPS.pack(
            _fixed(message.x_m, 1000.0, _INT32, 'gps x'),
            _fixed(message.y_m, 1000.0, _INT32, 'gps y'),
            _fixed(message.theta_rad, 1000.0, _INT16, 'gps theta'), age_ms)
    if isinstance(message, Stop):
        return TYPE_STOP, b''
    return TYPE_TELEMETRY, _TELEMETRY.pack(
        _fixed(message.x_m, 1000.0, _INT32, 'telemetry x'),
        _fixed(message.y_m, 1000.0, _INT32, 'telemetry y'),
        _fixed(message.theta_rad, 1000.0, _INT16, 'telemetry theta'),
        _fixed(message.speed_mps, 1000.0, _INT16, 'telemetry speed'),
        _fixed(message.steering_rad, 1000.0, _INT16, 'telemetry steering'),
        message.flags & 0xFF)


def encode_frame(address: int, message: Message) -> bytes:
    """Return the complete frame carrying ``message`` to or from car ``address``."""
    if not 0 <= address <= BROADCAST:
        raise RadioFrameError(f'address {address} is outside 0..255')
    frame_type, payload = encode_payload(message)
    body = bytes((address, frame_type, len(payload))) + payload
    return bytes((START,)) + body + crc16(body).to_bytes(2, 'big')


@dataclass(frozen=True)
class Frame:
    """A frame that passed its CRC: address, type and raw payload."""

    address: int
    frame_type: int
    payload: bytes

    def decode(self) -> Message:
        """Decode the payload; raise RadioFrameError for an unknown type or a wrong length."""
        expected = {TYPE_DRIVE: _DRIVE.size, TYPE_GPS: _GPS.size, TYPE_STOP: 0,
                    TYPE_TELEMETRY: _TELEMETRY.size}.get(self.frame_type)
        if expected is None:
            raise RadioFrameError(f'unknown frame type 0x{self.frame_type:02x}')
        if len(self.payload) != expected:
            raise RadioFrameError(
                f'frame type 0x{self.frame_type:02x} has {len(self.payload)} payload bytes, '
                f'expected {expected}')
        if self.frame_type == TYPE_DRIVE:
            speed, steering = _DRIVE.unpack(self.payload)
            return Drive(speed / 1000.0, steering / 1000.0)
        if self.frame_type == TYPE_GPS:
            x, y, theta, age = _GPS.unpack(self.payload)
            return Gps(x / 1000.0, y / 1000.0, theta / 1000.0, age / 1000.0)
        if self.frame_type == TYPE_STOP:
            return Stop()
        x, y, theta, speed, steering, flags = _TELEMETRY.unpack(self.payload)
        return Telemetry(x / 1000.0, y / 1000.0, theta / 1000.0, speed / 1000.0,
                         steering / 1000.0, flags)


@dataclass
class ParserStats:
    """What the parser saw: good frames, CRC failures, impossible lengths, skipped bytes.

    Attributes:
        frames: Frames that passed their CRC.
        crc_errors: Candidate frames whose CRC did not match.
        length_errors: Start bytes followed by a length above ``MAX_PAYLOAD``.
        discarded_bytes: Bytes dropped while resynchronising (garbage, bad frames).
        truncated: Partial frames dropped by ``drop_partial`` (the sender stopped mid-frame).

    """

    frames: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    discarded_bytes: int = 0
    truncated: int = 0


@dataclass
class FrameParser:
    """Incremental parser of a byte stream into frames, resynchronising after garbage."""

    stats: ParserStats = field(default_factory=ParserStats)
    _buffer: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the complete, CRC-checked frames now available."""
        buffer = self._buffer
        buffer += data
        frames: list[Frame] = []
        position = 0
        end = len(buffer)
        stats = self.stats
        while True:
            start = buffer.find(START, position)
            if start < 0:
                stats.discarded_bytes += end - position
                position = end
                break
            stats.discarded_bytes += start - position
            position = start
            if end - start < HEADER_SIZE:
                break
            length = buffer[start + 3]
            if length > MAX_PAYLOAD:
                stats.length_errors += 1
                stats.discarded_bytes += 1
                position = start + 1
                continue
            frame_end = start + HEADER_SIZE + length + CRC_SIZE
            if frame_end > end:
                break
            body = bytes(buffer[start + 1:frame_end - CRC_SIZE])
            received_crc = (buffer[frame_end - 2] << 8) | buffer[frame_end - 1]
            if crc16(body) != received_crc:
                stats.crc_errors += 1
                stats.discarded_bytes += 1
                position = start + 1
                continue
            frames.append(Frame(body[0], body[1], body[3:]))
            stats.frames += 1
            position = frame_end
        del buffer[:position]
        return frames

    @property
    def pending(self) -> int:
        """Bytes held while waiting for the rest of a frame."""
        return len(self._buffer)

    def drop_partial(self) -> list[Frame]:
        """Give up on a partial frame the sender never finished (call after a quiet gap).

        Drops the stale start byte and everything up to the next start byte, then parses
        what is left, so a good frame caught behind a truncated one is not lost.

        Returns:
            The frames found in the remaining bytes.

        """
        if not self._buffer:
            return []
        self.stats.truncated += 1
        following = self._buffer.find(START, 1)
        dropped = len(self._buffer) if following < 0 else following
        self.stats.discarded_bytes += dropped
        del self._buffer[:dropped]
        return self.feed(b'')
