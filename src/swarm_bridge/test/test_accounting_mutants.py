"""The accounting's edges that test_accounting.py let mutants through (issue 20 item 3).

Each case is derived by hand; bench/bench_mutation.py names the mutants each one kills:
the estimator's reset, the sequence tracker's running totals and its bounded memory.
"""

from __future__ import annotations

import math

import pytest
from swarm_bridge.accounting import Arrival, ClockOffsetEstimator, SequenceTracker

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
