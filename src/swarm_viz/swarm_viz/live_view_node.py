"""live_view: the sites' topics as a Foxglove live view, over the Foxglove WebSocket protocol.

Node module (rclpy). For every site of ``sites`` it subscribes to ``/<site>/states``,
``/<site>/remote/states`` (StateMatrix, taken serialized), ``/<site>/leader/path``,
``/<site>/bridge/link_stats`` and ``/<site>/controller/status``, and serves them with
foxglove-sdk on ``ws://host:port`` (see ``swarm_viz.outlet`` for the channels).

Each site of this project runs on its own ROS domain. One live_view can show sites of
several domains (parameter ``domains``): the subscriptions of each domain are held by a
reader node ``live_view_domain_<id>`` (in the node's own context for its own domain, in a
context of their own for the others).

The topics are read in batches, never a callback per message: rclpy's executor costs about
a millisecond of CPU per wake-up, and 50 Hz states and remote states of two sites would
wake it 200 times a second. No executor spins the reader nodes (their subscriptions only
fill their queues); one timer of this node, at ``scene_rate_hz``, takes every message
waiting on every subscription (the queues hold more than a second of 50 Hz), then draws the
scenes. A matrix's delay is timed with its DDS reception timestamp, so batching does not
change it. Nothing here makes a publisher wait (best effort, see VIEWER_QOS), and the whole
process runs at a raised niceness (parameter ``niceness``), so the control path's nodes on
the same machine get the CPU first.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from nav_msgs.msg import Path
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from swarm_msgs.msg import ControllerStatus, LinkStats, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import MalformedStateMatrix
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.node_kit import declare, Param, run
from swarm_viz import plots
from swarm_viz.niceness import yield_cpu
from swarm_viz.outlet import Outlet
from swarm_viz.view import (config_from_parameters, LiveView, site_domains, STATE_TOPICS)

PARAMETERS = (
    Param('sites', Parameter.Type.STRING_ARRAY,
          'sites to show, e.g. [ucla, uc]; each gets its own scene and plot topics'),
    Param('domains', Parameter.Type.INTEGER_ARRAY,
          'ROS domain id of each site, in the order of sites; empty: every site on this '
          "node's domain (ROS_DOMAIN_ID)"),
    Param('host', '127.0.0.1', 'address the WebSocket server binds; 0.0.0.0: every interface'),
    Param('port', 8765, 'WebSocket port; 0: any free port (logged)', low=0, high=65535),
    Param('arena_min', [0.0, 0.0],
          'arena corner with the smallest x, y, m: one pair for every site, or one pair per '
          'site in the order of sites; arena_min and arena_max empty: no outlines'),
    Param('arena_max', [3.0, 3.0], 'arena corner with the largest x, y, m (as arena_min)'),
    Param('frame_id', 'arena', 'frame of the arena outlines and of matrices that name none'),
    Param('body_shape', 'box', 'how a robot is drawn', choices=('box', 'cylinder')),
    Param('body_size', [0.06, 0.06, 0.03], 'robot body length (along the heading), width, '
          'height, m'),
    Param('scene_rate_hz', 20.0, 'scene updates per site per second at most', low=1.0,
          high=60.0),
    Param('stale_timeout_s', 1.0, 'robots of a matrix received longer ago than this leave '
          'the scene, s', low=0.05, high=60.0),
    Param('show_remote', True, 'draw the robots of remote/states (see-through) in each '
          "site's scene"),
    Param('niceness', 10, 'scheduling niceness of every thread of the process (0..19); above '
          "the control path's (0), the view only gets the CPU time the control path leaves",
          low=0, high=19),
)

# A viewer must never make a publisher wait or resend: best effort. The queue holds what
# arrives between two batches: more than a second of a 50 Hz topic (scene_rate_hz >= 1).
# (The path is latched, so it is read with the publisher's LATCHED_QOS.)
VIEWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)

Handler = Callable[[Any, dict[str, int]], None]


def waiting_messages(subscription: Subscription) -> Iterator[tuple[Any, dict[str, int]]]:
    """Take every message waiting on ``subscription``, with its info, as rclpy's executor does.

    The info holds ``source_timestamp`` and ``received_timestamp`` (ns, DDS clock).
    """
    while True:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        if taken is None:
            return
        yield taken


class _Readers:
    """The node holding the subscriptions of one ROS domain; no executor ever spins it.

    In ``context`` if given (the live_view node's own domain), else in a context of its own
    on ``domain_id``. Named ``<node>_domain_<id>`` (one process cannot log for two nodes of
    one name).
    """

    def __init__(self, domain_id: int, name: str, namespace: str,
                 context: Context | None = None) -> None:
        self._own_context = context is None
        if context is None:
            context = Context()
            rclpy.init(context=context, domain_id=domain_id)
        self.context = context
        self.node = rclpy.create_node(f'{name}_domain_{domain_id}', namespace=namespace,
                                      context=context, start_parameter_services=False)

    def close(self) -> None:
        """Destroy the node (and shut down its own context)."""
        self.node.destroy_node()
        if self._own_context:
            self.context.try_shutdown()


class LiveViewNode(Node):
    """Serves the sites' scenes and plots to Foxglove clients."""

    def __init__(self, **kwargs: Any) -> None:
        """Check the parameters, start the server, subscribe; callbacks start last."""
        super().__init__('live_view', **kwargs)
        values = declare(self, PARAMETERS)
        config = config_from_parameters(values)
        groups = site_domains(config.sites, values.domains, self.context.get_domain_id())
        yield_cpu(values.niceness)
        self._sites = config.sites
        self._view = LiveView(config)
        self._readers: list[_Readers] = []
        self._streams: list[tuple[Subscription, Handler]] = []
        # Rejected matrices, per topic and cause: a line when each starts and when it ends.
        self._faults = FaultLog()
        # The delay records of one batch, per (site, state topic).
        self._delays: dict[tuple[str, str], list[dict[str, Any]]] = {
            (site, topic): [] for site in config.sites for topic in STATE_TOPICS}
        self._outlet = Outlet(config.sites, values.host, values.port,
                              self._view.resend_static)
        try:
            own = self.context.get_domain_id()
            for domain in groups:
                self._readers.append(_Readers(domain, self.get_name(), self.get_namespace(),
                                              self.context if domain == own else None))
        except BaseException:
            self._close_parts()
            raise
        where = ', '.join(f'{site} on domain {domain}' for domain, sites in groups.items()
                          for site in sites)
        self.get_logger().info(
            f'serving {where} to Foxglove on ws://{values.host}:{self._outlet.port}')
        # Everything is built: the subscriptions may fill from here on, and the timer (last)
        # reads them.
        for readers, sites in zip(self._readers, groups.values()):
            for site in sites:
                self._subscribe(readers.node, site)
        self.create_timer(1.0 / values.scene_rate_hz, self._tick)

    @property
    def port(self) -> int:
        """The port the WebSocket server listens on."""
        return self._outlet.port

    def _subscribe(self, node: Node, site: str) -> None:
        streams: list[tuple[Any, str, Any, Handler, bool]] = [
            *((StateMatrix, topic, VIEWER_QOS, self._states_handler(site, topic), True)
              for topic in STATE_TOPICS),
            (Path, 'leader/path', qos.LATCHED_QOS, self._path_handler(site), False),
            (LinkStats, 'bridge/link_stats', VIEWER_QOS,
             self._plot_handler(site, 'link_stats', plots.LINK_STATS), False),
            (ControllerStatus, 'controller/status', VIEWER_QOS,
             self._plot_handler(site, 'controller_status', plots.CONTROLLER_STATUS), False)]
        for msg_type, topic, profile, handler, raw in streams:
            subscription = node.create_subscription(msg_type, f'/{site}/{topic}', handler,
                                                    profile, raw=raw)
            self._streams.append((subscription, handler))

    def _states_handler(self, site: str, topic: str) -> Handler:
        delays = self._delays[(site, topic)]

        def take(data: bytes, info: dict[str, int]) -> None:
            receive_ns = info['received_timestamp'] or self.get_clock().now().nanoseconds
            try:
                delays.append(self._view.receive_states(site, topic, data, receive_ns))
            except MalformedStateMatrix as error:
                log_events(self.get_logger(), [self._faults.occurred(
                    f'/{site}/{topic}', f'malformed {error.field}', f'matrix rejected: {error}')])
                return
            log_events(self.get_logger(), self._faults.resolved(f'/{site}/{topic}'))
        return take

    def _path_handler(self, site: str) -> Handler:
        def take(msg: Path, info: dict[str, int]) -> None:
            stamp = msg.header.stamp
            self._view.receive_path(
                site, msg.header.frame_id,
                [(p.pose.position.x, p.pose.position.y) for p in msg.poses],
                stamp.sec * 1_000_000_000 + stamp.nanosec)
        return take

    def _plot_handler(self, site: str, kind: str, stream: plots.Stream) -> Handler:
        def take(msg: Any, info: dict[str, int]) -> None:
            stamp = msg.header.stamp
            self._outlet.log_plot(site, kind, stream.record(
                {name: getattr(msg, name) for name in stream.names},
                stamp.sec * 1_000_000_000 + stamp.nanosec))
        return take

    def _tick(self) -> None:
        """Take every waiting message, send the delays, draw the scenes that have a client."""
        log_events(self.get_logger(), self._faults.expire())
        for subscription, handler in self._streams:
            for msg, info in waiting_messages(subscription):
                handler(msg, info)
        for (site, topic), delays in self._delays.items():
            if delays:
                self._outlet.log_plot(site, topic, plots.delay_batch(delays.copy()))
                delays.clear()
        now_ns = self.get_clock().now().nanoseconds
        for site in self._sites:
            if self._outlet.wants_scene(site):
                frame = self._view.scene(site, now_ns)
                if frame is not None:
                    self._outlet.log_scene(site, frame.message())

    def _close_parts(self) -> None:
        for readers in self._readers:
            readers.close()
        self._outlet.close()

    def destroy_node(self) -> None:
        """Destroy the reader nodes, stop the server, then destroy the node."""
        self._close_parts()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run live_view until Ctrl-C; exit status 1 if it cannot start."""
    run(LiveViewNode, args)


if __name__ == '__main__':
    main()
