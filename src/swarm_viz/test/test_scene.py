"""Scene entities from arrays: bodies, headings, colours, leader, path, arena, deletions."""

from __future__ import annotations

import math

import pytest
from states_data import site_states
from swarm_viz.errors import VizError
from swarm_viz.scene import (Arena, arena_entity, Body, deletions, EXTRA_RGB, leader_entity,
                             LEADER_RGB, LINE_LOOP, LINE_STRIP, MATCHING_ID, Palette,
                             path_entity, REMOTE_ALPHA, robot_entities, SITE_RGB)

STAMP = 1_700_000_000_250_000_000


def heading_of(orientation):
    assert (orientation['x'], orientation['y']) == (0.0, 0.0)
    assert math.hypot(orientation['z'], orientation['w']) == pytest.approx(1.0)
    return 2 * math.atan2(orientation['z'], orientation['w'])


def test_every_robot_is_a_box_at_its_position_turned_to_its_heading_with_an_arrow():
    states = site_states('ucla', [4, 7], [(1.0, 2.0), (0.5, -0.25)], [0.3, -2.5], STAMP)
    body = Body('box', 0.1, 0.05, 0.04)
    entities = robot_entities(states, SITE_RGB['ucla'], body)
    assert [e['id'] for e in entities] == ['robot/ucla/4', 'robot/ucla/7']
    for entity, (x, y), theta in zip(entities, [(1.0, 2.0), (0.5, -0.25)], [0.3, -2.5]):
        assert entity['frame_id'] == 'arena'
        assert entity['timestamp'] == {'sec': 1_700_000_000, 'nsec': 250_000_000}
        [cube] = entity['cubes']
        assert 'cylinders' not in entity
        assert cube['pose']['position'] == {'x': x, 'y': y, 'z': pytest.approx(0.02)}
        assert heading_of(cube['pose']['orientation']) == pytest.approx(theta)
        assert cube['size'] == {'x': 0.1, 'y': 0.05, 'z': 0.04}
        assert cube['color'] == {'r': 0.1, 'g': 0.3, 'b': 1.0, 'a': 1.0}
        [arrow] = entity['arrows']
        assert heading_of(arrow['pose']['orientation']) == pytest.approx(theta)
        assert arrow['pose']['position']['z'] > body.height
        assert arrow['shaft_length'] + arrow['head_length'] == pytest.approx(body.length)


def test_a_remote_matrix_is_drawn_see_through_under_its_own_ids():
    states = site_states('uc', [101], [(1.0, 1.0)], [0.0], STAMP)
    [entity] = robot_entities(states, SITE_RGB['uc'], Body('cylinder'), remote=True)
    assert entity['id'] == 'remote/uc/101'
    [cylinder] = entity['cylinders']
    assert cylinder['color'] == {'r': 1.0, 'g': 0.15, 'b': 0.1, 'a': REMOTE_ALPHA}
    assert (cylinder['bottom_scale'], cylinder['top_scale']) == (1.0, 1.0)
    assert {'key': 'topic', 'value': 'remote/states'} in entity['metadata']


def test_the_leader_gets_a_marker_above_it_and_a_site_without_one_none():
    states = site_states('ucla', [0, 1], [(1.0, 2.0), (3.0, 1.0)], [0.0, 0.0], STAMP,
                         leader_id=1)
    marker = leader_entity(states, Body())
    assert marker['id'] == 'leader/ucla'
    [sphere] = marker['spheres']
    assert (sphere['pose']['position']['x'], sphere['pose']['position']['y']) == (3.0, 1.0)
    assert sphere['pose']['position']['z'] > Body().height
    assert sphere['color'] == {'r': LEADER_RGB[0], 'g': LEADER_RGB[1], 'b': LEADER_RGB[2],
                               'a': 1.0}
    assert marker['texts'][0]['text'] == 'leader ucla/1'
    remote = leader_entity(states, Body(), remote=True)
    assert remote['id'] == 'remote/ucla/leader'
    assert remote['spheres'][0]['color']['a'] == REMOTE_ALPHA
    assert leader_entity(site_states('uc', [5], [(0, 0)], [0], STAMP), Body()) is None


def test_path_and_arena_are_lines_on_the_floor():
    path = path_entity([(0.0, 0.0), (1.0, 0.5), (2.0, 0.0)], 'arena', SITE_RGB['ucla'], STAMP)
    [strip] = path['lines']
    assert (path['id'], strip['type']) == ('path', LINE_STRIP)
    assert strip['points'] == [{'x': 0.0, 'y': 0.0, 'z': 0.0}, {'x': 1.0, 'y': 0.5, 'z': 0.0},
                               {'x': 2.0, 'y': 0.0, 'z': 0.0}]
    arena = arena_entity(Arena((-1.0, 0.0), (2.0, 3.0)), 'arena', SITE_RGB['uc'], STAMP)
    [loop] = arena['lines']
    assert (arena['id'], loop['type']) == ('arena', LINE_LOOP)
    assert [(p['x'], p['y']) for p in loop['points']] == \
        [(-1.0, 0.0), (2.0, 0.0), (2.0, 3.0), (-1.0, 3.0)]


def test_deletions_name_each_entity_once_in_order():
    assert deletions({'robot/uc/2', 'arena'}, STAMP) == [
        {'timestamp': {'sec': 1_700_000_000, 'nsec': 250_000_000}, 'type': MATCHING_ID,
         'id': 'arena'},
        {'timestamp': {'sec': 1_700_000_000, 'nsec': 250_000_000}, 'type': MATCHING_ID,
         'id': 'robot/uc/2'}]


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
