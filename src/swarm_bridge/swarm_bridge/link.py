"""The network side of the bridge: TLS/TCP links to peer sites, on plain threads.

Pure module (no rclpy, no messages). The ROS node hands matrices to ``LinkEngine.submit``,
which encrypts and writes them on the calling thread whenever the socket takes them at once
(the usual case) and otherwise leaves them queued for the link's housekeeping thread; it
never blocks. Each connection's reader thread reads, decrypts and decodes frames and calls
``on_receive`` after each matrix. So a matrix crosses no thread hand-off inside the bridge:
each hand-off is a wake-up, 0.1-0.3 ms on an idle machine, and the asyncio design this
replaced had two per matrix (ROS thread to event loop, loop to republisher) plus its Python
TLS layer.

TLS runs on ``ssl.SSLObject`` over memory buffers, every use of it under the connection's
lock, so the reader and the writers never touch the TLS state at the same time (OpenSSL does
not allow that); socket reads happen outside the lock, writes are non-blocking
(``MSG_DONTWAIT``). The engine listens for peers (server role) and/or dials them (client
role), handshakes, sends heartbeats that double as clock echoes, declares a link dead when no
frame arrives within ``dead_timeout_s`` and redials with a capped backoff. See the package
README for the protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import contextlib
from dataclasses import dataclass, field
import logging
import random
import re
import select
import socket
import ssl
import threading
import time
from typing import Any, NoReturn

from swarm_bridge import protocol
from swarm_bridge.accounting import (AccountingError, ClockOffsetEstimator, DelaySummary,
                                     DelayWindow, DropOldestQueue, SequenceTracker)
from swarm_bridge.certs import certificate_sites, client_context, server_context, TlsFiles
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import SiteStates

LOGGER = logging.getLogger('swarm_bridge.link')
_PEER_SPEC = re.compile(r'^(?P<name>[a-z][a-z0-9_]{0,31})(@(?P<host>\[[^\]]+\]|[^:@\[\]]+)'
                        r':(?P<port>\d{1,5}))?$')
_OUTSTANDING_ECHOES = 64
# Echoes sent back to back when a link comes up; READY waits for all their replies so that
# the first states already get the best of several offset samples.
INITIAL_ECHOES = 4


class LinkError(Exception):
    """The engine cannot run as configured (bad peer spec, port in use, ...)."""


class LinkClosed(Exception):
    """A connection ended; the message says why (peer's bye, dead path, rejection)."""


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


@dataclass(frozen=True)
class LinkConfig:
    """Everything the engine needs; times in seconds.

    ``listen_port`` None: do not listen (pure client); 0: any free port (tests). ``tls`` None
    disables TLS (plain TCP, only on explicit request).
    """

    site: str
    peers: tuple[PeerSpec, ...]
    tls: TlsFiles | None
    listen_host: str = '0.0.0.0'
    listen_port: int | None = None
    heartbeat_period_s: float = 0.1
    dead_timeout_s: float = 1.0
    connect_timeout_s: float = 0.5
    handshake_timeout_s: float = 2.0
    backoff_initial_s: float = 0.05
    backoff_max_s: float = 0.5
    send_queue_size: int = 100
    receive_queue_size: int = 100
    max_frame_bytes: int = protocol.DEFAULT_MAX_FRAME_BYTES
    delay_window: int = 1000

    def check(self) -> None:
        """Raise LinkError naming the first inconsistent setting."""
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
        if self.max_frame_bytes < 1024:
            raise LinkError(f'max_frame_bytes {self.max_frame_bytes} is below 1024')


@dataclass(frozen=True)
class Outgoing:
    """A local matrix (serialized StateMatrix and its layout) waiting for one peer's link."""

    link_seq: int
    source_ns: int
    payload: bytes
    layout: cdr.Layout


@dataclass(frozen=True)
class Received:
    """A peer's matrix as received, with its timing (ns: wall clocks; s: corrected).

    ``payload`` is the serialized StateMatrix as the peer's site published it (validated),
    ``layout`` its scalar fields; ``states`` parses it into arrays (not for the hot path).
    """

    peer: str
    payload: bytes
    layout: cdr.Layout
    link_seq: int
    send_ns: int
    recv_ns: int
    source_ns: int
    delay_s: float
    rtt_s: float
    clock_offset_s: float
    connected_epoch: int

    @property
    def states(self) -> SiteStates:
        """The matrix as arrays, parsed from ``payload`` on each call."""
        return cdr.parse(self.payload)


@dataclass(frozen=True)
class LinkSnapshot:
    """Counters and estimates of one link at one instant (LinkStats fields)."""

    peer: str
    connected: bool
    sent: int
    received: int
    lost: int
    duplicates: int
    reordered: int
    dropped_overflow: int
    oversize: int
    connects: int
    delay: DelaySummary
    rtt_s: float
    clock_offset_s: float


@dataclass
class _Peer:
    spec: PeerSpec
    queue: DropOldestQueue[Outgoing]
    delays: DelayWindow
    lock: threading.Lock = field(default_factory=threading.Lock)
    sequence: SequenceTracker = field(default_factory=SequenceTracker)
    clock: ClockOffsetEstimator = field(default_factory=ClockOffsetEstimator)
    next_seq: int = 0
    sent: int = 0
    connects: int = 0
    inbound_dropped: int = 0
    oversize: int = 0
    remote_session: int | None = None
    connection: _Connection | None = None
    last_failure: str = ''

    @property
    def name(self) -> str:
        return self.spec.name


def _tune_socket(sock: socket.socket, dead_timeout_s: float) -> None:
    """No Nagle (one frame, one segment, now); let the kernel give up on a silent path too."""
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for option, value in (('TCP_KEEPIDLE', 1), ('TCP_KEEPINTVL', 1), ('TCP_KEEPCNT', 3),
                          ('TCP_USER_TIMEOUT', max(1000, int(2000 * dead_timeout_s)))):
        if hasattr(socket, option):
            sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, option), value)


def _remaining(deadline: float) -> float:
    left = deadline - time.monotonic()
    if left <= 0:
        raise TimeoutError('timed out')
    return left


class _Channel:
    """Frames over one connected socket, TLS or plain; safe for one reader and many writers.

    ``send`` never blocks: what the socket does not take at once stays in ``pending`` until
    ``write_pending`` (called by the connection's housekeeping thread when the socket is
    writable). ``lock`` (re-entrant) guards the TLS object, ``pending`` and the socket's
    writes; callers may hold it around several sends to keep their frames in order.
    """

    _READ_SIZE = 65536

    def __init__(self, sock: socket.socket, max_frame_bytes: int,
                 clock_ns: Callable[[], int]) -> None:
        self.sock = sock
        self.clock_ns = clock_ns
        self.max_frame_bytes = max_frame_bytes
        self.lock = threading.RLock()
        self.pending = bytearray()
        self._tls: ssl.SSLObject | None = None
        self._incoming = ssl.MemoryBIO()
        self._outgoing = ssl.MemoryBIO()
        self._frames = bytearray()
        self._read_buffer = bytearray(self._READ_SIZE)
        self._arrived_ns = 0
        self._shut = False

    def secure(self, context: ssl.SSLContext, server_hostname: str | None,
               deadline: float) -> None:
        """Run the TLS handshake (blocking, until ``deadline``); raise ssl or OS errors."""
        tls = context.wrap_bio(self._incoming, self._outgoing,
                               server_side=server_hostname is None,
                               server_hostname=server_hostname)
        while True:
            try:
                tls.do_handshake()
                break
            except ssl.SSLWantReadError:
                self._send_blocking(self._outgoing.read(), deadline)
                self._incoming.write(self._receive_raw(deadline))
            except ssl.SSLError:
                # Let the peer see the alert (unknown CA, bad certificate) before we close.
                with contextlib.suppress(OSError):
                    self._send_blocking(self._outgoing.read(), time.monotonic() + 0.2)
                raise
        self._send_blocking(self._outgoing.read(), deadline)
        self._tls = tls

    def peer_certificate(self) -> dict[str, Any] | None:
        """Return the peer's certificate as ``ssl.SSLSocket.getpeercert`` does; None if plain."""
        return self._tls.getpeercert() if self._tls is not None else None

    def read_frame(self, deadline: float | None = None) -> tuple[protocol.Frame, int]:
        """Read one whole frame and the wall-clock ns its last bytes arrived.

        Raise ProtocolError if the frame is bad, LinkClosed at the end of the stream,
        TimeoutError past ``deadline`` (None: block until a frame or a ``shutdown``).
        """
        prefix = protocol.PREFIX.size
        while True:
            if len(self._frames) >= prefix:
                end = prefix + protocol.frame_length(bytes(self._frames[:prefix]),
                                                     self.max_frame_bytes)
                if len(self._frames) >= end:
                    payload = bytes(self._frames[prefix:end])
                    del self._frames[:end]
                    return protocol.decode(payload), self._arrived_ns
            tls = self._tls
            if tls is None:
                self._frames += self._receive_raw(deadline)
                continue
            with self.lock:
                # Records already read (several arrived in one chunk); most often none, and
                # asking OpenSSL would cost an exception.
                data = (self._decrypt(tls) if self._incoming.pending or tls.pending()
                        else b'')
            if not data:
                chunk = self._receive_raw(deadline)
                with self.lock:
                    self._incoming.write(chunk)
                    data = self._decrypt(tls)
            self._frames += data

    def _receive_raw(self, deadline: float | None) -> memoryview:
        """One blocking socket read (bounded by ``deadline`` when given); stamps its arrival."""
        if deadline is not None:
            self.sock.settimeout(_remaining(deadline))
        count = self.sock.recv_into(self._read_buffer)
        self._arrived_ns = self.clock_ns()
        if count == 0:
            raise LinkClosed('connection closed by the peer')
        return memoryview(self._read_buffer)[:count]

    def _decrypt(self, tls: ssl.SSLObject) -> bytes:
        # Caller holds the lock. Stops when the buffers are empty rather than on the
        # SSLWantReadError that reading past them raises: the usual chunk is one record.
        chunks = []
        while True:
            try:
                chunk = tls.read(self._READ_SIZE)
            except ssl.SSLWantReadError:
                break
            except ssl.SSLZeroReturnError:
                raise LinkClosed('the peer closed the TLS session') from None
            except ssl.SSLError as error:
                raise protocol.ProtocolError(f'TLS record rejected: {error}') from None
            if not chunk:
                raise LinkClosed('connection closed by the peer')
            chunks.append(chunk)
            if not self._incoming.pending and not tls.pending():
                break
        if self._outgoing.pending:  # TLS's own messages (key updates, alerts).
            self._write(self._outgoing.read())
        return b''.join(chunks)

    def send(self, frame: bytes) -> None:
        """Encrypt and write ``frame`` now, or keep what the socket does not take; no blocking."""
        with self.lock:
            if self._tls is not None:
                self._tls.write(frame)
                frame = self._outgoing.read()
            self._write(frame)

    def _write(self, data: bytes) -> None:
        # Caller holds the lock. Bytes already waiting go first: order is the stream's.
        if self.pending:
            self.pending += data
            return
        try:
            sent = self.sock.send(data, socket.MSG_DONTWAIT)
        except BlockingIOError:
            sent = 0
        if sent < len(data):
            self.pending += memoryview(data)[sent:]

    def write_pending(self) -> None:
        """Write as much of ``pending`` as the socket takes now."""
        with self.lock:
            if not self.pending:
                return
            try:
                sent = self.sock.send(self.pending, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            del self.pending[:sent]

    def wait_writable(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for room in the socket's send buffer."""
        poller = select.poll()
        poller.register(self.sock, select.POLLOUT)
        return bool(poller.poll(timeout_s * 1000.0))

    def flush(self, deadline: float) -> None:
        """Block until ``pending`` is written (handshake, bye); raise TimeoutError past it."""
        while self.pending:
            if self.wait_writable(_remaining(deadline)):
                self.write_pending()

    def _send_blocking(self, data: bytes, deadline: float) -> None:
        if data:
            with self.lock:
                self._write(data)
        self.flush(deadline)

    def shutdown(self) -> None:
        """Wake a blocked reader and stop the connection (from any thread)."""
        if not self._shut:
            self._shut = True
            with contextlib.suppress(OSError):
                self.sock.shutdown(socket.SHUT_RDWR)


class _Connection:
    """One established connection to a peer, after the hellos.

    ``run`` (the establishing thread) reads frames until the link ends; a housekeeping thread
    sends heartbeats, writes what the socket could not take at once and declares the link
    dead when the peer goes silent.
    """

    def __init__(self, engine: LinkEngine, peer: _Peer, channel: _Channel, epoch: int,
                 peer_max_frame_bytes: int) -> None:
        self.engine = engine
        self.peer = peer
        self.channel = channel
        self.epoch = epoch
        self.peer_max_frame_bytes = peer_max_frame_bytes
        self.peer_ready = False
        self.ready_sent = False
        self.last_rx = time.monotonic()
        self.echo_id = 0
        self.echo_replies = 0
        self.outstanding: dict[int, int] = {}
        self.closed_reason = ''
        self._wake = threading.Event()
        self._closed = threading.Event()

    def run(self) -> str:
        """Serve the link until it ends; return why it ended (raise on a protocol error)."""
        housekeeper = threading.Thread(target=self._housekeep, daemon=True,
                                       name=f'swarm_bridge_link_{self.peer.name}')
        housekeeper.start()
        try:
            self._read_loop()  # Returns only by raising.
        except (LinkClosed, OSError, protocol.ProtocolError) as error:
            if self.closed_reason:  # Ended on purpose (dead path, replaced, stopping).
                return self.closed_reason
            if isinstance(error, LinkClosed):
                return str(error)
            raise
        finally:
            self._closed.set()
            self._wake.set()
            housekeeper.join()

    def close(self, reason: str) -> None:
        """End the link from outside (replaced by a newer connection, engine stopping)."""
        if not self.closed_reason:
            self.closed_reason = reason
        with contextlib.suppress(OSError):
            self.channel.send(protocol.encode_bye(reason))
            self.channel.flush(time.monotonic() + 0.2)
        self.channel.shutdown()

    def flush_states(self) -> None:
        """Write every queued matrix now if the peer is ready and the socket is free."""
        peer, engine, channel = self.peer, self.engine, self.channel
        if not self.peer_ready or self._closed.is_set():
            return
        with channel.lock:
            if channel.pending:
                return  # The housekeeper writes the backlog first, then the queue.
            for item in peer.queue.drain():
                # One write per frame: with TCP_NODELAY it leaves at once, in one segment.
                frame = protocol.encode_state(item.link_seq, engine.clock_ns(),
                                              item.source_ns, item.payload)
                if len(frame) - protocol.PREFIX.size > self.peer_max_frame_bytes:
                    peer.oversize += 1
                    if peer.oversize == 1 or peer.oversize % 100 == 0:  # Not 50 lines/s.
                        LOGGER.error(
                            'link %s: matrix seq %d (%d robots) is a %d-byte frame, over the '
                            "peer's max_frame_bytes %d: not sent (%d so far)", peer.name,
                            item.layout.seq, item.layout.count, len(frame),
                            self.peer_max_frame_bytes, peer.oversize)
                    continue
                channel.send(frame)
                peer.sent += 1
            backlog = bool(channel.pending)
        if backlog:
            self._wake.set()

    def _read_loop(self) -> NoReturn:
        engine, channel = self.engine, self.channel
        while True:
            frame, recv_ns = channel.read_frame()
            self.last_rx = time.monotonic()
            if isinstance(frame, protocol.StateFrame):
                self._on_state(frame, recv_ns)
            elif isinstance(frame, protocol.EchoRequest):
                channel.send(protocol.encode_echo_reply(protocol.EchoReply(
                    frame.echo_id, frame.t1_ns, recv_ns, engine.clock_ns())))
            elif isinstance(frame, protocol.EchoReply):
                self._on_echo_reply(frame, recv_ns)
            elif isinstance(frame, protocol.Ready):
                self.peer_ready = True
                self.flush_states()
            elif isinstance(frame, protocol.Bye):
                raise LinkClosed(f'peer said bye: {frame.reason}')
            else:
                raise protocol.ProtocolError('HELLO after the handshake')
            if channel.pending:
                self._wake.set()

    def _on_state(self, frame: protocol.StateFrame, recv_ns: int) -> None:
        peer = self.peer
        if not self.ready_sent:
            raise protocol.ProtocolError('STATE before this side said READY')
        if frame.layout.site != peer.name:
            raise protocol.ProtocolError(
                f'STATE of site {frame.layout.site!r} on the link of {peer.name!r}: a bridge '
                'sends only its own site')
        offset_s = peer.clock.offset_s
        delay_s = (recv_ns - frame.send_ns) * 1e-9 + offset_s
        received = Received(
            peer=peer.name, payload=frame.payload, layout=frame.layout, link_seq=frame.link_seq,
            send_ns=frame.send_ns, recv_ns=recv_ns, source_ns=frame.source_ns,
            delay_s=delay_s, rtt_s=peer.clock.rtt_s, clock_offset_s=offset_s,
            connected_epoch=self.epoch)
        dropped = self.engine.inbound.put(received)
        self.engine.on_receive()
        # The statistics after the republication, which they would only delay.
        if dropped is not None:
            self.engine.peer(dropped.peer).inbound_dropped += 1
        with peer.lock:
            peer.sequence.add(frame.link_seq)
            peer.delays.add(delay_s)

    def _on_echo_reply(self, frame: protocol.EchoReply, recv_ns: int) -> None:
        sent_ns = self.outstanding.pop(frame.echo_id, None)
        if sent_ns is None:
            LOGGER.debug('link %s: echo %d answered late, ignored', self.peer.name,
                         frame.echo_id)
            return
        if sent_ns != frame.t1_ns:
            raise protocol.ProtocolError(
                f'echo {frame.echo_id} came back with t1 {frame.t1_ns}, sent {sent_ns}')
        try:
            with self.peer.lock:
                self.peer.clock.add(frame.t1_ns, frame.t2_ns, frame.t3_ns, recv_ns)
        except AccountingError as error:
            raise protocol.ProtocolError(f'echo {frame.echo_id}: {error}') from None
        self.echo_replies += 1
        if not self.ready_sent and self.echo_replies >= INITIAL_ECHOES:
            self.ready_sent = True
            self.channel.send(protocol.encode_ready())

    def _send_echo(self) -> None:
        with self.channel.lock:  # Id, stamp and write together: replies match in order.
            self.echo_id = (self.echo_id + 1) & 0xFFFFFFFF
            t1_ns = self.engine.clock_ns()
            self.outstanding[self.echo_id] = t1_ns
            while len(self.outstanding) > _OUTSTANDING_ECHOES:
                del self.outstanding[next(iter(self.outstanding))]
            self.channel.send(protocol.encode_echo_request(
                protocol.EchoRequest(self.echo_id, t1_ns)))

    def _housekeep(self) -> None:
        try:
            self._keep_house()
        except OSError as error:  # The socket broke: stop it, the reader ends the link.
            LOGGER.debug('link %s: write failed: %s', self.peer.name, error)
            self.channel.shutdown()

    def _keep_house(self) -> None:
        config, channel = self.engine.config, self.channel
        for _ in range(INITIAL_ECHOES - 1):
            self._send_echo()  # Back to back, each its own write, each timed on its own.
        next_beat = time.monotonic()
        while not self._closed.is_set():
            now = time.monotonic()
            silent_s = now - self.last_rx
            if silent_s > config.dead_timeout_s:
                self.closed_reason = (f'no frame for {silent_s:.2f} s (dead_timeout_s '
                                      f'{config.dead_timeout_s}): path is dead')
                channel.shutdown()
                return
            if now >= next_beat:
                self._send_echo()
                next_beat = now + config.heartbeat_period_s
            timeout = max(0.0, min(next_beat, self.last_rx + config.dead_timeout_s)
                          - time.monotonic())
            if channel.pending:
                if channel.wait_writable(timeout):
                    channel.write_pending()
                    self.flush_states()
            else:
                self._wake.wait(timeout)
                self._wake.clear()


class LinkEngine:
    """All links of one bridge, each served by threads of its own.

    ``submit`` and ``snapshot`` may be called from any thread; ``on_receive`` is called on a
    connection's reader thread after each received matrix is put on ``inbound`` (it must
    not block for long: it delays that link's next frame).
    """

    # Connections still in their TLS handshake or hello at once; more are refused, so that
    # a flood of idle connections cannot make the bridge start a thread for each.
    MAX_HANDSHAKING = 16

    def __init__(self, config: LinkConfig, on_receive: Callable[[], None],
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        """Check ``config`` and prepare TLS; raise LinkError or CertificateError if bad."""
        config.check()
        self.config = config
        self.on_receive = on_receive
        self.clock_ns = clock_ns
        self.session_id = random.getrandbits(64)
        self.inbound: DropOldestQueue[Received] = DropOldestQueue(config.receive_queue_size)
        self._peers = {
            spec.name: _Peer(spec=spec, queue=DropOldestQueue(config.send_queue_size),
                             delays=DelayWindow(config.delay_window))
            for spec in config.peers}
        self._server_tls = server_context(config.tls) if config.tls else None
        self._client_tls = client_context(config.tls) if config.tls else None
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._channels: set[_Channel] = set()  # Every open connection, handshaking or not.
        self._threads_lock = threading.Lock()
        self._handshaking = threading.BoundedSemaphore(self.MAX_HANDSHAKING)
        self._listener: socket.socket | None = None
        self.bound_port: int | None = None

    @property
    def peer_names(self) -> list[str]:
        """Configured peers, in configuration order."""
        return list(self._peers)

    def peer(self, name: str) -> _Peer:
        """Return the bookkeeping of peer ``name``."""
        return self._peers[name]

    def start(self) -> None:
        """Listen (server role) and start dialling; raise LinkError if it cannot listen."""
        config = self.config
        if config.listen_port is not None:
            try:
                listener = socket.create_server((config.listen_host, config.listen_port),
                                                family=_family(config.listen_host),
                                                reuse_port=False, backlog=16)
            except OSError as error:
                raise LinkError(f'cannot listen on {config.listen_host}:'
                                f'{config.listen_port}: {error}') from None
            self._listener = listener
            self.bound_port = listener.getsockname()[1]
            LOGGER.info('site %s listening on %s:%d (%s)', config.site, config.listen_host,
                        self.bound_port,
                        'TLS, mutual authentication' if self._server_tls else 'PLAIN TCP')
            self._spawn('swarm_bridge_accept', self._accept_loop)
        for peer in self._peers.values():
            if peer.spec.dials:
                self._spawn(f'swarm_bridge_dial_{peer.name}', self._dial_loop, peer)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close every connection and end every thread (bounded by ``timeout_s``)."""
        self._stopping.set()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.shutdown(socket.SHUT_RDWR)
        for peer in self._peers.values():
            connection = peer.connection
            if connection is not None:
                connection.close('bridge shutting down')
        with self._threads_lock:
            threads = list(self._threads)
            channels = list(self._channels)
        for channel in channels:  # Those still handshaking end now too.
            channel.shutdown()
        deadline = time.monotonic() + timeout_s
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        if self._listener is not None:
            self._listener.close()
        alive = [thread.name for thread in threads if thread.is_alive()]
        if alive:
            LOGGER.error('link threads still running after %.1f s: %s', timeout_s, alive)

    def submit(self, states: SiteStates, source_ns: int) -> None:
        """Serialize ``states`` and ``submit_serialized`` them (tests, tools)."""
        payload = cdr.serialize(states)
        self.submit_serialized(payload, cdr.layout(payload), source_ns)

    def submit_serialized(self, payload: bytes, layout: cdr.Layout, source_ns: int) -> None:
        """Queue a serialized local matrix for every peer once linked and write it; no blocking.

        ``payload`` must be a validated serialized StateMatrix (``cdr.check``) and ``layout``
        its layout. A full queue drops its oldest matrix. A peer never connected yet gets
        nothing; once it has been, matrices queue for it through outages and any that never
        reach it show as sequence gaps on its side.
        """
        for peer in self._peers.values():
            if peer.connects == 0:
                continue  # No link yet: nothing is owed to it (see README, "Loss").
            with peer.lock:
                seq = peer.next_seq
                peer.next_seq += 1
            peer.queue.put(Outgoing(seq, source_ns, payload, layout))
            connection = peer.connection
            if connection is not None:
                try:
                    connection.flush_states()
                except OSError as error:  # A broken socket: its reader sees it and ends.
                    LOGGER.debug('link %s: write failed: %s', peer.name, error)

    def snapshot(self) -> list[LinkSnapshot]:
        """Return the counters and estimates of every link, in configuration order."""
        snapshots = []
        for peer in self._peers.values():
            with peer.lock:
                delay = peer.delays.summary()
                rtt_s, offset_s = peer.clock.rtt_s, peer.clock.offset_s
                sequence = peer.sequence
                snapshots.append(LinkSnapshot(
                    peer=peer.name, connected=peer.connection is not None, sent=peer.sent,
                    received=sequence.received, lost=sequence.lost,
                    duplicates=sequence.duplicates, reordered=sequence.reordered,
                    dropped_overflow=peer.queue.dropped + peer.inbound_dropped,
                    oversize=peer.oversize, connects=peer.connects, delay=delay,
                    rtt_s=rtt_s, clock_offset_s=offset_s))
        return snapshots

    def _spawn(self, name: str, target: Callable[..., object], *args: object) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        with self._threads_lock:
            self._threads = [t for t in self._threads if t.is_alive()]
            self._threads.append(thread)
        thread.start()

    def _accept_loop(self) -> None:
        listener = self._listener
        if listener is None:
            return
        while not self._stopping.is_set():
            try:
                sock, address = listener.accept()
            except OSError:
                if self._stopping.is_set():
                    return
                time.sleep(0.05)  # EMFILE and the like: let the system breathe.
                continue
            if not self._handshaking.acquire(blocking=False):
                LOGGER.warning('connection from %s:%d refused: %d others still handshaking',
                               address[0], address[1], self.MAX_HANDSHAKING)
                sock.close()
                continue
            self._spawn(f'swarm_bridge_accepted_{address[1]}', self._serve, sock, None)

    def _report_failure(self, peer: _Peer, message: str) -> None:
        # A peer that stays away would fill the log: say each distinct failure once.
        if message != peer.last_failure:
            LOGGER.warning('link %s: %s (retrying)', peer.name, message)
            peer.last_failure = message

    def _dial_loop(self, peer: _Peer) -> None:
        config = self.config
        host, port = peer.spec.host, peer.spec.port
        if host is None or port is None:
            return
        backoff = config.backoff_initial_s
        while not self._stopping.is_set():
            started = time.monotonic()
            try:
                sock = socket.create_connection((host, port), timeout=config.connect_timeout_s)
            except OSError as error:
                self._report_failure(
                    peer, f'cannot connect to {host}:{port}: {error or "timed out"}')
            else:
                self._handshaking.acquire()
                if self._serve(sock, peer):
                    backoff = config.backoff_initial_s
                    started = 0.0
            self._stopping.wait(max(0.0, started + backoff - time.monotonic()))
            backoff = min(backoff * 2, config.backoff_max_s)

    def _serve(self, sock: socket.socket, dialled: _Peer | None) -> bool:
        """Secure, handshake and serve one connection; return True if it got established."""
        try:
            return self._establish(sock, dialled)
        finally:
            sock.close()

    def _establish(self, sock: socket.socket, dialled: _Peer | None) -> bool:
        config = self.config
        try:
            address = sock.getpeername()
            where = f'{address[0]}:{address[1]}'
        except OSError:
            where = 'unknown address'
        label = dialled.name if dialled is not None else where
        channel = _Channel(sock, config.max_frame_bytes, self.clock_ns)
        with self._threads_lock:
            self._channels.add(channel)
        peer: _Peer | None = None
        connection: _Connection | None = None
        handshaking = True
        graceful = False  # Let a bye reach a rejected peer; drop a dead path at once.
        deadline = time.monotonic() + config.handshake_timeout_s
        try:
            _tune_socket(sock, config.dead_timeout_s)
            tls = self._client_tls if dialled is not None else self._server_tls
            if tls is not None:
                try:
                    channel.secure(tls, dialled.name if dialled else None, deadline)
                except (ssl.SSLError, ssl.CertificateError, TimeoutError,
                        ConnectionError, LinkClosed) as error:
                    raise LinkClosed(f'TLS authentication failed with {where}: '
                                     f'{error or "handshake timed out"}') from None
            own_hello = protocol.encode_hello(protocol.Hello(
                site=config.site, session_id=self.session_id,
                capabilities=int(protocol.REQUIRED_CAPABILITIES),
                max_frame_bytes=config.max_frame_bytes))
            # The dialler speaks first; the acceptor answers only a hello it accepts, so a
            # rejected dialler never believes it is linked.
            try:
                if dialled is not None:
                    channel.send(own_hello)
                    channel.flush(deadline)
                frame, _ = channel.read_frame(deadline)
            except TimeoutError:
                raise LinkClosed(f'{where} sent no hello within {config.handshake_timeout_s} s')
            hello, peer = self._check_hello(frame, dialled, channel)
            if dialled is None:
                channel.send(own_hello)
            sock.settimeout(None)  # From now on the reader blocks; writes never do.
            label = peer.name
            if peer.connection is not None:
                peer.connection.close('replaced by a newer connection')
            if peer.remote_session != hello.session_id:
                with peer.lock:
                    peer.sequence.restart()
                peer.remote_session = hello.session_id
            with peer.lock:
                peer.connects += 1
                peer.clock.reset()
            connection = _Connection(self, peer, channel, peer.connects, hello.max_frame_bytes)
            peer.connection = connection
            peer.last_failure = ''
            self._handshaking.release()
            handshaking = False
            LOGGER.info('link %s up (%s, connection %d, %s)', peer.name, where, peer.connects,
                        'TLS' if tls else 'plain TCP')
            if self._stopping.is_set():
                connection.close('bridge shutting down')
            reason = connection.run()
            LOGGER.warning('link %s down: %s', peer.name, reason)
        except protocol.ProtocolError as error:
            message = f'protocol error from {where}: {error}; disconnecting'
            self._reject(channel, label, message, str(error))
            graceful = True
        except LinkClosed as error:
            if connection is None:
                self._reject(channel, label, str(error), str(error))
                graceful = True
            else:
                LOGGER.warning('link %s down: %s', label, error)
        except (ConnectionError, OSError) as error:
            LOGGER.warning('link %s down: %s', label, error or type(error).__name__)
        finally:
            if handshaking:
                self._handshaking.release()
            if peer is not None and connection is not None and peer.connection is connection:
                peer.connection = None
            if graceful:
                with contextlib.suppress(OSError):
                    channel.flush(time.monotonic() + 0.2)
            channel.shutdown()
            with self._threads_lock:
                self._channels.discard(channel)
        return connection is not None

    def _reject(self, channel: _Channel, label: str, message: str, reason: str) -> None:
        peer = self._peers.get(label)
        if peer is not None and peer.spec.dials:
            self._report_failure(peer, message)
        else:
            LOGGER.warning('link %s rejected: %s', label, message)
        with contextlib.suppress(OSError, ssl.SSLError):
            channel.send(protocol.encode_bye(reason))

    def _check_hello(self, frame: protocol.Frame, dialled: _Peer | None,
                     channel: _Channel) -> tuple[protocol.Hello, _Peer]:
        if isinstance(frame, protocol.Bye):
            raise LinkClosed(f'peer refused the link: {frame.reason}')
        if not isinstance(frame, protocol.Hello):
            raise protocol.ProtocolError(f'expected HELLO, got {type(frame).__name__}')
        hello = frame
        missing = int(protocol.REQUIRED_CAPABILITIES) & ~hello.capabilities
        if missing:
            raise protocol.ProtocolError(
                f'peer lacks capabilities {protocol.Capability(missing)!r}')
        if dialled is not None:
            if hello.site != dialled.name:
                raise protocol.ProtocolError(
                    f'dialled {dialled.name!r} but the peer says it is {hello.site!r}')
            peer = dialled
        else:
            candidate = self._peers.get(hello.site)
            if candidate is None or candidate.spec.dials:
                allowed = [p.name for p in self._peers.values() if not p.spec.dials]
                raise protocol.ProtocolError(
                    f'site {hello.site!r} is not an allowed peer (allowed: {allowed})')
            peer = candidate
        if self.config.tls is not None:
            sites = certificate_sites(channel.peer_certificate())
            if hello.site not in sites:
                raise protocol.ProtocolError(
                    f'certificate is for {sorted(sites)}, but the hello claims {hello.site!r}')
        if hello.max_frame_bytes < 1024:
            raise protocol.ProtocolError(
                f'peer announces max_frame_bytes {hello.max_frame_bytes}, below 1024')
        return hello, peer


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ':' in host else socket.AF_INET


def parse_peers(texts: Sequence[str]) -> tuple[PeerSpec, ...]:
    """Parse the ``peers`` parameter; raise LinkError naming the first bad entry."""
    return tuple(PeerSpec.parse(text) for text in texts if text.strip())
