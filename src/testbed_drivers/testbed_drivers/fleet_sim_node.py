"""The virtual testbed node (executable ``fleet_sim``): simulated robots that obey ``commands``.

Subscribes ``commands`` (CommandArray, COMMAND_QOS), steps the fleet (``fleet.Fleet``) at
``rate_hz`` on the node clock and publishes, per step, a StateMatrix stamped with the step's
simulation time: on ``states`` (default ``publish_topic_mode``: it stands in for the
tracker, with the configured measurement noise) or on ``ground_truth`` (true poses, no
noise: the tracker's synthetic camera renders them and the tracker publishes ``states``).
The robots are of one profile (``robot_profile``, ``profiles.PROFILES``); their body
contacts go out on ``fleet_sim/contacts`` (DiagnosticArray) at ``contacts_rate_hz``, and
each contact episode that starts is logged (one line per pair at most every 10 s).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_msgs.msg import CommandArray, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix
from swarm_msgs_py.errors import KinematicsError
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.kinematics import HeadingTracking, PointTracking, Pose
from swarm_msgs_py.node_kit import declare, Param, run, Values

from testbed_drivers.contact_report import contacts_message, CONTACTS_TOPIC
from testbed_drivers.contacts import ContactEvents, report_contacts
from testbed_drivers.errors import FleetError
from testbed_drivers.fleet import Fleet, FleetConfig, random_poses
from testbed_drivers.profiles import customised, KINEMATICS, limit_names, profile, PROFILE_NAMES

_MODES = ('states', 'ground_truth')
_LIVE = ('command_latency_s', 'position_noise_m', 'heading_noise_rad', 'velocity_noise_mps',
         'watchdog_timeout_s')

PARAMETERS = (
    Param('site', 'ucla', 'This site (StateMatrix.site)'),
    Param('robot_ids', [0, 1, 2, 3], 'Simulated robot ids'),
    Param('leader_id', -1, 'Which simulated robot is the leader (-1: none)',
          low=-1, high=2**31 - 1),
    Param('rate_hz', 20.0, 'Simulation steps per second, Hz', low=1.0, high=1000.0),
    Param('publish_topic_mode', 'states',
          'states: publish noisy states (stand-in tracker); ground_truth: true poses on '
          "ground_truth for the tracker's synthetic camera", choices=_MODES),
    Param('seed', 0, 'Random seed (initial poses, noise)', low=0, high=2**31 - 1),
    Param('robot_profile', 'ideal',
          "Every robot's kinematics, limits and body (testbed_drivers.profiles)",
          choices=PROFILE_NAMES),
    Param('kinematics', '', "Robot kinematics; '': the profile's", choices=('', *KINEMATICS)),
    Param('arena_min', [0.0, 0.0], 'Arena lower-left corner [x, y], m'),
    Param('arena_max', [3.0, 2.0], 'Arena upper-right corner [x, y], m'),
    Param('robot_radius_m', 0.0,
          "A round body of this radius instead of the profile's footprint, m; 0: the profile's",
          low=0.0, high=1.0),
    Param('separate_bodies', True,
          'Push overlapping bodies apart (false: they pass through; contacts are counted '
          'either way)'),
    Param('contacts_rate_hz', 2.0, 'fleet_sim/contacts publications per second, Hz',
          low=0.1, high=50.0),
    # Limits: 0 = the profile's value. Each applies to the kinematics that has it.
    Param('max_speed_mps', 0.0, "unicycle, bicycle: top speed, m/s; 0: the profile's",
          low=0.0, high=10.0),
    Param('max_accel_mps2', 0.0,
          "Largest acceleration (differential: of each wheel), m/s^2; 0: the profile's",
          low=0.0, high=100.0),
    Param('max_turn_rate_rps', 0.0, "unicycle: largest yaw rate, rad/s; 0: the profile's",
          low=0.0, high=100.0),
    Param('wheelbase_m', 0.0, "bicycle: wheelbase, m; 0: the profile's", low=0.0, high=2.0),
    Param('max_steering_rad', 0.0,
          "bicycle: steering limit either way, rad; 0: the profile's", low=0.0, high=1.5),
    Param('max_steering_rate_rps', 0.0,
          "bicycle: steering servo slew rate, rad/s; 0: the profile's", low=0.0, high=100.0),
    Param('axle_length_m', 0.0, "differential: axle length, m; 0: the profile's",
          low=0.0, high=2.0),
    Param('max_wheel_speed_mps', 0.0,
          "differential: wheel speed limit, m/s; 0: the profile's", low=0.0, high=10.0),
    Param('heading_gain', 3.0, 'Yaw rate per rad of heading error, 1/s', low=0.01, high=100.0),
    Param('tracking_point_m', 0.0,
          'Steer the point this far ahead of each centre onto the command (near-identity '
          "map, reversing allowed; the controller's control_point_m), m; 0: turn the "
          'heading at heading_gain', low=0.0, high=0.5),
    Param('command_latency_s', 0.0, 'Delay before a command takes effect, s',
          low=0.0, high=5.0, live=True),
    Param('watchdog_timeout_s', 0.5, 'A robot with no command this fresh stops, s',
          low=0.01, high=60.0, live=True),
    Param('position_noise_m', 0.0, 'Std. dev. of reported positions, m',
          low=0.0, high=1.0, live=True),
    Param('heading_noise_rad', 0.0, 'Std. dev. of reported headings, rad',
          low=0.0, high=1.0, live=True),
    Param('velocity_noise_mps', 0.0, 'Std. dev. of reported velocities, m/s',
          low=0.0, high=1.0, live=True),
    Param('initial_poses', Parameter.Type.DOUBLE_ARRAY,
          'Start poses x, y, theta (m, m, rad) per robot, flat; empty: random (seed)'),
    Param('spawn_min', Parameter.Type.DOUBLE_ARRAY,
          'Random start area lower-left [x, y], m; empty: the arena'),
    Param('spawn_max', Parameter.Type.DOUBLE_ARRAY,
          'Random start area upper-right [x, y], m; empty: the arena'),
    Param('min_separation_m', 0.15,
          'Smallest distance between random start poses (at least two body reaches), m',
          low=0.0, high=10.0),
)


def _corner(values: Values, name: str) -> tuple[float, float]:
    corner = values[name]
    if len(corner) != 2:
        raise FleetError(f'{name} must be [x, y], got {list(corner)}')
    return float(corner[0]), float(corner[1])


_LIMIT_PARAMETERS = ('max_speed_mps', 'max_accel_mps2', 'max_turn_rate_rps', 'wheelbase_m',
                     'max_steering_rad', 'max_steering_rate_rps', 'axle_length_m',
                     'max_wheel_speed_mps')
_CONTACT_LOG_PERIOD_S = 10.0


def fleet_config(values: Values) -> FleetConfig:
    """Return the fleet's configuration from the declared parameters (FleetError if bad)."""
    robot = customised(profile(values.robot_profile), values.kinematics,
                       {name: values[name] for name in _LIMIT_PARAMETERS},
                       values.robot_radius_m)
    if values.tracking_point_m > 0.0 and robot.kinematics == 'bicycle':
        raise FleetError('tracking_point_m must be 0 for bicycle robots: a car-like robot '
                         'cannot turn on the spot, so it follows the heading law')
    try:
        return FleetConfig(
            profile=robot,
            tracking=(PointTracking(projection_m=values.tracking_point_m)
                      if values.tracking_point_m > 0.0
                      else HeadingTracking(heading_gain=values.heading_gain)),
            command_latency_s=values.command_latency_s,
            watchdog_timeout_s=values.watchdog_timeout_s,
            position_noise_m=values.position_noise_m,
            heading_noise_rad=values.heading_noise_rad,
            velocity_noise_mps=values.velocity_noise_mps,
            arena_min=_corner(values, 'arena_min'), arena_max=_corner(values, 'arena_max'),
            separate_bodies=values.separate_bodies)
    except KinematicsError as error:
        raise FleetError(str(error)) from error


def ignored_limits(values: Values, config: FleetConfig) -> list[str]:
    """Return the limit parameters set (non-zero) that the fleet's kinematics does not have."""
    own = limit_names(config.kinematics)
    return [name for name in _LIMIT_PARAMETERS if values[name] and name not in own]


def initial_poses(values: Values, config: FleetConfig) -> dict[int, Pose]:
    """Return each robot's start pose: ``initial_poses``, or random ones (``seed``)."""
    robot_ids, flat = values.robot_ids, values.initial_poses
    if flat:
        if len(flat) != 3 * len(robot_ids):
            raise FleetError(f'initial_poses has {len(flat)} values for {len(robot_ids)} '
                             'robots (3 each)')
        return {robot_id: Pose(*flat[3 * k:3 * k + 3]) for k, robot_id in enumerate(robot_ids)}
    reach = config.profile.footprint.reach_m
    margin = reach
    low = (_corner(values, 'spawn_min') if values.spawn_min
           else (config.arena_min[0] + margin, config.arena_min[1] + margin))
    high = (_corner(values, 'spawn_max') if values.spawn_max
            else (config.arena_max[0] - margin, config.arena_max[1] - margin))
    return random_poses(robot_ids, low, high, max(values.min_separation_m, 2 * reach),
                        np.random.default_rng(values.seed))


class FleetSimNode(Node):
    """Simulates one site's robots and publishes their states."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, place the robots, then create the publisher, subscription, timer.

        Everything is built before anything can call back: the parameter callbacks, the
        subscription and the step timer come last.
        """
        super().__init__('fleet_sim', **kwargs)
        values = declare(self, PARAMETERS)
        self._site = values.site
        if not self._site:
            raise FleetError('parameter site must not be empty')
        robot_ids = values.robot_ids
        if not robot_ids or len(set(robot_ids)) != len(robot_ids):
            raise FleetError(f'robot_ids must be unique and non-empty, got {robot_ids}')
        self._leader_id = values.leader_id
        if self._leader_id != state_matrix.NO_LEADER and self._leader_id not in robot_ids:
            raise FleetError(f'leader_id {self._leader_id} is not one of robot_ids {robot_ids}')
        self._mode = values.publish_topic_mode
        config = fleet_config(values)
        self._fleet = Fleet(config, initial_poses(values, config), values.seed)
        self._period_s = 1.0 / values.rate_hz
        self._last_ns: int | None = None
        self._seq = 0
        self._reported_unknown: set[int] = set()
        self._contact_log = FaultLog(repeat_s=_CONTACT_LOG_PERIOD_S, quiet_s=1.0)
        # Rejected command arrays, per cause: a line when each starts and when it ends.
        self._faults = FaultLog()
        topic = 'states' if self._mode == 'states' else 'ground_truth'
        self._pub = self.create_publisher(StateMatrix, topic, qos.STATE_QOS)
        self._contacts_pub = self.create_publisher(DiagnosticArray, CONTACTS_TOPIC, 10)
        robot = config.profile
        ignored = ignored_limits(values, config)
        if ignored:
            self.get_logger().warning(
                f'{", ".join(ignored)} set but not used: {robot.kinematics} robots do not have '
                'them')

        # What may call back, now that the state it uses exists.
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.create_subscription(CommandArray, 'commands', self._on_commands, qos.COMMAND_QOS)
        self.create_timer(self._period_s, self._step)
        self.create_timer(1.0 / values.contacts_rate_hz, self._publish_contacts)
        self.get_logger().info(
            f'fleet_sim of site {self._site}: {len(robot_ids)} robots of profile {robot.name} '
            f'({robot.kinematics}, {robot.limits}, {robot.footprint.describe()}) at '
            f'{values.rate_hz:g} Hz, publishing {topic} and fleet_sim/contacts')

    # Parameters -------------------------------------------------------------------------

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in _LIVE}
        if changes:
            try:
                dataclasses.replace(self._fleet.config, **changes)
            except (FleetError, TypeError) as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        changes = {p.name: p.value for p in parameters if p.name in _LIVE}
        if changes:
            self._fleet.config = dataclasses.replace(self._fleet.config, **changes)
            self.get_logger().info(f'fleet settings changed: {changes}')

    # Callbacks --------------------------------------------------------------------------

    def _on_commands(self, msg: CommandArray) -> None:
        try:
            commands = command_arrays.from_msg(msg, expected_site=self._site)
        except command_arrays.MalformedCommandArray as error:
            log_events(self.get_logger(), [self._faults.occurred(
                'commands', f'malformed {error.field}', f'rejected a command array: {error}')])
            return
        log_events(self.get_logger(), self._faults.resolved('commands'))
        now_s = self.get_clock().now().nanoseconds * 1e-9
        unknown = set(self._fleet.command(commands.ids, commands.velocities, now_s))
        fresh = unknown - self._reported_unknown
        if fresh:
            self._reported_unknown |= fresh
            self.get_logger().warning(f'commands for robots {sorted(fresh)} not in the fleet')

    def _step(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self._last_ns is None or now_ns <= self._last_ns:
            # First step, or the (simulated) clock went back: restart the step timing.
            dt = self._period_s
        else:
            dt = (now_ns - self._last_ns) * 1e-9
        self._last_ns = now_ns
        self._log_contacts(self._fleet.step(now_ns * 1e-9, dt))
        measurement = self._fleet.measure(dt, noisy=self._mode == 'states')
        states = state_matrix.SiteStates.from_columns(
            site=self._site, seq=self._seq, stamp_ns=now_ns, frame_id='arena',
            leader_id=self._leader_id, ids=measurement.ids, x=measurement.x, y=measurement.y,
            vx=measurement.vx, vy=measurement.vy, theta=measurement.theta)
        self._seq += 1
        self._pub.publish(state_matrix.to_msg(states))

    def _log_contacts(self, events: ContactEvents) -> None:
        """Log each contact when it starts (repeats every 10 s, per pair) and when it ends."""
        log_events(self.get_logger(), report_contacts(
            self._contact_log, events, self._fleet.contacts, time.monotonic()))

    def _publish_contacts(self) -> None:
        log_events(self.get_logger(), self._faults.expire())
        robot = self._fleet.config.profile
        self._contacts_pub.publish(contacts_message(
            self._fleet.contacts, 'fleet_sim', self._site,
            {'robot_profile': robot.name, 'footprint': robot.footprint.describe(),
             'separate_bodies': str(self._fleet.config.separate_bodies).lower()},
            self.get_clock().now().to_msg()))


def main(args: list[str] | None = None) -> None:
    """Run the fleet simulator node until shutdown (start-up errors: one log line, exit 1)."""
    run(FleetSimNode, args)


if __name__ == '__main__':
    main()
