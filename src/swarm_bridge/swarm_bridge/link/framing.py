"""Frames over one connected socket, TLS or plain: the byte stream side of a link.

Pure module (no rclpy, no messages). TLS runs on ``ssl.SSLObject`` over memory buffers, every
use of it under the channel's lock, so the reader and the writers never touch the TLS state at
the same time (OpenSSL does not allow that); socket reads happen outside the lock, writes are
non-blocking (``MSG_DONTWAIT``). Before the hellos, nothing blocks at all (``start_tls``,
``receive_nowait``, ``take_handshake_frame``: the lobby serves many connections on one
thread); after, the reader blocks in ``read_frame``.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import select
import socket
import ssl
import struct
import threading
import time
from typing import Any

from swarm_bridge import protocol
from swarm_bridge.errors import LinkClosed, ProtocolError

# struct tcp_info (linux/tcp.h): eight one-byte fields, then u32 fields; tcpi_rtt (us) is the
# sixteenth of those.
_TCP_INFO_RTT = struct.Struct('=I')
_TCP_INFO_RTT_OFFSET = 8 + 4 * 15
_TCP_INFO_RTT_END = _TCP_INFO_RTT_OFFSET + _TCP_INFO_RTT.size


def tune_socket(sock: socket.socket, dead_timeout_s: float) -> None:
    """No Nagle (one frame, one segment, now); let the kernel give up on a silent path too."""
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for option, value in (('TCP_KEEPIDLE', 1), ('TCP_KEEPINTVL', 1), ('TCP_KEEPCNT', 3)):
        if hasattr(socket, option):
            sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, option), value)
    set_user_timeout(sock, dead_timeout_s)


def set_user_timeout(sock: socket.socket, dead_timeout_s: float) -> None:
    """Let the kernel drop data unacknowledged for twice the dead-link timeout (at least 1 s)."""
    if hasattr(socket, 'TCP_USER_TIMEOUT'):  # Linux only.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_USER_TIMEOUT,
                        max(1000, int(2000 * dead_timeout_s)))


def kernel_rtt_s(sock: socket.socket) -> float | None:
    """Return the kernel's smoothed round trip of a connected TCP socket (TCP_INFO), or None."""
    if not hasattr(socket, 'TCP_INFO'):  # Linux only.
        return None
    try:
        info = sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, _TCP_INFO_RTT_END)
    except OSError:
        return None
    if len(info) < _TCP_INFO_RTT_END:
        return None
    (rtt_us,) = _TCP_INFO_RTT.unpack_from(info, _TCP_INFO_RTT_OFFSET)
    return rtt_us * 1e-6 if rtt_us > 0 else None


def remaining(deadline: float) -> float:
    """Return the seconds left until ``deadline`` (monotonic); raise TimeoutError past it."""
    left = deadline - time.monotonic()
    if left <= 0:
        raise TimeoutError('timed out')
    return left


class Channel:
    """Frames over one connected socket, TLS or plain; safe for one reader and many writers.

    ``send`` never blocks: what the socket does not take at once stays in ``pending`` until
    ``write_pending`` (called by the connection's housekeeping thread when the socket is
    writable). ``lock`` (re-entrant) guards the TLS object, ``pending`` and the socket's
    writes; callers may hold it around several sends to keep their frames in order.
    """

    _READ_SIZE = 65536

    def __init__(self, sock: socket.socket, max_frame_bytes: int,
                 clock_ns: Callable[[], int]) -> None:
        """Frame ``sock`` (made blocking: waits are polls, writes never block)."""
        sock.settimeout(None)
        self.sock = sock
        self.clock_ns = clock_ns
        self.max_frame_bytes = max_frame_bytes
        self.lock = threading.RLock()
        self.pending = bytearray()
        self._tls: ssl.SSLObject | None = None  # Set once its handshake is done.
        self._tls_handshake: ssl.SSLObject | None = None
        self._incoming = ssl.MemoryBIO()
        self._outgoing = ssl.MemoryBIO()
        self._frames = bytearray()
        self._read_buffer = bytearray(self._READ_SIZE)
        self._arrived_ns = 0
        self._shut = False

    def start_tls(self, context: ssl.SSLContext, server_hostname: str | None) -> bool:
        """Begin the TLS handshake (a client writes its hello); return True once it is done.

        Then ``continue_tls`` after each ``receive_nowait``; raise ssl errors as they come.
        """
        self._tls_handshake = context.wrap_bio(self._incoming, self._outgoing,
                                               server_side=server_hostname is None,
                                               server_hostname=server_hostname)
        return self.continue_tls()

    def continue_tls(self) -> bool:
        """Take the TLS handshake as far as what has arrived allows; True once it is done."""
        tls = self._tls_handshake
        if tls is None:
            raise LinkClosed('no TLS handshake started')
        try:
            tls.do_handshake()
        except ssl.SSLWantReadError:
            self._write_tls_output()
            return False
        except ssl.SSLError:
            # Let the peer see the alert (unknown CA, bad certificate) before we close.
            with contextlib.suppress(OSError):
                self._write_tls_output()
            raise
        self._write_tls_output()
        self._tls = tls
        return True

    def _write_tls_output(self) -> None:
        with self.lock:
            if self._outgoing.pending:
                self._write(self._outgoing.read())

    def receive_nowait(self) -> bool:
        """Take what the socket holds now, without waiting; False if nothing.

        For the handshake (``take_handshake_frame`` next). Raise LinkClosed at the end of the
        stream, OSError if the socket broke.
        """
        try:
            count = self.sock.recv_into(self._read_buffer, 0, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        if count == 0:
            raise LinkClosed('connection closed by the peer')
        self._arrived_ns = self.clock_ns()
        chunk = memoryview(self._read_buffer)[:count]
        if self._tls_handshake is None:
            self._frames += chunk
        else:
            with self.lock:
                self._incoming.write(chunk)
        return True

    def take_handshake_frame(self, kinds: frozenset[protocol.FrameKind]) -> protocol.Frame | None:
        """Return the first frame once it is whole, None until then.

        Its head is checked as soon as it arrives (``protocol.check_handshake_head``): a frame
        of another kind, or longer than a hello, is refused (ProtocolError) before its body is
        read, and never decoded.
        """
        tls = self._tls
        if tls is not None and (self._incoming.pending or tls.pending()):
            with self.lock:
                self._frames += self._decrypt(tls)
        frames = self._frames
        head = protocol.PREFIX.size + protocol.HEAD.size
        if len(frames) < protocol.PREFIX.size:
            return None
        protocol.check_handshake_head(bytes(frames[:head]), kinds)
        end = protocol.PREFIX.size + protocol.frame_length(
            bytes(frames[:protocol.PREFIX.size]), protocol.HANDSHAKE_FRAME_BYTES)
        if len(frames) < end:
            return None
        payload = bytes(frames[protocol.PREFIX.size:end])
        del frames[:end]
        return protocol.decode(payload)

    def peer_certificate(self) -> dict[str, Any] | None:
        """Return the peer's certificate as ``ssl.SSLSocket.getpeercert`` does; None if plain."""
        return self._tls.getpeercert() if self._tls is not None else None

    def read_frame(self) -> tuple[protocol.Frame, int]:
        """Read one whole frame and the wall-clock ns its last bytes arrived (after the hellos).

        Block until a frame or a ``shutdown``; raise ProtocolError if the frame is bad,
        LinkClosed at the end of the stream.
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
                self._frames += self._receive_raw()
                continue
            with self.lock:
                # Records already read (several arrived in one chunk); most often none, and
                # asking OpenSSL would cost an exception.
                data = (self._decrypt(tls) if self._incoming.pending or tls.pending()
                        else b'')
            if not data:
                chunk = self._receive_raw()
                with self.lock:
                    self._incoming.write(chunk)
                    data = self._decrypt(tls)
            self._frames += data

    def _receive_raw(self) -> memoryview:
        """One blocking socket read; stamps its arrival."""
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
                raise ProtocolError(f'TLS record rejected: {error}') from None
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
            if self.wait_writable(remaining(deadline)):
                self.write_pending()

    def shutdown(self) -> None:
        """Wake a blocked reader and stop the connection (from any thread)."""
        if not self._shut:
            self._shut = True
            with contextlib.suppress(OSError):
                self.sock.shutdown(socket.SHUT_RDWR)
