"""The live view's core: receiving matrices, scene updates, staleness, settings."""

from __future__ import annotations

import threading

from foxglove_client import decoded
import pytest
from states_data import matrix_bytes
from swarm_msgs_py.errors import MalformedStateMatrix
from swarm_viz.errors import VizError
from swarm_viz.scene import Arena
from swarm_viz.view import (arenas_for, check_sites, config_from_parameters, LiveView,
                            REMOTE_STATES, site_domains, STATES, STATIC_REFRESH_S, ViewConfig)

NOW = 1_800_000_000_000_000_000
MS = 1_000_000
PARAMETERS = {'sites': ['ucla', 'uc'], 'body_shape': 'box', 'body_size': [0.06, 0.05, 0.03],
              'arena_min': [0.0, 0.0], 'arena_max': [3.0, 3.0], 'frame_id': 'arena',
              'stale_timeout_s': 1.0, 'show_remote': True}


def ucla(stamp_ns=NOW, ids=(0, 1), leader_id=0, site='ucla', frame_id='arena'):
    return matrix_bytes(site, list(ids), [(0.5 * i, 1.0) for i in range(len(ids))],
                        [0.0] * len(ids), stamp_ns, leader_id=leader_id, frame_id=frame_id)


def uc(stamp_ns=NOW, ids=(101, 102)):
    return matrix_bytes('uc', list(ids), [(2.0, 0.1 * i) for i in range(len(ids))],
                        [1.0] * len(ids), stamp_ns, seq=5)


def ids_of(frame):
    return sorted(frame.entities)


def test_receiving_returns_the_matrix_delay_and_the_first_scene_has_everything():
    view = LiveView(ViewConfig(sites=('ucla',), arenas={'ucla': Arena((0, 0), (3, 3))}))
    delay = view.receive_states('ucla', REMOTE_STATES, uc(NOW - 40 * MS), NOW)
    assert (delay['topic'], delay['site'], delay['seq']) == ('remote/states', 'uc', 5)
    assert delay['delay_s'] == pytest.approx(0.040)
    view.receive_states('ucla', STATES, ucla(), NOW)
    update = view.scene('ucla', NOW)
    assert ids_of(update) == ['arena', 'leader/ucla', 'remote/uc/101', 'remote/uc/102',
                              'robot/ucla/0', 'robot/ucla/1']
    assert update.deleted == ()
    message = decoded(update.message())
    assert sorted(e['id'] for e in message['entities']) == ids_of(update)
    assert message['deletions'] == []


def test_no_update_when_nothing_changed_and_only_new_matrices_without_the_static_part():
    view = LiveView(ViewConfig(sites=('ucla',), arenas={'ucla': Arena((0, 0), (3, 3))}))
    view.receive_states('ucla', STATES, ucla(), NOW)
    assert view.scene('ucla', NOW) is not None
    assert view.scene('ucla', NOW + 50 * MS) is None
    view.receive_states('ucla', STATES, ucla(NOW + 60 * MS), NOW + 60 * MS)
    assert ids_of(view.scene('ucla', NOW + 100 * MS)) == ['leader/ucla', 'robot/ucla/0',
                                                          'robot/ucla/1']


def test_the_static_part_comes_again_on_a_new_subscriber_a_new_path_and_a_refresh():
    view = LiveView(ViewConfig(sites=('ucla',), arenas={'ucla': Arena((0, 0), (3, 3))}))
    assert ids_of(view.scene('ucla', NOW)) == ['arena']
    assert view.scene('ucla', NOW + 1) is None
    view.resend_static('ucla')
    assert ids_of(view.scene('ucla', NOW + 2)) == ['arena']
    view.receive_path('ucla', '', [(0.0, 0.0), (1.0, 1.0)], 0)
    update = view.scene('ucla', NOW + 3)
    assert ids_of(update) == ['arena', 'path']
    path = decoded(update.entities['path'])
    assert path['frame_id'] == 'arena'  # the path named no frame
    assert [(p['x'], p['y']) for p in path['lines'][0]['points']] == [(0, 0), (1, 1)]
    assert view.scene('ucla', NOW + 4) is None
    refresh = NOW + 3 + int(STATIC_REFRESH_S * 1e9)
    assert ids_of(view.scene('ucla', refresh)) == ['arena', 'path']


def test_robots_of_a_silent_source_and_robots_gone_from_a_matrix_are_deleted():
    view = LiveView(ViewConfig(sites=('ucla',), stale_timeout_s=0.5))
    view.receive_states('ucla', STATES, ucla(ids=(0, 1, 2)), NOW)
    view.receive_states('ucla', REMOTE_STATES, uc(), NOW)
    view.scene('ucla', NOW)
    view.receive_states('ucla', STATES, ucla(ids=(0, 2)), NOW + 400 * MS)
    update = view.scene('ucla', NOW + 600 * MS)  # uc's matrix is 0.6 s old
    assert ids_of(update) == ['leader/ucla', 'robot/ucla/0', 'robot/ucla/2']
    assert update.deleted == ('remote/uc/101', 'remote/uc/102', 'robot/ucla/1')
    assert [d['id'] for d in decoded(update.message())['deletions']] == list(update.deleted)
    update = view.scene('ucla', NOW + 1000 * MS)
    assert update.entities == {}
    assert update.deleted == ('leader/ucla', 'robot/ucla/0', 'robot/ucla/2')
    assert view.scene('ucla', NOW + 1100 * MS) is None


def test_remote_robots_can_be_left_out_but_their_delay_is_still_measured():
    view = LiveView(ViewConfig(sites=('ucla',), show_remote=False))
    assert view.receive_states('ucla', REMOTE_STATES, uc(NOW), NOW + 10 * MS)['delay_s'] == \
        pytest.approx(0.010)
    update = view.scene('ucla', NOW + 10 * MS)
    assert (update.entities, update.deleted) == ({}, ())


def test_a_matrix_without_a_frame_is_drawn_in_the_configured_frame():
    view = LiveView(ViewConfig(sites=('ucla',), frame_id='floor'))
    view.receive_states('ucla', STATES, ucla(frame_id=''), NOW)
    assert {decoded(e)['frame_id'] for e in view.scene('ucla', NOW).entities.values()} == \
        {'floor'}


def test_malformed_matrices_and_another_sites_states_are_refused_and_not_drawn():
    view = LiveView(ViewConfig(sites=('ucla',)))
    with pytest.raises(MalformedStateMatrix, match='too short'):
        view.receive_states('ucla', STATES, ucla()[:10], NOW)
    with pytest.raises(MalformedStateMatrix, match="site: is 'uc', expected 'ucla'"):
        view.receive_states('ucla', STATES, uc(), NOW)
    with pytest.raises(MalformedStateMatrix, match='leader_id'):
        view.receive_states('ucla', STATES, ucla(leader_id=9), NOW)
    update = view.scene('ucla', NOW)
    assert (update.entities, update.deleted) == ({}, ())


def test_callbacks_on_other_threads_while_scenes_are_drawn():
    view = LiveView(ViewConfig(sites=('ucla', 'uc')))
    data, stop, errors = uc(), threading.Event(), []

    def feed():
        try:
            while not stop.is_set():
                view.receive_states('ucla', REMOTE_STATES, data, NOW)
                view.receive_states('uc', STATES, data, NOW)
        except Exception as error:  # handed to the test below
            errors.append(error)

    feeders = [threading.Thread(target=feed) for _ in range(2)]
    for feeder in feeders:
        feeder.start()
    try:
        for step in range(200):
            for site in ('ucla', 'uc'):
                update = view.scene(site, NOW + step)
                assert update is None or len(update.entities) in (0, 2)
    finally:
        stop.set()
        for feeder in feeders:
            feeder.join()
    assert errors == []
    view.resend_static('uc')
    assert ids_of(view.scene('uc', NOW + 1000)) == ['robot/uc/101', 'robot/uc/102']


def test_parameters_become_a_config_and_bad_ones_name_the_parameter():
    config = config_from_parameters(PARAMETERS)
    assert config.sites == ('ucla', 'uc')
    assert (config.body.length, config.body.width, config.body.height) == (0.06, 0.05, 0.03)
    assert config.arenas['uc'] == Arena((0.0, 0.0), (3.0, 3.0))
    for change, message in [
            ({'sites': []}, 'parameter sites is empty'),
            ({'sites': ['ucla', 'ucla']}, 'sites names ucla more than once'),
            ({'sites': ['ucla', 'u-c']}, "'u-c' is not a site name"),
            ({'body_size': [0.1, 0.1]}, 'parameter body_size has 2 values'),
            ({'body_size': [0.1, -0.1, 0.1]}, 'parameter body_size: body width'),
            ({'arena_min': [0.0, 0.0, 1.0]}, 'parameter arena_min has 3 values'),
            ({'arena_max': [3.0, 3.0, 0.0, 3.0]}, 'site uc: arena min'),
            ({'frame_id': ''}, 'frame_id is empty')]:
        with pytest.raises(VizError, match=message):
            config_from_parameters({**PARAMETERS, **change})


def test_arenas_one_pair_for_all_one_per_site_or_none():
    assert arenas_for(['a', 'b'], [], []) == {}
    per_site = arenas_for(['a', 'b'], [0, 0, -1, -1], [1, 1, 2, 3])
    assert per_site == {'a': Arena((0, 0), (1, 1)), 'b': Arena((-1, -1), (2, 3))}


def test_sites_are_grouped_by_domain_with_the_nodes_own_first():
    assert site_domains(['ucla', 'uc'], [], 7) == {7: ('ucla', 'uc')}
    assert site_domains(['a', 'b', 'c'], [52, 51, 52], 51) == {51: ('b',), 52: ('a', 'c')}
    assert list(site_domains(['a', 'b'], [9, 3], 0)) == [3, 9]
    with pytest.raises(VizError, match='domains has 1 ids for 2 sites'):
        site_domains(['a', 'b'], [1], 0)
    with pytest.raises(VizError, match='233 is not a ROS domain id'):
        site_domains(['a'], [233], 0)
    assert check_sites(['x_1']) == ('x_1',)
