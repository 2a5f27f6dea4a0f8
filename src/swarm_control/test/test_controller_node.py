"""The controller node on a live graph: merging, commands, staleness, status, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from swarm_control import control
from swarm_control.controller_node import ControllerNode, PARAMETERS
from swarm_control.errors import SettingsError
from swarm_msgs.msg import CommandArray, ControllerStatus, StateMatrix
from swarm_msgs_py import qos, state_matrix
from swarm_msgs_py.errors import ParameterError
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
from two_contexts import node_and_probe, two_contexts
from visualization_msgs.msg import MarkerArray


def matrix(site, ids, positions, stamp, leader_id=state_matrix.NO_LEADER, x_extra=()):
    positions = np.asarray(positions, dtype=float)
    msg = StateMatrix(site=site, leader_id=leader_id, ids=list(ids),
                      x=[*positions[:, 0], *x_extra], y=list(positions[:, 1]),
                      vx=[0.0] * len(ids), vy=[0.0] * len(ids), theta=[0.0] * len(ids))
    msg.header.stamp = stamp
    msg.header.frame_id = 'arena'
    return msg


LOCAL = [[1.0, 1.0], [1.2, 1.0], [1.0, 1.25]]
REMOTE = [[1.3, 1.3], [1.5, 1.1], [0.8, 1.4]]


class Probe:
    """A test node on its own context: plays the tracker and the bridge, records outputs."""

    def __init__(self, context, namespace, period_s=0.05):
        self.node = rclpy.create_node('probe', context=context, namespace=namespace)
        self.local_pub = self.node.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
        self.remote_pub = self.node.create_publisher(
            StateMatrix, 'remote/states', qos.STATE_QOS)
        self.commands: list[CommandArray] = []
        self.status: list[ControllerStatus] = []
        self.markers: list[MarkerArray] = []
        self.node.create_subscription(CommandArray, 'commands', self.commands.append,
                                      qos.COMMAND_QOS)
        self.node.create_subscription(ControllerStatus, 'controller/status',
                                      self.status.append, qos.STATUS_QOS)
        self.node.create_subscription(MarkerArray, 'swarm/markers', self.markers.append,
                                      qos.STATUS_QOS)
        self.send_remote = True
        self.send_malformed = False
        self.published = 0
        self.node.create_timer(period_s, self.publish)

    def publish(self):
        self.published += 1
        stamp = self.node.get_clock().now().to_msg()
        if self.send_malformed and self.published % 2:
            # Instead of a good matrix, not before one: the controller reads only the newest.
            self.local_pub.publish(matrix('ucla', [0, 1, 2], LOCAL, stamp, x_extra=[5.0]))
        else:
            self.local_pub.publish(matrix('ucla', [0, 1, 2], LOCAL, stamp, leader_id=0))
        if self.send_remote:
            self.remote_pub.publish(matrix('uc', [0, 1, 2], REMOTE, stamp))


@pytest.fixture
def graph(ros_domain):
    namespace = '/ctrl'
    overrides = [Parameter('site', value='ucla'), Parameter('stale_timeout_s', value=0.5),
                 Parameter('max_speed_mps', value=0.25)]
    with node_and_probe(ros_domain, lambda context: ControllerNode(
            context=context, namespace=namespace, parameter_overrides=overrides),
            lambda context: Probe(context, namespace)) as nodes:
        yield nodes


def test_commands_only_local_followers_and_reports_status(graph):
    controller, probe, executors = graph
    spin_until(executors, lambda: any(s.leader_known and s.remote_robots == 3 and s.steps > 0
                                      for s in probe.status),
               DISCOVERY_TIMEOUT_S + 5, 'a status with the leader and three remote robots')
    spin_until(executors, lambda: len(probe.commands) >= 5, 5.0, 'commands')
    for message in probe.commands:
        assert message.site == 'ucla'
        assert message.header.frame_id == 'arena'
        assert sorted(c.id for c in message.commands) == [1, 2]  # never the leader 0
        for command in message.commands:
            assert math.hypot(command.vx, command.vy) <= 0.25 + 1e-9
            assert command.speed == pytest.approx(math.hypot(command.vx, command.vy))
    status = next(s for s in probe.status if s.leader_known and s.remote_robots == 3)
    assert (status.site, status.local_robots, list(status.stale_sites)) == ('ucla', 3, [])
    spin_until(executors, lambda: len(probe.markers) > 0, 5.0, 'markers')
    namespaces = {m.ns for m in probe.markers[-1].markers}
    assert {'robots/ucla', 'robots/uc', 'leader', 'labels', 'velocity'} <= namespaces


def test_stale_remote_site_is_left_out_and_reported(graph):
    controller, probe, executors = graph
    spin_until(executors, lambda: any(s.remote_robots == 3 for s in probe.status),
               DISCOVERY_TIMEOUT_S + 5, 'the remote robots in the status')
    probe.send_remote = False
    spin_until(executors, lambda: any(list(s.stale_sites) == ['uc'] for s in probe.status),
               5.0, 'the remote site reported stale')
    stale = next(s for s in probe.status if list(s.stale_sites) == ['uc'])
    assert stale.remote_robots == 0 and stale.stale_ages[0] > 0.5
    count = len(probe.commands)
    spin_until(executors, lambda: len(probe.commands) > count + 3, 5.0, 'commands go on')
    probe.send_remote = True
    spin_until(executors, lambda: probe.status[-1].remote_robots == 3
               and not probe.status[-1].stale_sites, 5.0, 'the remote site fresh again')


def test_malformed_matrices_are_rejected_and_the_node_keeps_serving(graph):
    controller, probe, executors = graph
    probe.send_malformed = True
    spin_until(executors, lambda: controller._rejected > 0 and len(probe.commands) > 3,
               DISCOVERY_TIMEOUT_S + 5, 'a rejected matrix and commands all the same')
    assert sorted(c.id for c in probe.commands[-1].commands) == [1, 2]


def test_no_states_means_no_commands_and_skipped_steps(ros_domain):
    with ros_context(ros_domain) as context, executor_for(context) as executor:
        controller = ControllerNode(context=context, namespace='/ctrl_idle')
        executor.add_node(controller)
        try:
            spin_until([executor], lambda: controller._skipped_steps >= 3, 5.0, 'skipped steps')
            assert controller._steps == 0
        finally:
            controller.destroy_node()


def test_gains_change_live_and_bad_values_are_refused(ros_domain):
    with ros_context(ros_domain) as context:
        controller = ControllerNode(context=context, namespace='/ctrl_params')
        try:
            assert controller.set_parameters([Parameter('C0', value=0.05)])[0].successful
            assert controller._config.params.C0 == 0.05
            assert controller.set_parameters(
                [Parameter('extrapolate_states', value=False)])[0].successful
            assert controller._config.extrapolate is False
            refused = controller.set_parameters([Parameter('integrator', value='euler')])[0]
            assert not refused.successful and 'integrator must be one of' in refused.reason
            refused = controller.set_parameters([Parameter('arena_max', value=[-1.0, 3.0])])[0]
            assert not refused.successful and 'must be below arena_max' in refused.reason
            refused = controller.set_parameters([Parameter('Cr', value=-1.0)])[0]
            assert not refused.successful
            refused = controller.set_parameters([Parameter('rate_hz', value=50.0)])[0]
            assert not refused.successful and 'read-only' in refused.reason
            assert controller._config.integrator == 'rk4'
            assert list(controller.get_parameter('arena_max').value) == [3.0, 3.0]
        finally:
            controller.destroy_node()


@pytest.mark.parametrize(('override', 'error', 'match'), [
    (Parameter('rate_hz', value=0.0), ParameterError, r'rate_hz is out of its range'),
    (Parameter('integrator', value='euler'), ParameterError, 'integrator is .euler.'),
    (Parameter('site', value=''), SettingsError, 'parameter site must not be empty'),
    (Parameter('arena_min', value=[5.0, 0.0]), SettingsError, 'must be below arena_max'),
    (Parameter('peer_sites', value=['uc', 'ucla']), SettingsError, 'peer_sites'),
])
def test_bad_parameters_at_start_are_errors_naming_them(ros_domain, override, error, match):
    with ros_context(ros_domain) as context:
        with pytest.raises(error, match=match):
            ControllerNode(context=context, namespace='/ctrl_bad', parameter_overrides=[override])


class PeersProbe(Probe):
    """Plays a bridge of two peers: each one's matrix on its own topic, in the same tick."""

    def __init__(self, context, namespace):
        super().__init__(context, namespace)
        self.send_remote = False
        self.ticks = 0
        self.peer_pubs = {peer: self.node.create_publisher(
            StateMatrix, f'remote/{peer}/states', qos.STATE_QOS) for peer in ('uc', 'eth')}
        self.node.create_timer(0.05, self.publish_peers)

    def publish_peers(self):
        stamp = self.node.get_clock().now().to_msg()
        self.ticks += 1
        for offset, (peer, publisher) in enumerate(self.peer_pubs.items()):
            if peer == 'uc' and self.ticks % 5 == 0:
                # Instead (the topic holds one): a matrix of another site on it, refused.
                publisher.publish(matrix('eth', [7], [[0.5, 0.5]], stamp))
            else:
                publisher.publish(matrix(peer, [0, 1, 2], np.add(REMOTE, 0.1 * offset), stamp))


def test_each_peer_site_has_its_own_topic(ros_domain):
    overrides = [Parameter('site', value='ucla'), Parameter('peer_sites', value=['uc', 'eth'])]
    with node_and_probe(ros_domain, lambda context: ControllerNode(
            context=context, namespace='/peers', parameter_overrides=overrides),
            lambda context: PeersProbe(context, '/peers')) as (controller, probe, executors):
        spin_until(executors, lambda: any(s.remote_robots == 6 for s in probe.status)
                   and controller._rejected > 0, DISCOVERY_TIMEOUT_S + 5,
                   "both peers' robots in the status, the stray matrix refused")
    assert all(s.remote_robots <= 6 for s in probe.status)


def test_the_live_parameters_are_the_controller_settings():
    assert {p.name for p in PARAMETERS if p.live} == set(control.SETTING_NAMES)
    assert {p.name for p in PARAMETERS if not p.live} == {'site', 'rate_hz', 'markers_rate_hz',
                                                          'filtered_commands', 'peer_sites'}


def test_states_already_flowing_fast_when_the_controller_starts(ros_domain):
    # Issue 18: a state source publishing at 500 Hz before the node exists; the node's first
    # callbacks (states, timers, a parameter change) must find it fully built.
    with two_contexts(ros_domain) as (node_context, probe_context, node_executor,
                                      probe_executor):
        probe = Probe(probe_context, '/ctrl_fast', period_s=0.002)
        probe_executor.add_node(probe.node)
        try:
            spin_until(probe_executor, lambda: probe.published >= 50, 10.0, 'the probe running')
            controller = ControllerNode(context=node_context, namespace='/ctrl_fast')
            try:
                assert controller.set_parameters([Parameter('C0', value=0.02)])[0].successful
                node_executor.add_node(controller)
                # A callback that raises ends spin_until with its exception.
                spin_until([node_executor, probe_executor],
                           lambda: controller._steps >= 3 and len(probe.commands) >= 3,
                           DISCOVERY_TIMEOUT_S + 5, 'commands while states pour in')
                assert controller._rejected == 0
                assert controller._config.params.C0 == 0.02
            finally:
                controller.destroy_node()
        finally:
            probe.node.destroy_node()
