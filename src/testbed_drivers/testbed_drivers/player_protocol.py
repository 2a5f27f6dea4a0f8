"""The subset of the Player 3 TCP wire protocol (XDR) that drives a position2d device.

Pure module. Taken from Player's public headers (``libplayerinterface/player.h``,
``interfaces/001_player.def``, ``interfaces/004_position2d.def``) and the XDR packers that
``playerxdrgen.py`` generates from them. XDR (RFC 4506) is big-endian and pads every item to
4 bytes: ``uint8_t`` and ``uint16_t`` fields take 4 bytes, ``double`` 8.

On connect the server sends a 32-byte banner, ``"Player v.<version>"`` NUL-padded
(``PLAYER_IDENT_STRING``, ``PLAYER_IDENT_STRLEN``). Then every message is a 40-byte header
(``PLAYERXDR_MSGHDR_SIZE``) followed by ``size`` bytes of XDR body::

    player_msghdr_t: devaddr {uint32 host, uint32 robot, uint16 interf, uint16 index},
                     uint8 type, uint8 subtype, double timestamp, uint32 seq, uint32 size

Implemented messages:

- ``PLAYER_PLAYER_REQ_DEV`` (interf 1, REQ 3, subtype 3): ``player_device_req_t`` =
  devaddr, uint8 access (1 open, 2 close, 3 error), uint32 driver_name_count, then the
  driver name as XDR bytes (uint32 length, bytes padded to 4). Answered by RESP_ACK (4)
  with the granted access, or RESP_NACK (6) / RESP_ERR (7).
- ``PLAYER_PLAYER_REQ_DATAMODE`` (subtype 5): uint8 mode (1 push, 2 pull); empty ACK.
- ``PLAYER_PLAYER_REQ_DATA`` (subtype 4): empty; in pull mode, one round of data then a
  ``SYNCH`` (5) message.
- ``PLAYER_POSITION2D_CMD_VEL`` (interf 4, CMD 2, subtype 1): ``player_position2d_cmd_vel_t``
  = pose2d vel {double px m/s, py m/s, pa rad/s}, uint8 state (motors on).
- ``PLAYER_POSITION2D_DATA_STATE`` (DATA 1, subtype 1): ``player_position2d_data_t`` =
  pose2d pos (odometry, m, m, rad), pose2d vel (robot frame, m/s, m/s, rad/s), uint8 stall.
- ``PLAYER_POSITION2D_REQ_SET_ODOM`` (interf 4, REQ 3, subtype 5):
  ``player_position2d_set_odom_req_t`` = pose2d pose {double px m, py m, pa rad} (24 bytes);
  null response (an ACK with an empty body).
- ``PLAYER_POSITION2D_REQ_RESET_ODOM`` (interf 4, REQ 3, subtype 6): no body (``NULL`` in
  ``004_position2d.def``): odometry to (0, 0, 0); null response.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import struct

from testbed_drivers.errors import PlayerProtocolError

BANNER_SIZE = 32
BANNER_PREFIX = b'Player v.'
HEADER_SIZE = 40
DEFAULT_PORT = 6665
# A sane bound on one body (Player's own is 4 x 8 MiB); position2d messages are < 64 B.
MAX_BODY_SIZE = 1 << 20

MSGTYPE_DATA = 1
MSGTYPE_CMD = 2
MSGTYPE_REQ = 3
MSGTYPE_RESP_ACK = 4
MSGTYPE_SYNCH = 5
MSGTYPE_RESP_NACK = 6
MSGTYPE_RESP_ERR = 7

PLAYER_CODE = 1
POSITION2D_CODE = 4

PLAYER_REQ_DEVLIST = 1
PLAYER_REQ_DEV = 3
PLAYER_REQ_DATA = 4
PLAYER_REQ_DATAMODE = 5
PLAYER_SYNCH_OK = 1

OPEN_MODE = 1
CLOSE_MODE = 2
ERROR_MODE = 3
DATAMODE_PUSH = 1
DATAMODE_PULL = 2

POSITION2D_CMD_VEL = 1
POSITION2D_DATA_STATE = 1
POSITION2D_REQ_SET_ODOM = 5
POSITION2D_REQ_RESET_ODOM = 6

_HEADER = struct.Struct('>IIIIIIdII')
_DEVADDR = struct.Struct('>IIII')
_UINT = struct.Struct('>I')
_CMD_VEL = struct.Struct('>dddI')
_DATA_STATE = struct.Struct('>ddddddI')
_CMD_VEL_MESSAGE = struct.Struct('>IIIIIIdIIdddI')
# A velocity message in two parts: what is fixed for a device (address, type, subtype), and
# what changes with every command (timestamp, seq, size, velocity, state), packed in place.
_CMD_VEL_FIXED = struct.Struct('>IIIIII')
_CMD_VEL_CHANGING = struct.Struct('>dIIdddI')
VELOCITY_MESSAGE_SIZE = _CMD_VEL_MESSAGE.size
_POSE2D = struct.Struct('>ddd')
SET_ODOMETRY_SIZE = _POSE2D.size


@dataclass(frozen=True)
class DevAddr:
    """A device address: host, robot (the server's port), interface code, index."""

    host: int = 0
    robot: int = 0
    interf: int = POSITION2D_CODE
    index: int = 0

    def pack(self) -> bytes:
        """XDR-encode the address (16 bytes)."""
        return _DEVADDR.pack(self.host, self.robot, self.interf, self.index)

    @classmethod
    def unpack(cls, data: bytes, offset: int = 0) -> DevAddr:
        """Decode an address from ``data`` at ``offset``."""
        host, robot, interf, index = _DEVADDR.unpack_from(data, offset)
        return cls(host, robot, interf & 0xFFFF, index & 0xFFFF)


@dataclass(frozen=True)
class Header:
    """``player_msghdr_t``: device address, type, subtype, timestamp (s), seq, body size."""

    addr: DevAddr
    msg_type: int
    subtype: int
    timestamp: float = 0.0
    seq: int = 0
    size: int = 0

    def pack(self) -> bytes:
        """XDR-encode the header (40 bytes)."""
        a = self.addr
        return _HEADER.pack(a.host, a.robot, a.interf, a.index, self.msg_type, self.subtype,
                            self.timestamp, self.seq, self.size)

    @classmethod
    def unpack(cls, data: bytes) -> Header:
        """Decode a 40-byte header; raise PlayerProtocolError for an impossible one."""
        if len(data) < HEADER_SIZE:
            raise PlayerProtocolError(f'header needs {HEADER_SIZE} bytes, got {len(data)}')
        (host, robot, interf, index, msg_type, subtype, timestamp, seq,
         size) = _HEADER.unpack_from(data)
        if not 1 <= msg_type <= 7:
            raise PlayerProtocolError(f'unknown message type {msg_type}')
        if size > MAX_BODY_SIZE:
            raise PlayerProtocolError(f'message body of {size} bytes exceeds {MAX_BODY_SIZE}')
        return cls(DevAddr(host, robot, interf & 0xFFFF, index & 0xFFFF), msg_type,
                   subtype & 0xFF, timestamp, seq, size)


def message(header: Header, body: bytes = b'') -> bytes:
    """Return header and body as one buffer (one write: no Nagle split), size filled in."""
    return Header(header.addr, header.msg_type, header.subtype, header.timestamp,
                  header.seq, len(body)).pack() + body


def make_banner(version: str = '3.0.2') -> bytes:
    """Return the 32-byte banner a Player server sends first."""
    text = BANNER_PREFIX + version.encode('ascii')
    if len(text) > BANNER_SIZE:
        raise PlayerProtocolError(f'banner version {version!r} is too long')
    return text.ljust(BANNER_SIZE, b'\0')


def parse_banner(data: bytes) -> str:
    """Return the server version from a banner; raise PlayerProtocolError if it is not Player."""
    if len(data) != BANNER_SIZE or not data.startswith(BANNER_PREFIX):
        raise PlayerProtocolError(f'not a Player banner: {data[:BANNER_SIZE]!r}')
    return data[len(BANNER_PREFIX):].split(b'\0', 1)[0].decode('ascii', 'replace')


def _xdr_bytes(data: bytes) -> bytes:
    padding = (-len(data)) % 4
    return _UINT.pack(len(data)) + data + b'\0' * padding


@dataclass(frozen=True)
class DeviceRequest:
    """``player_device_req_t``: (un)subscribe a device; the reply carries the driver name."""

    addr: DevAddr
    access: int
    driver_name: bytes = b''

    def pack(self) -> bytes:
        """XDR-encode: devaddr, uint8 access, uint32 count, then the name as XDR bytes."""
        return (self.addr.pack() + _UINT.pack(self.access) + _UINT.pack(len(self.driver_name))
                + _xdr_bytes(self.driver_name))

    @classmethod
    def unpack(cls, data: bytes) -> DeviceRequest:
        """Decode a device request or its reply."""
        if len(data) < 28:
            raise PlayerProtocolError(f'device request needs 28 bytes, got {len(data)}')
        addr = DevAddr.unpack(data)
        (access,) = _UINT.unpack_from(data, 16)
        (length,) = _UINT.unpack_from(data, 24)
        if 28 + length > len(data):
            raise PlayerProtocolError(
                f'device request names a {length}-byte driver name in {len(data)} bytes')
        return cls(addr, access & 0xFF, bytes(data[28:28 + length]))


def pack_datamode(mode: int) -> bytes:
    """XDR-encode ``player_device_datamode_req_t`` (uint8 mode)."""
    return _UINT.pack(mode)


def unpack_datamode(data: bytes) -> int:
    """Decode ``player_device_datamode_req_t``."""
    if len(data) < 4:
        raise PlayerProtocolError(f'datamode request needs 4 bytes, got {len(data)}')
    return int(_UINT.unpack_from(data)[0] & 0xFF)


@dataclass(frozen=True)
class VelocityCommand:
    """``player_position2d_cmd_vel_t``: robot-frame velocity (m/s, m/s, rad/s), motors on."""

    vx: float
    vy: float
    va: float
    state: int = 1

    def pack(self) -> bytes:
        """XDR-encode (28 bytes)."""
        return _CMD_VEL.pack(self.vx, self.vy, self.va, self.state)

    @classmethod
    def unpack(cls, data: bytes) -> VelocityCommand:
        """Decode a velocity command."""
        if len(data) < _CMD_VEL.size:
            raise PlayerProtocolError(
                f'position2d velocity command needs {_CMD_VEL.size} bytes, got {len(data)}')
        vx, vy, va, state = _CMD_VEL.unpack_from(data)
        return cls(vx, vy, va, state & 0xFF)


def velocity_message(addr: DevAddr, timestamp: float, seq: int, vx: float, vy: float,
                     va: float, state: int = 1) -> bytes:
    """Return a whole PLAYER_POSITION2D_CMD_VEL message (header and body) in one pack.

    The same bytes as ``message(Header(addr, CMD, CMD_VEL, ...), VelocityCommand(...).pack())``
    at a fraction of the cost: the driver sends one per robot per command.
    """
    return _CMD_VEL_MESSAGE.pack(addr.host, addr.robot, addr.interf, addr.index, MSGTYPE_CMD,
                                 POSITION2D_CMD_VEL, timestamp, seq, _CMD_VEL.size, vx, vy, va,
                                 state)


class VelocityMessageBuffer:
    """One device's PLAYER_POSITION2D_CMD_VEL message, rewritten in place for each command.

    The device address, type and subtype are packed once; ``fill`` packs the rest into the
    same 68-byte buffer, so a command allocates nothing. The bytes are those of
    ``velocity_message``. Not thread-safe: the caller serialises ``fill`` and the write.
    """

    __slots__ = ('buffer',)

    def __init__(self, addr: DevAddr) -> None:
        """Prepare the buffer for the device at ``addr``."""
        self.buffer = bytearray(VELOCITY_MESSAGE_SIZE)
        _CMD_VEL_FIXED.pack_into(self.buffer, 0, addr.host, addr.robot, addr.interf,
                                 addr.index, MSGTYPE_CMD, POSITION2D_CMD_VEL)

    def fill(self, timestamp: float, seq: int, vx: float, vy: float, va: float,
             state: int = 1) -> bytearray:
        """Write timestamp (s), seq and velocity (m/s, m/s, rad/s); return the buffer."""
        _CMD_VEL_CHANGING.pack_into(self.buffer, _CMD_VEL_FIXED.size, timestamp, seq,
                                    _CMD_VEL.size, vx, vy, va, state)
        return self.buffer


@dataclass(frozen=True)
class SetOdometryRequest:
    """``player_position2d_set_odom_req_t``: the odometric pose to adopt (m, m, rad)."""

    x: float
    y: float
    yaw: float

    def pack(self) -> bytes:
        """XDR-encode (24 bytes: pose2d)."""
        return _POSE2D.pack(self.x, self.y, self.yaw)

    @classmethod
    def unpack(cls, data: bytes) -> SetOdometryRequest:
        """Decode a set-odometry request."""
        if len(data) < _POSE2D.size:
            raise PlayerProtocolError(
                f'position2d set-odometry request needs {_POSE2D.size} bytes, got {len(data)}')
        return cls(*_POSE2D.unpack_from(data))


@dataclass(frozen=True)
class Position2dState:
    """``player_position2d_data_t``: odometric pose (m, m, rad), robot-frame velocity, stall."""

    x: float
    y: float
    yaw: float
    vx: float
    vy: float
    va: float
    stall: int = 0

    def pack(self) -> bytes:
        """XDR-encode (52 bytes)."""
        return _DATA_STATE.pack(self.x, self.y, self.yaw, self.vx, self.vy, self.va, self.stall)

    @classmethod
    def unpack(cls, data: bytes) -> Position2dState:
        """Decode position2d data."""
        if len(data) < _DATA_STATE.size:
            raise PlayerProtocolError(
                f'position2d data needs {_DATA_STATE.size} bytes, got {len(data)}')
        x, y, yaw, vx, vy, va, stall = _DATA_STATE.unpack_from(data)
        return cls(x, y, yaw, vx, vy, va, stall & 0xFF)


@dataclass
class MessageReader:
    """Split a TCP byte stream into (header, body) pairs; the banner is read separately."""

    _buffer: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[tuple[Header, bytes]]:
        """Add received bytes; return the complete messages (PlayerProtocolError if corrupt)."""
        self._buffer += data
        messages: list[tuple[Header, bytes]] = []
        while len(self._buffer) >= HEADER_SIZE:
            header = Header.unpack(bytes(self._buffer[:HEADER_SIZE]))
            end = HEADER_SIZE + header.size
            if len(self._buffer) < end:
                break
            messages.append((header, bytes(self._buffer[HEADER_SIZE:end])))
            del self._buffer[:end]
        return messages

    @property
    def pending(self) -> int:
        """Bytes of an unfinished message held back."""
        return len(self._buffer)
