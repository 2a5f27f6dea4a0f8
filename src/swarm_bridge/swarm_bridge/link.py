"""The network side of the bridge: TLS/TCP links to peer sites on an asyncio loop of its own.

Pure module (no rclpy, no messages): the ROS node hands matrices to ``LinkEngine.submit`` and
drains ``LinkEngine.inbound`` when ``on_receive`` fires; neither ever blocks. The engine
listens for peers (server role) and/or dials them (client role), handshakes, sends
heartbeats that double as clock echoes, declares a link dead when no frame arrives within
``dead_timeout_s`` and redials with a capped backoff. See the package README for the protocol.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
import contextlib
from dataclasses import dataclass, field
import logging
import random
import re
import socket
import ssl
import threading
import time

from swarm_bridge import protocol
from swarm_bridge.accounting import (AccountingError, ClockOffsetEstimator, DelaySummary,
                                     DelayWindow, DropOldestQueue, SequenceTracker)
from swarm_bridge.certs import certificate_sites, client_context, server_context, TlsFiles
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
    """A local matrix waiting for one peer's link."""

    link_seq: int
    source_ns: int
    states: SiteStates


@dataclass(frozen=True)
class Received:
    """A peer's matrix as received, with its timing (ns: wall clocks; s: corrected)."""

    peer: str
    states: SiteStates
    link_seq: int
    send_ns: int
    recv_ns: int
    source_ns: int
    delay_s: float
    rtt_s: float
    clock_offset_s: float
    connected_epoch: int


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
    remote_session: int | None = None
    connection: _Connection | None = None
    # Set when the send queue has items or the peer became ready; binds to the loop lazily.
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    last_failure: str = ''

    @property
    def name(self) -> str:
        return self.spec.name


def _tune_socket(sock: socket.socket | None, dead_timeout_s: float) -> None:
    """No Nagle (one frame, one segment, now); let the kernel give up on a silent path too."""
    if sock is None:
        return
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for option, value in (('TCP_KEEPIDLE', 1), ('TCP_KEEPINTVL', 1), ('TCP_KEEPCNT', 3),
                          ('TCP_USER_TIMEOUT', max(1000, int(2000 * dead_timeout_s)))):
        if hasattr(socket, option):
            sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, option), value)


class _Connection:
    """One established connection to a peer, after the hellos."""

    def __init__(self, engine: LinkEngine, peer: _Peer, reader: asyncio.StreamReader,
                 writer: asyncio.StreamWriter, epoch: int) -> None:
        self.engine = engine
        self.peer = peer
        self.reader = reader
        self.writer = writer
        self.epoch = epoch
        self.peer_ready = False
        self.ready_sent = False
        self.last_rx = time.monotonic()
        self.echo_id = 0
        self.echo_replies = 0
        self.outstanding: dict[int, int] = {}
        self.closed_reason = ''

    async def run(self) -> str:
        """Serve the link until it ends; return why it ended."""
        tasks = [asyncio.create_task(coroutine) for coroutine in
                 (self._read_loop(), self._write_loop(), self._heartbeat_loop())]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                error = task.exception()
                if error is not None:
                    raise error
            return self.closed_reason or 'closed'
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    def close(self, reason: str) -> None:
        """End the link from outside (replaced by a newer connection, engine stopping)."""
        self.closed_reason = reason
        with contextlib.suppress(OSError, RuntimeError):
            self.writer.write(protocol.encode_bye(reason))
        self.writer.close()

    async def _read_loop(self) -> None:
        engine, peer = self.engine, self.peer
        while True:
            frame = await engine.read_frame(self.reader)
            recv_ns = engine.clock_ns()
            self.last_rx = time.monotonic()
            if isinstance(frame, protocol.StateFrame):
                self._on_state(frame, recv_ns)
            elif isinstance(frame, protocol.EchoRequest):
                self.writer.write(protocol.encode_echo_reply(protocol.EchoReply(
                    frame.echo_id, frame.t1_ns, recv_ns, engine.clock_ns())))
            elif isinstance(frame, protocol.EchoReply):
                self._on_echo_reply(frame, recv_ns)
            elif isinstance(frame, protocol.Ready):
                self.peer_ready = True
                peer.wake.set()
            elif isinstance(frame, protocol.Bye):
                raise LinkClosed(f'peer said bye: {frame.reason}')
            else:
                raise protocol.ProtocolError('HELLO after the handshake')

    def _on_state(self, frame: protocol.StateFrame, recv_ns: int) -> None:
        peer = self.peer
        if not self.ready_sent:
            raise protocol.ProtocolError('STATE before this side said READY')
        if frame.states.site != peer.name:
            raise protocol.ProtocolError(
                f'STATE of site {frame.states.site!r} on the link of {peer.name!r}: a bridge '
                'sends only its own site')
        offset_s = peer.clock.offset_s
        delay_s = (recv_ns - frame.send_ns) * 1e-9 + offset_s
        with peer.lock:
            peer.sequence.add(frame.link_seq)
            peer.delays.add(delay_s)
        received = Received(
            peer=peer.name, states=frame.states, link_seq=frame.link_seq,
            send_ns=frame.send_ns, recv_ns=recv_ns, source_ns=frame.source_ns,
            delay_s=delay_s, rtt_s=peer.clock.rtt_s, clock_offset_s=offset_s,
            connected_epoch=self.epoch)
        dropped = self.engine.inbound.put(received)
        if dropped is not None:
            self.engine.peer(dropped.peer).inbound_dropped += 1
        self.engine.on_receive()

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
            self.writer.write(protocol.encode_ready())

    async def _write_loop(self) -> None:
        peer, engine = self.peer, self.engine
        while True:
            await peer.wake.wait()
            peer.wake.clear()
            if not self.peer_ready:
                continue
            for item in peer.queue.drain():
                # One write per frame: with TCP_NODELAY it leaves at once, in one segment.
                self.writer.write(protocol.encode_state(
                    item.link_seq, engine.clock_ns(), item.source_ns, item.states))
                peer.sent += 1
            await self.writer.drain()

    def _send_echo(self) -> None:
        self.echo_id = (self.echo_id + 1) & 0xFFFFFFFF
        t1_ns = self.engine.clock_ns()
        self.outstanding[self.echo_id] = t1_ns
        while len(self.outstanding) > _OUTSTANDING_ECHOES:
            del self.outstanding[next(iter(self.outstanding))]
        self.writer.write(protocol.encode_echo_request(protocol.EchoRequest(self.echo_id, t1_ns)))

    async def _heartbeat_loop(self) -> None:
        config = self.engine.config
        for _ in range(INITIAL_ECHOES - 1):
            self._send_echo()
            await asyncio.sleep(0)  # One write per frame, each timed on its own.
        while True:
            silent_s = time.monotonic() - self.last_rx
            if silent_s > config.dead_timeout_s:
                raise LinkClosed(f'no frame for {silent_s:.2f} s (dead_timeout_s '
                                 f'{config.dead_timeout_s}): path is dead')
            self._send_echo()
            await asyncio.sleep(config.heartbeat_period_s)


class LinkEngine:
    """All links of one bridge, run on an asyncio loop in a background thread.

    ``submit`` and ``snapshot`` may be called from any thread; ``on_receive`` is called on the
    engine's thread after each received matrix is put on ``inbound`` (it must not block:
    trigger a guard condition, set an event).
    """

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
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._start_error: BaseException | None = None
        self._stopping: asyncio.Event | None = None
        self.bound_port: int | None = None

    @property
    def peer_names(self) -> list[str]:
        """Configured peers, in configuration order."""
        return list(self._peers)

    def peer(self, name: str) -> _Peer:
        """Return the bookkeeping of peer ``name``."""
        return self._peers[name]

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the loop thread; return once listening; raise LinkError if it cannot."""
        self._thread = threading.Thread(target=self._run, name='swarm_bridge_link', daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise LinkError(f'link engine did not start within {timeout_s} s')
        if self._start_error is not None:
            raise LinkError(f'cannot listen on {self.config.listen_host}:'
                            f'{self.config.listen_port}: {self._start_error}')

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close every connection and stop the thread (bounded by ``timeout_s``)."""
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stopping.set)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def submit(self, states: SiteStates, source_ns: int) -> None:
        """Queue a local matrix for every peer once linked; never blocks (full: drop oldest).

        A peer never connected yet gets nothing; once it has been, matrices queue for it
        through outages and any that never reach it show as sequence gaps on its side.
        """
        loop = self._loop
        for peer in self._peers.values():
            if peer.connects == 0:
                continue  # No link yet: nothing is owed to it (see README, "Loss").
            with peer.lock:
                seq = peer.next_seq
                peer.next_seq += 1
            peer.queue.put(Outgoing(seq, source_ns, states))
            if loop is not None:
                with contextlib.suppress(RuntimeError):  # Loop closed while stopping.
                    loop.call_soon_threadsafe(peer.wake.set)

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
                    connects=peer.connects, delay=delay, rtt_s=rtt_s, clock_offset_s=offset_s))
        return snapshots

    async def read_frame(self, reader: asyncio.StreamReader) -> protocol.Frame:
        """Read one whole frame; raise ProtocolError if bad, LinkClosed at end of stream."""
        try:
            prefix = await reader.readexactly(protocol.PREFIX.size)
            length = protocol.frame_length(prefix, self.config.max_frame_bytes)
            payload = await reader.readexactly(length)
        except asyncio.IncompleteReadError:
            raise LinkClosed('connection closed by the peer') from None
        return protocol.decode(payload)

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    async def _main(self) -> None:
        self._stopping = asyncio.Event()
        server = None
        if self.config.listen_port is not None:
            try:
                server = await asyncio.start_server(
                    self._accept, self.config.listen_host, self.config.listen_port,
                    reuse_address=True)
            except OSError as error:
                self._start_error = error
                self._started.set()
                return
            self.bound_port = server.sockets[0].getsockname()[1]
            LOGGER.info('site %s listening on %s:%d (%s)', self.config.site,
                        self.config.listen_host, self.bound_port,
                        'TLS, mutual authentication' if self._server_tls else 'PLAIN TCP')
        dialers = [asyncio.create_task(self._dial(peer)) for peer in self._peers.values()
                   if peer.spec.dials]
        for task in dialers:
            task.add_done_callback(self._dialer_ended)
        self._started.set()
        try:
            await self._stopping.wait()
        finally:
            for peer in self._peers.values():
                if peer.connection is not None:
                    peer.connection.close('bridge shutting down')
            for task in dialers:
                task.cancel()
            await asyncio.gather(*dialers, return_exceptions=True)
            if server is not None:
                server.close()
            others = [task for task in asyncio.all_tasks() if task is not asyncio.current_task()]
            for task in others:
                task.cancel()
            await asyncio.gather(*others, return_exceptions=True)

    def _dialer_ended(self, task: asyncio.Task[None]) -> None:
        # A dialler only ends when the engine stops; anything else is a bug to shout about.
        if not task.cancelled() and task.exception() is not None:
            LOGGER.error('dialler task ended: %r', task.exception(), exc_info=task.exception())

    def _report_failure(self, peer: _Peer, message: str) -> None:
        # A peer that stays away would fill the log: say each distinct failure once.
        if message != peer.last_failure:
            LOGGER.warning('link %s: %s (retrying)', peer.name, message)
            peer.last_failure = message

    async def _dial(self, peer: _Peer) -> None:
        config = self.config
        host, port = peer.spec.host, peer.spec.port
        if host is None or port is None:
            return
        backoff = config.backoff_initial_s
        while True:
            started = time.monotonic()
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(host, port),
                    config.connect_timeout_s)
            except (OSError, asyncio.TimeoutError) as error:
                self._report_failure(
                    peer, f'cannot connect to {host}:{port}: {error or "timed out"}')
            else:
                if await self._establish(reader, writer, peer):
                    backoff = config.backoff_initial_s
                    started = 0.0
            await asyncio.sleep(max(0.0, started + backoff - time.monotonic()))
            backoff = min(backoff * 2, config.backoff_max_s)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        # Cancelled only when the engine stops: end quietly (asyncio would log it as an error).
        with contextlib.suppress(asyncio.CancelledError):
            await self._establish(reader, writer, None)

    async def _establish(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                         dialled: _Peer | None) -> bool:
        """Secure, handshake and serve one connection; return True if it got established."""
        config = self.config
        address = writer.get_extra_info('peername')
        where = f'{address[0]}:{address[1]}' if address else 'unknown address'
        label = dialled.name if dialled is not None else where
        peer: _Peer | None = None
        connection: _Connection | None = None
        graceful = False  # Let a bye reach a rejected peer; abort a dead path at once.
        try:
            _tune_socket(writer.get_extra_info('socket'), config.dead_timeout_s)
            tls = self._client_tls if dialled is not None else self._server_tls
            if tls is not None:
                try:
                    await writer.start_tls(
                        tls, server_hostname=dialled.name if dialled else None,
                        ssl_handshake_timeout=config.handshake_timeout_s)
                except (ssl.SSLError, ssl.CertificateError, asyncio.TimeoutError,
                        ConnectionError) as error:
                    raise LinkClosed(f'TLS authentication failed with {where}: '
                                     f'{error or "handshake timed out"}') from None
            own_hello = protocol.encode_hello(protocol.Hello(
                site=config.site, session_id=self.session_id,
                capabilities=int(protocol.REQUIRED_CAPABILITIES),
                max_frame_bytes=config.max_frame_bytes))
            # The dialler speaks first; the acceptor answers only a hello it accepts, so a
            # rejected dialler never believes it is linked.
            if dialled is not None:
                writer.write(own_hello)
            try:
                frame = await asyncio.wait_for(self.read_frame(reader),
                                               config.handshake_timeout_s)
            except asyncio.TimeoutError:
                raise LinkClosed(f'{where} sent no hello within {config.handshake_timeout_s} s')
            hello, peer = self._check_hello(frame, dialled, writer)
            if dialled is None:
                writer.write(own_hello)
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
            connection = _Connection(self, peer, reader, writer, peer.connects)
            peer.connection = connection
            peer.last_failure = ''
            LOGGER.info('link %s up (%s, connection %d, %s)', peer.name, where, peer.connects,
                        'TLS' if tls else 'plain TCP')
            reason = await connection.run()
            LOGGER.warning('link %s down: %s', peer.name, reason)
        except protocol.ProtocolError as error:
            message = f'protocol error from {where}: {error}; disconnecting'
            self._reject(writer, label, message, str(error))
            graceful = True
        except LinkClosed as error:
            if connection is None:
                self._reject(writer, label, str(error), str(error))
                graceful = True
            else:
                LOGGER.warning('link %s down: %s', label, error)
        except (ConnectionError, OSError) as error:
            LOGGER.warning('link %s down: %s', label, error or type(error).__name__)
        finally:
            if peer is not None and peer.connection is connection and connection is not None:
                peer.connection = None
            if graceful:
                writer.close()
            else:
                writer.transport.abort()
        return connection is not None

    def _reject(self, writer: asyncio.StreamWriter, label: str, message: str,
                reason: str) -> None:
        peer = self._peers.get(label)
        if peer is not None and peer.spec.dials:
            self._report_failure(peer, message)
        else:
            LOGGER.warning('link %s rejected: %s', label, message)
        with contextlib.suppress(OSError, RuntimeError):
            writer.write(protocol.encode_bye(reason))

    def _check_hello(self, frame: protocol.Frame, dialled: _Peer | None,
                     writer: asyncio.StreamWriter) -> tuple[protocol.Hello, _Peer]:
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
            sites = certificate_sites(writer.get_extra_info('peercert'))
            if hello.site not in sites:
                raise protocol.ProtocolError(
                    f'certificate is for {sorted(sites)}, but the hello claims {hello.site!r}')
        return hello, peer


def parse_peers(texts: Sequence[str]) -> tuple[PeerSpec, ...]:
    """Parse the ``peers`` parameter; raise LinkError naming the first bad entry."""
    return tuple(PeerSpec.parse(text) for text in texts if text.strip())
