import math

import numpy as np
import pytest
from swarm_msgs_py.angles import wrap_angle


@pytest.mark.parametrize('angle, expected', [
    (0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
    (-3 * math.pi, math.pi), (math.pi + 0.25, -math.pi + 0.25), (-math.pi - 0.25, math.pi - 0.25),
    (7.0, 7.0 - 2 * math.pi), (-1e-17, -1e-17), (2 * math.pi, 0.0),
])
def test_wrap_angle_of_a_float_is_in_minus_pi_exclusive_to_pi(angle, expected):
    wrapped = wrap_angle(angle)
    assert isinstance(wrapped, float)
    assert wrapped == pytest.approx(expected, abs=1e-12)
    assert -math.pi < wrapped <= math.pi


def test_wrap_angle_of_an_array_matches_the_float_rule_element_by_element():
    angles = np.array([[0.0, math.pi, -math.pi], [9.5, -9.5, -1e-17]])
    wrapped = wrap_angle(angles)
    assert wrapped.shape == angles.shape
    expected = np.array([[wrap_angle(float(a)) for a in row] for row in angles])
    np.testing.assert_allclose(wrapped, expected, atol=1e-12)
    assert np.all((wrapped > -math.pi) & (wrapped <= math.pi))


def test_a_tiny_negative_rounding_to_two_pi_still_lands_inside_the_range():
    tiny = -np.nextafter(0.0, 1.0)
    assert -math.pi < wrap_angle(tiny) <= math.pi
    assert -math.pi < wrap_angle(np.array([tiny]))[0] <= math.pi
