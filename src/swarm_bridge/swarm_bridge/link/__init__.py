"""The network side of the bridge: TLS/TCP links to peer sites, on plain threads (pure).

- ``config``: ``PeerSpec``, ``LinkConfig`` and ``parse_peers``: what the engine is told;
- ``framing``: ``Channel``, whole frames over one socket, TLS or plain, never blocking a writer;
- ``handshake``: TLS with mutual authentication, then the two hellos and their checks;
- ``lobby``: accepted connections until authenticated, bounded in all and per address;
  its failure log (``report_failure``, a ``swarm_msgs_py.fault_log.FaultLog``) is the engine's;
- ``timeouts``: connect, handshake and dead-link timeouts that follow the path's round trip;
- ``sealing``: the datagrams' format, sealing (ChaCha20-Poly1305), replay window, latest value;
- ``datagrams``: ``datagrams: true``, matrices as sealed UDP datagrams beside the TLS link;
- ``connection``: one established link: reader loop, heartbeats, dead-link check, sending;
- ``peer``: per-peer state that outlives connections, and the records in and out;
- ``engine``: ``LinkEngine``, every link of a bridge: listen, dial, submit, snapshot; a
  dialled peer's failures go to a ``FaultLog`` of their own, ended when its link is up.
"""

from swarm_bridge.link.config import LinkConfig, parse_peers, PeerSpec
from swarm_bridge.link.engine import LinkEngine
from swarm_bridge.link.peer import LinkSnapshot, Received

__all__ = ['LinkConfig', 'LinkEngine', 'LinkSnapshot', 'PeerSpec', 'Received', 'parse_peers']
