"""Two link engines of this process in two network namespaces, joined by the impaired relay.

A socket belongs to the network namespace of the thread that made it, and a thread starts in
the namespace of the thread that started it. So each engine is started on a thread that first
entered its namespace (``setns``): its listener, its dialling and its lobby threads, and every
socket they make, live there, while the test drives both engines and reads their counters
directly. Used by test_long_paths.py and bench/bench_bridge_long_paths.py. Needs root.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import contextlib
import ctypes
import os
import threading
import time
from typing import TypeVar

from link_helpers import Collector
from swarm_bridge.link import LinkConfig, LinkEngine, PeerSpec
from swarm_testing.impair import Impairment, NetnsPair, TunRelay

CLONE_NEWNET = 0x40000000
_libc = ctypes.CDLL(None, use_errno=True)
T = TypeVar('T')


def in_namespace(namespace: str, call: Callable[[], T]) -> T:
    """Run ``call`` on a new thread inside network namespace ``namespace``; return its result.

    Threads ``call`` starts stay in that namespace.
    """
    outcome: dict[str, object] = {}

    def enter() -> None:
        try:
            fd = os.open(f'/run/netns/{namespace}', os.O_RDONLY | os.O_CLOEXEC)
            try:
                if _libc.setns(fd, CLONE_NEWNET) != 0:
                    number = ctypes.get_errno()
                    raise OSError(number, f'setns {namespace}: {os.strerror(number)}')
            finally:
                os.close(fd)
            outcome['value'] = call()
        except BaseException as error:  # Re-raised on the caller's thread below.
            outcome['error'] = error

    thread = threading.Thread(target=enter, name=f'in_{namespace}')
    thread.start()
    thread.join(30.0)
    if thread.is_alive():
        raise TimeoutError(f'starting in {namespace} took over 30 s')
    if 'error' in outcome:
        raise outcome['error']
    return outcome['value']


@contextlib.contextmanager
def relayed_path(impairment: Impairment, seed: int = 19) -> Iterator[TunRelay]:
    """Two fresh namespaces and the relay between them (``ns_a`` at addr_a, ``ns_b`` at addr_b)."""
    with NetnsPair('swl') as pair, TunRelay(pair.ns_a, pair.ns_b, impairment=impairment,
                                            seed=seed) as relay:
        yield relay


@contextlib.contextmanager
def linked_engines(relay: TunRelay, certs: dict, **settings: float) -> Iterator[
        tuple[LinkEngine, Collector, LinkEngine, Collector, float]]:
    """Server uc in ns_b, then client ucla in ns_a dialling it; yield both and the dial start.

    ``settings`` override LinkConfig's defaults (timeouts, heartbeat) on both sides.
    """
    server, at_server = _engine(LinkConfig(
        site='uc', peers=(PeerSpec('ucla'),), tls=certs['uc'], listen_host=relay.addr_b,
        listen_port=0, **settings))
    try:
        in_namespace(relay.ns_b, server.start)
        client, at_client = _engine(LinkConfig(
            site='ucla', peers=(PeerSpec('uc', relay.addr_b, server.bound_port),),
            tls=certs['ucla'], **settings))
        try:
            started = time.monotonic()
            in_namespace(relay.ns_a, client.start)
            yield server, at_server, client, at_client, started
        finally:
            client.stop()
    finally:
        server.stop()


def _engine(config: LinkConfig) -> tuple[LinkEngine, Collector]:
    collector = Collector()
    engine = LinkEngine(config, on_receive=collector)
    collector.engine = engine
    return engine, collector
