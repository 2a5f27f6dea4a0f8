"""The safety filter node (executable ``safety_filter``): every command of a site passes it.

Subscribes to ``states`` (this site's robots) and ``commands_desired`` (what the controller
and the leader ask for, remapped there from their ``commands``), and publishes the filtered
``commands`` the driver or fleet_sim subscribe to, at ``rate_hz``: the newest desired velocity
of every robot, kept apart from the others and inside the arena and below the speed limit by
``safety.filter_velocities``. An operator stop (topic or service ``safety/stop``) halts every
robot known from the states at once and every period until released; robots whose states
are older than ``stale_timeout_s`` are stopped too. Interventions are counted on
``safety/status``. Micro-cars are certified for the motion they make along their headings
(``safety_cars.certify_car_speeds``), their followers yielding to the site's leader (kept off
the walls like every car; when the followers cannot yield, those in its way stop and it is
braked only for an imminent contact: one log line when that starts and one, with its count,
when it ends); robots that track a control point are certified at
their centres (``point_headings``). Only this site's robots are avoided: other sites'
robots live in their own arenas.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from swarm_control import plausibility, safety, safety_cars
from swarm_control.errors import ImplausibleStates, SafetyError
from swarm_control.limits import MAX_CONTROL_POINT_M
from swarm_msgs.msg import CommandArray, SafetyStatus, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos, state_matrix
from swarm_msgs_py.errors import MalformedCommandArray
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.node_kit import declare, Param, run

PARAMETERS = (
    Param('site', 'ucla', 'This site, as in StateMatrix.site and CommandArray.site'),
    Param('robot_type', 'microcar', 'Body of every robot of the site (its footprint radius)',
          choices=safety.ROBOT_TYPES),
    Param('virtual_radius_m', 0.05, 'Body radius of robot_type virtual, m', low=0.001,
          high=1.0),
    Param('margin_m', 0.02, 'Clearance kept between bodies and from the walls, m',
          low=0.0, high=1.0),
    Param('barrier', 'linear', 'Barrier function: linear (gamma h) or cubic (gamma h^3)',
          choices=safety.BARRIERS),
    Param('gamma', 5.0, 'Barrier gain (linear: 1/s, keep gamma / rate_hz <= 1)',
          low=1e-6, high=1e9),
    Param('max_speed_mps', 0.3, 'Speed limit of every command, m/s', low=0.001, high=10.0),
    Param('arena_min', (0.0, 0.0), 'Lower-left corner [x, y] of the arena, m'),
    Param('arena_max', (3.0, 3.0), 'Upper-right corner [x, y] of the arena, m'),
    Param('stale_timeout_s', 0.5,
          'States older than this (header stamp vs node clock) stop the robots, s',
          low=0.01, high=60.0),
    Param('command_timeout_s', 0.5,
          "A robot's desired command older than this is no longer sent, s",
          low=0.01, high=60.0),
    Param('rate_hz', 20.0, 'Filtered command messages per second, Hz', low=1.0, high=500.0),
    Param('status_rate_hz', 2.0, 'safety/status messages per second, Hz', low=0.1, high=50.0),
    Param('allow_reverse', False,
          "Cars only: their drivers' allow_reverse (a command behind a car backs it up)"),
    Param('control_point_m', 0.0,
          "The robots' drivers steer the point this far ahead of each centre onto its command "
          "(the controller's control_point_m; > 0: each centre moves at the command's "
          'component along its heading, and is certified so); must be 0 for cars, m',
          low=0.0, high=MAX_CONTROL_POINT_M),
)
"""The safety filter's parameters (all read-only)."""

_COUNTED = ('pair', 'wall', 'speed', 'stale', 'stopped')
# The source of the filter's own failures in its log lines.
_FILTER_STEP = 'safety filter step'


class SafetyFilterNode(Node):
    """Filters a site's desired commands through barrier certificates; stops on demand."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build the state, then the publishers, then the callbacks.

        Raises:
            SafetyError: ``site`` is empty, or the settings are inconsistent.
            ParameterError: A parameter is out of its range or of the wrong type.

        """
        super().__init__('safety_filter', **kwargs)
        values = declare(self, PARAMETERS)
        if not values.site:
            raise SafetyError('parameter site must not be empty')
        self._site: str = values.site
        self._settings = safety.SafetySettings(
            margin_m=values.margin_m, gamma=values.gamma, barrier=values.barrier,
            max_speed_mps=values.max_speed_mps,
            arena_min=tuple(values.arena_min), arena_max=tuple(values.arena_max))
        # Commands move the control points (the near-identity map): each centre then moves
        # at the command's component along its heading, and the filter keeps the bodies
        # round the centres apart at that velocity (safety.filter_velocities'
        # point_headings), not bodies grown by the point's distance.
        self._control_point_m: float = values.control_point_m
        self._radius = safety.body_radius(values.robot_type, values.virtual_radius_m)
        self._car = safety_cars.CARS.get(values.robot_type)
        self._reverse: bool = values.allow_reverse
        if self._car is not None and values.control_point_m > 0.0:
            # A car's point ahead moves sideways as it turns: only its pose moves along
            # its heading, which is what the filter certifies (and cars refuse a point).
            raise SafetyError(f'robot_type {values.robot_type} drives on the heading law: '
                              f'control_point_m must be 0, got {values.control_point_m}')
        self._stale_timeout_ns = int(values.stale_timeout_s * 1e9)
        # What a states matrix may hold (the controller's default limits): one stamped in
        # the future would outrank every later one and freeze the filter's positions.
        self._plausibility = plausibility.Plausibility(
            arena_min=tuple(values.arena_min), arena_max=tuple(values.arena_max))
        self._command_timeout_ns = int(values.command_timeout_s * 1e9)
        self._states: state_matrix.SiteStates | None = None
        self._known: set[int] = set()
        self._seen_ns: dict[int, int] = {}
        self._desired: dict[int, tuple[float, float, int]] = {}
        self._frame_id = 'arena'
        self._stopped = False
        self._stale_ids: list[int] = []
        self._site_stale = False
        self._commanded = 0
        self._counts = dict.fromkeys(_COUNTED, 0)
        self._periods = 0
        self._infeasible_periods = 0
        self._rejected = 0
        # Rejections, per source and cause: a line when each starts, one when it ends.
        self._faults = FaultLog()
        self._min_clearance = math.inf

        self._commands_pub = self.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        self._status_pub = self.create_publisher(SafetyStatus, 'safety/status', qos.STATUS_QOS)

        # Last: everything that can call back, once every piece of state above exists.
        self.create_subscription(StateMatrix, 'states', self._on_states, qos.LATEST_STATE_QOS)
        self.create_subscription(CommandArray, 'commands_desired', self._on_desired,
                                 qos.COMMAND_QOS)
        self.create_subscription(Bool, 'safety/stop', self._on_stop_topic, qos.LATCHED_QOS)
        self.create_service(SetBool, 'safety/stop', self._on_stop_service)
        self.create_timer(1.0 / values.rate_hz, self._step)
        self.create_timer(1.0 / values.status_rate_hz, self._publish_status)
        self.get_logger().info(
            f'safety filter of site {self._site}: {values.robot_type} bodies of radius '
            f'{self._radius * 1000:.1f} mm (control point {self._control_point_m:g} m), '
            f'margin {values.margin_m:g} m, {values.barrier} '
            f'barrier gamma {values.gamma:g}, at most {values.max_speed_mps:g} m/s, '
            f'{values.rate_hz:g} Hz')

    # Inputs -----------------------------------------------------------------------------

    def _on_states(self, msg: StateMatrix) -> None:
        try:
            states = state_matrix.from_msg(msg, self._site)
        except state_matrix.MalformedStateMatrix as error:
            self._reject(f'states from site {msg.site!r}', f'malformed {error.field}',
                         f'a matrix on states from site {msg.site!r}: {error}')
            return
        try:
            plausibility.check_states(states, self.get_clock().now().nanoseconds,
                                      self._plausibility)
        except ImplausibleStates as error:
            self._reject(f'states from site {msg.site!r}', error.cause,
                         f'a matrix on states: {error}')
            return
        log_events(self.get_logger(), self._faults.resolved(f'states from site {msg.site!r}'))
        if self._states is not None and states.stamp_ns < self._states.stamp_ns:
            return
        self._states = states
        self._frame_id = states.frame_id
        for robot_id in states.ids.tolist():
            self._known.add(robot_id)
            self._seen_ns[robot_id] = states.stamp_ns

    def _on_desired(self, msg: CommandArray) -> None:
        if self._stopped:
            return  # refused while the operator stop holds
        try:
            commands = command_arrays.read_msg(msg, self._site)
        except MalformedCommandArray as error:
            self._reject('commands_desired', f'malformed {error.field}',
                         f'commands on commands_desired: {error}')
            return
        log_events(self.get_logger(), self._faults.resolved('commands_desired'))
        now_ns = self.get_clock().now().nanoseconds
        for robot_id, (vx, vy) in zip(commands.ids, commands.velocities):
            self._desired[robot_id] = (vx, vy, now_ns)

    def _reject(self, source: str, cause: str, what: str) -> None:
        self._rejected += 1
        log_events(self.get_logger(), [self._faults.occurred(source, cause, f'rejected {what}')])

    def _on_stop_topic(self, msg: Bool) -> None:
        self._set_stop(bool(msg.data), 'topic safety/stop')

    def _on_stop_service(self, request: SetBool.Request,
                         response: SetBool.Response) -> SetBool.Response:
        self._set_stop(bool(request.data), 'service safety/stop')
        response.success = True
        response.message = 'stopped' if self._stopped else 'released'
        return response

    def _set_stop(self, stop: bool, source: str) -> None:
        if stop == self._stopped:
            return
        self._stopped = stop
        if stop:
            self._desired.clear()  # commands from before the stop are never resumed
            self._publish_zeros(sorted(self._known), 'stopped')
            self.get_logger().warning(f'operator stop ({source}): every robot held')
        else:
            self.get_logger().info(f'operator stop released ({source})')
        self._publish_status()

    # Filtering --------------------------------------------------------------------------

    def _step(self) -> None:
        if self._stopped:
            self._publish_zeros(sorted(self._known), 'stopped')
            return
        now_ns = self.get_clock().now().nanoseconds
        states = self._states
        site_stale = states is None or now_ns - states.stamp_ns > self._stale_timeout_ns
        stale_ids = (sorted(self._known) if site_stale else sorted(
            robot_id for robot_id in self._known
            if now_ns - self._seen_ns[robot_id] > self._stale_timeout_ns))
        if site_stale or states is None:
            self._publish_zeros(stale_ids, 'stale')
        else:
            self._filter(states, stale_ids, now_ns)
        self._report_staleness(site_stale and states is not None, stale_ids)

    def _filter(self, states: state_matrix.SiteStates, stale_ids: list[int],
                now_ns: int) -> None:
        present = set(states.ids.tolist())
        controlled = np.array([
            robot_id in self._desired and now_ns - self._desired[robot_id][2]
            <= self._command_timeout_ns for robot_id in states.ids.tolist()], dtype=bool)
        desired = np.array([self._desired.get(robot_id, (0.0, 0.0, 0))[:2]
                            for robot_id in states.ids.tolist()], dtype=float).reshape(-1, 2)
        radii = np.full(len(states.ids), self._radius)
        # The robots have moved on since their states were measured: certify where they are
        # now (at their measured velocities), not where they were.
        age_s = max(0.0, (now_ns - states.stamp_ns) * 1e-9)
        positions = states.positions + age_s * states.velocities
        try:
            if self._car is not None:
                # Cars drive along their headings: their speeds are certified there too.
                result = safety_cars.certify_car_speeds(
                    states.ids, positions, states.theta, radii, desired,
                    self._settings, controlled=controlled, velocities=states.velocities,
                    reverse=self._reverse, geometry=self._car,
                    # The leader's path is the run's reference: the followers yield to it.
                    right_of_way=states.ids == states.leader_id)
            else:
                result = safety.filter_velocities(
                    states.ids, positions, radii, desired, self._settings,
                    controlled=controlled, velocities=states.velocities,
                    point_headings=states.theta if self._control_point_m > 0.0 else None)
        except SafetyError as error:
            # No certified command this period: every robot of the site brakes.
            self._periods += 1
            self._infeasible_periods += 1
            log_events(self.get_logger(), [self._faults.occurred(
                _FILTER_STEP, 'failed', f'failed, every robot stopped: {error}')])
            # Counted in infeasible_periods only: 'stopped' counts the operator's stops.
            self._commanded = len(self._known)
            if self._known:
                self._publish(np.asarray(sorted(self._known), dtype=np.int32),
                              np.zeros((len(self._known), 2)), now_ns)
            return
        log_events(self.get_logger(), self._faults.resolved(_FILTER_STEP))
        self._periods += 1
        self._infeasible_periods += not result.feasible
        if result.yield_failed:
            log_events(self.get_logger(), [self._faults.occurred(
                'right of way', 'followers cannot yield',
                'the followers cannot yield to the leader: the cars in its way stopped, the '
                'leader braked only for an imminent contact')])
        else:
            log_events(self.get_logger(), self._faults.resolved('right of way'))
        self._min_clearance = min(self._min_clearance, result.min_clearance_m)
        for kind in ('pair', 'wall', 'speed'):
            self._counts[kind] += result.count(kind)
        missing = [robot_id for robot_id in stale_ids if robot_id not in present]
        self._counts['stale'] += len(missing)
        ids = np.concatenate([states.ids[controlled], np.asarray(missing, dtype=np.int32)])
        velocities = np.vstack([result.velocities[controlled], np.zeros((len(missing), 2))])
        self._commanded = len(ids)
        if len(ids):
            self._publish(ids, velocities, now_ns)

    def _report_staleness(self, site_stale: bool, stale_ids: list[int]) -> None:
        if site_stale != self._site_stale:
            if site_stale:
                self.get_logger().warning(
                    f'states of site {self._site} older than the timeout: every robot stopped')
            else:
                self.get_logger().info(f'states of site {self._site} fresh again')
        changed = site_stale != self._site_stale or stale_ids != self._stale_ids
        self._site_stale = site_stale
        self._stale_ids = stale_ids
        if changed:
            self._publish_status()

    def _publish_zeros(self, ids: list[int], kind: str) -> None:
        self._counts[kind] += len(ids)
        self._commanded = len(ids)
        if ids:
            self._publish(np.asarray(ids, dtype=np.int32), np.zeros((len(ids), 2)),
                          self.get_clock().now().nanoseconds)

    def _publish(self, ids: np.ndarray, velocities: np.ndarray, now_ns: int) -> None:
        self._commands_pub.publish(command_arrays.to_msg(command_arrays.SiteCommands(
            site=self._site, stamp_ns=now_ns, frame_id=self._frame_id,
            ids=ids.astype(np.int32), velocities=velocities)))

    # Status -----------------------------------------------------------------------------

    def _publish_status(self) -> None:
        log_events(self.get_logger(), self._faults.expire())
        msg = SafetyStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._frame_id
        msg.site = self._site
        msg.stopped = self._stopped
        msg.stale = self._site_stale
        msg.stale_ids = list(self._stale_ids)
        msg.robots = len(self._known)
        msg.commanded = self._commanded
        msg.pair_interventions = self._counts['pair']
        msg.wall_interventions = self._counts['wall']
        msg.speed_interventions = self._counts['speed']
        msg.stale_interventions = self._counts['stale']
        msg.stopped_interventions = self._counts['stopped']
        msg.periods = self._periods
        msg.infeasible_periods = self._infeasible_periods
        msg.min_clearance_m = float(self._min_clearance)
        self._status_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Run the safety filter node until shutdown (a start-up error: one log line, exit 1)."""
    run(SafetyFilterNode, args)


if __name__ == '__main__':
    main()
