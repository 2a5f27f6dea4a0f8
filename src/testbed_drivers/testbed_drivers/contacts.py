"""Contact episodes between robot bodies and with the arena walls, and their log lines.

Pure module. ``ContactTracker`` counts contact *episodes*: a pair (or a robot and the walls)
counts once when it starts touching (clearance <= ``CONTACT_M``, ``bodies.clearance``) and
again only after it has been apart by more than ``RELEASE_M`` (the hysteresis stops float
noise at a resting contact from counting many episodes). It also keeps the smallest
clearances ever seen. ``report_contacts`` puts the episodes in a ``FaultLog`` (a line when a
pair, or a robot at a wall, starts touching; a reminder with its count every period while its
episodes go on; one when it has been apart for the log's ``quiet_s``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
import math

from swarm_msgs_py.fault_log import FaultEvent, FaultLog
from testbed_drivers.bodies import Body, centre_bound, clearance, wall_clearance

CONTACT_M = 1e-9
"""Bodies this close (or overlapping) touch, m."""
RELEASE_M = 1e-3
"""A contact ends once the bodies are this far apart, m."""


@dataclass(frozen=True)
class ContactEvents:
    """Contact episodes that started at one update: pairs (low id, high id) and robot ids."""

    pairs: tuple[tuple[int, int], ...] = ()
    walls: tuple[int, ...] = ()


@dataclass
class ContactTracker:
    """Contact episodes between bodies and with the walls, and the smallest clearances seen.

    Attributes:
        pair_contacts: Body-body contact episodes so far.
        wall_contacts: Body-wall contact episodes so far.
        min_clearance_m: Smallest body-to-body clearance seen (inf with fewer than 2 bodies).
        min_wall_clearance_m: Smallest body-to-wall clearance seen.
        touching_pairs: Pairs in contact now.
        touching_walls: Robots touching a wall now.

    """

    pair_contacts: int = 0
    wall_contacts: int = 0
    min_clearance_m: float = math.inf
    min_wall_clearance_m: float = math.inf
    touching_pairs: set[tuple[int, int]] = field(default_factory=set)
    touching_walls: set[int] = field(default_factory=set)

    @property
    def contacts(self) -> int:
        """Return every contact episode so far (pairs and walls)."""
        return self.pair_contacts + self.wall_contacts

    def update(self, bodies: Mapping[int, Body], arena_min: tuple[float, float],
               arena_max: tuple[float, float]) -> ContactEvents:
        """Look at the bodies now; count the contacts that start; return them."""
        ids = sorted(bodies)
        pairs: list[tuple[int, int]] = []
        for k, first in enumerate(ids):
            for second in ids[k + 1:]:
                a, b = bodies[first], bodies[second]
                key = (first, second)
                bound = centre_bound(a, b)
                if bound > RELEASE_M and bound >= self.min_clearance_m:
                    self.touching_pairs.discard(key)  # far apart, and no new minimum
                    continue
                gap = clearance(a, b)
                self.min_clearance_m = min(self.min_clearance_m, gap)
                if self._touch(self.touching_pairs, key, gap):
                    self.pair_contacts += 1
                    pairs.append(key)
        walls: list[int] = []
        for robot_id in ids:
            gap = wall_clearance(bodies[robot_id], arena_min, arena_max)
            self.min_wall_clearance_m = min(self.min_wall_clearance_m, gap)
            if self._touch(self.touching_walls, robot_id, gap):
                self.wall_contacts += 1
                walls.append(robot_id)
        return ContactEvents(tuple(pairs), tuple(walls))

    def summary(self) -> dict[str, str]:
        """Return the counts, smallest clearances and contacts now, as text by key.

        Keys (the ``fleet_sim/contacts`` diagnostic's): ``contacts`` (episodes, pairs and
        walls), ``pair_contacts``, ``wall_contacts``, ``min_clearance_m``,
        ``min_wall_clearance_m`` (m, 4 decimals; ``inf`` if never measured),
        ``pairs_in_contact`` (``11-12 13-14``; empty: none), ``robots_at_walls`` (``11 14``).
        """
        return {
            'contacts': str(self.contacts),
            'pair_contacts': str(self.pair_contacts),
            'wall_contacts': str(self.wall_contacts),
            'min_clearance_m': _metres(self.min_clearance_m),
            'min_wall_clearance_m': _metres(self.min_wall_clearance_m),
            'pairs_in_contact': ' '.join(f'{a}-{b}' for a, b in sorted(self.touching_pairs)),
            'robots_at_walls': ' '.join(str(k) for k in sorted(self.touching_walls)),
        }

    @staticmethod
    def _touch(touching: set, key: object, gap: float) -> bool:
        """Update ``touching`` for ``key``; return True when a contact starts."""
        if gap <= CONTACT_M:
            if key not in touching:
                touching.add(key)
                return True
        elif gap > RELEASE_M:
            touching.discard(key)
        return False


CONTACTS = 'contact'
"""The source of every contact in the fault log."""


def _pair_cause(a: int, b: int) -> str:
    return f'robots {a} and {b} touch'


def _wall_cause(robot_id: int) -> str:
    return f'robot {robot_id} touches an arena wall'


def report_contacts(log: FaultLog, events: ContactEvents, tracker: ContactTracker,
                    now_s: float) -> list[FaultEvent]:
    """Count the episodes of ``events`` in ``log``; return the lines due at ``now_s``.

    A pair (or a robot at a wall) still in contact never ends; one apart for ``quiet_s``
    ends with its episode count.
    """
    totals = (f'{tracker.pair_contacts} pair, {tracker.wall_contacts} wall contacts so far; '
              f'smallest clearance {_metres(tracker.min_clearance_m)} m')
    started = [_pair_cause(a, b) for a, b in events.pairs]
    started += [_wall_cause(robot_id) for robot_id in events.walls]
    due = [log.occurred(CONTACTS, cause, f'{cause} ({totals})', now_s) for cause in started]
    log.holding([(CONTACTS, _pair_cause(a, b)) for a, b in tracker.touching_pairs]
                + [(CONTACTS, _wall_cause(k)) for k in tracker.touching_walls], now_s)
    return [event for event in due if event is not None] + log.expire(now_s)


def _metres(value: float) -> str:
    return f'{value:.4f}' if math.isfinite(value) else 'inf'
