"""Per-cause fault logging: a line at the start and at the end of each fault, per cause."""

import pytest
from swarm_control.errors import SettingsError
from swarm_control.fault_log import END, FaultLog, ONGOING, OTHER_SOURCES, START


def test_each_cause_starts_on_its_own_even_in_a_flood_of_another():
    log = FaultLog(repeat_s=5.0)
    starts = []
    for k in range(100):
        event = log.occurred('uc', 'speed', f'fast {k}', k * 0.01)
        if event is not None:
            starts.append(event)
    for number, cause in enumerate(['position', 'robot count', 'stamp in the future']):
        event = log.occurred('uc', cause, cause, 1.0 + number * 0.01)
        assert (event.kind, event.cause, event.count) == (START, cause, 1)
    assert [(e.kind, e.detail) for e in starts] == [(START, 'fast 0')]
    assert starts[0].describe() == 'uc: fast 0'
    assert log.total == {'speed': 100, 'position': 1, 'robot count': 1,
                         'stamp in the future': 1}


def test_an_ongoing_fault_is_recalled_every_repeat_period_with_its_count():
    log = FaultLog(repeat_s=5.0)
    assert log.occurred('uc', 'speed', 'a', 0.0).kind == START
    assert log.occurred('uc', 'speed', 'b', 4.9) is None
    reminder = log.occurred('uc', 'speed', 'c', 5.0)
    assert (reminder.kind, reminder.count, reminder.duration_s) == (ONGOING, 3, 5.0)
    assert reminder.describe() == 'uc: speed goes on, 3 times in 5.0 s; latest: c'
    assert log.occurred('uc', 'speed', 'd', 9.9) is None


def test_faults_end_when_their_source_is_good_again_or_after_quiet():
    log = FaultLog(quiet_s=2.0)
    log.occurred('uc', 'speed', 'x', 0.0)
    log.occurred('uc', 'speed', 'x', 0.5)
    log.occurred('uc', 'position', 'y', 0.6)
    log.occurred('ucla', 'speed', 'z', 0.7)
    ended = log.resolved('uc', 1.0)
    assert [(e.kind, e.cause, e.count) for e in ended] == [
        (END, 'position', 1), (END, 'speed', 2)]
    assert ended[1].describe() == 'uc: speed ended after 2 times in 0.5 s'
    assert log.resolved('uc', 1.1) == []
    assert log.active == [('ucla', 'speed')]
    assert log.expire(2.6) == []
    assert [e.source for e in log.expire(2.7)] == ['ucla']
    assert log.active == []
    # Once ended, the same cause starts again with a fresh count.
    assert log.occurred('uc', 'speed', 'x', 3.0).count == 1


def test_sources_beyond_the_limit_are_counted_together():
    log = FaultLog(max_faults=2)
    log.occurred('a', 'speed', 'x', 0.0)
    log.occurred('b', 'speed', 'x', 0.0)
    event = log.occurred('c', 'speed', 'x', 0.0)
    assert (event.kind, event.source) == (START, OTHER_SOURCES)
    assert log.occurred('d', 'speed', 'x', 0.1) is None
    assert len(log.active) == 3


@pytest.mark.parametrize('kwargs', [{'repeat_s': 0.0}, {'quiet_s': float('nan')},
                                    {'max_faults': 0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(SettingsError):
        FaultLog(**kwargs)
