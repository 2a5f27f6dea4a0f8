"""The controller's view of the swarm: the newest states of every site, merged by (site, id).

Pure module. The controller node converts each ``StateMatrix`` to
``swarm_msgs_py.state_matrix.SiteStates`` and files it in a ``StateBook``; every control
period ``StateBook.merge`` returns the fresh robots as one ``MergedSwarm`` (local site first),
leaving out sites whose states are older than the staleness timeout. Arena units (m, m/s, s).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from swarm_control.errors import SettingsError
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]


@dataclass(frozen=True)
class MergedSwarm:
    """Every fresh robot the site knows, merged by (site, id), arena units.

    Attributes:
        sites: Site of each robot, length N.
        ids: Id of each robot within its site, shape (N,).
        positions: Shape (N, 2), m.
        velocities: Shape (N, 2), m/s.
        theta: Shape (N,), rad.
        local: True for the robots of this site, shape (N,).
        leader_index: Row of the leader, or None when no fresh leader state is known.
        frame_id: Arena frame of the local states.
        stale: Sites left out for being older than the timeout, site -> age in s.

    """

    sites: tuple[str, ...]
    ids: IntArray
    positions: FloatArray
    velocities: FloatArray
    theta: FloatArray
    local: npt.NDArray[np.bool_]
    leader_index: int | None
    frame_id: str
    stale: dict[str, float] = field(default_factory=dict)

    @property
    def local_count(self) -> int:
        """Number of local robots (the leader included if it is local)."""
        return int(self.local.sum())

    @property
    def remote_count(self) -> int:
        """Number of remote robots."""
        return int((~self.local).sum())


class StateBook:
    """The newest state matrix of the local site and of each remote site.

    A matrix older (by stamp) than the one held for its site is ignored, so reordered
    deliveries cannot move robots back in time; a held matrix stamped in the future beyond
    the clock tolerance never outranks a newer arrival.
    """

    def __init__(self, local_site: str) -> None:
        """Create an empty book for ``local_site``."""
        if not local_site:
            raise SettingsError('local_site must not be empty')
        self.local_site = local_site
        self._local: SiteStates | None = None
        self._remote: dict[str, SiteStates] = {}
        self.stale_ages: dict[str, float] = {}

    def update_local(self, states: SiteStates, *, now_ns: int | None = None,
                     clock_tolerance_ns: int = 0) -> bool:
        """Keep ``states`` as the local site's newest; return False if it was older.

        With ``now_ns``, a held matrix stamped more than ``clock_tolerance_ns`` ahead of it
        (the clock went back, or the tolerance was lowered) no longer outranks ``states``:
        one bad stamp never blocks the good ones after it.
        """
        if _outranks(self._local, states, now_ns, clock_tolerance_ns):
            return False
        self._local = states
        return True

    def update_remote(self, states: SiteStates, *, now_ns: int | None = None,
                      clock_tolerance_ns: int = 0) -> bool:
        """Keep ``states`` as its site's newest; False if older or it claims the local site.

        ``now_ns`` and ``clock_tolerance_ns`` as for ``update_local``.
        """
        if states.site == self.local_site:
            return False
        if _outranks(self._remote.get(states.site), states, now_ns, clock_tolerance_ns):
            return False
        self._remote[states.site] = states
        return True

    @property
    def known_sites(self) -> list[str]:
        """Sites with a held matrix, local first."""
        return ([self.local_site] if self._local is not None else []) + sorted(self._remote)

    def merge(self, now_ns: int, stale_timeout_s: float, *,
              extrapolate: bool = False) -> MergedSwarm | None:
        """Merge the fresh matrices; None when there is no fresh local matrix.

        Args:
            now_ns: The node clock now, ns.
            stale_timeout_s: Matrices older than this (by header stamp) are left out.
            extrapolate: Predict every position to ``now_ns`` at its measured velocity
                (x + v age), compensating the tracker's and the link's delay.

        Returns:
            The merged swarm, or None if the local states are missing or stale (the stale
            ages are then in ``stale_ages``).

        """
        self.stale_ages = self._stale_ages(now_ns, stale_timeout_s)
        if self._local is None or self.local_site in self.stale_ages:
            return None
        fresh = [self._local] + [s for site, s in sorted(self._remote.items())
                                 if site not in self.stale_ages]
        sites: list[str] = []
        leader_index: int | None = None
        for number, states in enumerate(fresh):
            if states.leader_id != NO_LEADER and leader_index is None:
                leader_index = len(sites) + int(np.flatnonzero(states.ids == states.leader_id)[0])
            sites.extend([self.local_site if number == 0 else states.site] * len(states.ids))
        local = np.zeros(len(sites), dtype=bool)
        local[:len(self._local.ids)] = True
        positions = []
        for states in fresh:
            age_s = max(now_ns - states.stamp_ns, 0) * 1e-9 if extrapolate else 0.0
            positions.append(states.positions.reshape(-1, 2)
                             + age_s * states.velocities.reshape(-1, 2))
        return MergedSwarm(
            sites=tuple(sites), ids=np.concatenate([s.ids for s in fresh]).astype(np.int32),
            positions=np.vstack(positions),
            velocities=np.vstack([s.velocities.reshape(-1, 2) for s in fresh]),
            theta=np.concatenate([s.theta for s in fresh]), local=local,
            leader_index=leader_index, frame_id=self._local.frame_id,
            stale=dict(self.stale_ages))

    def ages(self, now_ns: int) -> dict[str, float]:
        """Return the age of each held site's matrix at ``now_ns``, s (local first)."""
        held = ([(self.local_site, self._local)] if self._local is not None else [])
        held += sorted(self._remote.items())
        return {site: (now_ns - states.stamp_ns) * 1e-9 for site, states in held}

    def _stale_ages(self, now_ns: int, stale_timeout_s: float) -> dict[str, float]:
        return {site: age for site, age in self.ages(now_ns).items() if age > stale_timeout_s}


def _outranks(held: SiteStates | None, states: SiteStates, now_ns: int | None,
              clock_tolerance_ns: int) -> bool:
    """Whether ``held`` is newer than ``states`` and still plausibly stamped."""
    if held is None or states.stamp_ns >= held.stamp_ns:
        return False
    return now_ns is None or held.stamp_ns <= now_ns + clock_tolerance_ns
