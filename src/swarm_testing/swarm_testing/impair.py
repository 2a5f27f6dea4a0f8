"""Userspace network impairment between two network namespaces: delay, jitter, loss, cuts.

(About 420 lines: the relay, the namespace pair it needs and the ``impair`` command over
them; the command is a thin shell, and the relay and the pair are one tool.)

Pure module (no rclpy). This kernel has no ``tc netem``, so ``TunRelay`` stands in for it:
one TUN device in each namespace (``addr_a`` in ``ns_a``, ``addr_b`` in ``ns_b``, one /24),
and a thread that reads every IP packet from one device and writes it to the other after the
direction's delay (plus uniform jitter, FIFO so jitter never reorders), dropping it with the
direction's loss probability, or always while the path is cut (a silent blackhole: links stay
up, packets vanish, as on the internet). Needs root. ``NetnsPair`` makes and removes the two
namespaces. Used by the tests, the benchmark and the experiment runner; ``main`` is the
``impair`` command.
"""

from __future__ import annotations

import argparse
from collections import deque
from collections.abc import Sequence
import contextlib
from dataclasses import dataclass, replace
import errno
import fcntl
import itertools
import os
import random
import select
import struct
import subprocess
import sys
import threading
import time
from types import TracebackType
from typing import Any

from swarm_testing.errors import ImpairError

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
_MAX_PACKET = 65536
_names = itertools.count()


def require_root(what: str) -> None:
    """Raise ImpairError unless running as root (namespaces and TUN devices need it)."""
    if os.geteuid() != 0:
        raise ImpairError(f'{what} needs root (network namespaces and /dev/net/tun); '
                          f'running as uid {os.geteuid()}')


def run_ip(*args: str) -> None:
    """Run ``ip ARGS``; raise ImpairError with its stderr if it fails."""
    result = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=10)
    if result.returncode != 0:
        raise ImpairError(f'ip {" ".join(args)} failed: {result.stderr.strip()}')


@dataclass(frozen=True)
class Impairment:
    """What one direction of the path does to packets.

    Attributes:
        delay_s: One-way delay added to every packet, s.
        jitter_s: Each packet's delay varies uniformly within +-jitter_s (delay >= 0), s.
        loss: Probability that a packet is dropped, 0..1.
        cut: True while the path is a blackhole (every packet dropped, queued ones too).

    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    cut: bool = False

    def __post_init__(self) -> None:
        """Raise ImpairError naming the first out-of-range value."""
        if not 0.0 <= self.delay_s <= 10.0:
            raise ImpairError(f'delay_s {self.delay_s} is outside 0..10 s')
        if not 0.0 <= self.jitter_s <= 10.0:
            raise ImpairError(f'jitter_s {self.jitter_s} is outside 0..10 s')
        if not 0.0 <= self.loss <= 1.0:
            raise ImpairError(f'loss {self.loss} is outside 0..1')


class NetnsPair:
    """Two fresh network namespaces with ``lo`` up, named uniquely (pid and a counter)."""

    def __init__(self, prefix: str = 'swb') -> None:
        """Choose the names; ``create`` (or ``with``) makes them."""
        number = next(_names)
        self.ns_a = f'{prefix}{os.getpid()}_{number}a'
        self.ns_b = f'{prefix}{os.getpid()}_{number}b'
        self._created: list[str] = []

    def create(self) -> NetnsPair:
        """Create both namespaces; raise ImpairError (after removing any made) on failure."""
        require_root('NetnsPair')
        try:
            for name in (self.ns_a, self.ns_b):
                run_ip('netns', 'add', name)
                self._created.append(name)
                run_ip('-n', name, 'link', 'set', 'lo', 'up')
        except ImpairError:
            self.delete()
            raise
        return self

    def delete(self) -> None:
        """Remove the namespaces made by ``create`` (ignores those already gone)."""
        while self._created:
            name = self._created.pop()
            subprocess.run(['ip', 'netns', 'del', name], capture_output=True, timeout=10)

    def exec_prefix(self, namespace: str) -> list[str]:
        """Command prefix that runs a program inside ``namespace``."""
        return ['ip', 'netns', 'exec', namespace]

    def __enter__(self) -> NetnsPair:
        """Create the namespaces."""
        return self.create()

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Remove the namespaces."""
        self.delete()


@dataclass
class DirectionStats:
    """Packets of one direction: forwarded, dropped at random, dropped by a cut."""

    forwarded: int = 0
    lost: int = 0
    cut: int = 0


class _Direction:
    def __init__(self, source: int, sink: int, impairment: Impairment) -> None:
        self.source = source
        self.sink = sink
        self.impairment = impairment
        self.queue: deque[tuple[float, bytes]] = deque()
        self.last_due = 0.0
        self.stats = DirectionStats()


def _open_tun(name: str) -> int:
    fd = os.open('/dev/net/tun', os.O_RDWR | os.O_CLOEXEC)
    try:
        fcntl.ioctl(fd, TUNSETIFF, struct.pack('16sH', name.encode(), IFF_TUN | IFF_NO_PI))
    except OSError as error:
        os.close(fd)
        raise ImpairError(f'cannot create TUN device {name}: {error}') from None
    os.set_blocking(fd, False)
    return fd


class TunRelay:
    """Relay IP packets between a TUN device in ``ns_a`` and one in ``ns_b``, impaired.

    Start with ``start()`` (or ``with``); change the impairment live with ``configure``; ``stop``
    closes the devices (they vanish with their file descriptors).
    """

    def __init__(self, ns_a: str, ns_b: str, addr_a: str = '10.231.0.1',
                 addr_b: str = '10.231.0.2', impairment: Impairment | None = None,
                 seed: int | None = None, mtu: int = 1500) -> None:
        """Prepare a relay; the same ``impairment`` applies to both directions at first."""
        self.ns_a, self.ns_b = ns_a, ns_b
        self.addr_a, self.addr_b = addr_a, addr_b
        self.mtu = mtu
        self._initial = impairment or Impairment()
        self._random = random.Random(seed)
        self._lock = threading.Lock()
        self._fds: list[int] = []
        self._wake_r, self._wake_w = -1, -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._directions: dict[str, _Direction] = {}

    def start(self) -> TunRelay:
        """Create and configure both devices and start relaying; raise ImpairError."""
        require_root('TunRelay')
        tag = f'{os.getpid() % 100000}{next(_names)}'
        try:
            for namespace, address, side in ((self.ns_a, self.addr_a, 'a'),
                                             (self.ns_b, self.addr_b, 'b')):
                name = f'swt{tag}{side}'[:15]
                self._fds.append(_open_tun(name))
                # Made in this namespace, then moved: the open descriptor stays attached.
                run_ip('link', 'set', name, 'netns', namespace)
                run_ip('-n', namespace, 'link', 'set', name, 'mtu', str(self.mtu))
                run_ip('-n', namespace, 'addr', 'add', f'{address}/24', 'dev', name)
                # No IPv6 link-local address: no router solicitations or DAD packets of the
                # kernel's own on the path, only what the programs send.
                run_ip('-n', namespace, 'link', 'set', name, 'addrgenmode', 'none')
                run_ip('-n', namespace, 'link', 'set', name, 'up')
        except ImpairError:
            self._close()
            raise
        fd_a, fd_b = self._fds
        self._directions = {'a_to_b': _Direction(fd_a, fd_b, self._initial),
                            'b_to_a': _Direction(fd_b, fd_a, self._initial)}
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._thread = threading.Thread(target=self._run, name='tun_relay', daemon=True)
        self._thread.start()
        return self

    def configure(self, impairment: Impairment | None = None, *,
                  direction: str | None = None, **changes: Any) -> None:
        """Replace the impairment, or change some fields (``delay_s=0.03, cut=True``).

        ``direction`` 'a_to_b' or 'b_to_a' limits the change to one direction.
        """
        names = [direction] if direction else list(self._directions)
        for name in names:
            if name not in self._directions:
                raise ImpairError(f'direction {name!r} is not a_to_b or b_to_a')
        with self._lock:
            for name in names:
                current = self._directions[name]
                try:
                    current.impairment = impairment or replace(current.impairment, **changes)
                except TypeError as error:
                    raise ImpairError(f'unknown impairment field: {error}') from None
                if current.impairment.cut:
                    current.stats.cut += len(current.queue)
                    current.queue.clear()
        self._wake()

    def cut(self, cut: bool = True) -> None:
        """Blackhole the path both ways (True) or restore it (False)."""
        self.configure(cut=cut)

    def impairment(self, direction: str = 'a_to_b') -> Impairment:
        """Return the impairment of one direction now."""
        return self._directions[direction].impairment

    def stats(self) -> dict[str, DirectionStats]:
        """Packet counts per direction (copies)."""
        with self._lock:
            return {name: replace(d.stats) for name, d in self._directions.items()}

    def stop(self) -> None:
        """Stop relaying and remove the devices."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(5.0)
        self._close()

    def __enter__(self) -> TunRelay:
        """Start the relay."""
        return self.start()

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Stop the relay."""
        self.stop()

    def _wake(self) -> None:
        if self._wake_w >= 0:
            with contextlib.suppress(BlockingIOError, OSError):
                os.write(self._wake_w, b'x')

    def _close(self) -> None:
        for fd in (*self._fds, self._wake_r, self._wake_w):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._fds = []
        self._wake_r = self._wake_w = -1

    def _run(self) -> None:
        poller = select.poll()
        by_fd = {d.source: d for d in self._directions.values()}
        for fd in (*by_fd, self._wake_r):
            poller.register(fd, select.POLLIN)
        while not self._stop.is_set():
            now = time.monotonic()
            timeout_ms: float | None = None
            with self._lock:
                for direction in self._directions.values():
                    self._release(direction, now)
                    if direction.queue:
                        wait = max(0.0, direction.queue[0][0] - now) * 1000.0
                        timeout_ms = wait if timeout_ms is None else min(timeout_ms, wait)
            for fd, _ in poller.poll(None if timeout_ms is None else max(timeout_ms, 0.05)):
                if fd == self._wake_r:
                    with contextlib.suppress(BlockingIOError):
                        os.read(self._wake_r, 4096)
                    continue
                self._receive(by_fd[fd])

    def _receive(self, direction: _Direction) -> None:
        while True:
            try:
                packet = os.read(direction.source, _MAX_PACKET)
            except BlockingIOError:
                return
            now = time.monotonic()
            with self._lock:
                impairment = direction.impairment
                if impairment.cut:
                    direction.stats.cut += 1
                    continue
                if impairment.loss > 0 and self._random.random() < impairment.loss:
                    direction.stats.lost += 1
                    continue
                jitter = self._random.uniform(-impairment.jitter_s, impairment.jitter_s)
                due = max(now + max(0.0, impairment.delay_s + jitter), direction.last_due)
                direction.last_due = due
                direction.queue.append((due, packet))
                self._release(direction, now)

    @staticmethod
    def _release(direction: _Direction, now: float) -> None:
        queue = direction.queue
        while queue and queue[0][0] <= now:
            _, packet = queue.popleft()
            try:
                os.write(direction.sink, packet)
                direction.stats.forwarded += 1
            except OSError as error:
                # The far device is down or full: the packet is lost, as on a real path.
                if error.errno not in (errno.EAGAIN, errno.EIO, errno.ENOBUFS):
                    raise
                direction.stats.lost += 1


def _parse_command(line: str) -> dict[str, Any]:
    """Parse ``key=value`` tokens: delay_ms, jitter_ms, loss (0..1), cut (on/off)."""
    changes: dict[str, Any] = {}
    for token in line.split():
        key, sep, value = token.partition('=')
        if not sep:
            raise ImpairError(f'{token!r} is not key=value')
        try:
            if key == 'delay_ms':
                changes['delay_s'] = float(value) / 1000.0
            elif key == 'jitter_ms':
                changes['jitter_s'] = float(value) / 1000.0
            elif key == 'loss':
                changes['loss'] = float(value)
            elif key == 'cut':
                if value not in ('on', 'off'):
                    raise ImpairError(f'cut must be on or off, got {value!r}')
                changes['cut'] = value == 'on'
            else:
                raise ImpairError(f'unknown key {key!r} (delay_ms, jitter_ms, loss, cut)')
        except ValueError:
            raise ImpairError(f'{key}: {value!r} is not a number') from None
    return changes


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``impair`` command: relay between two namespaces; live changes on stdin."""
    parser = argparse.ArgumentParser(
        prog='impair', description=(
            'Impaired IP path between two network namespaces through TUN devices. After '
            '"ready", each stdin line of key=value (delay_ms=30 jitter_ms=5 loss=0.01 cut=on) '
            'changes the path live; "stats" prints counters; EOF or "quit" stops.'))
    parser.add_argument('--ns-a', help='first namespace (made with --create if absent)')
    parser.add_argument('--ns-b', help='second namespace')
    parser.add_argument('--create', action='store_true',
                        help='create both namespaces and remove them on exit')
    parser.add_argument('--addr-a', default='10.231.0.1')
    parser.add_argument('--addr-b', default='10.231.0.2')
    parser.add_argument('--delay-ms', type=float, default=0.0)
    parser.add_argument('--jitter-ms', type=float, default=0.0)
    parser.add_argument('--loss', type=float, default=0.0, help='drop probability, 0..1')
    parser.add_argument('--seed', type=int, default=None)
    args = parser.parse_args(argv)
    pair: NetnsPair | None = None
    try:
        impairment = Impairment(delay_s=args.delay_ms / 1000.0,
                                jitter_s=args.jitter_ms / 1000.0, loss=args.loss)
        if args.create:
            pair = NetnsPair().create()
            ns_a, ns_b = args.ns_a or pair.ns_a, args.ns_b or pair.ns_b
            if args.ns_a or args.ns_b:
                raise ImpairError('--create makes its own namespaces: omit --ns-a/--ns-b')
        elif not (args.ns_a and args.ns_b):
            raise ImpairError('give --ns-a and --ns-b, or --create')
        else:
            ns_a, ns_b = args.ns_a, args.ns_b
        relay = TunRelay(ns_a, ns_b, args.addr_a, args.addr_b, impairment, args.seed).start()
    except ImpairError as error:
        print(f'impair: {error}', file=sys.stderr)
        if pair is not None:
            pair.delete()
        return 1
    print(f'ready {ns_a}={args.addr_a} {ns_b}={args.addr_b} {impairment}', flush=True)
    try:
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            if line == 'quit':
                break
            if line == 'stats':
                print(relay.stats(), flush=True)
                continue
            try:
                relay.configure(**_parse_command(line))
            except ImpairError as error:
                print(f'impair: {error}', file=sys.stderr, flush=True)
                continue
            print(f'set {relay.impairment()}', flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        relay.stop()
        if pair is not None:
            pair.delete()
    return 0


if __name__ == '__main__':
    sys.exit(main())
