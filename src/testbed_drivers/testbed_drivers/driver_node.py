"""The site's driver node (executable ``driver``): commands to robot actuation, with a watchdog.

Subscribes ``commands`` (CommandArray, COMMAND_QOS) and keeps the latest command per robot id
(the controller and the leader node each send only their robots); applies each command at
once, re-sends every robot's actuation at ``rate_hz`` and stops a robot whose command is older
than ``watchdog_timeout_s``. Subscribes ``states`` (STATE_QOS) for the robots' headings and,
for micro-cars, relays each car's fix as a GPS frame. Publishes ``driver/status``
(RobotStatusArray, STATUS_QOS) at ``status_rate_hz``. With ``feedback_states`` it publishes
``states`` itself, from what the robots report (fake firmware telemetry, Player odometry):
the mixed experiment's site without a tracker. Serves ``driver/reset_odometry``
(std_srvs/Trigger): resets every robot's odometry, for drivers that have it (khepera3). The
logic is in ``driver_core``; the driver implementation is chosen by name from ``registry``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from rcl_interfaces.msg import ParameterType, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
from swarm_msgs.msg import CommandArray, RobotStatus, RobotStatusArray, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix

from testbed_drivers import params
from testbed_drivers.driver_core import DriverCore, freeze_startup_objects
from swarm_msgs_py.kinematics import (BicycleLimits, DifferentialLimits, HeadingTracking,
                                        KinematicsError)
from testbed_drivers.registry import (create_driver, driver_names, DriverConfig, DriverError,
                                      OdometryReset)

# Counters whose increase is a problem worth showing in driver/status and the log.
_ERROR_COUNTERS = ('crc_errors', 'length_errors', 'truncated_frames', 'decode_errors',
                   'write_errors', 'link_losses')
_LIVE = ('watchdog_timeout_s', 'heading_timeout_s')


class DriverNode(Node):
    """Applies the site's commands to its robots through one driver implementation."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, create the driver, subscriptions, publishers and timers."""
        super().__init__('driver', **kwargs)
        self._site = params.declare_string(self, 'site', 'ucla', 'This site (CommandArray.site)')
        if not self._site:
            raise DriverError('parameter site must not be empty')
        name = params.declare_string(
            self, 'driver', 'fake', f'Driver implementation: {", ".join(driver_names())}')
        robot_ids = [int(v) for v in params.declare_array(
            self, 'robot_ids', [0], ParameterType.PARAMETER_INTEGER_ARRAY,
            'Robots served (tag ids; micro-car radio addresses 0..254)')]
        watchdog_s = params.declare_float(
            self, 'watchdog_timeout_s', 0.5,
            'A robot with no command for this long is stopped, s', 0.01, 60.0)
        heading_s = params.declare_float(
            self, 'heading_timeout_s', 0.5,
            'Oldest heading (states or robot self-report) a command may use, s', 0.01, 60.0)
        rate_hz = params.declare_float(
            self, 'rate_hz', 20.0, 'Watchdog checks and actuation re-sends per second, Hz',
            0.5, 200.0, read_only=True)
        status_hz = params.declare_float(
            self, 'status_rate_hz', 1.0, 'driver/status messages per second, Hz', 0.1, 50.0,
            read_only=True)
        self._feedback_states = params.declare_bool(
            self, 'feedback_states', False,
            "Publish states from the robots' own reports (no tracker on this site)")
        feedback_hz = params.declare_float(
            self, 'feedback_rate_hz', 20.0, 'states messages per second in feedback mode, Hz',
            0.5, 200.0, read_only=True)
        self._leader_id = params.declare_int(
            self, 'leader_id', -1, 'Leader robot id for feedback states (-1: none)', -1,
            2**31 - 1)
        self._gps_relay = params.declare_bool(
            self, 'gps_relay', True, "Relay each micro-car's fix from states over the radio")
        try:
            config = self._driver_config(robot_ids)
            self._driver = create_driver(name, config)
        except (DriverError, KinematicsError, ValueError) as error:
            raise DriverError(f'driver {name!r}: {error}') from error
        self._core = DriverCore(self._driver, robot_ids, watchdog_s, heading_s,
                                resend_period_s=1.0 / rate_hz)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._last_counters: dict[str, int] = {}
        self._rejected = 0
        self._seq = 0
        self._reported_unknown: set[int] = set()
        self._status_pub = self.create_publisher(RobotStatusArray, 'driver/status',
                                                 qos.STATUS_QOS)
        self.create_subscription(CommandArray, 'commands', self._on_commands, qos.COMMAND_QOS)
        if self._feedback_states:
            self._states_pub = self.create_publisher(StateMatrix, 'states', qos.STATE_QOS)
            self.create_timer(1.0 / feedback_hz, self._publish_feedback_states)
        else:
            self.create_subscription(StateMatrix, 'states', self._on_states, qos.STATE_QOS)
        self.create_timer(1.0 / rate_hz, self._tick)
        self.create_timer(1.0 / status_hz, self._publish_status)
        self.create_service(Trigger, 'driver/reset_odometry', self._reset_odometry)
        if (self._feedback_states and isinstance(self._driver, OdometryReset)
                and config.reset_odometry_on_connect and not config.initial_poses):
            self.get_logger().warning(
                'feedback_states with reset_odometry_on_connect and no initial_poses: each '
                "robot's odometry is reset to (0, 0, 0) where it stands, so the states put "
                'every robot at the origin; give initial_poses (arena poses) to set the '
                'odometry to, or reset_odometry_on_connect:=false')
        self._driver.connect()
        self.get_logger().info(
            f'driver {name} for site {self._site}: robots {robot_ids}, watchdog '
            f'{watchdog_s:g} s, states from '
            f'{"the robots (feedback_states)" if self._feedback_states else "the tracker"}')

    def _driver_config(self, robot_ids: list[int]) -> DriverConfig:
        port = params.declare_string(
            self, 'port', '', 'micro-car radio: serial URL (/dev/ttyUSB0, socket://h:p, '
            'rfc2217://h:p, loop://)')
        baudrate = params.declare_int(self, 'baudrate', 115200, 'Serial baud rate, bit/s',
                                      1200, 4000000)
        hosts = params.declare_array(
            self, 'hosts', [], ParameterType.PARAMETER_STRING_ARRAY,
            'khepera3: Player server host[:port] of each robot, robot_ids order')
        player_index = params.declare_int(self, 'player_index', 0,
                                          'khepera3: position2d device index', 0, 65535)
        poses = params.declare_array(
            self, 'initial_poses', [], ParameterType.PARAMETER_DOUBLE_ARRAY,
            'Start poses x, y, theta (m, m, rad) per robot, flat: fake: where the robots '
            'start (empty: a row); khepera3: what each odometry is set to on connecting')
        reset_odometry = params.declare_bool(
            self, 'reset_odometry_on_connect', True,
            'khepera3: on the first connection to each robot, set its odometry to its '
            'initial_poses entry, or reset it to (0, 0, 0) without initial_poses')
        telemetry_timeout_s = params.declare_float(
            self, 'telemetry_timeout_s', 1.0,
            'microcar: a car is connected only while its last telemetry is this fresh, s',
            0.05, 60.0, read_only=True)
        if len(poses) % 3:
            raise DriverError(f'initial_poses has {len(poses)} values, not 3 per robot')

        def limit(name: str, default: float, description: str, low: float,
                  high: float) -> float:
            return params.declare_float(self, name, default, description, low, high,
                                        read_only=True)

        bicycle = BicycleLimits(
            wheelbase_m=limit('wheelbase_m', 0.1, 'micro-car wheelbase, m', 0.01, 2.0),
            max_speed_mps=limit('max_speed_mps', 0.3, 'micro-car top speed, m/s', 0.01, 10.0),
            max_steering_rad=limit('max_steering_rad', 0.5,
                                   'micro-car steering limit either way, rad', 0.01, 1.5))
        differential = DifferentialLimits(
            axle_length_m=limit('axle_length_m', 0.0888, 'Khepera III axle length, m',
                                0.01, 2.0),
            max_wheel_speed_mps=limit('max_wheel_speed_mps', 0.3,
                                      'Khepera III wheel speed limit, m/s', 0.01, 10.0))
        tracking = HeadingTracking(
            heading_gain=limit('heading_gain', 3.0, 'Yaw rate per rad of heading error, 1/s',
                               0.01, 100.0),
            allow_reverse=params.declare_bool(self, 'allow_reverse', False,
                                              'Drive backwards to commands behind the robot'))
        return DriverConfig(
            robot_ids=tuple(robot_ids), port=port, baudrate=baudrate, hosts=tuple(hosts),
            player_index=player_index, bicycle=bicycle, differential=differential,
            tracking=tracking,
            reconnect_period_s=limit('reconnect_period_s', 0.5,
                                     'Pause between reopening attempts of a lost link, s',
                                     0.01, 60.0),
            connect_timeout_s=limit('connect_timeout_s', 1.0,
                                    'Bound on a connection attempt or a blocking write, s',
                                    0.01, 60.0),
            initial_poses=tuple(tuple(poses[k:k + 3]) for k in range(0, len(poses), 3)),
            reset_odometry_on_connect=reset_odometry, telemetry_timeout_s=telemetry_timeout_s)

    # Parameters -------------------------------------------------------------------------

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name in _LIVE and not (
                    isinstance(parameter.value, float) and parameter.value > 0.0):
                return SetParametersResult(
                    successful=False, reason=f'{parameter.name} must be a number > 0 s')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name in _LIVE:
                setattr(self._core, parameter.name, float(parameter.value))
                self.get_logger().info(f'{parameter.name} = {parameter.value} s')

    # Inputs -----------------------------------------------------------------------------

    def _on_commands(self, msg: CommandArray) -> None:
        now = time.monotonic()
        try:
            commands = command_arrays.read_msg(msg, expected_site=self._site)
        except command_arrays.MalformedCommandArray as error:
            self._rejected += 1
            self.get_logger().error(f'rejected a command array: {error}',
                                    throttle_duration_sec=5.0)
            return
        self._core.on_commands(commands.ids, commands.velocities, now)
        fresh_unknown = self._core.unknown_ids - self._reported_unknown
        if fresh_unknown:
            self._reported_unknown |= fresh_unknown
            self.get_logger().warning(
                f'commands for robots {sorted(fresh_unknown)} that this driver does not serve '
                f'(robot_ids {list(self._core.slots)}): ignored')

    def _on_states(self, msg: StateMatrix) -> None:
        now = time.monotonic()
        try:
            states = state_matrix.from_msg(msg, expected_site=self._site)
        except state_matrix.MalformedStateMatrix as error:
            self._rejected += 1
            self.get_logger().error(f'rejected a state matrix: {error}',
                                    throttle_duration_sec=5.0)
            return
        self._core.on_headings(states.ids, states.theta, now)
        if self._gps_relay:
            age_s = max(0.0, (self.get_clock().now().nanoseconds - states.stamp_ns) * 1e-9)
            self._driver.relay_fixes({
                int(robot_id): (float(p[0]), float(p[1]), float(theta), age_s)
                for robot_id, p, theta in zip(states.ids, states.positions, states.theta)})

    def _reset_odometry(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Serve driver/reset_odometry: reset every robot's odometry to (0, 0, 0).

        Blocks the node's thread until every connected robot answered, at most
        ``connect_timeout_s``.
        """
        if not isinstance(self._driver, OdometryReset):
            response.success = False
            response.message = (f'driver {self._driver.name!r} has no odometry to reset '
                                '(only khepera3 does)')
            return response
        results = self._driver.reset_odometry()
        failed = {robot_id: problem for robot_id, problem in results.items() if problem}
        done = [robot_id for robot_id, problem in results.items() if not problem]
        response.success = not failed
        response.message = '; '.join(
            ([f'odometry reset to (0, 0, 0) on robots {done}'] if done else [])
            + [f'not reset: {problem}' for problem in failed.values()])
        if failed:
            self.get_logger().error(f'driver/reset_odometry: {response.message}')
        else:
            self.get_logger().info(f'driver/reset_odometry: {response.message}')
        return response

    # Timers -----------------------------------------------------------------------------

    def _tick(self) -> None:
        self._core.tick(time.monotonic())

    def _counter_changes(self) -> str:
        counters = dict(self._driver.diagnostics())
        changes = {name: counters.get(name, 0) - self._last_counters.get(name, 0)
                   for name in _ERROR_COUNTERS if name in counters}
        self._last_counters = counters
        text = ', '.join(f'{count} {name}' for name, count in changes.items() if count > 0)
        if text:
            self.get_logger().warning(f'link problems since the last status: {text}')
            return f'since last status: {text}'
        return ''

    def _publish_status(self) -> None:
        now = time.monotonic()
        note = self._counter_changes()
        msg = RobotStatusArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.site = self._site
        names = list(self._driver.actuation_names)
        for report in self._core.reports(now):
            msg.robots.append(RobotStatus(
                id=report.robot_id, driver=self._driver.name, connected=report.connected,
                watchdog_stopped=report.watchdog_stopped,
                command_age=report.command_age_s if math.isfinite(report.command_age_s)
                else math.inf,
                command_vx=report.command_vx, command_vy=report.command_vy,
                actuation_names=names, actuation=[float(v) for v in report.actuation],
                error='; '.join(text for text in (report.error, note) if text)))
        self._status_pub.publish(msg)

    def _publish_feedback_states(self) -> None:
        now_s = time.monotonic()
        columns, oldest_s = self._core.feedback_columns(now_s, self._core.heading_timeout_s)
        if not columns['ids']:
            return  # no robot has reported yet (or none recently): nothing to claim
        leader = self._leader_id if self._leader_id in columns['ids'] else state_matrix.NO_LEADER
        # Stamped with the oldest report's arrival, in the node clock: consumers judging
        # staleness see the true age of the worst column.
        stamp_ns = self.get_clock().now().nanoseconds - round((now_s - oldest_s) * 1e9)
        states = state_matrix.SiteStates.from_columns(
            site=self._site, seq=self._seq, stamp_ns=stamp_ns, frame_id='arena',
            leader_id=leader, **columns)
        self._seq += 1
        self._states_pub.publish(state_matrix.to_msg(states))

    def destroy_node(self) -> None:
        """Stop every robot and close the links before the node goes."""
        self._core.stop_all()
        self._driver.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the driver node until shutdown."""
    rclpy.init(args=args)
    node = DriverNode()
    # Start-up objects (imports, parameters, the driver) out of the collector's way: no
    # full collection stalls a command in the middle (see freeze_startup_objects).
    freeze_startup_objects()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
