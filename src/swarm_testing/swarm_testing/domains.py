"""ROS domains for tests, allocated per run: no two test processes on this host share one.

Pure module. Each domain id is a lock file (``fcntl.flock``) under a directory shared by
every test process of the host; a lease holds its ids' locks until it is closed (or the
process dies, when the kernel drops the locks). Packages, tests and CI runs can so run side
by side without a hand-picked offset, and a test's subprocesses (given ``ROS_DOMAIN_ID``)
stay inside its lease.

``SWARMNET_TEST_DOMAINS=LOW-HIGH`` sets the pool (default 100-232; Fast DDS refuses ids above
232); ``SWARMNET_TEST_DOMAIN_LOCKS`` the lock directory.
"""

from __future__ import annotations

import errno
import fcntl
import os
import pathlib
import random
import tempfile
from types import TracebackType

from swarm_testing.errors import TestingError

DEFAULT_POOL = (100, 232)


def domain_pool() -> tuple[int, int]:
    """Return the (low, high) ids tests may take, inclusive; raise TestingError if malformed."""
    text = os.environ.get('SWARMNET_TEST_DOMAINS', '')
    if not text:
        return DEFAULT_POOL
    low_text, _, high_text = text.partition('-')
    try:
        low, high = int(low_text), int(high_text)
    except ValueError:
        raise TestingError(f'SWARMNET_TEST_DOMAINS={text!r} is not LOW-HIGH') from None
    if not 0 <= low <= high <= 232:
        raise TestingError(f'SWARMNET_TEST_DOMAINS={text!r} is not within 0-232')
    return low, high


def _lock_dir() -> pathlib.Path:
    default = pathlib.Path(tempfile.gettempdir()) / 'swarmnet-ros-domains'
    path = pathlib.Path(os.environ.get('SWARMNET_TEST_DOMAIN_LOCKS', default))
    path.mkdir(parents=True, exist_ok=True)
    return path


class DomainLease:
    """``count`` consecutive ROS domain ids held for this process until ``close``.

    Attributes:
        ids: The domain ids, consecutive (the experiment runner takes a base and counts up).

    """

    def __init__(self, count: int = 1) -> None:
        """Take ``count`` free consecutive ids; raise TestingError if the pool has none."""
        if count < 1:
            raise TestingError(f'a domain lease needs at least one id, not {count}')
        low, high = domain_pool()
        # Blocks aligned to their size first, so that leases do not fragment the pool; each
        # group shuffled, to spread concurrent runs over it.
        aligned = [s for s in range(low, high - count + 2) if (s - low) % count == 0]
        unaligned = [s for s in range(low, high - count + 2) if (s - low) % count != 0]
        random.shuffle(aligned)
        random.shuffle(unaligned)
        starts = aligned + unaligned
        directory = _lock_dir()
        for start in starts:
            held = self._try_take(directory, range(start, start + count))
            if held is not None:
                self._files = held
                self.ids = tuple(range(start, start + count))
                return
        raise TestingError(f'no {count} free consecutive ROS domains in {low}-{high}: '
                           f'other test runs hold them (locks in {directory})')

    @staticmethod
    def _try_take(directory: pathlib.Path, ids: range) -> list[int] | None:
        files: list[int] = []
        for domain in ids:
            fd = os.open(directory / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as error:
                os.close(fd)
                for taken in files:
                    os.close(taken)
                if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    return None
                raise TestingError(f'cannot lock ROS domain {domain}: {error}') from None
            files.append(fd)
        return files

    @property
    def first(self) -> int:
        """Return the lease's first domain id (for a one-id lease, its only one)."""
        return self.ids[0]

    def env(self, index: int = 0) -> dict[str, str]:
        """``os.environ`` with ROS_DOMAIN_ID set to ``ids[index]``, for a subprocess."""
        return {**os.environ, 'ROS_DOMAIN_ID': str(self.ids[index])}

    def close(self) -> None:
        """Release the ids (closing the files drops their locks)."""
        while self._files:
            os.close(self._files.pop())

    def __enter__(self) -> DomainLease:
        """Return this lease (taken in ``__init__``)."""
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Release the ids."""
        self.close()
