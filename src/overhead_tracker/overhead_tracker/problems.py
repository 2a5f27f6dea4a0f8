"""Problems reported once: when one starts, when it changes, and when it ends.

Pure module. A long-running component (a camera that is down, frames refused by the filter)
would otherwise log the same line at frame rate; ``ProblemLatch`` says which updates are
news.
"""

from __future__ import annotations

from dataclasses import dataclass
import threading


@dataclass(frozen=True)
class ProblemChange:
    """A problem that started or changed (``problem`` set) or ended (``problem`` None).

    Attributes:
        key: What the problem is about (e.g. ``top frames``).
        problem: The new problem, or None when it ended.

    """

    key: str
    problem: str | None


class ProblemLatch:
    """The current problem per key; ``update`` returns only the changes (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: dict[str, str] = {}

    def update(self, key: str, problem: str | None) -> ProblemChange | None:
        """Set the current problem of ``key`` (None: none); return the change, if any."""
        with self._lock:
            previous = self._current.get(key)
            if problem is None:
                if previous is None:
                    return None
                del self._current[key]
                return ProblemChange(key, None)
            if problem == previous:
                return None
            self._current[key] = problem
            return ProblemChange(key, problem)

    def current(self) -> dict[str, str]:
        """Return the open problems by key."""
        with self._lock:
            return dict(self._current)
