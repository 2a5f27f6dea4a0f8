"""The driver node on a live graph: commands per robot, watchdog, status, feedback states."""

from __future__ import annotations

import math
import time

import pytest
import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from swarm_msgs.msg import CommandArray, RobotCommand, RobotStatusArray, StateMatrix
from swarm_msgs_py import qos
from swarm_testing.ros import (DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until,
                                   test_domain_id)

from testbed_drivers.driver_node import DriverNode
from testbed_drivers.fake_microcar import FakeFirmware, FakeMicrocarServer
from testbed_drivers.fake_player import FakePlayerServer
from swarm_msgs_py.kinematics import Pose
from testbed_drivers.registry import DriverError

DOMAIN_OFFSET = 5
WATCHDOG_S = 0.3


def command_array(site, commands):
    msg = CommandArray(site=site)
    msg.header.frame_id = 'arena'
    msg.commands = [RobotCommand(id=k, vx=vx, vy=vy, speed=math.hypot(vx, vy),
                                 heading=math.atan2(vy, vx)) for k, vx, vy in commands]
    return msg


class Probe:
    """Plays the controller, the leader node and the tracker; records the driver's outputs."""

    def __init__(self, context, namespace):
        self.node = rclpy.create_node('probe', context=context, namespace=namespace)
        self.commands_pub = self.node.create_publisher(CommandArray, 'commands',
                                                       qos.COMMAND_QOS)
        self.states_pub = self.node.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
        self.status: list[RobotStatusArray] = []
        self.states: list[StateMatrix] = []
        self.node.create_subscription(RobotStatusArray, 'driver/status', self.status.append,
                                      qos.STATUS_QOS)
        self.node.create_subscription(StateMatrix, 'states', self.states.append,
                                      qos.STATE_QOS)
        self.follower_commands = [(1, 0.1, 0.0), (2, 0.1, 0.05)]
        self.leader_commands = [(3, 0.05, 0.0)]
        self.last_publish_s = -math.inf
        self.timer = self.node.create_timer(0.05, self.publish)

    def publish(self):
        if self.follower_commands:
            self.commands_pub.publish(command_array('ucla', self.follower_commands))
            self.last_publish_s = time.monotonic()
        if self.leader_commands:
            self.commands_pub.publish(command_array('ucla', self.leader_commands))
            self.last_publish_s = time.monotonic()

    def robots(self, status):
        return {robot.id: robot for robot in status.robots}


def make_graph(namespace, overrides, ros_contexts):
    node_context, probe_context = ros_contexts
    node = DriverNode(context=node_context, namespace=namespace,
                      parameter_overrides=[Parameter('site', value='ucla'), *overrides])
    probe = Probe(probe_context, namespace)
    return node, probe


@pytest.fixture
def contexts():
    domain = test_domain_id(DOMAIN_OFFSET)
    with ros_context(domain) as node_context, ros_context(domain) as probe_context, \
            executor_for(node_context) as node_executor, \
            executor_for(probe_context) as probe_executor:
        yield (node_context, probe_context), (node_executor, probe_executor)


@pytest.fixture
def fake_graph(request, contexts):
    ros_contexts, executors = contexts
    namespace = f'/drv_{request.node.name[:24]}'
    node, probe = make_graph(namespace, [
        Parameter('driver', value='fake'), Parameter('robot_ids', value=[1, 2, 3]),
        Parameter('watchdog_timeout_s', value=WATCHDOG_S),
        Parameter('status_rate_hz', value=5.0)], ros_contexts)
    for executor, member in zip(executors, (node, probe.node)):
        executor.add_node(member)
    try:
        yield node, probe, list(executors)
    finally:
        node.destroy_node()
        probe.node.destroy_node()


def test_commands_from_two_publishers_drive_every_robot_and_status_says_so(fake_graph):
    node, probe, executors = fake_graph

    def all_driven():
        if not probe.status:
            return False
        robots = probe.robots(probe.status[-1])
        return len(robots) == 3 and not any(r.watchdog_stopped for r in robots.values())

    spin_until(executors, all_driven, DISCOVERY_TIMEOUT_S + 5, 'a status with 3 driven robots')
    robots = probe.robots(probe.status[-1])
    assert robots[3].command_vx == pytest.approx(0.05)  # the leader node's command
    assert robots[2].command_vy == pytest.approx(0.05)
    for robot in robots.values():
        assert robot.driver == 'fake' and robot.connected and robot.error == ''
        assert list(robot.actuation_names) == ['left_mps', 'right_mps']
        assert robot.command_age < 0.5
        assert max(robot.actuation) > 0.0
    assert probe.status[-1].site == 'ucla'


def test_watchdog_stops_a_robot_within_its_timeout(fake_graph):
    node, probe, executors = fake_graph
    driver = node._driver
    spin_until(executors, lambda: driver.wheels(1) != (0.0, 0.0) and
               driver.wheels(3) != (0.0, 0.0), DISCOVERY_TIMEOUT_S + 5, 'robots 1 and 3 moving')
    probe.follower_commands = []  # the controller dies; the leader node goes on
    stopped_since = probe.last_publish_s
    spin_until(executors, lambda: driver.wheels(1) == (0.0, 0.0), 5.0, 'the watchdog stop')
    elapsed = time.monotonic() - stopped_since
    assert WATCHDOG_S - 0.06 <= elapsed <= WATCHDOG_S + 0.5
    assert driver.wheels(3) != (0.0, 0.0)
    spin_until(executors, lambda: probe.status and probe.robots(probe.status[-1])[1]
               .watchdog_stopped, 5.0, 'a status showing the stop')
    assert not probe.robots(probe.status[-1])[3].watchdog_stopped


def test_foreign_and_malformed_commands_are_rejected_and_service_goes_on(fake_graph):
    node, probe, executors = fake_graph
    probe.leader_commands = []
    probe.follower_commands = [(1, 0.1, 0.0)]
    spin_until(executors, lambda: node._driver.wheels(1) != (0.0, 0.0),
               DISCOVERY_TIMEOUT_S + 5, 'robot 1 moving')
    probe.commands_pub.publish(command_array('uc', [(2, 0.1, 0.0)]))
    probe.commands_pub.publish(command_array('ucla', [(2, math.nan, 0.0)]))
    probe.commands_pub.publish(command_array('ucla', [(2, 0.1, 0.0), (2, 0.2, 0.0)]))
    probe.commands_pub.publish(command_array('ucla', [(42, 0.1, 0.0)]))
    spin_until(executors, lambda: node._rejected >= 3 and 42 in node._core.unknown_ids, 5.0,
               'the bad commands to be rejected')
    assert node._driver.wheels(2) == (0.0, 0.0)
    assert node._driver.wheels(1) != (0.0, 0.0)


def call_trigger(executors, node, name):
    client = node.create_client(Trigger, name)
    spin_until(executors, client.service_is_ready, DISCOVERY_TIMEOUT_S + 5, f'service {name}')
    future = client.call_async(Trigger.Request())
    spin_until(executors, future.done, 10.0, f'the reply of {name}')
    return future.result()


def test_reset_odometry_without_odometry_says_so(fake_graph):
    node, probe, executors = fake_graph
    reply = call_trigger(executors, probe.node, 'driver/reset_odometry')
    assert not reply.success
    assert reply.message == "driver 'fake' has no odometry to reset (only khepera3 does)"


def test_watchdog_timeout_is_live_and_validated(fake_graph):
    node, probe, executors = fake_graph
    result = node.set_parameters([Parameter('watchdog_timeout_s', value=0.2)])[0]
    assert result.successful and node._core.watchdog_timeout_s == 0.2
    result = node.set_parameters([Parameter('watchdog_timeout_s', value=-1.0)])[0]
    assert not result.successful and node._core.watchdog_timeout_s == 0.2
    result = node.set_parameters([Parameter('driver', value='microcar')])[0]
    assert not result.successful  # read-only


def test_unknown_driver_or_bad_parameters_fail_with_a_clear_error(contexts):
    (node_context, _), _ = contexts
    with pytest.raises(DriverError, match="unknown driver 'roomba'"):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('driver', value='roomba')])
    with pytest.raises(DriverError, match='one Player host per robot'):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('driver', value='khepera3'), Parameter('robot_ids', value=[1, 2])])
    with pytest.raises(InvalidParameterValueException):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('watchdog_timeout_s', value=100.0)])


@pytest.fixture
def microcar_graph(request, contexts):
    ros_contexts, executors = contexts
    namespace = f'/car_{request.node.name[:24]}'
    feedback = 'feedback' in request.node.name
    # The firmware's own watchdog is long: a stop seen here comes from the driver node.
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.0),
                                    3: Pose(1.5, 0.5, 0.0)}, watchdog_timeout_s=30.0)
    server = FakeMicrocarServer(firmware, transport='pty').start()
    node, probe = make_graph(namespace, [
        Parameter('driver', value='microcar'), Parameter('robot_ids', value=[1, 2, 3]),
        Parameter('port', value=server.url), Parameter('watchdog_timeout_s', value=WATCHDOG_S),
        Parameter('feedback_states', value=feedback), Parameter('leader_id', value=3),
        Parameter('telemetry_timeout_s', value=0.4), Parameter('status_rate_hz', value=5.0)],
        ros_contexts)
    for executor, member in zip(executors, (node, probe.node)):
        executor.add_node(member)
    try:
        yield node, probe, list(executors), server
    finally:
        node.destroy_node()
        probe.node.destroy_node()
        server.stop()


def test_microcar_gps_relay_commands_and_watchdog_through_the_node(microcar_graph):
    node, probe, executors, server = microcar_graph
    cars = server.firmware.cars
    probe.states_timer = probe.node.create_timer(0.05, lambda: probe.states_pub.publish(
        StateMatrix(site='ucla', ids=[1, 2, 3], x=[0.5, 1.0, 1.5], y=[0.5, 0.5, 0.5],
                    vx=[0.0] * 3, vy=[0.0] * 3, theta=[0.0, 0.0, 0.0],
                    header=_stamped(probe.node))))
    spin_until(executors, lambda: all(car.fixes > 0 and car.drives > 0 for car in cars.values()),
               DISCOVERY_TIMEOUT_S + 5, 'GPS fixes and drive frames at every car')
    assert cars[2].last_fix.x_m == pytest.approx(1.0)
    assert cars[1].target_speed == pytest.approx(0.1, abs=2e-3)
    assert cars[2].target_steering > 0.0  # command to the left of its heading
    stops_before = cars[1].stops
    probe.follower_commands = []
    spin_until(executors, lambda: cars[1].stops > stops_before and cars[1].target_speed == 0.0,
               5.0, 'STOP frames for car 1 from the driver watchdog')
    assert cars[3].target_speed > 0.0


def test_microcar_feedback_states_come_from_telemetry(microcar_graph):
    node, probe, executors, server = microcar_graph
    spin_until(executors, lambda: any(len(m.ids) == 3 for m in probe.states),
               DISCOVERY_TIMEOUT_S + 5, "states built from the cars' telemetry")
    message = next(m for m in probe.states if len(m.ids) == 3)
    age_s = (probe.node.get_clock().now().nanoseconds
             - (message.header.stamp.sec * 10**9 + message.header.stamp.nanosec)) * 1e-9
    assert 0.0 <= age_s <= 0.5 + 1.0  # the oldest telemetry's arrival, not "now"
    assert message.site == 'ucla' and message.leader_id == 3
    assert list(message.ids) == [1, 2, 3]
    assert list(message.x) == pytest.approx([0.5, 1.0, 1.5], abs=0.05)
    seqs = [m.seq for m in probe.states]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # With no tracker, the telemetry's headings let the commands through to the cars.
    spin_until(executors, lambda: server.firmware.cars[1].drives > 0, 5.0, 'drive frames')
    assert server.firmware.cars[1].fixes == 0  # no GPS relay of our own states


def test_microcar_status_names_a_silent_car(microcar_graph):
    node, probe, executors, server = microcar_graph

    def connected(status):
        return {robot.id: robot.connected for robot in status.robots}

    spin_until(executors, lambda: probe.status and all(connected(probe.status[-1]).values()),
               DISCOVERY_TIMEOUT_S + 5, 'a status with every car connected')
    server.firmware.silent.add(2)  # car 2's radio dies; the port stays open
    spin_until(executors, lambda: not connected(probe.status[-1])[2], 5.0,
               'a status with car 2 disconnected')
    robots = probe.robots(probe.status[-1])
    assert robots[1].connected and robots[3].connected
    assert 'car 2 silent for ' in robots[2].error
    assert 'telemetry_timeout_s = 0.4 s' in robots[2].error
    assert 'silent' not in robots[1].error + robots[3].error
    assert node.get_parameter('telemetry_timeout_s').value == 0.4
    assert not node.set_parameters([Parameter('telemetry_timeout_s', value=2.0)])[0].successful


def _stamped(node):
    return Header(stamp=node.get_clock().now().to_msg(), frame_id='arena')


@pytest.fixture
def khepera_graph(request, contexts):
    ros_contexts, executors = contexts
    servers = [FakePlayerServer(Pose(0.5 + 0.5 * k, 0.5, 0.0)).start() for k in range(3)]
    hosts = [f'{s.address[0]}:{s.address[1]}' for s in servers]
    # The odometry is set to the arena poses on connecting, so feedback states are arena-framed.
    node, probe = make_graph(f'/khepera_{request.node.name[:20]}', [
        Parameter('driver', value='khepera3'), Parameter('robot_ids', value=[1, 2, 3]),
        Parameter('hosts', value=hosts), Parameter('watchdog_timeout_s', value=WATCHDOG_S),
        Parameter('feedback_states', value=True),
        Parameter('initial_poses', value=[0.5, 0.5, 0.0, 1.0, 0.5, 0.0, 1.5, 0.5, 0.0])],
        ros_contexts)
    for executor, member in zip(executors, (node, probe.node)):
        executor.add_node(member)
    try:
        yield node, probe, list(executors), servers
    finally:
        node.destroy_node()
        probe.node.destroy_node()
        for server in servers:
            server.stop()


def test_khepera3_through_the_node_drives_odometry_and_stops_on_watchdog(khepera_graph):
    node, probe, executors, servers = khepera_graph
    spin_until(executors, lambda: any(len(m.ids) == 3 for m in probe.states)
               and all(s.target_wheels != (0.0, 0.0) for s in servers),
               DISCOVERY_TIMEOUT_S + 5, 'odometry states and wheels turning on all three')
    assert [s.odometry_requests for s in servers] == [1, 1, 1]
    spin_until(executors, lambda: probe.states[-1].x[0] > 0.52, 5.0, 'robot 1 moving')
    probe.follower_commands = []
    spin_until(executors, lambda: servers[0].target_wheels == (0.0, 0.0)
               and servers[1].target_wheels == (0.0, 0.0), 5.0, 'the watchdog stop')
    assert servers[2].target_wheels != (0.0, 0.0)  # the leader's commands go on


def test_khepera3_reset_odometry_service_zeroes_every_robot(khepera_graph):
    node, probe, executors, servers = khepera_graph
    probe.follower_commands = probe.leader_commands = []  # standing robots: exact zeros
    assert node.get_parameter('reset_odometry_on_connect').value is True
    assert not node.set_parameters(
        [Parameter('reset_odometry_on_connect', value=False)])[0].successful  # read-only
    spin_until(executors, lambda: any(len(m.ids) == 3 for m in probe.states),
               DISCOVERY_TIMEOUT_S + 5, 'arena-framed odometry states')
    assert list(probe.states[-1].x) == pytest.approx([0.5, 1.0, 1.5], abs=1e-6)
    reply = call_trigger(executors, probe.node, 'driver/reset_odometry')
    assert reply.success, reply.message
    assert reply.message == 'odometry reset to (0, 0, 0) on robots [1, 2, 3]'
    assert [s.odometry_requests for s in servers] == [2, 2, 2]
    count = len(probe.states)
    spin_until(executors, lambda: any(len(m.ids) == 3 for m in probe.states[count:]), 5.0,
               'states after the reset')
    after = next(m for m in probe.states[count:] if len(m.ids) == 3)
    assert list(after.x) + list(after.y) == pytest.approx([0.0] * 6, abs=1e-6)
    servers[1].stop()
    spin_until(executors, lambda: not node._driver.link(2).connected, 5.0, 'robot 2 lost')
    reply = call_trigger(executors, probe.node, 'driver/reset_odometry')
    assert not reply.success
    assert reply.message.startswith('odometry reset to (0, 0, 0) on robots [1, 3]; '
                                    'not reset: robot 2 is not connected')
