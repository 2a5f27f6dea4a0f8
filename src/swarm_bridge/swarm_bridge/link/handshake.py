"""Turning a fresh connection into an authenticated link: TLS, then the two hellos.

Pure module (no rclpy, no messages). With TLS, both sides present certificates of the same CA
(mutual authentication); then the dialler sends HELLO and the acceptor answers with its own
only if it accepts the dialler's, so a rejected dialler never believes it is linked. Each
side checks the other's magic, version, capabilities and site (the one dialled, or an allowed
peer), and that the peer's certificate names that site.
"""

from __future__ import annotations

from collections.abc import Mapping
import ssl
import time

from swarm_bridge import protocol
from swarm_bridge.certs import certificate_sites
from swarm_bridge.errors import LinkClosed, ProtocolError
from swarm_bridge.link.framing import Channel
from swarm_bridge.link.peer import Peer


def handshake(channel: Channel, own: protocol.Hello, tls: ssl.SSLContext | None,
              dialled: Peer | None, peers: Mapping[str, Peer], timeout_s: float,
              where: str) -> tuple[protocol.Hello, Peer]:
    """Authenticate ``channel`` and exchange hellos within ``timeout_s``.

    Args:
        channel: The fresh connection's channel (its socket connected, nothing sent yet).
        own: This bridge's hello.
        tls: The TLS context of this side (client when dialling), None for plain TCP.
        dialled: The peer this side dialled, None when it accepted the connection.
        peers: Every configured peer by name (an acceptor looks the hello's site up there).
        timeout_s: How long the TLS handshake and the hellos may take together, s.
        where: The peer's address, for messages.

    Returns:
        The peer's hello and the bookkeeping of the peer it proved to be.

    Raises:
        LinkClosed: TLS failed, the peer said nothing in time or refused the link.
        ProtocolError: The peer's hello is not acceptable (the message says why).
        OSError: The socket broke.

    """
    deadline = time.monotonic() + timeout_s
    if tls is not None:
        try:
            channel.secure(tls, dialled.name if dialled else None, deadline)
        except (ssl.SSLError, ssl.CertificateError, TimeoutError,
                ConnectionError, LinkClosed) as error:
            raise LinkClosed(f'TLS authentication failed with {where}: '
                             f'{error or "handshake timed out"}') from None
    own_frame = protocol.encode_hello(own)
    try:
        if dialled is not None:
            channel.send(own_frame)
            channel.flush(deadline)
        frame, _ = channel.read_frame(deadline)
    except TimeoutError:
        raise LinkClosed(f'{where} sent no hello within {timeout_s} s') from None
    sites = certificate_sites(channel.peer_certificate()) if tls is not None else None
    hello, peer = check_hello(frame, dialled, peers, sites)
    if dialled is None:
        channel.send(own_frame)
    channel.sock.settimeout(None)  # From now on the reader blocks; writes never do.
    return hello, peer


def check_hello(frame: protocol.Frame, dialled: Peer | None, peers: Mapping[str, Peer],
                certified_sites: set[str] | None) -> tuple[protocol.Hello, Peer]:
    """Check the peer's first frame; return its hello and the peer it is.

    ``certified_sites`` are the names the peer's verified TLS certificate vouches for (None on
    plain TCP: nothing to check). Raise LinkClosed if the frame is a bye, ProtocolError naming
    what is not acceptable.
    """
    if isinstance(frame, protocol.Bye):
        raise LinkClosed(f'peer refused the link: {frame.reason}')
    if not isinstance(frame, protocol.Hello):
        raise ProtocolError(f'expected HELLO, got {type(frame).__name__}')
    hello = frame
    missing = int(protocol.REQUIRED_CAPABILITIES) & ~hello.capabilities
    if missing:
        raise ProtocolError(f'peer lacks capabilities {protocol.Capability(missing)!r}')
    if dialled is not None:
        if hello.site != dialled.name:
            raise ProtocolError(
                f'dialled {dialled.name!r} but the peer says it is {hello.site!r}')
        peer = dialled
    else:
        candidate = peers.get(hello.site)
        if candidate is None or candidate.spec.dials:
            allowed = [p.name for p in peers.values() if not p.spec.dials]
            raise ProtocolError(
                f'site {hello.site!r} is not an allowed peer (allowed: {allowed})')
        peer = candidate
    if certified_sites is not None and hello.site not in certified_sites:
        raise ProtocolError(f'certificate is for {sorted(certified_sites)}, but the hello '
                            f'claims {hello.site!r}')
    if hello.max_frame_bytes < 1024:
        raise ProtocolError(f'peer announces max_frame_bytes {hello.max_frame_bytes}, below 1024')
    return hello, peer
