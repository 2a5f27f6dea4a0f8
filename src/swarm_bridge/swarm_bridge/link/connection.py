"""One established connection to a peer, after the hellos: frames in, frames out, heartbeats.

Pure module (no rclpy, no messages). ``Connection.run`` (the establishing thread) reads and
handles frames until the link ends; a housekeeping thread of its own sends heartbeats (which
double as clock echoes), writes what the socket could not take at once and declares the link
dead when the peer goes silent for ``dead_timeout_s``: a timeout that follows the path's
round trip (``swarm_bridge.link.timeouts``), measured by the same echoes.

With a ``DatagramPath`` (``datagrams: true`` on both sides) the connection first gives the peer
its datagram key, and matrices go as sealed UDP datagrams instead (those too large for one
still go on the TLS stream); received ones, by either way, pass the peer's latest-value rule
(``swarm_bridge.link.sealing.LatestValue``): none is delivered after a newer one.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import logging
import threading
import time
from typing import NoReturn

from swarm_bridge import protocol
from swarm_bridge.accounting import ClockOffsetEstimator
from swarm_bridge.errors import AccountingError, DatagramRefused, LinkClosed, ProtocolError
from swarm_bridge.link.config import LinkConfig
from swarm_bridge.link.datagrams import Address, DatagramPath, Sending
from swarm_bridge.link.framing import Channel, set_user_timeout
from swarm_bridge.link.peer import Peer, Received
from swarm_bridge.link.sealing import (BAD_MATRIX, BEFORE_READY, DatagramKind,
                                       UNKNOWN_CONNECTION)
from swarm_bridge.link.timeouts import RttEstimator
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import MalformedStateMatrix

LOGGER = logging.getLogger(__name__)
_OUTSTANDING_ECHOES = 64
# Echoes sent back to back when a link comes up; READY waits for all their replies so that
# the first states already get the best of several offset samples.
INITIAL_ECHOES = 4
# The kernel's give-up time (TCP_USER_TIMEOUT) is set again once the dead-link timeout has
# moved this far from the value it was set for.
_USER_TIMEOUT_SLACK = 0.1


class Connection:
    """One established connection to a peer, after the hellos.

    ``run`` (the establishing thread) reads frames until the link ends; a housekeeping thread
    sends heartbeats, writes what the socket could not take at once and declares the link
    dead when the peer goes silent. Each received matrix goes to ``deliver`` on the reader
    thread; ``clock_ns`` is the wall clock every frame is stamped with. ``clock`` is this
    connection's own offset estimate (the peer's ``clock`` while it is the peer's connection):
    a connection being replaced never sees the newer one's, still empty. ``path`` is its
    round-trip estimate (the peer's ``path`` likewise), begun from the connection's first
    measurement and fed by every echo; ``dead_timeout_s`` follows it. ``datagrams``: this
    connection's datagram path, None if either side lacks them.
    """

    def __init__(self, config: LinkConfig, peer: Peer, channel: Channel, epoch: int,
                 peer_max_frame_bytes: int, clock_ns: Callable[[], int],
                 deliver: Callable[[Received], None], path: RttEstimator,
                 datagrams: DatagramPath | None = None) -> None:
        """Prepare the connection; ``run`` starts serving it."""
        self.datagrams = datagrams
        # Delivering (latest-value check and hand-off) from the TLS and datagram readers.
        self._deliver_lock = threading.Lock()
        self.config = config
        self.timeouts = config.timeouts
        self.path = path
        self.clock_ns = clock_ns
        self.deliver = deliver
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
        self.clock = ClockOffsetEstimator()
        self.closed_reason = ''
        self._wake = threading.Event()
        self._closed = threading.Event()

    @property
    def dead_timeout_s(self) -> float:
        """Silence after which this link is dead, from its path's round trip now."""
        return self.timeouts.dead_s(self.path)

    def run(self) -> str:
        """Serve the link until it ends; return why it ended (raise on a protocol error)."""
        if self.datagrams is not None:  # Before anything else: the peer may use it at once.
            self.channel.send(self.datagrams.key_frame())
        housekeeper = threading.Thread(target=self._housekeep, daemon=True,
                                       name=f'swarm_bridge_link_{self.peer.name}')
        housekeeper.start()
        try:
            self._read_loop()  # Returns only by raising.
        except (LinkClosed, OSError, ProtocolError) as error:
            if self.closed_reason:  # Ended on purpose (dead path, replaced, stopping).
                return self.closed_reason
            if isinstance(error, LinkClosed):
                return str(error)
            raise
        finally:
            self._closed.set()
            self._wake.set()
            if self.datagrams is not None:
                self.datagrams.close()
            housekeeper.join(timeout=5.0)  # It wakes on _closed within one period.

    def close(self, reason: str, linger_s: float = 0.2) -> None:
        """End the link from outside (replaced by a newer connection, engine stopping).

        The bye gets ``linger_s`` to leave (0: only what the socket takes at once).
        """
        if not self.closed_reason:
            self.closed_reason = reason
        with contextlib.suppress(OSError):  # TimeoutError included: the path may be dead.
            self.channel.send(protocol.encode_bye(reason))
            self.channel.flush(time.monotonic() + linger_s)
        self.channel.shutdown()

    def flush_states(self) -> None:
        """Write every queued matrix now if the peer is ready and the socket is free."""
        peer, channel, datagrams = self.peer, self.channel, self.datagrams
        if not self.peer_ready or self._closed.is_set():
            return
        with channel.lock:
            if channel.pending and datagrams is None:
                return  # The housekeeper writes the backlog first, then the queue.
            for item in peer.queue.drain():
                if datagrams is not None:
                    sending = datagrams.send_state(item.link_seq, self.clock_ns(),
                                                   item.source_ns, item.payload)
                    if sending is Sending.SENT:
                        peer.sent += 1
                    if sending is not Sending.ON_STREAM:
                        continue  # Sent, or dropped by the socket (counted there): not sent.
                # One write per frame: with TCP_NODELAY it leaves at once, in one segment.
                frame = protocol.encode_state(item.link_seq, self.clock_ns(),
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
        channel = self.channel
        while True:
            frame, recv_ns = channel.read_frame()
            self.last_rx = time.monotonic()
            if isinstance(frame, protocol.StateFrame):
                self._on_state(frame, recv_ns)
            elif isinstance(frame, protocol.EchoRequest):
                channel.send(protocol.encode_echo_reply(protocol.EchoReply(
                    frame.echo_id, frame.t1_ns, recv_ns, self.clock_ns())))
            elif isinstance(frame, protocol.EchoReply):
                self._on_echo_reply(frame, recv_ns)
            elif isinstance(frame, protocol.Ready):
                self.peer_ready = True
                self.flush_states()
            elif isinstance(frame, protocol.Bye):
                raise LinkClosed(f'peer said bye: {frame.reason}')
            elif isinstance(frame, protocol.DatagramKeyFrame):
                if self.datagrams is None:
                    raise ProtocolError('DATAGRAM_KEY, but this side announced no datagrams')
                self.datagrams.take_key(frame, self.on_datagram)
            else:
                raise ProtocolError('HELLO after the handshake')
            if channel.pending:
                self._wake.set()

    def _on_state(self, frame: protocol.StateFrame, recv_ns: int) -> None:
        peer = self.peer
        if not self.ready_sent:
            raise ProtocolError('STATE before this side said READY')
        if frame.layout.site != peer.name:
            raise ProtocolError(
                f'STATE of site {frame.layout.site!r} on the link of {peer.name!r}: a bridge '
                'sends only its own site')
        self._take_state(frame.link_seq, frame.send_ns, frame.source_ns, frame.payload,
                         frame.layout, recv_ns)

    def on_datagram(self, datagram: bytes, address: Address, recv_ns: int) -> None:
        """Take one of the peer's datagrams (the datagram thread); raise DatagramRefused."""
        datagrams = self.datagrams
        if datagrams is None:  # Routed here only by its path: cannot happen.
            raise DatagramRefused(UNKNOWN_CONNECTION, 'this connection has no datagrams')
        opened = datagrams.unseal(datagram, address)
        if opened.kind is DatagramKind.PROBE:
            return
        if not self.ready_sent:
            raise DatagramRefused(BEFORE_READY, f'link_seq {opened.counter}')
        try:
            layout = cdr.check(opened.payload)
        except MalformedStateMatrix as error:
            raise DatagramRefused(BAD_MATRIX, str(error)) from None
        if layout.site != self.peer.name:
            raise DatagramRefused(BAD_MATRIX, f'site {layout.site!r} on the link of '
                                  f'{self.peer.name!r}')
        self._take_state(opened.counter, opened.send_ns, opened.source_ns, opened.payload,
                         layout, recv_ns)

    def _take_state(self, link_seq: int, send_ns: int, source_ns: int, payload: bytes,
                    layout: cdr.Layout, recv_ns: int) -> None:
        peer = self.peer
        # Finite: READY (hence any STATE) follows the first echoes of this very connection.
        offset_s = self.clock.offset_s
        delay_s = (recv_ns - send_ns) * 1e-9 + offset_s
        received = Received(
            peer=peer.name, payload=payload, layout=layout, link_seq=link_seq,
            send_ns=send_ns, recv_ns=recv_ns, source_ns=source_ns,
            delay_s=delay_s, rtt_s=self.clock.rtt_s, clock_offset_s=offset_s,
            connected_epoch=self.epoch)
        if self.datagrams is None:
            self.deliver(received)
        else:  # Two readers (stream, datagrams): check and hand over as one.
            with self._deliver_lock:
                with peer.lock:
                    fresh = peer.latest.admit(link_seq)
                if fresh:
                    self.deliver(received)
            if not fresh:  # A newer one went up already: counted (reordered), not delivered.
                with peer.lock:
                    peer.sequence.add(link_seq)
                return
        # The statistics after the republication, which they would only delay.
        with peer.lock:
            peer.sequence.add(link_seq)
            peer.delays.add(delay_s)

    def _on_echo_reply(self, frame: protocol.EchoReply, recv_ns: int) -> None:
        sent_ns = self.outstanding.pop(frame.echo_id, None)
        if sent_ns is None:
            LOGGER.debug('link %s: echo %d answered late, ignored', self.peer.name,
                         frame.echo_id)
            return
        if sent_ns != frame.t1_ns:
            raise ProtocolError(
                f'echo {frame.echo_id} came back with t1 {frame.t1_ns}, sent {sent_ns}')
        try:
            with self.peer.lock:  # The snapshot reads them.
                sample = self.clock.add(frame.t1_ns, frame.t2_ns, frame.t3_ns, recv_ns)
                self.path.add(sample.rtt_s)
        except AccountingError as error:
            raise ProtocolError(f'echo {frame.echo_id}: {error}') from None
        self.echo_replies += 1
        if not self.ready_sent and self.echo_replies >= INITIAL_ECHOES:
            self.ready_sent = True
            self.channel.send(protocol.encode_ready())

    def _send_echo(self) -> None:
        with self.channel.lock:  # Id, stamp and write together: replies match in order.
            self.echo_id = (self.echo_id + 1) & 0xFFFFFFFF
            t1_ns = self.clock_ns()
            self.outstanding[self.echo_id] = t1_ns
            while len(self.outstanding) > _OUTSTANDING_ECHOES:
                del self.outstanding[next(iter(self.outstanding))]
            self.channel.send(protocol.encode_echo_request(
                protocol.EchoRequest(self.echo_id, t1_ns)))
            if self.datagrams is not None and self.peer_ready:
                self.datagrams.send_probe()  # The peer has our key by its READY.

    def _housekeep(self) -> None:
        try:
            self._keep_house()
        except OSError as error:  # The socket broke: stop it, the reader ends the link.
            LOGGER.debug('link %s: write failed: %s', self.peer.name, error)
            self.channel.shutdown()

    def _keep_house(self) -> None:
        config, channel = self.config, self.channel
        for _ in range(INITIAL_ECHOES - 1):
            self._send_echo()  # Back to back, each its own write, each timed on its own.
        next_beat = time.monotonic()
        user_timeout_for: float | None = None  # The dead-link timeout it was set for.
        while not self._closed.is_set():
            now = time.monotonic()
            silent_s = now - self.last_rx
            dead_timeout_s = self.dead_timeout_s
            if silent_s > dead_timeout_s:
                self.closed_reason = (
                    f'no frame for {silent_s:.2f} s (dead-link timeout {dead_timeout_s:.2f} s '
                    f'at a smoothed round trip of {self.path.srtt_s:.3f} s): path is dead')
                channel.shutdown()
                return
            if (user_timeout_for is None or abs(dead_timeout_s - user_timeout_for)
                    > _USER_TIMEOUT_SLACK * dead_timeout_s):
                set_user_timeout(channel.sock, dead_timeout_s)
                user_timeout_for = dead_timeout_s
            if now >= next_beat:
                self._send_echo()
                next_beat = now + config.heartbeat_period_s
            timeout = max(0.0, min(next_beat, self.last_rx + dead_timeout_s)
                          - time.monotonic())
            if channel.pending:
                if channel.wait_writable(timeout):
                    channel.write_pending()
                    self.flush_states()
            else:
                self._wake.wait(timeout)
                self._wake.clear()
