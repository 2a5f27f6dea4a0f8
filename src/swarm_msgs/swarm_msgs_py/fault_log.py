"""Per-cause fault logging: one line when a fault starts, one when it ends, counts between.

Pure module (no rclpy: it returns the events, the caller logs them, ``log_events`` with any
logger that has ``warning`` and ``info``). Every swarmnet component that sees a fault over and
over (rejected inputs, refused connections, a camera that is down, robots in contact, a bag
that cannot be flushed) reports each occurrence here. A fault is keyed by its source (a topic
and a site, a camera, a pair of robots) and its cause (``speed``, ``TLS failed``); each key is
throttled on its own, so a flood of one cause never hides the start of another (one shared
5 s throttle once swallowed 3 of 11 distinct rejections). A fault ends when its source is good
again (``resolved``) or after ``quiet_s`` without an occurrence (``expire``); the end line says
how long it lasted and how many times it occurred. ``counts`` (every occurrence per cause)
and ``active`` are for status messages. Thread-safe.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass
import math
import threading
import time
from typing import Protocol

from swarm_msgs_py.errors import ParameterError

START = 'start'
ONGOING = 'ongoing'
END = 'end'

OTHER_SOURCES = '(other sources)'
"""The source that faults beyond ``max_faults`` distinct keys are counted under."""

OTHER_CAUSES = '(other causes)'
"""The cause that causes beyond ``max_causes`` distinct ones are counted under."""


@dataclass(frozen=True)
class FaultEvent:
    """A line to log about one fault.

    Attributes:
        kind: ``START`` (first occurrence), ``ONGOING`` (a reminder every ``repeat_s``) or
            ``END``.
        source: Where the fault comes from.
        cause: What the fault is.
        count: Occurrences since the fault started.
        duration_s: From the first occurrence to now (end: to the last occurrence), s.
        detail: The latest occurrence's description.

    """

    kind: str
    source: str
    cause: str
    count: int
    duration_s: float
    detail: str

    @property
    def times(self) -> str:
        """Return ``N times in D s`` (how often and for how long)."""
        return (f'{self.count} time{"s" if self.count != 1 else ""} in '
                f'{self.duration_s:.1f} s')

    def describe(self) -> str:
        """Return the log line."""
        if self.kind == START:
            return f'{self.source}: {self.detail}'
        if self.kind == ONGOING:
            return f'{self.source}: {self.cause} goes on, {self.times}; latest: {self.detail}'
        return f'{self.source}: {self.cause} ended after {self.times}'


class Logger(Protocol):
    """What ``log_events`` needs of a logger (``logging.Logger`` and rclpy's both have it)."""

    def warning(self, message: str) -> object:
        """Log ``message`` as a warning."""

    def info(self, message: str) -> object:
        """Log ``message`` as information."""


def log_events(logger: Logger, events: Iterable[FaultEvent | None]) -> None:
    """Log each event: starts and reminders as warnings, ends as information; skip None."""
    for event in events:
        if event is None:
            continue
        if event.kind == END:
            logger.info(event.describe())
        else:
            logger.warning(event.describe())


@dataclass
class _Fault:
    first_s: float
    last_s: float
    reported_s: float
    count: int
    detail: str


class FaultLog:
    """The active faults, by (source, cause), and every cause's count."""

    def __init__(self, repeat_s: float = 5.0, quiet_s: float = 2.0, max_faults: int = 32,
                 max_causes: int = 32, clock: Callable[[], float] = time.monotonic) -> None:
        """Remind of an ongoing fault every ``repeat_s``; end it after ``quiet_s`` of quiet.

        At most ``max_faults`` keys are tracked one by one (the sources may be named by
        remote input); further ones are counted under ``OTHER_SOURCES``. At most
        ``max_causes`` distinct causes are counted (a peer varying its garbage); further ones
        under ``OTHER_CAUSES``. ``clock`` (s) gives the time of calls made without ``now_s``.
        """
        for name, value in (('repeat_s', repeat_s), ('quiet_s', quiet_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'{name} must be finite and > 0, got {value}')
        for name, size in (('max_faults', max_faults), ('max_causes', max_causes)):
            if size < 1:
                raise ParameterError(f'{name} must be >= 1, got {size}')
        self.repeat_s = repeat_s
        self.quiet_s = quiet_s
        self.max_faults = max_faults
        self.max_causes = max_causes
        self._clock = clock
        self._lock = threading.Lock()
        self._faults: dict[tuple[str, str], _Fault] = {}
        self.counts: dict[str, int] = {}
        """Occurrences per cause since the log was made (ended faults included)."""

    @property
    def active(self) -> list[tuple[str, str]]:
        """The (source, cause) of every active fault, sorted."""
        with self._lock:
            return sorted(self._faults)

    def active_counts(self) -> dict[tuple[str, str], int]:
        """Return the occurrences of every active fault since it started."""
        with self._lock:
            return {key: fault.count for key, fault in sorted(self._faults.items())}

    def current(self) -> list[FaultEvent]:
        """Return every active fault as an ``ONGOING`` event (count, duration, latest detail)."""
        with self._lock:
            return [FaultEvent(ONGOING, key[0], key[1], fault.count,
                               fault.last_s - fault.first_s, fault.detail)
                    for key, fault in sorted(self._faults.items())]

    def occurred(self, source: str, cause: str, detail: str,
                 now_s: float | None = None) -> FaultEvent | None:
        """Count one occurrence; return the event to log, if any (start, or a reminder)."""
        now_s = self._clock() if now_s is None else now_s
        with self._lock:
            if cause not in self.counts and len(self.counts) >= self.max_causes:
                cause = OTHER_CAUSES
            self.counts[cause] = self.counts.get(cause, 0) + 1
            key = (source, cause)
            if key not in self._faults and len(self._faults) >= self.max_faults:
                key = (OTHER_SOURCES, cause)
            fault = self._faults.get(key)
            if fault is None:
                self._faults[key] = _Fault(now_s, now_s, now_s, 1, detail)
                return FaultEvent(START, key[0], cause, 1, 0.0, detail)
            fault.count += 1
            fault.last_s = now_s
            fault.detail = detail
            if now_s - fault.reported_s < self.repeat_s:
                return None
            fault.reported_s = now_s
            return FaultEvent(ONGOING, key[0], cause, fault.count, now_s - fault.first_s,
                              detail)

    def holding(self, keys: Collection[tuple[str, str]], now_s: float | None = None) -> None:
        """Keep the active faults of ``keys`` from expiring: they go on (not a new occurrence)."""
        now_s = self._clock() if now_s is None else now_s
        with self._lock:
            for key in keys:
                fault = self._faults.get(key)
                if fault is not None:
                    fault.last_s = now_s

    def resolved(self, source: str, cause: str | None = None) -> list[FaultEvent]:
        """End every active fault of ``source`` (only ``cause``'s if given): it is good again."""
        with self._lock:
            return [self._end(key) for key in sorted(self._faults)
                    if key[0] == source and cause in (None, key[1])]

    def expire(self, now_s: float | None = None) -> list[FaultEvent]:
        """End the faults without an occurrence for ``quiet_s``."""
        now_s = self._clock() if now_s is None else now_s
        with self._lock:
            return [self._end(key) for key, fault in sorted(self._faults.items())
                    if now_s - fault.last_s >= self.quiet_s]

    def _end(self, key: tuple[str, str]) -> FaultEvent:
        fault = self._faults.pop(key)
        return FaultEvent(END, key[0], key[1], fault.count, fault.last_s - fault.first_s,
                          fault.detail)
