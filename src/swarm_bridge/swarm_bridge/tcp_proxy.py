"""A toxiproxy-style TCP proxy: delay, jitter, bandwidth limits, stalls and cuts, no root.

Pure module (no rclpy, no messages). ``TcpProxy`` listens on ``listen``, opens one connection
to ``upstream`` per accepted client and forwards bytes both ways through "toxics" that can be
changed live from any thread:

- ``delay_s`` + ``jitter_s``: every chunk read from one side is released to the other at its
  arrival time + ``delay_s`` +- uniform ``jitter_s`` (never below arrival), but never before
  the chunk ahead of it, so jitter never reorders the byte stream;
- ``rate_bps``: at most this many bytes per second (0: unlimited), paced in pieces of 10 ms;
- ``stalled``: nothing is forwarded, connections stay open (the path goes silent, as through
  a blackhole); what arrives meanwhile is held (up to ``buffer_bytes`` per direction and
  connection, then TCP flow control pushes back) and delivered on resume;
- ``cut()``: every proxied connection is closed at once (FIN; RST with ``reset=True``) and
  new ones are refused (the port is held, bound but not listening, so a connect gets
  ECONNREFUSED) until ``restore()``; ``reset()`` aborts every connection with RST but keeps
  accepting.

Directions: ``upstream`` is client -> upstream server, ``downstream`` is upstream server ->
client. A half-close (FIN) and a reset are passed on in stream order, after the data ahead of
them, so they are delayed and stalled like data. A delayed chunk leaves up to 1 ms late (the
loop sleeps in epoll, 1 ms resolution). Everything runs on an asyncio loop in one
thread of the proxy's own; ``stop()`` closes every socket and joins it (bounded). ``main`` is
the ``tcp_proxy`` command (see the package README, "TCP proxy").
"""

from __future__ import annotations

import argparse
import asyncio
from collections import deque
from collections.abc import Coroutine, Sequence
import contextlib
from dataclasses import dataclass, replace
import enum
import errno
import logging
import math
import random
import signal
import socket
import struct
import sys
import threading
from types import FrameType, TracebackType
from typing import Any, TypeVar

LOGGER = logging.getLogger('swarm_bridge.tcp_proxy')
DIRECTIONS = ('upstream', 'downstream')
_CHUNK_BYTES = 65536
_PACE_S = 0.01  # A rate-limited direction writes pieces worth this long at its rate.
_MAX_DELAY_S = 60.0
_LINGER_RESET = struct.pack('ii', 1, 0)  # SO_LINGER on, 0 s: close() sends RST.
_T = TypeVar('_T')
Address = tuple[str, int]


class ProxyError(Exception):
    """The proxy cannot do what was asked (bad address or value, port in use, not running)."""


@dataclass(frozen=True)
class Toxics:
    """What one direction of the proxy does to the bytes it forwards.

    Attributes:
        delay_s: Added to every chunk's release time (after its arrival), s.
        jitter_s: Each chunk's delay varies uniformly within +-jitter_s (never below 0; order
            is kept, so a chunk waits for the one ahead of it), s.
        rate_bps: Bandwidth limit in bytes per second (not bits); 0 means unlimited.
        stalled: True while nothing is forwarded (connections stay open, bytes are held).

    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    rate_bps: float = 0.0
    stalled: bool = False

    def __post_init__(self) -> None:
        """Raise ProxyError naming the first value out of range."""
        for name, limit in (('delay_s', _MAX_DELAY_S), ('jitter_s', _MAX_DELAY_S),
                            ('rate_bps', math.inf)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ProxyError(f'{name} must be a number, got {value!r}')
            if not (0.0 <= value <= limit and math.isfinite(value)):
                raise ProxyError(f'{name} {value} is outside 0..{limit:g}')
        if not isinstance(self.stalled, bool):
            raise ProxyError(f'stalled must be True or False, got {self.stalled!r}')

    def describe(self) -> str:
        """One line: ``delay_ms=.. jitter_ms=.. rate_bps=.. stalled=yes|no``."""
        return (f'delay_ms={self.delay_s * 1000:g} jitter_ms={self.jitter_s * 1000:g} '
                f'rate_bps={self.rate_bps:g} stalled={"yes" if self.stalled else "no"}')


@dataclass(frozen=True)
class ProxyStats:
    """Counters of the proxy since it was made.

    Attributes:
        upstream_bytes: Bytes written towards the upstream server.
        downstream_bytes: Bytes written towards the clients.
        held_upstream_bytes: Bytes read from clients, not yet written upstream (delay, stall).
        held_downstream_bytes: Bytes read from upstream, not yet written to clients.
        accepted: Client connections accepted.
        active: Proxied connections open now.
        upstream_failures: Accepted clients closed because the upstream connect failed.
        cut: True while the proxy is cut (refusing connections).

    """

    upstream_bytes: int
    downstream_bytes: int
    held_upstream_bytes: int
    held_downstream_bytes: int
    accepted: int
    active: int
    upstream_failures: int
    cut: bool

    def describe(self) -> str:
        """One line of ``key=value`` pairs."""
        return (f'accepted={self.accepted} active={self.active} '
                f'upstream_bytes={self.upstream_bytes} '
                f'downstream_bytes={self.downstream_bytes} '
                f'held_upstream_bytes={self.held_upstream_bytes} '
                f'held_downstream_bytes={self.held_downstream_bytes} '
                f'upstream_failures={self.upstream_failures} cut={"yes" if self.cut else "no"}')


def check_address(address: Address, what: str, allow_port_zero: bool) -> Address:
    """Return ``(host, port)`` if usable, else raise ProxyError naming ``what`` and the fault."""
    if not (isinstance(address, tuple) and len(address) == 2):
        raise ProxyError(f'{what} {address!r} is not a (host, port) pair')
    host, port = address
    if not isinstance(host, str) or not host:
        raise ProxyError(f'{what} host {host!r} is empty or not text')
    low = 0 if allow_port_zero else 1
    if isinstance(port, bool) or not isinstance(port, int) or not low <= port <= 65535:
        raise ProxyError(f'{what} port {port!r} is outside {low}..65535')
    return host, port


def parse_address(text: str, what: str, allow_port_zero: bool) -> Address:
    """Parse ``HOST:PORT`` (IPv6 as ``[::1]:PORT``); raise ProxyError naming the problem."""
    host, sep, port_text = text.strip().rpartition(':')
    if not sep or not host or not port_text:
        raise ProxyError(f'{what} {text!r} is not HOST:PORT')
    if host.startswith('[') and host.endswith(']'):
        host = host[1:-1]
    elif ':' in host:
        raise ProxyError(f'{what} {text!r}: write an IPv6 host in brackets, [::1]:PORT')
    if not port_text.isdigit():
        raise ProxyError(f'{what} {text!r}: port {port_text!r} is not a number')
    return check_address((host, int(port_text)), what, allow_port_zero)


def format_address(address: Address) -> str:
    """``host:port``, with an IPv6 host in brackets."""
    host, port = address
    return f'[{host}]:{port}' if ':' in host else f'{host}:{port}'


class _End(enum.Enum):
    """Stream events passed on in order after the data ahead of them."""

    EOF = 'end of stream'
    RESET = 'connection reset'


class _Abort(Exception):
    """A proxied connection must end now, with RST on both sides."""


@dataclass
class _Counts:
    upstream_bytes: int = 0
    downstream_bytes: int = 0
    held_upstream_bytes: int = 0
    held_downstream_bytes: int = 0
    accepted: int = 0
    active: int = 0
    upstream_failures: int = 0


def _set_reset_on_close(writer: asyncio.StreamWriter | None) -> None:
    sock = writer.get_extra_info('socket') if writer is not None else None
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, _LINGER_RESET)


class _Pipe:
    """One direction of one proxied connection: a reader task and a writer task."""

    def __init__(self, proxy: TcpProxy, direction: str, reader: asyncio.StreamReader,
                 writer: asyncio.StreamWriter) -> None:
        self.proxy = proxy
        self.direction = direction
        self.reader = reader
        self.writer = writer
        # Entries [release time (loop clock, s), bytes or an _End]; the head may be split.
        self.queue: deque[list[Any]] = deque()
        self.held = 0
        self.last_release = 0.0
        self.next_send_at = 0.0
        self.wake = asyncio.Event()
        self.space = asyncio.Event()

    def drop_held(self) -> None:
        """Forget what is held (the connection is closing): the counters give it back."""
        self.proxy._count_held(self.direction, -self.held)
        self.held = 0
        self.queue.clear()

    def _push(self, item: bytes | _End) -> None:
        loop = asyncio.get_running_loop()
        toxics = self.proxy.toxics(self.direction)
        delay_s = toxics.delay_s
        if toxics.jitter_s > 0:
            delay_s += self.proxy._random.uniform(-toxics.jitter_s, toxics.jitter_s)
        release = max(loop.time() + max(0.0, delay_s), self.last_release)
        self.last_release = release
        self.queue.append([release, item])
        if isinstance(item, bytes):
            self.held += len(item)
            self.proxy._count_held(self.direction, len(item))
        self.wake.set()

    async def read_loop(self) -> None:
        """Read the source until EOF or an error; queue the data, then the event."""
        try:
            while True:
                while self.held >= self.proxy.buffer_bytes:
                    self.space.clear()
                    await self.space.wait()
                data = await self.reader.read(_CHUNK_BYTES)
                if not data:
                    self._push(_End.EOF)
                    return
                self._push(data)
        except (ConnectionError, OSError):
            self._push(_End.RESET)

    async def _wait(self, deadline: float | None) -> None:
        """Wait for new data, a toxics change or the loop-clock ``deadline`` (s)."""
        self.wake.clear()
        handle = (asyncio.get_running_loop().call_at(deadline, self.wake.set)
                  if deadline is not None else None)
        try:
            await self.wake.wait()
        finally:
            if handle is not None:
                handle.cancel()

    async def write_loop(self) -> None:
        """Release the queue to the target as the toxics allow; return after passing EOF.

        Raises:
            _Abort: the source was reset or the target cannot be written.

        """
        loop = asyncio.get_running_loop()
        while True:
            toxics = self.proxy.toxics(self.direction)
            if not self.queue or toxics.stalled:
                await self._wait(None)
                continue
            release, item = self.queue[0]
            now = loop.time()
            if release > now:
                await self._wait(release)
                continue
            if item is _End.EOF:
                self.queue.popleft()
                with contextlib.suppress(OSError, RuntimeError):
                    if self.writer.can_write_eof():
                        self.writer.write_eof()
                return
            if item is _End.RESET:
                raise _Abort(f'{self.direction} source reset the connection')
            size = len(item)
            if toxics.rate_bps > 0:
                if self.next_send_at > now:
                    await self._wait(self.next_send_at)
                    continue
                size = max(1, min(size, int(toxics.rate_bps * _PACE_S)))
                self.next_send_at = max(now, self.next_send_at) + size / toxics.rate_bps
            if size == len(item):
                self.queue.popleft()
            else:
                self.queue[0][1] = item[size:]
            self.held -= size
            self.proxy._count_held(self.direction, -size)
            self.space.set()
            try:
                self.writer.write(item[:size])
                await self.writer.drain()
            except (ConnectionError, OSError, RuntimeError) as error:
                raise _Abort(f'cannot write {self.direction}: {error}') from None
            self.proxy._count_sent(self.direction, size)


class _Link:
    """One proxied connection: the client's socket, the upstream one, two pipes."""

    def __init__(self) -> None:
        self.client: asyncio.StreamWriter | None = None
        self.upstream: asyncio.StreamWriter | None = None
        self.pipes: list[_Pipe] = []
        self.reset_on_close = False

    def close(self) -> None:
        """Close both sockets now, dropping what is held: RST if ``reset_on_close``, else FIN.

        (The kernel itself answers with RST if unread bytes were still arriving.)
        """
        for pipe in self.pipes:
            pipe.drop_held()
        for writer in (self.client, self.upstream):
            if writer is not None:
                if self.reset_on_close:
                    _set_reset_on_close(writer)
                writer.transport.abort()  # The socket closes on the loop's next turn.


class TcpProxy:
    """Forward TCP connections from ``listen`` to ``upstream`` through live-settable toxics.

    ``start()`` (or ``with``) binds and starts the proxy's thread; ``configure``, ``stall``,
    ``resume``, ``cut``, ``restore``, ``reset``, ``toxics`` and ``stats`` may be called from
    any thread (not from inside the proxy's own loop); ``stop()`` ends everything.
    """

    def __init__(self, listen: Address, upstream: Address, *, delay_s: float = 0.0,
                 jitter_s: float = 0.0, rate_bps: float = 0.0, connect_timeout_s: float = 5.0,
                 buffer_bytes: int = 1 << 20, seed: int | None = None) -> None:
        """Check the addresses and toxics (raise ProxyError); the toxics apply both ways.

        Args:
            listen: Address to accept clients on; port 0 picks any free port.
            upstream: Address every accepted client is forwarded to.
            delay_s: Initial delay of both directions, s.
            jitter_s: Initial jitter of both directions, s.
            rate_bps: Initial bandwidth limit of both directions, bytes/s (0: none).
            connect_timeout_s: Limit of one upstream connect, s.
            buffer_bytes: Bytes held per direction and connection before reading pauses.
            seed: Seed of the jitter's random numbers (None: unpredictable).

        """
        self.listen = check_address(listen, 'listen address', allow_port_zero=True)
        self.upstream = check_address(upstream, 'upstream address', allow_port_zero=False)
        if not (0 < connect_timeout_s <= 600 and math.isfinite(connect_timeout_s)):
            raise ProxyError(f'connect_timeout_s {connect_timeout_s} is outside (0, 600]')
        if isinstance(buffer_bytes, bool) or not isinstance(buffer_bytes, int) or \
                buffer_bytes < 1:
            raise ProxyError(f'buffer_bytes {buffer_bytes!r} must be a positive integer')
        initial = Toxics(delay_s=delay_s, jitter_s=jitter_s, rate_bps=rate_bps)
        self.connect_timeout_s = connect_timeout_s
        self.buffer_bytes = buffer_bytes
        self._toxics = {direction: initial for direction in DIRECTIONS}
        self._random = random.Random(seed)
        self._lock = threading.Lock()
        self._counts = _Counts()
        self._cut = False
        self._listener: socket.socket | None = None
        self._sockname: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopping: asyncio.Event | None = None
        self._started = threading.Event()
        self._accepting: asyncio.Task[None] | None = None
        self._links: dict[asyncio.Task[None], _Link] = {}

    # -- life cycle ---------------------------------------------------------------------------

    def start(self, timeout_s: float = 5.0) -> TcpProxy:
        """Bind, listen and start forwarding; raise ProxyError if the port cannot be had."""
        if self._thread is not None:
            raise ProxyError('the proxy was already started (make a new one to restart)')
        self._listener = self._bind(listen=True)
        self._sockname = self._listener.getsockname()
        self._thread = threading.Thread(target=self._run, name='tcp_proxy', daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s):
            self.stop(timeout_s)
            raise ProxyError(f'the proxy thread did not start within {timeout_s} s')
        LOGGER.info('proxy %s -> %s', format_address(self.bound_address),
                    format_address(self.upstream))
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close every connection and the listening socket; join the thread within timeout_s.

        Raises:
            ProxyError: the thread is still running after ``timeout_s``.

        """
        loop, stopping, thread = self._loop, self._stopping, self._thread
        if loop is not None and stopping is not None:
            with contextlib.suppress(RuntimeError):  # The loop already closed.
                loop.call_soon_threadsafe(stopping.set)
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                raise ProxyError(f'the proxy thread did not stop within {timeout_s} s')
        if self._listener is not None:  # Never started its loop, or it died.
            self._listener.close()
            self._listener = None

    def __enter__(self) -> TcpProxy:
        """Start the proxy."""
        return self.start()

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Stop the proxy."""
        self.stop()

    @property
    def bound_address(self) -> Address:
        """The address clients connect to (the actual port when asked for port 0)."""
        if self._sockname is None:
            raise ProxyError('the proxy is not started: no bound address yet')
        return self._sockname[0], self._sockname[1]

    @property
    def bound_port(self) -> int:
        """The port clients connect to."""
        return self.bound_address[1]

    # -- toxics -------------------------------------------------------------------------------

    def configure(self, direction: str = 'both', *, delay_s: float | None = None,
                  jitter_s: float | None = None, rate_bps: float | None = None,
                  stalled: bool | None = None) -> dict[str, Toxics]:
        """Change some toxics of one direction or both, live; return all toxics now.

        A new delay or jitter applies to chunks arriving from now on; a rate, a stall or a
        resume applies at once (bytes already handed to the kernel still go).

        Args:
            direction: 'upstream' (client to server), 'downstream' or 'both'.
            delay_s: New delay, s (None: unchanged).
            jitter_s: New jitter, s (None: unchanged).
            rate_bps: New bandwidth limit, bytes/s, 0 for none (None: unchanged).
            stalled: True to stall, False to resume (None: unchanged).

        Raises:
            ProxyError: an unknown direction or a value out of range (nothing is changed).

        """
        names = self._directions(direction)
        changes: dict[str, Any] = {name: value for name, value in (
            ('delay_s', delay_s), ('jitter_s', jitter_s), ('rate_bps', rate_bps),
            ('stalled', stalled)) if value is not None}
        with self._lock:
            updated = {name: replace(self._toxics[name], **changes) for name in names}
            self._toxics.update(updated)
            current = dict(self._toxics)
        self._call_soon(self._wake_all)
        return current

    def stall(self, direction: str = 'both') -> None:
        """Stop forwarding (one direction or both) and keep every connection open."""
        self.configure(direction, stalled=True)

    def resume(self, direction: str = 'both') -> None:
        """Forward again; what was held goes first."""
        self.configure(direction, stalled=False)

    def toxics(self, direction: str) -> Toxics:
        """Return the toxics of ``direction`` ('upstream' or 'downstream') now."""
        if direction not in DIRECTIONS:
            raise ProxyError(f'direction {direction!r} is not one of {DIRECTIONS}')
        with self._lock:
            return self._toxics[direction]

    # -- cuts ---------------------------------------------------------------------------------

    def cut(self, reset: bool = False, timeout_s: float = 5.0) -> int:
        """Close every proxied connection (FIN, or RST if ``reset``) and refuse new ones.

        Returns:
            The number of connections closed.

        Raises:
            ProxyError: the proxy is not running, or the port cannot be held.

        """
        return self._run_on_loop(self._cut_now(reset), timeout_s)

    def restore(self, timeout_s: float = 5.0) -> None:
        """Accept connections again on the same port after ``cut`` (no-op if not cut)."""
        self._run_on_loop(self._restore_now(), timeout_s)

    def reset(self, timeout_s: float = 5.0) -> int:
        """Abort every proxied connection with RST (``reset_peer``); keep accepting.

        Returns:
            The number of connections reset.

        """
        return self._run_on_loop(self._close_links(reset=True), timeout_s)

    @property
    def is_cut(self) -> bool:
        """True between ``cut`` and ``restore``."""
        return self._cut

    def stats(self) -> ProxyStats:
        """Return a consistent copy of the counters."""
        with self._lock:
            counts = replace(self._counts)
        return ProxyStats(cut=self._cut, **vars(counts))

    # -- inside -------------------------------------------------------------------------------

    def _directions(self, direction: str) -> tuple[str, ...]:
        if direction == 'both':
            return DIRECTIONS
        if direction not in DIRECTIONS:
            raise ProxyError(f'direction {direction!r} is not upstream, downstream or both')
        return (direction,)

    def _count_held(self, direction: str, size: int) -> None:
        with self._lock:
            if direction == 'upstream':
                self._counts.held_upstream_bytes += size
            else:
                self._counts.held_downstream_bytes += size

    def _count_sent(self, direction: str, size: int) -> None:
        with self._lock:
            if direction == 'upstream':
                self._counts.upstream_bytes += size
            else:
                self._counts.downstream_bytes += size

    def _bind(self, listen: bool) -> socket.socket:
        host, port = self.listen if self._sockname is None else self.bound_address
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                       flags=socket.AI_PASSIVE)
        except socket.gaierror as error:
            raise ProxyError(f'cannot listen on {format_address((host, port))}: {error}') \
                from None
        family, kind, proto, _, sockaddr = infos[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(sockaddr)
            if listen:
                sock.listen(128)
        except OSError as error:
            sock.close()
            raise ProxyError(f'cannot listen on {format_address((host, port))}: '
                             f'{error.strerror or error}') from None
        sock.setblocking(False)
        return sock

    def _call_soon(self, callback: Any) -> None:
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # The loop closed meanwhile.
                loop.call_soon_threadsafe(callback)

    def _run_on_loop(self, coroutine: Coroutine[Any, Any, _T], timeout_s: float) -> _T:
        loop = self._loop
        if loop is None or not self._started.is_set() or loop.is_closed() or \
                self._stopping is None or self._stopping.is_set():
            coroutine.close()
            raise ProxyError('the proxy is not running')
        future = asyncio.run_coroutine_threadsafe(coroutine, loop)
        try:
            return future.result(timeout_s)
        except TimeoutError:
            future.cancel()
            raise ProxyError(f'the proxy did not answer within {timeout_s} s') from None

    def _wake_all(self) -> None:
        for link in self._links.values():
            for pipe in link.pipes:
                pipe.wake.set()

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
        self._start_accepting()
        self._started.set()
        try:
            await self._stopping.wait()
        finally:
            await self._stop_accepting()
            await self._close_links(reset=False)
            if self._listener is not None:
                self._listener.close()
                self._listener = None

    def _start_accepting(self) -> None:
        if self._listener is not None:
            self._accepting = asyncio.create_task(self._accept_loop(self._listener))
            self._accepting.add_done_callback(self._accept_ended)

    def _accept_ended(self, task: asyncio.Task[None]) -> None:
        # Only a cut or stop ends accepting; anything else is a bug to shout about.
        if not task.cancelled() and task.exception() is not None:
            error = task.exception()
            LOGGER.error('proxy stopped accepting: %r', error, exc_info=error)

    async def _stop_accepting(self) -> None:
        task, self._accepting = self._accepting, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    async def _accept_loop(self, listener: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        while True:
            try:
                sock, _ = await loop.sock_accept(listener)
            except OSError as error:
                if error.errno not in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS,
                                       errno.ENOMEM, errno.ECONNABORTED):
                    raise
                LOGGER.warning('cannot accept a connection: %s (retrying in 0.1 s)', error)
                await asyncio.sleep(0.1)
                continue
            with self._lock:
                self._counts.accepted += 1
            link = _Link()
            task = asyncio.create_task(self._serve(sock, link))
            self._links[task] = link
            task.add_done_callback(self._forget)

    def _forget(self, task: asyncio.Task[None]) -> None:
        self._links.pop(task, None)
        if not task.cancelled() and task.exception() is not None:
            error = task.exception()
            LOGGER.error('proxied connection failed: %r', error, exc_info=error)

    async def _serve(self, sock: socket.socket, link: _Link) -> None:
        with self._lock:
            self._counts.active += 1
        tasks: list[asyncio.Task[None]] = []
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client_reader, client_writer = await asyncio.open_connection(sock=sock)
            link.client = client_writer
            try:
                upstream_reader, upstream_writer = await asyncio.wait_for(
                    asyncio.open_connection(*self.upstream), self.connect_timeout_s)
                link.upstream = upstream_writer
            except (OSError, asyncio.TimeoutError) as error:
                with self._lock:
                    self._counts.upstream_failures += 1
                LOGGER.warning('cannot connect to upstream %s: %s; resetting the client',
                               format_address(self.upstream), error or 'timed out')
                link.reset_on_close = True
                return
            link.pipes = [_Pipe(self, 'upstream', client_reader, upstream_writer),
                          _Pipe(self, 'downstream', upstream_reader, client_writer)]
            tasks = [asyncio.create_task(job) for pipe in link.pipes
                     for job in (pipe.read_loop(), pipe.write_loop())]
            await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
            for task in tasks:
                failure = task.exception() if task.done() and not task.cancelled() else None
                if failure is not None:
                    if not isinstance(failure, _Abort):
                        raise failure
                    LOGGER.debug('proxied connection aborted: %s', failure)
                    link.reset_on_close = True
        except OSError as error:
            LOGGER.warning('proxied connection failed: %s', error)
            link.reset_on_close = True
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            if link.client is None:
                sock.close()
            link.close()
            with self._lock:
                self._counts.active -= 1

    async def _close_links(self, reset: bool) -> int:
        tasks = list(self._links)
        for task, link in list(self._links.items()):
            link.reset_on_close = reset
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await asyncio.sleep(0)  # Let the aborted transports close their sockets.
        return len(tasks)

    async def _cut_now(self, reset: bool) -> int:
        if self._cut:
            return await self._close_links(reset)
        self._cut = True
        await self._stop_accepting()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        closed = await self._close_links(reset)
        # Keep the port bound but not listening: connects are refused and nobody takes it.
        self._listener = self._bind(listen=False)
        LOGGER.info('proxy %s cut: %d connections closed, refusing new ones',
                    format_address(self.bound_address), closed)
        return closed

    async def _restore_now(self) -> None:
        if not self._cut:
            return
        if self._listener is None:
            self._listener = self._bind(listen=True)
        else:
            try:
                self._listener.listen(128)
            except OSError as error:
                raise ProxyError(f'cannot listen on {format_address(self.bound_address)} '
                                 f'again: {error}') from None
        self._cut = False
        self._start_accepting()
        LOGGER.info('proxy %s restored', format_address(self.bound_address))


# -- command line -------------------------------------------------------------------------

_COMMANDS = ('delay MS [DIR] | jitter MS [DIR] | rate BYTES_PER_S [DIR] | stall [DIR] | '
             'resume [DIR] | cut | restore | reset | stats | help   (DIR: upstream, '
             'downstream, both; default both)')
_COMMAND_NAMES = ('delay', 'jitter', 'rate', 'stall', 'resume', 'cut', 'restore', 'reset',
                  'stats', 'help')


def _describe_toxics(toxics: dict[str, Toxics]) -> str:
    return '; '.join(f'{name} {toxics[name].describe()}' for name in DIRECTIONS)


def run_command(proxy: TcpProxy, line: str) -> str:
    """Carry out one control line (see ``_COMMANDS``) and return its one-line answer.

    Raises:
        ProxyError: an unknown command, a missing or bad value, or an unknown direction.

    """
    words = line.split()
    if not words:
        raise ProxyError('empty command')
    command, args = words[0].lower(), words[1:]
    if command not in _COMMAND_NAMES:
        raise ProxyError(f'unknown command {command!r} (commands: {_COMMANDS})')
    if command in ('delay', 'jitter', 'rate'):
        if not 1 <= len(args) <= 2:
            raise ProxyError(f'{command} takes a value and an optional direction')
        try:
            value = float(args[0])
        except ValueError:
            raise ProxyError(f'{command}: {args[0]!r} is not a number') from None
        direction = args[1] if len(args) == 2 else 'both'
        if command == 'delay':
            toxics = proxy.configure(direction, delay_s=value / 1000.0)
        elif command == 'jitter':
            toxics = proxy.configure(direction, jitter_s=value / 1000.0)
        else:
            toxics = proxy.configure(direction, rate_bps=value)
        return f'ok {_describe_toxics(toxics)}'
    if command in ('stall', 'resume'):
        if len(args) > 1:
            raise ProxyError(f'{command} takes at most a direction')
        toxics = proxy.configure(args[0] if args else 'both', stalled=command == 'stall')
        return f'ok {_describe_toxics(toxics)}'
    if args:
        raise ProxyError(f'{command} takes no argument')
    if command == 'cut':
        return f'ok cut: {proxy.cut()} connections closed, refusing new ones'
    if command == 'restore':
        proxy.restore()
        return f'ok restored: accepting on {format_address(proxy.bound_address)}'
    if command == 'reset':
        return f'ok reset: {proxy.reset()} connections reset'
    if command == 'stats':
        return f'stats {proxy.stats().describe()}'
    return f'commands: {_COMMANDS}'


class _Interrupted(Exception):
    """SIGINT or SIGTERM arrived: stop."""


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise _Interrupted(signal.Signals(signum).name)


def _address_arg(what: str, allow_port_zero: bool) -> Any:
    def parse(text: str) -> Address:
        try:
            return parse_address(text, what, allow_port_zero)
        except ProxyError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    return parse


def _number_arg(limit: float = math.inf) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
        if not (math.isfinite(value) and 0 <= value <= limit):
            raise argparse.ArgumentTypeError(f'{text!r} is outside 0..{limit:g}')
        return value
    return parse


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``tcp_proxy`` command until SIGINT or SIGTERM; control lines on stdin.

    Exit status: 0 after a signal, 1 if the port cannot be had, 2 for bad arguments.
    """
    parser = argparse.ArgumentParser(
        prog='tcp_proxy', description=(
            'TCP proxy with live toxics (delay, jitter, bandwidth, stall, cut). Prints '
            '"listening HOST:PORT -> UPSTREAM" once ready, then reads one command per stdin '
            f'line and answers each on one stdout line: {_COMMANDS}. Runs until SIGINT or '
            'SIGTERM (end of stdin only ends the commands).'))
    parser.add_argument('--listen', required=True,
                        type=_address_arg('listen address', allow_port_zero=True),
                        help='HOST:PORT to accept clients on (port 0: any free port)')
    parser.add_argument('--upstream', required=True,
                        type=_address_arg('upstream address', allow_port_zero=False),
                        help='HOST:PORT every client is forwarded to')
    parser.add_argument('--delay-ms', type=_number_arg(_MAX_DELAY_S * 1000), default=0.0,
                        help='delay added each way, ms (0)')
    parser.add_argument('--jitter-ms', type=_number_arg(_MAX_DELAY_S * 1000), default=0.0,
                        help='uniform +- jitter of that delay, order kept, ms (0)')
    parser.add_argument('--rate-bps', type=_number_arg(), default=0.0,
                        help='bandwidth limit each way, BYTES per second; 0 = none (0)')
    parser.add_argument('--connect-timeout-s', type=_number_arg(600), default=5.0,
                        help='limit of one upstream connect, s (5)')
    parser.add_argument('--seed', type=int, default=None, help='seed of the jitter')
    args = parser.parse_args(argv)
    try:
        proxy = TcpProxy(args.listen, args.upstream, delay_s=args.delay_ms / 1000.0,
                         jitter_s=args.jitter_ms / 1000.0, rate_bps=args.rate_bps,
                         connect_timeout_s=args.connect_timeout_s, seed=args.seed)
    except ProxyError as error:
        parser.error(str(error))  # Exits with status 2.
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format='tcp_proxy %(levelname)s: %(message)s')
    previous = {signum: signal.signal(signum, _interrupt)
                for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            proxy.start()
        except ProxyError as error:
            print(f'tcp_proxy: {error}', file=sys.stderr)
            return 1
        print(f'listening {format_address(proxy.bound_address)} -> '
              f'{format_address(proxy.upstream)} {_describe_toxics(proxy.configure())}',
              flush=True)
        for line in sys.stdin:
            if not line.strip():
                continue
            try:
                answer = run_command(proxy, line)
            except ProxyError as error:
                answer = f'error: {error}'
            print(answer, flush=True)
        threading.Event().wait()  # stdin ended: run on until a signal.
    except _Interrupted:
        pass
    finally:
        for signum in previous:
            signal.signal(signum, signal.SIG_IGN)
        proxy.stop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(f'stopped {proxy.stats().describe()}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
