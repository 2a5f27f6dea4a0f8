"""The site's driver node (executable ``driver``): commands to robot actuation, with a watchdog.

Subscribes ``commands`` (CommandArray, COMMAND_QOS) and keeps the latest command per robot id
(the controller and the leader node each send only their robots); applies each command at
once, re-sends every robot's actuation at ``rate_hz`` and stops a robot whose command is older
than ``watchdog_timeout_s``. Subscribes ``states`` (STATE_QOS) for the robots' headings and,
with ``gps_relay``, relays each robot's tracked pose to it (micro-cars: a GPS frame;
Khepera IIIs: their odometry set, SET_ODOM). Publishes ``driver/status``
(RobotStatusArray, STATUS_QOS) at ``status_rate_hz``. With ``feedback_states`` it publishes
what the robots report (fake firmware telemetry, Player odometry) on ``feedback_topic``:
``states`` on a site without a tracker (then it takes no ``states`` in), or
``ground_truth`` for the tracker's synthetic camera, whose ``states`` it then takes in as a
real camera's (the lab's loop against the fakes). With ``relay_feedback`` (feedback states on
``states``) it relays the robots' own reports back as their fixes: the fakes report their
true poses, what a perfect camera would see. Serves ``driver/reset_odometry``
(std_srvs/Trigger): resets every robot's odometry, for drivers that have it (khepera3). Logs
each robot link that starts failing, and its recovery, once (drivers with ``link_events``).
The logic is in ``driver_core``; the driver implementation is chosen by name from
``registry``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
from swarm_msgs.msg import CommandArray, RobotStatus, RobotStatusArray, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix
from swarm_msgs_py.errors import SwarmnetError
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.kinematics import (BicycleLimits, DifferentialLimits, HeadingTracking,
                                      PointTracking)
from swarm_msgs_py.node_kit import declare, Param, run, Values

from testbed_drivers.driver_core import DriverCore, freeze_startup_objects
from testbed_drivers.errors import DriverConfigError
from testbed_drivers.profiles import KHEPERA3_LIMITS, MICROCAR_LIMITS
from testbed_drivers.registry import (create_driver, DriverConfig, LinkEvent, LinkEvents,
                                      OdometryReset)

# Counters whose increase is a problem worth showing in driver/status and the log.
_ERROR_COUNTERS = ('crc_errors', 'length_errors', 'truncated_frames', 'decode_errors',
                   'write_errors', 'link_losses')
_LIVE = ('watchdog_timeout_s', 'heading_timeout_s')

PARAMETERS = (
    Param('site', 'ucla', 'This site (CommandArray.site); commands for another are rejected'),
    Param('driver', 'fake', 'Driver implementation: microcar, khepera3, fake (or a registered '
          'one)'),
    Param('robot_ids', [0], 'Robots served (tag ids; micro-car radio addresses 0..254)'),
    Param('watchdog_timeout_s', 0.5, 'A robot with no command for this long is stopped, s',
          low=0.01, high=60.0, live=True),
    Param('heading_timeout_s', 0.5,
          'Oldest heading (states or robot self-report) a command may use, s',
          low=0.01, high=60.0, live=True),
    Param('rate_hz', 20.0, 'Watchdog checks and actuation re-sends per second, Hz',
          low=0.5, high=200.0),
    Param('status_rate_hz', 1.0, 'driver/status messages per second, Hz', low=0.1, high=50.0),
    Param('feedback_states', False,
          "Publish states from the robots' own reports (no tracker on this site)"),
    Param('feedback_rate_hz', 20.0, 'states messages per second in feedback mode, Hz',
          low=0.5, high=200.0),
    Param('leader_id', -1, 'Leader robot id for feedback states (-1: none)',
          low=-1, high=2**31 - 1),
    Param('gps_relay', True, "Relay each robot's tracked pose from states: micro-cars a GPS "
          'frame over the radio, Khepera IIIs a SET_ODOM (odometry_fix_period_s)'),
    Param('feedback_topic', 'states',
          "feedback_states: the topic of the robots' reports: states (no tracker), or "
          "ground_truth (the tracker's synthetic camera renders them; states come from the "
          'tracker)', choices=('states', 'ground_truth')),
    Param('relay_feedback', False,
          "feedback_states on states: relay the robots' own reports back to them as fixes "
          '(fakes, whose reports are their true poses)'),
    Param('odometry_fix_period_s', 0.5,
          "khepera3: the GPS relay corrects each robot's odometry at most this often, s",
          low=0.05, high=60.0),
    Param('port', '', 'microcar: radio serial URL (/dev/ttyUSB0, socket://h:p, rfc2217://h:p, '
          'loop://, a pty)'),
    Param('baudrate', 115200, 'microcar: serial baud rate, bit/s', low=1200, high=4000000),
    Param('telemetry_timeout_s', 1.0,
          'microcar: a car is connected only while its last telemetry is this fresh, s',
          low=0.05, high=60.0),
    # Kinematic defaults: the microcar and khepera3 profiles (testbed_drivers.profiles).
    Param('wheelbase_m', MICROCAR_LIMITS.wheelbase_m, 'microcar: wheelbase, m',
          low=0.01, high=2.0),
    Param('max_speed_mps', MICROCAR_LIMITS.max_speed_mps, 'microcar: top speed, m/s',
          low=0.01, high=10.0),
    Param('max_steering_rad', MICROCAR_LIMITS.max_steering_rad,
          'microcar: steering limit either way, rad',
          low=0.01, high=1.5),
    Param('hosts', Parameter.Type.STRING_ARRAY,
          'khepera3: Player server host[:port] of each robot, robot_ids order'),
    Param('player_index', 0, 'khepera3: position2d device index', low=0, high=65535),
    Param('axle_length_m', KHEPERA3_LIMITS.axle_length_m, 'khepera3: axle length, m',
          low=0.01, high=2.0),
    Param('max_wheel_speed_mps', KHEPERA3_LIMITS.max_wheel_speed_mps,
          'khepera3: wheel speed limit, m/s', low=0.01, high=10.0),
    Param('reset_odometry_on_connect', True,
          'khepera3: on the first connection to each robot, set its odometry to its '
          'initial_poses entry, or reset it to (0, 0, 0) without initial_poses'),
    Param('initial_poses', Parameter.Type.DOUBLE_ARRAY,
          'Start poses x, y, theta (m, m, rad) per robot, flat: fake: where the robots '
          'start (empty: a row); khepera3: what each odometry is set to on connecting'),
    Param('heading_gain', 3.0, 'Yaw rate per rad of heading error, 1/s', low=0.01, high=100.0),
    Param('tracking_point_m', 0.0,
          'Steer the point this far ahead of each centre onto the command (near-identity '
          "map; the controller's control_point_m), m; 0: turn the heading at heading_gain",
          low=0.0, high=0.5),
    Param('allow_reverse', False, 'Drive backwards to commands behind the robot'),
    Param('reconnect_period_s', 0.5, 'Pause between reopening attempts of a lost link, s',
          low=0.01, high=60.0),
    Param('connect_timeout_s', 1.0, 'Bound on a connection attempt or a blocking write, s',
          low=0.01, high=60.0),
)


def driver_config(values: Values) -> DriverConfig:
    """Return the driver's configuration from the declared parameters.

    Raises:
        DriverConfigError: ``initial_poses`` not 3 values per robot; a limit that cannot
            describe a robot (the message names it).

    """
    poses = values.initial_poses
    if values.tracking_point_m > 0.0 and values.driver == 'microcar':
        # A car cannot turn on the spot: the near-identity map asks a stopped car to turn
        # (a command beside or behind it) and it never moves.
        raise DriverConfigError('tracking_point_m must be 0 for driver microcar: a car-like '
                                'robot follows the heading law (heading_gain)')
    if len(poses) % 3:
        raise DriverConfigError(f'initial_poses has {len(poses)} values, not 3 per robot')
    try:
        return DriverConfig(
            robot_ids=tuple(values.robot_ids), port=values.port, baudrate=values.baudrate,
            hosts=tuple(values.hosts), player_index=values.player_index,
            bicycle=BicycleLimits(wheelbase_m=values.wheelbase_m,
                                  max_speed_mps=values.max_speed_mps,
                                  max_steering_rad=values.max_steering_rad),
            differential=DifferentialLimits(axle_length_m=values.axle_length_m,
                                            max_wheel_speed_mps=values.max_wheel_speed_mps),
            tracking=(PointTracking(projection_m=values.tracking_point_m,
                                    allow_reverse=values.allow_reverse)
                      if values.tracking_point_m > 0.0
                      else HeadingTracking(heading_gain=values.heading_gain,
                                           allow_reverse=values.allow_reverse)),
            reconnect_period_s=values.reconnect_period_s,
            connect_timeout_s=values.connect_timeout_s,
            initial_poses=tuple(tuple(poses[k:k + 3]) for k in range(0, len(poses), 3)),
            reset_odometry_on_connect=values.reset_odometry_on_connect,
            telemetry_timeout_s=values.telemetry_timeout_s,
            odometry_fix_period_s=values.odometry_fix_period_s)
    except SwarmnetError as error:
        raise DriverConfigError(str(error)) from error


def _no_link_events() -> list[LinkEvent]:
    return []


class DriverNode(Node):
    """Applies the site's commands to its robots through one driver implementation."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, build the driver and its core, then start serving.

        Everything is built before anything can call back: subscriptions, timers and the
        service come after the state they use, and the driver's threads start last.
        """
        super().__init__('driver', **kwargs)
        values = declare(self, PARAMETERS)
        if not values.site:
            raise DriverConfigError('parameter site must not be empty')
        self._site = values.site
        try:
            config = driver_config(values)
            self._driver = create_driver(values.driver, config)
        except SwarmnetError as error:
            raise DriverConfigError(f'driver {values.driver!r}: {error}') from error
        self._core = DriverCore(self._driver, values.robot_ids, values.watchdog_timeout_s,
                                values.heading_timeout_s,
                                resend_period_s=1.0 / values.rate_hz)
        self._link_events = (self._driver.link_events if isinstance(self._driver, LinkEvents)
                             else _no_link_events)
        self._feedback_states = values.feedback_states
        # Tracked states come in unless the node publishes states itself.
        takes_states = not (values.feedback_states and values.feedback_topic == 'states')
        self._leader_id = values.leader_id
        self._gps_relay = values.gps_relay and takes_states
        if values.relay_feedback and takes_states:
            raise DriverConfigError(
                "relay_feedback relays the robots' own reports, published as states: it "
                'needs feedback_states:=true and feedback_topic:=states')
        self._relay_feedback = values.relay_feedback
        if values.gps_relay and not takes_states and not values.relay_feedback:
            self.get_logger().info(
                'gps_relay: no tracked poses to relay (feedback_states publishes states '
                "from the robots' own reports; feedback_topic:=ground_truth with a tracker "
                'relays its states)')
        self._last_counters: dict[str, int] = {}
        self._rejected = 0
        # Rejected inputs, per topic and cause: a line when each starts and when it ends.
        self._faults = FaultLog()
        self._seq = 0
        self._reported_unknown: set[int] = set()
        self._status_pub = self.create_publisher(RobotStatusArray, 'driver/status',
                                                 qos.STATUS_QOS)
        self._states_pub = (self.create_publisher(StateMatrix, values.feedback_topic,
                                                  qos.STATE_QOS)
                            if self._feedback_states else None)
        if (self._feedback_states and isinstance(self._driver, OdometryReset)
                and config.reset_odometry_on_connect and not config.initial_poses):
            self.get_logger().warning(
                'feedback_states with reset_odometry_on_connect and no initial_poses: each '
                "robot's odometry is reset to (0, 0, 0) where it stands, so the states put "
                'every robot at the origin; give initial_poses (arena poses) to set the '
                'odometry to, or reset_odometry_on_connect:=false')

        # What may call back, now that the state it uses exists.
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.create_subscription(CommandArray, 'commands', self._on_commands, qos.COMMAND_QOS)
        if self._feedback_states:
            self.create_timer(1.0 / values.feedback_rate_hz, self._publish_feedback_states)
        if takes_states:
            self.create_subscription(StateMatrix, 'states', self._on_states, qos.STATE_QOS)
        self.create_timer(1.0 / values.rate_hz, self._tick)
        self.create_timer(1.0 / values.status_rate_hz, self._publish_status)
        self.create_service(Trigger, 'driver/reset_odometry', self._reset_odometry)
        self.get_logger().info(
            f'driver {values.driver} for site {self._site}: robots {values.robot_ids}, '
            f'watchdog {values.watchdog_timeout_s:g} s, states from '
            f'{"the tracker" if takes_states else "the robots (feedback_states)"}'
            f'{", GPS relay on" if self._gps_relay else ""}'
            f'{", GPS relay of their own reports" if self._relay_feedback else ""}')
        self._driver.connect()  # the driver's threads: last
        # Start-up objects (imports, parameters, the driver) out of the collector's way: no
        # full collection stalls a command in the middle (see freeze_startup_objects).
        freeze_startup_objects()

    # Parameters -------------------------------------------------------------------------

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        # The descriptors' ranges have been checked: every live value here is valid.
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
            log_events(self.get_logger(), [self._faults.occurred(
                'commands', f'malformed {error.field}', f'rejected a command array: {error}')])
            return
        log_events(self.get_logger(), self._faults.resolved('commands'))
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
            log_events(self.get_logger(), [self._faults.occurred(
                'states', f'malformed {error.field}', f'rejected a state matrix: {error}')])
            return
        log_events(self.get_logger(), self._faults.resolved('states'))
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
        for event in self._link_events():
            if event.failing:
                self.get_logger().warning(event.text)
            else:
                self.get_logger().info(event.text)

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
        log_events(self.get_logger(), self._faults.expire())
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
        if self._relay_feedback:
            age_s = now_s - oldest_s
            self._driver.relay_fixes({
                int(robot_id): (x, y, theta, age_s) for robot_id, x, y, theta in zip(
                    columns['ids'], columns['x'], columns['y'], columns['theta'])})

    def destroy_node(self) -> None:
        """Stop every robot and close the links before the node goes."""
        self._core.stop_all()
        self._driver.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the driver node until shutdown (start-up errors: one log line, exit status 1)."""
    run(DriverNode, args)


if __name__ == '__main__':
    main()
