"""swarm_viz: the sites live in Foxglove (the ``live_view`` node) and its layout.

Modules (pure unless marked; the pure ones import neither rclpy nor messages):

- ``scene``: robots (body and heading), leaders, the leader's path and the arena outline as
  ``foxglove.SceneUpdate`` entity dicts; site colours (``Palette``), ``Body``, ``Arena``.
- ``view``: ``LiveView``, the newest matrices and path of every shown site between ROS
  callbacks and scene updates (thread-safe, cheap to feed); the checks of live_view's
  parameters (``config_from_parameters``, ``site_domains``, ``arenas_for``).
- ``plots``: the JSON records and schemas of the plot channels (link statistics, controller
  status, matrix delay).
- ``encode``: scene dicts to foxglove-sdk messages (imports foxglove-sdk).
- ``outlet``: the foxglove-sdk WebSocket server and every site's channels (imports
  foxglove-sdk).
- ``layout``: the Foxglove layout and the ``live_view_layout`` command (imports foxglove-sdk).
- ``live_view_node`` (node, rclpy): the ``live_view`` node.
- ``errors``: ``VizError``.

This module imports only ``errors``, ``scene``, ``plots`` and ``view`` (no foxglove-sdk, no
rclpy).
"""

from swarm_viz.errors import VizError
from swarm_viz.plots import CONTROLLER_STATUS, delay_record, LINK_STATS, MATRIX_DELAY, Stream
from swarm_viz.scene import (Arena, arena_entity, Body, leader_entity, Palette, path_entity,
                             robot_entities)
from swarm_viz.view import (check_sites, config_from_parameters, LiveView, site_domains,
                            ViewConfig)

__all__ = [
    'Arena', 'arena_entity', 'Body', 'check_sites', 'config_from_parameters',
    'CONTROLLER_STATUS', 'delay_record', 'leader_entity', 'LINK_STATS', 'LiveView',
    'MATRIX_DELAY', 'Palette', 'path_entity', 'robot_entities', 'site_domains', 'Stream',
    'VizError', 'ViewConfig',
]
