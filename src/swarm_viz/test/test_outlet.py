"""The WebSocket server as a client sees it: channels, scenes and plots decoded, no ROS graph."""

from __future__ import annotations

import math
import socket
import time

from foxglove_client import FoxgloveClient, scene_of, SUBPROTOCOL
import pytest
from states_data import matrix_bytes
from swarm_testing.waiting import wait_for
from swarm_viz import plots
from swarm_viz.errors import VizError
from swarm_viz.outlet import Outlet, PLOT_CHANNELS, plot_topic, scene_topic, SERVER_NAME
from swarm_viz.scene import Arena, Body, REMOTE_ALPHA, SITE_RGB
from swarm_viz.view import LiveView, REMOTE_STATES, STATES, ViewConfig

NOW = 1_800_000_000_000_000_000
UCLA_XY = [(0.5, 0.5), (1.0, 1.5), (2.0, 0.25)]
UCLA_THETA = [0.0, math.pi / 2, -2.0]
UC_XY = [(1.2, 1.1), (2.2, 2.5)]


@pytest.fixture
def served():
    subscribed = []
    outlet = Outlet(['ucla', 'uc'], '127.0.0.1', 0, subscribed.append)
    client = FoxgloveClient(f'ws://127.0.0.1:{outlet.port}')
    try:
        yield outlet, client, subscribed
    finally:
        client.close()
        outlet.close()


def test_the_server_advertises_every_channel_of_every_site(served):
    outlet, client, _ = served
    topics = [scene_topic(site) for site in ('ucla', 'uc')] + [
        plot_topic(site, kind) for site in ('ucla', 'uc') for kind in PLOT_CHANNELS]
    channels = client.wait_for_channels(topics, 10.0)
    assert client.subprotocol == SUBPROTOCOL
    assert client.server_info['name'] == SERVER_NAME
    assert channels['/ucla/viz/scene']['encoding'] == 'protobuf'
    assert channels['/ucla/viz/scene']['schemaName'] == 'foxglove.SceneUpdate'
    link = channels['/uc/viz/link_stats']
    assert (link['encoding'], link['schemaName']) == ('json', 'swarmnet.LinkStats')
    assert channels['/uc/viz/delay/remote_states']['schemaName'] == 'swarmnet.MatrixDelays'


def test_a_scene_update_decodes_to_the_robots_colours_and_leader_logged(served):
    outlet, client, subscribed = served
    assert not outlet.wants_scene('ucla')
    client.subscribe(['/ucla/viz/scene'])
    wait_for(lambda: outlet.wants_scene('ucla') and subscribed == ['ucla'], 10.0,
             'the subscription to reach the server')
    view = LiveView(ViewConfig(sites=('ucla', 'uc'), body=Body('cylinder', 0.1, 0.08, 0.04),
                               arenas={'ucla': Arena((0.0, 0.0), (3.0, 2.0))}))
    view.receive_states('ucla', STATES, matrix_bytes('ucla', [0, 1, 2], UCLA_XY, UCLA_THETA,
                                                     NOW, leader_id=1), NOW)
    view.receive_states('ucla', REMOTE_STATES, matrix_bytes('uc', [101, 102], UC_XY, [0, 0],
                                                            NOW), NOW)
    outlet.log_scene('ucla', view.scene('ucla', NOW).message())
    wait_for(lambda: client.messages('/ucla/viz/scene'), 10.0, 'the scene update')
    entities = scene_of(client, '/ucla/viz/scene').entities
    assert set(entities) == {'robot/ucla/0', 'robot/ucla/1', 'robot/ucla/2', 'remote/uc/101',
                             'remote/uc/102', 'leader/ucla', 'arena'}
    for robot_id, (x, y), theta in zip([0, 1, 2], UCLA_XY, UCLA_THETA):
        entity = entities[f'robot/ucla/{robot_id}']
        assert entity['frame_id'] == 'arena'
        body = entity['cylinders'][0]
        position, orientation = body['pose']['position'], body['pose']['orientation']
        assert (position['x'], position['y']) == pytest.approx((x, y))
        assert 2 * math.atan2(orientation['z'], orientation['w']) == pytest.approx(theta)
        assert (body['size']['x'], body['size']['y'], body['size']['z']) == \
            pytest.approx((0.1, 0.08, 0.04))
        assert (body['bottom_scale'], body['top_scale']) == (1.0, 1.0)
        rgba = body['color']
        assert (rgba['r'], rgba['g'], rgba['b'], rgba['a']) == \
            pytest.approx((*SITE_RGB['ucla'], 1.0))
        arrow = entity['arrows'][0]
        assert arrow['pose'] == body['pose']
        assert (arrow['shaft_length'], arrow['head_length']) == pytest.approx((0.06, 0.04))
    ghost = entities['remote/uc/102']['cylinders'][0]
    assert (ghost['pose']['position']['x'], ghost['pose']['position']['y']) == \
        pytest.approx(UC_XY[1])
    assert (ghost['color']['r'], ghost['color']['g'], ghost['color']['b'],
            ghost['color']['a']) == pytest.approx((*SITE_RGB['uc'], REMOTE_ALPHA))
    marker = entities['leader/ucla']['spheres'][0]['pose']['position']
    assert (marker['x'], marker['y']) == pytest.approx(UCLA_XY[1])
    assert entities['leader/ucla']['texts'][0]['text'] == 'leader ucla/1'
    assert {kv['key']: kv['value'] for kv in entities['leader/ucla']['metadata']} == \
        {'site': 'ucla', 'id': '1'}
    outline = entities['arena']['lines'][0]
    assert outline['type'] == 1  # LINE_LOOP
    assert [(p['x'], p['y']) for p in outline['points']] == \
        [(0.0, 0.0), (3.0, 0.0), (3.0, 2.0), (0.0, 2.0)]


def test_deletions_reach_the_client_and_remove_the_robots(served):
    outlet, client, _ = served
    client.subscribe(['/uc/viz/scene'])
    wait_for(lambda: outlet.wants_scene('uc'), 10.0, 'the subscription')
    view = LiveView(ViewConfig(sites=('uc',), stale_timeout_s=0.5))
    view.receive_states('uc', STATES, matrix_bytes('uc', [101, 102], UC_XY, [0, 0], NOW), NOW)
    outlet.log_scene('uc', view.scene('uc', NOW).message())
    later = NOW + 600_000_000
    outlet.log_scene('uc', view.scene('uc', later).message())
    wait_for(lambda: len(client.messages('/uc/viz/scene')) == 2, 10.0, 'both updates')
    assert scene_of(client, '/uc/viz/scene').entities == {}


def test_plot_records_arrive_as_json_only_while_subscribed(served):
    outlet, client, _ = served
    batch = plots.delay_batch([plots.delay_record(STATES, 'ucla', 7, NOW, NOW + 25_000_000)])
    outlet.log_plot('ucla', STATES, batch)  # nobody subscribed: dropped
    client.subscribe(['/ucla/viz/delay/states', '/ucla/viz/link_stats'])
    wait_for(lambda: outlet.wants_plot('ucla', STATES), 10.0, 'the subscription')
    outlet.log_plot('ucla', STATES, batch)
    stats = plots.LINK_STATS.record(
        {**dict.fromkeys(plots.LINK_STATS.names, 0), 'site': 'ucla', 'peer': 'uc',
         'connected': True, 'delay_p50': 0.02, 'delay_p95': float('nan')}, NOW)
    outlet.log_plot('ucla', 'link_stats', stats)
    wait_for(lambda: client.messages('/ucla/viz/link_stats'), 10.0, 'the link statistics')
    [(_, delays)] = client.messages('/ucla/viz/delay/states')
    [delay] = delays['matrices']
    assert delay['seq'] == 7 and delay['delay_s'] == pytest.approx(0.025)
    [(_, link)] = client.messages('/ucla/viz/link_stats')
    assert (link['peer'], link['connected'], link['delay_p50'], link['delay_p95']) == \
        ('uc', True, 0.02, None)


def test_a_port_in_use_is_one_clear_error_and_a_closed_server_frees_its_port():
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(VizError, match=f"host '127.0.0.1', port {port} .*parameters host"):
            Outlet(['ucla'], '127.0.0.1', port)
    outlet = Outlet(['ucla'], '127.0.0.1', 0)
    port = outlet.port
    outlet.close()
    deadline = time.monotonic() + 10.0
    while True:
        try:
            again = Outlet(['ucla'], '127.0.0.1', port)
            break
        except VizError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    again.close()
