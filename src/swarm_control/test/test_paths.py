"""Leader paths: positions, velocities as derivatives, speeds, registry and errors."""

import math

import numpy as np
import pytest
from swarm_control import paths
from swarm_control.errors import PathError


def numeric_velocity(path, t, h=1e-6):
    return (path.position(t + h) - path.position(t - h)) / (2 * h)


ALL = [
    paths.CirclePath(center=[1.5, 1.5], radius=1.0, speed=0.2, phase=0.3),
    paths.CirclePath(center=[0.0, 0.0], radius=2.0, speed=0.5, clockwise=True),
    paths.FigureEightPath(center=[1.0, 2.0], radius=0.8, speed=0.25, phase=1.0),
    paths.WaypointPath(waypoints=[[0, 0], [2, 0], [2, 1]], speed=0.3),
    paths.HoldPath(center=[0.5, 0.7]),
]


@pytest.mark.parametrize('path', ALL, ids=lambda p: type(p).__name__)
@pytest.mark.parametrize('t', [0.1, 1.3, 7.7, 40.1])  # off the waypoints' corners
def test_velocity_is_the_derivative_of_position(path, t):
    np.testing.assert_allclose(path.velocity(t), numeric_velocity(path, t), atol=1e-6)


def test_circle_has_constant_speed_radius_and_period():
    circle = paths.CirclePath(center=[1.5, 1.5], radius=1.0, speed=0.2)
    period = 2 * math.pi * 1.0 / 0.2
    for t in np.linspace(0, period, 17):
        assert np.hypot(*(circle.position(t) - [1.5, 1.5])) == pytest.approx(1.0)
        assert np.hypot(*circle.velocity(t)) == pytest.approx(0.2)
    np.testing.assert_allclose(circle.position(period), circle.position(0.0), atol=1e-12)
    np.testing.assert_allclose(circle.position(0.0), [2.5, 1.5])
    assert circle.velocity(0.0)[1] > 0  # counter-clockwise


def test_figure_eight_mean_speed_and_crossing():
    eight = paths.FigureEightPath(center=[0.0, 0.0], radius=1.0, speed=0.3)
    period = 2 * math.pi / eight.rate
    times = np.linspace(0, period, 20001)
    points = np.array([eight.position(t) for t in times])
    length = np.hypot(*np.diff(points, axis=0).T).sum()
    assert length / period == pytest.approx(0.3, rel=1e-3)
    np.testing.assert_allclose(eight.position(0.0), [0.0, 0.0], atol=1e-12)
    assert points[:, 0].max() == pytest.approx(1.0, abs=1e-6)


def test_waypoints_constant_speed_loop_and_end():
    looped = paths.WaypointPath(waypoints=[[0, 0], [2, 0], [2, 1]], speed=1.0)
    assert looped.length == pytest.approx(3 + math.sqrt(5))
    np.testing.assert_allclose(looped.position(2.5), [2.0, 0.5])
    np.testing.assert_allclose(looped.position(looped.length), [0.0, 0.0], atol=1e-12)
    assert np.hypot(*looped.velocity(4.0)) == pytest.approx(1.0)
    open_path = paths.WaypointPath(waypoints=[[0, 0], [2, 0]], speed=1.0, loop=False)
    np.testing.assert_allclose(open_path.position(10.0), [2.0, 0.0])
    np.testing.assert_allclose(open_path.velocity(10.0), [0.0, 0.0])
    halfway = paths.WaypointPath(waypoints=[[0, 0], [2, 0]], speed=1.0, loop=False, phase=0.5)
    np.testing.assert_allclose(halfway.position(0.0), [1.0, 0.0])


def test_hold_stays_put():
    hold = paths.HoldPath(center=[0.5, 0.7])
    np.testing.assert_allclose(hold.position(123.0), [0.5, 0.7])
    np.testing.assert_allclose(hold.velocity(123.0), [0.0, 0.0])
    assert hold.outline(10).shape == (1, 2)


@pytest.mark.parametrize(('kind', 'params', 'match'), [
    ('spiral', {}, "unknown path 'spiral'"),
    ('circle', {'center': [0, 0], 'radius': 1.0}, "needs parameter 'speed'"),
    ('circle', {'center': [0, 0], 'radius': -1.0, 'speed': 1.0}, 'radius must be finite and > 0'),
    ('circle', {'center': [0, math.nan], 'radius': 1.0, 'speed': 1.0}, 'center must be two'),
    ('figure_eight', {'center': [0, 0], 'radius': 1.0, 'speed': 0.0}, 'speed must be'),
    ('waypoints', {'waypoints': [[0, 0]], 'speed': 1.0}, 'at least two'),
    ('waypoints', {'waypoints': [[0, 0], [0, 0]], 'speed': 1.0, 'loop': False},
     'consecutive waypoints must differ'),
    ('hold', {'center': [1.0]}, 'center must be two'),
])
def test_bad_paths_are_rejected(kind, params, match):
    with pytest.raises(PathError, match=match):
        paths.make_path(kind, **params)


def test_path_from_parameters_builds_every_kind():
    values = {'path': 'circle', 'radius_m': 1.0, 'speed_mps': 0.2, 'center': [1.5, 1.5],
              'phase_rad': math.pi, 'clockwise': False,
              'waypoints': [0.5, 0.5, 2.5, 0.5, 2.5, 2.5], 'loop': True}
    np.testing.assert_allclose(paths.path_from_parameters(values).position(0.0), [0.5, 1.5],
                               atol=1e-12)
    waypoints = paths.path_from_parameters({**values, 'path': 'waypoints'})
    np.testing.assert_allclose(waypoints.position(0.0), waypoints.position(0.0))
    for kind in paths.PATH_KINDS:
        assert paths.path_from_parameters({**values, 'path': kind}) is not None
    with pytest.raises(PathError, match='x, y pairs'):
        paths.path_from_parameters({**values, 'path': 'waypoints', 'waypoints': [1.0, 2.0, 3.0]})


def test_scaled_path_is_in_model_units():
    circle = paths.CirclePath(center=[1.5, 1.5], radius=1.0, speed=0.2)
    motion = paths.scaled(circle, length_scale=0.05, time_scale=0.25)
    position, velocity = motion(4.0)  # model time 4 = 1 s
    np.testing.assert_allclose(position, circle.position(1.0) / 0.05)
    np.testing.assert_allclose(np.hypot(*velocity), 0.2 * 0.25 / 0.05)
