"""Per-cause fault logging: one line when a fault starts, one when it ends, counts between.

Pure module (no logger: it returns the events, the node logs them). A fault is keyed by its
source (e.g. a topic and a site) and its cause (e.g. ``speed``); each key is throttled on its
own, so a flood of one cause never hides the start of another (one shared throttle once
swallowed 3 of 11 distinct rejections). A fault ends when its source is good again
(``resolved``) or after ``quiet_s`` without an occurrence (``expire``).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from swarm_control.errors import SettingsError

START = 'start'
ONGOING = 'ongoing'
END = 'end'

OTHER_SOURCES = '(other sources)'
"""The source that faults beyond ``max_faults`` distinct keys are counted under."""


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

    def describe(self) -> str:
        """Return the log line."""
        if self.kind == START:
            return f'{self.source}: {self.detail}'
        times = f'{self.count} time{"s" if self.count != 1 else ""} in {self.duration_s:.1f} s'
        if self.kind == ONGOING:
            return f'{self.source}: {self.cause} goes on, {times}; latest: {self.detail}'
        return f'{self.source}: {self.cause} ended after {times}'


@dataclass
class _Fault:
    first_s: float
    last_s: float
    reported_s: float
    count: int
    detail: str


class FaultLog:
    """The active faults, by (source, cause)."""

    def __init__(self, repeat_s: float = 5.0, quiet_s: float = 2.0,
                 max_faults: int = 32) -> None:
        """Remind of an ongoing fault every ``repeat_s``; end it after ``quiet_s`` of quiet.

        At most ``max_faults`` keys are tracked one by one (the sources may be named by
        remote input); further ones are counted under ``OTHER_SOURCES``.
        """
        for name, value in (('repeat_s', repeat_s), ('quiet_s', quiet_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise SettingsError(f'{name} must be finite and > 0, got {value}')
        if max_faults < 1:
            raise SettingsError(f'max_faults must be >= 1, got {max_faults}')
        self.repeat_s = repeat_s
        self.quiet_s = quiet_s
        self.max_faults = max_faults
        self._faults: dict[tuple[str, str], _Fault] = {}
        self.total: dict[str, int] = {}
        """Occurrences per cause since the log was made (ended faults included)."""

    @property
    def active(self) -> list[tuple[str, str]]:
        """The (source, cause) of every active fault, sorted."""
        return sorted(self._faults)

    def occurred(self, source: str, cause: str, detail: str,
                 now_s: float) -> FaultEvent | None:
        """Count one occurrence; return the event to log, if any (start, or a reminder)."""
        key = (source, cause)
        if key not in self._faults and len(self._faults) >= self.max_faults:
            key = (OTHER_SOURCES, cause)
        self.total[cause] = self.total.get(cause, 0) + 1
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
        return FaultEvent(ONGOING, key[0], cause, fault.count, now_s - fault.first_s, detail)

    def resolved(self, source: str, now_s: float) -> list[FaultEvent]:
        """End every active fault of ``source`` (its input is good again)."""
        return [self._end(key) for key in sorted(self._faults) if key[0] == source]

    def expire(self, now_s: float) -> list[FaultEvent]:
        """End the faults without an occurrence for ``quiet_s``."""
        return [self._end(key) for key, fault in sorted(self._faults.items())
                if now_s - fault.last_s >= self.quiet_s]

    def _end(self, key: tuple[str, str]) -> FaultEvent:
        fault = self._faults.pop(key)
        return FaultEvent(END, key[0], key[1], fault.count, fault.last_s - fault.first_s,
                          fault.detail)
