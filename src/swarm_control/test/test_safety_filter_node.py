"""The safety filter node on a live graph: filtering, operator stop, stale states, status."""

from __future__ import annotations

import math
import time

import pytest
import rclpy
from rclpy.parameter import Parameter
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from swarm_control.safety_filter_node import SafetyFilterNode
from swarm_msgs.msg import CommandArray, RobotCommand, SafetyStatus, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import ParameterError
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, ros_context, spin_until
from two_contexts import node_and_probe

# Robot 0 drives at robot 1 (0.2 m apart, khepera3 bodies: bound 0.13 + 0.02 m), robot 2
# drives at the right wall (2.9 m in a 3 m arena), robot 3 asks for too much speed.
POSITIONS = {0: (1.0, 1.0), 1: (1.2, 1.0), 2: (2.9, 2.0), 3: (1.0, 2.0)}
DESIRED = {0: (0.3, 0.0), 1: (0.0, 0.0), 2: (0.2, 0.0), 3: (0.0, 0.5)}
STOP_DEADLINE_S = 5.0  # generous: only catches a hang; the measured figure is printed


class Probe:
    """Plays the tracker (states) and the controller (commands_desired); records outputs."""

    def __init__(self, context, namespace):
        self.node = rclpy.create_node('probe', context=context, namespace=namespace)
        self.states_pub = self.node.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
        self.desired_pub = self.node.create_publisher(
            CommandArray, 'commands_desired', qos.COMMAND_QOS)
        self.stop_pub = self.node.create_publisher(Bool, 'safety/stop', qos.LATCHED_QOS)
        self.stop_client = self.node.create_client(SetBool, 'safety/stop')
        self.commands: list[tuple[float, CommandArray]] = []
        self.status: list[SafetyStatus] = []
        self.node.create_subscription(
            CommandArray, 'commands', lambda m: self.commands.append((time.monotonic(), m)),
            qos.COMMAND_QOS)
        self.node.create_subscription(SafetyStatus, 'safety/status', self.status.append,
                                      qos.STATUS_QOS)
        self.send_states = True
        self.node.create_timer(0.05, self.publish)

    def publish(self):
        stamp = self.node.get_clock().now().to_msg()
        if self.send_states:
            ids = sorted(POSITIONS)
            msg = StateMatrix(site='ucla', ids=ids, x=[POSITIONS[i][0] for i in ids],
                              y=[POSITIONS[i][1] for i in ids], vx=[0.0] * 4, vy=[0.0] * 4,
                              theta=[0.0] * 4)
            msg.header.stamp = stamp
            msg.header.frame_id = 'arena'
            self.states_pub.publish(msg)
        desired = CommandArray(site='ucla', commands=[
            RobotCommand(id=i, vx=v[0], vy=v[1], speed=math.hypot(*v),
                         heading=math.atan2(v[1], v[0])) for i, v in DESIRED.items()])
        desired.header.stamp = stamp
        desired.header.frame_id = 'arena'
        self.desired_pub.publish(desired)

    def latest(self):
        return {c.id: (c.vx, c.vy) for c in self.commands[-1][1].commands}

    def all_zero_since(self, t0):
        """Return the arrival time of the first all-zero command for all 4 robots after t0."""
        for arrived, msg in self.commands:
            if (arrived >= t0 and sorted(c.id for c in msg.commands) == [0, 1, 2, 3]
                    and all(c.vx == 0.0 and c.vy == 0.0 for c in msg.commands)):
                return arrived
        return None


@pytest.fixture
def graph(ros_domain):
    namespace = '/safety'
    overrides = [Parameter('site', value='ucla'), Parameter('robot_type', value='khepera3'),
                 Parameter('stale_timeout_s', value=0.3), Parameter('status_rate_hz', value=10.0)]
    with node_and_probe(ros_domain, lambda context: SafetyFilterNode(
            context=context, namespace=namespace, parameter_overrides=overrides),
            lambda context: Probe(context, namespace)) as nodes:
        yield nodes


def wait_for_filtered(probe, executors):
    spin_until(executors, lambda: probe.commands
               and sorted(probe.latest()) == [0, 1, 2, 3], DISCOVERY_TIMEOUT_S + 5,
               'filtered commands for the four robots')


def test_desired_commands_come_out_filtered_and_counted(graph):
    node, probe, executors = graph
    wait_for_filtered(probe, executors)
    latest = probe.latest()
    # Pair: h = 0.2^2 - 0.15^2 = 0.0175, 2 |d| (u_0 - u_1) <= gamma h -> u_0 - u_1 <= 0.21875
    # m/s, the change shared by both (the closest velocities): 0.3 - a - a = 0.21875.
    assert latest[0] == pytest.approx((0.3 - 0.040625, 0.0))
    assert latest[1] == pytest.approx((0.040625, 0.0))
    # Wall: 3 - 0.065 - 0.02 - 2.9 = 0.015 m left, u <= gamma 0.015.
    assert latest[2] == pytest.approx((5.0 * 0.015, 0.0))
    assert latest[3] == pytest.approx((0.0, 0.3))
    spin_until(executors, lambda: probe.status and probe.status[-1].periods > 0
               and probe.status[-1].pair_interventions > 0, 5.0, 'a status with counts')
    status = probe.status[-1]
    assert status.site == 'ucla' and not status.stopped and not status.stale
    assert status.robots == 4 and status.commanded == 4
    assert status.wall_interventions > 0 and status.speed_interventions > 0
    assert status.stopped_interventions == 0 and status.stale_interventions == 0
    assert status.min_clearance_m == pytest.approx(0.2 - 0.13)


def stop_and_measure(probe, executors, request_stop):
    t0 = time.monotonic()
    request_stop()
    spin_until(executors, lambda: probe.all_zero_since(t0) is not None, STOP_DEADLINE_S,
               'zero commands for every robot after the stop')
    return probe.all_zero_since(t0) - t0


def assert_held_then_released(node, probe, executors, release):
    count = len(probe.commands)
    spin_until(executors, lambda: len(probe.commands) > count + 5, 5.0, 'commands while held')
    held = [msg for _, msg in probe.commands[count + 1:]]
    assert all(c.vx == 0.0 and c.vy == 0.0 for msg in held for c in msg.commands)
    spin_until(executors, lambda: probe.status and probe.status[-1].stopped, 5.0,
               'a status saying stopped')
    assert probe.status[-1].stopped_interventions > 0
    release()
    spin_until(executors, lambda: not node._stopped and probe.commands
               and probe.latest().get(3) == pytest.approx((0.0, 0.3)), 5.0,
               'commands resumed after the release')


def test_operator_stop_by_topic_halts_within_the_bound_and_holds(graph):
    node, probe, executors = graph
    wait_for_filtered(probe, executors)
    latency = stop_and_measure(probe, executors, lambda: probe.stop_pub.publish(Bool(data=True)))
    print(f'stop by topic: zero commands after {latency * 1000:.1f} ms')
    assert_held_then_released(node, probe, executors,
                              lambda: probe.stop_pub.publish(Bool(data=False)))


def test_operator_stop_by_service_halts_within_the_bound_and_holds(graph):
    node, probe, executors = graph
    wait_for_filtered(probe, executors)
    spin_until(executors, probe.stop_client.service_is_ready, DISCOVERY_TIMEOUT_S,
               'the safety/stop service')
    futures = []
    latency = stop_and_measure(
        probe, executors,
        lambda: futures.append(probe.stop_client.call_async(SetBool.Request(data=True))))
    print(f'stop by service: zero commands after {latency * 1000:.1f} ms')
    spin_until(executors, futures[0].done, 5.0, 'the service reply')
    assert futures[0].result().success and futures[0].result().message == 'stopped'

    def release():
        futures.append(probe.stop_client.call_async(SetBool.Request(data=False)))

    assert_held_then_released(node, probe, executors, release)
    assert futures[1].result().message == 'released'


def test_stale_states_stop_every_robot_until_fresh(graph):
    node, probe, executors = graph
    wait_for_filtered(probe, executors)
    probe.send_states = False
    t0 = time.monotonic()
    spin_until(executors, lambda: probe.all_zero_since(t0) is not None, 5.0,
               'zero commands for stale states')
    spin_until(executors, lambda: probe.status and probe.status[-1].stale, 5.0,
               'a status saying stale')
    status = probe.status[-1]
    assert list(status.stale_ids) == [0, 1, 2, 3] and status.stale_interventions > 0
    probe.send_states = True
    spin_until(executors, lambda: probe.latest().get(3) == pytest.approx((0.0, 0.3)), 5.0,
               'commands again with fresh states')
    spin_until(executors, lambda: not probe.status[-1].stale, 5.0, 'a status fresh again')


def test_an_unknown_robot_type_is_refused_at_start(ros_domain):
    with ros_context(ros_domain) as context:
        with pytest.raises((ParameterError, rclpy.exceptions.ParameterException)):
            SafetyFilterNode(context=context, namespace='/safety_bad',
                             parameter_overrides=[Parameter('robot_type', value='roomba')])


def test_a_matrix_stamped_an_hour_ahead_is_rejected_and_never_freezes_the_states(graph):
    node, probe, executors = graph
    wait_for_filtered(probe, executors)
    ahead = StateMatrix(site='ucla', ids=[0], x=[2.0], y=[2.0], vx=[0.0], vy=[0.0],
                        theta=[0.0])
    sent_ns = probe.node.get_clock().now().nanoseconds
    ahead.header.stamp.sec, ahead.header.stamp.nanosec = divmod(sent_ns + 3600 * 10**9, 10**9)
    ahead.header.frame_id = 'arena'
    # Alone on the topic: the filter reads only the newest matrix (LATEST_STATE_QOS).
    probe.send_states = False
    probe.states_pub.publish(ahead)
    spin_until(executors, lambda: node._faults.counts.get('stamp in the future') == 1, 5.0,
               'the future stamp rejected')
    probe.send_states = True
    # The good matrices after it are still taken: the held states are the probe's newest.
    spin_until(executors, lambda: node._states.stamp_ns > sent_ns
               and sorted(node._states.ids.tolist()) == [0, 1, 2, 3], 5.0, 'newer states held')
