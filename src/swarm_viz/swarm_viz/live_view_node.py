"""live_view: the sites' topics as a Foxglove live view, over the Foxglove WebSocket protocol.

Node module (rclpy). For every site of ``sites`` it subscribes to ``/<site>/states``,
``/<site>/remote/states`` (StateMatrix, taken serialized), ``/<site>/leader/path``,
``/<site>/bridge/link_stats`` and ``/<site>/controller/status``, and serves them with
foxglove-sdk on ``ws://host:port`` (see ``swarm_viz.outlet`` for the channels).

Each site of this project runs on its own ROS domain. One live_view can show sites of
several domains (parameter ``domains``): the node itself reads the sites of its own domain;
for every other domain it opens an rclpy context on that domain with a helper node
(``live_view_domain_<id>``), spun by its own executor thread. The callbacks only validate and
store a matrix (``swarm_viz.view``); the scene is drawn by a timer at ``scene_rate_hz`` and
only while a client is subscribed.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
import threading
from typing import Any

from nav_msgs.msg import Path
import rclpy
from rclpy.clock import Clock
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from swarm_msgs.msg import ControllerStatus, LinkStats, StateMatrix
from swarm_msgs_py import qos
from swarm_msgs_py.errors import MalformedStateMatrix
from swarm_msgs_py.node_kit import declare, Param, run
from swarm_viz import plots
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
)

# A viewer must never make a publisher wait or resend: best effort, a short queue. (The
# path is latched, so it is read with the publisher's LATCHED_QOS.)
VIEWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)


class _DomainTap:
    """A helper node on another ROS domain, spun by its own thread once ``start`` is called.

    Named ``<node>_domain_<id>`` (one process cannot log for two nodes of one name).
    """

    def __init__(self, domain_id: int, name: str, namespace: str) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(f'{name}_domain_{domain_id}', namespace=namespace,
                                      context=self.context, start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=self.node.get_name(),
                                        daemon=True)

    def start(self) -> None:
        """Start delivering callbacks."""
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        """Stop the thread, destroy the node, shut the context down."""
        self._executor.shutdown()
        if self._thread.is_alive():
            self._thread.join()
        self.node.destroy_node()
        self.context.try_shutdown()


class LiveViewNode(Node):
    """Serves the sites' scenes and plots to Foxglove clients."""

    def __init__(self, **kwargs: Any) -> None:
        """Check the parameters, start the server, subscribe; callbacks start last."""
        super().__init__('live_view', **kwargs)
        values = declare(self, PARAMETERS)
        config = config_from_parameters(values)
        groups = site_domains(config.sites, values.domains, self.context.get_domain_id())
        self._sites = config.sites
        self._view = LiveView(config)
        self._taps: list[_DomainTap] = []
        self._outlet = Outlet(config.sites, values.host, values.port,
                              self._view.resend_static)
        try:
            readers: list[tuple[Node, tuple[str, ...]]] = []
            for domain, sites in groups.items():
                if domain == self.context.get_domain_id():
                    readers.append((self, sites))
                else:
                    self._taps.append(_DomainTap(domain, self.get_name(),
                                                 self.get_namespace()))
                    readers.append((self._taps[-1].node, sites))
        except BaseException:
            self._close_parts()
            raise
        where = ', '.join(f'{site} on domain {domain}' for domain, sites in groups.items()
                          for site in sites)
        self.get_logger().info(
            f'serving {where} to Foxglove on ws://{values.host}:{self._outlet.port}')
        # Everything is built: from here on callbacks may arrive.
        for node, sites in readers:
            for site in sites:
                self._subscribe(node, site)
        self.create_timer(1.0 / values.scene_rate_hz, self._publish_scenes)
        for tap in self._taps:
            tap.start()

    @property
    def port(self) -> int:
        """The port the WebSocket server listens on."""
        return self._outlet.port

    def _subscribe(self, node: Node, site: str) -> None:
        clock = node.get_clock()
        for topic in STATE_TOPICS:
            node.create_subscription(StateMatrix, f'/{site}/{topic}',
                                     partial(self._on_states, clock, site, topic), VIEWER_QOS,
                                     raw=True)
        node.create_subscription(Path, f'/{site}/leader/path', partial(self._on_path, site),
                                 qos.LATCHED_QOS)
        node.create_subscription(LinkStats, f'/{site}/bridge/link_stats',
                                 self._plot(site, 'link_stats', plots.LINK_STATS), VIEWER_QOS)
        node.create_subscription(ControllerStatus, f'/{site}/controller/status',
                                 self._plot(site, 'controller_status', plots.CONTROLLER_STATUS),
                                 VIEWER_QOS)

    def _on_states(self, clock: Clock, site: str, topic: str, data: bytes) -> None:
        receive_ns = clock.now().nanoseconds
        try:
            record = self._view.receive_states(site, topic, data, receive_ns)
        except MalformedStateMatrix as error:
            self.get_logger().warning(f'/{site}/{topic}: matrix rejected: {error}',
                                      throttle_duration_sec=5.0)
            return
        self._outlet.log_plot(site, topic, record)

    def _on_path(self, site: str, msg: Path) -> None:
        stamp = msg.header.stamp
        self._view.receive_path(
            site, msg.header.frame_id,
            [(p.pose.position.x, p.pose.position.y) for p in msg.poses],
            stamp.sec * 1_000_000_000 + stamp.nanosec)

    def _plot(self, site: str, kind: str, stream: plots.Stream) -> Callable[[Any], None]:
        def log(msg: Any) -> None:
            stamp = msg.header.stamp
            self._outlet.log_plot(site, kind, stream.record(
                {name: getattr(msg, name) for name in stream.names},
                stamp.sec * 1_000_000_000 + stamp.nanosec))
        return log

    def _publish_scenes(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        for site in self._sites:
            if self._outlet.wants_scene(site):
                update = self._view.scene(site, now_ns)
                if update is not None:
                    self._outlet.log_scene(site, update)

    def _close_parts(self) -> None:
        for tap in self._taps:
            tap.close()
        self._outlet.close()

    def destroy_node(self) -> None:
        """Stop the helper nodes of other domains and the server, then the node."""
        self._close_parts()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run live_view until Ctrl-C; exit status 1 if it cannot start."""
    run(LiveViewNode, args)


if __name__ == '__main__':
    main()
