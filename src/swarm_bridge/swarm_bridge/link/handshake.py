"""Turning a fresh connection into an authenticated link: TLS, then the two hellos.

Pure module (no rclpy, no messages). With TLS, both sides present certificates of the same CA
(mutual authentication); then the dialler sends HELLO and the acceptor answers with its own
only if it accepts the dialler's, so a rejected dialler never believes it is linked. Each
side checks the other's magic, version, capabilities and site (the one dialled, or an allowed
peer), and that the peer's certificate names that site. ``Handshake`` does it a step at a time
without blocking (the acceptor's lobby runs many at once on one thread); ``handshake`` drives
one to its end for a dialler.
"""

from __future__ import annotations

from collections.abc import Mapping
import select
import ssl
import time

from swarm_bridge import protocol
from swarm_bridge.certs import certificate_sites
from swarm_bridge.errors import LinkClosed, ProtocolError
from swarm_bridge.link.framing import Channel, remaining
from swarm_bridge.link.peer import Peer

# What may come before the handshake ends: a hello; a dialler may be refused with a bye.
ACCEPTOR_KINDS = frozenset({protocol.FrameKind.HELLO})
DIALLER_KINDS = frozenset({protocol.FrameKind.HELLO, protocol.FrameKind.BYE})


class Handshake:
    """One fresh connection's way to an authenticated, named peer, a step at a time.

    Nothing blocks: the owner calls ``begin`` once, then ``advance`` whenever the socket is
    readable (and ``channel.write_pending`` when it is writable), until ``advance`` returns the
    peer's hello and the peer it proved to be. An acceptor then decides whether to take the
    link and, if so, answers with ``reply``. Before that, nothing but a hello (a dialler: or a
    bye) is decoded, and nothing longer than one is read (``Channel.take_handshake_frame``).
    """

    def __init__(self, channel: Channel, own: protocol.Hello, tls: ssl.SSLContext | None,
                 dialled: Peer | None, peers: Mapping[str, Peer], where: str) -> None:
        """Prepare the handshake of ``channel`` (connected, nothing sent yet).

        Args:
            channel: The fresh connection's channel.
            own: This bridge's hello.
            tls: The TLS context of this side (client when dialling), None for plain TCP.
            dialled: The peer this side dialled, None when it accepted the connection.
            peers: Every configured peer by name (an acceptor looks the hello's site up there).
            where: The peer's address, for messages.

        """
        self.channel = channel
        self.tls = tls
        self.dialled = dialled
        self.peers = peers
        self.where = where
        self._own_frame = protocol.encode_hello(own)
        self._kinds = DIALLER_KINDS if dialled is not None else ACCEPTOR_KINDS
        self.tls_done = tls is None

    def begin(self) -> None:
        """Start: a dialler opens TLS (or, plain, sends its hello); an acceptor waits."""
        if self.tls is not None:
            try:
                self.tls_done = self.channel.start_tls(
                    self.tls, self.dialled.name if self.dialled else None)
            except (ssl.SSLError, ssl.CertificateError) as error:
                raise LinkClosed(f'TLS authentication failed: {error}') from None
        if self.tls_done and self.dialled is not None:
            self.channel.send(self._own_frame)

    def advance(self) -> tuple[protocol.Hello, Peer] | None:
        """Take what the socket holds and go on; return the hello and peer once checked.

        Raises:
            LinkClosed: The peer closed, failed TLS or refused the link.
            ProtocolError: The peer's first frame is not an acceptable hello (the message says
                why; a frame of another kind is refused on its head, never decoded).
            OSError: The socket broke.

        """
        channel = self.channel
        channel.receive_nowait()
        if not self.tls_done:
            try:
                self.tls_done = channel.continue_tls()
            except (ssl.SSLError, ssl.CertificateError) as error:
                raise LinkClosed(f'TLS authentication failed: {error}') from None
            if not self.tls_done:
                return None
            if self.dialled is not None:
                channel.send(self._own_frame)
        frame = channel.take_handshake_frame(self._kinds)
        if frame is None:
            return None
        sites = certificate_sites(channel.peer_certificate()) if self.tls is not None else None
        return check_hello(frame, self.dialled, self.peers, sites)

    def reply(self) -> None:
        """Acceptor: answer an accepted hello with this bridge's own."""
        self.channel.send(self._own_frame)

    def timeout_message(self, timeout_s: float) -> str:
        """Why the handshake ended unfinished after ``timeout_s``."""
        if not self.tls_done:
            return f'TLS authentication failed: handshake not finished within {timeout_s:.3g} s'
        return f'sent no hello within {timeout_s:.3g} s'


def handshake(channel: Channel, own: protocol.Hello, tls: ssl.SSLContext | None,
              dialled: Peer, peers: Mapping[str, Peer], timeout_s: float,
              where: str) -> tuple[protocol.Hello, Peer]:
    """Dialler: authenticate ``channel`` and exchange hellos within ``timeout_s`` (blocking).

    Returns:
        The peer's hello and the bookkeeping of the peer it proved to be.

    Raises:
        LinkClosed: TLS failed, the peer said nothing in time or refused the link.
        ProtocolError: The peer's hello is not acceptable (the message says why).
        OSError: The socket broke.

    """
    deadline = time.monotonic() + timeout_s
    steps = Handshake(channel, own, tls, dialled, peers, where)
    poller = select.poll()
    poller.register(channel.sock, select.POLLIN)
    try:
        steps.begin()
        while True:
            channel.flush(deadline)
            if poller.poll(remaining(deadline) * 1000.0):
                found = steps.advance()
                if found is not None:
                    return found
    except TimeoutError:
        raise LinkClosed(f'{where} {steps.timeout_message(timeout_s)}') from None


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
