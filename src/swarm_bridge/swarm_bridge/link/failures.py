"""Repeated failures logged as one line per cause and period, with a count.

Pure module (no rclpy, no messages). A flood of bad connections must not become a flood of log
lines: the first failure of a cause is logged at once with its detail (the address), the
others within the period are counted, and when the period ends one line gives their number;
a cause that repeated and then stops gets one more line saying it ended.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
import logging
import threading
import time

DEFAULT_PERIOD_S = 10.0
# Distinct causes in one period; more (a peer varying its garbage) are counted as one.
MAX_CAUSES = 32
OTHER = 'other failures'


@dataclass
class _Window:
    """One cause's current period: when it ends, how many came in it, the last detail."""

    ends: float
    count: int = 0
    last: str = ''
    repeated: bool = False


class FailureLog:
    """One log line per cause per period; ``counts`` holds each cause's total (tests read it).

    ``report`` may be called from any thread; ``tick`` writes the lines of periods that have
    ended (the caller's loop calls it, ``report`` does too).
    """

    def __init__(self, logger: logging.Logger, period_s: float = DEFAULT_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Log to ``logger`` (warning level) with ``period_s`` between lines of a cause."""
        self._logger = logger
        self._period_s = period_s
        self._clock = clock
        self._lock = threading.Lock()
        self._windows: dict[str, _Window] = {}
        self.counts: Counter[str] = Counter()

    def report(self, cause: str, detail: str) -> None:
        """Count one failure of ``cause`` (no addresses in it: they go in ``detail``)."""
        now = self._clock()
        self.tick(now)
        with self._lock:
            if cause not in self._windows and len(self._windows) >= MAX_CAUSES:
                cause = OTHER
            self.counts[cause] += 1
            window = self._windows.get(cause)
            if window is None:
                self._windows[cause] = _Window(ends=now + self._period_s)
                self._logger.warning('%s [%s]; repeats are counted, one line per %g s', cause,
                                     detail, self._period_s)
                return
            window.count += 1
            window.last = detail

    def tick(self, now: float | None = None) -> None:
        """Write the line of every cause whose period has ended."""
        now = self._clock() if now is None else now
        with self._lock:
            for cause, window in list(self._windows.items()):
                if now < window.ends:
                    continue
                if window.count:
                    self._logger.warning('%s: %d more in the last %g s (last [%s])', cause,
                                         window.count, self._period_s, window.last)
                    self._windows[cause] = _Window(ends=now + self._period_s, repeated=True)
                    continue
                del self._windows[cause]
                if window.repeated:
                    self._logger.warning('%s: ended, none in the last %g s (%d in all)', cause,
                                         self._period_s, self.counts[cause])
