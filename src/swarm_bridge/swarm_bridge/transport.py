"""The bridge node's one seam to the network: ``Transport``, and the transports it may use.

Pure module (no rclpy, no messages). The node (``swarm_bridge.bridge_node``), its accounting,
CSV log and LinkStats are one; how bytes cross the internet is a choice behind this Protocol:

- ``tls``: ``swarm_bridge.link.LinkEngine``, a full mesh of TLS/TCP links (the default), with
  ``datagrams`` the matrices as UDP datagrams sealed with keys given over them (latest value);
- ``zenoh``: ``swarm_bridge.zenoh_link.ZenohEngine``, sites as Zenoh peers or clients of a
  router (``router``), key expressions as zenoh-bridge-ros2dds maps ROS topics.

Every transport keeps the per-peer records of ``swarm_bridge.link.peer``: matrices arrive as
``Received`` on ``inbound`` (then ``on_receive`` is called, on a thread of the transport), and
``snapshot`` gives one ``LinkSnapshot`` per configured peer.
"""

from __future__ import annotations

from typing import Protocol, TYPE_CHECKING

from swarm_bridge.accounting import DropOldestQueue
from swarm_bridge.link.peer import LinkSnapshot, Received
from swarm_msgs_py import cdr

if TYPE_CHECKING:
    from swarm_bridge.link.engine import LinkEngine
    from swarm_bridge.zenoh_link.engine import ZenohEngine

# The values of the bridge's ``transport`` parameter; the first is the default.
TRANSPORTS = ('tls', 'zenoh')


class Transport(Protocol):
    """What the bridge node uses of a transport, and nothing more.

    Built with the configuration and an ``on_receive`` callback; ``start`` starts its threads,
    ``stop`` ends them (bounded). ``submit_serialized``, ``skip`` and ``snapshot`` may be called
    from any thread and never block on the network.
    """

    inbound: DropOldestQueue[Received]

    @property
    def peer_names(self) -> list[str]:
        """Configured peers, in configuration order."""

    @property
    def bound_port(self) -> int | None:
        """The TCP port listened on (tests), None if none or not known."""

    def start(self) -> None:
        """Start serving: listen, dial, subscribe; raise LinkError if it cannot."""

    def stop(self, timeout_s: float = 5.0) -> None:
        """End every thread and connection, within about ``timeout_s``."""

    def submit_serialized(self, payload: bytes, layout: cdr.Layout, source_ns: int) -> None:
        """Send a validated serialized local matrix (``cdr.check``) to every peer; no blocking."""

    def skip(self, count: int) -> None:
        """Count ``count`` local matrices the bridge never got as sent and lost."""

    def snapshot(self) -> list[LinkSnapshot]:
        """Return the counters and estimates of every link, in configuration order."""


if TYPE_CHECKING:  # mypy checks that each transport is one.
    _IMPLEMENTATIONS: tuple[type[Transport], ...] = (LinkEngine, ZenohEngine)
