"""Frames over one connected socket, TLS or plain: the byte stream side of a link.

Pure module (no rclpy, no messages). TLS runs on ``ssl.SSLObject`` over memory buffers, every
use of it under the channel's lock, so the reader and the writers never touch the TLS state at
the same time (OpenSSL does not allow that); socket reads happen outside the lock, writes are
non-blocking (``MSG_DONTWAIT``).
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import select
import socket
import ssl
import threading
import time
from typing import Any

from swarm_bridge import protocol
from swarm_bridge.errors import LinkClosed, ProtocolError


def tune_socket(sock: socket.socket, dead_timeout_s: float) -> None:
    """No Nagle (one frame, one segment, now); let the kernel give up on a silent path too."""
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for option, value in (('TCP_KEEPIDLE', 1), ('TCP_KEEPINTVL', 1), ('TCP_KEEPCNT', 3),
                          ('TCP_USER_TIMEOUT', max(1000, int(2000 * dead_timeout_s)))):
        if hasattr(socket, option):
            sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, option), value)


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
            self.sock.settimeout(remaining(deadline))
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
