"""Per-link bookkeeping: clock offset, sequence anomalies, delay statistics, bounded buffers.

Pure module (no rclpy, no messages). Times are nanoseconds of wall clocks unless a name ends
in ``_s`` (seconds). The per-link CSV delay log is ``swarm_msgs_py.link_log``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import enum
import math
import threading
from typing import Generic, TypeVar

import numpy as np
from swarm_bridge.errors import AccountingError

T = TypeVar('T')


@dataclass(frozen=True)
class ClockSample:
    """One echo: round-trip time and peer-minus-local clock offset, s."""

    rtt_s: float
    offset_s: float


class ClockOffsetEstimator:
    """NTP-style estimate of the peer clock minus the local clock.

    From an echo sent at local ``t1``, received by the peer at ``t2``, answered at ``t3`` and
    back at local ``t4``: offset = ((t2 - t1) + (t3 - t4)) / 2, rtt = (t4 - t1) - (t3 - t2).
    The estimate is the offset of the sample with the smallest RTT among the last ``window``
    (the one least spoilt by queueing), as NTP's clock filter does.
    """

    def __init__(self, window: int = 16) -> None:
        """Keep the last ``window`` samples (>= 1)."""
        if window < 1:
            raise AccountingError(f'window must be >= 1, got {window}')
        self._samples: deque[ClockSample] = deque(maxlen=window)
        self.last: ClockSample | None = None
        self._best_offset_s = math.nan  # Read per received matrix: kept, not recomputed.

    def add(self, t1_ns: int, t2_ns: int, t3_ns: int, t4_ns: int) -> ClockSample:
        """Add one echo's four times; raise AccountingError if they are inconsistent."""
        if t4_ns < t1_ns:
            raise AccountingError(f'echo returned before it was sent ({t4_ns} < {t1_ns})')
        if t3_ns < t2_ns:
            raise AccountingError(f'peer replied before it received ({t3_ns} < {t2_ns})')
        rtt_ns = (t4_ns - t1_ns) - (t3_ns - t2_ns)
        sample = ClockSample(rtt_s=max(rtt_ns, 0) * 1e-9,
                             offset_s=((t2_ns - t1_ns) + (t3_ns - t4_ns)) * 0.5e-9)
        self._samples.append(sample)
        self.last = sample
        self._best_offset_s = min(self._samples, key=lambda kept: kept.rtt_s).offset_s
        return sample

    @property
    def ready(self) -> bool:
        """True once one echo has completed."""
        return self.last is not None

    @property
    def offset_s(self) -> float:
        """Best offset estimate, s (peer clock minus local clock); nan before any echo."""
        return self._best_offset_s

    @property
    def rtt_s(self) -> float:
        """Last measured round-trip time, s; nan before any echo."""
        return math.nan if self.last is None else self.last.rtt_s

    def reset(self) -> None:
        """Forget all samples (a new connection may take another path)."""
        self._samples.clear()
        self.last = None
        self._best_offset_s = math.nan


class Arrival(enum.Enum):
    """How a sequence number relates to those seen before."""

    IN_ORDER = 'in_order'
    AFTER_GAP = 'after_gap'
    REORDERED = 'reordered'
    DUPLICATE = 'duplicate'


class SequenceTracker:
    """Count lost, duplicate and reordered messages from a sender's sequence numbers.

    A jump past the next expected number counts the skipped ones as lost; one of them arriving
    later is moved from lost to reordered. Up to ``memory`` missing numbers are remembered;
    older ones stay lost even if they arrive (then counted as duplicates, conservatively).
    """

    def __init__(self, memory: int = 4096) -> None:
        """Remember up to ``memory`` missing sequence numbers."""
        self._memory = memory
        self._missing: dict[int, None] = {}
        self._next: int | None = None
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self.reordered = 0

    def add(self, seq: int) -> Arrival:
        """Account for one received sequence number."""
        self.received += 1
        if self._next is None or seq == self._next:
            self._next = seq + 1
            return Arrival.IN_ORDER
        if seq > self._next:
            skipped = seq - self._next
            self.lost += skipped
            for missing in range(max(self._next, seq - self._memory), seq):
                self._missing[missing] = None
            while len(self._missing) > self._memory:
                del self._missing[next(iter(self._missing))]
            self._next = seq + 1
            return Arrival.AFTER_GAP
        if seq in self._missing:
            del self._missing[seq]
            self.lost -= 1
            self.reordered += 1
            return Arrival.REORDERED
        self.duplicates += 1
        return Arrival.DUPLICATE

    def restart(self) -> None:
        """Expect any number next (the sender restarted its counter); keep the totals."""
        self._next = None
        self._missing.clear()


@dataclass(frozen=True)
class DelaySummary:
    """Delay statistics over a window, s; nan when no message is in the window."""

    last: float
    mean: float
    p50: float
    p95: float
    maximum: float


class DelayWindow:
    """The last ``size`` delays, s, and their summary."""

    def __init__(self, size: int = 1000) -> None:
        """Keep the last ``size`` (>= 1) delays."""
        if size < 1:
            raise AccountingError(f'size must be >= 1, got {size}')
        self._delays: deque[float] = deque(maxlen=size)

    def add(self, delay_s: float) -> None:
        """Add one finite delay, s."""
        if not math.isfinite(delay_s):
            raise AccountingError(f'delay {delay_s} is not finite')
        self._delays.append(delay_s)

    def summary(self) -> DelaySummary:
        """Summarise the window."""
        if not self._delays:
            return DelaySummary(math.nan, math.nan, math.nan, math.nan, math.nan)
        values = np.fromiter(self._delays, dtype=np.float64, count=len(self._delays))
        p50, p95 = np.percentile(values, [50.0, 95.0])
        return DelaySummary(last=float(values[-1]), mean=float(values.mean()), p50=float(p50),
                            p95=float(p95), maximum=float(values.max()))


class DropOldestQueue(Generic[T]):
    """A thread-safe bounded FIFO that never blocks: a put into a full queue drops the oldest.

    State is a latest-value stream, so the newest item is always kept; ``dropped`` counts the
    items pushed out.
    """

    def __init__(self, capacity: int) -> None:
        """Hold at most ``capacity`` (>= 1) items."""
        if capacity < 1:
            raise AccountingError(f'capacity must be >= 1, got {capacity}')
        self._items: deque[T] = deque()
        self._capacity = capacity
        self._lock = threading.Lock()
        self.dropped = 0

    def put(self, item: T) -> T | None:
        """Append ``item``; return the item dropped to make room, or None."""
        with self._lock:
            dropped = None
            if len(self._items) >= self._capacity:
                dropped = self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            return dropped

    def pop(self) -> T | None:
        """Remove and return the oldest item, or None if empty."""
        with self._lock:
            return self._items.popleft() if self._items else None

    def drain(self) -> list[T]:
        """Remove and return every queued item, oldest first."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        """Return the number of queued items."""
        with self._lock:
            return len(self._items)
