"""Plausibility limits on incoming matrices: count, positions, speeds, future stamps."""

import math

import pytest
from site_states import SECOND, states
from swarm_control import plausibility
from swarm_control.errors import ImplausibleStates, SettingsError
from swarm_control.plausibility import check_count, check_states, Plausibility

LIMITS = Plausibility(max_robots=5, arena_min=(0.0, 0.0), arena_max=(3.0, 3.0),
                      position_margin_m=1.0, max_speed_mps=2.0, clock_tolerance_s=0.5)
NOW_NS = 10 * SECOND


def test_plausible_states_pass_including_the_margin_and_the_tolerance():
    check_states(states('ucla', [0, 1], [[-0.99, 3.99], [1.5, 1.5]],
                        [[1.4, 1.4], [0.0, -2.0]], stamp_s=10.49), NOW_NS, LIMITS)
    check_states(states('ucla', [], []), NOW_NS, LIMITS)
    # Old stamps are the staleness timeout's job, not refused here.
    check_states(states('ucla', [0], [[1.0, 1.0]], stamp_s=-1000.0), NOW_NS, LIMITS)


@pytest.mark.parametrize(('matrix', 'cause', 'match'), [
    (states('ucla', range(6), [[1.0, 1.0]] * 6), plausibility.COUNT,
     'robot count: 6 robots, more than max_robots 5'),
    (states('ucla', [0, 7], [[1.0, 1.0], [4.2, 1.0]]), plausibility.POSITION,
     r'robot id 7 at \(4.2, 1\) m, more than 1 m outside'),
    (states('ucla', [3], [[1.0, -1.5]]), plausibility.POSITION, 'robot id 3'),
    (states('ucla', [0, 2], [[1.0, 1.0]] * 2, [[0.0, 0.0], [1e300, 0.0]]), plausibility.SPEED,
     r'robot id 2 moving at \(1e\+300, 0\) m/s'),
    (states('ucla', [0], [[1.0, 1.0]], [[1.5, 1.5]]), plausibility.SPEED, 'limit of 2 m/s'),
    (states('ucla', [0], [[1.0, 1.0]], stamp_s=10.0 + 3600.0), plausibility.FUTURE_STAMP,
     r'stamped 3600.000 s ahead of this clock \(clock_tolerance_s 0.5\)'),
])
def test_implausible_states_are_refused_naming_the_cause(matrix, cause, match):
    with pytest.raises(ImplausibleStates, match=match) as raised:
        check_states(matrix, NOW_NS, LIMITS)
    assert raised.value.cause == cause and cause in plausibility.CAUSES


def test_count_is_checked_from_the_column_lengths_alone():
    check_count((5, 5, 5), LIMITS)
    check_count((), LIMITS)
    with pytest.raises(ImplausibleStates, match='10000 robots') as raised:
        check_count((3, 10_000, 3), LIMITS)
    assert raised.value.cause == plausibility.COUNT


@pytest.mark.parametrize(('changes', 'match'), [
    ({'max_robots': 0}, 'max_robots must be an integer >= 1'),
    ({'max_robots': 2.5}, 'max_robots must be an integer'),
    ({'position_margin_m': -1.0}, 'position_margin_m must be finite and >= 0'),
    ({'clock_tolerance_s': math.inf}, 'clock_tolerance_s must be finite'),
    ({'max_speed_mps': 0.0}, 'max_speed_mps must be finite and > 0'),
    ({'arena_max': (0.0, 3.0)}, 'must be below arena_max'),
])
def test_bad_limits_are_refused(changes, match):
    values = {'max_robots': 5, 'arena_min': (0.0, 0.0), 'arena_max': (3.0, 3.0),
              'position_margin_m': 1.0, 'max_speed_mps': 2.0, 'clock_tolerance_s': 0.5,
              **changes}
    with pytest.raises(SettingsError, match=match):
        Plausibility(**values)
