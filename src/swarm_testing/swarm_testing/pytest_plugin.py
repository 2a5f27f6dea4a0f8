"""pytest plugin of swarmnet's tests (registered by this package's ``pytest11`` entry point).

Every package's tests get, through pytest and without importing a conftest:

- ``ros_domain``: a ROS domain id leased for the test alone (see ``swarm_testing.domains``);
- ``ros_domains``: ``ros_domains(count)`` leases ``count`` consecutive ids for the test;
- the ``root`` marker: ``@pytest.mark.root`` skips the test, with the reason, unless it runs
  as root (network namespaces, TUN devices, real-time scheduling).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import os

import pytest
from swarm_testing.domains import DomainLease


def pytest_configure(config: pytest.Config) -> None:
    """Register the ``root`` marker."""
    config.addinivalue_line('markers', 'root: needs root; skipped with the reason otherwise')


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Skip a ``root`` test, saying why, when not running as root."""
    marker = item.get_closest_marker('root')
    if marker is not None and os.geteuid() != 0:
        what = marker.args[0] if marker.args else 'network namespaces and TUN devices'
        pytest.skip(f'needs root ({what}); running as uid {os.geteuid()}')


@pytest.fixture
def ros_domains() -> Iterator[Callable[[int], DomainLease]]:
    """Yield a function that leases ``count`` consecutive ROS domains for this test."""
    leases: list[DomainLease] = []

    def lease(count: int = 1) -> DomainLease:
        leases.append(DomainLease(count))
        return leases[-1]

    try:
        yield lease
    finally:
        for taken in leases:
            taken.close()


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """Yield a ROS domain id that no other test on this host uses while this test runs."""
    with DomainLease(1) as lease:
        yield lease.first
