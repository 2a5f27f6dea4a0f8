"""Matrices as sealed datagrams beside a TLS link: format, sealing, replay window, latest value.

Pure module (no rclpy, no messages, no sockets). Once a TLS link is up, each side draws a
fresh ``DatagramKey`` for what it sends on that connection (a random 32-byte key and a random
64-bit connection id) and hands it to the peer over the TLS link; matrices then travel as UDP
datagrams sealed with ChaCha20-Poly1305 under the sender's key. A datagram (big-endian)::

    version uint8 (DATAGRAM_VERSION), kind uint8 (DatagramKind),
    connection_id uint64 (the sender's), counter uint64 (STATE: the matrix's link_seq;
    PROBE: the connection's probe count)
    ciphertext of  STATE: send_ns int64, source_ns int64, the StateMatrix CDR;  PROBE: nothing
    tag, 16 bytes

The 18-byte header is the associated data (a datagram moved to another connection, kind or
counter fails authentication); the nonce is the kind (uint32) and the counter (uint64), unique
per key since each key seals one connection's datagrams of one side and a counter is never
sealed twice. The receiver refuses, with a ``DatagramRefused`` naming its cause, a datagram
too short or too large, of another version or kind, failing authentication, or whose counter
it has already seen or is older than its ``ReplayWindow``; ``LatestValue`` then keeps any
matrix older than one already delivered from that site from being delivered.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import secrets
import struct

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from swarm_bridge.errors import DatagramRefused

DATAGRAM_VERSION = 1
KEY_BYTES = 32
TAG_BYTES = 16
HEADER = struct.Struct('!BBQQ')
_TIMES = struct.Struct('!qq')
_NONCE = struct.Struct('!IQ')
# Bytes a sealed matrix adds to its CDR.
STATE_OVERHEAD = HEADER.size + _TIMES.size + TAG_BYTES
# The default largest datagram sent or taken: fits the smallest MTU IPv6 allows (1280) with
# IP and UDP headers and a tunnel's; QUIC's minimum for the same reason.
SAFE_DATAGRAM_BYTES = 1200
MAX_UDP_PAYLOAD = 65507
MIN_DATAGRAM_BYTES = 256  # A ``max_datagram_bytes`` below this would carry no matrix worth it.

# Causes of a refused datagram (FaultLog causes, counted by the link engine).
MALFORMED = 'datagram malformed'
TOO_LARGE = 'datagram too large'
UNKNOWN_CONNECTION = 'datagram of no current connection'
UNKNOWN_ADDRESS = 'datagram from an unknown address'
AUTHENTICATION = 'datagram failed authentication'
REPLAYED = 'datagram replayed or too old'
BEFORE_READY = 'datagram matrix before this side said READY'
BAD_MATRIX = 'datagram matrix malformed'
NOT_TAKEN = 'datagram matrix not taken'


class DatagramKind(enum.IntEnum):
    """The kinds of datagram."""

    STATE = 1
    PROBE = 2  # Empty: tells the acceptor the dialler's address (and keeps a NAT's mapping).


@dataclass(frozen=True)
class DatagramKey:
    """What seals one side's datagrams on one connection: a connection id and a 32-byte key."""

    connection_id: int
    key: bytes

    @classmethod
    def fresh(cls) -> DatagramKey:
        """Draw a new key and connection id from the system's random source."""
        return cls(secrets.randbits(64), secrets.token_bytes(KEY_BYTES))

    def __post_init__(self) -> None:
        """Refuse a key of the wrong length or an id outside uint64."""
        if len(self.key) != KEY_BYTES:
            raise DatagramRefused(MALFORMED, f'a datagram key has {KEY_BYTES} bytes, got '
                                  f'{len(self.key)}')
        if not 0 <= self.connection_id < 1 << 64:
            raise DatagramRefused(MALFORMED, f'connection id {self.connection_id} is not a '
                                  'uint64')


@dataclass(frozen=True)
class Opened:
    """A datagram that passed every check: its kind, counter and (STATE) contents.

    ``newest``: its counter is above every one taken of its kind before (not a datagram
    delayed behind a later one).
    """

    kind: DatagramKind
    counter: int
    send_ns: int = 0
    source_ns: int = 0
    payload: bytes = b''
    newest: bool = False


def connection_id_of(datagram: bytes) -> int:
    """Return the sender's connection id of a datagram (to find its opener); check its head."""
    if len(datagram) < HEADER.size + TAG_BYTES:
        raise DatagramRefused(MALFORMED, f'{len(datagram)} bytes, shorter than a header and '
                              'tag')
    version, _, connection_id, _ = HEADER.unpack_from(datagram)
    if version != DATAGRAM_VERSION:
        raise DatagramRefused(MALFORMED, f'version {version} (this bridge speaks '
                              f'{DATAGRAM_VERSION})')
    return int(connection_id)


class Sealer:
    """Seals one side's datagrams of one connection; not thread-safe (callers serialize)."""

    def __init__(self, key: DatagramKey) -> None:
        """Seal under ``key``."""
        self.key = key
        self._aead = ChaCha20Poly1305(key.key)
        self._probes = 0

    def seal_state(self, link_seq: int, send_ns: int, source_ns: int, payload: bytes) -> bytes:
        """Seal a matrix (``payload``: its CDR) numbered ``link_seq``."""
        return self._seal(DatagramKind.STATE, link_seq, _TIMES.pack(send_ns, source_ns) + payload)

    def seal_probe(self) -> bytes:
        """Seal the next probe."""
        self._probes += 1
        return self._seal(DatagramKind.PROBE, self._probes, b'')

    def _seal(self, kind: DatagramKind, counter: int, plaintext: bytes) -> bytes:
        header = HEADER.pack(DATAGRAM_VERSION, kind, self.key.connection_id, counter)
        return header + self._aead.encrypt(_NONCE.pack(kind, counter), plaintext, header)


class ReplayWindow:
    """Counters seen, as a sliding window of ``size`` below the highest (RFC 4303's check).

    ``check`` refuses a counter already taken or older than the window; ``take`` records one
    (only once its datagram is authenticated, so a forgery cannot move the window).
    """

    def __init__(self, size: int = 1024) -> None:
        """Remember the last ``size`` counters."""
        if size < 1:
            raise ValueError(f'replay window size {size} must be >= 1')
        self.size = size
        self.highest = -1
        self._seen = 0  # Bit i: counter highest - i taken.
        self._mask = (1 << size) - 1

    def check(self, counter: int) -> None:
        """Raise DatagramRefused (REPLAYED) if ``counter`` was taken or is behind the window."""
        if counter > self.highest:
            return
        behind = self.highest - counter
        if behind >= self.size:
            raise DatagramRefused(REPLAYED, f'counter {counter} is {behind} behind the newest '
                                  f'{self.highest}, outside the window of {self.size}')
        if self._seen >> behind & 1:
            raise DatagramRefused(REPLAYED, f'counter {counter} was already taken')

    def take(self, counter: int) -> None:
        """Record ``counter`` (checked) as taken."""
        if counter > self.highest:
            shift = counter - self.highest
            self._seen = (self._seen << shift | 1) & self._mask if shift < self.size else 1
            self.highest = counter
        else:
            self._seen |= 1 << (self.highest - counter)


class Opener:
    """Opens the datagrams the peer seals under ``key`` on one connection; one thread at a time."""

    def __init__(self, key: DatagramKey, max_bytes: int = SAFE_DATAGRAM_BYTES,
                 window: int = 1024) -> None:
        """Open datagrams of at most ``max_bytes`` sealed under ``key``."""
        self.key = key
        self.max_bytes = max_bytes
        self._aead = ChaCha20Poly1305(key.key)
        self._windows = {kind: ReplayWindow(window) for kind in DatagramKind}

    def unseal(self, datagram: bytes) -> Opened:
        """Check, authenticate and decrypt ``datagram``; raise DatagramRefused naming why not."""
        if len(datagram) > self.max_bytes:
            raise DatagramRefused(TOO_LARGE, f'{len(datagram)} bytes, over {self.max_bytes}')
        connection_id = connection_id_of(datagram)
        _, kind_value, _, counter = HEADER.unpack_from(datagram)
        if connection_id != self.key.connection_id:
            raise DatagramRefused(UNKNOWN_CONNECTION, f'connection id {connection_id:#x}')
        try:
            kind = DatagramKind(kind_value)
        except ValueError:
            raise DatagramRefused(MALFORMED, f'unknown kind {kind_value}') from None
        window = self._windows[kind]
        window.check(counter)
        header = bytes(datagram[:HEADER.size])
        try:
            plaintext = self._aead.decrypt(_NONCE.pack(kind, counter),
                                           bytes(datagram[HEADER.size:]), header)
        except InvalidTag:
            raise DatagramRefused(AUTHENTICATION, f'{kind.name} counter {counter}') from None
        newest = counter > window.highest
        if kind is DatagramKind.PROBE:
            if plaintext:
                raise DatagramRefused(MALFORMED, f'a PROBE carries {len(plaintext)} bytes')
            window.take(counter)
            return Opened(kind, counter, newest=newest)
        if len(plaintext) < _TIMES.size:
            raise DatagramRefused(MALFORMED, 'a STATE without its times')
        window.take(counter)
        send_ns, source_ns = _TIMES.unpack_from(plaintext)
        return Opened(kind, counter, send_ns, source_ns, plaintext[_TIMES.size:], newest)


class LatestValue:
    """The latest-value rule of one site: never deliver a matrix older than one delivered.

    ``admit`` takes a matrix's ``link_seq`` (one counter per sending session, kept across its
    reconnections): True if it is newer than every one admitted, else it is counted ``stale``.
    ``restart`` on a new session of the peer (its counter restarts).
    """

    def __init__(self) -> None:
        """Start with nothing delivered."""
        self.newest = -1
        self.stale = 0

    def admit(self, link_seq: int) -> bool:
        """Return True (and remember it) if ``link_seq`` is newer than every one admitted."""
        if link_seq <= self.newest:
            self.stale += 1
            return False
        self.newest = link_seq
        return True

    def restart(self) -> None:
        """Forget the newest: the peer's counter starts again."""
        self.newest = -1
