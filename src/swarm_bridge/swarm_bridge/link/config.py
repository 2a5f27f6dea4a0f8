"""What a link engine is told: this site, its peers, TLS files, timings, buffer sizes.

Pure module (no rclpy, no messages).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import re

from swarm_bridge import protocol
from swarm_bridge.certs import SITE_NAME, TlsFiles
from swarm_bridge.errors import LinkError
from swarm_bridge.link.sealing import MAX_UDP_PAYLOAD, MIN_DATAGRAM_BYTES, SAFE_DATAGRAM_BYTES
from swarm_bridge.link.timeouts import LinkTimeouts

_PEER_SPEC = re.compile(rf'^(?P<name>{SITE_NAME.pattern.strip("^$")})'
                        r'(@(?P<host>\[[^\]]+\]|[^:@\[\]]+):(?P<port>\d{1,5}))?$')


@dataclass(frozen=True)
class PeerSpec:
    """A peer site: ``name`` alone (it dials us) or ``name@host:port`` (we dial it)."""

    name: str
    host: str | None = None
    port: int | None = None

    @property
    def dials(self) -> bool:
        """True when this bridge connects to the peer (client role for this link)."""
        return self.host is not None

    @classmethod
    def parse(cls, text: str) -> PeerSpec:
        """Parse ``name`` or ``name@host:port``; raise LinkError naming the problem."""
        match = _PEER_SPEC.match(text.strip())
        if match is None:
            raise LinkError(
                f'peer {text!r} is neither "name" nor "name@host:port" (names: lower case, '
                'digits, underscore, starting with a letter)')
        if match['host'] is None:
            return cls(match['name'])
        port = int(match['port'])
        if not 1 <= port <= 65535:
            raise LinkError(f'peer {text!r}: port {port} is outside 1..65535')
        return cls(match['name'], match['host'].strip('[]'), port)


def parse_peers(texts: Sequence[str]) -> tuple[PeerSpec, ...]:
    """Parse the ``peers`` parameter; raise LinkError naming the first bad entry."""
    return tuple(PeerSpec.parse(text) for text in texts if text.strip())


@dataclass(frozen=True)
class LinkConfig:
    """Everything the engine needs; times in seconds.

    ``listen_port`` None: do not listen (pure client); 0: any free port (tests). ``tls`` None
    disables TLS (plain TCP, only on explicit request). ``pre_handshake_timeout_s`` and the
    ``max_pending_*`` bound the connections not yet authenticated (``swarm_bridge.link.lobby``).
    ``dead_timeout_s``, ``connect_timeout_s`` and ``handshake_timeout_s`` are floors, the
    ``*_max_s`` ceilings and ``connect_timeout_initial_s`` the first contact's value of the
    timeouts that follow the path's round trip (``timeouts``, ``swarm_bridge.link.timeouts``);
    a floor above its ceiling wins, so a configuration of the former fixed timeouts keeps them
    as its minimum. ``datagrams``: matrices as sealed UDP datagrams on every link whose peer
    has them too (``swarm_bridge.link.datagrams``), each at most ``max_datagram_bytes``.
    """

    site: str
    peers: tuple[PeerSpec, ...]
    tls: TlsFiles | None
    listen_host: str = '0.0.0.0'
    listen_port: int | None = None
    heartbeat_period_s: float = 0.1
    dead_timeout_s: float = 1.0
    dead_timeout_max_s: float = 10.0
    connect_timeout_s: float = 0.5
    connect_timeout_initial_s: float = 2.0
    connect_timeout_max_s: float = 4.0
    handshake_timeout_s: float = 2.0
    handshake_timeout_max_s: float = 10.0
    pre_handshake_timeout_s: float = 0.5
    max_pending_connections: int = 64
    max_pending_per_source: int = 8
    backoff_initial_s: float = 0.05
    backoff_max_s: float = 0.5
    send_queue_size: int = 100
    receive_queue_size: int = 100
    max_frame_bytes: int = protocol.DEFAULT_MAX_FRAME_BYTES
    delay_window: int = 1000
    datagrams: bool = False
    max_datagram_bytes: int = SAFE_DATAGRAM_BYTES

    @property
    def timeouts(self) -> LinkTimeouts:
        """The round-trip-following timeouts these floors and ceilings make."""
        return LinkTimeouts(
            heartbeat_period_s=self.heartbeat_period_s,
            connect_floor_s=self.connect_timeout_s,
            connect_initial_s=self.connect_timeout_initial_s,
            connect_ceiling_s=self.connect_timeout_max_s,
            handshake_floor_s=self.handshake_timeout_s,
            handshake_ceiling_s=self.handshake_timeout_max_s,
            dead_floor_s=self.dead_timeout_s, dead_ceiling_s=self.dead_timeout_max_s)

    def check(self) -> None:
        """Raise LinkError naming the first inconsistent setting."""
        if not SITE_NAME.match(self.site):
            raise LinkError(f'site {self.site!r} must match {SITE_NAME.pattern} (the name '
                            'in its certificate and its hello)')
        names = [peer.name for peer in self.peers]
        if self.site in names:
            raise LinkError(f'site {self.site!r} lists itself as a peer')
        if len(set(names)) != len(names):
            raise LinkError(f'peer names repeat: {names}')
        if not self.peers:
            raise LinkError('no peer configured')
        if self.listen_port is None and not all(peer.dials for peer in self.peers):
            accepting = [peer.name for peer in self.peers if not peer.dials]
            raise LinkError(f'peers {accepting} have no address to dial and the bridge does '
                            'not listen (role client): give them as name@host:port')
        if self.dead_timeout_s <= 2 * self.heartbeat_period_s:
            raise LinkError(f'dead_timeout_s {self.dead_timeout_s} must exceed two heartbeat '
                            f'periods ({self.heartbeat_period_s} s)')
        if self.backoff_max_s < self.backoff_initial_s:
            raise LinkError('backoff_max_s is below backoff_initial_s')
        if self.pre_handshake_timeout_s > self.handshake_timeout_s:
            raise LinkError(f'pre_handshake_timeout_s {self.pre_handshake_timeout_s} exceeds '
                            f'handshake_timeout_s {self.handshake_timeout_s}')
        if not 1 <= self.max_pending_per_source <= self.max_pending_connections:
            raise LinkError(f'max_pending_per_source {self.max_pending_per_source} must be '
                            f'1..max_pending_connections ({self.max_pending_connections})')
        if self.max_frame_bytes < 1024:
            raise LinkError(f'max_frame_bytes {self.max_frame_bytes} is below 1024')
        if self.datagrams and self.tls is None:
            raise LinkError('datagrams need TLS: their keys travel over the TLS link')
        if not MIN_DATAGRAM_BYTES <= self.max_datagram_bytes <= MAX_UDP_PAYLOAD:
            raise LinkError(f'max_datagram_bytes {self.max_datagram_bytes} is outside '
                            f'{MIN_DATAGRAM_BYTES}..{MAX_UDP_PAYLOAD}')
