"""Errors of swarm_viz; its base ``VizError`` derives from swarmnet's ``SwarmnetError``.

``swarm_msgs_py.node_kit.run`` turns a ``VizError`` raised while ``live_view`` starts (a bad
parameter, a port in use) into one log line and exit status 1.
"""

from __future__ import annotations

from swarm_msgs_py.errors import SwarmnetError


class VizError(SwarmnetError):
    """A live-view setting that cannot work, or a server that cannot start; says which."""
