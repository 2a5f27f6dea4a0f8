"""The virtual testbed node (executable ``fleet_sim``): simulated robots that obey ``commands``.

Subscribes ``commands`` (CommandArray, COMMAND_QOS), steps the fleet (``fleet.Fleet``) at
``rate_hz`` on the node clock and publishes, per step, a StateMatrix stamped with the step's
simulation time: on ``states`` (default ``publish_topic_mode``: it stands in for the
tracker, with the configured measurement noise) or on ``ground_truth`` (true poses, no
noise: the tracker's synthetic camera renders them and the tracker publishes ``states``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterType, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_msgs.msg import CommandArray, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix

from testbed_drivers import params
from testbed_drivers.fleet import Fleet, FleetConfig, FleetError, KINEMATICS, random_poses
from swarm_msgs_py.kinematics import (BicycleLimits, HeadingTracking, KinematicsError, Pose,
                                        UnicycleLimits)

_MODES = ('states', 'ground_truth')
_LIVE = ('command_latency_s', 'position_noise_m', 'heading_noise_rad', 'velocity_noise_mps',
         'watchdog_timeout_s')


class FleetSimNode(Node):
    """Simulates one site's robots and publishes their states."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, place the robots, create the subscription, publisher, timer."""
        super().__init__('fleet_sim', **kwargs)
        self._site = params.declare_string(self, 'site', 'ucla', 'This site (StateMatrix.site)')
        if not self._site:
            raise FleetError('parameter site must not be empty')
        robot_ids = [int(v) for v in params.declare_array(
            self, 'robot_ids', [0, 1, 2, 3], ParameterType.PARAMETER_INTEGER_ARRAY,
            'Simulated robot ids')]
        if not robot_ids or len(set(robot_ids)) != len(robot_ids):
            raise FleetError(f'robot_ids must be unique and non-empty, got {robot_ids}')
        self._leader_id = params.declare_int(
            self, 'leader_id', -1, 'Which simulated robot is the leader (-1: none)', -1,
            2**31 - 1)
        if self._leader_id != state_matrix.NO_LEADER and self._leader_id not in robot_ids:
            raise FleetError(f'leader_id {self._leader_id} is not one of robot_ids {robot_ids}')
        rate_hz = params.declare_float(self, 'rate_hz', 20.0, 'Simulation steps per second, Hz',
                                       1.0, 1000.0, read_only=True)
        self._mode = params.declare_string(
            self, 'publish_topic_mode', 'states',
            'states: publish noisy states (stand-in tracker); ground_truth: true poses on '
            "ground_truth for the tracker's synthetic camera")
        if self._mode not in _MODES:
            raise FleetError(f'publish_topic_mode must be one of {_MODES}, got {self._mode!r}')
        seed = params.declare_int(self, 'seed', 0, 'Random seed (initial poses, noise)', 0,
                                  2**31 - 1)
        config = self._fleet_config()
        poses = self._initial_poses(robot_ids, config, seed)
        self._fleet = Fleet(config, poses, seed)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._period_s = 1.0 / rate_hz
        self._last_ns: int | None = None
        self._seq = 0
        self._reported_unknown: set[int] = set()
        topic = 'states' if self._mode == 'states' else 'ground_truth'
        self._pub = self.create_publisher(StateMatrix, topic, qos.STATE_QOS)
        self.create_subscription(CommandArray, 'commands', self._on_commands, qos.COMMAND_QOS)
        self.create_timer(self._period_s, self._step)
        self.get_logger().info(
            f'fleet_sim of site {self._site}: {len(robot_ids)} {config.kinematics} robots at '
            f'{rate_hz:g} Hz, publishing {topic}')

    def _fleet_config(self) -> FleetConfig:
        def ro(name: str, default: float, description: str, low: float, high: float) -> float:
            return params.declare_float(self, name, default, description, low, high,
                                        read_only=True)

        def live(name: str, default: float, description: str, low: float,
                 high: float) -> float:
            return params.declare_float(self, name, default, description, low, high)

        kinematics = params.declare_string(self, 'kinematics', 'unicycle',
                                           f'Robot kinematics: {", ".join(KINEMATICS)}')
        arena_min = params.declare_array(self, 'arena_min', [0.0, 0.0],
                                         ParameterType.PARAMETER_DOUBLE_ARRAY,
                                         'Arena lower-left corner [x, y], m')
        arena_max = params.declare_array(self, 'arena_max', [3.0, 2.0],
                                         ParameterType.PARAMETER_DOUBLE_ARRAY,
                                         'Arena upper-right corner [x, y], m')
        if len(arena_min) != 2 or len(arena_max) != 2:
            raise FleetError('arena_min and arena_max must be [x, y]')
        max_speed = ro('max_speed_mps', 0.3, 'Top speed, m/s', 0.001, 10.0)
        max_accel = ro('max_accel_mps2', 1.0, 'Largest acceleration, m/s^2', 0.001, 100.0)
        try:
            return FleetConfig(
                kinematics=kinematics,
                unicycle=UnicycleLimits(
                    max_speed_mps=max_speed,
                    max_turn_rate_rps=ro('max_turn_rate_rps', 3.0,
                                         'unicycle: largest yaw rate, rad/s', 0.01, 100.0),
                    max_accel_mps2=max_accel),
                bicycle=BicycleLimits(
                    wheelbase_m=ro('wheelbase_m', 0.1, 'bicycle: wheelbase, m', 0.01, 2.0),
                    max_speed_mps=max_speed,
                    max_steering_rad=ro('max_steering_rad', 0.5,
                                        'bicycle: steering limit either way, rad', 0.01, 1.5),
                    max_accel_mps2=max_accel,
                    max_steering_rate_rps=ro('max_steering_rate_rps', 4.0,
                                             'bicycle: steering servo slew rate, rad/s',
                                             0.01, 100.0)),
                tracking=HeadingTracking(
                    heading_gain=ro('heading_gain', 3.0,
                                    'Yaw rate per rad of heading error, 1/s', 0.01, 100.0)),
                command_latency_s=live('command_latency_s', 0.0,
                                       'Delay before a command takes effect, s', 0.0, 5.0),
                watchdog_timeout_s=live('watchdog_timeout_s', 0.5,
                                        'A robot with no command this fresh stops, s',
                                        0.01, 60.0),
                position_noise_m=live('position_noise_m', 0.0,
                                      'Std. dev. of reported positions, m', 0.0, 1.0),
                heading_noise_rad=live('heading_noise_rad', 0.0,
                                       'Std. dev. of reported headings, rad', 0.0, 1.0),
                velocity_noise_mps=live('velocity_noise_mps', 0.0,
                                        'Std. dev. of reported velocities, m/s', 0.0, 1.0),
                arena_min=(float(arena_min[0]), float(arena_min[1])),
                arena_max=(float(arena_max[0]), float(arena_max[1])),
                robot_radius_m=ro('robot_radius_m', 0.05,
                                  'Robots stay this far inside the walls, m', 0.0, 1.0))
        except KinematicsError as error:
            raise FleetError(str(error)) from error

    def _initial_poses(self, robot_ids: list[int], config: FleetConfig,
                       seed: int) -> dict[int, Pose]:
        flat = params.declare_array(
            self, 'initial_poses', [], ParameterType.PARAMETER_DOUBLE_ARRAY,
            'Start poses x, y, theta (m, m, rad) per robot, flat; empty: random (seed)')
        if flat:
            if len(flat) != 3 * len(robot_ids):
                raise FleetError(f'initial_poses has {len(flat)} values for {len(robot_ids)} '
                                 'robots (3 each)')
            return {robot_id: Pose(*flat[3 * k:3 * k + 3])
                    for k, robot_id in enumerate(robot_ids)}
        doubles = ParameterType.PARAMETER_DOUBLE_ARRAY
        spawn_min = params.declare_array(self, 'spawn_min', [], doubles,
                                         'Random start area lower-left [x, y], m; empty: arena')
        spawn_max = params.declare_array(self, 'spawn_max', [], doubles,
                                         'Random start area upper-right [x, y], m; empty: arena')
        separation = params.declare_float(self, 'min_separation_m', 0.15,
                                          'Smallest distance between random start poses, m',
                                          0.0, 10.0, read_only=True)
        margin = config.robot_radius_m
        low = tuple(spawn_min) if spawn_min else (config.arena_min[0] + margin,
                                                  config.arena_min[1] + margin)
        high = tuple(spawn_max) if spawn_max else (config.arena_max[0] - margin,
                                                   config.arena_max[1] - margin)
        if len(low) != 2 or len(high) != 2:
            raise FleetError('spawn_min and spawn_max must be [x, y]')
        return random_poses(robot_ids, (low[0], low[1]), (high[0], high[1]), separation,
                            np.random.default_rng(seed))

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
            self.get_logger().error(f'rejected a command array: {error}',
                                    throttle_duration_sec=5.0)
            return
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
        self._fleet.step(now_ns * 1e-9, dt)
        measurement = self._fleet.measure(dt, noisy=self._mode == 'states')
        states = state_matrix.SiteStates.from_columns(
            site=self._site, seq=self._seq, stamp_ns=now_ns, frame_id='arena',
            leader_id=self._leader_id, ids=measurement.ids, x=measurement.x, y=measurement.y,
            vx=measurement.vx, vy=measurement.vy, theta=measurement.theta)
        self._seq += 1
        self._pub.publish(state_matrix.to_msg(states))


def main(args: list[str] | None = None) -> None:
    """Run the fleet simulator node until shutdown."""
    rclpy.init(args=args)
    node = FleetSimNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
