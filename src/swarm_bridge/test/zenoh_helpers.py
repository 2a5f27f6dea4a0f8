"""Zenoh transport test helpers: a free port, a router, an engine with a Collector."""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import socket

from link_helpers import collected, Collector
from swarm_bridge.zenoh_link import open_router, ZenohEngine, ZenohLinkConfig

FAST = {'heartbeat_period_s': 0.05, 'dead_timeout_s': 0.5}


def free_port() -> int:
    """Return a TCP port free on loopback now (Zenoh is told a port, it reports none back)."""
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def router(certs, sites: tuple[str, ...] = ('ucla', 'uc', 'sceaux')) -> Iterator[str]:
    """Run a TLS router with access control for ``sites``; yield its endpoint."""
    endpoint = f'tls/127.0.0.1:{free_port()}'
    session = open_router([endpoint], certs['router'], sites)
    try:
        yield endpoint
    finally:
        session.close()


@contextlib.contextmanager
def engine(site: str, peers: list[str], tls, **settings) -> Iterator[
        tuple[ZenohEngine, Collector]]:
    """Start a Zenoh engine with a Collector; ``settings`` are ZenohLinkConfig fields."""
    config = ZenohLinkConfig(site=site, peers=tuple(peers), tls=tls, **{**FAST, **settings})
    with collected(lambda collector: ZenohEngine(config, on_receive=collector)) as started:
        yield started
