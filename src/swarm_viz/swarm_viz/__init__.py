"""swarm_viz: the sites live in Foxglove (the ``live_view`` node) and its layout.

Modules (pure unless marked; the pure ones import neither rclpy nor messages):

- ``scene``: robots (body and heading arrow), leaders, the leader's path and the arena
  outline as ``foxglove.SceneEntity`` messages built from plain sequences (``Swarm``); site
  colours (``Palette``), ``Body``, ``Arena``.
- ``view``: ``LiveView``, the newest matrices and path of every shown site between their
  reception and the scene updates (``SceneFrame``); the checks of live_view's parameters
  (``config_from_parameters``, ``site_domains``, ``arenas_for``).
- ``plots``: the JSON records and schemas of the plot channels (link statistics, controller
  status, matrix delay).
- ``outlet``: the foxglove-sdk WebSocket server and every site's channels.
- ``layout``: the Foxglove layout and the ``live_view_layout`` command.
- ``niceness``: ``yield_cpu``, the whole process at a raised niceness.
- ``live_view_node`` (node, rclpy): the ``live_view`` node.
- ``errors``: ``VizError``.

This module imports ``errors``, ``plots``, ``scene`` and ``view`` (foxglove-sdk's message
types, never rclpy).
"""

from swarm_viz.errors import VizError
from swarm_viz.plots import CONTROLLER_STATUS, delay_record, LINK_STATS, MATRIX_DELAY, Stream
from swarm_viz.scene import (Arena, arena_entity, Body, leader_entity, Palette, path_entity,
                             robot_entities, Swarm)
from swarm_viz.view import (check_sites, config_from_parameters, LiveView, SceneFrame,
                            site_domains, ViewConfig)

__all__ = [
    'Arena', 'arena_entity', 'Body', 'check_sites', 'config_from_parameters',
    'CONTROLLER_STATUS', 'delay_record', 'leader_entity', 'LINK_STATS', 'LiveView',
    'MATRIX_DELAY', 'Palette', 'path_entity', 'robot_entities', 'SceneFrame', 'site_domains',
    'Stream', 'Swarm', 'VizError', 'ViewConfig',
]
