"""The fleet_sim node on a live graph: states, commands, leader, ground-truth mode, contacts."""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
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
        with pytest.raises(ParameterError, match='robot_profile is .roomba.; expected one of '
                           'ideal, microcar, khepera3'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('robot_profile', value='roomba')])
        with pytest.raises(FleetError, match='too small for a rectangle 101.6 x 50.8 mm'):
            FleetSimNode(context=context, parameter_overrides=[
                Parameter('robot_profile', value='microcar'),
                Parameter('arena_max', value=[0.1, 2.0])])


def test_profile_and_overrides_make_the_fleet(ros_domain):
    with ros_context(ros_domain) as context:
        sim = FleetSimNode(context=context, parameter_overrides=[
            Parameter('robot_profile', value='microcar'), Parameter('wheelbase_m', value=0.08),
            Parameter('max_turn_rate_rps', value=10.0)])  # unicycle only: ignored, warned
        try:
            robot = sim._fleet.config.profile
            assert robot.name == 'microcar' and robot.kinematics == 'bicycle'
            assert robot.limits.wheelbase_m == 0.08 and robot.limits.max_steering_rad == 0.5
            # Random start poses keep the car bodies apart.
            bodies = sim._fleet.bodies()
            assert sim._fleet.contacts.min_clearance_m > 0.0 and len(bodies) == 4
        finally:
            sim.destroy_node()


def _contacts(message):
    return {kv.key: kv.value for kv in message.status[0].values}


def test_two_robots_driven_into_each_other_report_a_contact(ros_domain):
    """Two Khepera IIIs commanded head-on: one contact on fleet_sim/contacts, no overlap."""
    with ros_context(ros_domain) as sim_context, ros_context(ros_domain) as probe_context, \
            executor_for(sim_context) as sim_executor, \
            executor_for(probe_context) as probe_executor:
        sim = FleetSimNode(context=sim_context, namespace='/bump', parameter_overrides=[
            Parameter('site', value='uc'), Parameter('robot_ids', value=[11, 12]),
            Parameter('robot_profile', value='khepera3'),
            Parameter('initial_poses', value=[1.0, 1.0, 0.0, 1.4, 1.0, math.pi]),
            Parameter('contacts_rate_hz', value=5.0)])
        probe = rclpy.create_node('probe', context=probe_context, namespace='/bump')
        reports: list[DiagnosticArray] = []
        states: list[StateMatrix] = []
        probe.create_subscription(DiagnosticArray, 'fleet_sim/contacts', reports.append, 10)
        probe.create_subscription(StateMatrix, 'states', states.append, qos.STATE_QOS)
        commands = probe.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)

        def command():
            commands.publish(CommandArray(site='uc', commands=[
                RobotCommand(id=11, vx=0.2, vy=0.0), RobotCommand(id=12, vx=-0.2, vy=0.0)]))

        probe.create_timer(0.05, command)
        sim_executor.add_node(sim)
        probe_executor.add_node(probe)
        executors = [sim_executor, probe_executor]
        try:
            spin_until(executors, lambda: reports, DISCOVERY_TIMEOUT_S + 5, 'a contacts report')
            first = _contacts(reports[0])
            assert first['robot_profile'] == 'khepera3' and first['separate_bodies'] == 'true'
            spin_until(executors, lambda: _contacts(reports[-1])['pairs_in_contact'] == '11-12',
                       DISCOVERY_TIMEOUT_S + 10, 'robots 11 and 12 in contact')
            report = reports[-1]
            values = _contacts(report)
            assert values['pair_contacts'] == '1' and values['contacts'] == '1'
            assert values['wall_contacts'] == '0'
            assert -1e-6 <= float(values['min_clearance_m']) <= 1e-6  # touching, not through
            assert report.status[0].level == DiagnosticStatus.WARN
            assert report.status[0].hardware_id == 'uc'
            assert states[-1].x[0] < states[-1].x[1] - 0.129  # 130 mm bodies stay apart
        finally:
            sim.destroy_node()
            probe.destroy_node()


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
