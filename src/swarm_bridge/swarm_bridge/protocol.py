"""The bridge's wire protocol, version 2: length-prefixed binary frames.

Pure module (no rclpy, no messages). Every frame is::

    length: uint32 big-endian, bytes that follow (version .. end of body), <= max_frame_bytes
    version: uint8 (PROTOCOL_VERSION)
    kind: uint8 (FrameKind)
    body: kind-specific, fixed-size fields big-endian, arrays little-endian

Times are integer nanoseconds of the sender's wall clock (``time.time_ns()``, the clock ROS
stamps use). The README of the package specifies each body; ``encode_*`` and ``decode`` here
are the reference implementation.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import struct

from swarm_bridge.errors import ProtocolError
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import MalformedStateMatrix, SiteStates

PROTOCOL_VERSION = 2  # 2: STATE carries the StateMatrix as ROS serializes it (CDR).
HELLO_MAGIC = b'SWBR'
# Length prefix, version and kind.
PREFIX = struct.Struct('!I')
HEAD = struct.Struct('!BB')
DEFAULT_MAX_FRAME_BYTES = 1 << 20
MAX_NAME_BYTES = 64


class Capability(enum.IntFlag):
    """What a peer can do, announced in its hello; version 2 requires all of these."""

    STATE_MATRIX = 1
    ECHO = 2
    READY = 4
    DATAGRAMS = 8  # Optional: matrices as sealed UDP datagrams (DATAGRAM_KEY), if both have it.


REQUIRED_CAPABILITIES = Capability.STATE_MATRIX | Capability.ECHO | Capability.READY


class FrameKind(enum.IntEnum):
    """The kinds of frame."""

    HELLO = 1
    READY = 2
    STATE = 3
    ECHO_REQUEST = 4
    ECHO_REPLY = 5
    BYE = 6
    DATAGRAM_KEY = 7


@dataclass(frozen=True)
class Hello:
    """Handshake: who is speaking, which session (one per bridge start) and what it can do."""

    site: str
    session_id: int
    capabilities: int
    max_frame_bytes: int


@dataclass(frozen=True)
class Ready:
    """The sender has its clock-offset estimate and accepts state frames now."""


@dataclass(frozen=True)
class StateFrame:
    """One state matrix of the sender's site.

    Attributes:
        link_seq: The sender's counter of state frames for this peer, +1 per matrix handed to
            the link (also for those later dropped from a full buffer), kept across reconnects.
        send_ns: Sender wall clock when the frame was written to the socket, ns.
        source_ns: Sender wall clock when the matrix was published on its site, ns.
        payload: The serialized ``swarm_msgs/StateMatrix`` (CDR), validated.
        layout: Its scalar fields (``stamp_ns`` is the measurement time, sender clock).

    """

    link_seq: int
    send_ns: int
    source_ns: int
    payload: bytes
    layout: cdr.Layout

    @property
    def states(self) -> SiteStates:
        """The matrix as arrays (parsed on each call: not for the hot path)."""
        return cdr.parse(self.payload)


@dataclass(frozen=True)
class EchoRequest:
    """Heartbeat and clock probe: ``t1`` = requester's clock at send, ns."""

    echo_id: int
    t1_ns: int


@dataclass(frozen=True)
class EchoReply:
    """Answer to an EchoRequest: ``t2`` receive and ``t3`` reply times, replier's clock, ns."""

    echo_id: int
    t1_ns: int
    t2_ns: int
    t3_ns: int


@dataclass(frozen=True)
class Bye:
    """The sender is closing the connection, for ``reason``."""

    reason: str


@dataclass(frozen=True)
class DatagramKeyFrame:
    """The key the sender seals its datagrams with on this connection, and its UDP port.

    ``udp_port`` is where the sender takes datagrams (an acceptor ignores the dialler's: it
    learns the dialler's address, NAT and all, from its authenticated datagrams);
    ``max_datagram_bytes`` the longest it takes.
    """

    connection_id: int
    udp_port: int
    max_datagram_bytes: int
    key: bytes


Frame = Hello | Ready | StateFrame | EchoRequest | EchoReply | Bye | DatagramKeyFrame

_HELLO = struct.Struct('!4sQII')
_STATE = struct.Struct('!Qqq')
_ECHO_REQUEST = struct.Struct('!Iq')
_ECHO_REPLY = struct.Struct('!Iqqq')
_NAME_LEN = struct.Struct('!H')
_DATAGRAM_KEY = struct.Struct('!QHH32s')


def _frame(kind: FrameKind, body: bytes) -> bytes:
    return PREFIX.pack(HEAD.size + len(body)) + HEAD.pack(PROTOCOL_VERSION, kind) + body


def _name_bytes(field: str, name: str) -> bytes:
    raw = name.encode('utf-8')
    if len(raw) > MAX_NAME_BYTES:
        raise ProtocolError(f'{field} {name!r} is longer than {MAX_NAME_BYTES} bytes')
    return raw


def encode_hello(hello: Hello) -> bytes:
    """Encode a hello frame."""
    site = _name_bytes('site', hello.site)
    return _frame(FrameKind.HELLO, _HELLO.pack(
        HELLO_MAGIC, hello.session_id, hello.capabilities, hello.max_frame_bytes)
        + _NAME_LEN.pack(len(site)) + site)


def encode_ready() -> bytes:
    """Encode a ready frame."""
    return _frame(FrameKind.READY, b'')


def encode_state(link_seq: int, send_ns: int, source_ns: int, payload: bytes) -> bytes:
    """Encode a state frame around ``payload``, a serialized StateMatrix (see cdr)."""
    return _frame(FrameKind.STATE, _STATE.pack(link_seq, send_ns, source_ns) + payload)


def encode_echo_request(request: EchoRequest) -> bytes:
    """Encode an echo request (also the heartbeat)."""
    return _frame(FrameKind.ECHO_REQUEST, _ECHO_REQUEST.pack(request.echo_id, request.t1_ns))


def encode_echo_reply(reply: EchoReply) -> bytes:
    """Encode an echo reply."""
    return _frame(FrameKind.ECHO_REPLY, _ECHO_REPLY.pack(
        reply.echo_id, reply.t1_ns, reply.t2_ns, reply.t3_ns))


def encode_datagram_key(frame: DatagramKeyFrame) -> bytes:
    """Encode a datagram key frame (the key must be 32 bytes)."""
    if len(frame.key) != 32:
        raise ProtocolError(f'a datagram key has 32 bytes, got {len(frame.key)}')
    return _frame(FrameKind.DATAGRAM_KEY, _DATAGRAM_KEY.pack(
        frame.connection_id, frame.udp_port, frame.max_datagram_bytes, frame.key))


def encode_bye(reason: str) -> bytes:
    """Encode a bye frame; the reason is cut to 512 bytes."""
    raw = reason.encode('utf-8')[:512]
    return _frame(FrameKind.BYE, _NAME_LEN.pack(len(raw)) + raw)


# The longest frame a peer may send before it is authenticated and named: a HELLO or a BYE.
HANDSHAKE_FRAME_BYTES = HEAD.size + max(_HELLO.size + _NAME_LEN.size + MAX_NAME_BYTES,
                                        _NAME_LEN.size + 512)


def check_handshake_head(head: bytes, kinds: frozenset[FrameKind]) -> None:
    """Check the start of a frame that arrives before the handshake ends, before its body.

    ``head`` is what has arrived of the frame (its length prefix at least): nothing but a frame
    of ``kinds`` (HELLO; a dialler also takes the acceptor's BYE) of at most
    ``HANDSHAKE_FRAME_BYTES`` may come first, and anything else is refused on its first six
    bytes, its body never read, let alone decoded. Raise ProtocolError naming what came.
    """
    if len(head) >= PREFIX.size + HEAD.size:
        version, kind_value = HEAD.unpack_from(head, PREFIX.size)
        if version != PROTOCOL_VERSION:
            raise ProtocolError(
                f'protocol version {version} is not supported (this bridge speaks '
                f'{PROTOCOL_VERSION})')
        if kind_value not in {kind.value for kind in kinds}:
            try:
                name = FrameKind(kind_value).name
            except ValueError:
                name = f'unknown kind {kind_value}'
            expected = ' or '.join(sorted(kind.name for kind in kinds))
            raise ProtocolError(f'{name} frame before the handshake (expected {expected}): '
                                'not decoded')
    frame_length(head[:PREFIX.size], HANDSHAKE_FRAME_BYTES)


def frame_length(prefix: bytes, max_frame_bytes: int) -> int:
    """Return the length announced by a 4-byte prefix; raise ProtocolError if out of range."""
    (length,) = PREFIX.unpack(prefix)
    if length < HEAD.size:
        raise ProtocolError(f'frame length {length} is shorter than the {HEAD.size}-byte head')
    if length > max_frame_bytes:
        raise ProtocolError(f'frame of {length} bytes exceeds the limit of {max_frame_bytes}')
    return length


def _text(payload: bytes, offset: int, size: int, field: str) -> str:
    if offset + size > len(payload):
        raise ProtocolError(f'{field} runs past the end of the frame')
    try:
        return payload[offset:offset + size].decode('utf-8')
    except UnicodeDecodeError as error:
        raise ProtocolError(f'{field} is not UTF-8: {error}') from None


def _exact(kind: FrameKind, body: bytes, size: int) -> None:
    if len(body) != size:
        raise ProtocolError(f'{kind.name} body has {len(body)} bytes, expected {size}')


def decode(payload: bytes) -> Frame:
    """Decode one frame without its length prefix; raise ProtocolError naming what is wrong."""
    if len(payload) < HEAD.size:
        raise ProtocolError(f'frame of {len(payload)} bytes has no version and kind')
    version, kind_value = HEAD.unpack_from(payload)
    if version != PROTOCOL_VERSION:
        raise ProtocolError(
            f'protocol version {version} is not supported (this bridge speaks '
            f'{PROTOCOL_VERSION})')
    try:
        kind = FrameKind(kind_value)
    except ValueError:
        raise ProtocolError(f'unknown frame kind {kind_value}') from None
    body = payload[HEAD.size:]
    if kind is FrameKind.HELLO:
        return _decode_hello(body)
    if kind is FrameKind.READY:
        _exact(kind, body, 0)
        return Ready()
    if kind is FrameKind.STATE:
        return _decode_state(body)
    if kind is FrameKind.ECHO_REQUEST:
        _exact(kind, body, _ECHO_REQUEST.size)
        return EchoRequest(*_ECHO_REQUEST.unpack(body))
    if kind is FrameKind.ECHO_REPLY:
        _exact(kind, body, _ECHO_REPLY.size)
        return EchoReply(*_ECHO_REPLY.unpack(body))
    if kind is FrameKind.DATAGRAM_KEY:
        _exact(kind, body, _DATAGRAM_KEY.size)
        return DatagramKeyFrame(*_DATAGRAM_KEY.unpack(body))
    if len(body) < _NAME_LEN.size:
        raise ProtocolError('BYE body has no reason length')
    (size,) = _NAME_LEN.unpack_from(body)
    _exact(kind, body, _NAME_LEN.size + size)
    return Bye(_text(body, _NAME_LEN.size, size, 'bye reason'))


def _decode_hello(body: bytes) -> Hello:
    if len(body) < _HELLO.size + _NAME_LEN.size:
        raise ProtocolError(f'HELLO body has {len(body)} bytes, too short')
    magic, session_id, capabilities, max_frame = _HELLO.unpack_from(body)
    if magic != HELLO_MAGIC:
        raise ProtocolError(f'HELLO magic {magic!r} is not {HELLO_MAGIC!r}: not a swarm bridge')
    (size,) = _NAME_LEN.unpack_from(body, _HELLO.size)
    if size == 0 or size > MAX_NAME_BYTES:
        raise ProtocolError(f'HELLO site name of {size} bytes (1..{MAX_NAME_BYTES} allowed)')
    _exact(FrameKind.HELLO, body, _HELLO.size + _NAME_LEN.size + size)
    site = _text(body, _HELLO.size + _NAME_LEN.size, size, 'HELLO site')
    return Hello(site=site, session_id=session_id, capabilities=capabilities,
                 max_frame_bytes=max_frame)


def _decode_state(body: bytes) -> StateFrame:
    if len(body) < _STATE.size:
        raise ProtocolError(f'STATE body has {len(body)} bytes, shorter than its header')
    link_seq, send_ns, source_ns = _STATE.unpack_from(body)
    payload = body[_STATE.size:]
    try:
        layout = cdr.check(payload)
    except MalformedStateMatrix as error:
        raise ProtocolError(f'STATE carries a malformed matrix: {error}') from None
    return StateFrame(link_seq=link_seq, send_ns=send_ns, source_ns=source_ns,
                      payload=payload, layout=layout)
