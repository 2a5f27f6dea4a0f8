"""The flush schedule: how long a written message may wait in memory."""

import pytest
from swarm_experiments.errors import BagError
from swarm_experiments.flush import FlushSchedule


def test_a_flush_is_due_one_period_after_the_oldest_unflushed_message():
    schedule = FlushSchedule(0.5)
    assert not schedule.pending and not schedule.due(100.0)
    schedule.written(10.0)
    schedule.written(10.3)  # a later message does not move the deadline
    assert schedule.pending
    assert not schedule.due(10.49)
    assert schedule.due(10.5)
    schedule.flushed()
    assert not schedule.pending and not schedule.due(20.0)
    schedule.written(20.0)
    assert schedule.due(20.6)


def test_checks_come_four_times_a_period():
    assert FlushSchedule(0.5).check_period_s == pytest.approx(0.125)


@pytest.mark.parametrize('period', [0.0, -1.0, float('nan')])
def test_a_period_must_be_positive(period):
    with pytest.raises(BagError, match='flush period .* expected a positive number'):
        FlushSchedule(period)
