"""The safety filter's solver at its speed limit: tangent cuts, the 16-gon, what it reports.

The cases mutation testing showed no test reached (bench/bench_mutation.py, target safety):
a constraint that pushes a fast robot sideways leaves it over the speed limit, so the
solver cuts the speed disc at the robot's direction until it holds, and after
``_CUT_ROUNDS`` falls back on the inscribed 16-gon. Expected values are worked by hand.
"""

import math

import numpy as np
from swarm_control import safety

V_MAX = 0.3


def _one_robot_pushed_sideways(least_y):
    """Robot 0 asked for (0.3, 0) m/s, one row holding its y velocity at least ``least_y``."""
    return (np.array([[0.0, -1.0]]), np.array([-least_y]), [('wall', 0, -1)],
            np.array([[V_MAX, 0.0]]), np.array([True]))


def test_a_robot_pushed_over_the_limit_is_cut_back_onto_the_speed_circle():
    result = safety._solve(*_one_robot_pushed_sideways(0.2), V_MAX)
    assert result is not None
    velocities, active, capped = result
    # The nearest point to (0.3, 0) with y >= 0.2 and speed <= 0.3: (sqrt(0.05), 0.2).
    np.testing.assert_allclose(velocities, [[math.sqrt(0.05), 0.2]], atol=1e-7)
    assert active == [('wall', 0, -1)]
    assert capped == {0}


def test_two_robots_each_cut_back_and_both_reported_capped():
    rows = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    bounds = np.array([-0.25, -0.25])
    labels = [('wall', 0, -1), ('wall', 1, -1)]
    start = np.array([[V_MAX, 0.0], [-V_MAX, 0.0]])
    velocities, active, capped = safety._solve(rows, bounds, labels, start,
                                               np.array([True, True]), V_MAX)
    x = math.sqrt(V_MAX ** 2 - 0.25 ** 2)
    np.testing.assert_allclose(velocities, [[x, 0.25], [-x, -0.25]], atol=1e-7)
    assert active == labels and capped == {0, 1}


def test_a_robot_whose_row_is_slack_is_neither_moved_nor_capped_nor_active():
    # Robot 1's only row (vy <= 1 m/s) holds already: it keeps its command, and neither its
    # row nor its speed is reported.
    rows = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    start = np.array([[V_MAX, 0.0], [0.1, 0.0]])
    velocities, active, capped = safety._solve(
        rows, np.array([-0.2, 1.0]), [('wall', 0, -1), ('wall', 1, -1)], start,
        np.array([True, True]), V_MAX)
    np.testing.assert_allclose(velocities[1], [0.1, 0.0], atol=1e-12)
    assert active == [('wall', 0, -1)]
    assert capped == {0}


def test_without_cut_rounds_the_inscribed_16_gon_bounds_the_speed(monkeypatch):
    monkeypatch.setattr(safety, '_CUT_ROUNDS', 0)
    velocities, _, capped = safety._solve(*_one_robot_pushed_sideways(0.2), V_MAX)
    # Its edges lie cos(pi/16) v_max from the centre, at 22.5 degree steps; with y = 0.2
    # the 45 degree edge binds first: cos(45) x + sin(45) 0.2 = cos(pi/16) v_max.
    edge = V_MAX * math.cos(math.pi / 16)
    expected_x = (edge - math.sin(math.pi / 4) * 0.2) / math.cos(math.pi / 4)
    np.testing.assert_allclose(velocities, [[expected_x, 0.2]], atol=1e-7)
    assert float(np.hypot(*velocities[0])) <= V_MAX
    assert capped == {0}


def test_a_push_beyond_the_speed_limit_is_infeasible():
    assert safety._solve(*_one_robot_pushed_sideways(0.31), V_MAX) is None
