"""When a bag being written hands its buffered messages to the operating system.

Pure module. The MCAP writer keeps messages in memory until a chunk is full (1 MiB), so a
recorder killed with SIGKILL would lose every message of that chunk: at 50 Hz that can be tens
of seconds. A ``FlushSchedule`` bounds the time a message waits in memory: the bag notes when
the oldest unflushed message was written, and a caller that asks at least every
``check_period_s`` flushes once it is ``period_s`` old. A message thus reaches the file at most
``period_s + check_period_s`` after it was written, and a SIGKILL loses no more than that.
"""

from __future__ import annotations

from swarm_experiments.errors import BagError


class FlushSchedule:
    """The age of the oldest message not yet flushed, and whether a flush is due."""

    # How often a caller should ask ``due``, as a share of the period.
    CHECKS_PER_PERIOD = 4

    def __init__(self, period_s: float) -> None:
        """Flush messages once the oldest unflushed one is ``period_s`` seconds old.

        Raises:
            BagError: The period is not a positive number of seconds.

        """
        if not period_s > 0.0:
            raise BagError(f'flush period {period_s!r} s: expected a positive number of seconds')
        self.period_s = float(period_s)
        self._oldest_s: float | None = None

    @property
    def check_period_s(self) -> float:
        """How often to ask ``due`` so that no message waits longer than 1.25 periods."""
        return self.period_s / self.CHECKS_PER_PERIOD

    @property
    def pending(self) -> bool:
        """Whether a message was written since the last flush."""
        return self._oldest_s is not None

    def written(self, now_s: float) -> None:
        """Note a message written at ``now_s`` (monotonic seconds)."""
        if self._oldest_s is None:
            self._oldest_s = now_s

    def due(self, now_s: float) -> bool:
        """Whether the oldest unflushed message is at least one period old at ``now_s``."""
        return self._oldest_s is not None and now_s - self._oldest_s >= self.period_s

    def flushed(self) -> None:
        """Note that everything written so far is on its way to the file."""
        self._oldest_s = None
