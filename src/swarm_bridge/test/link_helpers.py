"""Link-engine test helpers shared by the link, outage and bridge node tests."""

from __future__ import annotations

from collections.abc import Callable, Iterator
import contextlib
import threading
import time
from typing import TypeVar

from swarm_bridge.link import LinkConfig, LinkEngine, LinkSnapshot, PeerSpec, Received
from swarm_bridge.transport import Transport

T = TypeVar('T', bound=Transport)

FAST = {'heartbeat_period_s': 0.05, 'dead_timeout_s': 0.5, 'connect_timeout_s': 0.5,
        'handshake_timeout_s': 0.5, 'pre_handshake_timeout_s': 0.25, 'backoff_initial_s': 0.02,
        'backoff_max_s': 0.1}


class Collector:
    """on_receive target: gathers what an engine (of either transport) received."""

    def __init__(self) -> None:
        self.engine: Transport | None = None
        self.items: list[Received] = []
        self._lock = threading.Lock()

    def __call__(self) -> None:
        assert self.engine is not None
        with self._lock:
            self.items.extend(self.engine.inbound.drain())

    def seqs(self) -> list[int]:
        """Return the link_seq of every matrix received so far."""
        with self._lock:
            return [item.link_seq for item in self.items]


@contextlib.contextmanager
def engine(site: str, peers: list[str], tls, listen: bool = False, port: int = 0,
           clock_ns: Callable[[], int] = time.time_ns, **overrides) -> Iterator[
               tuple[LinkEngine, Collector]]:
    """Start a link engine with a Collector; it listens on ``port`` (0: any) if ``listen``."""
    settings = {**FAST, **overrides}
    config = LinkConfig(site=site, peers=tuple(PeerSpec.parse(p) for p in peers), tls=tls,
                        listen_host='127.0.0.1', listen_port=port if listen else None,
                        **settings)

    def make(collector: Collector) -> LinkEngine:
        return LinkEngine(config, on_receive=collector, clock_ns=clock_ns)

    with collected(make) as started:
        yield started


@contextlib.contextmanager
def collected(make: Callable[[Collector], T]) -> Iterator[tuple[T, Collector]]:
    """Start the engine ``make`` builds round a Collector; stop it on the way out."""
    collector = Collector()
    link = make(collector)
    collector.engine = link
    link.start()
    try:
        yield link, collector
    finally:
        link.stop()


def snap(link: LinkEngine, peer: str) -> LinkSnapshot:
    """Return the snapshot of ``link``'s link to ``peer``."""
    return next(s for s in link.snapshot() if s.peer == peer)


def connected(link: LinkEngine, peer: str) -> bool:
    """Whether ``link``'s link to ``peer`` is up."""
    return snap(link, peer).connected
