"""Khepera III driver: differential-drive robots, each through its own Player server.

Pure module. Each Khepera III runs a Player server (TCP, default port 6665); the driver keeps
one ``player_connection.PlayerConnection`` per robot (its own thread: subscription, odometry,
reconnection) and turns arena-frame velocity commands into PLAYER_POSITION2D_CMD_VEL (forward
speed and yaw rate from the differential-drive wheel speeds, wheel limits enforced).

Odometry: with ``reset_odometry_on_connect``, each robot's odometry is set to its
``initial_poses`` entry (or reset to zero) on the first subscription; ``reset_odometry``
resets every robot's on demand. ``link_events`` reports each robot's link failing and
recovering, once each.

GPS relay (``relay_fixes``): a tracked pose corrects the robot's odometry through
PLAYER_POSITION2D_REQ_SET_ODOM, at most once per ``odometry_fix_period_s`` per robot and one
request outstanding at a time, without waiting for the reply. The fix is ``age_s`` old: the
odometry set is the fix moved on by what the odometry measured since (``corrected_pose``), so
a late fix does not pull the robot back. A server that refuses SET_ODOM (RESP_NACK, as
Player's stock ``khepera`` driver does) gets no more fixes; one link event says so.

No ROS here; the driver node calls it.
"""

from __future__ import annotations

from collections.abc import Mapping
import math
import time

from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.kinematics import clamp_wheels, differential_to_body, to_differential

from testbed_drivers import player_protocol as pp
from testbed_drivers.errors import DriverConfigError, PlayerRequestError
from testbed_drivers.player_connection import parse_host, PendingReply, PlayerConnection
from testbed_drivers.registry import Actuation, DriverConfig, Feedback, LinkEvent, LinkState


Pose = tuple[float, float, float]
_REFUSALS = (pp.MSGTYPE_RESP_NACK, pp.MSGTYPE_RESP_ERR)


def corrected_pose(fix: Pose, then: Pose, now: Pose) -> Pose:
    """Return the odometry to set now, from a ``fix`` (x, y, theta) seen when it read ``then``.

    The motion the odometry measured from ``then`` to ``now`` (in the robot's frame at
    ``then``) is applied to the fix: the result is where the fix says the robot is now.
    """
    dx, dy = now[0] - then[0], now[1] - then[1]
    cos, sin = math.cos(then[2]), math.sin(then[2])
    forward, left = cos * dx + sin * dy, -sin * dx + cos * dy
    cos, sin = math.cos(fix[2]), math.sin(fix[2])
    return (fix[0] + cos * forward - sin * left, fix[1] + sin * forward + cos * left,
            wrap_angle(fix[2] + now[2] - then[2]))


class Khepera3Driver:
    """Differential-drive Khepera IIIs, each through its own Player server."""

    name = 'khepera3'
    actuation_names = ('left_mps', 'right_mps')

    def __init__(self, config: DriverConfig) -> None:
        """One Player connection per robot, ``config.hosts`` in ``robot_ids`` order."""
        if len(config.hosts) != len(config.robot_ids):
            raise DriverConfigError(
                f'khepera3 driver needs one Player host per robot: {len(config.hosts)} hosts '
                f'for {len(config.robot_ids)} robots')
        if config.initial_poses and len(config.initial_poses) != len(config.robot_ids):
            raise DriverConfigError(
                f'{len(config.initial_poses)} initial poses for {len(config.robot_ids)} robots')
        self._config = config
        self._max_wheel_speed = config.differential.max_wheel_speed_mps
        self._axle_length = config.differential.axle_length_m
        poses: list[tuple[float, float, float] | None] = (
            list(config.initial_poses) if config.initial_poses else [None] * len(config.hosts))
        self.connections = {
            robot_id: PlayerConnection(robot_id, parse_host(host), config.player_index,
                                       config.reconnect_period_s, config.connect_timeout_s,
                                       config.reset_odometry_on_connect, pose)
            for robot_id, host, pose in zip(config.robot_ids, config.hosts, poses)}
        # The GPS relay: each robot's outstanding SET_ODOM, last one sent, refusals.
        self._fix_pending: dict[int, PendingReply] = {}
        self._fix_sent_s: dict[int, float] = {}
        self._fix_refused: dict[int, str] = {}
        self._fix_events: list[LinkEvent] = []
        self.fix_counters = {'odometry_fixes': 0, 'odometry_fixes_failed': 0}

    def connect(self) -> None:
        """Start every robot's connection thread."""
        for connection in self.connections.values():
            connection.start()

    def close(self) -> None:
        """Send zero velocity to every robot, then disconnect."""
        self.send(dict.fromkeys(self.connections))
        for connection in self.connections.values():
            connection.stop()

    def convert(self, robot_id: int, vx: float, vy: float, theta: float) -> Actuation:
        """Return (left, right) wheel speeds, m/s, within the wheel limit."""
        return to_differential(vx, vy, theta, self._config.differential, self._config.tracking)

    def send(self, actuations: Mapping[int, Actuation | None]) -> None:
        """Send each robot its velocity (zero for None), wheel limits enforced again."""
        connections = self.connections
        max_wheel_speed = self._max_wheel_speed
        axle_length = self._axle_length
        for robot_id, actuation in actuations.items():
            connection = connections.get(robot_id)
            if connection is None:
                continue
            if actuation is None:
                connection.send_velocity(0.0, 0.0)
                continue
            left, right = clamp_wheels(actuation[0], actuation[1], max_wheel_speed)
            connection.send_velocity(*differential_to_body(left, right, axle_length))

    def reset_odometry(self) -> dict[int, str]:
        """Reset every robot's odometry to (0, 0, 0) (PLAYER_POSITION2D_REQ_RESET_ODOM).

        The requests go out together; the replies are awaited until one
        ``connect_timeout_s`` after the last was sent.

        Returns:
            Robot id -> '' when its server acknowledged, else what went wrong.

        """
        results: dict[int, str] = {}
        pending: dict[int, PendingReply] = {}
        for robot_id, connection in self.connections.items():
            try:
                pending[robot_id] = connection.send_request(pp.POSITION2D_REQ_RESET_ODOM)
            except PlayerRequestError as error:
                results[robot_id] = str(error)
        deadline_s = time.monotonic() + self._config.connect_timeout_s
        for robot_id, reply in pending.items():
            results[robot_id] = self.connections[robot_id].wait_reply(reply, deadline_s)
        return {robot_id: results[robot_id] for robot_id in self.connections}

    def relay_fixes(self, fixes: Mapping[int, tuple[float, float, float, float]]) -> None:
        """Correct each robot's odometry to its fix (x m, y m, theta rad, age s): SET_ODOM.

        Never waits for a reply: a robot whose last correction is unanswered (for less than
        ``connect_timeout_s``), or was sent less than ``odometry_fix_period_s`` ago, is
        skipped.
        """
        now_s = time.monotonic()
        for robot_id, (x, y, theta, age_s) in fixes.items():
            connection = self.connections.get(robot_id)
            if (connection is None or not connection.connected
                    or not self._fix_settled(robot_id, now_s) or robot_id in self._fix_refused
                    or now_s - self._fix_sent_s.get(robot_id, -math.inf)
                    < self._config.odometry_fix_period_s):
                continue
            pose: Pose = (x, y, theta)
            then, current = connection.odometry_at(now_s - age_s), connection.odometry_at(now_s)
            if then is not None and current is not None:
                pose = corrected_pose(pose, (then.x, then.y, then.yaw),
                                      (current.x, current.y, current.yaw))
            try:
                self._fix_pending[robot_id] = connection.send_request(
                    pp.POSITION2D_REQ_SET_ODOM, pp.SetOdometryRequest(*pose).pack(),
                    keep_odometry=True)
            except PlayerRequestError:
                self.fix_counters['odometry_fixes_failed'] += 1
                continue
            self._fix_sent_s[robot_id] = now_s

    def _fix_settled(self, robot_id: int, now_s: float) -> bool:
        """Settle ``robot_id``'s outstanding correction; return whether another may go."""
        pending = self._fix_pending.get(robot_id)
        if pending is None:
            return True
        if not pending.done.is_set() and now_s - pending.sent_s < self._config.connect_timeout_s:
            return False
        del self._fix_pending[robot_id]
        problem = self.connections[robot_id].wait_reply(pending, now_s)
        if not problem:
            self.fix_counters['odometry_fixes'] += 1
        elif pending.done.is_set() and pending.msg_type in _REFUSALS:
            text = (f'{problem}: robot {robot_id} does not accept odometry fixes '
                    '(PLAYER_POSITION2D_REQ_SET_ODOM); GPS relay off for it, odometry only')
            self._fix_refused[robot_id] = text
            self._fix_events.append(LinkEvent(robot_id, True, text))
        else:
            self.fix_counters['odometry_fixes_failed'] += 1
        return True

    def link(self, robot_id: int) -> LinkState:
        """Return whether ``robot_id``'s Player connection is subscribed, with its last error."""
        connection = self.connections.get(robot_id)
        if connection is None:
            return LinkState(False, f'robot {robot_id} has no Player host')
        errors = (connection.error, self._fix_refused.get(robot_id, ''))
        return LinkState(connection.connected, '; '.join(text for text in errors if text))

    def link_events(self) -> list[LinkEvent]:
        """Return, and forget, every robot's link failures and recoveries (each oldest first).

        A robot that refused the GPS relay's odometry fixes is one more event.
        """
        events, self._fix_events = self._fix_events, []
        return [event for connection in self.connections.values()
                for event in connection.link_events()] + events

    def feedback(self) -> Mapping[int, Feedback]:
        """Return each robot's latest odometry, velocity rotated into the odometry frame."""
        reports = {}
        for robot_id, connection in self.connections.items():
            odometry = connection.odometry
            if odometry is None:
                continue
            cos, sin = math.cos(odometry.yaw), math.sin(odometry.yaw)
            reports[robot_id] = Feedback(
                odometry.x, odometry.y, odometry.yaw,
                cos * odometry.vx - sin * odometry.vy, sin * odometry.vx + cos * odometry.vy,
                connection.odometry_s)
        return reports

    def diagnostics(self) -> Mapping[str, int]:
        """Return connection and command counters summed over the robots."""
        connections = self.connections.values()
        return {'connects': sum(c.connects for c in connections),
                'connect_failures': sum(c.connect_failures for c in connections),
                'commands_sent': sum(c.commands_sent for c in connections),
                'odometry_resets': sum(c.odometry_resets for c in connections),
                **self.fix_counters}
