"""The link engine: every link of one bridge, each served by threads of its own.

Pure module (no rclpy, no messages). The ROS node hands matrices to ``LinkEngine.submit``,
which encrypts and writes them on the calling thread whenever the socket takes them at once
(the usual case) and otherwise leaves them queued for the link's housekeeping thread; it
never blocks. Each connection's reader thread reads, decrypts and decodes frames and calls
``on_receive`` after each matrix. So a matrix crosses no thread hand-off inside the bridge:
each hand-off is a wake-up, 0.1-0.3 ms on an idle machine.

The engine listens for peers (server role) and/or dials them (client role), runs the
handshake (``swarm_bridge.link.handshake``), then serves each link as a ``Connection``
(heartbeats that double as clock echoes, a dead link after ``dead_timeout_s`` of silence,
redials with a capped backoff). See the package README for the protocol.

The engine is the bridge's one seam to the network: the node uses only ``start``, ``stop``,
``submit_serialized``, ``inbound`` with ``on_receive``, ``snapshot``, ``peer_names`` and
``bound_port``; the per-peer bookkeeping (``swarm_bridge.link.peer``) and the accounting do
not depend on how bytes travel, the TLS/TCP transport is the listening, dialling and
``_establish`` below.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import logging
import random
import socket
import ssl
import threading
import time

from swarm_bridge import protocol
from swarm_bridge.accounting import DelayWindow, DropOldestQueue
from swarm_bridge.certs import client_context, server_context
from swarm_bridge.errors import LinkClosed, LinkError, ProtocolError
from swarm_bridge.link.config import LinkConfig
from swarm_bridge.link.connection import Connection
from swarm_bridge.link.framing import Channel, tune_socket
from swarm_bridge.link.handshake import handshake
from swarm_bridge.link.peer import LinkSnapshot, Outgoing, Peer, Received
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import SiteStates

LOGGER = logging.getLogger(__name__)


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
        """Check ``config`` and prepare TLS; raise LinkError or CertificateError if bad.

        Starts nothing: ``start`` listens and dials, once ``on_receive`` may be called.
        """
        config.check()
        self.config = config
        self.on_receive = on_receive
        self.clock_ns = clock_ns
        self.session_id = random.getrandbits(64)
        self.inbound: DropOldestQueue[Received] = DropOldestQueue(config.receive_queue_size)
        self._peers = {
            spec.name: Peer(spec=spec, queue=DropOldestQueue(config.send_queue_size),
                            delays=DelayWindow(config.delay_window))
            for spec in config.peers}
        self._server_tls = server_context(config.tls) if config.tls else None
        self._client_tls = client_context(config.tls) if config.tls else None
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._channels: set[Channel] = set()  # Every open connection, handshaking or not.
        self._threads_lock = threading.Lock()
        self._handshaking = threading.BoundedSemaphore(self.MAX_HANDSHAKING)
        self._listener: socket.socket | None = None
        self.bound_port: int | None = None

    @property
    def peer_names(self) -> list[str]:
        """Configured peers, in configuration order."""
        return list(self._peers)

    def peer(self, name: str) -> Peer:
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
                continue  # No link yet: nothing is owed to it (README, "Statistics").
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
                self._stopping.wait(0.05)  # EMFILE and the like: let the system breathe.
                continue
            if not self._handshaking.acquire(blocking=False):
                LOGGER.warning('connection from %s:%d refused: %d others still handshaking',
                               address[0], address[1], self.MAX_HANDSHAKING)
                sock.close()
                continue
            self._spawn(f'swarm_bridge_accepted_{address[1]}', self._serve, sock, None)

    def _report_failure(self, peer: Peer, message: str) -> None:
        # A peer that stays away would fill the log: say each distinct failure once.
        if message != peer.last_failure:
            LOGGER.warning('link %s: %s (retrying)', peer.name, message)
            peer.last_failure = message

    def _dial_loop(self, peer: Peer) -> None:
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

    def _serve(self, sock: socket.socket, dialled: Peer | None) -> bool:
        """Secure, handshake and serve one connection; return True if it got established."""
        try:
            return self._establish(sock, dialled)
        finally:
            sock.close()

    def _deliver(self, received: Received) -> None:
        # On a reader thread: hand the matrix to ROS first, count a drop after.
        dropped = self.inbound.put(received)
        self.on_receive()
        if dropped is not None:
            self._peers[dropped.peer].inbound_dropped += 1

    def _establish(self, sock: socket.socket, dialled: Peer | None) -> bool:
        config = self.config
        try:
            address = sock.getpeername()
            where = f'{address[0]}:{address[1]}'
        except OSError:
            where = 'unknown address'
        label = dialled.name if dialled is not None else where
        channel = Channel(sock, config.max_frame_bytes, self.clock_ns)
        with self._threads_lock:
            self._channels.add(channel)
        peer: Peer | None = None
        connection: Connection | None = None
        handshaking = True
        graceful = False  # Let a bye reach a rejected peer; drop a dead path at once.
        try:
            tune_socket(sock, config.dead_timeout_s)
            tls = self._client_tls if dialled is not None else self._server_tls
            own = protocol.Hello(site=config.site, session_id=self.session_id,
                                 capabilities=int(protocol.REQUIRED_CAPABILITIES),
                                 max_frame_bytes=config.max_frame_bytes)
            hello, peer = handshake(channel, own, tls, dialled, self._peers,
                                    config.handshake_timeout_s, where)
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
            connection = Connection(config, peer, channel, peer.connects, hello.max_frame_bytes,
                                    self.clock_ns, self._deliver)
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
        except ProtocolError as error:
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

    def _reject(self, channel: Channel, label: str, message: str, reason: str) -> None:
        peer = self._peers.get(label)
        if peer is not None and peer.spec.dials:
            self._report_failure(peer, message)
        else:
            LOGGER.warning('link %s rejected: %s', label, message)
        with contextlib.suppress(OSError, ssl.SSLError):
            channel.send(protocol.encode_bye(reason))


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ':' in host else socket.AF_INET
