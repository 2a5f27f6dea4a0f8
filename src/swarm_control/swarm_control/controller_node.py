"""The per-site swarm controller node (executable ``controller``).

(Over 400 lines: one node, whose parameter table and RViz markers take 150 of them; the
step itself is ``control``'s.)

Subscribes to ``states`` (this site's robots) and ``remote/<peer>/states`` for each of
``peer_sites`` (other sites' robots as the bridge republishes them; ``remote/states``, every
peer's on one topic, when ``peer_sites`` is empty), merges them by (site, id), leaves out
matrices older than ``stale_timeout_s`` (remote ones: ``remote_stale_timeout_s``), predicts
the delayed ones to now (``prediction``), steps the paper's model at ``rate_hz`` (and at once
when a fresh matrix of a site the last step left out arrives) and publishes ``commands`` for
this site's followers only (never the leader). Publishes ``controller/status`` at 1 Hz and
``swarm/markers`` at ``markers_rate_hz``. The math lives in the pure modules ``state_book``
(merging), ``control`` (the model step), ``limits`` (command limits), ``plausibility`` (what
an incoming matrix may hold) and ``swarm_msgs_py.fault_log`` (one line when a fault starts,
one when it ends, per cause).
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import Point
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_control import control, model, plausibility, prediction, units
from swarm_control.errors import ControlError, ImplausibleStates, SettingsError
from swarm_control.limits import MAX_CONTROL_POINT_M, TurnLimiter
from swarm_control.state_book import MergedSwarm, StateBook
from swarm_msgs.msg import CommandArray, ControllerStatus, StateMatrix
from swarm_msgs_py import commands as command_arrays
from swarm_msgs_py import qos
from swarm_msgs_py import state_matrix
from swarm_msgs_py.fault_log import END, FaultEvent, FaultLog, START
from swarm_msgs_py.node_kit import current, declare, Param, run
from visualization_msgs.msg import Marker, MarkerArray

_GAINS = model.MorseParams()
_GAIN_HELP = {
    'C0': 'velocity alignment gain, 1/model time',
    'Cl': 'leader attraction gain, 1/model time^2',
    'Cr': 'Morse repulsion strength, model length^2/time^2',
    'Ca': 'Morse attraction strength, model length^2/time^2',
    'lr': 'Morse repulsion length, model length',
    'la': 'Morse attraction length, model length',
    'alpha': 'self-propulsion gain, 1/model time',
    'beta': 'nonlinear friction gain, model time/length^2'}

PARAMETERS = (
    Param('site', 'ucla', 'This site, as in StateMatrix.site of the local states'),
    Param('rate_hz', 20.0, 'Model steps (and command messages) per second, Hz',
          low=1.0, high=200.0),
    Param('markers_rate_hz', 5.0, 'swarm/markers messages per second, Hz', low=0.1, high=50.0),
    *(Param(name, getattr(_GAINS, name), f'Model gain {name}: {_GAIN_HELP[name]}',
            low=1e-6 if name in ('lr', 'la') else 0.0, high=1e4, live=True)
      for name in control.GAIN_NAMES),
    Param('length_scale_m', units.DEFAULT_LENGTH_SCALE_M,
          'Swarm-frame metres per model length unit (arena metres with identity frame maps)',
          low=1e-4, high=100.0, live=True),
    Param('time_scale_s', units.DEFAULT_TIME_SCALE_S, 'Seconds per model time unit',
          low=1e-3, high=100.0, live=True),
    Param('stale_timeout_s', 0.5,
          'Local states older than this (header stamp vs node clock) are left out, s',
          low=0.01, high=60.0, live=True),
    Param('max_speed_mps', 0.3, 'Largest commanded speed, m/s', low=0.001, high=10.0,
          live=True),
    Param('max_turn_rate_rps', 3.0,
          "Largest heading change of the commands per second (from the robot's previous "
          'command), rad/s', low=0.01, high=1000.0, live=True),
    Param('arena_min', (0.0, 0.0),
          'Lower-left corner [x, y] of the allowed area, arena frame, m', live=True),
    Param('arena_max', (3.0, 3.0),
          'Upper-right corner [x, y] of the allowed area, arena frame, m', live=True),
    Param('arena_margin_m', 0.1,
          'Within this distance of a wall, velocity toward it is removed, m',
          low=0.0, high=10.0, live=True),
    Param('integrator', 'rk4', 'Model integrator over one control period',
          choices=model.INTEGRATORS, live=True),
    Param('extrapolate_states', True,
          'Predict every state to now at its measured velocity (x + v age), compensating '
          'tracker and link delay', live=True),
    Param('remote_prediction', control.OPTIONAL_SETTINGS['remote_prediction'],
          'With extrapolate_states, how remote robots are predicted to now: model (the '
          "whole swarm integrated by the model from the remote states' stamp, the local "
          'robots from their history), model_remote (only the remote robots integrated) '
          'or linear (x + v age)', choices=prediction.PREDICTIONS, live=True),
    Param('remote_stale_timeout_s', control.OPTIONAL_SETTINGS['remote_stale_timeout_s'],
          'Remote states older than this (they carry the link delay) are left out, s',
          low=0.01, high=60.0, live=True),
    Param('cutoff', 0.0, 'Morse interaction cutoff, model length units; 0 = all pairs',
          low=0.0, high=1e6, live=True),
    Param('max_robots', control.OPTIONAL_SETTINGS['max_robots'],
          'Most robots in one incoming matrix; a larger one is rejected unread',
          low=1, high=100_000, live=True),
    Param('input_margin_m', control.OPTIONAL_SETTINGS['input_margin_m'],
          'Incoming positions may lie this far outside [arena_min, arena_max], m',
          low=0.0, high=100.0, live=True),
    Param('max_input_speed_mps', control.OPTIONAL_SETTINGS['max_input_speed_mps'],
          'Largest plausible measured speed in an incoming matrix, m/s', low=0.01, high=100.0,
          live=True),
    Param('clock_tolerance_s', control.OPTIONAL_SETTINGS['clock_tolerance_s'],
          'An incoming stamp may be this far ahead of the node clock, s', low=0.0, high=60.0,
          live=True),
    Param('control_point_m', control.OPTIONAL_SETTINGS['control_point_m'],
          "The local robots' drivers track the point this far ahead of each centre "
          '(their tracking_point_m: change both together), m; 0: they track the centre',
          low=0.0, high=MAX_CONTROL_POINT_M, live=True),
    Param('site_control_points', Parameter.Type.STRING_ARRAY,
          'site=metres for the sites whose robots track another point than control_point_m',
          live=True),
    Param('filtered_commands', False,
          'A safety filter sends the robots the commands (its output on topic '
          'filtered_commands): the control points move at those, not at this '
          "controller's own commands"),
    Param('peer_sites', Parameter.Type.STRING_ARRAY,
          'The other sites, one subscription each (remote/<peer>/states, a history of one '
          'per site); empty: every peer on remote/states (right for one peer)'),
    Param('site_frame_maps', Parameter.Type.STRING_ARRAY,
          "site=scale,rotation_rad,offset_x,offset_y: each site's map from its arena frame "
          'to the swarm frame the model runs in (swarm_msgs_py.frame_map); a site not '
          'listed: identity. Give every site the same list', live=True),
)
"""The controller's parameters; the live ones are ``control.SETTING_NAMES``."""

# Marker colours (RGB) per site, as in the paper's figures; other sites get the next ones.
_SITE_RGB = {'ucla': (0.1, 0.3, 1.0), 'uc': (1.0, 0.15, 0.1)}
_EXTRA_RGB = ((0.1, 0.7, 0.2), (1.0, 0.6, 0.0), (0.6, 0.2, 0.8), (0.5, 0.3, 0.1))
_ROBOT_DIAMETER_M = 0.06
# Site names in log lines come from the input: at most this many characters of them.
_SITE_SHOWN_CHARS = 40
_MODEL_STEP = 'model step'


class ControllerNode(Node):
    """Steps the swarm model over local and remote robots and commands the local followers."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters and build the state, then the publishers, then the callbacks.

        Raises:
            ControlError: ``site`` is empty, or the settings are inconsistent.
            ParameterError: A parameter is out of its range or of the wrong type.

        """
        super().__init__('controller', **kwargs)
        values = declare(self, PARAMETERS)
        if not values.site:
            raise SettingsError('parameter site must not be empty')
        self._site: str = values.site
        peer_sites = list(values.peer_sites)
        if self._site in peer_sites or len(set(peer_sites)) != len(peer_sites) \
                or not all(peer_sites):
            raise SettingsError(f'parameter peer_sites {peer_sites}: other sites, each once '
                                f'(not this site {self._site!r}, none empty)')
        self._config = control.ControllerConfig.from_values(
            {name: values[name] for name in control.SETTING_NAMES})
        self._period_s = 1.0 / values.rate_hz
        self._book = StateBook(self._site, history_s=_history_s(self._config))
        self._merged_sites: set[str] = set()  # Sites seen on remote/states.
        self._limiter = TurnLimiter(sent_by_filter=values.filtered_commands)
        self._steps = 0
        self._skipped_steps = 0
        self._rejected = 0
        self._faults = FaultLog()
        # Sites whose states fed the last step when it failed (listed stale in the status).
        self._failed_sites: dict[str, float] = {}
        self._stale_reported: set[str] = set()
        self._leader_known: bool | None = None
        self._waiting_reported = False
        self._last_swarm: MergedSwarm | None = None
        # The sites whose states the last step used (none when it could not step).
        self._fed_sites: set[str] = set()

        self._commands_pub = self.create_publisher(CommandArray, 'commands', qos.COMMAND_QOS)
        self._status_pub = self.create_publisher(
            ControllerStatus, 'controller/status', qos.STATUS_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, 'swarm/markers', qos.STATUS_QOS)

        # Last: everything that can call back, once every piece of state above exists.
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.create_subscription(StateMatrix, 'states', self._on_local_states,
                                 qos.LATEST_STATE_QOS)
        # One topic per peer site, each with a history of one: a site's newest matrix is
        # never replaced by another site's before it is read. Without peer_sites, the
        # bridge's merged remote/states (one peer: the same thing).
        for peer in peer_sites:
            self.create_subscription(
                StateMatrix, f'remote/{peer}/states',
                lambda msg, peer=peer: self._on_remote_states(msg, peer), qos.LATEST_STATE_QOS)
        if not peer_sites:
            self.create_subscription(
                StateMatrix, 'remote/states', self._on_remote_states, qos.LATEST_STATE_QOS)
        if values.filtered_commands:
            self.create_subscription(CommandArray, 'filtered_commands',
                                     self._on_filtered_commands, qos.COMMAND_QOS)
        self._step_timer = self.create_timer(self._period_s, self._step)
        self.create_timer(1.0, self._publish_status)
        self.create_timer(1.0 / values.markers_rate_hz, self._publish_markers)
        self.get_logger().info(
            f'controller of site {self._site}: {values.rate_hz:g} Hz, '
            f'{self._config.scale.length_scale_m:g} m and {self._config.scale.time_scale_s:g} s '
            f'per model unit, {self._config.integrator}')

    # Parameters -------------------------------------------------------------------------

    def _settings(self, changes: dict[str, Any]) -> dict[str, Any]:
        values = current(self, control.SETTING_NAMES)
        values.update(changes)
        return values

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in control.SETTING_NAMES}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            control.ControllerConfig.from_values(self._settings(changes))
        except ControlError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if any(p.name in control.SETTING_NAMES for p in parameters):
            self._config = control.ControllerConfig.from_values(self._settings({}))
            self._book.history_s = _history_s(self._config)
            self.get_logger().info(
                'settings changed: ' + ', '.join(f'{p.name}={p.value}' for p in parameters))

    # Inputs -----------------------------------------------------------------------------

    def _convert(self, msg: StateMatrix, topic: str, now_ns: int,
                 expected_site: str | None = None) -> state_matrix.SiteStates | None:
        """Check and convert ``msg``; None (rejected and logged) if it cannot be used."""
        source = f'matrices on {topic} from site {_shown(msg.site)}'
        limits = self._config.plausibility
        try:
            # Before any conversion: a 10,000-robot matrix costs nothing more than its lengths.
            plausibility.check_count(
                (len(msg.ids), len(msg.x), len(msg.y), len(msg.vx), len(msg.vy),
                 len(msg.theta)), limits)
            states = state_matrix.from_msg(msg, expected_site)
            plausibility.check_states(states, now_ns, limits)
        except state_matrix.MalformedStateMatrix as error:
            self._reject(source, f'malformed {error.field}', str(error), now_ns)
            return None
        except ImplausibleStates as error:
            self._reject(source, error.cause, str(error), now_ns)
            return None
        if expected_site is None and states.site == self._site:
            self._reject(source, 'claims this site',
                         f'claims this site {self._site!r} on remote/states', now_ns)
            return None
        self._log_faults(self._faults.resolved(source))
        return states

    def _reject(self, source: str, cause: str, detail: str, now_ns: int) -> None:
        self._rejected += 1
        event = self._faults.occurred(source, cause, f'rejected: {detail}', now_ns * 1e-9)
        if event is not None:
            self._log_faults([event])

    def _log_faults(self, events: list[FaultEvent]) -> None:
        for event in events:
            if event.kind == END:
                self.get_logger().info(event.describe())
            elif event.kind == START:
                self.get_logger().error(event.describe())
            else:
                self.get_logger().warning(event.describe())

    def _on_local_states(self, msg: StateMatrix) -> None:
        now_ns = self.get_clock().now().nanoseconds
        states = self._convert(msg, 'states', now_ns, expected_site=self._site)
        if states is not None and self._book.update_local(
                states, now_ns=now_ns, clock_tolerance_ns=self._clock_tolerance_ns()):
            self._step_if_left_out(self._site, states, now_ns)

    def _on_remote_states(self, msg: StateMatrix, peer: str | None = None) -> None:
        now_ns = self.get_clock().now().nanoseconds
        topic = 'remote/states' if peer is None else f'remote/{peer}/states'
        states = self._convert(msg, topic, now_ns, expected_site=peer)
        if states is not None and peer is None and states.site not in self._merged_sites:
            self._merged_sites.add(states.site)
            if len(self._merged_sites) == 2:  # Said once: the second site is the problem.
                self.get_logger().warning(
                    f'remote/states carries sites {sorted(self._merged_sites)} and '
                    "peer_sites is empty: with a history of one, a site's newest matrix can "
                    "be replaced by another's before it is read; list them in peer_sites")
        if states is not None and self._book.update_remote(
                states, now_ns=now_ns, clock_tolerance_ns=self._clock_tolerance_ns()):
            self._step_if_left_out(states.site, states, now_ns)

    def _step_if_left_out(self, site: str, states: state_matrix.SiteStates,
                          now_ns: int) -> None:
        """Step at once if ``site``'s fresh ``states`` were missing from the last step.

        After bad, stale or no input the first good matrix is used when it arrives, not up
        to a period later at the next tick (the timer's phase is arbitrary); the period
        restarts from this step, so the step rate stays ``rate_hz``.
        """
        if site in self._fed_sites:
            return
        if (now_ns - states.stamp_ns) * 1e-9 > self._stale_timeout_s(site):
            return  # left out again by the merge: no reason to step now
        self._step_timer.reset()
        self._step()

    def _on_filtered_commands(self, msg: CommandArray) -> None:
        try:
            commands = command_arrays.read_msg(msg, self._site)
        except command_arrays.MalformedCommandArray as error:
            now_ns = self.get_clock().now().nanoseconds
            self._reject('commands on filtered_commands', 'malformed', str(error), now_ns)
            return
        self._limiter.remember_sent(commands.ids, commands.velocities,
                                    self.get_clock().now().nanoseconds * 1e-9)

    def _clock_tolerance_ns(self) -> int:
        return int(self._config.plausibility.clock_tolerance_s * 1e9)

    # Control ----------------------------------------------------------------------------

    def _step(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        config = self._config
        swarm = self._book.merge(now_ns, config.stale_timeout_s,
                                 extrapolate=config.merge_extrapolates,
                                 remote_stale_timeout_s=config.remote_stale_timeout_s)
        self._report_staleness(self._book.stale_ages)
        self._last_swarm = swarm
        self._fed_sites = (set() if swarm is None
                           else set(self._book.known_sites) - set(self._book.stale_ages))
        if swarm is None:
            self._skipped_steps += 1
            if not self._waiting_reported and self._site not in self._book.stale_ages:
                self.get_logger().warning(
                    f'no states of site {self._site} received yet on states: not commanding')
                self._waiting_reported = True
            return
        self._report_leader(swarm.leader_index is not None)
        ids = swarm.ids[control.followers(swarm)]
        try:
            result = control.follower_commands(
                swarm, config.params, config.scale, self._period_s, config.limits,
                method=config.integrator, cutoff=config.cutoff, limiter=self._limiter,
                now_s=now_ns * 1e-9, control_point_m=config.control_point_m,
                site_points=config.site_points, frame_maps=config.frame_maps,
                predict=config.predict)
            message = command_arrays.to_msg(command_arrays.SiteCommands(
                site=self._site, stamp_ns=now_ns, frame_id=swarm.frame_id, ids=result.ids,
                velocities=result.velocities))
        except (ControlError, command_arrays.MalformedCommandArray) as error:
            # The invariant: never silent while the status says fresh. The robots get the
            # defined safe command (stop), the status lists this step's sites as stale.
            zeros = np.zeros((len(ids), 2))
            self._commands_pub.publish(command_arrays.to_msg(command_arrays.SiteCommands(
                site=self._site, stamp_ns=now_ns, frame_id=swarm.frame_id, ids=ids,
                velocities=zeros)))
            # What was sent: a robot tracking its control point is stopping, not moving on
            # at its last command (the model takes that as its velocity next step).
            self._limiter.remember(ids, zeros, now_ns * 1e-9)
            ages = self._book.ages(now_ns)
            self._failed_sites = {site: ages[site] for site in dict.fromkeys(swarm.sites)}
            self._skipped_steps += 1
            event = self._faults.occurred(
                _MODEL_STEP, 'unusable commands',
                f'unusable commands ({error}); the followers are sent zero velocity',
                now_ns * 1e-9)
            if event is not None:
                self._log_faults([event])
            return
        self._commands_pub.publish(message)
        self._failed_sites = {}
        self._log_faults(self._faults.resolved(_MODEL_STEP))
        self._steps += 1

    def _stale_timeout_s(self, site: str) -> float:
        """Return the age past which ``site``'s states are left out (local or remote), s."""
        config = self._config
        return config.stale_timeout_s if site == self._site else config.remote_stale_timeout_s

    def _report_staleness(self, stale: dict[str, float]) -> None:
        for site in sorted(set(stale) - self._stale_reported):
            self.get_logger().warning(
                f'states of site {site} are {stale[site]:.2f} s old '
                f'(> {self._stale_timeout_s(site):g} s): left out until fresh ones arrive')
        for site in sorted(self._stale_reported - set(stale)):
            self.get_logger().info(f'states of site {site} are fresh again')
        self._stale_reported = set(stale)

    def _report_leader(self, known: bool) -> None:
        if known == self._leader_known:
            return
        if known:
            self.get_logger().info('leader state known: followers track the leader')
        else:
            self.get_logger().warning(
                'no fresh leader state: followers flock without the leader term')
        self._leader_known = known

    # Outputs ----------------------------------------------------------------------------

    def _publish_status(self) -> None:
        self._log_faults(self._faults.expire(self.get_clock().now().nanoseconds * 1e-9))
        msg = ControllerStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._last_swarm.frame_id if self._last_swarm else 'arena'
        msg.site = self._site
        swarm = self._last_swarm
        msg.local_robots = swarm.local_count if swarm else 0
        msg.remote_robots = swarm.remote_count if swarm else 0
        msg.leader_known = bool(swarm is not None and swarm.leader_index is not None)
        stale = {**self._failed_sites, **self._book.stale_ages}
        msg.stale_sites = sorted(stale)
        msg.stale_ages = [float(stale[site]) for site in msg.stale_sites]
        msg.steps = self._steps
        msg.skipped_steps = self._skipped_steps
        self._status_pub.publish(msg)

    def _publish_markers(self) -> None:
        swarm = self._last_swarm
        if swarm is None:
            return
        stamp = self.get_clock().now().to_msg()
        markers = [Marker(action=Marker.DELETEALL)]
        palette = _site_palette(swarm.sites)
        # Every robot where it plays in this site's arena: its site's map into the swarm
        # frame, then this site's map back.
        maps = self._config.frame_maps
        view = control.to_swarm_frame(swarm, swarm.positions, swarm.velocities, maps)
        back = control.local_frame_map(swarm, maps).inverse()
        positions, velocities = back.positions(view.positions), back.velocities(view.velocities)
        for index, (site, robot_id) in enumerate(zip(swarm.sites, swarm.ids)):
            x, y = (float(v) for v in positions[index])
            vx, vy = (float(v) for v in velocities[index])
            rgb = (0.0, 0.0, 0.0) if index == swarm.leader_index else palette[site]
            frame_id = swarm.frame_id
            if index == swarm.leader_index:
                cross = _marker(Marker.LINE_LIST, 'leader', index, stamp, frame_id, rgb)
                cross.scale.x = 0.02
                half = _ROBOT_DIAMETER_M
                cross.points = [Point(x=x - half, y=y - half), Point(x=x + half, y=y + half),
                                Point(x=x - half, y=y + half), Point(x=x + half, y=y - half)]
                markers.append(cross)
            else:
                sphere = _marker(Marker.SPHERE, f'robots/{site}', index, stamp, frame_id, rgb)
                sphere.pose.position.x, sphere.pose.position.y = x, y
                sphere.scale.x = sphere.scale.y = sphere.scale.z = _ROBOT_DIAMETER_M
                markers.append(sphere)
            label = _marker(Marker.TEXT_VIEW_FACING, 'labels', index, stamp, frame_id, rgb)
            label.pose.position.x, label.pose.position.y = x, y + _ROBOT_DIAMETER_M
            label.pose.position.z = 0.05
            label.scale.z = 0.05
            label.text = f'{site}/{int(robot_id)}'
            markers.append(label)
            arrow = _marker(Marker.ARROW, 'velocity', index, stamp, frame_id, rgb)
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.01, 0.02, 0.02
            arrow.points = [Point(x=x, y=y), Point(x=x + vx, y=y + vy)]
            markers.append(arrow)
        self._markers_pub.publish(MarkerArray(markers=markers))


def _history_s(config: control.ControllerConfig) -> float:
    """Return how long the book keeps local matrices: the oldest usable remote age, + 0.5 s."""
    return config.remote_stale_timeout_s + 0.5


def _marker(kind: int, namespace: str, index: int, stamp: Any, frame_id: str,
            rgb: tuple[float, float, float]) -> Marker:
    item = Marker(type=kind, action=Marker.ADD, ns=namespace, id=index)
    item.header.stamp = stamp
    item.header.frame_id = frame_id
    item.pose.orientation.w = 1.0
    item.color.r, item.color.g, item.color.b, item.color.a = (*rgb, 1.0)
    return item


def _shown(site: str) -> str:
    """Return ``site`` quoted for a log line, cut to ``_SITE_SHOWN_CHARS``."""
    if len(site) <= _SITE_SHOWN_CHARS:
        return repr(site)
    return repr(site[:_SITE_SHOWN_CHARS]) + f'... ({len(site)} characters)'


def _site_palette(sites: tuple[str, ...]) -> dict[str, tuple[float, float, float]]:
    extra = iter(_EXTRA_RGB)
    palette: dict[str, tuple[float, float, float]] = {}
    for site in dict.fromkeys(sites):
        palette[site] = _SITE_RGB.get(site) or next(extra, (0.5, 0.5, 0.5))
    return palette


def main(args: list[str] | None = None) -> None:
    """Run the controller node until shutdown (a start-up error: one log line, exit 1)."""
    run(ControllerNode, args)


if __name__ == '__main__':
    main()
