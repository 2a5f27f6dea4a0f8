"""The datagram side of TLS links (``datagrams: true``): one UDP port, one path per connection.

Pure module (no rclpy, no messages). ``DatagramPort`` is the engine's one UDP socket (a server
binds its TCP listen port's number, a dialler any port): it sends sealed datagrams without
blocking, and its reader thread routes each one it receives by the sender's connection id to
that connection, or refuses it. ``DatagramPath`` is one connection's: its own fresh key
(``swarm_bridge.link.sealing``), given to the peer over the TLS link in a DATAGRAM_KEY frame,
the peer's key once it comes, and the address its datagrams go to: for a dialler the server's
(the TCP peer's host, the UDP port its key frame names), for an acceptor the address of the
dialler's newest authenticated datagram (so a NAT in between is no matter: the dialler probes
every heartbeat; a datagram delayed behind a later one of its kind never moves it back).
Every refused datagram is counted and logged per cause in the engine's
``FaultLog`` (source ``datagrams``), never delivered.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import enum
import logging
import socket
import threading

from swarm_bridge import protocol
from swarm_bridge.errors import BridgeError, DatagramRefused, LinkError, ProtocolError
from swarm_bridge.link.sealing import (connection_id_of, DatagramKey, MAX_UDP_PAYLOAD,
                                       NOT_TAKEN, Opened, Opener, Sealer, STATE_OVERHEAD,
                                       TOO_LARGE, UNKNOWN_ADDRESS, UNKNOWN_CONNECTION)
from swarm_msgs_py.fault_log import FaultLog, log_events

LOGGER = logging.getLogger(__name__)
SOURCE = 'datagrams'  # The FaultLog source every refused datagram is counted under.
Address = tuple[str, int]
# A connection's handler of a datagram sent under its peer's key: raises DatagramRefused.
Receiver = Callable[[bytes, Address, int], None]


class Sending(enum.Enum):
    """What became of a matrix given to ``DatagramPath.send_state``."""

    SENT = 'left as a datagram'
    ON_STREAM = 'not for a datagram (no address yet, too large): the TLS stream takes it'
    DROPPED = 'the socket did not take it (counted in send_failures): lost, not late'


class DatagramPort:
    """The engine's UDP socket: sends datagrams, reads them on a thread, routes them."""

    def __init__(self, host: str, port: int, max_bytes: int, failures: FaultLog,
                 clock_ns: Callable[[], int]) -> None:
        """Bind UDP ``host:port`` (0: any); raise LinkError if it cannot."""
        family = socket.AF_INET6 if ':' in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as error:
            self.sock.close()
            raise LinkError(f'cannot bind UDP {host}:{port} for datagrams: {error}') from None
        self.port: int = self.sock.getsockname()[1]
        self.max_bytes = max_bytes
        self.failures = failures
        self.clock_ns = clock_ns
        self.send_failures = 0
        self.taken = 0  # Datagrams that passed every check (tests, the bench).
        self._routes: dict[int, Receiver] = {}
        self._lock = threading.Lock()
        self._stopping = False

    def register(self, connection_id: int, receiver: Receiver) -> None:
        """Route the datagrams of the peer's ``connection_id`` to ``receiver``.

        Raise ProtocolError if another connection's datagrams already go by that id: a peer
        that announces a live connection's id must not take that connection's datagrams.
        """
        with self._lock:
            if connection_id in self._routes:
                raise ProtocolError(f'DATAGRAM_KEY announces connection id {connection_id:#x}, '
                                    "another connection's")
            self._routes[connection_id] = receiver

    def unregister(self, connection_id: int) -> None:
        """Route ``connection_id``'s datagrams nowhere (refused as of no current connection)."""
        with self._lock:
            self._routes.pop(connection_id, None)

    def send(self, datagram: bytes, address: Address) -> bool:
        """Send ``datagram`` now or never (a full socket buffer drops it: lost, not late).

        Return whether it left; one that did not is counted in ``send_failures`` (and the
        receiver counts its matrix lost).
        """
        try:
            self.sock.sendto(datagram, socket.MSG_DONTWAIT, address)
        except OSError as error:  # BlockingIOError included.
            self.send_failures += 1
            if self.send_failures == 1 or self.send_failures % 100 == 0:
                LOGGER.warning('datagram to %s:%d not sent: %s (%d so far)', address[0],
                               address[1], error, self.send_failures)
            return False
        return True

    def run(self) -> None:
        """Read and route datagrams until ``close`` (the engine's datagram thread)."""
        buffer = bytearray(MAX_UDP_PAYLOAD + 1)
        view = memoryview(buffer)
        while not self._stopping:
            try:
                size, address = self.sock.recvfrom_into(buffer)
            except OSError:
                if self._stopping:
                    return
                continue  # An ICMP error of an earlier send (port unreachable): not ours.
            recv_ns = self.clock_ns()
            if self._stopping:
                return
            try:
                if size > self.max_bytes:
                    raise DatagramRefused(TOO_LARGE, f'{size} bytes, over {self.max_bytes}')
                datagram = bytes(view[:size])
                connection_id = connection_id_of(datagram)
                with self._lock:
                    receiver = self._routes.get(connection_id)
                if receiver is None:
                    raise DatagramRefused(UNKNOWN_CONNECTION, f'connection id {connection_id:#x}')
                receiver(datagram, address[:2], recv_ns)
                self.taken += 1
            except DatagramRefused as refused:
                self.refuse(refused, address[:2])
            except BridgeError as error:  # e.g. its accounting: this datagram, not the thread
                self.refuse(DatagramRefused(NOT_TAKEN, str(error)), address[:2])

    def refuse(self, refused: DatagramRefused, address: Address) -> None:
        """Count and log (per cause) a datagram that is not delivered."""
        log_events(LOGGER, [self.failures.occurred(
            SOURCE, refused.cause, f'{refused} [{address[0]}:{address[1]}]')])

    def close(self) -> None:
        """End the reader thread (its wait returns) and close the socket."""
        self._stopping = True
        with contextlib.suppress(OSError):  # Unconnected UDP: ENOTCONN, but it wakes readers.
            self.sock.shutdown(socket.SHUT_RDWR)

    def release(self) -> None:
        """Close the socket once the reader thread has ended."""
        self.sock.close()


class DatagramPath:
    """One connection's datagrams: its key, the peer's, the address they go to.

    ``peer_host`` is the TCP peer's address for a dialled connection (the server's datagrams
    must come from it, from the port its key frame names), None for an accepted one (the
    dialler's address is learned from its authenticated datagrams).
    """

    def __init__(self, port: DatagramPort, peer_host: str | None, peer_name: str) -> None:
        """Draw this side's fresh key for the connection."""
        self.port = port
        self.own_key = DatagramKey.fresh()
        self.peer_name = peer_name
        self.dialled = peer_host is not None
        self._peer_host = peer_host
        self._sealer = Sealer(self.own_key)
        self.opener: Opener | None = None
        self.address: Address | None = None  # Where this side's datagrams go.
        self.send_limit = port.max_bytes  # Ours or the peer's max_datagram_bytes, the smaller.

    def key_frame(self) -> bytes:
        """Encode the DATAGRAM_KEY frame that gives the peer this side's key."""
        return protocol.encode_datagram_key(protocol.DatagramKeyFrame(
            self.own_key.connection_id, self.port.port, self.port.max_bytes, self.own_key.key))

    def take_key(self, frame: protocol.DatagramKeyFrame, receiver: Receiver) -> None:
        """Take the peer's key (once per connection) and route its datagrams to ``receiver``."""
        if self.opener is not None:
            raise ProtocolError('a second DATAGRAM_KEY on one connection')
        if frame.max_datagram_bytes < STATE_OVERHEAD:
            raise ProtocolError(f'peer takes datagrams of at most {frame.max_datagram_bytes} '
                                'bytes: none would fit')
        key = DatagramKey(frame.connection_id, frame.key)
        self.send_limit = min(self.port.max_bytes, frame.max_datagram_bytes)
        if self._peer_host is not None:
            if not 1 <= frame.udp_port <= 65535:
                raise ProtocolError(f'DATAGRAM_KEY names UDP port {frame.udp_port}')
            self.address = (self._peer_host, frame.udp_port)
        opener = Opener(key, self.port.max_bytes)
        self.port.register(key.connection_id, receiver)  # Before: close unregisters its id.
        self.opener = opener

    def unseal(self, datagram: bytes, address: Address) -> Opened:
        """Authenticate the peer's datagram from ``address``; raise DatagramRefused if not.

        A dialler takes datagrams from the server's address only; an acceptor sends to the
        address of the dialler's newest authenticated datagram: one delayed behind a later one
        of its kind (from an address the dialler has left) is delivered but moves nothing.
        """
        opener = self.opener
        if opener is None:  # Routed between register and the opener's assignment.
            raise DatagramRefused(UNKNOWN_CONNECTION, 'no key yet')
        if self.dialled and address != self.address:
            raise DatagramRefused(UNKNOWN_ADDRESS, f'expected {self.address}')
        opened = opener.unseal(datagram)
        if not self.dialled and address != self.address and (
                opened.newest or self.address is None):
            LOGGER.info('link %s: datagrams go to %s:%d (%s)', self.peer_name, address[0],
                        address[1], 'learned' if self.address is None else 'moved')
            self.address = address
        return opened

    def send_state(self, link_seq: int, send_ns: int, source_ns: int,
                   payload: bytes) -> Sending:
        """Send a matrix as a datagram; say whether it left, goes on the stream, or dropped."""
        address = self.address
        if address is None or len(payload) + STATE_OVERHEAD > self.send_limit:
            return Sending.ON_STREAM
        if self.port.send(self._sealer.seal_state(link_seq, send_ns, source_ns, payload),
                          address):
            return Sending.SENT
        return Sending.DROPPED

    def send_probe(self) -> None:
        """Dialler: send a probe to the server (its address, and a NAT's mapping, kept)."""
        if self.dialled and self.address is not None:
            self.port.send(self._sealer.seal_probe(), self.address)

    def close(self) -> None:
        """Route the peer's datagrams of this connection nowhere any more."""
        if self.opener is not None:
            self.port.unregister(self.opener.key.connection_id)
