"""The controller's view of the swarm: the newest states of every site, merged by (site, id).

Pure module. The controller node converts each ``StateMatrix`` to
``swarm_msgs_py.state_matrix.SiteStates`` and files it in a ``StateBook``; every control
period ``StateBook.merge`` returns the fresh robots as one ``MergedSwarm`` (local site first),
leaving out sites whose states are older than the staleness timeout. Arena units (m, m/s, s).
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from swarm_control.errors import SettingsError
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]


@dataclass(frozen=True)
class LocalPast:
    """The local robots (the merged swarm's local rows, in order) at an earlier time.

    Attributes:
        positions: (L, 2), m.
        velocities: (L, 2), m/s.
        theta: (L,), rad.
        ages: How old each row is at the merge's time, (L,), s.

    """

    positions: FloatArray
    velocities: FloatArray
    theta: FloatArray
    ages: FloatArray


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
        ages: How old each row's position and velocity are at the merge's time, (N,), s:
            its matrix's age, or 0 where the merge extrapolated it to now.
        local_past: The local robots as they were at the oldest remote stamp (from the
            book's local history), for ``prediction``: None without remote rows, without
            a local matrix that old, or when the merge extrapolated.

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
    ages: FloatArray = field(default_factory=lambda: np.zeros(0))
    local_past: LocalPast | None = None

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
    the clock tolerance never outranks a newer arrival. The local matrices of the last
    ``history_s`` (at most ``history_count``) are kept too: ``merge`` gives the local robots
    as they were when the oldest remote matrix was measured (``MergedSwarm.local_past``).
    """

    def __init__(self, local_site: str, *, history_s: float = 2.5,
                 history_count: int = 1000) -> None:
        """Create an empty book for ``local_site``."""
        if not local_site:
            raise SettingsError('local_site must not be empty')
        if not (history_s >= 0.0 and history_count >= 1):
            raise SettingsError(f'history_s must be >= 0 and history_count >= 1, got '
                                f'{history_s} and {history_count}')
        self.local_site = local_site
        self.history_s = float(history_s)
        self._local: SiteStates | None = None
        self._history: deque[SiteStates] = deque(maxlen=int(history_count))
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
        history = self._history
        while history and history[-1].stamp_ns >= states.stamp_ns:
            history.pop()  # a held stamp that no longer outranks: keep the stamps ordered
        history.append(states)
        horizon = states.stamp_ns - int(self.history_s * 1e9)
        while len(history) > 1 and history[1].stamp_ns <= horizon:
            history.popleft()
        return True

    def local_at(self, stamp_ns: int) -> SiteStates | None:
        """Return the newest held local matrix stamped at or before ``stamp_ns``, or None."""
        stamps = [states.stamp_ns for states in self._history]
        index = bisect.bisect_right(stamps, stamp_ns)
        return self._history[index - 1] if index else None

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

    def merge(self, now_ns: int, stale_timeout_s: float, *, extrapolate: bool = False,
              remote_stale_timeout_s: float | None = None) -> MergedSwarm | None:
        """Merge the fresh matrices; None when there is no fresh local matrix.

        Args:
            now_ns: The node clock now, ns.
            stale_timeout_s: Matrices older than this (by header stamp) are left out.
            extrapolate: Predict every position to ``now_ns`` at its measured velocity
                (x + v age), compensating the tracker's and the link's delay; the merged
                ``ages`` are then 0. Without it they are the matrices' ages (for
                ``prediction.predict_with_model``).
            remote_stale_timeout_s: The timeout of the remote sites' matrices, which carry
                the link's delay too (None: ``stale_timeout_s``).

        Returns:
            The merged swarm, or None if the local states are missing or stale (the stale
            ages are then in ``stale_ages``).

        """
        self.stale_ages = self._stale_ages(now_ns, stale_timeout_s,
                                           remote_stale_timeout_s)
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
        ages = []
        for states in fresh:
            age_s = max(now_ns - states.stamp_ns, 0) * 1e-9
            shift = age_s if extrapolate else 0.0
            positions.append(states.positions.reshape(-1, 2)
                             + shift * states.velocities.reshape(-1, 2))
            ages.append(np.full(len(states.ids), 0.0 if extrapolate else age_s))
        return MergedSwarm(
            sites=tuple(sites), ids=np.concatenate([s.ids for s in fresh]).astype(np.int32),
            positions=np.vstack(positions),
            velocities=np.vstack([s.velocities.reshape(-1, 2) for s in fresh]),
            theta=np.concatenate([s.theta for s in fresh]), local=local,
            leader_index=leader_index, frame_id=self._local.frame_id,
            stale=dict(self.stale_ages), ages=np.concatenate(ages),
            local_past=None if extrapolate else self._local_past(
                fresh, now_ns, int(stale_timeout_s * 1e9)))

    def _local_past(self, fresh: list[SiteStates], now_ns: int,
                    max_gap_ns: int) -> LocalPast | None:
        """Return the local rows at the oldest fresh remote stamp (one missing then: now).

        None if the newest local matrix at that stamp is more than ``max_gap_ns`` older than
        it (a gap in the local states: no snapshot of that time to predict from).
        """
        local = fresh[0]
        if len(fresh) == 1:
            return None
        oldest = min(states.stamp_ns for states in fresh[1:])
        past = self.local_at(oldest)
        if past is None or oldest - past.stamp_ns > max_gap_ns:
            return None
        rows = {int(robot_id): row for row, robot_id in enumerate(past.ids)}
        positions = local.positions.reshape(-1, 2).copy()
        velocities = local.velocities.reshape(-1, 2).copy()
        theta = np.asarray(local.theta, dtype=np.float64).copy()
        stamps = np.full(len(local.ids), local.stamp_ns, dtype=np.int64)
        for row, robot_id in enumerate(local.ids):
            then = rows.get(int(robot_id))
            if then is not None:
                positions[row] = past.positions.reshape(-1, 2)[then]
                velocities[row] = past.velocities.reshape(-1, 2)[then]
                theta[row] = past.theta[then]
                stamps[row] = past.stamp_ns
        return LocalPast(positions=positions, velocities=velocities, theta=theta,
                         ages=np.maximum(now_ns - stamps, 0) * 1e-9)

    def ages(self, now_ns: int) -> dict[str, float]:
        """Return the age of each held site's matrix at ``now_ns``, s (local first)."""
        held = ([(self.local_site, self._local)] if self._local is not None else [])
        held += sorted(self._remote.items())
        return {site: (now_ns - states.stamp_ns) * 1e-9 for site, states in held}

    def _stale_ages(self, now_ns: int, stale_timeout_s: float,
                    remote_stale_timeout_s: float | None = None) -> dict[str, float]:
        remote = stale_timeout_s if remote_stale_timeout_s is None else remote_stale_timeout_s
        return {site: age for site, age in self.ages(now_ns).items()
                if age > (stale_timeout_s if site == self.local_site else remote)}


def _outranks(held: SiteStates | None, states: SiteStates, now_ns: int | None,
              clock_tolerance_ns: int) -> bool:
    """Whether ``held`` is newer than ``states`` and still plausibly stamped."""
    if held is None or states.stamp_ns >= held.stamp_ns:
        return False
    return now_ns is None or held.stamp_ns <= now_ns + clock_tolerance_ns
