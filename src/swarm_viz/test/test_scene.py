"""Scene entities from arrays: bodies, headings, colours, leader, path, arena, deletions."""

from __future__ import annotations

import math

from foxglove_client import decoded
import pytest
from states_data import swarm
from swarm_viz.errors import VizError
from swarm_viz.scene import (Arena, arena_entity, Body, deletions, EXTRA_RGB, leader_entity,
                             LEADER_RGB, Palette, path_entity, REMOTE_ALPHA, robot_entities,
                             SITE_RGB)

LINE_STRIP, LINE_LOOP = 0, 1  # foxglove.LinePrimitive.Type
MATCHING_ID = 0  # foxglove.SceneEntityDeletion.Type

STAMP = 1_700_000_000_250_000_000


def entities_of(built):
    """Decode the entities a builder returned; check each is filed under its own id."""
    out = {entity_id: decoded(entity) for entity_id, entity in built.items()}
    assert all(entity['id'] == entity_id for entity_id, entity in out.items())
    return out


def rgba(c):
    return (c['r'], c['g'], c['b'], c['a'])


def heading_of(orientation):
    assert (orientation['x'], orientation['y']) == (0.0, 0.0)
    assert math.hypot(orientation['z'], orientation['w']) == pytest.approx(1.0)
    return 2 * math.atan2(orientation['z'], orientation['w'])


def test_every_robot_is_a_box_at_its_position_turned_to_its_heading_with_an_arrow():
    states = swarm('ucla', [4, 7], [(1.0, 2.0), (0.5, -0.25)], [0.3, -2.5], STAMP)
    body = Body('box', 0.1, 0.05, 0.04)
    entities = entities_of(robot_entities(states, SITE_RGB['ucla'], body))
    assert list(entities) == ['robot/ucla/4', 'robot/ucla/7']
    for entity, (x, y), theta in zip(entities.values(), [(1.0, 2.0), (0.5, -0.25)],
                                     [0.3, -2.5]):
        assert entity['frame_id'] == 'arena'
        assert entity['timestamp'] == {'seconds': 1_700_000_000, 'nanos': 250_000_000}
        [cube] = entity['cubes']
        assert entity['cylinders'] == []
        assert cube['pose']['position'] == {'x': x, 'y': y, 'z': pytest.approx(0.02)}
        assert heading_of(cube['pose']['orientation']) == pytest.approx(theta)
        assert cube['size'] == {'x': 0.1, 'y': 0.05, 'z': 0.04}
        assert rgba(cube['color']) == pytest.approx((0.1, 0.3, 1.0, 1.0))
        [arrow] = entity['arrows']
        assert arrow['pose'] == cube['pose']  # from the centre along the heading
        assert arrow['shaft_length'] + arrow['head_length'] == pytest.approx(body.length)
        assert arrow['shaft_length'] > body.length / 2  # its head is outside the body
        assert entity['metadata'] == []  # the id says the site and the robot


def test_a_remote_matrix_is_drawn_see_through_under_its_own_ids():
    states = swarm('uc', [101], [(1.0, 1.0)], [0.0], STAMP)
    entities = entities_of(robot_entities(states, SITE_RGB['uc'], Body('cylinder'),
                                          remote=True))
    entity = entities['remote/uc/101']
    assert entity['cubes'] == []
    [cylinder] = entity['cylinders']
    assert rgba(cylinder['color']) == pytest.approx((1.0, 0.15, 0.1, REMOTE_ALPHA))
    assert (cylinder['bottom_scale'], cylinder['top_scale']) == (1.0, 1.0)
    assert entity['arrows'][0]['color']['a'] == pytest.approx(REMOTE_ALPHA)


def test_the_leader_gets_a_marker_above_it_and_a_site_without_one_none():
    states = swarm('ucla', [0, 1], [(1.0, 2.0), (3.0, 1.0)], [0.0, 0.0], STAMP, leader_id=1)
    marker = entities_of(leader_entity(states, Body()))['leader/ucla']
    [sphere] = marker['spheres']
    assert (sphere['pose']['position']['x'], sphere['pose']['position']['y']) == (3.0, 1.0)
    assert sphere['pose']['position']['z'] > Body().height
    assert rgba(sphere['color']) == pytest.approx((*LEADER_RGB, 1.0))
    assert marker['texts'][0]['text'] == 'leader ucla/1'
    assert {kv['key']: kv['value'] for kv in marker['metadata']} == {'site': 'ucla', 'id': '1'}
    remote = entities_of(leader_entity(states, Body(), remote=True))['remote/ucla/leader']
    assert remote['spheres'][0]['color']['a'] == pytest.approx(REMOTE_ALPHA)
    assert leader_entity(swarm('uc', [5], [(0, 0)], [0], STAMP), Body()) == {}


def test_path_and_arena_are_lines_on_the_floor():
    path = entities_of(path_entity([(0.0, 0.0), (1.0, 0.5), (2.0, 0.0)], 'arena',
                                   SITE_RGB['ucla'], STAMP))['path']
    [strip] = path['lines']
    assert strip['type'] == LINE_STRIP
    assert strip['points'] == [{'x': 0.0, 'y': 0.0, 'z': 0.0}, {'x': 1.0, 'y': 0.5, 'z': 0.0},
                               {'x': 2.0, 'y': 0.0, 'z': 0.0}]
    assert strip['thickness'] > 0 and rgba(strip['color'])[:3] == pytest.approx(SITE_RGB['ucla'])
    arena = entities_of(arena_entity(Arena((-1.0, 0.0), (2.0, 3.0)), 'arena', SITE_RGB['uc'],
                                     STAMP))['arena']
    [loop] = arena['lines']
    assert loop['type'] == LINE_LOOP
    assert [(p['x'], p['y']) for p in loop['points']] == \
        [(-1.0, 0.0), (2.0, 0.0), (2.0, 3.0), (-1.0, 3.0)]


def test_deletions_name_each_entity_once_in_order():
    stamp = {'seconds': 1_700_000_000, 'nanos': 250_000_000}
    assert [decoded(d) for d in deletions({'robot/uc/2', 'arena'}, STAMP)] == [
        {'timestamp': stamp, 'type': MATCHING_ID, 'id': 'arena'},
        {'timestamp': stamp, 'type': MATCHING_ID, 'id': 'robot/uc/2'}]


def test_the_palette_keeps_the_papers_colours_and_gives_new_sites_the_next_ones():
    palette = Palette(['eth', 'ucla', 'mit'])
    assert palette.rgb('ucla') == SITE_RGB['ucla']
    assert palette.rgb('uc') == SITE_RGB['uc']
    assert (palette.rgb('eth'), palette.rgb('mit')) == EXTRA_RGB[:2]
    assert palette.rgb('kth') == EXTRA_RGB[2]
    assert palette.rgb('eth') == EXTRA_RGB[0]


@pytest.mark.parametrize('kwargs, message', [
    ({'shape': 'sphere'}, "body shape 'sphere' is not one of box, cylinder"),
    ({'length': 0.0}, 'body length must be a positive length'),
    ({'height': float('nan')}, 'body height must be a positive length'),
])
def test_a_body_that_cannot_be_drawn_is_refused(kwargs, message):
    with pytest.raises(VizError, match=message):
        Body(**kwargs)


@pytest.mark.parametrize('low, high, message', [
    ((0.0, 0.0), (0.0, 1.0), 'must be below arena max'),
    ((0.0, 2.0), (1.0, 1.0), 'must be below arena max'),
    ((0.0, float('inf')), (1.0, 1.0), 'must be finite'),
])
def test_an_arena_that_is_not_a_rectangle_is_refused(low, high, message):
    with pytest.raises(VizError, match=message):
        Arena(low, high)
