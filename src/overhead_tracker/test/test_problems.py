"""Problems are news once: when they start, when they change, when they end."""

from __future__ import annotations

from overhead_tracker.problems import ProblemChange, ProblemLatch


def test_only_changes_of_a_problem_are_reported_per_key():
    latch = ProblemLatch()
    assert latch.update('top frames', None) is None
    assert latch.update('top frames', 'cannot open') == ProblemChange('top frames', 'cannot open')
    assert latch.update('top frames', 'cannot open') is None
    assert latch.update('left frames', 'cannot open') == ProblemChange('left frames',
                                                                       'cannot open')
    assert latch.update('top frames', 'stopped') == ProblemChange('top frames', 'stopped')
    assert latch.current() == {'top frames': 'stopped', 'left frames': 'cannot open'}
    assert latch.update('top frames', None) == ProblemChange('top frames', None)
    assert latch.update('top frames', None) is None
    assert latch.current() == {'left frames': 'cannot open'}
