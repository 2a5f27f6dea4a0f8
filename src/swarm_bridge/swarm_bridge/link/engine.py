"""The link engine: every link of one bridge, each served by threads of its own.

Pure module (no rclpy, no messages). The ROS node hands matrices to ``LinkEngine.submit``,
which encrypts and writes them on the calling thread whenever the socket takes them at once
(the usual case) and otherwise leaves them queued for the link's housekeeping thread; it
never blocks. Each connection's reader thread reads, decrypts and decodes frames and calls
``on_receive`` after each matrix. So a matrix crosses no thread hand-off inside the bridge:
each hand-off is a wake-up, 0.1-0.3 ms on an idle machine.

The engine listens for peers (server role: accepted connections wait in the lobby,
``swarm_bridge.link.lobby``, until authenticated) and/or dials them (client role), runs the
handshake (``swarm_bridge.link.handshake``), then serves each link as a ``Connection``
(heartbeats that double as clock echoes, a dead link after a silence, redials with a capped
backoff). The connect, handshake and dead-link timeouts follow the path's round trip
(``swarm_bridge.link.timeouts``): the TCP connect's duration (dialler) or the kernel's estimate
(acceptor) starts each connection's, its echoes refine it, and the last connection's sets the
next connect's timeout. A second connection claiming a site whose link is healthy is refused.
See the package README for the protocol.

The engine is the bridge's one seam to the network: the node uses only ``start``, ``stop``,
``submit_serialized``, ``skip``, ``inbound`` with ``on_receive``, ``snapshot``, ``peer_names``
and ``bound_port``; the per-peer bookkeeping (``swarm_bridge.link.peer``) and the accounting do
not depend on how bytes travel, the TLS/TCP transport is the listening, dialling and
``_establish`` below.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import logging
import random
import socket
import threading
import time

from swarm_bridge import protocol
from swarm_bridge.accounting import DelayWindow, DropOldestQueue
from swarm_bridge.certs import client_context, server_context
from swarm_bridge.errors import LinkClosed, LinkError, ProtocolError
from swarm_bridge.link.config import LinkConfig
from swarm_bridge.link.connection import Connection
from swarm_bridge.link.datagrams import DatagramPath, DatagramPort
from swarm_bridge.link.framing import Channel, kernel_rtt_s, tune_socket
from swarm_bridge.link.handshake import Handshake, handshake
from swarm_bridge.link.lobby import FAILURE_PERIOD_S, Lobby, new_failure_log, report_failure
from swarm_bridge.link.peer import LinkSnapshot, Outgoing, Peer, Received
from swarm_bridge.link.timeouts import RttEstimator
from swarm_msgs_py import cdr
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.state_matrix import SiteStates

LOGGER = logging.getLogger(__name__)


class LinkEngine:
    """All links of one bridge, each served by threads of its own.

    ``submit`` and ``snapshot`` may be called from any thread; ``on_receive`` is called on a
    connection's reader thread after each received matrix is put on ``inbound`` (it must
    not block for long: it delays that link's next frame). ``failures`` counts every refused
    or failed connection by cause (and logs them, one line per cause per period).
    """

    # The listen backlog: the lobby empties it at once, so it only has to hold a burst.
    LISTEN_BACKLOG = 1024

    def __init__(self, config: LinkConfig, on_receive: Callable[[], None],
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        """Check ``config`` and prepare TLS; raise LinkError or CertificateError if bad.

        Starts nothing: ``start`` listens and dials, once ``on_receive`` may be called.
        """
        config.check()
        self.config = config
        self.timeouts = config.timeouts
        self.on_receive = on_receive
        self.clock_ns = clock_ns
        self.session_id = random.getrandbits(64)
        self.inbound: DropOldestQueue[Received] = DropOldestQueue(config.receive_queue_size)
        self.failures = new_failure_log()
        # A dialled peer's failures, per cause: a line when each starts, a reminder, and one
        # with its count and duration when the link is up. Never expired: a peer that stays
        # away is one fault, however long the backoff between attempts.
        self._dial_failures = FaultLog(repeat_s=FAILURE_PERIOD_S, quiet_s=FAILURE_PERIOD_S)
        self._peers = {
            spec.name: Peer(spec=spec, queue=DropOldestQueue(config.send_queue_size),
                            delays=DelayWindow(config.delay_window))
            for spec in config.peers}
        self._server_tls = server_context(config.tls) if config.tls else None
        self._client_tls = client_context(config.tls) if config.tls else None
        capabilities = protocol.REQUIRED_CAPABILITIES
        if config.datagrams:
            capabilities |= protocol.Capability.DATAGRAMS
        self._own_hello = protocol.Hello(site=config.site, session_id=self.session_id,
                                         capabilities=int(capabilities),
                                         max_frame_bytes=config.max_frame_bytes)
        self._datagram_port: DatagramPort | None = None
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._channels: set[Channel] = set()  # Dialled handshakes and established links.
        self._threads_lock = threading.Lock()
        self._claims_lock = threading.Lock()  # One connection at a time becomes a peer's.
        self._listener: socket.socket | None = None
        self._lobby: Lobby | None = None
        self.bound_port: int | None = None

    @property
    def peer_names(self) -> list[str]:
        """Configured peers, in configuration order."""
        return list(self._peers)

    @property
    def datagram_port(self) -> DatagramPort | None:
        """The UDP port of the datagrams (``datagrams``), None without them or before start."""
        return self._datagram_port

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
                                                reuse_port=False, backlog=self.LISTEN_BACKLOG)
            except OSError as error:
                raise LinkError(f'cannot listen on {config.listen_host}:'
                                f'{config.listen_port}: {error}') from None
            self._listener = listener
            self.bound_port = listener.getsockname()[1]
            if config.datagrams:  # The same port number, UDP.
                try:
                    self._open_datagram_port(config.listen_host, self.bound_port)
                except LinkError:
                    listener.close()
                    raise
            self._lobby = Lobby(listener, config, self._accepted_handshake, self._take_accepted,
                                self.failures, self.clock_ns)
            LOGGER.info('site %s listening on %s:%d (%s)', config.site, config.listen_host,
                        self.bound_port,
                        'TLS, mutual authentication' if self._server_tls else 'PLAIN TCP')
            self._spawn('swarm_bridge_accept', self._lobby.run)
        elif config.datagrams:  # A dialler only: any port, of the family of its peers.
            ipv6 = any(':' in (peer.spec.host or '') for peer in self._peers.values())
            self._open_datagram_port('::' if ipv6 else '0.0.0.0', 0)
        for peer in self._peers.values():
            if peer.spec.dials:
                self._spawn(f'swarm_bridge_dial_{peer.name}', self._dial_loop, peer)

    def _open_datagram_port(self, host: str, port: int) -> None:
        datagrams = DatagramPort(host, port, self.config.max_datagram_bytes, self.failures,
                                 self.clock_ns)
        self._datagram_port = datagrams
        self._spawn('swarm_bridge_datagrams', datagrams.run)
        LOGGER.info('site %s: datagrams on UDP port %d', self.config.site, datagrams.port)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close every connection and end every thread (bounded by ``timeout_s``)."""
        self._stopping.set()
        if self._lobby is not None:
            self._lobby.stop()
        for peer in self._peers.values():
            connection = peer.connection
            if connection is not None:
                connection.close('bridge shutting down')
        with self._threads_lock:
            threads = list(self._threads)
            channels = list(self._channels)
        for channel in channels:  # Dialled handshakes end now too.
            channel.shutdown()
        if self._datagram_port is not None:
            self._datagram_port.close()
        deadline = time.monotonic() + timeout_s
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        if self._listener is not None:
            self._listener.close()
        if self._datagram_port is not None:
            self._datagram_port.release()
        alive = [thread.name for thread in threads if thread.is_alive()]
        if alive:
            LOGGER.error('link threads still running after %.1f s: %s', timeout_s, alive)

    def submit(self, states: SiteStates, source_ns: int) -> None:
        """Serialize ``states`` and ``submit_serialized`` them (tests, tools)."""
        payload = cdr.serialize(states)
        self.submit_serialized(payload, cdr.layout(payload), source_ns)

    def submit_serialized(self, payload: bytes, layout: cdr.Layout, source_ns: int) -> None:
        """Queue a serialized local matrix for every peer once linked and write it; no blocking.

        ``payload`` must be a validated serialized StateMatrix (``cdr.check``)
        and ``layout`` its layout. A full queue drops its oldest matrix. A peer never connected
        yet gets nothing; once it has been, matrices queue for it through outages and any that
        never reach it show as sequence gaps on its side.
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

    def skip(self, count: int) -> None:
        """Count ``count`` local matrices the bridge never got as sent and lost.

        Every peer linked before gets a gap of ``count`` in its ``link_seq``, so its receiver
        counts them lost as it does a matrix dropped from a full queue: the sequence covers
        every matrix the site published, not only those that reached the link.
        """
        if count <= 0:
            return
        for peer in self._peers.values():
            if peer.connects:
                with peer.lock:
                    peer.next_seq += count

    def snapshot(self) -> list[LinkSnapshot]:
        """Return the counters and estimates of every link, in configuration order."""
        log_events(LOGGER, self.failures.expire())
        snapshots = []
        for peer in self._peers.values():
            with peer.lock:
                delay = peer.delays.summary()
                rtt_s, offset_s = peer.clock.rtt_s, peer.clock.offset_s
                smoothed_rtt_s = peer.path.srtt_s
                dead_timeout_s = self.timeouts.dead_s(peer.path)
                sequence = peer.sequence
                snapshots.append(LinkSnapshot(
                    peer=peer.name, connected=peer.connection is not None, sent=peer.sent,
                    received=sequence.received, lost=sequence.lost,
                    duplicates=sequence.duplicates, reordered=sequence.reordered,
                    dropped_overflow=peer.queue.dropped + peer.inbound_dropped,
                    oversize=peer.oversize, connects=peer.connects,
                    refused_claims=peer.refused_claims, delay=delay,
                    rtt_s=rtt_s, clock_offset_s=offset_s, smoothed_rtt_s=smoothed_rtt_s,
                    dead_timeout_s=dead_timeout_s))
        return snapshots

    def _spawn(self, name: str, target: Callable[..., object], *args: object) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        with self._threads_lock:
            self._threads = [t for t in self._threads if t.is_alive()]
            self._threads.append(thread)
        thread.start()

    def _report_failure(self, peer: Peer, cause: str, message: str) -> None:
        log_events(LOGGER, [self._dial_failures.occurred(
            f'link {peer.name}', cause, f'{message} (retrying)')])

    def _dial_loop(self, peer: Peer) -> None:
        config = self.config
        host, port = peer.spec.host, peer.spec.port
        if host is None or port is None:
            return
        backoff = config.backoff_initial_s
        timed_out = 0  # Connect attempts in a row that timed out (they set the next's time).
        timed_out_message = ''
        while not self._stopping.is_set():
            started = time.monotonic()
            timeout_s = self.timeouts.connect_s(peer.path, timed_out)
            try:
                sock = socket.create_connection((host, port), timeout=timeout_s)
            except TimeoutError:
                if not timed_out:  # One message for the whole run: said once.
                    timed_out_message = (f'cannot connect to {host}:{port}: attempts time out '
                                         f'(the first after {timeout_s:.2f} s)')
                timed_out += 1
                self._report_failure(peer, 'connect timed out', timed_out_message)
            except OSError as error:  # Refused, unreachable: an answer, not a timeout.
                timed_out = 0
                self._report_failure(peer, f'cannot connect ({type(error).__name__})',
                                     f'cannot connect to {host}:{port}: {error}')
            else:
                timed_out = 0
                # SYN to SYN-ACK: the new connection's first round-trip sample.
                path = RttEstimator(time.monotonic() - started)
                with sock:
                    if self._dial_once(sock, peer, path):
                        backoff = config.backoff_initial_s
                        started = 0.0
            self._stopping.wait(max(0.0, started + backoff - time.monotonic()))
            backoff = min(backoff * 2, config.backoff_max_s)

    def _dial_once(self, sock: socket.socket, dialled: Peer, path: RttEstimator) -> bool:
        """Secure, handshake and serve one dialled connection; True if it got established."""
        where = _address(sock)
        channel = Channel(sock, self.config.max_frame_bytes, self.clock_ns)
        with self._threads_lock:
            self._channels.add(channel)
        try:
            tune_socket(sock, self.timeouts.dead_s(path))
            hello, peer = handshake(channel, self._own_hello, self._client_tls, dialled,
                                    self._peers, self.timeouts.handshake_s(path), where)
            connection = self._claim(channel, hello, peer, where, path,
                                     sock.getpeername()[0])
        except ProtocolError as error:
            self._report_failure(dialled, 'protocol error',
                                 f'protocol error from {where}: {error}')
            self._say_bye(channel, str(error))
            self._close(channel)
            return False
        except (LinkClosed, OSError) as error:
            self._report_failure(dialled, f'handshake failed ({type(error).__name__})',
                                 f'{where}: {error or type(error).__name__}')
            self._close(channel)
            return False
        self._run(connection, where)
        return True

    def _accepted_handshake(self, channel: Channel, where: str) -> Handshake:
        # The lobby's own deadlines bound the handshake; the link sets its own give-up time.
        tune_socket(channel.sock, self.timeouts.dead_ceiling_s)
        return Handshake(channel, self._own_hello, self._server_tls, None, self._peers, where)

    def _take_accepted(self, steps: Handshake, hello: protocol.Hello, peer: Peer,
                       where: str) -> None:
        """Take the lobby's hand-off: claim the peer's link (or raise), answer, serve it."""
        connection = self._claim(steps.channel, hello, peer, where,
                                 RttEstimator(kernel_rtt_s(steps.channel.sock)), None)
        try:
            steps.reply()
        except OSError:
            self._unclaim(connection)
            raise
        with self._threads_lock:
            self._channels.add(steps.channel)
        self._spawn(f'swarm_bridge_link_{peer.name}', self._serve_accepted, connection, where)

    def _serve_accepted(self, connection: Connection, where: str) -> None:
        with connection.channel.sock:
            self._run(connection, where)

    def _claim(self, channel: Channel, hello: protocol.Hello, peer: Peer, where: str,
               path: RttEstimator, dialled_host: str | None) -> Connection:
        """Make a new connection (round trip ``path``) the peer's, unless its current is healthy.

        ``dialled_host``: the server's address if this side dialled (its datagrams come from
        there), None if it accepted.

        Two live connections claiming one site (a stolen or copied key, or two bridges
        configured as one site): the older one stays while it has been heard from within its
        dead-link timeout, the newer is refused (ProtocolError), logged and counted.
        """
        config = self.config
        with self._claims_lock:
            if self._stopping.is_set():
                raise LinkClosed('bridge shutting down')
            current = peer.connection
            if current is not None:
                silent_s = time.monotonic() - current.last_rx
                if silent_s <= current.dead_timeout_s:
                    with peer.lock:
                        peer.refused_claims += 1
                    raise ProtocolError(
                        f'site {peer.name} already has a healthy link: a second connection '
                        'claiming it is refused (two endpoints with its key?)')
                # Silent past the dead timeout: its housekeeper is about to drop it anyway.
                current.close(f'replaced by a newer connection (silent for {silent_s:.2f} s)',
                              linger_s=0.0)
            if peer.remote_session != hello.session_id:
                with peer.lock:
                    peer.sequence.restart()
                    peer.latest.restart()
                peer.remote_session = hello.session_id
            with peer.lock:
                peer.connects += 1
            datagrams = None
            if (self._datagram_port is not None
                    and hello.capabilities & protocol.Capability.DATAGRAMS):
                datagrams = DatagramPath(self._datagram_port, dialled_host, peer.name)
            connection = Connection(config, peer, channel, peer.connects, hello.max_frame_bytes,
                                    self.clock_ns, self._deliver, path, datagrams)
            with peer.lock:
                peer.clock = connection.clock
                peer.path = path
            peer.connection = connection
        log_events(LOGGER, self._dial_failures.resolved(f'link {peer.name}'))
        LOGGER.info('link %s up (%s, connection %d, %s)', peer.name, where, peer.connects,
                    ('TLS' if config.tls else 'plain TCP')
                    + (', matrices as datagrams' if datagrams is not None else ''))
        return connection

    def _run(self, connection: Connection, where: str) -> None:
        """Serve an established connection to its end (this thread), then clean up."""
        peer, channel = connection.peer, connection.channel
        try:
            if self._stopping.is_set():
                connection.close('bridge shutting down')
            LOGGER.warning('link %s down: %s', peer.name, connection.run())
        except ProtocolError as error:
            report_failure(self.failures,
                           f'link {peer.name} closed: protocol error: {error}'[:300], where)
            self._say_bye(channel, str(error))
        except OSError as error:
            LOGGER.warning('link %s down: %s', peer.name, error or type(error).__name__)
        finally:
            self._unclaim(connection)
            self._close(channel)

    def _unclaim(self, connection: Connection) -> None:
        with self._claims_lock:
            if connection.peer.connection is connection:
                connection.peer.connection = None

    def _deliver(self, received: Received) -> None:
        # On a reader thread: hand the matrix to ROS first, count a drop after.
        dropped = self.inbound.put(received)
        self.on_receive()
        if dropped is not None:
            self._peers[dropped.peer].inbound_dropped += 1

    @staticmethod
    def _say_bye(channel: Channel, reason: str) -> None:
        with contextlib.suppress(OSError, LinkClosed):
            channel.send(protocol.encode_bye(reason))
            channel.flush(time.monotonic() + 0.2)  # Let it reach a peer we reject.

    def _close(self, channel: Channel) -> None:
        channel.shutdown()
        with self._threads_lock:
            self._channels.discard(channel)


def _address(sock: socket.socket) -> str:
    try:
        address = sock.getpeername()
    except OSError:
        return 'unknown address'
    return f'{address[0]}:{address[1]}'


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ':' in host else socket.AF_INET
