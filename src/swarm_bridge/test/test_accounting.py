"""Clock offset, sequence anomalies, delay statistics, drop-oldest queue."""

from __future__ import annotations

import math
import threading

import pytest
from swarm_bridge.accounting import (Arrival, ClockOffsetEstimator, DelayWindow,
                                     DropOldestQueue, SequenceTracker)
from swarm_bridge.errors import AccountingError

MS = 1_000_000


@pytest.mark.parametrize('offset_ms', [-5000.0, 0.0, 37.5])
def test_offset_is_exact_on_a_symmetric_path(offset_ms):
    estimator = ClockOffsetEstimator()
    t1 = 1000 * MS
    one_way = 30 * MS
    t2 = t1 + one_way + int(offset_ms * MS)
    t3 = t2 + 2 * MS
    t4 = t3 - int(offset_ms * MS) + one_way
    sample = estimator.add(t1, t2, t3, t4)
    assert sample.rtt_s == pytest.approx(0.060)
    assert estimator.offset_s == pytest.approx(offset_ms / 1000)


def test_offset_comes_from_the_smallest_rtt():
    estimator = ClockOffsetEstimator(window=4)
    # A queued echo: 40 ms extra on the way out biases its offset by +20 ms.
    estimator.add(0, 70 * MS, 70 * MS, 100 * MS)
    estimator.add(200 * MS, 230 * MS, 230 * MS, 260 * MS)
    assert estimator.offset_s == pytest.approx(0.0)
    assert estimator.rtt_s == pytest.approx(0.060)


def _echo(estimator: ClockOffsetEstimator, k: int, rtt_ms: float, offset_ms: float) -> None:
    """Add echo ``k`` of a symmetric path: ``rtt_ms`` round trip, the peer ``offset_ms`` ahead."""
    t1 = k * 1000 * MS
    one_way = int(rtt_ms * MS / 2)
    t2 = t1 + one_way + int(offset_ms * MS)
    t3 = t2 + 1 * MS  # The peer takes 1 ms to answer: not part of the RTT.
    estimator.add(t1, t2, t3, t3 - int(offset_ms * MS) + one_way)


def test_offset_is_the_best_samples_even_in_the_middle_of_the_window():
    # Issue 20 item 2: the smallest RTT is neither the first nor the last echo, and each echo
    # has its own offset, so only the min-RTT filter gives 3 ms.
    estimator = ClockOffsetEstimator(window=5)
    for k, (rtt_ms, offset_ms) in enumerate([(60, 12), (45, -7), (20, 3), (35, 9), (50, -4)]):
        _echo(estimator, k, rtt_ms, offset_ms)
    assert estimator.offset_s == pytest.approx(0.003)
    assert estimator.rtt_s == pytest.approx(0.050)  # The last echo's RTT.
    _echo(estimator, 5, 40, 1)
    _echo(estimator, 6, 55, 2)
    assert estimator.offset_s == pytest.approx(0.003)  # Still in the last five.
    _echo(estimator, 7, 65, 0)  # Pushes the 20 ms echo out: now the 35 ms one is best.
    assert estimator.offset_s == pytest.approx(0.009)


def test_inconsistent_echo_is_rejected():
    estimator = ClockOffsetEstimator()
    with pytest.raises(AccountingError, match='returned before it was sent'):
        estimator.add(10, 11, 12, 9)
    with pytest.raises(AccountingError, match='replied before it received'):
        estimator.add(10, 12, 11, 20)
    assert math.isnan(estimator.offset_s) and not estimator.ready


def test_sequence_gap_reorder_duplicate():
    tracker = SequenceTracker()
    arrivals = [tracker.add(seq) for seq in (0, 1, 4, 2, 2, 5, 5)]
    assert arrivals == [Arrival.IN_ORDER, Arrival.IN_ORDER, Arrival.AFTER_GAP,
                        Arrival.REORDERED, Arrival.DUPLICATE, Arrival.IN_ORDER,
                        Arrival.DUPLICATE]
    assert (tracker.received, tracker.lost, tracker.reordered, tracker.duplicates) == (
        7, 1, 1, 2)


def test_sequence_restart_keeps_totals():
    tracker = SequenceTracker()
    for seq in (10, 11, 13):
        tracker.add(seq)
    tracker.restart()
    assert tracker.add(0) is Arrival.IN_ORDER
    assert tracker.lost == 1 and tracker.received == 4


def test_sequence_memory_is_bounded():
    tracker = SequenceTracker(memory=10)
    tracker.add(0)
    tracker.add(1000)
    assert tracker.lost == 999
    assert tracker.add(995) is Arrival.REORDERED
    assert tracker.add(5) is Arrival.DUPLICATE  # Forgotten: stays lost.
    assert tracker.lost == 998


def test_delay_window_summary():
    window = DelayWindow(size=100)
    assert math.isnan(window.summary().p50)
    for value in range(1, 201):
        window.add(value / 1000)
    summary = window.summary()
    assert summary.last == pytest.approx(0.2)
    assert summary.p50 == pytest.approx(0.1505)
    assert summary.maximum == pytest.approx(0.2)
    with pytest.raises(AccountingError, match='not finite'):
        window.add(math.inf)


def test_delay_window_mean_median_p95_and_max_on_a_known_window():
    # Issue 20 item 2: sorted, the window is 10 .. 90 ms and 500 ms, so
    # mean = (450 + 500) / 10 = 95 ms; median = (50 + 60) / 2 = 55 ms;
    # p95 (numpy's linear interpolation): rank 0.95 x 9 = 8.55, 90 + 0.55 x 410 = 315.5 ms
    # (p90 would be rank 8.1: 131 ms); max 500 ms; last 30 ms (the last added).
    window = DelayWindow(size=10)
    for delay_ms in (40, 10, 90, 500, 20, 70, 50, 80, 60, 30):
        window.add(delay_ms / 1000)
    summary = window.summary()
    assert summary.mean == pytest.approx(0.095)
    assert summary.p50 == pytest.approx(0.055)
    assert summary.p95 == pytest.approx(0.3155)
    assert summary.maximum == pytest.approx(0.5)
    assert summary.last == pytest.approx(0.03)
    window.add(0.2)  # Pushes out the oldest (40 ms): 10 .. 90 but 40, 200, 500.
    summary = window.summary()
    assert summary.mean == pytest.approx((0.45 - 0.04 + 0.2 + 0.5) / 10)
    assert summary.p50 == pytest.approx((0.06 + 0.07) / 2)
    assert summary.p95 == pytest.approx(0.2 + 0.55 * 0.3)
    assert summary.last == pytest.approx(0.2)


def test_drop_oldest_queue_keeps_the_newest():
    queue: DropOldestQueue[int] = DropOldestQueue(3)
    dropped = [queue.put(value) for value in range(5)]
    assert dropped == [None, None, None, 0, 1]
    assert queue.dropped == 2
    assert queue.drain() == [2, 3, 4]
    assert len(queue) == 0
    with pytest.raises(AccountingError, match='capacity'):
        DropOldestQueue(0)


def test_drop_oldest_queue_is_thread_safe():
    queue: DropOldestQueue[int] = DropOldestQueue(50)
    drained: list[int] = []
    done = threading.Event()

    def consume():
        while not done.is_set():
            drained.extend(queue.drain())

    consumer = threading.Thread(target=consume)
    consumer.start()
    for value in range(20000):
        queue.put(value)
    done.set()
    consumer.join()
    drained.extend(queue.drain())
    assert len(drained) + queue.dropped == 20000
    assert drained == sorted(drained)
