"""ROS 2 node ``state_source``: a site's synthetic ``states``, a stand-in for its tracker.

Publishes a StateMatrix of ``robots`` robots circling the arena point (2, 1.5) at
``rate_hz``, with ``seq`` counting up from 0 and the stamp at publish time. A known, cheap
load for the bridge: its tests, the benchmark, and a lab checking its link without robots.
Not a simulator (testbed_drivers/fleet_sim is).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rclpy.node import Node
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.node_kit import declare, Param, run
from swarm_msgs_py.qos import STATE_QOS
from swarm_msgs_py.state_matrix import fill_msg, SiteStates

PARAMETERS = (
    Param('site', 'site', 'site name written into every matrix'),
    Param('robots', 10, 'number of robots', low=0, high=10000),
    Param('rate_hz', 50.0, 'publishing rate, Hz', low=0.1, high=10000.0),
)


class StateSource(Node):
    """Publish synthetic state matrices of one site."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, then start the publishing timer."""
        super().__init__('state_source', **kwargs)
        values = declare(self, PARAMETERS)
        self._site = values.site
        self._count = values.robots
        self._ids = np.arange(self._count, dtype=np.int32)
        self._seq = 0
        self._pub = self.create_publisher(StateMatrix, 'states', STATE_QOS)
        self.create_timer(1.0 / values.rate_hz, self._publish)
        self.get_logger().info(f'state source of site {self._site}: {self._count} robots at '
                               f'{values.rate_hz:g} Hz')

    def _publish(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        angle = now_ns * 1e-9 * 0.2 + self._ids * (2 * math.pi / max(self._count, 1))
        positions = np.column_stack((2.0 + np.cos(angle), 1.5 + np.sin(angle)))
        velocities = np.column_stack((-0.2 * np.sin(angle), 0.2 * np.cos(angle)))
        states = SiteStates(
            site=self._site, seq=self._seq, stamp_ns=now_ns, frame_id='arena', leader_id=-1,
            ids=self._ids, positions=positions, velocities=velocities,
            theta=np.arctan2(velocities[:, 1], velocities[:, 0]))
        self._pub.publish(fill_msg(states, StateMatrix()))
        self._seq += 1


def main(args: list[str] | None = None) -> None:
    """Run the source until interrupted; exit status 1 if it cannot start."""
    run(StateSource, args)


if __name__ == '__main__':
    main()
