"""The accounting's edges that test_accounting.py let mutants through (issue 20 item 3).

Each case is derived by hand; bench/bench_mutation.py names the mutants each one kills:
the estimator's reset, the sequence tracker's running totals and its bounded memory, the
delay window's size and its empty summary, the smallest sizes that are valid.
"""

from __future__ import annotations

from dataclasses import astuple
import math

import pytest
from swarm_bridge.accounting import (Arrival, ClockOffsetEstimator, DelayWindow,
                                     DropOldestQueue, SequenceTracker)
from swarm_bridge.errors import AccountingError

MS = 1_000_000


def test_reset_forgets_every_echo():
    estimator = ClockOffsetEstimator(window=4)
    estimator.add(0, 10 * MS, 10 * MS, 20 * MS)  # RTT 20 ms, offset 0.
    estimator.reset()
    assert not estimator.ready and estimator.last is None
    assert math.isnan(estimator.offset_s) and math.isnan(estimator.rtt_s)
    # A slower echo after the reset is the best one: the forgotten 20 ms echo no longer is.
    estimator.add(100 * MS, 160 * MS, 160 * MS, 200 * MS)  # RTT 100 ms, offset +10 ms.
    assert estimator.offset_s == pytest.approx(0.010)


def test_losses_and_reorders_add_up_over_several_gaps():
    tracker = SequenceTracker()
    arrivals = [tracker.add(seq) for seq in (0, 2, 5, 1, 3, 1)]
    assert arrivals == [Arrival.IN_ORDER, Arrival.AFTER_GAP, Arrival.AFTER_GAP,
                        Arrival.REORDERED, Arrival.REORDERED, Arrival.DUPLICATE]
    # 1, 3 and 4 skipped; 1 and 3 came late; the second 1 is a duplicate.
    assert (tracker.lost, tracker.reordered, tracker.duplicates) == (1, 2, 1)


def test_a_gap_remembers_only_the_numbers_it_skipped():
    tracker = SequenceTracker()
    for seq in (0, 1, 3):
        tracker.add(seq)
    assert tracker.add(1) is Arrival.DUPLICATE  # Received before the gap: not missing.
    assert tracker.lost == 1


def test_the_memory_holds_exactly_its_size_across_gaps():
    # memory 3: the gap 0 -> 10 remembers 7, 8, 9 (all three); then 3 -> ... drops the oldest.
    tracker = SequenceTracker(memory=3)
    tracker.add(0)
    tracker.add(10)
    assert tracker.add(7) is Arrival.REORDERED  # The oldest of the three is still held.
    tracker = SequenceTracker(memory=3)
    for seq in (0, 3, 6):  # Missing 1, 2 then 4, 5: four, so 1 is forgotten.
        tracker.add(seq)
    assert tracker.add(1) is Arrival.DUPLICATE
    assert [tracker.add(seq) for seq in (2, 4, 5)] == [Arrival.REORDERED] * 3
    assert tracker.lost == 1


def test_the_default_memory_is_4096_numbers():
    tracker = SequenceTracker()
    tracker.add(0)
    tracker.add(5001)  # Skips 1 .. 5000: remembers the last 4096, 905 .. 5000.
    assert tracker.add(905) is Arrival.REORDERED
    assert tracker.add(904) is Arrival.DUPLICATE


def test_an_empty_window_summarises_to_nan_in_every_field():
    assert all(math.isnan(value) for value in astuple(DelayWindow().summary()))


def test_the_default_window_is_the_last_1000_delays():
    window = DelayWindow()
    window.add(100.0)
    for _ in range(1000):
        window.add(0.001)
    assert window.summary().maximum == pytest.approx(0.001)  # The 100 s delay pushed out.


def test_a_window_of_one_holds_the_last_delay():
    window = DelayWindow(size=1)
    window.add(0.5)
    window.add(0.2)
    assert window.summary().maximum == pytest.approx(0.2)
    with pytest.raises(AccountingError, match='^size must be >= 1, got 0$'):
        DelayWindow(size=0)


def test_the_default_estimator_window_is_16_echoes():
    estimator = ClockOffsetEstimator()
    estimator.add(0, 10 * MS, 10 * MS, 20 * MS)  # The best echo: RTT 20 ms, offset 0.
    for k in range(1, 16):  # Fifteen worse ones, offset +10 ms: the best is still held.
        estimator.add(k * 1000 * MS, k * 1000 * MS + 60 * MS, k * 1000 * MS + 60 * MS,
                      k * 1000 * MS + 100 * MS)
    assert estimator.offset_s == pytest.approx(0.0)
    estimator.add(16_000 * MS, 16_060 * MS, 16_060 * MS, 16_100 * MS)  # The 17th pushes it out.
    assert estimator.offset_s == pytest.approx(0.010)


def test_an_instant_echo_is_valid_and_its_rtt_exactly_zero():
    estimator = ClockOffsetEstimator(window=1)
    sample = estimator.add(5 * MS, 7 * MS, 7 * MS, 5 * MS)  # t4 == t1: all within one tick.
    assert sample.rtt_s == 0.0 and sample.offset_s == pytest.approx(0.002)
    with pytest.raises(AccountingError, match='^window must be >= 1, got 0$'):
        ClockOffsetEstimator(window=0)


def test_a_queue_of_one_keeps_the_newest():
    queue: DropOldestQueue[int] = DropOldestQueue(1)
    assert queue.put(1) is None
    assert queue.put(2) == 1
    assert queue.drain() == [2]
    with pytest.raises(AccountingError, match='^capacity must be >= 1, got 0$'):
        DropOldestQueue(0)
