import math

import numpy as np
import pytest
from swarm_msgs_py import FrameMap, FrameMapError, SwarmnetError
from swarm_msgs_py.frame_map import area_in_swarm, site_maps


def test_identity_leaves_everything_as_it_is():
    identity = FrameMap()
    points = np.array([[0.5, 1.5], [2.0, -1.0]])
    assert identity.is_identity
    np.testing.assert_array_equal(identity.positions(points), points)
    np.testing.assert_array_equal(identity.velocities(points), points)
    np.testing.assert_array_equal(identity.headings([0.3]), [0.3])


def test_positions_scale_rotate_then_offset_and_velocities_have_no_offset():
    frame_map = FrameMap(2.0, math.pi / 2, (1.0, -1.0))
    np.testing.assert_allclose(frame_map.positions([1.0, 0.0]), [1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(frame_map.positions([[0.0, 1.0]]), [[-1.0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(frame_map.velocities([0.1, 0.0]), [0.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(frame_map.headings([0.0, math.pi * 0.75]),
                               [math.pi / 2, -math.pi * 0.75])


def test_inverse_undoes_the_map():
    frame_map = FrameMap(0.75, 0.4, (0.3, 0.25))
    back = frame_map.inverse()
    rng = np.random.default_rng(3)
    points = rng.uniform(-2.0, 2.0, size=(20, 2))
    np.testing.assert_allclose(back.positions(frame_map.positions(points)), points, atol=1e-12)
    np.testing.assert_allclose(back.velocities(frame_map.velocities(points)), points,
                               atol=1e-12)
    np.testing.assert_allclose(back.headings(frame_map.headings([0.1, 3.0])), [0.1, 3.0],
                               atol=1e-12)
    np.testing.assert_allclose(back.inverse().as_list(), frame_map.as_list(), atol=1e-12)


def test_fit_plays_the_swarm_area_centred_on_the_arena():
    # UC's 2 x 2 m floor playing the 1.5 x 1.5 m square of UCLA's 1.5 x 2.0 m floor.
    frame_map = FrameMap.fit((0.0, 0.0), (2.0, 2.0), (0.0, 0.25), (1.5, 1.75))
    assert frame_map.scale == pytest.approx(0.75)
    assert frame_map.offset == pytest.approx((0.0, 0.25))
    corners = area_in_swarm(frame_map, (0.0, 0.0), (2.0, 2.0))
    np.testing.assert_allclose(corners, [[0.0, 0.25], [1.5, 0.25], [1.5, 1.75], [0.0, 1.75]])
    # An arena longer than the area along one axis: the other binds, centred.
    ucla = FrameMap.fit((0.0, 0.0), (1.5, 2.0), (0.0, 0.0), (3.0, 3.0))
    assert ucla.scale == pytest.approx(2.0)
    assert ucla.offset == pytest.approx((0.0, -0.5))
    same = FrameMap.fit((0.0, 0.0), (3.0, 3.0), (0.0, 0.0), (3.0, 3.0))
    assert same.is_identity


def test_text_round_trips_and_site_maps_read_entries():
    frame_map = FrameMap(0.75, 0.1, (0.0, 0.25))
    assert FrameMap.parse(frame_map.text()) == frame_map
    assert FrameMap.from_values(frame_map.as_list()) == frame_map
    maps = site_maps(['uc=0.75,0,0,0.25', ' ucla = 1,0,0,0'])
    assert maps == {'uc': FrameMap(0.75, 0.0, (0.0, 0.25)), 'ucla': FrameMap()}
    assert site_maps([]) == {}


@pytest.mark.parametrize('scale', [0.0, -1.0, math.nan, math.inf])
def test_a_scale_that_is_not_positive_and_finite_is_refused(scale):
    with pytest.raises(FrameMapError, match='scale must be finite and > 0'):
        FrameMap(scale)


@pytest.mark.parametrize('kwargs, problem', [
    ({'rotation_rad': math.nan}, 'rotation_rad must be finite'),
    ({'offset': (0.0, math.inf)}, 'offset must be two finite numbers'),
    ({'offset': (0.0,)}, 'offset must be two finite numbers'),
])
def test_bad_rotation_or_offset_is_refused(kwargs, problem):
    with pytest.raises(FrameMapError, match=problem):
        FrameMap(**kwargs)


@pytest.mark.parametrize('text', ['1,0,0', '1,0,0,0,0', 'a,0,0,0', ''])
def test_bad_text_is_refused(text):
    with pytest.raises(FrameMapError):
        FrameMap.parse(text)


@pytest.mark.parametrize('entries, problem', [
    (['uc'], 'must be site='),
    (['=1,0,0,0'], 'must be site='),
    (['uc=1,0,0,0', 'uc=2,0,0,0'], 'each site once'),
    (['uc=0,0,0,0'], "entry 'uc=0,0,0,0': frame map scale"),
])
def test_bad_site_entries_are_refused(entries, problem):
    with pytest.raises(FrameMapError, match=problem):
        site_maps(entries)


def test_bad_boxes_and_shapes_are_refused():
    with pytest.raises(FrameMapError, match='arena must be'):
        FrameMap.fit((0.0, 0.0), (0.0, 1.0), (0.0, 0.0), (1.0, 1.0))
    with pytest.raises(FrameMapError, match='swarm area must be'):
        FrameMap.fit((0.0, 0.0), (1.0, 1.0), (0.0, math.nan), (1.0, 1.0))
    with pytest.raises(FrameMapError, match=r'shape \(\.\.\., 2\)'):
        FrameMap().positions([1.0, 2.0, 3.0])


def test_the_error_is_a_swarmnet_error():
    assert issubclass(FrameMapError, SwarmnetError)
    assert issubclass(FrameMapError, ValueError)
