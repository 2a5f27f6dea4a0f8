"""The driver node on a live graph: commands per robot, watchdog, status, feedback states.

(Over 400 lines: one node on a live graph, its two drivers sharing every test's fixtures.)
"""

from __future__ import annotations

import contextlib
import math
import threading
import time

import pytest
import rclpy
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from swarm_msgs.msg import CommandArray, RobotCommand, RobotStatusArray, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.kinematics import HeadingTracking, PointTracking, Pose
from swarm_msgs_py.node_kit import Values
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until

from testbed_drivers.driver_node import driver_config, DriverNode, PARAMETERS
from testbed_drivers.errors import DriverConfigError, FleetError
from testbed_drivers.fake_microcar import FakeFirmware, FakeMicrocarServer
from testbed_drivers.fake_player import FakePlayerServer
from testbed_drivers.fleet_sim_node import fleet_config, PARAMETERS as FLEET_PARAMETERS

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
def contexts(ros_domain):
    with ros_context(ros_domain) as node_context, ros_context(ros_domain) as probe_context, \
            executor_for(node_context) as node_executor, \
            executor_for(probe_context) as probe_executor:
        yield (node_context, probe_context), (node_executor, probe_executor)


@contextlib.contextmanager
def serving(executors, node, probe):
    """Spin the driver node and the probe in their executors; destroy both afterwards."""
    for executor, member in zip(executors, (node, probe.node)):
        executor.add_node(member)
    try:
        yield list(executors)
    finally:
        node.destroy_node()
        probe.node.destroy_node()


@pytest.fixture
def fake_graph(request, contexts):
    ros_contexts, executors = contexts
    namespace = f'/drv_{request.node.name[:24]}'
    node, probe = make_graph(namespace, [
        Parameter('driver', value='fake'), Parameter('robot_ids', value=[1, 2, 3]),
        Parameter('watchdog_timeout_s', value=WATCHDOG_S),
        Parameter('status_rate_hz', value=5.0)], ros_contexts)
    with serving(executors, node, probe) as spun:
        yield node, probe, spun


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
        assert 0.0 <= robot.command_age < math.inf
        assert max(robot.actuation) > 0.0
    assert probe.status[-1].site == 'ucla'


def test_watchdog_stops_a_robot_within_its_timeout(fake_graph):
    node, probe, executors = fake_graph
    driver = node._driver
    spin_until(executors, lambda: driver.wheels(1) != (0.0, 0.0) and
               driver.wheels(3) != (0.0, 0.0), DISCOVERY_TIMEOUT_S + 5, 'robots 1 and 3 moving')
    probe.follower_commands = []  # the controller dies; the leader node goes on
    # Both executors spin in this thread: robot 1's last command arrived after this moment.
    stopped_since = probe.last_publish_s
    spin_until(executors, lambda: driver.wheels(1) == (0.0, 0.0), 10.0, 'the watchdog stop')
    # Not before its timeout (how much later depends on the machine's load, not checked).
    assert time.monotonic() - stopped_since >= WATCHDOG_S
    assert driver.wheels(3) != (0.0, 0.0)
    spin_until(executors, lambda: probe.status and probe.robots(probe.status[-1])[1]
               .watchdog_stopped, 10.0, 'a status showing the stop')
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
    with pytest.raises(DriverConfigError, match="unknown driver 'roomba'"):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('driver', value='roomba')])
    with pytest.raises(DriverConfigError, match='one Player host per robot'):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('driver', value='khepera3'), Parameter('robot_ids', value=[1, 2])])
    with pytest.raises(DriverConfigError, match='initial_poses has 4 values, not 3 per robot'):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0])])
    with pytest.raises(DriverConfigError, match='site must not be empty'):
        DriverNode(context=node_context, parameter_overrides=[Parameter('site', value='')])
    with pytest.raises(ParameterError, match='watchdog_timeout_s is out of its range'):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('watchdog_timeout_s', value=100.0)])
    with pytest.raises(DriverConfigError, match='relay_feedback .* needs feedback_states'):
        DriverNode(context=node_context, parameter_overrides=[
            Parameter('relay_feedback', value=True)])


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
    try:
        with serving(executors, node, probe) as spun:
            yield node, probe, spun, server
    finally:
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
    # The oldest telemetry's arrival: in the past, and recent (a generous bound, against a
    # stamp from another clock or epoch).
    assert 0.0 <= age_s <= 10.0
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
    try:
        with serving(executors, node, probe) as spun:
            yield node, probe, spun, servers
    finally:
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


@contextlib.contextmanager
def spinning_in_background(executor):
    """Spin ``executor`` in a thread of its own until the block ends."""
    done = threading.Event()

    def spin():
        while not done.is_set():
            executor.spin_once(timeout_sec=0.01)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=5.0)


@pytest.mark.parametrize('driver', ['microcar', 'khepera3'])
def test_node_built_while_commands_and_robot_reports_already_flow_fast(contexts, driver):
    """Issue 18: commands at 200 Hz and robots reporting at 200 Hz before the node exists.

    The driver's threads start while commands are already waiting and reports arrive from
    the first moment: nothing may see a half-built node or driver.
    """
    (node_context, probe_context), (node_executor, probe_executor) = contexts
    namespace = f'/early_{driver}'
    if driver == 'microcar':
        firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.0),
                                        3: Pose(1.5, 0.5, 0.0)}, watchdog_timeout_s=30.0)
        fakes = [FakeMicrocarServer(firmware, rate_hz=200.0, telemetry_hz=200.0).start()]
        overrides = [Parameter('port', value=fakes[0].url)]
        driven = lambda: all(car.drives > 0 for car in firmware.cars.values())  # noqa: E731
    else:
        fakes = [FakePlayerServer(Pose(0.5 + 0.5 * k, 0.5, 0.0), rate_hz=200.0,
                                  data_hz=200.0).start() for k in range(3)]
        overrides = [Parameter('hosts', value=[f'{s.address[0]}:{s.address[1]}' for s in fakes]),
                     Parameter('reset_odometry_on_connect', value=False)]
        driven = lambda: all(s.commands > 0 for s in fakes)  # noqa: E731
    probe = Probe(probe_context, namespace)
    probe.node.destroy_timer(probe.timer)
    probe.timer = probe.node.create_timer(0.005, probe.publish)
    probe_executor.add_node(probe.node)
    try:
        with spinning_in_background(probe_executor):
            node = DriverNode(context=node_context, namespace=namespace, parameter_overrides=[
                Parameter('site', value='ucla'), Parameter('driver', value=driver),
                Parameter('robot_ids', value=[1, 2, 3]), Parameter('feedback_states', value=True),
                Parameter('status_rate_hz', value=5.0), *overrides])
            node_executor.add_node(node)
            try:
                spin_until(node_executor, lambda: driven() and any(
                    len(m.ids) == 3 for m in probe.states) and probe.status and not any(
                    r.watchdog_stopped for r in probe.status[-1].robots),
                    DISCOVERY_TIMEOUT_S + 10, 'every robot driven, states and a status')
                assert node._rejected == 0
                assert all(r.connected and r.error == '' for r in probe.status[-1].robots)
            finally:
                node.destroy_node()
    finally:
        probe.node.destroy_node()
        for fake in fakes:
            fake.stop()


def test_tracking_point_m_chooses_the_near_identity_map_and_keeps_the_reverse_policy():
    defaults = {p.name: ([] if isinstance(p.default, Parameter.Type) else p.default)
                for p in PARAMETERS}
    heading = driver_config(Values({**defaults, 'heading_gain': 6.0}))
    assert heading.tracking == HeadingTracking(heading_gain=6.0, allow_reverse=False)
    point = driver_config(Values({**defaults, 'tracking_point_m': 0.05,
                                  'allow_reverse': True}))
    assert point.tracking == PointTracking(projection_m=0.05, allow_reverse=True)


def test_a_car_refuses_a_control_point():
    # A car cannot turn on the spot: under the near-identity map a command beside or behind
    # a stopped car would hold it still for ever.
    defaults = {p.name: ([] if isinstance(p.default, Parameter.Type) else p.default)
                for p in PARAMETERS}
    with pytest.raises(DriverConfigError, match='tracking_point_m must be 0 for driver microcar'):
        driver_config(Values({**defaults, 'driver': 'microcar', 'tracking_point_m': 0.05}))
    fleet_defaults = {p.name: ([] if isinstance(p.default, Parameter.Type) else p.default)
                      for p in FLEET_PARAMETERS}
    with pytest.raises(FleetError, match='tracking_point_m must be 0 for bicycle robots'):
        fleet_config(Values({**fleet_defaults, 'robot_profile': 'microcar',
                             'tracking_point_m': 0.05}))
    assert isinstance(fleet_config(Values({**fleet_defaults, 'robot_profile': 'khepera3',
                                           'tracking_point_m': 0.05})).tracking, PointTracking)


def _tracked_states(probe, xs):
    """Publish, every 50 ms, the tracker's states: robots 1-3 at ``xs``, y 0.5, heading 0."""
    probe.states_timer = probe.node.create_timer(0.05, lambda: probe.states_pub.publish(
        StateMatrix(site='ucla', ids=[1, 2, 3], x=list(xs), y=[0.5] * 3, vx=[0.0] * 3,
                    vy=[0.0] * 3, theta=[0.0] * 3, header=_stamped(probe.node))))


def test_microcar_reports_go_to_ground_truth_and_the_trackers_states_are_relayed(contexts):
    # The lab's loop against the fakes: the cars' reports are the synthetic camera's ground
    # truth; the states (here: the probe, playing the tracker) come back as GPS frames.
    ros_contexts, executors = contexts
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.0),
                                    3: Pose(1.5, 0.5, 0.0)}, watchdog_timeout_s=30.0)
    server = FakeMicrocarServer(firmware, transport='pty').start()
    node, probe = make_graph('/car_ground_truth', [
        Parameter('driver', value='microcar'), Parameter('robot_ids', value=[1, 2, 3]),
        Parameter('port', value=server.url), Parameter('feedback_states', value=True),
        Parameter('feedback_topic', value='ground_truth')], ros_contexts)
    ground_truth = []
    probe.node.create_subscription(StateMatrix, 'ground_truth', ground_truth.append,
                                   qos.STATE_QOS)
    _tracked_states(probe, [0.51, 1.01, 1.51])
    try:
        with serving(executors, node, probe) as spun:
            spin_until(spun, lambda: any(len(m.ids) == 3 for m in ground_truth)
                       and all(car.fixes > 0 for car in firmware.cars.values()),
                       DISCOVERY_TIMEOUT_S + 5, 'ground truth out, GPS fixes in')
            assert firmware.cars[2].last_fix.x_m == pytest.approx(1.01)
            assert list(ground_truth[-1].x) == pytest.approx([0.5, 1.0, 1.5], abs=0.05)
            # Only the probe publishes states: the driver's reports went to ground_truth.
            assert all(m.x[0] == pytest.approx(0.51) for m in probe.states)
    finally:
        server.stop()


def test_khepera3_gps_relay_sets_each_odometry_to_its_tracked_pose(contexts):
    ros_contexts, executors = contexts
    servers = [FakePlayerServer(Pose(0.5 + 0.5 * k, 0.5, 0.0)).start() for k in range(3)]
    node, probe = make_graph('/khepera_gps_relay', [
        Parameter('driver', value='khepera3'), Parameter('robot_ids', value=[1, 2, 3]),
        Parameter('hosts', value=[f'{s.address[0]}:{s.address[1]}' for s in servers]),
        Parameter('initial_poses', value=[0.5, 0.5, 0.0, 1.0, 0.5, 0.0, 1.5, 0.5, 0.0]),
        Parameter('odometry_fix_period_s', value=0.1)], ros_contexts)
    probe.follower_commands = probe.leader_commands = []  # standing robots: exact poses
    # The tracker sees each robot 2 cm further along x than its odometry says.
    _tracked_states(probe, [0.52, 1.02, 1.52])
    try:
        with serving(executors, node, probe) as spun:
            spin_until(spun, lambda: all(s.odometry().x == pytest.approx(x, abs=1e-6)
                                         for s, x in zip(servers, (0.52, 1.02, 1.52))),
                       DISCOVERY_TIMEOUT_S + 5, 'odometry set to the tracked poses')
            assert all(s.odometry_requests >= 2 for s in servers)  # on connect, then fixes
            spin_until(spun, lambda: node._driver.diagnostics()['odometry_fixes'] >= 3, 5.0,
                       'acknowledged fixes counted')
    finally:
        for server in servers:
            server.stop()


def test_microcar_relay_feedback_sends_each_car_its_reported_pose(contexts):
    # Experiment 3's micro-cars without a camera: the fakes' reports are their true poses,
    # relayed back over the radio as a perfect camera's fixes.
    ros_contexts, executors = contexts
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.3)},
                                   watchdog_timeout_s=30.0)
    server = FakeMicrocarServer(firmware, transport='pty').start()
    node, probe = make_graph('/car_relay_feedback', [
        Parameter('driver', value='microcar'), Parameter('robot_ids', value=[1, 2]),
        Parameter('port', value=server.url), Parameter('feedback_states', value=True),
        Parameter('relay_feedback', value=True)], ros_contexts)
    probe.follower_commands = probe.leader_commands = []  # standing cars: exact fixes
    try:
        with serving(executors, node, probe) as spun:
            spin_until(spun, lambda: all(car.fixes > 2 for car in firmware.cars.values()),
                       DISCOVERY_TIMEOUT_S + 5, 'GPS fixes of their own reports at both cars')
            fix = firmware.cars[2].last_fix
            assert (fix.x_m, fix.y_m, fix.theta_rad) == pytest.approx((1.0, 0.5, 0.3), abs=1e-3)
            assert 0.0 <= fix.age_s < 5.0
    finally:
        server.stop()
