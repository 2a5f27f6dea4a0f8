"""A scripted peer bridge over plain TCP: a dialler of protocol version 2 that a test drives.

It answers the bridge's echoes as a peer whose clock runs ``offset_ns`` ahead (every
``slow_echoes``-th pattern entry held back ``slow_echo_s``, as an outbound queue would, its
t3 stamped before the wait), and sends whatever frames the test gives it.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time

from swarm_bridge import protocol
from swarm_bridge.errors import LinkClosed, ProtocolError

HELLO_TIMEOUT_S = 5.0


def hello(site: str, session_id: int = 7) -> bytes:
    """Return the HELLO frame of ``site``."""
    return protocol.encode_hello(protocol.Hello(site, session_id,
                                                int(protocol.REQUIRED_CAPABILITIES), 1 << 20))


class FakePeer:
    """Dial 127.0.0.1:``port`` as ``site``; ``ready`` is set once the bridge said READY.

    ``slow_pattern``: for the n-th echo (from 0), ``slow_pattern[n % len]`` True holds the
    reply ``slow_echo_s`` (its t2 and t3 stamped on receipt); empty: every reply at once.
    """

    def __init__(self, port: int, site: str = 'ucla', offset_ns: int = 0,
                 slow_pattern: tuple[bool, ...] = (), slow_echo_s: float = 0.03) -> None:
        self.offset_ns = offset_ns
        self.slow_pattern = slow_pattern
        self.slow_echo_s = slow_echo_s
        self.ready = threading.Event()
        self.closed = threading.Event()
        self.bye = ''
        self.echoes = 0
        self.replies: set[int] = set()
        self._probes = 0
        self._send_lock = threading.Lock()
        self.sock = socket.create_connection(('127.0.0.1', port), timeout=HELLO_TIMEOUT_S)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # As a bridge does.
        self.sock.sendall(hello(site))
        self._buffer = b''
        first = self._read_frame()
        if isinstance(first, protocol.Bye):
            self.sock.close()
            raise LinkClosed(f'refused: {first.reason}')
        self.sock.settimeout(None)
        self._reader = threading.Thread(target=self._read, daemon=True, name='fake-peer')
        self._reader.start()

    def clock_ns(self) -> int:
        """Return the peer's clock: local wall clock plus ``offset_ns``."""
        return time.time_ns() + self.offset_ns

    def _read_frame(self) -> protocol.Frame:
        while True:
            if len(self._buffer) >= 4:
                end = 4 + protocol.frame_length(self._buffer[:4], 1 << 26)
                if len(self._buffer) >= end:
                    frame = protocol.decode(self._buffer[4:end])
                    self._buffer = self._buffer[end:]
                    return frame
            chunk = self.sock.recv(65536)
            if not chunk:
                raise LinkClosed('closed')
            self._buffer += chunk

    def _read(self) -> None:
        with contextlib.suppress(OSError, LinkClosed, ProtocolError):
            while True:
                frame = self._read_frame()
                if isinstance(frame, protocol.EchoRequest):
                    self._answer(frame)
                elif isinstance(frame, protocol.EchoReply):
                    self.replies.add(frame.echo_id)
                elif isinstance(frame, protocol.Ready):
                    self.ready.set()
                elif isinstance(frame, protocol.Bye):
                    self.bye = frame.reason
        self.closed.set()

    def _answer(self, request: protocol.EchoRequest) -> None:
        t2 = self.clock_ns()
        reply = protocol.encode_echo_reply(protocol.EchoReply(request.echo_id, request.t1_ns,
                                                              t2, t2))
        slow = self.slow_pattern and self.slow_pattern[self.echoes % len(self.slow_pattern)]
        self.echoes += 1
        if slow:
            threading.Timer(self.slow_echo_s, self.send, (reply,)).start()
        else:
            self.send(reply)

    def send(self, frame: bytes) -> None:
        """Write ``frame`` (whole, from any thread); a closed socket is ignored."""
        with self._send_lock, contextlib.suppress(OSError):
            self.sock.sendall(frame)

    def probe(self, timeout_s: float = 5.0) -> bool:
        """Echo the bridge; return True once answered, False if the link closed first.

        Frames sent before it have all been handled when it returns.
        """
        self._probes += 1
        echo_id = 0x8000_0000 + self._probes  # Not one of the bridge's own.
        self.send(protocol.encode_echo_request(protocol.EchoRequest(echo_id, 0)))
        deadline = time.monotonic() + timeout_s
        while echo_id not in self.replies and not self.closed.wait(0.002):
            if time.monotonic() > deadline:
                raise TimeoutError('the bridge neither answered nor closed')
        return echo_id in self.replies

    def send_state(self, link_seq: int, payload: bytes, delay_s: float = 0.0) -> None:
        """Send a STATE frame that looks ``delay_s`` old on arrival (send_ns set back)."""
        send_ns = self.clock_ns() - round(delay_s * 1e9)
        self.send(protocol.encode_state(link_seq, send_ns, send_ns, payload))

    def close(self) -> None:
        """Close the connection."""
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()
        self._reader.join(5)
