"""The acceptor's lobby: every connection not yet authenticated, served on one thread.

Pure module (no rclpy, no messages). A connection accepted by a listening bridge waits here,
with no thread of its own, until its peer is authenticated and named (``Handshake``), then
the engine takes it. Unauthenticated connections must never crowd out a listed peer:

- ``Admission`` bounds them, in all and per source address, and chooses which one gives up
  its place to a newcomer: one of the newcomer's own address when that address is at its
  quota, else one of the address holding the most; the oldest idle one (nothing sent since
  it connected: a bridge speaks first at once), else the oldest. So connections from one
  address only ever push out each other, and a listed peer elsewhere always gets in.
- A connection that sends nothing within ``pre_handshake_timeout_s``, or is not through its
  handshake within its handshake timeout (one round-trip timeout from the kernel's estimate
  at the accept, at least ``handshake_timeout_s``: ``swarm_bridge.link.timeouts``), is
  closed.
- A connection pushed out is parked: kept open, unread, until it would have timed out
  (closing it at once would only invite the flood's next connection at once, and a TLS
  handshake each), up to ``PARKED_PER_PLACE`` per place in the lobby.
- Nothing of a pre-handshake frame is decoded but a hello (``Channel.take_handshake_frame``);
  every failure goes to a ``FaultLog`` (``report_failure``: one line when a cause starts, a
  count every period while it goes on, one when it ends).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
import contextlib
from dataclasses import dataclass
import heapq
import itertools
import logging
import selectors
import socket
import ssl
import threading
import time

from swarm_bridge import protocol
from swarm_bridge.errors import LinkClosed, ProtocolError
from swarm_bridge.link.config import LinkConfig
from swarm_bridge.link.framing import Channel, kernel_rtt_s
from swarm_bridge.link.handshake import Handshake
from swarm_bridge.link.peer import Peer
from swarm_bridge.link.timeouts import RttEstimator
from swarm_msgs_py.fault_log import FaultLog, log_events

PARKED_PER_PLACE = 4
ACCEPT_BURST = 64  # Connections accepted in a row before the others get served again.
_TICK_S = 1.0  # The failure log's lines are due at least this often.
_ACCEPT_PAUSE_S = 0.05  # Out of file descriptors: let the system breathe.
FAILURE_PERIOD_S = 10.0  # A cause that goes on is recalled, and ends, after this long.
FAILURES = 'connections'  # The source every connection failure is counted under.
LOGGER = logging.getLogger(__name__)


def new_failure_log() -> FaultLog:
    """Return the log of a bridge's connection failures (``report_failure``)."""
    return FaultLog(repeat_s=FAILURE_PERIOD_S, quiet_s=FAILURE_PERIOD_S)


def report_failure(failures: FaultLog, cause: str, where: str) -> None:
    """Count one failure of ``cause`` (no address in it) from ``where``; log it per cause."""
    log_events(LOGGER, [failures.occurred(FAILURES, cause, f'{cause} [{where}]')])


@dataclass
class Entry:
    """One unauthenticated connection: where from, since when, its time, whether it spoke.

    ``total_s``: from its acceptance to its authentication, once it has spoken (at least the
    idle limit).
    """

    source: str
    accepted_at: float
    total_s: float
    active: bool = False


class Admission:
    """Which unauthenticated connections stay: at most ``capacity``, ``per_source`` an address.

    Keys are the caller's; entries are kept in the order they came (the oldest first).
    """

    def __init__(self, capacity: int, per_source: int) -> None:
        """Hold at most ``capacity`` connections, ``per_source`` of them from one address."""
        self.capacity = capacity
        self.per_source = per_source
        self.entries: dict[int, Entry] = {}
        self.sources: Counter[str] = Counter()

    def admit(self, key: int, source: str, now: float, idle: Callable[[int], bool],
              total_s: float) -> tuple[int, float, bool] | None:
        """Take ``key`` in (``total_s`` to authenticate); return the one it replaces (removed).

        The one replaced comes as its key, its arrival and whether it had spoken.

        ``idle(key)`` tells whether a connection not known to be active is still silent
        (the caller may look at its socket and ``activate`` it).
        """
        victim = None
        if self.sources[source] >= self.per_source:
            victim = self._choose(lambda entry: entry.source == source, idle)
        elif len(self.entries) >= self.capacity:
            most = max(self.sources.values())
            crowded = {name for name, count in self.sources.items() if count == most}
            victim = self._choose(lambda entry: entry.source in crowded, idle)
        pushed_out = None
        if victim is not None:
            entry = self.entries[victim]
            pushed_out = (victim, entry.accepted_at, entry.active)
            self.remove(victim)
        self.entries[key] = Entry(source, now, total_s)
        self.sources[source] += 1
        return pushed_out

    def _choose(self, among: Callable[[Entry], bool], idle: Callable[[int], bool]) -> int:
        candidates = [key for key, entry in self.entries.items() if among(entry)]
        for key in candidates:
            if not self.entries[key].active and idle(key):
                return key
        return candidates[0]

    def activate(self, key: int) -> None:
        """Mark ``key`` as having spoken (its handshake has begun)."""
        entry = self.entries.get(key)
        if entry is not None:
            entry.active = True

    def remove(self, key: int) -> None:
        """Forget ``key`` (authenticated, failed or closed)."""
        entry = self.entries.pop(key, None)
        if entry is not None:
            self.sources[entry.source] -= 1
            if not self.sources[entry.source]:
                del self.sources[entry.source]

    def expired(self, now: float, idle_s: float) -> list[tuple[int, bool]]:
        """Return ``(key, was_idle)`` of each connection past its time.

        An idle one may stay ``idle_s`` from its acceptance, an active one its ``total_s``
        (never less than ``idle_s``).
        """
        due = []
        for key, entry in self.entries.items():
            if entry.accepted_at + idle_s > now:
                break  # This one and every later one are within both limits.
            if not entry.active:
                due.append((key, True))
            elif entry.accepted_at + entry.total_s <= now:
                due.append((key, False))
        return due

    def next_deadline(self, idle_s: float) -> float | None:
        """Return when the next connection runs out of time, None if none waits."""
        first_idle = next((e.accepted_at + idle_s for e in self.entries.values()
                           if not e.active), None)
        first_active = min((e.accepted_at + e.total_s for e in self.entries.values()
                            if e.active), default=None)
        times = [t for t in (first_idle, first_active) if t is not None]
        return min(times) if times else None


@dataclass
class _Waiting:
    steps: Handshake
    where: str
    handshake_timeout_s: float
    writing: bool = False


TakeLink = Callable[[Handshake, protocol.Hello, Peer, str], None]


class Lobby:
    """Accept connections on ``listener`` and take each through its handshake, on one thread.

    ``make_handshake(channel, where)`` builds a connection's ``Handshake``;
    ``take_link(steps, hello, peer, where)`` hands an authenticated one to the engine, which
    either owns it from then on or raises ProtocolError/LinkClosed to refuse it (sent as a
    bye). ``run`` serves until ``stop``.
    """

    def __init__(self, listener: socket.socket, config: LinkConfig,
                 make_handshake: Callable[[Channel, str], Handshake], take_link: TakeLink,
                 failures: FaultLog, clock_ns: Callable[[], int]) -> None:
        """Prepare the lobby of ``listener`` (bound and listening)."""
        self.config = config
        self.timeouts = config.timeouts
        self.admission = Admission(config.max_pending_connections,
                                   config.max_pending_per_source)
        self.failures = failures
        self._listener = listener
        self._make_handshake = make_handshake
        self._take_link = take_link
        self._clock_ns = clock_ns
        self._waiting: dict[int, _Waiting] = {}
        self._parked: list[tuple[float, int, socket.socket]] = []  # A heap, soonest first.
        self._keys = itertools.count()
        self._selector = selectors.DefaultSelector()
        self._wake_read, self._wake_write = socket.socketpair()
        self._stopping = threading.Event()
        self._listening_again: float | None = None

    def stop(self) -> None:
        """Make ``run`` return (from any thread); it closes every connection it holds."""
        self._stopping.set()
        with contextlib.suppress(OSError):
            self._wake_write.send(b'\0', socket.MSG_DONTWAIT)

    def run(self) -> None:
        """Serve the listener and every waiting connection until ``stop``."""
        selector = self._selector
        self._listener.setblocking(False)
        selector.register(self._listener, selectors.EVENT_READ, 'listener')
        selector.register(self._wake_read, selectors.EVENT_READ, 'wake')
        try:
            while not self._stopping.is_set():
                for key, events in selector.select(self._timeout()):
                    if key.data == 'listener':
                        self._accept_some()
                    elif isinstance(key.data, int):
                        self._serve(key.data, events)
                self._expire(time.monotonic())
                log_events(LOGGER, self.failures.expire())
        finally:
            for waiting_key in list(self._waiting):
                self._drop(waiting_key)
            for _, _, sock in self._parked:
                sock.close()
            selector.close()
            self._wake_read.close()
            self._wake_write.close()

    def _timeout(self) -> float:
        config, now = self.config, time.monotonic()
        times = [now + _TICK_S]
        deadline = self.admission.next_deadline(config.pre_handshake_timeout_s)
        if deadline is not None:
            times.append(deadline)
        if self._parked:
            times.append(self._parked[0][0])
        if self._listening_again is not None:
            times.append(self._listening_again)
        return max(0.0, min(times) - now)

    def _accept_some(self) -> None:
        for _ in range(ACCEPT_BURST):
            try:
                sock, address = self._listener.accept()
            except BlockingIOError:
                return
            except OSError as error:  # Out of file descriptors or buffers.
                if self._parked:
                    heapq.heappop(self._parked)[2].close()
                    continue
                report_failure(self.failures,
                               f'cannot accept connections: {error.strerror or error}',
                               'listener')
                self._selector.unregister(self._listener)
                self._listening_again = time.monotonic() + _ACCEPT_PAUSE_S
                return
            self._admit(sock, f'{address[0]}:{address[1]}', address[0])

    def _admit(self, sock: socket.socket, where: str, source: str) -> None:
        try:
            steps = self._make_handshake(Channel(sock, self.config.max_frame_bytes,
                                                 self._clock_ns), where)
            steps.begin()
        except (OSError, LinkClosed) as error:  # Reset before we could even set it up.
            sock.close()
            report_failure(self.failures, f'connection refused: {error}'[:300], where)
            return
        key = next(self._keys)
        now = time.monotonic()
        # The kernel measured SYN-ACK to ACK: the acceptor's handshake takes one round trip.
        handshake_timeout_s = self.timeouts.accepted_handshake_s(
            RttEstimator(kernel_rtt_s(sock)))
        pushed_out = self.admission.admit(key, source, now, self._still_idle,
                                          handshake_timeout_s)
        if pushed_out is not None:
            self._push_out(*pushed_out)
        self._waiting[key] = _Waiting(steps, where, handshake_timeout_s)
        self._selector.register(sock, selectors.EVENT_READ, key)

    def _still_idle(self, key: int) -> bool:
        try:
            spoken = self._waiting[key].steps.channel.sock.recv(
                1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            return True
        except OSError:
            return True  # Broken: as good a choice as a silent one.
        if not spoken:
            return True  # Closed by the peer.
        self.admission.activate(key)
        return False

    def _push_out(self, key: int, accepted_at: float, spoken: bool) -> None:
        waiting = self._waiting.pop(key)
        sock = waiting.steps.channel.sock
        self._selector.unregister(sock)
        config = self.config
        if spoken:
            report_failure(self.failures, 'pushed out mid-handshake by newer connections from '
                           'its address (parked: kept open, unread, until its handshake '
                           'timeout)', waiting.where)
            until = accepted_at + waiting.handshake_timeout_s
        else:
            report_failure(self.failures, 'pushed out unheard by newer connections from its '
                           'address (parked: kept open, unread, until its pre-handshake '
                           'timeout)', waiting.where)
            until = accepted_at + config.pre_handshake_timeout_s
        if len(self._parked) >= PARKED_PER_PLACE * config.max_pending_connections:
            heapq.heappop(self._parked)[2].close()
        heapq.heappush(self._parked, (until, key, sock))

    def _serve(self, key: int, events: int) -> None:
        waiting = self._waiting.get(key)
        if waiting is None:
            return  # Pushed out by a newcomer accepted in this same round.
        steps = waiting.steps
        try:
            if events & selectors.EVENT_WRITE:
                steps.channel.write_pending()
            found = None
            if events & selectors.EVENT_READ:
                self.admission.activate(key)
                found = steps.advance()
            if found is not None:
                self._forget(key)
                hello, peer = found
                self._take_link(steps, hello, peer, waiting.where)
                return
        except ProtocolError as error:
            self._fail(key, waiting, f'protocol error: {error}', str(error))
            return
        except LinkClosed as error:
            self._fail(key, waiting, str(error), None)
            return
        except (OSError, ssl.SSLError) as error:
            self._fail(key, waiting, f'socket error: {error.strerror or error}', None)
            return
        writing = bool(steps.channel.pending)
        if writing != waiting.writing:
            waiting.writing = writing
            self._selector.modify(steps.channel.sock, selectors.EVENT_READ
                                  | (selectors.EVENT_WRITE if writing else 0), key)

    def _expire(self, now: float) -> None:
        config = self.config
        while self._parked and self._parked[0][0] <= now:
            heapq.heappop(self._parked)[2].close()
        if self._listening_again is not None and now >= self._listening_again:
            self._listening_again = None
            self._selector.register(self._listener, selectors.EVENT_READ, 'listener')
        for key, was_idle in self.admission.expired(now, config.pre_handshake_timeout_s):
            waiting = self._waiting[key]
            if was_idle:
                cause = f'sent nothing within {config.pre_handshake_timeout_s} s of connecting'
            else:
                cause = waiting.steps.timeout_message(waiting.handshake_timeout_s)
            self._fail(key, waiting, cause, cause)

    def _fail(self, key: int, waiting: _Waiting, cause: str, bye: str | None) -> None:
        """Close a connection that failed (``bye``: tell the peer why first), and count it."""
        if key in self._waiting:
            self._forget(key)
        if bye is not None:
            with contextlib.suppress(OSError, ssl.SSLError):
                waiting.steps.channel.send(protocol.encode_bye(bye))
        waiting.steps.channel.shutdown()
        waiting.steps.channel.sock.close()
        report_failure(self.failures, f'connection refused: {cause}'[:300], waiting.where)

    def _forget(self, key: int) -> None:
        waiting = self._waiting.pop(key)
        self.admission.remove(key)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(waiting.steps.channel.sock)

    def _drop(self, key: int) -> None:
        waiting = self._waiting[key]
        self._forget(key)
        waiting.steps.channel.shutdown()
        waiting.steps.channel.sock.close()
