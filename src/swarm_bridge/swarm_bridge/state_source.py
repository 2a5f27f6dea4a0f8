"""ROS 2 node ``state_source``: a site's synthetic ``states`` for tests, benchmarks, demos.

Publishes a StateMatrix of ``robots`` robots circling the arena centre at ``rate_hz``, with
``seq`` counting up from 0 and the stamp at publish time. Not a simulator (use
testbed_drivers/fleet_sim for that): a known, cheap load for the bridge.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.qos import STATE_QOS
from swarm_msgs_py.state_matrix import fill_msg, SiteStates


class StateSource(Node):
    """Publish synthetic state matrices of one site."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters and start the publishing timer."""
        super().__init__('state_source', **kwargs)
        self.declare_parameter('site', 'site', ParameterDescriptor(
            description='site name written into every matrix', read_only=True))
        self.declare_parameter('robots', 10, ParameterDescriptor(
            description='number of robots', read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=10000, step=1)]))
        self.declare_parameter('rate_hz', 50.0, ParameterDescriptor(
            description='publishing rate, Hz', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=10000.0,
                                                     step=0.0)]))
        self._site = self.get_parameter('site').value
        self._count = self.get_parameter('robots').value
        self._ids = np.arange(self._count, dtype=np.int32)
        self._seq = 0
        self._pub = self.create_publisher(StateMatrix, 'states', STATE_QOS)
        self.create_timer(1.0 / self.get_parameter('rate_hz').value, self._publish)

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


def main(args: list[str] | None = None) -> int:
    """Run the source until interrupted."""
    rclpy.init(args=args)
    node = StateSource()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
