"""The runner's view of a site while an experiment runs: latest states and link statistics.

One ``SiteMonitor`` node per site, each on its own rclpy context (the site's ROS domain), spun
in a background thread; the runner reads the snapshot for its progress line.
"""

from __future__ import annotations

import threading
from typing import Any

from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_msgs_py.state_matrix import from_msg, MalformedStateMatrix, SiteStates


class SiteMonitor(Node):
    """Subscribes one site's ``states``, ``remote/states`` and ``bridge/link_stats``."""

    def __init__(self, site: str, context: Context) -> None:
        """Watch the site ``site`` (topics under ``/<site>/``) on ``context``."""
        super().__init__(f'experiment_monitor_{site}', namespace=f'/{site}', context=context)
        self.site = site
        self._lock = threading.Lock()
        self._own: SiteStates | None = None
        self._remote: dict[str, SiteStates] = {}
        self._links: dict[str, Any] = {}
        self.remote_received = 0
        self.rejected = 0
        self.create_subscription(StateMatrix, 'states', self._on_states, STATE_QOS)
        self.create_subscription(StateMatrix, 'remote/states', self._on_remote, STATE_QOS)
        self.create_subscription(LinkStats, 'bridge/link_stats', self._on_link, STATUS_QOS)

    def _convert(self, msg: StateMatrix) -> SiteStates | None:
        try:
            return from_msg(msg)
        except MalformedStateMatrix as error:
            self.rejected += 1
            self.get_logger().warning(f'malformed matrix ignored: {error}')
            return None

    def _on_states(self, msg: StateMatrix) -> None:
        states = self._convert(msg)
        if states is not None:
            with self._lock:
                self._own = states

    def _on_remote(self, msg: StateMatrix) -> None:
        states = self._convert(msg)
        if states is not None:
            with self._lock:
                self._remote[states.site] = states
                self.remote_received += 1

    def _on_link(self, msg: LinkStats) -> None:
        with self._lock:
            self._links[msg.peer] = msg

    def snapshot(self) -> tuple[SiteStates | None, dict[str, SiteStates], dict[str, Any]]:
        """Latest own matrix, latest matrix per remote site, latest LinkStats per peer."""
        with self._lock:
            return self._own, dict(self._remote), dict(self._links)


class MonitorThread:
    """Spins one SiteMonitor on its own executor in a daemon thread until ``stop``."""

    def __init__(self, monitor: SiteMonitor, context: Context) -> None:
        """Start spinning ``monitor`` (the thread starts last: it calls back at once)."""
        self.monitor = monitor
        self._context = context
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(monitor)
        self._thread = threading.Thread(target=self._spin, name=f'monitor-{monitor.site}',
                                        daemon=True)
        self._thread.start()

    @property
    def spinning(self) -> bool:
        """Whether the thread still spins the monitor (until ``stop``, or a callback failed)."""
        return self._thread.is_alive()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except ExternalShutdownException:
            pass

    def stop(self) -> None:
        """Stop spinning, destroy the node and shut its context down (bounded wait)."""
        self._context.try_shutdown()
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.monitor.destroy_node()
