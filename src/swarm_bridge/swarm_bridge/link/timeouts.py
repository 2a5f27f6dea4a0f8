"""Connect, handshake and dead-link timeouts that follow the path's measured round trip.

Pure module (no rclpy, no messages, no sockets). ``RttEstimator`` smooths one connection's
round-trip samples as TCP does (RFC 6298: ``srtt``, ``rttvar`` and ``rto = srtt + 4 rttvar``,
here at least ``1.25 srtt``, so that a redial over a steady path never times out on its own
SYN-ACK); ``LinkTimeouts`` turns an estimate into the three timeouts, each clamped between a
floor and a ceiling of the configuration:

- connect: ``rto`` of the last connection's path, and every ``LONG_ATTEMPT_EVERY``-th attempt
  in a row that timed out at least ``connect_initial_s`` (a path that has grown to a 1 s round
  trip since still links); on a path never measured ``connect_initial_s`` (first contact: long
  enough for a 1 s round trip), doubled after each attempt in a row that timed out, up to the
  ceiling;
- handshake: a dialler's, after the TCP connect, ``HANDSHAKE_ROUND_TRIPS`` times ``rto`` (TLS
  and the two hellos take two round trips); an acceptor's, from the accept, one ``rto`` (the
  dialler's first TLS flight comes with the accept);
- dead link (no frame for that long): one heartbeat plus ``DEAD_LINK_RTOS`` times ``rto``, so
  that a segment TCP has to send twice (after its own ``rto``, then twice that) does not end a
  link. A path whose round trip grows keeps its link: the samples raise ``rto`` as it grows.
  A path that dies sends no more samples, so it is declared dead at most ``dead_ceiling_s``
  after its last frame.

On a short path ``rto`` is far below every floor, and the floors (the former fixed timeouts)
decide, as before.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from swarm_bridge.errors import AccountingError

# RFC 6298: gains of the smoothed RTT and of its variation, and the variation's weight.
SRTT_GAIN = 1 / 8
RTTVAR_GAIN = 1 / 4
RTTVAR_WEIGHT = 4
# RFC 6298's clock granularity G, relative here: rto is at least srtt plus this share of it.
MIN_VARIATION_SHARE = 1 / 4
HANDSHAKE_ROUND_TRIPS = 2
DEAD_LINK_RTOS = 3
# On a measured path, every this many connect attempts in a row that timed out, a long one.
LONG_ATTEMPT_EVERY = 8
# Doublings past this change nothing (every ceiling is far below 2**30 floors).
_MAX_DOUBLINGS = 30


class RttEstimator:
    """Smoothed round trip and its variation of one path, RFC 6298 (not thread-safe).

    Unknown (``known`` False) until the first sample, which sets ``srtt_s`` to it and
    ``rttvar_s`` to half of it; each later sample moves ``rttvar_s`` by a quarter of its
    distance to ``srtt_s`` (the old one), then ``srtt_s`` by an eighth of its own.
    """

    def __init__(self, first_s: float | None = None) -> None:
        """Start unknown, or from one sample ``first_s``."""
        self.srtt_s = math.nan
        self.rttvar_s = math.nan
        self.samples = 0
        if first_s is not None:
            self.add(first_s)

    @property
    def known(self) -> bool:
        """True once a sample has been taken."""
        return self.samples > 0

    @property
    def rto_s(self) -> float:
        """``srtt + max(4 rttvar, srtt / 4)``, s (NaN while unknown)."""
        return self.srtt_s + max(RTTVAR_WEIGHT * self.rttvar_s,
                                 MIN_VARIATION_SHARE * self.srtt_s)

    def add(self, rtt_s: float) -> None:
        """Take one round-trip sample, s; raise AccountingError if negative or not finite."""
        if not math.isfinite(rtt_s) or rtt_s < 0:
            raise AccountingError(f'round-trip sample {rtt_s} s is not a finite time >= 0')
        if not self.known:
            self.srtt_s, self.rttvar_s = rtt_s, rtt_s / 2
        else:
            self.rttvar_s += RTTVAR_GAIN * (abs(self.srtt_s - rtt_s) - self.rttvar_s)
            self.srtt_s += SRTT_GAIN * (rtt_s - self.srtt_s)
        self.samples += 1


@dataclass(frozen=True)
class LinkTimeouts:
    """The timeouts of a link, from its path's estimate; floors and ceilings in seconds.

    Each timeout is its derived value limited to its ceiling, then raised to its floor (a
    floor above its ceiling wins). The first contact's connect timeout is limited the same way.
    """

    heartbeat_period_s: float = 0.1
    connect_floor_s: float = 0.5
    connect_initial_s: float = 2.0
    connect_ceiling_s: float = 4.0
    handshake_floor_s: float = 2.0
    handshake_ceiling_s: float = 10.0
    dead_floor_s: float = 1.0
    dead_ceiling_s: float = 10.0

    def connect_s(self, path: RttEstimator, timed_out_in_a_row: int = 0) -> float:
        """Return a connect attempt's timeout after ``timed_out_in_a_row`` that timed out.

        A path never measured backs off, doubling from the first contact's value to the
        ceiling. A measured one keeps its own ``rto`` (a new SYN every 0.5 s on a short path
        in a cut, where longer attempts would wait for the kernel's resent SYNs, 1 s and
        3 s in), but every ``LONG_ATTEMPT_EVERY``-th attempt in a row that timed out gets the
        first contact's value, in case the path has grown to a long round trip since.
        """
        if not path.known:
            doublings = min(max(timed_out_in_a_row, 0), _MAX_DOUBLINGS)
            return _clamp(self.connect_initial_s * 2 ** doublings, self.connect_floor_s,
                          self.connect_ceiling_s)
        own = path.rto_s
        if timed_out_in_a_row > 0 and timed_out_in_a_row % LONG_ATTEMPT_EVERY == 0:
            own = max(own, self.connect_initial_s)
        return _clamp(own, self.connect_floor_s, self.connect_ceiling_s)

    def handshake_s(self, path: RttEstimator) -> float:
        """Return a dialler's time for TLS and the hellos, from the end of its TCP connect."""
        if not path.known:
            return self.handshake_ceiling_s
        return _clamp(HANDSHAKE_ROUND_TRIPS * path.rto_s, self.handshake_floor_s,
                      self.handshake_ceiling_s)

    def accepted_handshake_s(self, path: RttEstimator) -> float:
        """Return an acceptor's time from the accept to the peer's hello (the floor unmeasured).

        Its peer's TLS flight comes with the accept; the rest takes one round trip.
        """
        if not path.known:
            return self.handshake_floor_s
        return _clamp(path.rto_s, self.handshake_floor_s, self.handshake_ceiling_s)

    def dead_s(self, path: RttEstimator) -> float:
        """Return the silence after which a link is dead (the ceiling while unmeasured)."""
        if not path.known:
            return self.dead_ceiling_s
        return _clamp(self.heartbeat_period_s + DEAD_LINK_RTOS * path.rto_s,
                      self.dead_floor_s, self.dead_ceiling_s)


def _clamp(value: float, low: float, high: float) -> float:
    # The floor last: a floor above its ceiling wins (a former fixed timeout stays a minimum).
    return max(low, min(high, value))
