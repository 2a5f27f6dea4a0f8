"""The leader node (executable ``leader``): the leader's path, and commands that steer it.

The leader is a robot of this site (real or a fleet_sim one) that the site's state source
publishes in ``states`` with ``leader_id`` set. This node publishes ``leader/path`` (latched),
``leader/reference`` (where the path says the leader should be now) and ``commands`` holding
only the leader's id: the path's velocity plus a proportional correction toward the reference,
clamped to ``max_speed_mps``. Without a fresh measured state of the leader it commands a stop.
The path's clock starts when the node starts; ``phase_rad`` chooses where on the path.
"""

from __future__ import annotations

import math
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_control import control, paths, ros_params
from swarm_msgs.msg import CommandArray, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix

_LIVE = (*paths.PATH_PARAMETERS, 'gain_per_s', 'max_speed_mps', 'stale_timeout_s')


class LeaderNode(Node):
    """Publishes the leader's path and reference and commands the leader robot along it."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build the path, create publishers, subscription and timer."""
        super().__init__('leader', **kwargs)
        self._site = ros_params.declare_string(
            self, 'site', 'ucla', "The leader's site (StateMatrix.site of its states)",
            read_only=True)
        self._leader_id = ros_params.declare_int(
            self, 'leader_id', 0, 'Id of the leader robot in its site', 0, 2**31 - 1,
            read_only=True)
        rate_hz = ros_params.declare_float(
            self, 'rate_hz', 20.0, 'Commands and references per second, Hz', 1.0, 200.0,
            read_only=True)
        self._frame_id = ros_params.declare_string(
            self, 'frame_id', 'arena', 'Frame of the path and the reference', read_only=True)
        self._path_points = ros_params.declare_int(
            self, 'path_points', 200, 'Poses in leader/path', 2, 100_000, read_only=True)
        ros_params.declare_string(
            self, 'path', 'circle', 'Path kind: ' + ', '.join(sorted(paths.PATH_KINDS)))
        ros_params.declare_float(self, 'radius_m', 1.0,
                                 'Circle radius, or half-width of the figure-eight, m',
                                 0.001, 1000.0)
        ros_params.declare_float(self, 'speed_mps', 0.2,
                                 'Speed along the path (mean speed of a figure-eight), m/s',
                                 0.001, 10.0)
        ros_params.declare_floats(self, 'center', [1.5, 1.5],
                                  'Centre [x, y] of the circle / eight, or the hold point, m')
        ros_params.declare_float(self, 'phase_rad', 0.0,
                                 'Start angle on the circle / eight (for waypoints, / 2 pi: '
                                 'fraction of a lap), rad', -1000.0, 1000.0)
        ros_params.declare_bool(self, 'clockwise', False, 'Circle direction')
        ros_params.declare_floats(self, 'waypoints', [0.5, 0.5, 2.5, 0.5, 2.5, 2.5, 0.5, 2.5],
                                  'Waypoint polyline [x0, y0, x1, y1, ...], m')
        ros_params.declare_bool(self, 'loop', True, 'Waypoints: close the polyline and repeat')
        ros_params.declare_float(self, 'gain_per_s', 1.0,
                                 'Proportional gain toward the reference point, 1/s', 0.0, 100.0)
        ros_params.declare_float(self, 'max_speed_mps', 0.3,
                                 'Largest commanded leader speed, m/s', 0.001, 10.0)
        ros_params.declare_float(self, 'stale_timeout_s', 0.5,
                                 'A leader state older than this is not steered from, s',
                                 0.01, 60.0)
        self._path = paths.path_from_parameters(self._values({}))
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._start_ns = self.get_clock().now().nanoseconds
        self._measured: tuple[int, np.ndarray] | None = None
        self._tracking: bool | None = None

        self._commands_pub = self.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        self._path_pub = self.create_publisher(Path, 'leader/path', qos.LATCHED_QOS)
        self._reference_pub = self.create_publisher(
            PoseStamped, 'leader/reference', qos.STATE_QOS)
        self.create_subscription(StateMatrix, 'states', self._on_states, qos.STATE_QOS)
        self.create_timer(1.0 / rate_hz, self._tick)
        self._publish_path()
        self.get_logger().info(
            f'leader {self._site}/{self._leader_id}: {self.get_parameter("path").value} path')

    def _values(self, changes: dict[str, Any]) -> dict[str, Any]:
        values = {name: self.get_parameter(name).value for name in _LIVE}
        values.update(changes)
        return values

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in _LIVE}
        if not changes.keys() & set(paths.PATH_PARAMETERS):
            return SetParametersResult(successful=True)
        try:
            paths.path_from_parameters(self._values(changes))
        except (paths.PathError, TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if not {p.name for p in parameters} & set(paths.PATH_PARAMETERS):
            return
        # The path keeps its clock: the leader goes on from the new path's point at this time.
        self._path = paths.path_from_parameters(self._values({}))
        self._publish_path()
        self.get_logger().info(
            'path changed: ' + ', '.join(f'{p.name}={p.value}' for p in parameters))

    def _path_time(self, now_ns: int) -> float:
        return (now_ns - self._start_ns) * 1e-9

    def _publish_path(self) -> None:
        msg = Path()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._frame_id
        outline = self._path.outline(self._path_points)
        for x, y in outline:
            pose = PoseStamped()
            pose.header = msg.header
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self._path_pub.publish(msg)

    def _on_states(self, msg: StateMatrix) -> None:
        try:
            states = state_matrix.from_msg(msg, expected_site=self._site)
        except state_matrix.MalformedStateMatrix as error:
            self.get_logger().error(f'rejected a matrix on states: {error}',
                                    throttle_duration_sec=5.0)
            return
        matches = np.flatnonzero(states.ids == self._leader_id)
        if matches.size == 0:
            return
        if states.leader_id not in (state_matrix.NO_LEADER, self._leader_id):
            self.get_logger().warning(
                f'states name robot {states.leader_id} as the leader, this node steers '
                f'{self._leader_id}', throttle_duration_sec=10.0)
        if self._measured is None or states.stamp_ns >= self._measured[0]:
            self._measured = (states.stamp_ns, states.positions[int(matches[0])].copy())

    def _tick(self) -> None:
        now = self.get_clock().now()
        t = self._path_time(now.nanoseconds)
        path = self._path
        reference = path.position(t)
        velocity = path.velocity(t)
        pose = PoseStamped()
        pose.header.stamp = now.to_msg()
        pose.header.frame_id = self._frame_id
        pose.pose.position.x, pose.pose.position.y = float(reference[0]), float(reference[1])
        heading = math.atan2(velocity[1], velocity[0])
        pose.pose.orientation.z = math.sin(heading / 2.0)
        pose.pose.orientation.w = math.cos(heading / 2.0)
        self._reference_pub.publish(pose)

        timeout = float(self.get_parameter('stale_timeout_s').value)
        fresh = (self._measured is not None
                 and (now.nanoseconds - self._measured[0]) * 1e-9 <= timeout)
        if fresh and self._measured is not None:
            command = control.leader_velocity(
                path, t, self._measured[1], float(self.get_parameter('gain_per_s').value),
                float(self.get_parameter('max_speed_mps').value))
        else:
            command = np.zeros(2)
        self._report_tracking(fresh)
        self._commands_pub.publish(command_arrays.to_msg(command_arrays.SiteCommands(
            site=self._site, stamp_ns=now.nanoseconds, frame_id=self._frame_id,
            ids=np.array([self._leader_id], dtype=np.int32), velocities=command[None, :])))

    def _report_tracking(self, fresh: bool) -> None:
        if fresh == self._tracking:
            return
        if fresh:
            self.get_logger().info(f'leader {self._leader_id} tracked: steering it along the path')
        else:
            self.get_logger().warning(
                f'no fresh state of leader {self._leader_id}: commanding it to stop')
        self._tracking = fresh


def main(args: list[str] | None = None) -> None:
    """Run the leader node until shutdown."""
    rclpy.init(args=args)
    node = None
    try:
        node = LeaderNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
