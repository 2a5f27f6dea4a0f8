"""The tracker's threads: each built by its owner, started last, stopped within one deadline.

Pure module. A ``Worker`` owns one daemon thread that its constructor builds but does not
start: the owner builds every piece of state the thread touches first and calls ``start``
last (issue 18). ``stop_all`` asks every worker to stop, then joins them within one deadline.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import threading
import time
from typing import Protocol


class Stoppable(Protocol):
    """A thread owner that ``stop_all`` can stop."""

    name: str

    def request_stop(self) -> None:
        """Ask the thread to end; return at once."""

    def join(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s``; return whether the thread has ended."""


class Worker:
    """One daemon thread running ``_run``, started by ``start`` (never by the constructor).

    Args:
        name: The thread's name (also what ``stop_all`` reports).

    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        """Start the thread (once, after everything it touches exists)."""
        self._thread.start()

    def request_stop(self) -> None:
        """Ask the thread to end (thread-safe; returns at once)."""
        raise NotImplementedError

    def join(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the thread to end; return whether it has ended."""
        if self._thread.ident is not None:
            self._thread.join(timeout=max(timeout_s, 0.0))
        return not self._thread.is_alive()

    def _run(self) -> None:
        raise NotImplementedError


def stop_all(workers: Sequence[Stoppable], timeout_s: float,
             monotonic: Callable[[], float] = time.monotonic) -> list[str]:
    """Ask every worker to stop, then join them all within one deadline.

    Returns:
        The names of the workers still running at the deadline (their daemon threads are left
        to end on their own or with the process).

    """
    deadline = monotonic() + timeout_s
    for worker in workers:
        worker.request_stop()
    return [worker.name for worker in workers if not worker.join(deadline - monotonic())]
