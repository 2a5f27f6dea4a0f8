"""swarm_bridge: the one path between sites, state matrices over TLS/TCP or Zenoh, delays counted.

Pure modules (no rclpy, no messages; plain pytest and mypy):

- ``errors``: ``BridgeError``, the package's base (under ``SwarmnetError``), and every error;
- ``protocol``: the wire protocol, version 2: frames, their encoding and decoding;
- ``accounting``: clock offset (min-RTT filter), sequence gaps, delay window, drop-oldest queue;
- ``certs``: a small CA (``make_certs``, also a command) and the TLS contexts built from it;
- ``host_tuning``: CPU wake-up latency (PM QoS) and SCHED_FIFO, held while the bridge runs;
- ``link``: the network side: ``config``, ``framing``, ``handshake``, ``lobby`` (accepted
  connections until authenticated), ``timeouts`` (following the round trip), ``connection``,
  ``peer``, ``sealing`` and ``datagrams`` (matrices as sealed UDP datagrams, the latest-value
  mode) and ``engine`` (``LinkEngine``, the ``tls`` transport);
- ``transport``: ``Transport``, the Protocol of the node's one seam to the network;
- ``zenoh_link``: the ``zenoh`` transport (``keys``, ``config``, ``engine``, ``router``;
  imports zenoh, so not imported here).

Node-side modules (import rclpy; not imported here):

- ``bridge_node``: the ``bridge`` node;
- ``intake``: ``RawSubscriptionThread``, a raw subscription taken on its own thread;
- ``state_source``: the ``state_source`` node, synthetic ``states`` of one site.

The per-link CSV delay log is ``swarm_msgs_py.link_log``; the network impairment relay used by
the namespace tests is ``swarm_testing.impair``.
"""

from swarm_bridge.certs import make_certs, TlsFiles
from swarm_bridge.errors import (AccountingError, BridgeError, CertificateError,
                                 HostTuningError, IntakeError, LinkClosed, LinkError,
                                 ProtocolError)
from swarm_bridge.host_tuning import CpuLatencyRequest, FifoScheduling
from swarm_bridge.link import (LinkConfig, LinkEngine, LinkSnapshot, parse_peers, PeerSpec,
                               Received)
from swarm_bridge.transport import Transport, TRANSPORTS

__all__ = [
    'AccountingError', 'BridgeError', 'CertificateError', 'CpuLatencyRequest',
    'FifoScheduling', 'HostTuningError', 'IntakeError', 'LinkClosed', 'LinkConfig',
    'LinkEngine', 'LinkError', 'LinkSnapshot', 'PeerSpec', 'ProtocolError', 'Received',
    'TRANSPORTS', 'TlsFiles', 'Transport', 'make_certs', 'parse_peers',
]
