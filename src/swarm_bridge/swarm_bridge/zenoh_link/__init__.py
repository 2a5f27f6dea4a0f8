"""The Zenoh transport of the bridge (pure of rclpy; imports zenoh).

- ``keys``: key expressions (zenoh-bridge-ros2dds's mapping of ROS names) and the stamps and
  clock echoes that travel beside a matrix;
- ``config``: ``ZenohLinkConfig`` and the Zenoh configurations of a site and a router, with
  mutual TLS and the access control (each site publishes only under its own keys);
- ``engine``: ``ZenohEngine``, the ``swarm_bridge.transport.Transport`` over one session;
- ``router``: the ``router`` command, a Zenoh router from the same library.
"""

from swarm_bridge.zenoh_link.config import access_control, ZenohLinkConfig
from swarm_bridge.zenoh_link.engine import ZenohEngine
from swarm_bridge.zenoh_link.keys import Stamps, states_key
from swarm_bridge.zenoh_link.router import open_router

__all__ = ['Stamps', 'ZenohEngine', 'ZenohLinkConfig', 'access_control', 'open_router',
           'states_key']
