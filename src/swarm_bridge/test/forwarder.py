"""A TCP forwarder on loopback for link tests: delay, stall, cut and restore a path.

Each accepted connection gets its own upstream connection and one thread per direction.
``stall`` stops forwarding and keeps every socket open (a silent path: bytes wait, new
connections are accepted but stay silent too); ``cut`` closes every connection and refuses
new ones until ``restore`` listens on the same port again.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time


class Forwarder:
    """Forward 127.0.0.1:``port`` to 127.0.0.1:``upstream_port``, each chunk ``delay_s`` late."""

    def __init__(self, upstream_port: int, delay_s: float = 0.0) -> None:
        self.upstream_port = upstream_port
        self.delay_s = delay_s
        self.accepted = 0
        self._forwarding = threading.Event()
        self._forwarding.set()
        self._lock = threading.Lock()
        self._sockets: list[socket.socket] = []  # Every one, closed by cut.
        self._open: set[tuple[socket.socket, socket.socket]] = set()  # Connections forwarding.
        self._listener = socket.create_server(('127.0.0.1', 0))
        self.port = self._listener.getsockname()[1]
        threading.Thread(target=self._accept, args=(self._listener,), daemon=True).start()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
                upstream = socket.create_connection(('127.0.0.1', self.upstream_port), 5)
            except OSError:
                return  # Cut or closed (or the upstream is gone: the client sees EOF).
            pair = (client, upstream)
            with self._lock:
                self.accepted += 1
                self._sockets += pair
                self._open.add(pair)
            for source, sink in (pair, pair[::-1]):
                threading.Thread(target=self._pump, args=(pair, source, sink),
                                 daemon=True).start()

    def _pump(self, pair: tuple[socket.socket, socket.socket], source: socket.socket,
              sink: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := source.recv(65536):
                time.sleep(self.delay_s)  # The emulated path: every byte at least this late.
                self._forwarding.wait()
                sink.sendall(data)
        with self._lock:  # One end closed: close the whole connection.
            self._open.discard(pair)
        for sock in pair:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)

    def stall(self) -> None:
        """Stop forwarding; connections stay open."""
        self._forwarding.clear()

    def resume(self) -> None:
        """Forward again, what was held first."""
        self._forwarding.set()

    def cut(self) -> int:
        """Close every connection and stop listening; return how many connections were open."""
        with contextlib.suppress(OSError):
            self._listener.shutdown(socket.SHUT_RDWR)
        self._listener.close()
        with self._lock:
            sockets, self._sockets = self._sockets, []
            was_open, self._open = len(self._open), set()
        for sock in sockets:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        return was_open

    def restore(self) -> None:
        """Listen on the same port again."""
        self._listener = socket.create_server(('127.0.0.1', self.port))
        threading.Thread(target=self._accept, args=(self._listener,), daemon=True).start()

    def close(self) -> None:
        """Cut everything and let held bytes go (they find closed sockets)."""
        self.cut()
        self.resume()
