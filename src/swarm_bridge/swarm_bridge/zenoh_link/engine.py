"""The Zenoh transport: this site's matrices published under its key, each peer's subscribed.

Pure of rclpy (imports zenoh). ``ZenohEngine`` is a ``swarm_bridge.transport.Transport``:
``submit_serialized`` queues the serialized StateMatrix, untouched, for the sender thread,
which puts it under ``<site>/states`` with its ``Stamps`` as the attachment (one publication
reaches every subscriber: one queue, not one per peer). Reliable publications use congestion
control BLOCK, so Zenoh never drops one when its transmission queue is full; the sender
thread waits instead, never the caller: the queue in front of it is bounded
(``send_queue_size``, drop oldest), and what it pushes out is counted (``dropped_overflow``
of every peer, and a gap in ``link_seq`` at the receivers) and logged. Each configured
peer's ``<peer>/states`` is subscribed, and every sample is checked (stamps, CDR, the site
it names against the key's) before it becomes a ``Received`` on ``inbound``.

Clock offset and round trip come from echoes, as on the TLS link: every ``heartbeat_period_s``
a query to each peer's ``<peer>/bridge/clock``, answered with its receive and reply times,
feeds the peer's ``ClockOffsetEstimator`` and its round-trip estimate (``RttEstimator``). A
peer whose echoes stop for its dead timeout (which follows that round trip as the TLS link's
does, ``swarm_bridge.link.timeouts``) is disconnected; it is connected again (``connects``
+ 1) at its next answer. The subscribers are declared before the queryable: a peer's first
echo answer comes after its subscription is declared, so a matrix put once the peer is
connected is not dropped for want of a known subscriber (the loss at link-up). A peer's
matrices are republished only once one echo has measured its clock (the delays need its offset):
those before are counted and logged as ``unsynchronized``. The sequence numbers are one per
publisher (``link_seq``): gaps are lost, late ones reordered, a new ``session_id`` restarts.

``reliable`` False is the latest-value mode for lossy paths: publications are best effort
(over a QUIC endpoint with ``mixed_rel=1`` they travel as QUIC datagrams, so a newer matrix
never waits behind the retransmission of an older lost one), and a matrix older than one
already republished from the same site is counted ``stale`` and never republished.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
import functools
import json
import logging
import math
import random
import threading
import time

from swarm_bridge.accounting import (ClockOffsetEstimator, DelayWindow, DropOldestQueue,
                                     SequenceTracker)
from swarm_bridge.errors import AccountingError, LinkError, ProtocolError
from swarm_bridge.link.lobby import new_failure_log
from swarm_bridge.link.peer import LinkSnapshot, Received
from swarm_bridge.link.timeouts import RttEstimator
from swarm_bridge.zenoh_link.config import session_config, ZenohLinkConfig
from swarm_bridge.zenoh_link.keys import (clock_key, decode_echo_query, decode_echo_reply,
                                          encode_echo_query, encode_echo_reply, Stamps,
                                          states_key)
from swarm_msgs_py import cdr
from swarm_msgs_py.fault_log import log_events
from swarm_msgs_py.state_matrix import check_site, MalformedStateMatrix, SiteStates
import zenoh

LOGGER = logging.getLogger(__name__)
# Echoes sent back to back at start, so that the first matrices get a good offset at once.
INITIAL_ECHOES = 4


@dataclass(frozen=True)
class _Outgoing:
    """A local matrix waiting for the sender thread: its link_seq taken at submit."""

    seq: int
    payload: bytes
    source_ns: int


@dataclass
class ZenohPeer:
    """The bookkeeping of one peer site on Zenoh; ``lock`` guards every field."""

    name: str
    delays: DelayWindow
    lock: threading.Lock = field(default_factory=threading.Lock)
    sequence: SequenceTracker = field(default_factory=SequenceTracker)
    clock: ClockOffsetEstimator = field(default_factory=ClockOffsetEstimator)
    path: RttEstimator = field(default_factory=RttEstimator)
    connected: bool = False
    last_answer: float = -math.inf  # time.monotonic() of its last clock echo reply.
    connects: int = 0
    sent: int = 0
    inbound_dropped: int = 0
    oversize: int = 0
    refused: int = 0
    unsynchronized: int = 0
    stale: int = 0
    newest_seq: int = -1  # The newest link_seq republished in the latest-value mode.
    remote_session: int | None = None


class ZenohEngine:
    """Every peer of one bridge over one Zenoh session (see the module docstring)."""

    def __init__(self, config: ZenohLinkConfig, on_receive: Callable[[], None],
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        """Check ``config``; raise LinkError or CertificateError if bad. Starts nothing."""
        config.check()
        self.config = config
        self.timeouts = config.timeouts
        self.on_receive = on_receive
        self.clock_ns = clock_ns
        self.session_id = random.getrandbits(64)
        self.inbound: DropOldestQueue[Received] = DropOldestQueue(config.receive_queue_size)
        # Refused samples and echoes, per peer and cause (a peer that floods one cause never
        # hides another); recalled, and ended, as the TLS link's connection failures are.
        self.failures = new_failure_log()
        self.bound_port: int | None = None
        self._peers = {name: ZenohPeer(name, DelayWindow(config.delay_window))
                       for name in config.peers}
        self._next_seq = 0
        self._seq_lock = threading.Lock()
        self._stopping = threading.Event()
        self._session: zenoh.Session | None = None
        self._publisher: zenoh.Publisher | None = None
        self._declared: list[zenoh.Subscriber[None] | zenoh.Queryable[None]] = []
        self._housekeeper: threading.Thread | None = None
        self._outgoing: DropOldestQueue[_Outgoing] = DropOldestQueue(config.send_queue_size)
        self._wake_sender = threading.Event()
        self._sender: threading.Thread | None = None

    @property
    def peer_names(self) -> list[str]:
        """Configured peers, in configuration order."""
        return list(self._peers)

    @property
    def send_dropped(self) -> int:
        """Local matrices pushed out of the full send queue (in every peer's overflow count)."""
        return self._outgoing.dropped

    def peer(self, name: str) -> ZenohPeer:
        """Return the bookkeeping of peer ``name``."""
        return self._peers[name]

    def start(self) -> None:
        """Open the session, declare the publisher, queryable and subscribers, start echoes.

        Raises:
            LinkError: Zenoh refuses the configuration or cannot listen or connect.

        """
        config = self.config
        zenoh.try_init_log_from_env()  # Zenoh's own log, if RUST_LOG asks for it.
        try:
            session = zenoh.open(zenoh.Config.from_json5(json.dumps(session_config(config))))
        except zenoh.ZError as error:
            raise LinkError(f'zenoh session of site {config.site} ({config.mode}, connect '
                            f'{list(config.connect)}, listen {list(config.listen)}): '
                            f'{error}') from None
        self._session = session
        # Reliable: BLOCK, so a full transmission queue holds the sender thread rather than
        # dropping a matrix. Latest value: DROP, a newer matrix follows anyway.
        reliability, congestion = (
            (zenoh.Reliability.RELIABLE, zenoh.CongestionControl.BLOCK) if config.reliable
            else (zenoh.Reliability.BEST_EFFORT, zenoh.CongestionControl.DROP))
        try:
            self._publisher = session.declare_publisher(
                states_key(config.site), reliability=reliability,
                congestion_control=congestion, express=True)
            # Subscribers first: a peer answers echoes only after it declared them.
            for name in self._peers:
                self._declared.append(session.declare_subscriber(
                    states_key(name), functools.partial(self._on_sample, name)))
            self._declared.append(session.declare_queryable(clock_key(config.site),
                                                            self._answer_echo))
        except zenoh.ZError as error:
            self._session = self._publisher = None
            self._declared.clear()
            session.close()
            raise LinkError(f'zenoh session of site {config.site}: {error}') from None
        self._housekeeper = threading.Thread(target=self._keep_house, daemon=True,
                                             name='swarm_bridge_zenoh_echoes')
        self._housekeeper.start()
        self._sender = threading.Thread(target=self._send_queued, daemon=True,
                                        name='swarm_bridge_zenoh_sender')
        self._sender.start()
        LOGGER.info('site %s on zenoh (%s, connect %s, listen %s, %s, %s) publishing %s',
                    config.site, config.mode, ', '.join(config.connect) or '-',
                    ', '.join(config.listen) or '-',
                    'mutual TLS' if config.tls else 'PLAIN TCP',
                    'reliable' if config.reliable else 'best effort', states_key(config.site))

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the echoes and the sender, undeclare everything, close the session (bounded).

        The sender puts what is queued first; one held by a congested session past
        ``timeout_s`` is let go when the session closes.
        """
        self._stopping.set()
        self._wake_sender.set()
        deadline = time.monotonic() + timeout_s  # One bound for both threads.
        for thread in (self._housekeeper, self._sender):
            if thread is not None:
                thread.join(max(0.0, deadline - time.monotonic()))
                if thread.is_alive():
                    LOGGER.error('%s still running after %.1f s', thread.name, timeout_s)
        session, self._session = self._session, None
        if session is not None:
            for declared in self._declared:
                declared.undeclare()
            self._declared.clear()
            if self._publisher is not None:
                self._publisher.undeclare()
            session.close()
        if self._sender is not None and self._sender.is_alive():
            self._sender.join(1.0)  # A put the closed session let go ends at once.

    def submit(self, states: SiteStates, source_ns: int) -> None:
        """Serialize ``states`` and ``submit_serialized`` them (tests, tools)."""
        payload = cdr.serialize(states)
        self.submit_serialized(payload, cdr.layout(payload), source_ns)

    def submit_serialized(self, payload: bytes, layout: cdr.Layout, source_ns: int) -> None:
        """Queue a validated serialized local matrix for the sender thread; never blocks.

        Every matrix takes the next ``link_seq`` here; one pushed out of the full send queue
        shows as a gap on the subscribers' side and in every peer's ``dropped_overflow``.
        """
        if self._publisher is None or self._stopping.is_set():
            return
        with self._seq_lock:
            seq = self._next_seq
            self._next_seq += 1
        dropped = self._outgoing.put(_Outgoing(seq, payload, source_ns))
        self._wake_sender.set()
        if dropped is not None:
            self._report('send queue', 'matrices dropped', f'the send queue is full '
                         f'({self.config.send_queue_size}): matrix {dropped.seq} dropped '
                         f'({self.send_dropped} so far; the peers count them lost)')

    def _send_queued(self) -> None:
        """Put queued matrices, oldest first, until stopped (the sender thread)."""
        stopping = False
        while not stopping:
            self._wake_sender.wait()
            self._wake_sender.clear()
            stopping = self._stopping.is_set()  # Then one last round: what is queued now.
            # One at a time: while a put waits on a congested session the rest stay in the
            # bounded queue, where a newer matrix still pushes out the oldest.
            while (item := self._outgoing.pop()) is not None:
                if not self._put(item):
                    return

    def _put(self, item: _Outgoing) -> bool:
        """Publish one matrix (BLOCK: waits while Zenoh is congested); False once closed.

        A put Zenoh refuses while the engine runs loses that matrix (counted as a failure,
        logged; the peers count it lost), not the sender thread.
        """
        publisher = self._publisher
        if publisher is None:
            return False
        stamps = Stamps(self.session_id, item.seq, self.clock_ns(), item.source_ns)
        try:
            publisher.put(item.payload, attachment=stamps.encode())
        except zenoh.ZError as error:
            if self._stopping.is_set():  # The session closed under it.
                return False
            self._report('send', 'put refused', f'matrix {item.seq}: {error}')
            return True
        for peer in self._peers.values():
            if peer.connected:
                with peer.lock:
                    peer.sent += 1
        return True

    def skip(self, count: int) -> None:
        """Count ``count`` local matrices the bridge never got: a gap in ``link_seq``."""
        if count > 0:
            with self._seq_lock:
                self._next_seq += count

    def snapshot(self) -> list[LinkSnapshot]:
        """Return the counters and estimates of every peer, in configuration order."""
        log_events(LOGGER, self.failures.expire())
        snapshots = []
        for peer in self._peers.values():
            with peer.lock:
                sequence = peer.sequence
                snapshots.append(LinkSnapshot(
                    peer=peer.name, connected=peer.connected, sent=peer.sent,
                    received=sequence.received, lost=sequence.lost,
                    duplicates=sequence.duplicates, reordered=sequence.reordered,
                    dropped_overflow=self.send_dropped + peer.inbound_dropped,
                    oversize=peer.oversize,
                    connects=peer.connects, refused_claims=peer.refused,
                    delay=peer.delays.summary(), rtt_s=peer.clock.rtt_s,
                    clock_offset_s=peer.clock.offset_s, smoothed_rtt_s=peer.path.srtt_s,
                    dead_timeout_s=self.timeouts.dead_s(peer.path)))
        return snapshots

    def _report(self, source: str, cause: str, detail: str) -> None:
        log_events(LOGGER, [self.failures.occurred(source, cause, f'{cause}: {detail}')])

    def _refuse(self, peer: ZenohPeer, message: str) -> None:
        with peer.lock:
            peer.refused += 1
        self._report(peer.name, f'matrix under {states_key(peer.name)} refused', message[:300])

    def _on_sample(self, name: str, sample: zenoh.Sample) -> None:
        """Check one sample of peer ``name`` and deliver it (on a Zenoh thread)."""
        recv_ns = self.clock_ns()
        peer = self._peers[name]
        attachment = sample.attachment
        try:
            stamps = Stamps.decode(None if attachment is None else attachment.to_bytes())
        except ProtocolError as error:
            self._refuse(peer, str(error))
            return
        payload = sample.payload.to_bytes()
        if len(payload) > self.config.max_frame_bytes:
            with peer.lock:
                peer.oversize += 1
            return
        try:
            layout = cdr.check(payload)
            check_site(layout.site, name)
        except MalformedStateMatrix as error:  # Another site's under this key, or garbage.
            self._refuse(peer, str(error))
            return
        unsynchronized = 0
        with peer.lock:
            if peer.remote_session != stamps.session_id:
                peer.sequence.restart()
                peer.remote_session = stamps.session_id
                peer.newest_seq = -1
            if not self.config.reliable:
                if stamps.link_seq <= peer.newest_seq:  # A newer one went up already.
                    peer.stale += 1
                    peer.sequence.add(stamps.link_seq)
                    return
                peer.newest_seq = stamps.link_seq
            offset_s, rtt_s = peer.clock.offset_s, peer.clock.rtt_s
            if not peer.clock.ready:
                peer.unsynchronized += 1
                unsynchronized = peer.unsynchronized
            epoch = peer.connects
        if not math.isfinite(offset_s):
            if unsynchronized == 1 or unsynchronized % 100 == 0:
                LOGGER.warning('link %s: matrix seq %d before its clock was measured: not '
                               'republished (%d so far)', name, stamps.link_seq, unsynchronized)
            return
        delay_s = (recv_ns - stamps.send_ns) * 1e-9 + offset_s
        received = Received(
            peer=name, payload=payload, layout=layout, link_seq=stamps.link_seq,
            send_ns=stamps.send_ns, recv_ns=recv_ns, source_ns=stamps.source_ns,
            delay_s=delay_s, rtt_s=rtt_s, clock_offset_s=offset_s, connected_epoch=epoch)
        dropped = self.inbound.put(received)
        self.on_receive()
        if dropped is not None:
            other = self._peers[dropped.peer]
            with other.lock:
                other.inbound_dropped += 1
        with peer.lock:
            peer.sequence.add(stamps.link_seq)
            peer.delays.add(delay_s)

    def _answer_echo(self, query: zenoh.Query) -> None:
        t2_ns = self.clock_ns()
        payload = query.payload
        try:
            t1_ns = decode_echo_query(None if payload is None else payload.to_bytes())
        except ProtocolError as error:
            self._report('clock echo queries', 'clock echo query refused', str(error))
            return
        query.reply(clock_key(self.config.site),
                    encode_echo_reply(t1_ns, t2_ns, self.clock_ns()))

    def _ask_echo(self, peer: ZenohPeer) -> None:
        session = self._session
        if session is None:
            return
        t1_ns = self.clock_ns()
        try:
            session.get(clock_key(peer.name),
                        lambda reply: self._on_echo_reply(peer, t1_ns, reply),
                        payload=encode_echo_query(t1_ns), timeout=self.timeouts.dead_ceiling_s)
        except zenoh.ZError as error:  # The peer then goes silent: the dead timeout tells.
            self._report(peer.name, 'clock echo not sent', str(error))

    def _on_echo_reply(self, peer: ZenohPeer, sent_ns: int, reply: zenoh.Reply) -> None:
        t4_ns = self.clock_ns()
        answer = reply.ok
        if answer is None:
            return
        try:
            t1_ns, t2_ns, t3_ns = decode_echo_reply(answer.payload.to_bytes())
            if t1_ns != sent_ns:
                raise ProtocolError(f'echo came back with t1 {t1_ns}, sent {sent_ns}')
            with peer.lock:
                sample = peer.clock.add(t1_ns, t2_ns, t3_ns, t4_ns)
                peer.path.add(sample.rtt_s)
                peer.last_answer = time.monotonic()
                came_up = not peer.connected
                if came_up:
                    peer.connected = True
                    peer.connects += 1
        except (AccountingError, ProtocolError) as error:
            self._report(peer.name, 'clock echo refused', str(error))
            return
        if came_up:
            LOGGER.info('link %s up (zenoh, connection %d, round trip %.1f ms)', peer.name,
                        peer.connects, peer.clock.rtt_s * 1e3)

    def _keep_house(self) -> None:
        for peer in self._peers.values():
            for _ in range(INITIAL_ECHOES):
                self._ask_echo(peer)
        while not self._stopping.wait(self.config.heartbeat_period_s):
            now = time.monotonic()
            for peer in self._peers.values():
                with peer.lock:
                    silent_s = now - peer.last_answer
                    dead_timeout_s = self.timeouts.dead_s(peer.path)
                    went_down = peer.connected and silent_s > dead_timeout_s
                    if went_down:
                        peer.connected = False
                if went_down:
                    LOGGER.warning('link %s down: no clock echo answered for %.2f s (dead '
                                   'timeout %.2f s at a smoothed round trip of %.3f s)',
                                   peer.name, silent_s, dead_timeout_s, peer.path.srtt_s)
                self._ask_echo(peer)
