"""The fleet_sim node on a live graph: states, commands, leader, ground-truth mode."""

from __future__ import annotations

import math

import pytest
import rclpy
from rclpy.parameter import Parameter
from swarm_msgs.msg import CommandArray, RobotCommand, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import ParameterError
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until

from testbed_drivers.errors import FleetError
from testbed_drivers.fleet_sim_node import FleetSimNode

POSES = [0.5, 0.5, 0.0, 1.0, 0.5, math.pi / 2, 1.5, 0.5, math.pi]


@pytest.fixture
def graph(request, ros_domain):
    mode = 'ground_truth' if 'ground_truth' in request.node.name else 'states'
    namespace = f'/sim_{request.node.name[:24]}'
    with ros_context(ros_domain) as sim_context, ros_context(ros_domain) as probe_context, \
            executor_for(sim_context) as sim_executor, \
            executor_for(probe_context) as probe_executor:
        sim = FleetSimNode(context=sim_context, namespace=namespace, parameter_overrides=[
            Parameter('site', value='uc'), Parameter('robot_ids', value=[11, 12, 13]),
            Parameter('leader_id', value=12), Parameter('initial_poses', value=POSES),
            Parameter('publish_topic_mode', value=mode),
            Parameter('position_noise_m', value=0.001)])
        probe = rclpy.create_node('probe', context=probe_context, namespace=namespace)
        received: list[StateMatrix] = []
        probe.create_subscription(StateMatrix, 'states' if mode == 'states' else 'ground_truth',
                                  received.append, qos.STATE_QOS)
        commands = probe.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        sim_executor.add_node(sim)
        probe_executor.add_node(probe)
        try:
            yield sim, commands, received, [sim_executor, probe_executor]
        finally:
            sim.destroy_node()
            probe.destroy_node()


def test_states_have_site_leader_sequence_and_the_start_poses(graph):
    sim, commands, received, executors = graph
    spin_until(executors, lambda: len(received) >= 5, DISCOVERY_TIMEOUT_S + 5, 'states')
    first = received[0]
    assert first.site == 'uc' and first.leader_id == 12 and list(first.ids) == [11, 12, 13]
    assert first.header.frame_id == 'arena'
    assert list(first.x) == pytest.approx([0.5, 1.0, 1.5], abs=0.01)
    assert list(first.theta) == pytest.approx([0.0, math.pi / 2, math.pi], abs=0.01)
    seqs = [m.seq for m in received]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in received]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


def test_commanded_robot_moves_and_reports_its_velocity(graph):
    sim, commands, received, executors = graph

    def command():
        message = CommandArray(site='uc', commands=[RobotCommand(id=12, vx=0.0, vy=0.2)])
        commands.publish(message)

    timer = sim.create_timer(0.05, command)
    spin_until(executors, lambda: received and received[-1].y[1] > 0.7,
               DISCOVERY_TIMEOUT_S + 5, 'robot 12 to drive north')
    last = received[-1]
    assert last.vy[1] == pytest.approx(0.2, abs=0.05)
    assert last.x[0] == pytest.approx(0.5, abs=0.01)  # never commanded: stays put
    sim.destroy_timer(timer)
    spin_until(executors, lambda: abs(received[-1].vy[1]) < 0.02, 5.0, 'the robot to stop')


def test_ground_truth_mode_publishes_true_poses_on_ground_truth(graph):
    sim, commands, received, executors = graph
    spin_until(executors, lambda: len(received) >= 3, DISCOVERY_TIMEOUT_S + 5, 'ground truth')
    assert list(received[0].x) == [0.5, 1.0, 1.5]  # no noise in ground truth


def test_bad_configuration_fails_with_a_clear_error(ros_domain):
    with ros_context(ros_domain) as context:
        with pytest.raises(FleetError, match='leader_id 5 is not one of robot_ids'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('robot_ids', value=[1, 2]), Parameter('leader_id', value=5)])
        with pytest.raises(FleetError, match='initial_poses has 4 values'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('robot_ids', value=[1, 2]),
                Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0])])
        with pytest.raises(FleetError, match=r'arena_min must be \[x, y\]'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('arena_min', value=[0.0, 0.0, 0.0])])
        with pytest.raises(ParameterError, match='publish_topic_mode is .camera.; expected '
                           'one of states, ground_truth'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('publish_topic_mode', value='camera')])
        with pytest.raises(ParameterError, match='kinematics is .tank.'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('kinematics', value='tank')])


def test_node_built_while_commands_already_flow_fast(ros_domain):
    """Issue 18: commands at 200 Hz before the simulator exists; it starts and obeys them."""
    with ros_context(ros_domain) as sim_context, ros_context(ros_domain) as probe_context, \
            executor_for(sim_context) as sim_executor, \
            executor_for(probe_context) as probe_executor:
        probe = rclpy.create_node('probe', context=probe_context, namespace='/early')
        received: list[StateMatrix] = []
        probe.create_subscription(StateMatrix, 'states', received.append, qos.STATE_QOS)
        commands = probe.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        published = []

        def publish():
            commands.publish(CommandArray(site='uc', commands=[
                RobotCommand(id=12, vx=0.0, vy=0.2)]))
            published.append(True)

        probe.create_timer(0.005, publish)
        probe_executor.add_node(probe)
        # The commands flow (into nothing yet) before the simulator is built.
        spin_until(probe_executor, lambda: len(published) >= 10, 10.0, 'commands flowing')
        sim = FleetSimNode(context=sim_context, namespace='/early', parameter_overrides=[
            Parameter('site', value='uc'), Parameter('robot_ids', value=[11, 12, 13]),
            Parameter('initial_poses', value=POSES), Parameter('rate_hz', value=100.0)])
        sim_executor.add_node(sim)
        try:
            spin_until([sim_executor, probe_executor],
                       lambda: received and received[-1].y[1] > 0.6,
                       DISCOVERY_TIMEOUT_S + 10, 'robot 12 driving north')
            seqs = [m.seq for m in received]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        finally:
            sim.destroy_node()
            probe.destroy_node()
