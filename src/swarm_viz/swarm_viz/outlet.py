"""live_view's Foxglove WebSocket server (foxglove-sdk) and its channels, per site.

Pure module: foxglove-sdk, no rclpy. Channels of site ``<site>`` (topics as Foxglove shows
them):

- ``/<site>/viz/scene``: ``foxglove.SceneUpdate`` (protobuf, encoded by the SDK), see
  ``swarm_viz.scene``;
- ``/<site>/viz/link_stats``, ``/<site>/viz/controller_status``: JSON, see ``swarm_viz.plots``;
- ``/<site>/viz/delay/states``, ``/<site>/viz/delay/remote_states``: JSON, the age of every
  matrix received on ``states`` / ``remote/states``, in batches (``plots.delay_batch``).

Logging to a channel is thread-safe and never waits for a client: the SDK queues each
message per subscribed client (``message_backlog_size``, oldest dropped first) and writes it
from its own threads. A channel without a subscriber costs nothing: nothing is encoded.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import foxglove
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import SceneUpdate
from foxglove.websocket import ChannelView, Client, ServerListener
from swarm_viz import plots
from swarm_viz.errors import VizError

SERVER_NAME = 'swarmnet live_view'
# Plot channel kinds: (topic under /<site>/viz/, JSON schema).
PLOT_CHANNELS = {'link_stats': ('link_stats', plots.LINK_STATS.schema()),
                 'controller_status': ('controller_status', plots.CONTROLLER_STATUS.schema()),
                 'states': ('delay/states', plots.DELAY_BATCH_SCHEMA),
                 'remote/states': ('delay/remote_states', plots.DELAY_BATCH_SCHEMA)}


def scene_topic(site: str) -> str:
    """Return the Foxglove topic of a site's scene."""
    return f'/{site}/viz/scene'


def plot_topic(site: str, kind: str) -> str:
    """Return the Foxglove topic of a site's plot channel ``kind`` (a ``PLOT_CHANNELS`` key)."""
    return f'/{site}/viz/{PLOT_CHANNELS[kind][0]}'


class _Subscriptions(ServerListener):
    """Tells the owner which site's scene a client has just subscribed to."""

    def __init__(self, scene_sites: dict[str, str], on_scene_subscribe: Callable[[str], None]
                 ) -> None:
        self._scene_sites = scene_sites
        self._on_scene_subscribe = on_scene_subscribe

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        """Pass on a subscription to a scene channel."""
        site = self._scene_sites.get(channel.topic)
        if site is not None:
            self._on_scene_subscribe(site)


class Outlet:
    """The server and every site's channels; started on construction, stopped by ``close``."""

    def __init__(self, sites: Sequence[str], host: str, port: int,
                 on_scene_subscribe: Callable[[str], None] = lambda site: None) -> None:
        """Create the channels and start the server.

        Args:
            sites: The sites shown.
            host: Address to bind (``0.0.0.0``: every interface).
            port: Port to bind; 0 picks a free one (see ``port``).
            on_scene_subscribe: Called with the site when a client subscribes to its scene
                (on one of the SDK's threads).

        Raises:
            VizError: The server cannot bind ``host``:``port`` (in use, not an address).

        """
        self._context = foxglove.Context()
        self._scenes = {site: SceneUpdateChannel(scene_topic(site), context=self._context)
                        for site in sites}
        self._plots = {
            (site, kind): foxglove.Channel(plot_topic(site, kind), schema=schema,
                                           context=self._context)
            for site in sites for kind, (_, schema) in PLOT_CHANNELS.items()}
        listener = _Subscriptions({scene_topic(site): site for site in sites},
                                  on_scene_subscribe)
        try:
            self._server = foxglove.start_server(
                name=SERVER_NAME, host=host, port=port, context=self._context,
                server_listener=listener)
        except RuntimeError as error:
            self._close_channels()
            raise VizError(f'cannot serve on host {host!r}, port {port} (parameters host and '
                           f'port): {error}') from None

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def wants_scene(self, site: str) -> bool:
        """Whether a client is subscribed to the site's scene."""
        return self._scenes[site].has_sinks()

    def log_scene(self, site: str, update: SceneUpdate) -> None:
        """Send a scene update to the site's subscribers."""
        self._scenes[site].log(update)

    def wants_plot(self, site: str, kind: str) -> bool:
        """Whether a client is subscribed to the site's plot channel ``kind``."""
        return self._plots[(site, kind)].has_sinks()

    def log_plot(self, site: str, kind: str, record: dict[str, Any]) -> None:
        """Send a record to the site's plot channel ``kind``, if anyone is subscribed."""
        channel = self._plots[(site, kind)]
        if channel.has_sinks():
            channel.log(record)

    def close(self) -> None:
        """Stop the server and close the channels."""
        self._server.stop()
        self._close_channels()

    def _close_channels(self) -> None:
        for scene in self._scenes.values():
            scene.close()
        for plot in self._plots.values():
            plot.close()
