"""The leader node on a live graph: latched path, reference, commands for the leader only."""

from __future__ import annotations

import math

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from swarm_control import paths
from swarm_control.errors import PathError
from swarm_control.leader_node import LeaderNode
from swarm_msgs.msg import CommandArray, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import ParameterError
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, ros_context, spin_until
from two_contexts import two_contexts

PARAMETERS = [Parameter('site', value='ucla'), Parameter('leader_id', value=7),
              Parameter('center', value=[1.5, 1.5]), Parameter('radius_m', value=1.0),
              Parameter('speed_mps', value=0.2), Parameter('max_speed_mps', value=0.3),
              Parameter('gain_per_s', value=1.0)]


@pytest.fixture
def graph(ros_domain):
    namespace = '/lead'
    with two_contexts(ros_domain) as (node_context, probe_context, node_executor,
                                      probe_executor):
        leader = LeaderNode(context=node_context, namespace=namespace,
                            parameter_overrides=PARAMETERS)
        probe = rclpy.create_node('probe', context=probe_context, namespace=namespace)
        node_executor.add_node(leader)
        probe_executor.add_node(probe)
        try:
            yield leader, probe, [node_executor, probe_executor]
        finally:
            leader.destroy_node()
            probe.destroy_node()


def test_path_is_latched_for_late_subscribers_and_reference_is_on_it(graph):
    leader, probe, executors = graph
    latched: list[Path] = []
    references: list[PoseStamped] = []
    # The path was published when the node started, before this subscription existed.
    probe.create_subscription(Path, 'leader/path', latched.append, qos.LATCHED_QOS)
    probe.create_subscription(PoseStamped, 'leader/reference', references.append, qos.STATE_QOS)
    spin_until(executors, lambda: latched and len(references) > 3, DISCOVERY_TIMEOUT_S,
               'the latched path and references')
    points = np.array([[p.pose.position.x, p.pose.position.y] for p in latched[0].poses])
    assert points.shape == (200, 2)
    np.testing.assert_allclose(np.hypot(*(points - 1.5).T), 1.0)
    for reference in references:
        position = np.array([reference.pose.position.x, reference.pose.position.y])
        assert np.hypot(*(position - 1.5)) == pytest.approx(1.0)
        assert reference.header.frame_id == 'arena'


def test_commands_stop_without_a_state_and_steer_with_one(graph):
    leader, probe, executors = graph
    commands: list[CommandArray] = []
    probe.create_subscription(CommandArray, 'commands', commands.append, qos.COMMAND_QOS)
    spin_until(executors, lambda: len(commands) > 2, DISCOVERY_TIMEOUT_S, 'stop commands')
    stop = commands[-1]
    assert [c.id for c in stop.commands] == [7]
    assert (stop.commands[0].vx, stop.commands[0].vy) == (0.0, 0.0)

    publisher = probe.create_publisher(StateMatrix, 'states', qos.STATE_QOS)

    def publish_state():
        msg = StateMatrix(site='ucla', leader_id=7, ids=[3, 7], x=[0.5, 1.5], y=[0.5, 1.5],
                          vx=[0.0, 0.0], vy=[0.0, 0.0], theta=[0.0, 0.0])
        msg.header.stamp = probe.get_clock().now().to_msg()
        publisher.publish(msg)

    probe.create_timer(0.05, publish_state)
    # Measured at the centre, 1 m from the path: the P correction saturates at max speed.
    spin_until(executors, lambda: commands and math.hypot(commands[-1].commands[0].vx,
                                                          commands[-1].commands[0].vy) > 0.29,
               DISCOVERY_TIMEOUT_S, 'steering commands')
    last = commands[-1]
    assert [c.id for c in last.commands] == [7] and last.site == 'ucla'
    assert last.commands[0].speed == pytest.approx(0.3)


def test_path_changes_live_and_bad_paths_are_refused(ros_domain):
    with ros_context(ros_domain) as context:
        leader = LeaderNode(context=context, namespace='/lead_params',
                            parameter_overrides=PARAMETERS)
        try:
            refused = leader.set_parameters([Parameter('path', value='spiral')])[0]
            assert not refused.successful and "unknown path 'spiral'" in refused.reason
            refused = leader.set_parameters_atomically(
                [Parameter('path', value='waypoints'), Parameter('waypoints', value=[1.0])])
            assert not refused.successful and 'x, y pairs' in refused.reason
            assert isinstance(leader._path, paths.CirclePath)
            refused = leader.set_parameters([Parameter('leader_id', value=3)])[0]
            assert not refused.successful
            assert leader.set_parameters([Parameter('radius_m', value=0.5)])[0].successful
            assert leader._path.radius == 0.5
            assert leader.set_parameters([Parameter('path', value='hold')])[0].successful
            np.testing.assert_allclose(leader._path.position(100.0), [1.5, 1.5])
        finally:
            leader.destroy_node()


@pytest.mark.parametrize(('overrides', 'error', 'match'), [
    ([Parameter('path', value='spiral')], ParameterError, 'path is .spiral.; expected one of'),
    ([Parameter('rate_hz', value=500.0)], ParameterError, 'rate_hz is out of its range'),
    ([Parameter('path', value='waypoints'), Parameter('waypoints', value=[1.0, 2.0, 3.0])],
     PathError, 'x, y pairs'),
    ([Parameter('center', value=[1.0])], PathError, 'center must be two finite numbers'),
])
def test_bad_parameters_at_start_are_errors_naming_them(ros_domain, overrides, error, match):
    with ros_context(ros_domain) as context:
        with pytest.raises(error, match=match):
            LeaderNode(context=context, namespace='/lead_bad', parameter_overrides=overrides)


def test_states_already_flowing_fast_when_the_leader_starts(ros_domain):
    # Issue 18: the leader's states at 500 Hz before the node exists; its first callbacks
    # (states, the tick, a path change) must find it fully built.
    with two_contexts(ros_domain) as (node_context, probe_context, node_executor,
                                      probe_executor):
        probe = rclpy.create_node('probe', context=probe_context, namespace='/lead_fast')
        publisher = probe.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
        commands: list[CommandArray] = []
        probe.create_subscription(CommandArray, 'commands', commands.append, qos.COMMAND_QOS)
        published = []

        def publish_state():
            msg = StateMatrix(site='ucla', leader_id=7, ids=[7], x=[2.5], y=[1.5], vx=[0.0],
                              vy=[0.0], theta=[0.0])
            msg.header.stamp = probe.get_clock().now().to_msg()
            publisher.publish(msg)
            published.append(True)

        probe.create_timer(0.002, publish_state)
        probe_executor.add_node(probe)
        try:
            spin_until(probe_executor, lambda: len(published) >= 50, 10.0, 'the probe running')
            leader = LeaderNode(context=node_context, namespace='/lead_fast',
                                parameter_overrides=PARAMETERS)
            try:
                assert leader.set_parameters([Parameter('speed_mps', value=0.1)])[0].successful
                node_executor.add_node(leader)
                # A callback that raises ends spin_until with its exception. On the path at
                # t ~ 0, measured there: the command is the path's velocity, not a stop.
                spin_until([node_executor, probe_executor],
                           lambda: any(math.hypot(c.commands[0].vx, c.commands[0].vy) > 0.05
                                       for c in commands),
                           DISCOVERY_TIMEOUT_S + 5, 'steering commands while states pour in')
                assert leader._measured is not None and leader._path.speed == 0.1
            finally:
                leader.destroy_node()
        finally:
            probe.destroy_node()


class _Lines:
    """Stands in for the leader's logger: keeps every line."""

    def __init__(self):
        self.lines: list[str] = []

    def warning(self, message):
        self.lines.append(message)

    info = error = warning


def test_each_bad_input_cause_is_logged_when_it_starts_and_when_it_ends(graph):
    leader, probe, executors = graph
    log = _Lines()
    leader.get_logger = lambda: log
    publisher = probe.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
    spin_until(executors, lambda: publisher.get_subscription_count() > 0, DISCOVERY_TIMEOUT_S,
               'the leader subscribed')

    def state(**changes):
        fields = {'site': 'ucla', 'leader_id': 7, 'ids': [3, 7], 'x': [0.5, 1.5],
                  'y': [0.5, 1.5], 'vx': [0.0, 0.0], 'vy': [0.0, 0.0], 'theta': [0.0, 0.0]}
        msg = StateMatrix(**{**fields, **changes})
        msg.header.stamp = probe.get_clock().now().to_msg()
        return msg
    ahead = state(x=[2.5, 2.5])
    ahead.header.stamp.sec += 3600

    def progress():  # What each matrix moves (not the timer's lines about the leader).
        faults = [line for line in log.lines if line.startswith(('matrices on', 'leader_id on'))]
        return len(faults), sum(leader._faults.active_counts().values())

    # Each bad kind three times, then a good matrix: one start line and one end line each.
    # One at a time: the leader reads only the newest matrix (LATEST_STATE_QOS).
    for bad in [state(x=[0.5])] * 3 + [ahead] * 3 + [state(leader_id=3)] * 3 + [state()]:
        before = progress()
        publisher.publish(bad)
        spin_until(executors, lambda: progress() != before, 5.0, 'the leader to take it')
    spin_until(executors, lambda: sum('ended after 3 times' in line for line in log.lines) == 3,
               5.0, f'the three faults ended: {log.lines}')
    assert sum('rejected' in line and 'StateMatrix.x' in line for line in log.lines) == 1
    assert sum('s ahead of this clock' in line for line in log.lines) == 1
    assert sum('as the leader, this node steers 7' in line for line in log.lines) == 1
    assert progress()[0] == 6, log.lines
    # The hour-ahead matrix was not kept: the good one after it is the leader's measurement.
    np.testing.assert_allclose(leader._measured[1], [1.5, 1.5])
