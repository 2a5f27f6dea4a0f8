"""Per-peer state that outlives connections, and the records a link engine takes and gives.

Pure module (no rclpy, no messages). Nothing here depends on how the bytes travel: a peer's
send queue, sequence counter, clock estimate and statistics carry over from one connection to
the next.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import threading
from typing import TYPE_CHECKING

from swarm_bridge.accounting import (ClockOffsetEstimator, DelaySummary, DelayWindow,
                                     DropOldestQueue, SequenceTracker)
from swarm_bridge.link.config import PeerSpec
from swarm_bridge.link.sealing import LatestValue
from swarm_bridge.link.timeouts import RttEstimator
from swarm_msgs_py import cdr
from swarm_msgs_py.state_matrix import SiteStates

if TYPE_CHECKING:
    from swarm_bridge.link.connection import Connection


@dataclass(frozen=True)
class Outgoing:
    """A local matrix (serialized StateMatrix and its layout) waiting for one peer's link."""

    link_seq: int
    source_ns: int
    payload: bytes
    layout: cdr.Layout


@dataclass(frozen=True)
class Received:
    """A peer's matrix as received, with its timing (ns: wall clocks; s: corrected).

    ``payload`` is the serialized StateMatrix as the peer's site published it (validated),
    ``layout`` its scalar fields; ``states`` parses it into arrays (not for the hot path).
    """

    peer: str
    payload: bytes
    layout: cdr.Layout
    link_seq: int
    send_ns: int
    recv_ns: int
    source_ns: int
    delay_s: float
    rtt_s: float
    clock_offset_s: float
    connected_epoch: int

    @property
    def states(self) -> SiteStates:
        """The matrix as arrays, parsed from ``payload`` on each call."""
        return cdr.parse(self.payload)


@dataclass(frozen=True)
class LinkSnapshot:
    """Counters and estimates of one link at one instant (LinkStats fields).

    ``smoothed_rtt_s`` (NaN before the first connection) and ``dead_timeout_s`` are those of
    the current or last connection's path (``swarm_bridge.link.timeouts``); LinkStats has no
    field for them.
    """

    peer: str
    connected: bool
    sent: int
    received: int
    lost: int
    duplicates: int
    reordered: int
    dropped_overflow: int
    oversize: int
    connects: int
    refused_claims: int
    delay: DelaySummary
    rtt_s: float
    clock_offset_s: float
    smoothed_rtt_s: float
    dead_timeout_s: float


@dataclass
class Peer:
    """The bookkeeping of one configured peer; ``lock`` guards the counters and estimates.

    ``clock`` and ``path`` (its round trip, which the timeouts follow) are the estimates of the
    current (or last) connection; ``refused_claims`` counts connections refused because
    another, healthy, already held this peer's site.
    """

    spec: PeerSpec
    queue: DropOldestQueue[Outgoing]
    delays: DelayWindow
    lock: threading.Lock = field(default_factory=threading.Lock)
    sequence: SequenceTracker = field(default_factory=SequenceTracker)
    clock: ClockOffsetEstimator = field(default_factory=ClockOffsetEstimator)
    path: RttEstimator = field(default_factory=RttEstimator)
    next_seq: int = 0
    sent: int = 0
    connects: int = 0
    refused_claims: int = 0
    inbound_dropped: int = 0
    oversize: int = 0
    # The latest-value rule of this site's matrices (connections with datagrams only).
    latest: LatestValue = field(default_factory=LatestValue)
    remote_session: int | None = None
    connection: Connection | None = None

    @property
    def name(self) -> str:
        """The peer's site name."""
        return self.spec.name
