"""Command limits: turn rate from the previous command, speed, arena walls."""

import math

import numpy as np
import pytest
from swarm_control.errors import SettingsError
from swarm_control.limits import limit_commands, Limits, TurnLimiter
from swarm_msgs_py.angles import wrap_angle

LIMITS = Limits(max_speed_mps=0.3, max_turn_rate_rps=2.0, arena_min=(0.0, 0.0),
                arena_max=(3.0, 3.0), arena_margin_m=0.1)


def test_speed_is_clamped_keeping_the_direction():
    heading = math.atan2(0.8, 0.6)
    out = limit_commands(np.array([[1.5, 1.5]]), np.array([heading]),
                         np.array([[0.6, 0.8]]), LIMITS, 0.05)
    np.testing.assert_allclose(out, [[0.18, 0.24]])


def test_turn_rate_limits_the_heading_change_per_period():
    # Reference along +x, asked to go along +y: may turn 2 rad/s x 0.05 s = 0.1 rad.
    out = limit_commands(np.array([[1.5, 1.5]]), np.zeros(1),
                         np.array([[0.0, 0.2]]), LIMITS, 0.05)
    assert math.atan2(out[0, 1], out[0, 0]) == pytest.approx(0.1)
    assert np.hypot(*out[0]) == pytest.approx(0.2)
    out = limit_commands(np.array([[1.5, 1.5]]), np.array([math.pi]),
                         np.array([[0.1, 0.0]]), LIMITS, 0.05)
    assert abs(math.atan2(out[0, 1], out[0, 0])) == pytest.approx(math.pi - 0.1)


@pytest.mark.parametrize(('reference', 'desired'), [
    (0.0, [-0.2, 0.0]),        # wanted - reference = +pi exactly
    (math.pi, [0.2, 0.0]),     # wanted - reference = -pi exactly
])
def test_a_command_exactly_behind_turns_counter_clockwise_at_the_limit(reference, desired):
    # wrap_angle's (-pi, pi] keeps +pi and maps -pi to +pi: the turn is +0.1 rad either way
    # (with the old [-pi, pi) wrap it was -0.1 rad; only the side, never the size, differs).
    out = limit_commands(np.array([[1.5, 1.5]]), np.array([reference]), np.array([desired]),
                         LIMITS, 0.05)
    heading = math.atan2(out[0, 1], out[0, 0])
    assert wrap_angle(heading - reference) == pytest.approx(0.1)
    assert np.hypot(*out[0]) == pytest.approx(0.2)


def test_turn_limiter_counts_from_the_last_command_then_the_measured_heading():
    limiter = TurnLimiter(memory_s=1.0)
    ids = np.array([1, 2], dtype=np.int32)
    velocities = np.array([[0.2, 0.0], [0.0, 0.0]])
    theta = np.array([0.3, -1.0])
    # Nothing remembered: robot 1 moves (its velocity's direction), robot 2 is still (theta).
    np.testing.assert_allclose(limiter.references(ids, velocities, theta, 10.0), [0.0, -1.0])
    limiter.remember(ids, np.array([[0.0, 0.1], [0.0, 0.0]]), 10.0)
    # Robot 1's last command points along +y; robot 2's was a stop, which has no heading.
    np.testing.assert_allclose(limiter.references(ids, velocities, theta, 10.5),
                               [math.pi / 2, -1.0])
    np.testing.assert_allclose(limiter.references(ids, velocities, theta, 11.6), [0.0, -1.0])
    with pytest.raises(SettingsError, match='memory_s must be finite and > 0'):
        TurnLimiter(memory_s=0.0)


def test_commands_turn_at_the_limit_over_successive_periods():
    limiter = TurnLimiter()
    ids = np.array([4], dtype=np.int32)
    headings = []
    for k in range(5):
        reference = limiter.references(ids, np.array([[0.2, 0.0]]), np.zeros(1), k * 0.05)
        out = limit_commands(np.array([[1.5, 1.5]]), reference,
                             np.array([[-0.2, 0.0]]), LIMITS, 0.05)
        limiter.remember(ids, out, k * 0.05)
        headings.append(math.atan2(out[0, 1], out[0, 0]))
    np.testing.assert_allclose(np.abs(headings), 0.1 * np.arange(1, 6), atol=1e-12)


def test_arena_walls_remove_outward_velocity_and_send_escapees_back():
    positions = np.array([[0.05, 1.5], [2.95, 2.95], [-0.2, 1.5], [1.5, 3.3], [1.5, 1.5]])
    desired = np.array([[-0.1, 0.1], [0.1, 0.1], [-0.1, 0.0], [0.0, 0.2], [-0.1, 0.0]])
    references = np.arctan2(desired[:, 1], desired[:, 0])
    out = limit_commands(positions, references, desired, LIMITS, 0.05)
    np.testing.assert_allclose(out[0], [0.0, 0.1])
    np.testing.assert_allclose(out[1], [0.0, 0.0])
    assert out[2, 0] >= 0.25 * 0.3 - 1e-12
    assert out[3, 1] <= -0.25 * 0.3 + 1e-12
    np.testing.assert_allclose(out[4], [-0.1, 0.0], atol=1e-12)
    assert (np.hypot(*out.T) <= 0.3 + 1e-12).all()


@pytest.mark.parametrize(('changes', 'match'), [
    ({'max_speed_mps': 0.0}, 'max_speed_mps must be finite and > 0'),
    ({'arena_min': (3.0, 0.0)}, 'must be below arena_max'),
    ({'arena_margin_m': 2.0}, 'leaves no room'),
])
def test_bad_limits_are_rejected(changes, match):
    values = {'max_speed_mps': 0.3, 'max_turn_rate_rps': 1.0, 'arena_min': (0.0, 0.0),
              'arena_max': (3.0, 3.0), 'arena_margin_m': 0.1, **changes}
    with pytest.raises(SettingsError, match=match):
        Limits(**values)


def test_the_turn_limiter_never_stores_a_non_finite_heading():
    limiter = TurnLimiter()
    ids = np.array([1, 2, 3], dtype=np.int32)
    limiter.remember(ids, np.array([[0.0, 0.1], [math.nan, 0.1], [math.inf, 0.0]]), 1.0)
    assert limiter.headings() == {1: pytest.approx(math.pi / 2)}
    limiter.remember(ids, np.array([[0.1, 0.0]] * 3), math.nan)
    assert limiter.headings() == {1: pytest.approx(math.pi / 2)}
    references = limiter.references(ids, np.array([[0.1, 0.0]] * 3), np.zeros(3), 1.05)
    np.testing.assert_allclose(references, [math.pi / 2, 0.0, 0.0])


def test_the_velocities_a_filter_sent_replace_the_commands_but_not_the_headings():
    limiter = TurnLimiter(memory_s=1.0)
    ids = np.array([4, 5], dtype=np.int32)
    measured = np.array([[0.01, 0.0], [0.02, 0.0]])
    limiter.remember(ids, np.array([[0.2, 0.0], [0.0, 0.2]]), now_s=10.0)
    # The filter braked robot 4 and stopped robot 5: the points move at that.
    limiter.remember_sent(ids, np.array([[0.05, 0.0], [0.0, 0.0]]), now_s=10.02)
    assert limiter.commanded_velocities(ids, measured, now_s=10.05).tolist() == [
        [0.05, 0.0], [0.0, 0.0]]
    # The turn limit still counts from the controller's own headings.
    assert limiter.headings() == {4: 0.0, 5: pytest.approx(math.pi / 2)}
    limiter.remember_sent(ids, np.array([[math.nan, 0.0], [0.1, 0.0]]), now_s=10.1)
    assert limiter.commanded_velocities(ids, measured, now_s=10.1).tolist() == [
        [0.05, 0.0], [0.1, 0.0]]
    # Forgotten after memory_s, like the controller's own.
    assert limiter.commanded_velocities(ids, measured, now_s=12.0).tolist() == \
        measured.tolist()


def test_with_a_filter_the_controllers_own_commands_never_overwrite_its_echo():
    # The review's case: a step runs before the filter's echo of the previous step arrives.
    limiter = TurnLimiter(memory_s=1.0, sent_by_filter=True)
    ids = np.array([4], dtype=np.int32)
    measured = np.array([[0.01, 0.0]])
    limiter.remember(ids, np.array([[0.2, 0.0]]), now_s=10.0)
    # No echo yet: the measured velocity, not the controller's unfiltered wish.
    assert limiter.commanded_velocities(ids, measured, now_s=10.01).tolist() == [[0.01, 0.0]]
    limiter.remember_sent(ids, np.array([[0.05, 0.0]]), now_s=10.02)
    limiter.remember(ids, np.array([[0.0, 0.2]]), now_s=10.05)
    assert limiter.commanded_velocities(ids, measured, now_s=10.06).tolist() == [[0.05, 0.0]]
    # The turn limit counts from the controller's own last heading.
    assert limiter.headings() == {4: pytest.approx(math.pi / 2)}
