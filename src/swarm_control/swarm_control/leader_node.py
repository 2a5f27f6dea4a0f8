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
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_control import control, paths, plausibility
from swarm_control.errors import PathError
from swarm_msgs.msg import CommandArray, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.node_kit import declare, Param, run

PARAMETERS = (
    Param('site', 'ucla', "The leader's site (StateMatrix.site of its states)"),
    Param('leader_id', 0, 'Id of the leader robot in its site', low=0, high=2**31 - 1),
    Param('rate_hz', 20.0, 'Commands and references per second, Hz', low=1.0, high=200.0),
    Param('frame_id', 'arena', 'Frame of the path and the reference'),
    Param('path_points', 200, 'Poses in leader/path', low=2, high=100_000),
    Param('path', 'circle', 'Path kind', choices=tuple(sorted(paths.PATH_KINDS)), live=True),
    Param('radius_m', 1.0, 'Circle radius, or half-width of the figure-eight, m',
          low=0.001, high=1000.0, live=True),
    Param('speed_mps', 0.2, 'Speed along the path (mean speed of a figure-eight), m/s',
          low=0.001, high=10.0, live=True),
    Param('center', (1.5, 1.5), 'Centre [x, y] of the circle / eight, or the hold point, m',
          live=True),
    Param('phase_rad', 0.0,
          'Start angle on the circle / eight (for waypoints, / 2 pi: fraction of a lap), rad',
          low=-1000.0, high=1000.0, live=True),
    Param('clockwise', False, 'Circle direction', live=True),
    Param('waypoints', (0.5, 0.5, 2.5, 0.5, 2.5, 2.5, 0.5, 2.5),
          'Waypoint polyline [x0, y0, x1, y1, ...], m', live=True),
    Param('loop', True, 'Waypoints: close the polyline and repeat', live=True),
    Param('gain_per_s', 1.0, 'Proportional gain toward the reference point, 1/s',
          low=0.0, high=100.0, live=True),
    Param('max_speed_mps', 0.3, 'Largest commanded leader speed, m/s', low=0.001, high=10.0,
          live=True),
    Param('stale_timeout_s', 0.5, 'A leader state older than this is not steered from, s',
          low=0.01, high=60.0, live=True),
)
"""The leader node's parameters; ``paths.PATH_PARAMETERS`` and the steering ones are live."""

_LIVE = tuple(param.name for param in PARAMETERS if param.live)
# The sources of the leader's faults, as its log lines name them.
_MATRICES = 'matrices on states'
_LEADER_ID = 'leader_id on states'
# A states stamp may be this far ahead of the node clock (the controller's default), s.
_CLOCK_TOLERANCE_S = plausibility.Plausibility().clock_tolerance_s


class LeaderNode(Node):
    """Publishes the leader's path and reference and commands the leader robot along it."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters and build the path, then the publishers, then the callbacks.

        Raises:
            PathError: The path parameters do not make a path.
            ParameterError: A parameter is out of its range, of the wrong type or not a choice.

        """
        super().__init__('leader', **kwargs)
        values = declare(self, PARAMETERS)
        self._site: str = values.site
        self._leader_id: int = values.leader_id
        self._frame_id: str = values.frame_id
        self._path_points: int = values.path_points
        self._path = paths.path_from_parameters(values)
        self._start_ns = self.get_clock().now().nanoseconds
        self._measured: tuple[int, np.ndarray] | None = None
        self._tracking: bool | None = None
        # Refused or misnamed matrices, per cause: a line when each starts and when it ends.
        self._faults = FaultLog()

        self._commands_pub = self.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        self._path_pub = self.create_publisher(Path, 'leader/path', qos.LATCHED_QOS)
        self._reference_pub = self.create_publisher(
            PoseStamped, 'leader/reference', qos.STATE_QOS)
        self._publish_path()

        # Last: everything that can call back, once every piece of state above exists.
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.create_subscription(StateMatrix, 'states', self._on_states, qos.LATEST_STATE_QOS)
        self.create_timer(1.0 / values.rate_hz, self._tick)
        self.get_logger().info(f'leader {self._site}/{self._leader_id}: {values.path} path')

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
        except PathError as error:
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
            log_events(self.get_logger(), [self._faults.occurred(
                _MATRICES, f'malformed {error.field}', f'rejected: {error}')])
            return
        ahead_s = (states.stamp_ns - self.get_clock().now().nanoseconds) * 1e-9
        if ahead_s > _CLOCK_TOLERANCE_S:
            # Kept, it would outrank every later matrix: the leader steered from one position.
            log_events(self.get_logger(), [self._faults.occurred(
                _MATRICES, plausibility.FUTURE_STAMP, f'rejected: stamped {ahead_s:.3f} s '
                f'ahead of this clock (tolerance {_CLOCK_TOLERANCE_S:g} s)')])
            return
        log_events(self.get_logger(), self._faults.resolved(_MATRICES))
        matches = np.flatnonzero(states.ids == self._leader_id)
        if matches.size == 0:
            return
        if states.leader_id not in (state_matrix.NO_LEADER, self._leader_id):
            log_events(self.get_logger(), [self._faults.occurred(
                _LEADER_ID, 'another leader', f'states name robot {states.leader_id} as the '
                f'leader, this node steers {self._leader_id}')])
        else:
            log_events(self.get_logger(), self._faults.resolved(_LEADER_ID))
        if self._measured is None or states.stamp_ns >= self._measured[0]:
            self._measured = (states.stamp_ns, states.positions[int(matches[0])].copy())

    def _tick(self) -> None:
        log_events(self.get_logger(), self._faults.expire())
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
    """Run the leader node until shutdown (a start-up error: one log line, exit 1)."""
    run(LeaderNode, args)


if __name__ == '__main__':
    main()
