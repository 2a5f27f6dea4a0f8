"""Per-cause fault logging (swarm_msgs_py.fault_log): one line at the start, one at the end."""

import logging
import threading

import pytest
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.fault_log import (END, FaultLog, log_events, ONGOING, OTHER_CAUSES,
                                     OTHER_SOURCES, START)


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
    assert log.counts == {'speed': 100, 'position': 1, 'robot count': 1,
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
    ended = log.resolved('uc')
    assert [(e.kind, e.cause, e.count) for e in ended] == [
        (END, 'position', 1), (END, 'speed', 2)]
    assert ended[1].describe() == 'uc: speed ended after 2 times in 0.5 s'
    assert log.resolved('uc') == []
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
                                    {'max_faults': 0}, {'max_causes': 0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ParameterError):
        FaultLog(**kwargs)


def test_one_cause_of_a_source_ends_alone():
    log = FaultLog()
    log.occurred('uc', 'speed', 'x', 0.0)
    log.occurred('uc', 'position', 'y', 0.0)
    assert [e.cause for e in log.resolved('uc', 'speed')] == ['speed']
    assert log.active == [('uc', 'position')]


def test_a_held_fault_does_not_expire_and_keeps_its_count():
    log = FaultLog(quiet_s=2.0)
    log.occurred('contacts', '11-12', 'touch', 0.0)
    for k in range(1, 10):
        log.holding([('contacts', '11-12'), ('contacts', 'not active')], float(k))
    assert log.expire(10.0) == []
    [ended] = log.expire(11.0)
    assert (ended.count, ended.duration_s) == (1, 9.0)
    assert log.active == []


def test_causes_beyond_the_limit_are_counted_together_and_counts_stay_bounded():
    log = FaultLog(max_causes=3, clock=lambda: 0.0)
    for k in range(10):
        log.occurred('lobby', f'garbage {k}', 'x')
    assert log.counts == {'garbage 0': 1, 'garbage 1': 1, 'garbage 2': 1, OTHER_CAUSES: 7}
    assert log.active_counts()[('lobby', OTHER_CAUSES)] == 7


def test_the_clock_stands_in_for_a_missing_time():
    now = [0.0]
    log = FaultLog(repeat_s=1.0, quiet_s=1.0, clock=lambda: now[0])
    assert log.occurred('uc', 'speed', 'x').kind == START
    now[0] = 1.0
    assert log.occurred('uc', 'speed', 'x').kind == ONGOING
    now[0] = 2.0
    assert [e.kind for e in log.expire()] == [END]


def test_log_events_logs_starts_as_warnings_and_ends_as_information(caplog):
    log = FaultLog()
    logger = logging.getLogger('test_fault_log')
    with caplog.at_level(logging.INFO, logger='test_fault_log'):
        log_events(logger, [log.occurred('uc', 'speed', 'too fast', 0.0), None])
        log_events(logger, log.resolved('uc'))
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (logging.WARNING, 'uc: too fast'),
        (logging.INFO, 'uc: speed ended after 1 time in 0.0 s')]


def test_occurrences_from_many_threads_are_all_counted():
    log = FaultLog()

    def report() -> None:
        for _ in range(1000):
            log.occurred('lobby', 'sent nothing', 'x', 0.0)

    threads = [threading.Thread(target=report) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=10.0)
    assert log.counts == {'sent nothing': 4000}
    assert log.active_counts() == {('lobby', 'sent nothing'): 4000}


def test_current_lists_every_active_fault_with_its_count_and_latest_detail():
    log = FaultLog()
    log.occurred('ch /a', 'no schema', 'first', 0.0)
    log.occurred('ch /a', 'no schema', 'second', 2.0)
    [event] = log.current()
    assert (event.kind, event.source, event.count, event.duration_s, event.detail) == (
        ONGOING, 'ch /a', 2, 2.0, 'second')
