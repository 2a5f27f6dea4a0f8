"""live_view on live graphs: two sites on two domains, received by a Foxglove client."""

from __future__ import annotations

import math
import os
import pathlib
import socket
import subprocess
import sys
import threading

from foxglove_client import FoxgloveClient, scene_of
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import pytest
import rclpy
from rclpy.parameter import Parameter
from swarm_msgs.msg import ControllerStatus, LinkStats, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import ParameterError
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
from swarm_viz.errors import VizError
from swarm_viz.live_view_node import LiveViewNode
from swarm_viz.scene import REMOTE_ALPHA, SITE_RGB

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
UCLA = ([0, 1, 2], [(0.5, 0.5), (1.0, 1.5), (2.0, 0.25)], [0.0, math.pi / 2, -2.0])
UC = ([101, 102], [(1.2, 1.1), (2.2, 2.5)], [0.5, 3.0])
UC_AS_RECEIVED = ([101, 102], [(1.1, 1.0), (2.1, 2.4)], [0.5, 3.0])
PATH = [(1.5, 0.5), (2.5, 1.5), (1.5, 2.5), (0.5, 1.5)]
LINK = {'site': 'ucla', 'peer': 'uc', 'connected': True, 'sent': 120, 'received': 118,
        'lost': 2, 'connects': 1, 'delay_last': 0.031, 'delay_p50': 0.025, 'delay_p95': 0.06,
        'rtt': 0.05}
STATUS = {'site': 'ucla', 'local_robots': 3, 'remote_robots': 2, 'leader_known': True,
          'stale_sites': ['eth'], 'stale_ages': [1.5], 'steps': 40, 'skipped_steps': 2}
TOPICS = ['/ucla/viz/scene', '/uc/viz/scene', '/ucla/viz/link_stats',
          '/ucla/viz/controller_status', '/ucla/viz/delay/states',
          '/ucla/viz/delay/remote_states', '/uc/viz/delay/states']


def matrix(site, robots, stamp, seq, leader_id=StateMatrix.NO_LEADER):
    ids, xy, theta = robots
    msg = StateMatrix(site=site, seq=seq, leader_id=leader_id, ids=ids,
                      x=[p[0] for p in xy], y=[p[1] for p in xy], vx=[0.0] * len(ids),
                      vy=[0.0] * len(ids), theta=theta)
    msg.header.stamp = stamp
    msg.header.frame_id = 'arena'
    return msg


class SiteProbe:
    """One site's publishers on its own context; states at 50 Hz from a thread once started."""

    def __init__(self, context, site, robots, leader_id=StateMatrix.NO_LEADER, remote=None):
        self.node = rclpy.create_node(f'probe_{site}', context=context)
        self.site, self.robots, self.leader_id, self.remote = site, robots, leader_id, remote
        self.states_pub = self.node.create_publisher(StateMatrix, f'/{site}/states',
                                                     qos.STATE_QOS)
        self.remote_pub = self.node.create_publisher(StateMatrix, f'/{site}/remote/states',
                                                     qos.STATE_QOS)
        self.link_pub = self.node.create_publisher(LinkStats, f'/{site}/bridge/link_stats',
                                                   qos.STATUS_QOS)
        self.status_pub = self.node.create_publisher(
            ControllerStatus, f'/{site}/controller/status', qos.STATUS_QOS)
        self.path_pub = self.node.create_publisher(Path, f'/{site}/leader/path',
                                                   qos.LATCHED_QOS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)

    def publish_path(self, points):
        path = Path()
        path.header.frame_id = 'arena'
        path.header.stamp = self.node.get_clock().now().to_msg()
        for x, y in points:
            pose = PoseStamped()
            pose.pose.position.x, pose.pose.position.y = x, y
            path.poses.append(pose)
        self.path_pub.publish(path)

    def start(self):
        self._thread.start()

    def _publish(self):
        seq = 0
        while not self._stop.wait(0.02):
            stamp = self.node.get_clock().now().to_msg()
            self.states_pub.publish(matrix(self.site, self.robots, stamp, seq, self.leader_id))
            if self.remote is not None:
                self.remote_pub.publish(matrix('uc', self.remote, stamp, seq))
            if seq % 10 == 0:
                link = LinkStats(**LINK)
                link.header.stamp = stamp
                self.link_pub.publish(link)
                status = ControllerStatus(**STATUS)
                status.header.stamp = stamp
                self.status_pub.publish(status)
            seq += 1

    def close(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.node.destroy_node()


def xy_of(entity, primitive='cubes'):
    position = entity[primitive][0]['pose']['position']
    return position['x'], position['y']


def rgba_of(entity, primitive='cubes'):
    c = entity[primitive][0]['color']
    return c['r'], c['g'], c['b'], c['a']


def everything_arrived(client):
    ucla = scene_of(client, '/ucla/viz/scene').entities
    uc = scene_of(client, '/uc/viz/scene').entities
    return ({'robot/ucla/0', 'robot/ucla/1', 'robot/ucla/2', 'remote/uc/101',
             'remote/uc/102', 'leader/ucla', 'arena', 'path'} <= set(ucla)
            and {'robot/uc/101', 'robot/uc/102', 'arena'} <= set(uc)
            and all(client.messages(topic) for topic in TOPICS[2:]))


def test_two_sites_on_two_domains_reach_a_client_as_they_were_published(ros_domains):
    domain_a, domain_b = ros_domains(2).ids
    with ros_context(domain_a) as node_context, ros_context(domain_a) as ucla_context, \
            ros_context(domain_b) as uc_context, executor_for(node_context) as executor:
        ucla = SiteProbe(ucla_context, 'ucla', UCLA, leader_id=1, remote=UC_AS_RECEIVED)
        uc = SiteProbe(uc_context, 'uc', UC)
        ucla.publish_path(PATH)
        # Both sites publish at 50 Hz before live_view exists: its first callbacks come at
        # the earliest possible moment.
        ucla.start()
        uc.start()
        node = client = None
        try:
            node = LiveViewNode(context=node_context, parameter_overrides=[
                Parameter('sites', value=['ucla', 'uc']),
                Parameter('domains', value=[domain_a, domain_b]),
                Parameter('port', value=0),
                Parameter('niceness', value=0),  # the test process keeps its priority
                Parameter('arena_min', value=[0.0, 0.0, -1.0, -1.0]),
                Parameter('arena_max', value=[3.0, 2.0, 2.0, 3.0])])
            executor.add_node(node)
            client = FoxgloveClient(f'ws://127.0.0.1:{node.port}')
            client.subscribe(TOPICS)
            spin_until(executor, lambda: everything_arrived(client), DISCOVERY_TIMEOUT_S + 15,
                       'both scenes, the path, the arenas and every plot')
            ucla_scene = scene_of(client, '/ucla/viz/scene').entities
            uc_scene = scene_of(client, '/uc/viz/scene').entities
        finally:
            if client is not None:
                client.close()
            if node is not None:
                node.destroy_node()
            ucla.close()
            uc.close()

    for robot_id, xy, theta in zip(*UCLA):
        entity = ucla_scene[f'robot/ucla/{robot_id}']
        assert xy_of(entity) == pytest.approx(xy)
        orientation = entity['cubes'][0]['pose']['orientation']
        assert 2 * math.atan2(orientation['z'], orientation['w']) == pytest.approx(theta)
        assert rgba_of(entity) == pytest.approx((*SITE_RGB['ucla'], 1.0))
    for robot_id, xy in zip(UC_AS_RECEIVED[0], UC_AS_RECEIVED[1]):
        ghost = ucla_scene[f'remote/uc/{robot_id}']
        assert xy_of(ghost) == pytest.approx(xy)
        assert rgba_of(ghost) == pytest.approx((*SITE_RGB['uc'], REMOTE_ALPHA))
    for robot_id, xy in zip(UC[0], UC[1]):
        assert xy_of(uc_scene[f'robot/uc/{robot_id}']) == pytest.approx(xy)
        assert rgba_of(uc_scene[f'robot/uc/{robot_id}']) == \
            pytest.approx((*SITE_RGB['uc'], 1.0))
    assert not any(key.startswith('leader/') for key in uc_scene)
    assert xy_of(ucla_scene['leader/ucla'], 'spheres') == pytest.approx(UCLA[1][1])
    assert [(p['x'], p['y']) for p in ucla_scene['path']['lines'][0]['points']] == PATH
    assert [(p['x'], p['y']) for p in uc_scene['arena']['lines'][0]['points']] == \
        [(-1.0, -1.0), (2.0, -1.0), (2.0, 3.0), (-1.0, 3.0)]
    assert rgba_of(uc_scene['arena'], 'lines') == pytest.approx((*SITE_RGB['uc'], 1.0))

    link = client.messages('/ucla/viz/link_stats')[-1][1]
    assert {key: link[key] for key in LINK} == pytest.approx(LINK)
    status = client.messages('/ucla/viz/controller_status')[-1][1]
    assert {key: status[key] for key in STATUS} == STATUS
    for topic, site in (('/ucla/viz/delay/states', 'ucla'),
                        ('/ucla/viz/delay/remote_states', 'uc'),
                        ('/uc/viz/delay/states', 'uc')):
        delays = [record for _, batch in client.messages(topic) for record in batch['matrices']]
        assert {record['site'] for record in delays} == {site}
        assert all(record['delay_s'] >= 0 for record in delays)
        seqs = [record['seq'] for record in delays]
        assert seqs == sorted(seqs)


@pytest.mark.parametrize('overrides, error, message', [
    ([Parameter('sites', value=['ucla']), Parameter('port', value=70000)], ParameterError,
     r'parameter port is out of its range \[0, 65535\]'),
    ([], VizError, 'parameter sites is empty'),
    ([Parameter('sites', value=['ucla', 'uc']), Parameter('domains', value=[3])], VizError,
     'parameter domains has 1 ids for 2 sites'),
    ([Parameter('sites', value=['ucla']), Parameter('body_shape', value='sphere')],
     ParameterError, 'parameter body_shape is .sphere.; expected one of box, cylinder'),
    ([Parameter('sites', value=['ucla']), Parameter('niceness', value=20)], ParameterError,
     r'parameter niceness is out of its range \[0, 19\]'),
])
def test_a_bad_parameter_is_one_error_naming_it(ros_domain, overrides, error, message):
    with ros_context(ros_domain) as context:
        with pytest.raises(error, match=message):
            LiveViewNode(context=context, parameter_overrides=overrides)


def test_a_port_in_use_is_refused_and_a_destroyed_node_frees_its_port(ros_domain):
    with ros_context(ros_domain) as context:
        with socket.socket() as taken:
            taken.bind(('127.0.0.1', 0))
            taken.listen()
            port = taken.getsockname()[1]
            with pytest.raises(VizError, match=f'port {port}'):
                LiveViewNode(context=context, parameter_overrides=[
                    Parameter('sites', value=['ucla']), Parameter('port', value=port),
                    Parameter('niceness', value=0)])
        first = LiveViewNode(context=context, parameter_overrides=[
            Parameter('sites', value=['ucla']), Parameter('port', value=0),
            Parameter('niceness', value=0)])
        port = first.port
        first.destroy_node()
        again = LiveViewNode(context=context, parameter_overrides=[
            Parameter('sites', value=['ucla']), Parameter('port', value=port),
            Parameter('niceness', value=0)])
        assert again.port == port
        again.destroy_node()


@pytest.mark.parametrize('args, message', [
    ([], 'parameter sites is empty'),
    (['-p', 'sites:=[ucla]', '-p', 'port:=70000'], 'parameter port is out of its range'),
])
def test_the_program_ends_a_bad_start_with_one_line_and_status_1(ros_domain, tmp_path, args,
                                                                 message):
    python_path = os.pathsep.join([str(PACKAGE_ROOT), os.environ.get('PYTHONPATH', '')])
    result = subprocess.run(
        [sys.executable, '-m', 'swarm_viz.live_view_node', '--ros-args', *args],
        capture_output=True, text=True, timeout=120, cwd=PACKAGE_ROOT,
        env={**os.environ, 'ROS_DOMAIN_ID': str(ros_domain), 'ROS_LOG_DIR': str(tmp_path),
             'PYTHONPATH': python_path})
    assert result.returncode == 1, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and 'cannot start' in lines[0] and message in lines[0], \
        result.stderr
